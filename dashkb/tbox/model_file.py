"""The DGSM model file: writing and reading it (:class:`DGSMFile`, the ``save`` and ``load`` of
:class:`~dashkb.tbox.dgsm.DGSM`) and the checks of its content.

A model file holds plain tensors and a JSON config. Every field is checked before it is used,
so a damaged or hand-edited file is a :class:`~dashkb.errors.FileFormatError` naming the file
and the field, never a ``KeyError`` here or a NaN score later:

* the config is a JSON object with ``params`` (only the DGSM's hyper-parameters), ``classes``,
  ``structure_seeds`` and ``structure_digests`` (one per class);
* the tensors are exactly ``classes`` (int64, the config's classes), ``class_prior`` (float64,
  positive, summing to 1) and ``log_weights.K`` (floating, one per sum-node edge of class K's
  structure, no NaN, no value above 0, and each sum node's weights summing to 1);
* ``temperature``, the calibrated temperature of the class posterior (``DGSM.temperature_``),
  is a finite number > 0; a file without one (written before it was saved) loads with 1;
* ``weights_sha256`` (written by every :meth:`~dashkb.tbox.dgsm.DGSM.save` since it exists)
  is the SHA-256 of the tensors and the rest of the config, checked first: a flipped byte in
  the weights or an edited config value is caught before anything is built. Files saved
  before it existed have no digest and pass on the checks above.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dashkb.errors import FileFormatError

if TYPE_CHECKING:
    from dashkb.tbox.dgsm import DGSM

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "DGSMFile", "weights_digest", "check_digest", "check_config",
           "check_tensors", "check_structure_size", "check_log_weights", "check_temperature", "torch_load_message"]

#: The ``format`` and ``version`` of a DGSM model file's config.
FORMAT_NAME = "dashkb-dgsm"
FORMAT_VERSION = 1

#: How far a sum node's weights may sum from 1 (as ``|log sum w|``): float32 rounding of
#: normalised weights stays below 1e-6; a damaged weight moves the sum far more.
NORMALISATION_TOLERANCE = 1e-3


def weights_digest(tensors: dict, config: dict | None = None) -> str:
    """SHA-256 of a model's content: each tensor's name, dtype, shape and bytes in name order,
    then the config (without its own ``weights_sha256``) as canonical JSON."""
    import json

    h = hashlib.sha256()
    for name in sorted(tensors):
        a = tensors[name].detach().cpu().contiguous().numpy()
        h.update(name.encode())
        h.update(f"|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    if config is not None:
        rest = {k: v for k, v in config.items() if k != DIGEST_KEY}
        h.update(json.dumps(rest, sort_keys=True, allow_nan=True).encode())
    return h.hexdigest()


#: The config field holding :func:`weights_digest` of the tensors and the rest of the config.
DIGEST_KEY = "weights_sha256"


def check_digest(tensors, config: dict, path) -> None:
    """Check the recorded digest first (when the file has one): any flipped byte in the weights
    or edited config value is caught here, before anything is built from them."""
    import torch

    recorded = config.get(DIGEST_KEY)
    if recorded is None:
        return
    if not isinstance(recorded, str):
        raise _fail(f"the DGSM config's {DIGEST_KEY} must be text, got {recorded!r:.60}", path)
    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        raise _fail("not a DGSM model (the file does not hold a dict of tensors)", path)
    digest = weights_digest(tensors, config)
    if digest != recorded:
        raise _fail(f"the weights' SHA-256 {digest[:12]} differs from the recorded {recorded[:12]} "
                    "(the file is damaged or was edited)", path)


def _fail(message: str, path) -> FileFormatError:
    return FileFormatError(message, path=str(path))


def check_temperature(config: dict, path) -> float:
    """The config's ``temperature`` (the model's calibrated temperature, a finite number > 0);
    1.0 for a file written before the model file held it."""
    t = config.get("temperature", 1.0)
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not (math.isfinite(t) and t > 0):
        raise _fail(f"the DGSM config's temperature must be a finite number > 0, got {t!r:.60}", path)
    return float(t)


def check_config(config, path, param_names: set[str]) -> dict:
    """Check a loaded config (see the module docstring); return its params as a dict."""
    if not isinstance(config, dict):
        raise _fail(f"the DGSM config must be a JSON object, got {type(config).__name__}", path)
    for key, kind in (("params", dict), ("classes", list), ("structure_seeds", list), ("structure_digests", list)):
        if key not in config:
            raise _fail(f"the DGSM config has no field {key!r}", path)
        if not isinstance(config[key], kind):
            raise _fail(f"the DGSM config's field {key!r} must be a JSON {'object' if kind is dict else 'list'}, "
                        f"got {config[key]!r:.60}", path)
    params = dict(config["params"])
    unknown = sorted(set(params) - param_names)
    if unknown:
        raise _fail(f"the DGSM config's params hold unknown parameters {unknown}; known: {sorted(param_names)}",
                    path)
    shape = params.get("grid_shape")
    if not (isinstance(shape, list) and len(shape) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in shape)):
        raise _fail(f"the DGSM config's params.grid_shape must be [angles, rings] (two positive integers), "
                    f"got {shape!r:.60}", path)
    params["grid_shape"] = tuple(shape)
    classes = config["classes"]
    n = len(classes)
    if n == 0 or not all(isinstance(c, int) and not isinstance(c, bool) for c in classes) or len(set(classes)) != n:
        raise _fail(f"the DGSM config's classes must be distinct integers, got {classes!r:.60}", path)
    for key, kind in (("structure_seeds", int), ("structure_digests", str)):
        values = config[key]
        if len(values) != n or not all(isinstance(v, kind) and not isinstance(v, bool) for v in values):
            raise _fail(f"the DGSM config's {key} must hold {n} {kind.__name__} values (one per class), "
                        f"got {values!r:.60}", path)
    return params


def check_tensors(tensors, config: dict, path) -> None:
    """Check the tensor names, the digest, ``classes`` and ``class_prior``; the log-weights'
    shapes and values are checked against their structures by :func:`check_log_weights`."""
    import torch

    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        raise _fail("not a DGSM model (the file does not hold a dict of tensors)", path)
    n = len(config["classes"])
    expected = {"classes", "class_prior", *(f"log_weights.{k}" for k in range(n))}
    missing = sorted(expected - set(tensors))
    if missing:
        raise _fail(f"the model has no tensor {missing[0]!r} (a model of {n} classes needs "
                    f"{', '.join(sorted(expected))})", path)
    extra = sorted(set(tensors) - expected)
    if extra:
        raise _fail(f"the model holds unexpected tensors {extra}", path)
    classes = tensors["classes"]
    if classes.dtype != torch.int64 or tuple(classes.shape) != (n,):
        raise _fail(f"tensor 'classes' must be int64 of shape ({n},), got {classes.dtype} {tuple(classes.shape)}", path)
    if classes.tolist() != list(config["classes"]):
        raise _fail(f"tensor 'classes' {classes.tolist()} differs from the config's {config['classes']}", path)
    prior = tensors["class_prior"]
    if prior.dtype != torch.float64 or tuple(prior.shape) != (n,):
        raise _fail(f"tensor 'class_prior' must be float64 of shape ({n},), got {prior.dtype} {tuple(prior.shape)}",
                    path)
    p = prior.numpy()
    if not (np.isfinite(p).all() and (p > 0).all() and abs(float(p.sum()) - 1.0) <= 1e-6):
        raise _fail(f"tensor 'class_prior' must hold positive probabilities summing to 1, got {p.tolist()}", path)
    for k in range(n):
        _check_values(f"log_weights.{k}", tensors[f"log_weights.{k}"], path)


def _check_values(name: str, log_weights, path) -> None:
    import torch

    if not log_weights.dtype.is_floating_point or log_weights.ndim != 1:
        raise _fail(f"tensor {name!r} must be a floating vector, got {log_weights.dtype} "
                    f"{tuple(log_weights.shape)}", path)
    lw = log_weights.detach().to(torch.float64).numpy()
    nan = np.isnan(lw)
    if nan.any():
        raise _fail(f"tensor {name!r} holds {int(nan.sum())} NaN log-weights (first at index "
                    f"{int(np.argmax(nan))})", path)
    high = lw > NORMALISATION_TOLERANCE
    if high.any():
        i = int(np.argmax(high))
        raise _fail(f"tensor {name!r} holds {int(high.sum())} log-weights above 0 (impossible: a weight is "
                    f"at most 1), e.g. {lw[i]:.6g} at index {i}", path)


def check_structure_size(params: dict, n_weights: int, path) -> None:
    """Refuse hyper-parameters whose structure cannot have ``n_weights`` weights (the length of
    the file's weight vectors) before it is built: an edited ``view_mixtures: 1000000`` would
    otherwise build an SPN of billions of nodes. The bound is a lower bound on the weights of
    a DGSM class structure: each of the ``n_views * n_view_components`` component sums has at
    least ``view_decomps * view_mixtures**2`` children (products of two or more sub-regions'
    mixtures), and the root at least ``place_decomps * place_mixtures**2``."""
    g = {k: params.get(k) for k in ("n_views", "n_view_components", "view_decomps", "view_mixtures",
                                     "place_decomps", "place_mixtures")}
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in g.values()):
        return  # the DGSM's own parameter check names the bad one
    least = (g["n_views"] * g["n_view_components"] * g["view_decomps"] * g["view_mixtures"] ** 2
             + g["place_decomps"] * g["place_mixtures"] ** 2)
    if least > n_weights:
        raise _fail(f"the DGSM config's params make a structure of at least {least} weights per class, but the "
                    f"file's weight vectors have {n_weights}", path)


def check_log_weights(name: str, log_weights, structure, path) -> None:
    """Check one class's log-weights against its structure: floating dtype, one per sum-node
    edge, no NaN or value above 0, and normalised per sum node."""
    import torch

    w = structure.n_weights
    if not log_weights.dtype.is_floating_point or tuple(log_weights.shape) != (w,):
        raise _fail(f"tensor {name!r} must be floating of shape ({w},) (its structure's sum-node edges), "
                    f"got {log_weights.dtype} {tuple(log_weights.shape)}", path)
    _check_values(name, log_weights, path)
    lw = log_weights.detach().to(torch.float64).numpy()
    ids = structure.weight_sum_ids()
    sums, seg = np.unique(ids, return_inverse=True)
    total = np.zeros(len(sums))
    np.add.at(total, seg, np.exp(lw))
    with np.errstate(divide="ignore"):
        off = np.abs(np.log(total))
    bad = ~(off <= NORMALISATION_TOLERANCE)
    if bad.any():
        k = int(np.argmax(bad))
        raise _fail(f"tensor {name!r}: the weights of {int(bad.sum())} sum nodes do not sum to 1 (node "
                    f"{int(sums[k])}: {total[k]:.6g})", path)


def torch_load_message(exc: BaseException) -> str:
    """A one-line reason why ``torch.load(weights_only=True)`` refused a file, without torch's
    advice to retry with ``weights_only=False`` (dashkb never unpickles objects)."""
    text = str(exc)
    if "Weights only load failed" in text or "weights_only" in text:
        return "the file holds Python objects other than plain tensors, which dashkb never unpickles"
    first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    return first[:300]


class DGSMFile:
    """The ``save`` and ``load`` of :class:`~dashkb.tbox.dgsm.DGSM` (see the module docstring);
    a part of the DGSM, not a class of its own."""

    def _config(self) -> dict:
        params = self.get_params()
        params["grid_shape"] = [int(v) for v in self.grid_shape]
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "params": params,
            "classes": [int(c) for c in self.classes_],
            "structure_seeds": self.structure_seeds_,
            "structure_digests": [s.structure.digest() for s in self.spns_],
            "n_weights": self.n_weights_,
            "training": [{"epochs": int(r.n_epochs), "converged": bool(r.converged),
                          "objective": [float(v) for v in r.objective]} for r in self.fit_results_],
            "fit_seconds": float(getattr(self, "fit_seconds_", 0.0)),
            "temperature": float(self.temperature_),
        }

    def save(self, path) -> None:
        """Write the fitted model as plain tensors plus a JSON config, in one file.

        The format is safetensors when the ``safetensors`` package is installed (the JSON in
        its metadata under ``"dgsm_config"``), else a ``torch.save`` dict of tensors (the JSON
        as a uint8 tensor ``"__config__"``), read back with ``torch.load(weights_only=True)``.
        Structures are not stored: they are regenerated from their seeds and checked against
        the stored digests, so a loaded model is bit-identical. The config records the SHA-256
        of the tensors (``weights_sha256``), checked by :meth:`load`.
        """
        import torch

        from dashkb.perception.io import atomic_write

        self._check_fitted()
        tensors = {
            "classes": torch.as_tensor(np.asarray(self.classes_, dtype=np.int64)),
            "class_prior": torch.as_tensor(np.asarray(self.class_prior_, dtype=np.float64)),
        }
        for k, s in enumerate(self.spns_):
            tensors[f"log_weights.{k}"] = s.log_weights.detach().clone().contiguous()
        config = self._config()
        config = json.dumps({**config, DIGEST_KEY: weights_digest(tensors, config)})
        try:
            from safetensors.torch import save as st_save
            data = st_save(tensors, metadata={"dgsm_config": config})
        except ImportError:
            import io

            buf = io.BytesIO()
            tensors["__config__"] = torch.frombuffer(bytearray(config.encode()), dtype=torch.uint8)
            torch.save(tensors, buf)
            data = buf.getvalue()
        atomic_write(path, lambda f: f.write(data))

    @classmethod
    def load(cls, path, *, temperature: float | None = None) -> DGSM:
        """Read a model written by :meth:`save` (never unpickles objects).

        Every field and tensor is checked first (see :mod:`dashkb.tbox.model_file`): a
        damaged or edited file is a FileFormatError naming the file and the field.
        ``temperature`` is ``temperature_`` for a file that holds none (written before the
        model file held it; e.g. the temperature its info recorded); default 1.
        """
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise FileFormatError(f"cannot read DGSM model: {e.strerror or e}", path=str(p)) from None
        tensors, config = cls._read_file(raw, p)
        if not isinstance(config, dict):
            raise FileFormatError(f"the DGSM config must be a JSON object, got {type(config).__name__}", path=str(p))
        check_digest(tensors, config, p)
        params = check_config(config, p, set(cls().get_params()))
        fitted_temperature = check_temperature(
            config if "temperature" in config or temperature is None else {**config, "temperature": temperature}, p)
        if config.get("format") != FORMAT_NAME or config.get("version") != FORMAT_VERSION:
            raise FileFormatError(
                f"not a {FORMAT_NAME} v{FORMAT_VERSION} model (format {config.get('format')!r}, "
                f"version {config.get('version')!r})", path=str(p))
        check_tensors(tensors, config, p)
        try:
            model = cls(**params)
            model._check_params()
        except (TypeError, ValueError) as e:
            raise FileFormatError(f"the DGSM config's params are invalid: {e}", path=str(p)) from None
        for k in range(len(config["classes"])):
            check_structure_size(model.get_params(), int(tensors[f"log_weights.{k}"].shape[0]), p)
        try:
            structures = [model._structure(int(seed)) for seed in config["structure_seeds"]]
        except (TypeError, ValueError, KeyError, IndexError, OverflowError, MemoryError) as e:
            raise FileFormatError(f"the DGSM config's params do not make a model: {type(e).__name__}: {e}",
                                  path=str(p)) from None
        from dashkb.tbox.engine import CompiledSPN, FitResult

        spns = []
        for k, (structure, seed, digest) in enumerate(zip(structures, config["structure_seeds"],
                                                          config["structure_digests"])):
            if structure.digest() != digest:
                raise FileFormatError(
                    f"class {k}: the structure regenerated from seed {seed} differs from the saved "
                    f"one (digest {structure.digest()[:12]} != {digest[:12]})", path=str(p))
            key = f"log_weights.{k}"
            check_log_weights(key, tensors[key], structure, p)
            spns.append(CompiledSPN(structure, log_weights=tensors[key], check=False))
        model.classes_ = tensors["classes"].numpy().copy()
        model.class_prior_ = tensors["class_prior"].numpy().copy()
        model.structure_seeds_ = [int(s) for s in config["structure_seeds"]]
        model.spns_ = spns
        model.n_weights_ = [s.n_weights for s in spns]
        model.n_features_in_ = model._n_cells
        try:
            model.fit_results_ = [FitResult(np.asarray(t["objective"], dtype=float), int(t["epochs"]),
                                            bool(t["converged"]), 0.0) for t in config.get("training", [])]
            model.fit_seconds_ = float(config.get("fit_seconds", 0.0))
        except (TypeError, ValueError, KeyError) as e:
            raise FileFormatError(f"the DGSM config's training record is malformed: {type(e).__name__}: {e}",
                                  path=str(p)) from None
        model.temperature_ = fitted_temperature
        return model

    @staticmethod
    def _read_file(raw: bytes, p: Path) -> tuple[dict, object]:
        """The tensors and the parsed JSON config of a model file's bytes."""
        import torch

        if raw[:2] == b"PK":
            import io

            try:
                tensors = torch.load(io.BytesIO(raw), weights_only=True)
            except Exception as e:  # noqa: BLE001 - any failure is a format error
                raise FileFormatError(f"not a DGSM model: {torch_load_message(e)}", path=str(p)) from None
            if not isinstance(tensors, dict) or not isinstance(tensors.get("__config__"), torch.Tensor):
                raise FileFormatError("not a DGSM model (no __config__ tensor)", path=str(p))
            config_text = bytes(tensors.pop("__config__").numpy().tobytes())
        else:
            try:
                from safetensors.torch import load as st_load
            except ImportError as e:
                raise FileFormatError("the model is a safetensors file and the safetensors "
                                      "package is not installed", path=str(p)) from e
            try:
                tensors = st_load(raw)
                header_len = int.from_bytes(raw[:8], "little")
                header = json.loads(raw[8:8 + header_len])
                config_text = header.get("__metadata__", {}).get("dgsm_config")
            except Exception as e:  # noqa: BLE001
                raise FileFormatError(f"not a DGSM model: {str(e).splitlines()[0] if str(e) else type(e).__name__}",
                                      path=str(p)) from None
            if not isinstance(config_text, str):
                raise FileFormatError("not a DGSM model (no dgsm_config metadata)", path=str(p))
        try:
            config = json.loads(config_text)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise FileFormatError(f"DGSM config is not JSON: {e}", path=str(p)) from None
        return tensors, config
