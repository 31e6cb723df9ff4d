r"""Export estimated 3D poses: NPZ / JSON with the skeleton, BVH (animation), TRC (OpenSim).

Frames. imupose's worlds are Z-up (the synthetic world, Human3.6M); BVH and OpenSim expect
Y up. With ``up="z"`` (default) points are written as ``p_out = M p`` with
``M = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]`` ((x, y, z) -> (x, z, -y), a proper rotation);
``up="y"`` writes the world as is. Units: mm.

BVH (:func:`write_bvh`): the skeleton's tree with one JOINT per joint (leaves end in an End
Site). OFFSETs are the median bone lengths of the sequence along rest directions of a
T-pose facing +Z (left = +X): hips, shoulders and arm joints sideways, knees/ankles down,
the rest up. For a joint with several children (root, neck) the children's rest
*template* is the generalised-Procrustes mean of their directions over the sequence,
turned as a whole onto the T-pose directions, so that a rigid group is reproduced
exactly. Per frame, each joint's global rotation ``G_j`` maps its rest offsets onto the
current bones: the minimal rotation for one child (no twist relative to the parent), the
Kabsch rotation of the unit directions for several. Channels: the root
``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, the others ``Zrotation
Xrotation Yrotation``; the local rotation ``L_j = G_parent^T G_j = Rz(a) Rx(b) Ry(c)``
(degrees, intrinsic ZXY as :mod:`imupose.formats.bvh` composes channels in file order). Bone
lengths are the medians, so joint positions read back exactly only where the estimate's
bone lengths are constant; missing (NaN) joints are interpolated over time.

TRC (:func:`write_trc`): the tab-separated marker format of OpenSim (``PathFileType 4``),
one marker per joint, mm, missing values left empty.

Checks: a NaN joint is missing (interpolated in BVH, empty in TRC, ``null`` in JSON); an
infinite coordinate or one beyond :data:`MAX_COORDINATE_MM` is refused with one error
naming the frame and joint, and so is a frame rate that is not a finite number > 0.
Every file is written through :mod:`imupose.io_safety` (atomic; never over an input of
the command, a folder, a device or a FIFO).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from imupose import io_safety
from imupose.errors import ImuposeError, InputFileError, ShapeError
from imupose.formats.estimate_file import Estimate, save_estimate
from imupose.skeleton import Skeleton

FORMATS = ("npz", "json", "bvh", "trc")
Y_UP_FROM_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_LATERAL = ("hip", "shoulder", "elbow", "wrist")
_DOWN = ("knee", "ankle")


# Coordinates beyond this (100 km) are not a pose but a broken estimate: refused rather
# than written as numbers that overflow in the BVH rotations (OFFSET nan nan nan).
MAX_COORDINATE_MM = 1e8


def _check_poses(poses, skeleton: Skeleton) -> np.ndarray:
    """``(N, J, 3)`` float64 mm; NaN (a missing joint) is fine, +-inf or |x| > 1e8 mm not."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (skeleton.num_joints, 3):
        raise ShapeError(f"poses: expected (N, {skeleton.num_joints}, 3) mm, got {poses.shape}")
    with np.errstate(invalid="ignore"):
        bad = (np.abs(poses) > MAX_COORDINATE_MM).any(-1)  # NaN compares False: missing is ok
    if bad.any():
        n, j = np.argwhere(bad)[0]
        raise ShapeError(
            f"poses: expected coordinates within +-{MAX_COORDINATE_MM:g} mm (NaN for a "
            f"missing joint), got {poses[n, j].tolist()} at frame {n} joint "
            f"{skeleton.joint_names[j]!r} ({int(bad.sum())} such joints in "
            f"{int(bad.any(1).sum())} frames)")
    return poses


