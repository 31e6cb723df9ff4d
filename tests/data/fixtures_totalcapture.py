"""Write small Total Capture fixtures in exactly the release's and the toolbox's formats.

A fixture is made from known ground truth: random poses of the 21-joint Vicon skeleton
(mm, Y up) and, per IMU limb, a random bone-frame limb axis (written as the BVH offset of
the child joint) and random bone orientations that carry that axis onto the true limb
direction, with random ref/bone calibrations. The sensor readings written to
``*_Xsens.sensors`` are then ``q_sensor = conj(q_ref) ⊗ q_bone_world ⊗ q_bone`` so that the
reader's ``q_ref ⊗ q_sensor ⊗ conj(q_bone)`` must give back the bone orientation.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from imupose.datasets.totalcapture.names import (
    ACTION_IDS,
    BVH_CHILD_OF_SENSOR,
    INCH_MM,
    SENSOR_OF_LIMB,
    TOTALCAPTURE16_FROM_VICON,
    VICON_JOINTS,
    XSENS_SENSORS,
)
from imupose.geometry.camera import Camera
from imupose.imu.quaternion import (
    matrix_to_quat_wxyz,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_wxyz_to_matrix,
)
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import look_at

VICON_PARENTS = (-1, 0, 1, 2, 3, 4, 5, 4, 7, 8, 9, 4, 11, 12, 13, 0, 15, 16, 0, 18, 19)
# Rest offsets of the Vicon joints, mm, Y up, the subject facing +Z (left = +X).
VICON_OFFSETS = np.array([
    [0, 0, 0], [0, 100, 0], [0, 90, 0], [0, 90, 0], [0, 90, 0], [0, 240, 0], [0, 130, 0],
    [-40, 200, 0], [-150, 0, 0], [-280, 0, 0], [-250, 0, 0],
    [40, 200, 0], [150, 0, 0], [280, 0, 0], [250, 0, 0],
    [-90, -40, 0], [0, -420, 0], [0, -410, 0], [90, -40, 0], [0, -420, 0], [0, -410, 0],
], dtype=np.float64)
IMAGE_SIZE = (192, 108)  # 16:9 like the release's 1920 x 1080, ten times smaller
FOCAL = 160.0

LIMB_SENSORS = tuple(SENSOR_OF_LIMB[limb] for limb in TOTALCAPTURE16.imu_limbs)


def random_rotation(rng: np.random.Generator, max_deg: float | None = None) -> np.ndarray:
    """A random ``(3, 3)`` rotation (uniform, or of angle <= ``max_deg``)."""
    if max_deg is None:
        q = quat_normalize(rng.normal(size=4))
    else:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = np.radians(rng.uniform(-max_deg, max_deg))
        q = np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * axis])
    return quat_wxyz_to_matrix(q)


def vicon_poses(num_frames: int, rng: np.random.Generator) -> np.ndarray:
    """``(F, 21, 3)`` mm Vicon joint positions: random joint rotations, root walking around."""
    F = num_frames
    out = np.zeros((F, len(VICON_JOINTS), 3))
    for f in range(F):
        glob_R = [None] * len(VICON_JOINTS)
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        root_R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ random_rotation(rng, 10)
        root = np.array([rng.uniform(-600, 600), 950 + rng.uniform(-50, 50),
                         rng.uniform(-600, 600)])
        for j, p in enumerate(VICON_PARENTS):
            if p < 0:
                glob_R[j], out[f, j] = root_R, root
                continue
            glob_R[j] = glob_R[p] @ random_rotation(rng, 35)
            out[f, j] = out[f, p] + glob_R[p] @ VICON_OFFSETS[j]
    return out


def tc16_from_vicon(vicon_mm: np.ndarray) -> np.ndarray:
    cols = [VICON_JOINTS.index(TOTALCAPTURE16_FROM_VICON[j]) for j in TOTALCAPTURE16.joint_names]
    return vicon_mm[:, cols]


def limb_dirs_from_joints(joints_tc16: np.ndarray) -> np.ndarray:
    pairs = TOTALCAPTURE16.imu_limb_indices
    d = joints_tc16[:, pairs[:, 1]] - joints_tc16[:, pairs[:, 0]]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest ``(3, 3)`` rotation with ``R a = b`` (unit vectors, not opposite)."""
    v = np.cross(a, b)
    c = float(a @ b)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def ring_rig(num: int = 8, radius: float = 4500.0) -> list[Camera]:
    cams = []
    W, H = IMAGE_SIZE
    for c in range(num):
        a = 2 * np.pi * c / num
        centre = np.array([radius * np.cos(a), 1500.0, radius * np.sin(a)])
        R, t = look_at(centre, np.array([0.0, 1000.0, 0.0]), up=np.array([0.0, 1.0, 0.0]))
        K = np.array([[FOCAL, 0, W / 2 - 0.5], [0, FOCAL * 1.01, H / 2 - 0.5], [0, 0, 1]])
        cams.append(Camera(K, [-0.05 + 0.01 * c, 0, 0, 0, 0], R, t, IMAGE_SIZE, f"cam{c + 1}"))
    return cams


