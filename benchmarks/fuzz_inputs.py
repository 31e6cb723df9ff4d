"""Fuzz imupose's readers with seeded mutations of valid files: no traceback, no code run.

    python benchmarks/fuzz_inputs.py                    # 12 000 inputs (750 per format)
    python benchmarks/fuzz_inputs.py --inputs 600 --seed 3 --save-failures fuzz-failures/

Each format starts from a valid file written by imupose's own writers (or a shipped
asset); every input is that file after 1-3 seeded mutations: byte-level ones (bit
flips, deleted/duplicated spans, truncation, junk tokens, numbers replaced by extremes
such as ``nan``, ``1e400`` or a 5000-digit integer) and structure-level ones (a JSON/YAML
value replaced by an extreme scalar, a wrong type, an unknown key, a key deleted, a list
nested 10-100 000 levels deep; an npz array with another dtype or shape, NaN/inf
entries, a header declaring a 23 TiB array, an object array; a pickle with wrong values).
A share of the inputs are attacks: a pickled ``__reduce__`` / a YAML ``!!python`` tag /
an object array in an npz, each of which would create a marker file if it ran.

Each input is read by the format's documented reader (``load_bundle``,
``read_calibration``, ``load_config``, ``read_imu_file``, ``read_xsens_sensors``,
``read_vicon_positions``, ``load_motion`` for BVH, ``read_h36m_frames`` for H36M-Toolbox
annotations, ...);
every ``--cli-every``-th bundle and calibration also goes through the command line
(``imupose estimate`` over an existing output file / ``imupose video``). Outcomes:

* accepted: the reader returned (and its result passed a sanity check);
* clean error: an :class:`imupose.errors.ImuposeError` (and, on the command line, exit 2
  with one stderr line);
* traceback: anything else, a run over ``--timeout`` seconds, or a reader that prints to
  stderr -- the run fails;
* code executed: the marker file appeared -- the run fails;
* output lost: ``estimate`` failed yet its existing output changed, or the input
  bundle changed -- the run fails.

Prints one row per format and a total; exits 1 if any traceback, code execution or lost
output was seen. ``tests/test_fuzz_inputs.py`` runs the same loop with a small count.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pickle
import random
import re
import signal
import sys
import tempfile
import time
import traceback
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from imupose.errors import ImuposeError

ROOT = Path(__file__).resolve().parents[1]
EXTREMES = ["nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "0", "-0", "-1", "1",
            "2.5", "1e-320", "99999999999999999999", "9" * 5000, "1e38", "-3", "", "null",
            "true", '"x"', "[]", "{}"]
JUNK = ["[", "]", "{", "}", '"', ",", ":", "\n", "\t", "\x00", "<", ">", "</", "&", "!", "#",
        "'", "\\", "1e999", "NaN", "-", ".", "  ", "\xff", "\u2028", "!!python/none", "*a",
        "&a", "%", "<!ENTITY x 'y'>"]
MARKER_NAME = "CODE-EXECUTED"


# --------------------------------------------------------------------------- attacks


class _Payload:
    """Unpickling this creates the marker file (what a malicious pickle would do)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _pickle_attack(marker: str, wrap) -> bytes:
    return pickle.dumps(wrap(_Payload(marker)))


def _yaml_attack(marker: str) -> bytes:
    return (f"model: !!python/object/apply:builtins.open ['{marker}', 'w']\n"
            f"steps: !!python/object/apply:os.system ['touch {marker}']\n").encode()


def _npz_attack(marker: str, arrays: dict) -> bytes:
    obj = np.empty(1, dtype=object)
    obj[0] = _Payload(marker)
    buf = io.BytesIO()
    target = random.choice(sorted(arrays))
    np.savez(buf, **{**arrays, target: obj})
    return buf.getvalue()


# --------------------------------------------------------------------------- mutations


