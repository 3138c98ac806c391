"""Fuzz targets shared by the hypothesis tests (``tests/test_fuzz.py``) and the longer seeded
campaign (``benchmarks/fuzz.py``): real inputs, mutations of them, and the one rule that every
reader and loader must keep: the outcome is a result or a :class:`~dashkb.errors.DashkbError`
with a message, never another exception.

A mutation is a tuple ``(op, position, payload)``: ``op`` names what is done, ``position`` (any
integer, taken modulo the input's length) where, and ``payload`` (bytes) with what. Hypothesis
draws lists of them (and shrinks them); the campaign draws them from a seeded numpy generator.

Inputs (each built once per folder, from the real data where it exists):

* ``carmen``: the first 400 lines of the aces CARMEN log (real), mutated by line and by byte;
* ``map``: a 96 x 96 crop of the Willow Garage map (real) as PGM + YAML; the YAML by field
  value, the image by byte;
* ``bag``: a ROS 1 bag, a ROS 2 sqlite3 bag and a lone MCAP file written with rosbags, mutated
  by byte (and the ROS 2 bag's metadata.yaml by line);
* ``model``: the shipped DGSM model file, mutated by byte, or by config field with its digest
  dropped (a file of the format before digests);
* ``kb``: a small saved knowledge base, one of its files mutated by byte or one array of its
  ``layers.npz`` replaced, with its checksums updated or not.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dashkb.errors import DashkbError

BYTE_OPS = ("flip", "set", "insert", "delete", "truncate", "duplicate")
LINE_OPS = ("token", "drop_token", "drop_line", "swap_lines", "garbage_line", "cut")

#: Values that break readers: numbers out of range or not numbers, empty text, other names.
NASTY_TOKENS = ("nan", "NaN", "inf", "-inf", "-1", "0", "1e308", "-1e308", "1e-300", "abc", "",
                "99999999999999999999", "0x10", "1,5", "FLASER", "ODOM", "#", "\u00fc", "-0", "1e",
                "3.", ".", "+", "--1", "1" * 400)
NASTY_YAML = ("'yes'", ".nan", "-.inf", ".inf", "1e-300", "1e300", "-1", "0", "1", "true", "null", "''",
              "[1, 2]", "[.nan, 0, 0]", "[0, 0, 0, 0]", "{a: 1}", "'x'", "[]", "!!binary aGVsbG8=",
              "[[1], 2, 3]", "0.5", "2", "-0.05", "m.pgm", "gone.png", "/dev/null", "'../../m.pgm'")


# ---------------------------------------------------------------------------------------------
# mutations
# ---------------------------------------------------------------------------------------------

def mutate_bytes(data: bytes, mutations) -> bytes:
    """Apply byte mutations (see the module docstring) in order."""
    b = bytearray(data)
    for op, pos, payload in mutations:
        n = len(b)
        i = pos % (n + 1)
        k = payload[0] if payload else 1
        if op == "flip" and n:
            b[i % n] ^= k or 0xFF
        elif op == "set" and n:
            j = i % n
            b[j:j + len(payload)] = payload[: n - j]
        elif op == "insert":
            b[i:i] = payload
        elif op == "delete":
            del b[i:i + 1 + k]
        elif op == "truncate":
            del b[i:]
        elif op == "duplicate":
            b[i:i] = b[i:i + 1 + 4 * k]
    return bytes(b)


def mutate_lines(text: str, mutations) -> str:
    """Apply line mutations: replace or drop a token, drop, swap or insert a line, or cut the
    text in the middle of a line."""
    lines = text.split("\n")
    for op, pos, payload in mutations:
        if not lines:
            lines = [""]
        li = pos % len(lines)
        k = payload[0] if payload else 0
        tok = lines[li].split(" ")
        if op == "token":
            tok[(pos // 7) % len(tok)] = NASTY_TOKENS[k % len(NASTY_TOKENS)]
            lines[li] = " ".join(tok)
        elif op == "drop_token" and tok:
            del tok[(pos // 7) % len(tok)]
            lines[li] = " ".join(tok)
        elif op == "drop_line":
            del lines[li]
        elif op == "swap_lines":
            lj = (li + 1 + k) % len(lines)
            lines[li], lines[lj] = lines[lj], lines[li]
        elif op == "garbage_line":
            lines.insert(li, payload.decode("latin-1"))
        elif op == "cut":
            joined = "\n".join(lines)
            return joined[: pos % (len(joined) + 1)]
    return "\n".join(lines)


def mutate_yaml(text: str, mutations) -> str:
    """Replace field values of a flat YAML mapping (or drop a field, or add one)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    for op, pos, payload in mutations:
        k = payload[0] if payload else 0
        if not lines:
            lines = ["image: m.pgm"]
        li = pos % len(lines)
        key = lines[li].partition(":")[0]
        if op in ("flip", "set", "token"):
            lines[li] = f"{key}: {NASTY_YAML[k % len(NASTY_YAML)]}"
        elif op in ("delete", "drop_line", "drop_token"):
            del lines[li]
        elif op in ("insert", "garbage_line"):
            lines.insert(li, payload.decode("latin-1"))
        else:
            lines.append(f"{key}: {NASTY_YAML[k % len(NASTY_YAML)]}")
    return "\n".join(lines) + "\n"


