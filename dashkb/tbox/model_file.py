"""Checks of a DGSM model file's content (used by :meth:`dashkb.tbox.dgsm.DGSM.load`).

A model file holds plain tensors and a JSON config. Every field is checked before it is used,
so a damaged or hand-edited file is a :class:`~dashkb.errors.FileFormatError` naming the file
and the field, never a ``KeyError`` here or a NaN score later:

* the config is a JSON object with ``params`` (only the DGSM's hyper-parameters), ``classes``,
  ``structure_seeds`` and ``structure_digests`` (one per class);
* the tensors are exactly ``classes`` (int64, the config's classes), ``class_prior`` (float64,
  positive, summing to 1) and ``log_weights.K`` (floating, one per sum-node edge of class K's
  structure, no NaN, no value above 0, and each sum node's weights summing to 1);
* ``weights_sha256`` (written by every :meth:`~dashkb.tbox.dgsm.DGSM.save` since it exists)
  is the SHA-256 of the tensors and the rest of the config, checked first: a flipped byte in
  the weights or an edited config value is caught before anything is built. Files saved
  before it existed have no digest and pass on the checks above.
"""

from __future__ import annotations

import hashlib

import numpy as np

from dashkb.errors import FileFormatError

__all__ = ["weights_digest", "check_digest", "check_config", "check_tensors", "check_structure_size",
           "check_log_weights", "torch_load_message"]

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
