"""Fuzz tests: random corruptions of real inputs (CARMEN lines, map YAML and images, bags, the
shipped model file, a saved knowledge base). The only outcomes allowed are a result or a
DashkbError with a message, never another exception (see ``tests/_fuzz.py``).

Bounded in time (the whole file takes well under 30 s); ``benchmarks/fuzz.py`` runs the long
seeded campaign over the same targets.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import _fuzz as fz

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def mutations(ops):
    one = st.tuples(st.sampled_from(ops), st.integers(0, 2**31 - 1), st.binary(max_size=8))
    return st.lists(one, min_size=1, max_size=4)


def _check(outcome: fz.Outcome) -> None:
    assert outcome.kind != "crash", f"{outcome.error}: {outcome.message}\n{outcome.traceback}"


class Seeds(dict):
    def __repr__(self) -> str:  # hypothesis prints the arguments of a failing case
        return "<fuzz seeds>"


@pytest.fixture(scope="module")
def seeds(data_dir, tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz-seeds")
    return Seeds(folder=folder, carmen=fz.carmen_seed(data_dir), map=fz.map_seed(data_dir),
                 bags=fz.bag_seeds(folder), kb=fz.kb_seed(folder))


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-cases")


def test_the_seeds_themselves_load(seeds, cases):
    # (the shipped model, the model target's seed, is loaded by tests/tbox/test_models.py)
    for path in [fz.write_carmen_case(cases, seeds["carmen"], [], False), *seeds["bags"].values()]:
        assert fz.outcome_of(fz.run_source, path).kind == "ok", path
    assert fz.outcome_of(fz.run_map, fz.write_map_case(cases, seeds["map"], [], [])).kind == "ok"
    assert fz.outcome_of(fz.run_kb, seeds["kb"]).kind == "ok"


@settings(max_examples=60, **SETTINGS)
@given(m=mutations(fz.LINE_OPS + fz.BYTE_OPS))
def test_fuzz_carmen(seeds, cases, m):
    as_bytes = m[0][0] in fz.BYTE_OPS
    _check(fz.outcome_of(fz.run_source, fz.write_carmen_case(cases, seeds["carmen"], m, as_bytes)))


@settings(max_examples=60, **SETTINGS)
@given(yaml_m=mutations(fz.LINE_OPS + fz.BYTE_OPS), image_m=st.one_of(st.just([]), mutations(fz.BYTE_OPS)))
def test_fuzz_map_yaml_and_image(seeds, cases, yaml_m, image_m):
    _check(fz.outcome_of(fz.run_map, fz.write_map_case(cases, seeds["map"], yaml_m, image_m)))


@settings(max_examples=40, **SETTINGS)
@given(which=st.sampled_from(["ros1", "sqlite3", "mcap", "lone-mcap", "metadata"]), m=mutations(fz.BYTE_OPS))
def test_fuzz_bags(seeds, cases, which, m):
    if which == "metadata":
        path = fz.write_bag_case(cases, seeds["bags"]["sqlite3"], [(op if op in fz.LINE_OPS else "token", p, b)
                                                                     for op, p, b in m], metadata=True)
    else:
        path = fz.write_bag_case(cases, seeds["bags"][which], m)
    _check(fz.outcome_of(fz.run_source, path))


@settings(max_examples=25, **SETTINGS)
@given(m=mutations(fz.BYTE_OPS))
def test_fuzz_model_file_bytes(cases, m):
    from dashkb.tbox.models import shipped_model_path

    _check(fz.outcome_of(fz.run_model, fz.write_model_case(cases, shipped_model_path(), m)))


@settings(max_examples=4, **SETTINGS)  # an edit that keeps a valid model rebuilds its structures: seconds
@given(m=mutations(fz.BYTE_OPS))
def test_fuzz_model_config_without_digest(cases, m):
    from dashkb.tbox.models import shipped_model_path

    _check(fz.outcome_of(fz.run_model, fz.write_model_case(cases, shipped_model_path(), m, config_edit=True)))


@settings(max_examples=30, **SETTINGS)
@given(m=mutations(fz.BYTE_OPS), file_index=st.integers(0, 2), fix=st.booleans(),
       array_edit=st.one_of(st.none(), st.integers(0, 500)))
def test_fuzz_saved_knowledge_base(seeds, cases, m, file_index, fix, array_edit):
    with np.errstate(all="ignore"):
        path = fz.write_kb_case(cases, seeds["kb"], m, file_index=file_index, fix_checksums=fix,
                                array_edit=array_edit)
    _check(fz.outcome_of(fz.run_kb, path))


# -- what the campaign found, kept as regression tests -------------------------------------------

def test_a_corrupt_sqlite3_page_is_a_file_format_error(seeds, cases):
    # rosbags reads sqlite3 bags through apsw, whose CorruptError escaped
    from dashkb.errors import FileFormatError

    case = fz.write_bag_case(cases, seeds["bags"]["sqlite3"], [("set", 579362556, b"\xb8\xe8\xcdN\xa9=}\n")])
    with pytest.raises(FileFormatError, match=r"case:4: cannot read past message 3: CorruptError: database disk "
                                              r"image is malformed"):
        fz.run_source(case)


def test_a_damaged_mcap_length_is_a_file_format_error(seeds, cases):
    # a length field turned huge made rosbags' MCAP reader raise MemoryError
    from dashkb.errors import FileFormatError

    case = fz.write_bag_case(cases, seeds["bags"]["mcap"], [("insert", 8, b"\x01\x00\x00\x00")])
    with pytest.raises(FileFormatError, match="cannot read the bag"):
        fz.run_source(case)


def test_a_message_count_that_is_not_a_number_is_a_file_format_error(seeds, cases):
    # a damaged metadata.yaml gave rosbags a message count None: a TypeError in reader.topics
    import re

    from dashkb.errors import FileFormatError

    case = fz.write_bag_case(cases, seeds["bags"]["sqlite3"], [], metadata=True)
    meta = case / "metadata.yaml"
    text = meta.read_text()
    counts = list(re.finditer(r"message_count: \d+", text))
    assert len(counts) >= 2  # the bag's and its topics'
    last = counts[-1]
    meta.write_text(text[:last.start()] + "message_count:" + text[last.end():])
    with pytest.raises(FileFormatError, match=r"case: cannot read the bag's topics: TypeError: unsupported operand"):
        fz.run_source(case)