def random_mutations(rng: np.random.Generator, ops=BYTE_OPS, max_count: int = 4) -> list[tuple]:
    """Mutations drawn from a seeded generator (the campaign's counterpart of the strategies)."""
    out = []
    for _ in range(int(rng.integers(1, max_count + 1))):
        payload = rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8).tobytes()
        out.append((str(ops[int(rng.integers(len(ops)))]), int(rng.integers(0, 2**31)), payload))
    return out


# ---------------------------------------------------------------------------------------------
# the outcome rule
# ---------------------------------------------------------------------------------------------

@dataclass
class Outcome:
    kind: str                 # "ok", "error" (a DashkbError) or "crash" (anything else)
    error: str = ""           # the exception's class name
    message: str = ""
    traceback: str = ""


def outcome_of(run, *args) -> Outcome:
    """Run ``run(*args)`` and classify what happened."""
    import traceback
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run(*args)
    except DashkbError as exc:
        msg = str(exc)
        if not msg.strip():
            return Outcome("crash", type(exc).__name__, "a DashkbError without a message", traceback.format_exc())
        return Outcome("error", type(exc).__name__, msg)
    except Exception as exc:  # noqa: BLE001 - what the fuzzing looks for
        return Outcome("crash", type(exc).__name__, str(exc), traceback.format_exc())
    return Outcome("ok")


# ---------------------------------------------------------------------------------------------
# seed inputs
# ---------------------------------------------------------------------------------------------

def carmen_seed(data_dir: Path) -> str:
    lines = gzip.open(data_dir / "carmen-radish-corrected" / "aces-corrected.log.gz", "rt").read().splitlines()
    return "\n".join(lines[:400]) + "\n"