def check_fps(fps, what: str = "fps") -> float:
    """A frame rate: a finite number > 0 (ImuposeError otherwise)."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise ImuposeError(f"{what}: expected a frame rate (a number > 0), got {fps!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ImuposeError(f"{what}: expected a finite frame rate > 0, got {fps!r}")
    return value


def to_output_frame(poses: np.ndarray, up: str = "z") -> np.ndarray:
    """World points ``(..., 3)`` -> the Y-up output frame (module docstring)."""
    if up == "y":
        return np.asarray(poses, dtype=np.float64)
    if up == "z":
        return np.asarray(poses, dtype=np.float64) @ Y_UP_FROM_Z_UP.T
    raise ImuposeError(f"up: expected 'z' or 'y', got {up!r}")


def from_output_frame(points: np.ndarray, up: str = "z") -> np.ndarray:
    """Inverse of :func:`to_output_frame`."""
    if up == "y":
        return np.asarray(points, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ Y_UP_FROM_Z_UP


# --------------------------------------------------------------------------- NPZ / JSON


def poses_json(poses, skeleton: Skeleton, fps: float | None = None, frame_ids=None,
               method: str | None = None) -> dict:
    """JSON-ready dict: skeleton (names, parents, limbs), units, fps, frames; NaN -> null."""
    poses = _check_poses(poses, skeleton)
    fps = None if fps is None else check_fps(fps)
    rounded = np.round(poses, 2).tolist()
    rows = [[[None if not math.isfinite(c) else c for c in joint] for joint in frame]
            for frame in rounded]
    out = {"format": "imupose-poses", "version": 1, "units": "mm",
           "skeleton": {"name": skeleton.name, "joint_names": list(skeleton.joint_names),
                        "parents": [int(p) for p in skeleton.parents],
                        "limbs": [list(map(int, limb)) for limb in skeleton.limbs]},
           "fps": fps, "method": method, "poses_3d": rows}
    if frame_ids is not None:
        out["frame_ids"] = [int(f) for f in frame_ids]
    return out


# --------------------------------------------------------------------------- BVH


def _rest_direction(skeleton: Skeleton, j: int) -> np.ndarray:
    """Unit T-pose direction (output frame: Y up, facing +Z, left = +X) of joint ``j``'s
    bone from its parent."""
    kind = skeleton.joint_type(j)
    if any(k in kind for k in _DOWN):
        return np.array([0.0, -1.0, 0.0])
    if any(k in kind for k in _LATERAL):
        side = 1.0 if skeleton.is_left(j) else -1.0
        return np.array([side, 0.0, 0.0])
    return np.array([0.0, 1.0, 0.0])


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``(..., K, 3)`` point sets -> ``(..., 3, 3)`` rotation R minimising
    ``sum |R src_k - dst_k|^2``."""
    H = np.einsum("...ki,...kj->...ij", src, dst)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = d
    return np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal rotations ``(..., 3, 3)`` taking unit ``a`` ``(3,)`` onto unit ``b``
    ``(..., 3)`` (Rodrigues; antiparallel: a half turn about an axis perpendicular to a)."""
    a = np.broadcast_to(a, b.shape)
    v = np.cross(a, b)
    c = np.einsum("...i,...i->...", a, b)
    vx = np.zeros((*b.shape[:-1], 3, 3))
    vx[..., 0, 1], vx[..., 0, 2], vx[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    vx = vx - np.swapaxes(vx, -1, -2)
    k = np.where(c > -1 + 1e-9, 1.0 / (1.0 + np.maximum(c, -1 + 1e-9)), 0.0)
    R = np.eye(3) + vx + vx @ vx * k[..., None, None]
    flip = c <= -1 + 1e-9
    if flip.any():
        axis = np.cross(a[flip], np.array([1.0, 0.0, 0.0]))
        axis = np.where(np.linalg.norm(axis, axis=-1, keepdims=True) < 1e-6,
                        np.cross(a[flip], np.array([0.0, 1.0, 0.0])), axis)
        axis = _unit(axis)
        R[flip] = 2 * np.einsum("ni,nj->nij", axis, axis) - np.eye(3)
    return R


def _fill_missing(poses: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Linear interpolation over frames of NaN joints (edges: nearest frame)."""
    out = poses.copy()
    n = np.arange(len(poses))
    for j in range(poses.shape[1]):
        ok = np.isfinite(poses[:, j]).all(-1)
        if not ok.any():
            raise ImuposeError(f"BVH export: joint {skeleton.joint_names[j]!r} is missing "
                               "(NaN) in every frame")
        if not ok.all():
            for a in range(3):
                out[:, j, a] = np.interp(n, n[ok], poses[ok, j, a])
    return out


def _children(skeleton: Skeleton) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(skeleton.num_joints)]
    for p, c in skeleton.limbs:
        kids[p].append(c)
    return kids