# --------------------------------------------------------------------------- writers


def write_calibration_cal(path: Path, cameras: list[Camera]) -> None:
    """``calibration.cal``: 'N 1', then per camera the bounds 'min_row max_row min_col
    max_col', 'fx fy cx cy', the radial k1, three rows of R and t in metres."""
    lines = [f"{len(cameras)} 1"]
    for cam in cameras:
        W, H = cam.image_size
        K = cam.K
        lines.append(f"0 {H - 1} 0 {W - 1}")
        lines.append(" ".join(f"{float(v):.10f}" for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])))
        lines.append(f"{float(cam.dist[0]):.10f}")
        lines += [" ".join(f"{float(v):.15f}" for v in row) for row in cam.R]
        lines.append(" ".join(f"{float(v) / 1000.0:.15f}" for v in cam.t))
    path.write_text("\n".join(lines) + "\n")


def write_vicon_positions(path: Path, positions_mm: np.ndarray, digits: int = 6) -> None:
    """``gt_skel_gbl_pos.txt``: tab-separated header of names, rows of 'x y z' in inches."""
    inch = positions_mm / INCH_MM
    lines = ["\t".join(VICON_JOINTS) + "\t"]
    for frame in inch:
        lines.append("\t".join(" ".join(f"{v:.{digits}f}" for v in p) for p in frame) + "\t")
    path.write_text("\n".join(lines) + "\n")