def _numbers(text: str) -> list[re.Match]:
    return list(re.finditer(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?", text))


def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    """One byte-level mutation."""
    b = bytearray(data)
    op = rng.randrange(8)
    n = len(b)
    if n == 0:
        return bytes(rng.choice(JUNK).encode("utf-8", "surrogatepass"))
    i, j = sorted(rng.randrange(n + 1) for _ in range(2))
    if op == 0:  # flip a few bits
        for _ in range(rng.randint(1, 8)):
            k = rng.randrange(n)
            b[k] ^= 1 << rng.randrange(8)
        return bytes(b)
    if op == 1:
        return bytes(b[:i] + b[j:])  # delete a span
    if op == 2:
        return bytes(b[:j] + b[i:j] + b[j:])  # duplicate a span
    if op == 3:
        return bytes(b[:rng.randrange(n + 1)])  # truncate
    if op == 4:  # insert junk
        return bytes(b[:i]) + rng.choice(JUNK).encode("utf-8") * rng.randint(1, 50) + bytes(b[i:])
    if op == 5:  # replace a number by an extreme
        text = data.decode("utf-8", errors="surrogateescape")
        nums = _numbers(text)
        if nums:
            m = rng.choice(nums)
            text = text[:m.start()] + rng.choice(EXTREMES) + text[m.end():]
            return text.encode("utf-8", errors="surrogateescape")
        return bytes(b[:i]) + b"nan" + bytes(b[i:])
    if op == 6:  # swap two lines
        lines = data.split(b"\n")
        if len(lines) > 1:
            a, c = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[a], lines[c] = lines[c], lines[a]
        return b"\n".join(lines)
    depth = rng.choice([10, 100, 1000, 100_000])  # op 7: deep nesting at a random spot
    return bytes(b[:i]) + b"[" * depth + b"]" * depth + bytes(b[i:])


def _extreme_value(rng: random.Random):
    return rng.choice([float("nan"), float("inf"), -1, 0, -0.0, 2.5, 1e308, 1e-320, 10**30,
                       -(10**30), "", "nope", None, True, False, [], {}, [[1, 2], [3]],
                       {"unknown": 1}, [float("nan")] * 3, list(range(50)), "1e2", 1e2])


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:20]):
            yield from _paths(v, prefix + (i,))


def mutate_tree(doc, rng: random.Random):
    """One structure-level mutation of a JSON/YAML document (returns the new document)."""
    paths = list(_paths(doc))
    path = rng.choice(paths)
    if not path:
        return rng.choice([[doc], _extreme_value(rng), {"cameras": doc}])
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    value = parent[key]
    op = rng.randrange(7)
    if op == 0 and isinstance(parent, dict):
        del parent[key]
    elif op == 1 and isinstance(parent, dict):
        parent[key + "_typo" if isinstance(key, str) else "typo"] = value
        del parent[key]
    elif op == 2:
        parent[key] = [value]
    elif op == 3 and isinstance(value, list) and value:
        parent[key] = value[0] if rng.random() < 0.5 else value[:-1]
    elif op == 4 and isinstance(value, list):
        parent[key] = value + value[:1]
    elif op == 5:
        nested = 1
        for _ in range(rng.choice([5, 50, 200])):
            nested = [nested]
        parent[key] = nested
    else:
        parent[key] = _extreme_value(rng)
    return doc


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _npz_arrays(data: bytes) -> dict:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _declare_huge(data: bytes, rng: random.Random) -> bytes:
    """Rewrite one member's .npy header to declare a 23 TiB array (same stored bytes)."""
    src = zipfile.ZipFile(io.BytesIO(data))
    names = src.namelist()
    victim = rng.choice(names)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for name in names:
            raw = src.read(name)
            if name == victim:
                arr = np.load(io.BytesIO(raw), allow_pickle=False)
                header = io.BytesIO()
                shape = (1 << 20, 1 << 20, 3 * (1 << 3))[:max(arr.ndim, 1)]
                np.lib.format.write_array_header_1_0(
                    header, {"descr": np.lib.format.dtype_to_descr(arr.dtype),
                             "fortran_order": False, "shape": shape})
                raw = np.lib.format.MAGIC_PREFIX + b"\x01\x00" + header.getvalue()[8:] \
                    + arr.tobytes()
            dst.writestr(name, raw)
    return out.getvalue()