def _rest_template(dirs: np.ndarray, ideal: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Children's rest directions ``(K, 3)`` for a joint with several children.

    ``dirs`` ``(N, K, 3)`` unit bone directions per frame; the template is their
    generalised-Procrustes mean (exact for a rigid group), turned as a whole onto the
    T-pose directions ``ideal`` ``(K, 3)``.
    """
    template = ideal.copy()
    for _ in range(iterations):
        R = _kabsch(template[None], dirs)  # (N, 3, 3) template -> frame
        template = _unit(np.einsum("nji,nkj->ki", R, dirs) / len(dirs))
    return _unit(template @ _kabsch(template, ideal).T)


def bvh_motion(poses, skeleton: Skeleton,
               observed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rest offsets and local rotations of ``poses`` (output frame, mm, finite).

    ``observed`` ``(N, J)`` marks the joints that were measured (not interpolated): only
    those frames enter the median lengths and the rest templates.

    Returns:
        ``offsets`` ``(J, 3)`` (root: zeros) and ``local`` ``(N, J, 3, 3)`` rotations
        (``L_j = G_parent^T G_j``; leaves: identity).
    """
    poses = _check_poses(poses, skeleton)
    N, J = poses.shape[:2]
    kids = _children(skeleton)
    bones = poses - poses[:, [max(p, 0) for p in skeleton.parents]]  # (N, J, 3)
    seen = np.ones((N, J), bool) if observed is None else np.asarray(observed, bool)
    seen = seen & seen[:, [max(p, 0) for p in skeleton.parents]]  # bone measured
    norms = np.linalg.norm(bones, axis=-1)  # (N, J)
    lengths = np.array([np.median(norms[seen[:, j], j]) if seen[:, j].any()
                        else np.median(norms[:, j]) for j in range(J)])
    dirs = _unit(bones)
    rest = np.stack([_rest_direction(skeleton, j) for j in range(J)])  # (J, 3)
    for j in range(J):
        if len(kids[j]) > 1:
            frames = seen[:, kids[j]].all(1)
            frames = frames if frames.any() else np.ones(N, bool)
            rest[kids[j]] = _rest_template(dirs[frames][:, kids[j]], rest[kids[j]])
    offsets = rest * lengths[:, None]
    offsets[skeleton.root] = 0.0
    glob = np.broadcast_to(np.eye(3), (N, J, 3, 3)).copy()
    local = glob.copy()
    for j in skeleton.topological_order:
        p = skeleton.parents[j]
        parent_g = glob[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (N, 3, 3))
        c = kids[j]
        if len(c) == 1:
            d = np.einsum("nji,nj->ni", parent_g, dirs[:, c[0]])  # bone in the parent frame
            local[:, j] = _rotation_between(rest[c[0]], d)
            glob[:, j] = parent_g @ local[:, j]
        elif len(c) > 1:
            glob[:, j] = _kabsch(np.broadcast_to(rest[c], (N, len(c), 3)), dirs[:, c])
            local[:, j] = np.swapaxes(parent_g, -1, -2) @ glob[:, j]
        else:
            glob[:, j] = parent_g
    return offsets, local


def write_bvh(path, poses, skeleton: Skeleton, fps: float = 60.0, up: str = "z") -> None:
    """Write ``poses`` ``(N, J, 3)`` world mm as BVH (module docstring)."""
    poses = _check_poses(poses, skeleton)
    fps = check_fps(fps)
    pts = to_output_frame(poses, up)
    observed = np.isfinite(pts).all(-1)  # (N, J)
    pts = _fill_missing(pts, skeleton)
    offsets, local = bvh_motion(pts, skeleton, observed)
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True)
    euler = euler.reshape(len(pts), skeleton.num_joints, 3)  # (N, J, 3) Z, X, Y
    kids = _children(skeleton)
    lines = ["HIERARCHY"]
    order: list[int] = []

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        name = skeleton.joint_names[j]
        lines.append(f"{pad}{'ROOT' if j == skeleton.root else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.4f}' for v in offsets[j])}")
        if j == skeleton.root:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition "
                         "Zrotation Xrotation Yrotation")
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
        order.append(j)
        if kids[j]:
            for c in kids[j]:
                emit(c, depth + 1)
        else:
            end = _unit(offsets[j]) * 50.0
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {' '.join(f'{v:.4f}' for v in end)}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(skeleton.root, 0)
    lines += ["MOTION", f"Frames: {len(pts)}", f"Frame Time: {1.0 / fps:.8f}"]
    root = skeleton.root
    for n in range(len(pts)):
        values = list(pts[n, root]) + [v for j in order for v in euler[n, j]]
        lines.append(" ".join(f"{v:.5f}" for v in values))
    if not (np.isfinite(offsets).all() and np.isfinite(euler).all()):
        # Guard: BVH has no "missing"; a NaN written here would break every reader.
        raise ImuposeError("BVH export: the poses give non-finite offsets or rotations "
                           "(degenerate bones); nothing written")
    io_safety.write_text(path, "\n".join(lines) + "\n")


def read_bvh_poses(path, skeleton: Skeleton, up: str = "z") -> np.ndarray:
    """Joint positions ``(N, J, 3)`` world mm of a BVH written by :func:`write_bvh`, read
    back through :mod:`imupose.formats.bvh` (the inverse, for checks)."""
    from imupose.formats.bvh import read_bvh

    clip = read_bvh(path)
    pos, _ = clip.forward_kinematics()  # (N, n, 3)
    idx = [clip.index(name) for name in skeleton.joint_names]
    return from_output_frame(pos[:, idx], up)


