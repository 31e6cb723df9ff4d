r"""Human3.6M calibrations: karfly's JSON and the H36M-Toolbox ``camera_data.pkl``.

JSON (karfly/human36m-camera-parameters, from the dataset's metadata.xml)::

    intrinsics[camera_id]          = {calibration_matrix 3x3, distortion [k1 k2 p1 p2 k3]}
    extrinsics[subject][camera_id] = {R 3x3, t 3x1 mm},   x_cam = R x_world + t

``camera_data.pkl`` (H36M-Toolbox / 3d-pose-baseline): a pickled dict keyed by
``(subject, camera_index)`` (ints, cameras 1..4) whose values are either the dict
``{R, T, fx, fy, cx, cy, k (3,1), p (2,1), name}`` or the tuple
``(R, T, f (2,1), c (2,1), k, p, name)``. ``T`` is the camera centre ``C`` in mm, so
``t = -R @ C``; ``dist = (k[0], k[1], p[0], p[1], k[2])``, the mapping karfly's JSON uses.
(Human3.6M's own projection code applies the tangential terms in a slightly different
form than OpenCV; with |p| ~ 1e-3 the two differ by well under a pixel.)

Images are 1000x1000, except cameras 54138969 and 60457274: 1000 wide x 1002 high.
"""

from __future__ import annotations

import contextlib
import io
import pickle
from os import PathLike
from pathlib import Path

import numpy as np

from imupose.errors import InputFileError
from imupose.formats.calibration._checks import as_array, as_vector, get, load_json, make_camera
from imupose.geometry.camera import Camera

H36M_IMAGE_SIZES = {
    "54138969": (1000, 1002),
    "55011271": (1000, 1000),
    "58860488": (1000, 1000),
    "60457274": (1000, 1002),
}
H36M_CAMERA_IDS = tuple(H36M_IMAGE_SIZES)


def _subject_name(subject) -> str:
    s = str(subject)
    return s if s.upper().startswith("S") else f"S{s}"


def read_h36m_json(
    path: str | PathLike, subject: str | int = "S9", cameras: list[str] | None = None
) -> list[Camera]:
    """Cameras of ``subject`` from the karfly JSON, in the file's camera order.

    Args:
        subject: ``"S9"`` or ``9``. cameras: optional camera ids to keep, in that order.
    """
    data = load_json(path)
    intrinsics = get(data, "intrinsics", path, "intrinsics")
    extrinsics = get(data, "extrinsics", path, "extrinsics")
    if not isinstance(intrinsics, dict) or not intrinsics:
        raise InputFileError(path, "intrinsics", "an object keyed by camera id", intrinsics)
    if not isinstance(extrinsics, dict):
        raise InputFileError(path, "extrinsics", "an object keyed by subject", extrinsics)
    name = _subject_name(subject)
    if name not in extrinsics:
        raise InputFileError(
            path, "extrinsics", f"subject {name!r} among {sorted(extrinsics)}", "missing"
        )
    ids = list(intrinsics) if cameras is None else [str(c) for c in cameras]
    out = []
    for cid in ids:
        intr = get(intrinsics, cid, path, f"intrinsics.{cid}")
        extr = get(extrinsics[name], cid, path, f"extrinsics.{name}.{cid}")
        pre_i, pre_e = f"intrinsics.{cid}", f"extrinsics.{name}.{cid}"
        K = as_array(get(intr, "calibration_matrix", path, f"{pre_i}.calibration_matrix"),
                     (3, 3), path, f"{pre_i}.calibration_matrix")
        dist = as_array(get(intr, "distortion", path, f"{pre_i}.distortion"), (5,), path,
                        f"{pre_i}.distortion", "distortion k1 k2 p1 p2 k3")
        R = as_array(get(extr, "R", path, f"{pre_e}.R"), (3, 3), path, f"{pre_e}.R")
        t = as_vector(get(extr, "t", path, f"{pre_e}.t"), 3, path, f"{pre_e}.t",
                    "translation components (mm)")
        out.append(make_camera(path, pre_e, K=K, dist=dist, R=R, t=t,
                               image_size=H36M_IMAGE_SIZES.get(cid, (1000, 1000)), name=cid))
    return out