def mutate_npz(data: bytes, rng: random.Random) -> bytes:
    """One array-level mutation of an .npz (or a byte-level one of the archive)."""
    op = rng.randrange(10)
    try:
        if op == 1:
            return _declare_huge(data, rng)
        arrays = _npz_arrays(data) if op else None
    except Exception:  # an earlier mutation broke the archive: mutate its bytes
        arrays = None
    if not arrays:
        return mutate_bytes(data, rng)
    key = rng.choice(sorted(arrays))
    a = arrays[key]
    if op == 2:
        del arrays[key]
    elif op == 3:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # NaN -> int casts: the point of the mutation
            arrays[key] = a.astype(rng.choice([np.int8, np.int64, np.float16, np.complex64, bool,
                                               "U3", np.uint8]), copy=True) \
                if a.dtype.kind != "U" else np.zeros(3)
    elif op == 4 and a.ndim:
        arrays[key] = np.take(a, range(max(a.shape[0] - rng.randint(1, 2), 0)), axis=0) \
            if rng.random() < 0.5 else np.swapaxes(a, 0, -1)
    elif op == 5:
        arrays[key] = a[None] if rng.random() < 0.5 else a.reshape(-1)
    elif op == 6 and a.dtype.kind == "f" and a.size:
        b = a.copy()
        flat = b.reshape(-1)
        with np.errstate(all="ignore"):  # 1e38 into float16 overflows: the point of it
            for _ in range(rng.randint(1, 5)):
                flat[rng.randrange(flat.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e38,
                                                             -1e38, 0.0, 1e300])
        arrays[key] = b
    elif op == 7:
        arrays[key] = rng.choice([np.array(1.0), np.zeros((0,)), np.zeros((0, 3)),
                                  np.array("text"), np.full(a.shape, 1e300)
                                  if a.dtype.kind == "f" else np.zeros(2)])
    elif op == 8:
        arrays[key + "_extra" if rng.random() < 0.5 else key] = np.arange(rng.randint(0, 9))
    else:
        other = rng.choice(sorted(arrays))
        arrays[key], arrays[other] = arrays[other], arrays[key]
    return _npz_bytes(arrays)


# --------------------------------------------------------------------------- formats


@dataclass
class Format:
    """A file format: a valid seed, its reader and how inputs are mutated.

    ``kind`` picks the structure-level mutations: "json", "yaml", "npz", "pickle" or
    "text" (byte-level only). ``check`` raises AssertionError on an accepted result that
    is not sane (e.g. a non-finite camera).
    """

    name: str
    filename: str
    seed: bytes
    read: Callable[[Path], object]
    kind: str
    check: Callable[[object], None] = lambda result: None
    attack: Callable[[str], bytes] | None = None
    cli: Callable[[Path, Path], list[str]] | None = None
    stats: dict = field(default_factory=lambda: {"inputs": 0, "accepted": 0, "clean": 0,
                                                 "traceback": 0, "code": 0, "lost": 0,
                                                 "cli": 0})

    def mutate(self, data: bytes, rng: random.Random) -> bytes:
        if self.kind == "npz":
            return mutate_npz(data, rng)
        # Structure-level mutations parse the input first; a pickle only when it is the
        # pristine seed (unpickling a mutated pickle here could run what it names).
        structured = self.kind in ("json", "yaml") or (self.kind == "pickle" and data == self.seed)
        if structured and rng.random() < 0.6:
            try:
                if self.kind == "json":
                    return json.dumps(mutate_tree(json.loads(data), rng)).encode()
                if self.kind == "yaml":
                    return yaml.safe_dump(mutate_tree(yaml.safe_load(data), rng)).encode()
                doc = _pickle_tree(pickle.loads(data))  # noqa: S301 - our own seed
                return pickle.dumps(_unlist(mutate_tree(doc, rng)))
            except Exception:  # an earlier mutation broke the syntax: mutate the bytes
                pass
        return mutate_bytes(data, rng)