# --------------------------------------------------------------------------- TRC


def write_trc(path, poses, skeleton: Skeleton, fps: float = 60.0, up: str = "z",
              frame_ids=None) -> None:
    """Write ``poses`` ``(N, J, 3)`` world mm as an OpenSim TRC marker file."""
    poses = _check_poses(poses, skeleton)
    fps = check_fps(fps)
    pts = to_output_frame(poses, up)
    N, J = pts.shape[:2]
    names = skeleton.joint_names
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
        "OrigDataStartFrame\tOrigNumFrames",
        f"{fps:.2f}\t{fps:.2f}\t{N}\t{J}\tmm\t{fps:.2f}\t1\t{N}",
        "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names).rstrip("\t"),
        "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, J + 1)),
        "",
    ]
    rows = []
    for n in range(N):
        cells = [str(n + 1), f"{n / fps:.6f}"]
        cells += ["" if not math.isfinite(v) else f"{v:.3f}" for v in pts[n].reshape(-1)]
        rows.append("\t".join(cells))
    io_safety.write_text(path, "\n".join(head + rows) + "\n")


def read_trc(path, up: str = "z") -> tuple[list[str], float, np.ndarray]:
    """``(marker names, fps, points (N, M, 3) world mm)`` of a TRC file (NaN = empty)."""
    try:
        lines = Path(path).read_text(encoding="utf-8").split("\n")
    except FileNotFoundError:
        raise InputFileError(path, "file", "an existing .trc file") from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise InputFileError(path, "line 1", "'PathFileType\\t4\\t(X/Y/Z)\\t...'",
                             lines[0][:40] if lines else "empty")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    if len(keys) != len(values):
        raise InputFileError(path, "line 3", f"{len(keys)} values for the line-2 keys",
                             len(values))
    meta = dict(zip(keys, values))
    try:
        fps, n_frames, n_markers = (float(meta["DataRate"]), int(meta["NumFrames"]),
                                    int(meta["NumMarkers"]))
    except (KeyError, ValueError) as e:
        raise InputFileError(path, "line 3", "DataRate, NumFrames, NumMarkers", str(e)) from None
    if meta.get("Units") != "mm":
        raise InputFileError(path, "line 3 Units", "mm", meta.get("Units"))
    names = [c for c in lines[3].split("\t")[2:] if c]
    if len(names) != n_markers:
        raise InputFileError(path, "line 4", f"{n_markers} marker names", len(names))
    rows = [ln for ln in lines[5:] if ln.strip()]
    if len(rows) != n_frames:
        raise InputFileError(path, "data lines", f"{n_frames} frames", len(rows))
    pts = np.full((n_frames, n_markers, 3), np.nan)
    for i, row in enumerate(rows):
        cells = row.split("\t")
        if len(cells) != 2 + 3 * n_markers:
            raise InputFileError(path, f"line {6 + i}", f"{2 + 3 * n_markers} columns",
                                 len(cells))
        try:
            pts[i] = np.array([float(c) if c else np.nan for c in cells[2:]]).reshape(-1, 3)
        except ValueError as e:
            raise InputFileError(path, f"line {6 + i}", "numbers", str(e)) from None
    return names, fps, from_output_frame(pts, up)


# --------------------------------------------------------------------------- dispatch


def export_poses(path, poses, skeleton: Skeleton, fmt: str | None = None, fps: float = 60.0,
                 frame_ids=None, method: str | None = None, up: str = "z") -> Path:
    """Write ``poses`` in ``fmt`` (:data:`FORMATS`; None: from the file extension)."""
    path = Path(path)
    fmt = (fmt or path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ImuposeError(f"export format: expected one of {FORMATS}, got {fmt!r}")
    fps = check_fps(fps)
    io_safety.check_output(path)  # before any work: not an input, not a device/folder
    if fmt == "bvh":
        write_bvh(path, poses, skeleton, fps, up)
    elif fmt == "trc":
        write_trc(path, poses, skeleton, fps, up, frame_ids)
    elif fmt == "json":
        io_safety.write_text(path, json.dumps(poses_json(poses, skeleton, fps, frame_ids,
                                                         method)))
    else:  # the estimate file (imupose.formats.estimate_file), as imupose estimate writes it
        save_estimate(path, Estimate(_check_poses(poses, skeleton), skeleton,
                                     method or "estimate", frame_ids=frame_ids, fps=fps))
    return path