class _ArrayUnpickler(pickle.Unpickler):
    """Unpickles plain containers and numpy arrays only: a calibration needs nothing else,
    and refusing other globals keeps a crafted pickle from running code."""

    _ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("builtins", "complex"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"global {module}.{name} is not allowed")


def _load_pickle(path):
    path = Path(path)
    try:
        # CPython prints "SystemError: deallocated bytearray ..." straight to sys.stderr
        # when a crafted BYTEARRAY8 cannot be allocated; the MemoryError is reported below.
        with path.open("rb") as f, contextlib.redirect_stderr(io.StringIO()):
            return _ArrayUnpickler(f).load()
    except FileNotFoundError:
        raise InputFileError(path, "file", "an existing camera_data.pkl", "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "file", "a camera_data.pkl file", "a directory") from None
    except Exception as e:  # the restricted unpickler builds nothing else: all malformed
        detail = f"{type(e).__name__}: {str(e)[:80]}" if str(e) else type(e).__name__
        raise InputFileError(path, "file", "a pickle of numpy arrays", detail) from None


def _toolbox_entry(value, path, where) -> dict:
    if isinstance(value, dict):
        return value
    if isinstance(value, (tuple, list)) and len(value) == 7:
        R, T, f, c, k, p, name = value
        f = as_vector(f, 2, path, f"{where} f", "focal lengths")
        c = as_vector(c, 2, path, f"{where} c", "principal point coordinates")
        return {"R": R, "T": T, "fx": f[0], "fy": f[1], "cx": c[0], "cy": c[1],
                "k": k, "p": p, "name": name}
    raise InputFileError(path, where, "a dict {R, T, fx, fy, cx, cy, k, p, name} or a "
                         "7-tuple (R, T, f, c, k, p, name)", type(value).__name__)


def read_h36m_pkl(path: str | PathLike, subject: str | int = 9) -> list[Camera]:
    """Cameras 1..4 of ``subject`` from an H36M-Toolbox ``camera_data.pkl``.

    Args:
        subject: ``9`` or ``"S9"`` (keys are ``(subject_int, camera_index)``).
    """
    data = _load_pickle(path)
    if not isinstance(data, dict):
        raise InputFileError(path, "top level", "a dict keyed by (subject, camera)",
                             type(data).__name__)
    s = int(str(subject).upper().lstrip("S"))
    keys = sorted(k for k in data if isinstance(k, tuple) and len(k) == 2 and k[0] == s)
    if not keys:
        subjects = sorted({k[0] for k in data if isinstance(k, tuple) and len(k) == 2})
        raise InputFileError(path, "keys", f"(subject, camera) keys for subject {s} "
                             f"(subjects present: {subjects})", "none")
    out = []
    for key in keys:
        where = f"[{key[0]}, {key[1]}]"
        e = _toolbox_entry(data[key], path, where)
        R = as_array(get(e, "R", path, f"{where}.R"), (3, 3), path, f"{where}.R")
        T = as_vector(get(e, "T", path, f"{where}.T"), 3, path, f"{where}.T",
                    "camera-centre coordinates (mm)")
        intr = {
            name: as_vector(get(e, name, path, f"{where}.{name}"), 1, path, f"{where}.{name}",
                          "number")[0]
            for name in ("fx", "fy", "cx", "cy")
        }
        k = as_vector(get(e, "k", path, f"{where}.k"), 3, path, f"{where}.k", "radial k1 k2 k3")
        p = as_vector(get(e, "p", path, f"{where}.p"), 2, path, f"{where}.p", "tangential p1 p2")
        cname = str(e.get("name", key[1]))
        K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]])
        dist = np.array([k[0], k[1], p[0], p[1], k[2]])
        out.append(make_camera(path, where, K=K, dist=dist, R=R, t=-R @ T,
                               image_size=H36M_IMAGE_SIZES.get(cname, (1000, 1000)), name=cname))
    return out
