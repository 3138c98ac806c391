"""benchmarks/adaptation.py: the disjoint halves of the semi-supervised protocol."""

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("adaptation_bench", ROOT / "benchmarks" / "adaptation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _floor():
    rooms = (["4-CR-1"] * 5 + ["4-DW-1"] * 2 + ["4-DW-2"] * 2 + ["4-DW-3"] * 2 + ["4-1PO-1"] * 4 + ["4-1PO-2"] * 4
             + ["4-1PO-3"] * 3 + ["4-2PO-1"] * 6 + ["4-KT-1"] * 3 + ["5-CR-1"] * 4)
    cls = {"CR": "corridor", "DW": "doorway", "1PO": "small_office", "2PO": "large_office", "KT": ""}
    classes = np.array([cls[r.split("-")[1]] for r in rooms])
    return SimpleNamespace(room_ids=np.array(rooms), floors=np.array([r[0] for r in rooms]), classes=classes,
                           is_known=classes != "", class_names=("corridor", "doorway", "small_office", "large_office"))


def test_halves_are_disjoint_alternate_rooms_and_leave_out_the_labelled_ones(bench):
    ds = _floor()
    floor = ds.floors == "4"
    rooms, lab, unl, scored = bench.split_rows(ds, floor, np.random.default_rng(0), True)
    assert len(rooms) == 4 and set(ds.room_ids[lab]) == set(rooms)
    rest = sorted(set(ds.room_ids[floor].tolist()) - set(rooms))
    assert sorted(set(ds.room_ids[unl])) == rest[0::2]                    # 1st, 3rd, ... by room id
    assert sorted(set(ds.room_ids[scored])) == rest[1::2]
    assert not (set(unl) & set(np.flatnonzero(scored))) and not (set(lab) & set(unl))
    assert not set(ds.room_ids[unl]) & set(ds.room_ids[scored])          # disjoint by room, too
    assert unl.size + scored.sum() + lab.size == floor.sum()             # every place of the floor once
    assert "5-CR-1" not in set(ds.room_ids[unl]) | set(ds.room_ids[scored])
    # the swapped fold exchanges the halves; the labelled rooms are the same
    rooms1, lab1, unl1, scored1 = bench.split_rows(ds, floor, np.random.default_rng(0), True, fold=1)
    assert rooms1 == rooms and np.array_equal(lab1, lab)
    assert set(unl1) == set(np.flatnonzero(scored)) and set(np.flatnonzero(scored1)) == set(unl)
    # without the halves: no unlabelled places, the whole rest is scored
    _, _, none, everything = bench.split_rows(ds, floor, np.random.default_rng(0), False)
    assert none.size == 0 and set(ds.room_ids[everything]) == set(rest)
