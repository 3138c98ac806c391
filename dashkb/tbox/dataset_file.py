"""The place dataset's file: a compressed ``.npz`` without pickled objects (format
``dashkb.place_dataset``, :data:`~dashkb.tbox.dataset.FORMAT_VERSION`), written atomically by
:func:`save_dataset` and read back, every field checked, by :func:`load_dataset`
(:mod:`dashkb.tbox.dataset` describes the fields)."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.polar import N_ANGLES
from dashkb.tbox.dataset import FORMAT_NAME, FORMAT_VERSION, PLACE_FIELDS, PlaceDataset

__all__ = ["load_dataset", "save_dataset"]


def save_dataset(dataset: PlaceDataset, path: str | os.PathLike) -> Path:
    """Write a dataset as a compressed ``.npz`` (format ``dashkb.place_dataset``, version 1),
    atomically. Returns the path."""
    from dashkb.perception.io import atomic_write

    if not isinstance(dataset, PlaceDataset):
        raise InvalidInputError(f"save_dataset needs a PlaceDataset, got {type(dataset).__name__}")
    arrays = {
        "format": np.array(FORMAT_NAME),
        "version": np.array(FORMAT_VERSION, dtype=np.int64),
        "ring_edges": dataset.ring_edges,
        "heading": np.array(dataset.heading, dtype=float),
        "class_names": np.array(dataset.class_names, dtype=str),
        "building": np.array(dataset.building),
        "params": np.array(json.dumps(dataset.params, sort_keys=True)),
    }
    for name in PLACE_FIELDS:
        arr = getattr(dataset, name)
        if arr.dtype.kind == "U" and arr.size == 0:
            arr = arr.astype("<U1")
        arrays[name] = arr

    def write(f):
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        f.write(buf.getvalue())

    return atomic_write(Path(path), write)


def load_dataset(path: str | os.PathLike) -> PlaceDataset:
    """Read a dataset written by :func:`save_dataset`, checking its format and shapes.

    Raises:
        DataNotFoundError: no such file.
        FileFormatError: not a place dataset, another format version, or a field missing or of
            the wrong type or shape (the message names the file and the field).
    """
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"no dataset file {p}")
    try:
        npz = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"not a .npz place dataset: {exc}", path=str(p)) from None
    with npz:
        files = set(npz.files)

        def get(name: str) -> np.ndarray:
            if name not in files:
                raise FileFormatError(f"field {name!r} is missing", path=str(p))
            try:
                return npz[name]
            except ValueError as exc:  # e.g. an object array needing pickle
                raise FileFormatError(f"field {name!r} cannot be read without pickle: {exc}", path=str(p)) from None

        fmt = get("format")
        if fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != FORMAT_NAME:
            raise FileFormatError(f"field 'format' is {fmt!r}, expected {FORMAT_NAME!r}: not a place dataset",
                                  path=str(p))
        ver = get("version")
        if ver.shape != () or ver.dtype.kind not in "iu":
            raise FileFormatError(f"field 'version' must be an integer scalar, got {ver!r}", path=str(p))
        if int(ver) != FORMAT_VERSION:
            raise FileFormatError(
                f"field 'version' is {int(ver)}, but this dashkb reads format version {FORMAT_VERSION} only "
                "(rebuild the dataset with `dashkb dataset cold`)", path=str(p))
        edges = get("ring_edges")
        if edges.ndim != 1 or edges.dtype.kind != "f" or len(edges) < 2:
            raise FileFormatError(f"field 'ring_edges' must be a 1-D float array of >= 2 edges, got "
                                  f"{edges.dtype} {edges.shape}", path=str(p))
        heading = get("heading")
        if heading.shape != () or heading.dtype.kind != "f" or not math.isfinite(float(heading)):
            raise FileFormatError(f"field 'heading' must be a finite float scalar, got {heading!r}", path=str(p))
        cells = get("cells")
        expected_cells = ("N", N_ANGLES, len(edges) - 1)
        if cells.ndim != 3 or cells.dtype != np.uint8 or cells.shape[1:] != expected_cells[1:]:
            raise FileFormatError(
                f"field 'cells' must be uint8 of shape (N, {N_ANGLES}, {len(edges) - 1}) (angles, rings "
                f"from ring_edges), got {cells.dtype} {cells.shape}", path=str(p))
        n = cells.shape[0]
        kw = {"cells": cells}
        for name, (kind, trail) in PLACE_FIELDS.items():
            if name == "cells":
                continue
            arr = get(name)
            if arr.dtype.kind not in (kind if kind != "i" else "iu"):
                raise FileFormatError(f"field {name!r} must have dtype kind {kind!r}, got {arr.dtype}", path=str(p))
            if arr.shape != (n, *trail):
                raise FileFormatError(f"field {name!r} must have shape {(n, *trail)} (N = {n} places from "
                                      f"'cells'), got {arr.shape}", path=str(p))
            kw[name] = arr
        names = get("class_names")
        if names.ndim != 1 or names.dtype.kind != "U":
            raise FileFormatError(f"field 'class_names' must be a 1-D string array, got {names.dtype} {names.shape}",
                                  path=str(p))
        building = get("building")
        params_text = get("params")
        try:
            params = json.loads(str(params_text))
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"field 'params' is not JSON: {exc}", path=str(p)) from None
        try:
            return PlaceDataset(ring_edges=edges, heading=float(heading), class_names=tuple(names.tolist()),
                                building=str(building), params=params, **kw)
        except InvalidInputError as exc:
            raise FileFormatError(str(exc), path=str(p)) from None
