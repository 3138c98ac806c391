"""Shared fixtures: where the real data lives, and skipping cleanly when it is absent."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

from dashkb.perception.io import default_data_dir  # noqa: E402


@pytest.fixture(scope="session")
def data_dir():
    """The shared real-data folder; skips the test when it is absent."""
    d = default_data_dir()
    if not d.is_dir():
        pytest.skip(f"real data folder {d} is absent (set DASHKB_DATA)")
    return d


@pytest.fixture(scope="session")
def cold_root(data_dir):
    d = data_dir / "cold-graphspn"
    if not d.is_dir():
        pytest.skip(f"COLD data {d} is absent")
    return d


@pytest.fixture(scope="session")
def carmen_dir(data_dir):
    d = data_dir / "carmen-radish-corrected"
    if not d.is_dir():
        pytest.skip(f"CARMEN logs {d} are absent")
    return d