def map_seed(data_dir: Path) -> tuple[bytes, str]:
    from PIL import Image

    with Image.open(data_dir / "willow-garage-map" / "willow-full-0.05.pgm") as im:
        w, h = im.size
        crop = im.crop((w // 2 - 48, h // 2 - 48, w // 2 + 48, h // 2 + 48))
        buf = io.BytesIO()
        crop.save(buf, format="PPM")
    yaml = "image: m.pgm\nresolution: 0.05\norigin: [-2.4, -2.4, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n" \
           "free_thresh: 0.196\nmode: trinary\n"
    return buf.getvalue(), yaml


def bag_seeds(folder: Path) -> dict[str, Path]:
    """Three small bags (3 scans, 4 odometry messages each) written with rosbags' writers."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    out = {}
    for fmt in ("ros1", "sqlite3", "mcap"):
        ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.LATEST)
        T = ts.types
        path = folder / (f"seed-{fmt}.bag" if fmt == "ros1" else f"seed-{fmt}")
        if fmt == "ros1":
            writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            writer = Writer2(path, version=9, storage_plugin=plugin)

        def header(t, frame):
            stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
                return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
            return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

        with writer as w:
            scan_c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
            odom_c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
            ser = ts.serialize_ros1 if fmt == "ros1" else ts.serialize_cdr
            for i in range(4):
                t = 1.0 + 0.1 * i
                zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
                pose = T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.1 * i, y=0.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.05 * i),
                                                                  w=math.cos(0.05 * i)))
                odom = T["nav_msgs/msg/Odometry"](
                    header=header(t, "odom"), child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)))
                w.write(odom_c, int(t * 1e9), ser(odom, "nav_msgs/msg/Odometry"))
                if i < 3:
                    scan = T["sensor_msgs/msg/LaserScan"](
                        header=header(t + 0.05, "laser"), angle_min=-1.0, angle_max=1.0, angle_increment=0.5,
                        time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=10.0,
                        ranges=np.array([1.0, 2.0, np.inf, 3.0, 4.0], np.float32),
                        intensities=np.zeros(0, np.float32))
                    w.write(scan_c, int((t + 0.05) * 1e9), ser(scan, "sensor_msgs/msg/LaserScan"))
        out[fmt] = path
    (mcap,) = out["mcap"].glob("*.mcap")
    lone = folder / "seed-lone.mcap"
    shutil.copy(mcap, lone)
    out["lone-mcap"] = lone
    return out


def kb_seed(folder: Path) -> Path:
    """A small saved knowledge base: 5 places, 3 placeholders, 9 paths, grids and semantics."""
    from dashkb.abox.kb import KnowledgeBase

    kb = KnowledgeBase("fuzz")
    rng = np.random.default_rng(3)
    with kb.batch():
        ids = [kb.add_place((0.0, 0.0)), kb.add_place((0.8, 0.0)), kb.add_place((1.6, 0.0)),
               kb.add_place((0.0, 0.8)), kb.add_place((0.8, 0.8)), kb.add_placeholder((1.6, 0.8)),
               kb.add_placeholder((2.4, 0.0)), kb.add_placeholder((0.0, -0.8))]
        for a, b, p in [(0, 1, 0.9), (1, 2, 0.8), (0, 3, 0.95), (3, 4, 0.7), (4, 1, 0.6), (4, 5, 0.5),
                        (2, 6, 0.4), (0, 7, 0.3), (1, 5, 0.2)]:
            kb.add_path(ids[a], ids[b], p, travelled=(a, b) == (0, 1))
        kb.set_novelty_threshold(-600.0)
        for n in ids[:5]:
            kb.set_grid(n, rng.integers(0, 3, (56, 21), dtype=np.uint8))
            p = rng.dirichlet(np.ones(4))
            kb.set_semantics(n, p, float(rng.uniform(-900, -300)))
        kb.set_pose((0.0, 0.0, 0.0))
        kb.set_current_place(0)
    return kb.save(folder / "seed-kb")


# ---------------------------------------------------------------------------------------------
# runs (each consumes what a command would)
# ---------------------------------------------------------------------------------------------

def run_source(path: Path) -> None:
    from dashkb.perception.sources import open_source, summarize

    summarize(open_source(path))


def run_map(path: Path) -> None:
    from dashkb.perception.maps import load_map_yaml

    m = load_map_yaml(path)
    m.counts()


def run_model(path: Path) -> None:
    from dashkb.tbox.dgsm import DGSM

    DGSM.load(path)


def run_kb(path: Path) -> None:
    from dashkb.abox.kb import KnowledgeBase

    kb = KnowledgeBase.load(path)
    kb.query("novel_places")


def write_carmen_case(folder: Path, seed_text: str, mutations, as_bytes: bool) -> Path:
    path = folder / "case.log"
    if as_bytes:
        path.write_bytes(mutate_bytes(seed_text.encode(), mutations))
    else:
        path.write_text(mutate_lines(seed_text, mutations), encoding="utf-8", errors="surrogateescape")
    return path


def write_map_case(folder: Path, seed: tuple[bytes, str], yaml_mutations, image_mutations) -> Path:
    image, yaml = seed
    (folder / "m.pgm").write_bytes(mutate_bytes(image, image_mutations))
    path = folder / "m.yaml"
    path.write_bytes(mutate_yaml(yaml, yaml_mutations).encode("utf-8", "surrogateescape"))
    return path


def write_bag_case(folder: Path, seed: Path, mutations, *, metadata: bool = False) -> Path:
    """A copy of a seed bag with one of its files mutated (the storage file, or metadata.yaml)."""
    case = folder / ("case.bag" if seed.suffix == ".bag" else "case.mcap" if seed.suffix == ".mcap" else "case")
    if case.is_dir():
        shutil.rmtree(case)
    elif case.exists():
        case.unlink()
    if seed.is_dir():
        shutil.copytree(seed, case)
        if metadata:
            f = case / "metadata.yaml"
            f.write_bytes(mutate_lines(f.read_text(), mutations).encode("utf-8", "surrogateescape"))
            return case
        (storage,) = [p for p in case.iterdir() if p.name != "metadata.yaml"]
        storage.write_bytes(mutate_bytes(storage.read_bytes(), mutations))
        return case
    case.write_bytes(mutate_bytes(seed.read_bytes(), mutations))
    return case


def write_model_case(folder: Path, seed: Path, mutations, *, config_edit: bool = False) -> Path:
    """The model file mutated by byte, or (``config_edit``) with config values replaced and the
    digest dropped (the checks then see the edited values)."""
    import torch

    path = folder / "case.dgsm"
    raw = seed.read_bytes()
    if not config_edit:
        path.write_bytes(mutate_bytes(raw, mutations))
        return path
    tensors = torch.load(io.BytesIO(raw), weights_only=True)
    config = json.loads(bytes(tensors.pop("__config__").numpy().tobytes()))
    config.pop("weights_sha256", None)
    text = mutate_yaml_json(config, mutations)
    tensors["__config__"] = torch.frombuffer(bytearray(text.encode("utf-8", "surrogateescape")), dtype=torch.uint8)
    buf = io.BytesIO()
    torch.save(tensors, buf)
    path.write_bytes(buf.getvalue())
    return path


_JSON_VALUES = (None, True, -1, 0, 1, 2, 10**9, 0.5, -0.5, float("nan"), float("inf"), "", "x", [], [1, 2],
                {"a": 1}, [[56, 21]], [56], [0, 21], [56, 21], "hard_em", "state")


def mutate_yaml_json(config: dict, mutations) -> str:
    """Replace, drop or add fields of a JSON config (top level and ``params``); returns its text."""
    cfg = json.loads(json.dumps(config))
    for op, pos, payload in mutations:
        k = payload[0] if payload else 0
        target = cfg["params"] if (pos % 2 and isinstance(cfg.get("params"), dict)) else cfg
        keys = sorted(target) or ["params"]
        key = keys[(pos // 2) % len(keys)]
        if op in ("delete", "drop_line", "drop_token"):
            target.pop(key, None)
        elif op in ("insert", "garbage_line"):
            target[payload.decode("latin-1") or "extra"] = _JSON_VALUES[k % len(_JSON_VALUES)]
        else:
            target[key] = _JSON_VALUES[k % len(_JSON_VALUES)]
    return json.dumps(cfg)


_KB_FILES = ("manifest.json", "layers.npz", "abox.nt")


def write_kb_case(folder: Path, seed: Path, mutations, *, file_index: int, fix_checksums: bool,
                  array_edit: int | None = None) -> Path:
    """A copy of the seed knowledge base with one file mutated by byte, or (``array_edit``) one
    array of layers.npz replaced; with ``fix_checksums`` the manifest's checksums then match."""
    import hashlib

    case = folder / "case-kb"
    if case.exists():
        shutil.rmtree(case)
    shutil.copytree(seed, case)
    if array_edit is not None:
        with np.load(case / "layers.npz") as z:
            a = {k: z[k] for k in z.files}
        names = sorted(a)
        name = names[array_edit % len(names)]
        a[name] = _edited_array(a[name], array_edit // len(names))
        buf = io.BytesIO()
        np.savez_compressed(buf, **a)
        (case / "layers.npz").write_bytes(buf.getvalue())
    else:
        f = case / _KB_FILES[file_index % len(_KB_FILES)]
        f.write_bytes(mutate_bytes(f.read_bytes(), mutations))
    if fix_checksums:
        mpath = case / "manifest.json"
        try:
            m = json.loads(mpath.read_text())
            for name in ("layers.npz", "abox.nt"):
                m["files"][name]["sha256"] = hashlib.sha256((case / name).read_bytes()).hexdigest()
            mpath.write_text(json.dumps(m))
        except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
            pass  # the manifest itself was damaged: leave it as it is
    return case


def _edited_array(a: np.ndarray, how: int) -> np.ndarray:
    how %= 9
    if how == 0:
        return a[:0]
    if how == 1:
        return a.astype(np.float64) * 1e300 if a.dtype.kind in "iufb" else a
    if how == 2:
        return np.full(a.shape, np.nan)
    if how == 3:
        return a.reshape(-1)
    if how == 4:
        return -a.astype(np.int64) - 5 if a.dtype.kind in "iub" else -a
    if how == 5:
        return np.concatenate([a, a]) if a.ndim else a
    if how == 6:
        return np.array("text")
    if how == 7:
        return a.astype(np.uint8) + 99 if a.dtype.kind in "iufb" else a
    return a.T.copy() if a.ndim > 1 else a[::-1].copy()