def _pickle_tree(obj):
    """A pickled seed as JSON-like lists/dicts with str keys (arrays, tuples marked)."""
    if isinstance(obj, dict):
        return {repr(k) if not isinstance(k, str) else k: _pickle_tree(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return {"__tuple__": [_pickle_tree(v) for v in obj]}
    if isinstance(obj, list):
        return [_pickle_tree(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return {"__array__": obj.tolist()}
    return obj


def _unlist(obj):
    """Inverse of :func:`_pickle_tree` (tuple keys restored, arrays rebuilt)."""
    if isinstance(obj, dict):
        if set(obj) == {"__tuple__"} and isinstance(obj["__tuple__"], list):
            return tuple(_unlist(v) for v in obj["__tuple__"])
        if set(obj) == {"__array__"}:
            try:
                return np.array(obj["__array__"], dtype=float)
            except (TypeError, ValueError):
                return obj["__array__"]
        out = {}
        for k, v in obj.items():
            try:
                key = eval(k, {"__builtins__": {}}) if k.startswith("(") else k  # noqa: S307
            except Exception:
                key = k
            out[key] = _unlist(v)
        return out
    if isinstance(obj, list):
        return [_unlist(v) for v in obj]
    return obj


def _check_cameras(rig) -> None:
    assert rig.num_views >= 1
    for a in (rig.K, rig.R, rig.t, rig.dist):
        assert np.all(np.isfinite(a)), "an accepted rig with non-finite values"


def _check_bundle(b) -> None:
    assert np.all(np.isfinite(b.heatmaps)) and np.all(np.isfinite(b.K))


def build_formats(work: Path) -> list[Format]:
    """The valid seed of every format (written into ``work``) and its reader."""
    from imupose.datasets.totalcapture import read_imu_calibration, read_xsens_sensors
    from imupose.formats import load_bundle, save_bundle
    from imupose.formats.calibration import read_calibration, save_rig, write_totalcapture_cal
    from imupose.psm import load_limb_lengths, save_limb_lengths
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic import clean_bundle, h36m_cameras, ring_rig, toy_poses
    from imupose.training import load_config
    from imupose.video import read_imu_file

    work.mkdir(parents=True, exist_ok=True)
    assets = resources.files("imupose") / "assets"
    cams = h36m_cameras("S9")
    formats = []

    def seed_of(name: str, write: Callable[[Path], None]) -> bytes:
        p = work / ("seed-" + name)
        write(p)
        return p.read_bytes()

    poses = toy_poses(TOTALCAPTURE16, 2, seed=1)
    bundle = clean_bundle(TOTALCAPTURE16, poses, cams, (16, 16), 1.0)
    formats.append(Format(
        "bundle-npz", "bundle.npz", seed_of("bundle.npz", lambda p: save_bundle(p, bundle)),
        load_bundle, "npz", _check_bundle,
        attack=lambda m: _npz_attack(m, bundle.to_arrays()),
        cli=lambda p, out: ["estimate", str(p), "-o", str(out), "--no-progress"]))

    def calibration(name, filename, seed, kind, attack=None, **kw):
        formats.append(Format(name, filename, seed, lambda p: read_calibration(p, **kw), kind,
                              _check_cameras, attack=attack,
                              cli=lambda p, out: ["video", str(p), str(out / "cam01.mp4"),
                                                  "-o", str(out), "--no-progress"]))

    calibration("rig-json", "rig.json", seed_of("rig.json", lambda p: save_rig(p, cams)), "json")
    h36m = json.loads((assets / "cameras" / "h36m-camera-parameters.json").read_text())
    h36m = {"intrinsics": h36m["intrinsics"], "extrinsics": {"S9": h36m["extrinsics"]["S9"]}}
    calibration("h36m-json", "cameras.json", json.dumps(h36m).encode(), "json")
    ring = ring_rig(3, dist=np.array([-0.3, 0.1, 1e-4, -2e-4, 0.02]))
    panoptic = {"cameras": [
        {"name": f"00_0{i}", "type": "hd", "resolution": [1920, 1080], "K": c.K.tolist(),
         "distCoef": c.dist.tolist(), "R": c.R.tolist(), "t": (c.t[:, None] / 10).tolist()}
        for i, c in enumerate(ring)]}
    calibration("panoptic-json", "calibration_x.json", json.dumps(panoptic).encode(), "json")
    calibration("totalcapture-cal", "calibration.cal",
                seed_of("calibration.cal", lambda p: write_totalcapture_cal(p, ring)), "text")
    calibration("qualisys-qca", "Calib.qca.txt",
                (assets / "calibration" / "pose2sim-demo.qca.txt").read_bytes(), "text")
    toolbox = {}
    for idx, cid in enumerate(h36m["intrinsics"], start=1):
        intr, extr = h36m["intrinsics"][cid], h36m["extrinsics"]["S9"][cid]
        R, K = np.asarray(extr["R"]), np.asarray(intr["calibration_matrix"])
        k1, k2, p1, p2, k3 = intr["distortion"]
        toolbox[(9, idx)] = {"R": R, "T": -R.T @ np.asarray(extr["t"]), "fx": K[0, 0],
                             "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
                             "k": np.array([[k1], [k2], [k3]]), "p": np.array([[p1], [p2]]),
                             "name": cid}
    calibration("h36m-pkl", "camera_data.pkl", pickle.dumps(toolbox), "pickle",
                attack=lambda m: _pickle_attack(m, lambda x: {(9, 1): x}))

    config = (ROOT / "configs" / "orn_small.yaml")
    formats.append(Format("train-yaml", "config.yaml", config.read_bytes(), load_config, "yaml",
                          attack=_yaml_attack))

    T = 4
    dirs = np.tile(np.array([0.0, 0.0, 1.0]), (T, len(TOTALCAPTURE16.imu_limbs), 1))
    imu_doc = {"limb_dirs": dirs.tolist(), "frame_ids": list(range(T))}
    frames = np.arange(T)
    formats.append(Format("imu-json", "imu.json", json.dumps(imu_doc).encode(),
                          lambda p: read_imu_file(p, TOTALCAPTURE16, frames), "json"))
    formats.append(Format("imu-npz", "imu.npz",
                          _npz_bytes({"limb_dirs": dirs, "frame_ids": frames}),
                          lambda p: read_imu_file(p, TOTALCAPTURE16, frames), "npz",
                          attack=lambda m: _npz_attack(m, {"limb_dirs": dirs})))
    from imupose.datasets.totalcapture import XSENS_SENSORS

    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, len(XSENS_SENSORS), 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    lines = [f"{len(XSENS_SENSORS)}\t3"]
    for f in range(3):
        lines.append(str(f + 1))
        for s, name in enumerate(XSENS_SENSORS):
            lines.append(name + "\t" + "\t".join(f"{v:.9f}" for v in [*q[f, s], 0.1, 9.8, 0.2]))
    formats.append(Format("xsens-sensors", "s1_acting1_Xsens.sensors",
                          ("\n".join(lines) + "\n").encode(), read_xsens_sensors, "text"))
    calib = [str(len(XSENS_SENSORS))] + [f"{n} {x:.9f} {y:.9f} {z:.9f} {w:.9f}"
                                         for n, (w, x, y, z) in zip(XSENS_SENSORS, q[0])]
    formats.append(Format("imu-calib-txt", "s1_acting1_calib_imu_ref.txt",
                          ("\n".join(calib) + "\n").encode(), read_imu_calibration, "text"))
    lengths = np.linspace(100, 450, TOTALCAPTURE16.num_joints - 1)
    formats.append(Format(
        "limb-lengths-json", "limb_lengths.json",
        seed_of("limbs.json", lambda p: save_limb_lengths(p, TOTALCAPTURE16, lengths)),
        lambda p: load_limb_lengths(p, TOTALCAPTURE16), "json"))
    from imupose.datasets.totalcapture import VICON_JOINTS, read_vicon_positions

    vicon = rng.normal(scale=20.0, size=(3, len(VICON_JOINTS), 3))  # inches
    rows = ["\t".join(VICON_JOINTS)] + ["\t".join(" ".join(f"{v:.6f}" for v in p) for p in f)
                                         for f in vicon]
    formats.append(Format("vicon-positions", "gt_skel_gbl_pos.txt",
                          ("\n".join(rows) + "\n").encode(), read_vicon_positions, "text"))
    from imupose.datasets import read_h36m_frames
    from imupose.skeleton import H36M17

    entries = []
    for frame, pose in enumerate(toy_poses(H36M17, 2, seed=2)):
        for cid, c in enumerate(cams):
            x_cam = pose @ c.R.T + c.t
            uv = x_cam[:, :2] / x_cam[:, 2:] * c.K[0, 0] + c.K[:2, 2]
            entries.append({
                "subject": 9, "action": 2, "subaction": 1, "image_id": frame, "camera_id": cid,
                "image": f"s_09_act_02_subact_01_ca_0{cid + 1}/{frame:06d}.jpg",
                "camera": {"R": c.R, "T": (-c.R.T @ c.t)[:, None], "fx": c.K[0, 0],
                           "fy": c.K[1, 1], "cx": c.K[0, 2], "cy": c.K[1, 2],
                           "k": c.dist[[0, 1, 4]][:, None], "p": c.dist[2:4][:, None],
                           "name": c.name},
                "joints_2d": uv, "joints_vis": np.ones((17, 3)), "joints_3d_camera": x_cam,
                "center": uv.mean(0), "scale": np.array([2.0, 2.0])})
    formats.append(Format("h36m-annot-pkl", "h36m_validation.pkl", pickle.dumps(entries),
                          lambda p: read_h36m_frames(p, None), "pickle",
                          attack=lambda m: _pickle_attack(m, lambda x: [x])))
    from imupose.formats import load_motion

    bvh = (assets / "mocap" / "002_03.bvh").read_text().splitlines()
    top = next(i for i, ln in enumerate(bvh) if ln.startswith("Frame Time"))
    bvh = bvh[:top - 1] + ["Frames: 6"] + bvh[top:top + 7]  # the T-pose frame + 6 frames
    formats.append(Format("bvh", "clip.bvh", ("\n".join(bvh) + "\n").encode(), load_motion,
                          "text"))
    for f in formats:  # every seed must be accepted, or the fuzzing proves nothing
        path = work / f.filename
        path.write_bytes(f.seed)
        f.check(f.read(path))
    return formats


# --------------------------------------------------------------------------- the loop


class _Timeout(BaseException):
    """Raised by the alarm: not an Exception, so no reader can swallow it."""


def _on_alarm(signum, frame):
    raise _Timeout


def _run_cli(argv: list[str]) -> tuple[int, str]:
    from imupose.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    return rc, err.getvalue()


@dataclass
class Failure:
    format: str
    what: str
    detail: str
    input_file: str | None = None


def fuzz(total: int, seed: int = 0, cli_every: int = 20, timeout_s: float = 20.0,
         work: Path | None = None, save_failures: Path | None = None,
         attack_every: int = 25, progress: bool = False) -> tuple[list[Format], list[Failure]]:
    """Run ``total`` mutated inputs round-robin over the formats (module doc)."""
    tmp = tempfile.TemporaryDirectory(prefix="imupose-fuzz-") if work is None else None
    work = Path(tmp.name) if tmp is not None else Path(work)
    formats = build_formats(work / "seeds")
    marker = str(work / MARKER_NAME)
    rng = random.Random(seed)
    failures: list[Failure] = []
    old = signal.signal(signal.SIGALRM, _on_alarm)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="fuzz", unit="input", disable=None)  # tty only
    try:
        for n in range(total):
            f = formats[n % len(formats)]
            if f.attack is not None and rng.randrange(attack_every) == 0:
                data = f.attack(marker)
            else:
                data = f.seed
                for _ in range(rng.choice([1, 1, 1, 2, 3])):
                    data = f.mutate(data, rng)
            _one(f, data, work, marker, n, failures, cli_every, timeout_s, save_failures)
            if bar is not None:
                bar.update(1)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        if bar is not None:
            bar.close()
        if tmp is not None:
            tmp.cleanup()
    return formats, failures


def _one(f: Format, data: bytes, work: Path, marker: str, n: int, failures: list,
         cli_every: int, timeout_s: float, save_failures: Path | None) -> None:
    case = work / f"case-{n % 4}"
    case.mkdir(exist_ok=True)
    path = case / f.filename
    path.write_bytes(data)
    f.stats["inputs"] += 1

    def fail(what: str, detail: str) -> None:
        saved = None
        if save_failures is not None:
            save_failures.mkdir(parents=True, exist_ok=True)
            saved = str(save_failures / f"{f.name}-{n}-{f.filename}")
            Path(saved).write_bytes(data)
        failures.append(Failure(f.name, what, detail, saved))

    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    noise = io.StringIO()
    try:
        with warnings.catch_warnings(), contextlib.redirect_stderr(noise):
            warnings.simplefilter("ignore")
            result = f.read(path)
        f.check(result)
        f.stats["accepted"] += 1
    except ImuposeError:
        f.stats["clean"] += 1
    except _Timeout:
        f.stats["traceback"] += 1
        fail("timeout", f"reader ran over {timeout_s} s")
    except Exception as e:
        f.stats["traceback"] += 1
        tb = traceback.extract_tb(e.__traceback__)[-1]
        fail("traceback", f"{type(e).__name__}: {str(e)[:200]} at {tb.filename}:{tb.lineno}")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    if noise.getvalue().strip():  # a reader must not print (the CLI promises one line)
        f.stats["traceback"] += 1
        fail("stderr", f"the reader printed {noise.getvalue().strip()[:200]!r}")
    if f.cli is not None and f.stats["inputs"] % cli_every == 0:
        _cli_case(f, path, data, case, failures, fail, timeout_s)
    if os.path.exists(marker):
        f.stats["code"] += 1
        fail("code executed", "the marker file was created while reading")
        os.remove(marker)


def _cli_case(f: Format, path: Path, data: bytes, case: Path, failures, fail,
              timeout_s: float) -> None:
    """The input through the command line: exit 0 or 2 with one line; nothing lost."""
    out = case / "out"
    if f.name == "bundle-npz":
        out = case / "previous-result.npz"
        out.write_bytes(b"a previous result that must survive a failed run")
    else:
        out.mkdir(exist_ok=True)
    before = out.read_bytes() if out.is_file() else None
    f.stats["cli"] += 1
    signal.setitimer(signal.ITIMER_REAL, timeout_s * 3)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rc, err = _run_cli(f.cli(path, out))
    except _Timeout:
        f.stats["traceback"] += 1
        fail("timeout", "command line ran over its limit")
        return
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if rc not in (0, 2) or (rc == 2 and (len(lines) != 1 or "internal error" in err)):
        f.stats["traceback"] += 1
        fail("cli", f"exit {rc}, stderr {err[-300:]!r}")
    if path.read_bytes() != data:
        f.stats["lost"] += 1
        fail("output lost", "the input file changed")
    if before is not None:
        after = out.read_bytes() if out.is_file() else None
        if rc != 0 and after != before:
            f.stats["lost"] += 1
            fail("output lost", "a failed run changed the existing output")
        if rc == 0:
            with np.load(out, allow_pickle=False) as z:
                if "poses_3d" not in z.files:
                    f.stats["lost"] += 1
                    fail("output lost", "exit 0 but the output has no poses_3d")


def table(formats: list[Format]) -> str:
    head = (f"{'format':<18} {'inputs':>7} {'accepted':>9} {'clean errors':>13} "
            f"{'tracebacks':>11} {'code run':>9} {'lost':>5} {'via CLI':>8}")
    rows = [head, "-" * len(head)]
    tot = {k: 0 for k in formats[0].stats}
    for f in formats:
        s = f.stats
        for k in tot:
            tot[k] += s[k]
        rows.append(f"{f.name:<18} {s['inputs']:>7} {s['accepted']:>9} {s['clean']:>13} "
                    f"{s['traceback']:>11} {s['code']:>9} {s['lost']:>5} {s['cli']:>8}")
    rows.append("-" * len(head))
    rows.append(f"{'total':<18} {tot['inputs']:>7} {tot['accepted']:>9} {tot['clean']:>13} "
                f"{tot['traceback']:>11} {tot['code']:>9} {tot['lost']:>5} {tot['cli']:>8}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=12_000, help="inputs in total (12000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cli-every", type=int, default=20,
                        help="every N-th bundle/calibration input also via the CLI (20)")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds per input (20)")
    parser.add_argument("--save-failures", type=Path, default=None, metavar="DIR")
    parser.add_argument("--quick", action="store_true",
                        help="CI size: 320 inputs (20 per format), every 10th through the CLI")
    args = parser.parse_args(argv)
    if args.quick:
        args.inputs, args.cli_every = 320, 10
    t0 = time.perf_counter()
    formats, failures = fuzz(args.inputs, args.seed, args.cli_every, args.timeout,
                             save_failures=args.save_failures, progress=True)
    print(f"fuzz_inputs: {args.inputs} inputs, seed {args.seed}, "
          f"{time.perf_counter() - t0:.0f} s")
    print(table(formats))
    seen = set()
    for fl in failures:
        key = (fl.format, fl.what, fl.detail.split(" at ")[-1])
        if key not in seen:
            seen.add(key)
            print(f"FAIL {fl.format}: {fl.what}: {fl.detail}"
                  + (f" (input {fl.input_file})" if fl.input_file else ""))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
