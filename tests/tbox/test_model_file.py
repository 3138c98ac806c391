"""Damaged and edited DGSM model files: each is a FileFormatError naming the file and the field.

The files are the shipped model (``dashkb/tbox/data/dgsm-generated.dgsm``) with one thing
changed; every check here fails before the structures are regenerated, so each test is fast.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from dashkb.errors import FileFormatError
from dashkb.tbox.dgsm import DGSM
from dashkb.tbox.model_file import weights_digest
from dashkb.tbox.models import shipped_model_path


@pytest.fixture(scope="module")
def shipped():
    raw = shipped_model_path().read_bytes()
    tensors = torch.load(io.BytesIO(raw), weights_only=True)
    config = json.loads(bytes(tensors.pop("__config__").numpy().tobytes()))
    return raw, tensors, config


def _write(path, tensors, config, *, digest=True):
    tensors = {k: v.clone() for k, v in tensors.items()}
    if digest:  # the damage is "consistent": the digest matches the damaged content
        config = {k: v for k, v in config.items() if k != "weights_sha256"}
        config["weights_sha256"] = weights_digest(tensors, config)
    tensors["__config__"] = torch.frombuffer(bytearray(json.dumps(config).encode()), dtype=torch.uint8)
    buf = io.BytesIO()
    torch.save(tensors, buf)
    path.write_bytes(buf.getvalue())
    return path


def _message(path) -> str:
    with pytest.raises(FileFormatError) as info:
        DGSM.load(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ")
    return text[len(f"{path}: "):]


def test_the_shipped_model_records_its_weights_digest(shipped):
    _, tensors, config = shipped
    assert config["weights_sha256"] == weights_digest(tensors, config)


def test_config_without_params(shipped, tmp_path):
    _, tensors, config = shipped
    config = {k: v for k, v in config.items() if k != "params"}
    assert _message(_write(tmp_path / "m.dgsm", tensors, config)) == "the DGSM config has no field 'params'"


def test_config_with_an_unknown_parameter(shipped, tmp_path):
    _, tensors, config = shipped
    config = {**config, "params": {**config["params"], "bogus": 1}}
    msg = _message(_write(tmp_path / "m.dgsm", tensors, config))
    assert msg.startswith("the DGSM config's params hold unknown parameters ['bogus']; known: ['batch_size', ")


def test_a_config_that_is_not_an_object(shipped, tmp_path):
    _, tensors, _ = shipped
    assert _message(_write(tmp_path / "m.dgsm", tensors, [1, 2], digest=False)) == \
        "the DGSM config must be a JSON object, got list"


def test_no_classes_tensor(shipped, tmp_path):
    _, tensors, config = shipped
    tensors = {k: v for k, v in tensors.items() if k != "classes"}
    assert _message(_write(tmp_path / "m.dgsm", tensors, config)) == (
        "the model has no tensor 'classes' (a model of 4 classes needs class_prior, classes, "
        "log_weights.0, log_weights.1, log_weights.2, log_weights.3)")


def _flip_64_bytes(raw: bytes, tensors) -> bytes:
    """Flip 64 bytes in the middle of log_weights.0's data: the high bytes of 16 float32
    log-weights turn them into impossible values (positive ones among them)."""
    w = tensors["log_weights.0"].numpy()
    start = raw.find(w[:64].tobytes())
    assert start > 0
    data = bytearray(raw)
    at = start + 4 * 1000
    for i in range(16):
        data[at + 4 * i + 3] ^= 0x80 | 0x3F  # sign and exponent bits of each float32
        data[at + 4 * i + 2] ^= 0xFF
        data[at + 4 * i + 1] ^= 0xFF
        data[at + 4 * i] ^= 0xFF
    return bytes(data)


def test_an_edited_config_value_fails_the_digest(shipped, tmp_path):
    _, tensors, config = shipped
    edited = {**config, "params": {**config["params"], "tol": 0.5}}
    path = _write(tmp_path / "m.dgsm", tensors, edited, digest=False)
    msg = _message(path)
    assert msg.startswith("the weights' SHA-256 ") and msg.endswith(" (the file is damaged or was edited)")


def test_flipped_weight_bytes_fail_the_digest(shipped, tmp_path):
    raw, tensors, _ = shipped
    path = tmp_path / "m.dgsm"
    path.write_bytes(_flip_64_bytes(raw, tensors))
    damaged = torch.load(io.BytesIO(path.read_bytes()), weights_only=True)
    assert (damaged["log_weights.0"] > 0).sum() > 0  # the damage torch loads without a word
    msg = _message(path)
    assert msg.startswith("the weights' SHA-256 ") and msg.endswith(" (the file is damaged or was edited)")
    assert f"differs from the recorded {shipped[2]['weights_sha256'][:12]} " in msg


def test_flipped_weight_bytes_without_a_digest_fail_the_range_check(shipped, tmp_path):
    raw, tensors, config = shipped
    config = {k: v for k, v in config.items() if k != "weights_sha256"}  # a file saved before digests
    path = _write(tmp_path / "old.dgsm", tensors, config, digest=False)
    path.write_bytes(_flip_64_bytes(path.read_bytes(), tensors))
    lw = torch.load(io.BytesIO(path.read_bytes()), weights_only=True)["log_weights.0"].numpy()
    high = np.flatnonzero(lw > 1e-3)
    assert _message(path) == (f"tensor 'log_weights.0' holds {len(high)} log-weights above 0 (impossible: a weight "
                              f"is at most 1), e.g. {lw[high[0]]:.6g} at index {high[0]}")


def test_nan_weights(shipped, tmp_path):
    _, tensors, config = shipped
    tensors = dict(tensors)
    lw = tensors["log_weights.2"].clone()
    lw[[5, 7]] = float("nan")
    tensors["log_weights.2"] = lw
    assert _message(_write(tmp_path / "m.dgsm", tensors, config)) == \
        "tensor 'log_weights.2' holds 2 NaN log-weights (first at index 5)"


def test_prior_and_classes_are_checked(shipped, tmp_path):
    _, tensors, config = shipped
    bad = {**tensors, "class_prior": torch.tensor([0.5, 0.5, 0.5, -0.5], dtype=torch.float64)}
    assert _message(_write(tmp_path / "m.dgsm", bad, config)) == (
        "tensor 'class_prior' must hold positive probabilities summing to 1, got [0.5, 0.5, 0.5, -0.5]")
    bad = {**tensors, "classes": torch.tensor([0, 1, 2, 9])}
    assert _message(_write(tmp_path / "m.dgsm", bad, config)) == \
        "tensor 'classes' [0, 1, 2, 9] differs from the config's [0, 1, 2, 3]"


def test_pickled_objects_are_refused_without_torchs_advice(tmp_path):
    path = tmp_path / "m.dgsm"
    buf = io.BytesIO()
    torch.save({"__config__": torch.zeros(1), "obj": {1, 2}, "f": np.float64(1.0)}, buf)
    path.write_bytes(buf.getvalue())
    msg = _message(path)
    assert msg == ("not a DGSM model: the file holds Python objects other than plain tensors, which dashkb "
                   "never unpickles")
    assert "weights_only" not in msg


def test_the_cli_names_the_model_file(shipped, tmp_path, capsys):
    from dashkb.cli import main

    _, tensors, config = shipped
    path = _write(tmp_path / "m.dgsm", tensors, {k: v for k, v in config.items() if k != "params"})
    (tmp_path / "d.npz").write_bytes(b"")
    assert main(["test", "--model", str(path), "--dataset", str(tmp_path / "d.npz")]) == 2
    err = capsys.readouterr().err
    assert err == f"dashkb test: error: {path}: the DGSM config has no field 'params'\n", err


def test_params_that_would_build_a_giant_structure_are_refused_before_building(shipped, tmp_path):
    # found by benchmarks/fuzz.py: an edited config of a file without digest built for minutes, 6 GB
    import time

    _, tensors, config = shipped
    config = {k: v for k, v in config.items() if k != "weights_sha256"}
    config["params"] = {**config["params"], "view_mixtures": 1000}
    path = _write(tmp_path / "m.dgsm", tensors, config, digest=False)
    t0 = time.perf_counter()
    assert _message(path) == ("the DGSM config's params make a structure of at least 112000100 weights per class, "
                              "but the file's weight vectors have 77444")
    assert time.perf_counter() - t0 < 20


def test_invalid_params_are_named(shipped, tmp_path):
    _, tensors, config = shipped
    config = {k: v for k, v in config.items() if k != "weights_sha256"}
    config["params"] = {**config["params"], "view_subsets": 1}
    assert _message(_write(tmp_path / "m.dgsm", tensors, config, digest=False)) == \
        "the DGSM config's params are invalid: view_subsets must be >= 2, got 1"


def test_the_temperature_is_saved_with_the_model_and_checked(shipped, tmp_path):
    _, tensors, config = shipped
    info = json.loads(shipped_model_path().with_suffix(".json").read_text())
    assert config["temperature"] == info["temperature"] > 1     # the shipped model is calibrated
    bad = {**config, "temperature": -2}
    assert _message(_write(tmp_path / "bad.dgsm", tensors, bad)) == \
        "the DGSM config's temperature must be a finite number > 0, got -2"
    assert _message(_write(tmp_path / "nan.dgsm", tensors, {**config, "temperature": "hot"})) == \
        "the DGSM config's temperature must be a finite number > 0, got 'hot'"
    # a file written before the model file held its temperature: 1, or the default given (its info's)
    old = _write(tmp_path / "old.dgsm", tensors, {k: v for k, v in config.items() if k != "temperature"})
    assert DGSM.load(old, temperature=info["temperature"]).temperature_ == info["temperature"]