def write_xsens_sensors(path: Path, quats: np.ndarray, acc: np.ndarray,
                        names=XSENS_SENSORS, aux: np.ndarray | None = None,
                        header_frames: int | None = None) -> None:
    """``*_Xsens.sensors``: 'S<TAB>F', then per frame the 1-based index and a line per sensor
    '<name><TAB>qw qx qy qz ax ay az' (plus gyroscope and magnetometer when ``aux``)."""
    F, S = quats.shape[:2]
    lines = [f"{S}\t{F if header_frames is None else header_frames}"]
    for f in range(F):
        lines.append(str(f + 1))
        for s in range(S):
            vals = list(quats[f, s]) + list(acc[f, s]) + ([] if aux is None else list(aux[f, s]))
            lines.append(names[s] + "\t" + "\t".join(f"{v:.12f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")


def write_imu_calibration(path: Path, quats: dict[str, np.ndarray]) -> None:
    """``*_calib_imu_{ref,bone}.txt``: the count, then '<name> x y z w' (scalar last)."""
    lines = [str(len(quats))]
    for name, q in quats.items():
        w, x, y, z = q
        lines.append(f"{name} {x:.12f} {y:.12f} {z:.12f} {w:.12f}")
    path.write_text("\n".join(lines) + "\n")


_BVH_TREE = (  # (name, parent) in file order; End Sites implied after the leaves
    ("Hips", None), ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"),
    ("Spine3", "Spine2"), ("Neck", "Spine3"), ("Head", "Neck"),
    ("RightShoulder", "Spine3"), ("RightArm", "RightShoulder"), ("RightForeArm", "RightArm"),
    ("RightHand", "RightForeArm"),
    ("LeftShoulder", "Spine3"), ("LeftArm", "LeftShoulder"), ("LeftForeArm", "LeftArm"),
    ("LeftHand", "LeftForeArm"),
    ("RightUpLeg", "Hips"), ("RightLeg", "RightUpLeg"), ("RightFoot", "RightLeg"),
    ("LeftUpLeg", "Hips"), ("LeftLeg", "LeftUpLeg"), ("LeftFoot", "LeftLeg"),
)


def write_bvh(path: Path, offsets_inch: dict[str, np.ndarray], frames: int = 2) -> None:
    """``<action><n>_BlenderZXY_YmZ.bvh``: HIERARCHY with the given offsets (inches)."""
    children: dict[str | None, list[str]] = {}
    for n, p in _BVH_TREE:
        children.setdefault(p, []).append(n)
    lines = ["HIERARCHY"]

    def emit(name: str, depth: int) -> None:
        pad = "\t" * depth
        kind = "ROOT" if depth == 0 else "JOINT"
        o = offsets_inch.get(name, np.zeros(3))
        lines.append(f"{pad}{kind} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {o[0]:.8f} {o[1]:.8f} {o[2]:.8f}")
        chans = ("6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if depth == 0
                 else "3 Zrotation Xrotation Yrotation")
        lines.append(f"{pad}\tCHANNELS {chans}")
        kids = children.get(name, [])
        for k in kids:
            emit(k, depth + 1)
        if not kids:
            lines.append(f"{pad}\tEnd Site")
            lines.append(pad + "\t{")
            lines.append(f"{pad}\t\tOFFSET 0.0 3.0 0.0")
            lines.append(pad + "\t}")
        lines.append(pad + "}")

    emit("Hips", 0)
    n_chan = 6 + 3 * (len(_BVH_TREE) - 1)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.016667"]
    lines += [" ".join(["0.0"] * n_chan) for _ in range(frames)]
    path.write_text("\n".join(lines) + "\n")


def write_video(path: Path, num_frames: int, size=IMAGE_SIZE, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 60, size)
    for _ in range(num_frames):
        w.write(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    w.release()


# --------------------------------------------------------------------------- a sequence


@dataclass
class RawSequenceTruth:
    """What a raw fixture sequence was written from."""

    subject: int
    action: str
    subaction: int
    vicon_mm: np.ndarray  # (F, 21, 3)
    joints_tc16: np.ndarray  # (F, 16, 3)
    limb_dirs: np.ndarray  # (F, 8, 3)
    q_bone_world: np.ndarray  # (F, 8, 4)
    limb_axes: np.ndarray  # (8, 3) bone frame
    q_sensor: np.ndarray  # (F, 13, 4)
    q_ref: dict = field(default_factory=dict)
    q_bone: dict = field(default_factory=dict)


def write_raw_sequence(
    root: Path, subject: int, action: str, subaction: int, num_frames: int = 6,
    seed: int = 0, video_frames: dict[int, int] | None = None, cameras=range(1, 9),
) -> RawSequenceTruth:
    """Write one sequence folder of the raw release under ``root``.

    Args:
        video_frames: camera -> frame count of its video (default ``num_frames``), to build
            misaligned sequences.
    """
    rng = np.random.default_rng(seed)
    seq = f"{action}{subaction}"
    d = root / f"s{subject}" / seq
    d.mkdir(parents=True, exist_ok=True)
    vicon = vicon_poses(num_frames, rng)
    joints = tc16_from_vicon(vicon)
    dirs = limb_dirs_from_joints(joints)  # (F, 8, 3)
    L = len(LIMB_SENSORS)
    axes = rng.normal(size=(L, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    # bone orientation = (smallest rotation axis -> dir) after a random twist about the axis
    R_world = np.zeros((num_frames, L, 3, 3))
    for f in range(num_frames):
        for lim in range(L):
            R0 = random_rotation(rng)
            a0 = R0 @ axes[lim]
            R_world[f, lim] = rotation_taking(a0, dirs[f, lim]) @ R0
    q_bone_world = matrix_to_quat_wxyz(R_world)
    q_ref = {s: quat_normalize(rng.normal(size=4)) for s in XSENS_SENSORS}
    q_bone = {s: quat_normalize(rng.normal(size=4)) for s in XSENS_SENSORS}
    q_sensor = np.zeros((num_frames, len(XSENS_SENSORS), 4))
    for s, name in enumerate(XSENS_SENSORS):
        if name in LIMB_SENSORS:
            qbw = q_bone_world[:, LIMB_SENSORS.index(name)]
        else:  # sensors off the 8 limbs: any orientation
            qbw = quat_normalize(rng.normal(size=(num_frames, 4)))
        q_sensor[:, s] = quat_multiply(quat_multiply(quat_conjugate(q_ref[name]), qbw),
                                       q_bone[name])
    q_sensor = np.where(q_sensor[..., :1] < 0, -q_sensor, q_sensor)
    acc = rng.normal(size=(num_frames, len(XSENS_SENSORS), 3))

    write_vicon_positions(d / "gt_skel_gbl_pos.txt", vicon)
    pre = f"s{subject}_{seq}"
    write_xsens_sensors(d / f"{pre}_Xsens.sensors", q_sensor, acc)
    write_imu_calibration(d / f"{pre}_calib_imu_ref.txt", q_ref)
    write_imu_calibration(d / f"{pre}_calib_imu_bone.txt", q_bone)
    offsets = {}
    for lim, name in enumerate(LIMB_SENSORS):
        offsets[BVH_CHILD_OF_SENSOR[name]] = axes[lim] * rng.uniform(8, 18)  # inches
    for n, _ in _BVH_TREE:
        offsets.setdefault(n, rng.normal(size=3) * 4)
    write_bvh(d / f"{seq}_BlenderZXY_YmZ.bvh", offsets)
    video_frames = video_frames or {}
    for c in cameras:
        write_video(d / f"TC_S{subject}_{seq}_cam{c}.mp4", video_frames.get(c, num_frames),
                    seed=c)
    return RawSequenceTruth(subject, action, subaction, vicon, joints, dirs, q_bone_world,
                            axes, q_sensor, q_ref, q_bone)


def write_release(root: Path, sequences, num_frames: int = 6, seed: int = 0):
    """``calibration.cal`` (8 cameras) and the given ``(subject, action, subaction)`` folders."""
    root.mkdir(parents=True, exist_ok=True)
    rig = ring_rig()
    write_calibration_cal(root / "calibration.cal", rig)
    truths = [write_raw_sequence(root, s, a, i, num_frames, seed + k)
              for k, (s, a, i) in enumerate(sequences)]
    return rig, truths


# --------------------------------------------------------------------------- toolbox form


def toolbox_entries(truth: RawSequenceTruth, rig: list[Camera]) -> list[dict]:
    """The entries ``gendb.py`` writes for a sequence: one per camera and frame."""
    from imupose.datasets.multiview_frames import project_ground_truth, toolbox_box

    entries = []
    F = truth.joints_tc16.shape[0]
    act = ACTION_IDS[truth.action]
    bone_len = {name: 300.0 + 10 * k for k, name in enumerate(XSENS_SENSORS)}
    for c, cam in enumerate(rig):
        for f in range(F):
            gt = truth.joints_tc16[f]
            uv, vis = project_ground_truth(gt, cam)
            center, scale, box = toolbox_box(gt[0], cam, distorted=True)
            bone_vec = {}
            for name in XSENS_SENSORS[:11]:  # the toolbox's 11 bones (no feet)
                if name in LIMB_SENSORS:
                    v = truth.limb_dirs[f, LIMB_SENSORS.index(name)]
                else:  # head, sternum, pelvis: not used by imupose
                    v = np.array([0.0, 1.0, 0.0])
                bone_vec[name] = v * bone_len[name]
            C = cam.center.reshape(3, 1)
            entries.append({
                "image": f"s_{truth.subject:02d}_act_{act:02d}_subact_{truth.subaction:02d}"
                         f"_ca_{c + 1:02d}/{f:06d}.jpg",
                "joints_2d": uv,
                "joints_3d": (cam.R @ gt.T).T + cam.t,
                "joints_vis": np.repeat(vis[:, None], 3, axis=1),
                "center": tuple(center),
                "scale": tuple(scale),
                "box": tuple(np.concatenate([box[2:], box[:2]])),  # the code's (br, tl) order
                "video_id": f"TC_S{truth.subject}_{truth.action}{truth.subaction}_cam{c + 1}.mp4",
                "image_id": f,
                "subject": truth.subject,
                "action": act,
                "subaction": truth.subaction,
                "camera_id": c,
                "camera": {"R": cam.R.copy(), "T": C, "fx": cam.K[0, 0], "fy": cam.K[1, 1],
                           "cx": cam.K[0, 2], "cy": cam.K[1, 2], "distor": cam.dist[0],
                           "k": np.array([[cam.dist[0]], [0.0], [0.0]]),
                           "p": np.zeros((2, 1)), "name": f"cam{c + 1}"},
                "source": "totalcapture",
                "bone_vec": bone_vec,
                "joints_gt": gt.copy(),
            })
    return entries


def write_toolbox(root: Path, entries: list[dict], split: str = "validation",
                  images: str = "folder", image_size=IMAGE_SIZE) -> Path:
    """``annot/totalcapture_<split>.pkl`` and the images (``images/`` or ``images.zip``)."""
    (root / "annot").mkdir(parents=True, exist_ok=True)
    pkl = root / "annot" / f"totalcapture_{split}.pkl"
    with open(pkl, "wb") as f:
        pickle.dump(entries, f)
    rng = np.random.default_rng(0)
    blobs = {}
    for e in entries:
        img = rng.integers(0, 255, (image_size[1], image_size[0], 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", img)
        assert ok
        blobs[e["image"]] = buf.tobytes()
    if images == "folder":
        for name, data in blobs.items():
            p = root / "images" / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
    else:
        with zipfile.ZipFile(root / "images.zip", "w") as zf:
            for name, data in blobs.items():
                zf.writestr(f"images/{name}", data)
    return pkl
