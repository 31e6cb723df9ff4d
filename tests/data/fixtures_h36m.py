"""Write small Human3.6M fixtures in the H36M-Toolbox's formats.

Poses are random rotations of an ``h36m17`` template (mm, Z up, the world of Human3.6M),
seen by the real Human3.6M rigs shipped with imupose. Entries are built as
``generate_labels.py`` builds them: ``joints_2d`` by Human3.6M's own projection
(``project_point_radial``), ``joints_3d`` from a *universal* skeleton (the same pose with
normalised bone lengths: deliberately different from the subject's), ``joints_3d_camera``
the real pose in the camera frame, and the box from ``_infer_box``.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import cv2
import numpy as np

from imupose.formats.calibration.h36m import H36M_CAMERA_IDS, H36M_IMAGE_SIZES
from imupose.geometry.camera import Camera
from imupose.skeleton import H36M17
from imupose.synthetic.camera_rigs import h36m_cameras

# Template offsets from the parent, mm, Z up, the subject facing -Y (left = +X).
H36M_OFFSETS = np.array([
    [0, 0, 0], [-130, 0, 0], [0, 0, -450], [0, 0, -440], [130, 0, 0], [0, 0, -450],
    [0, 0, -440], [0, 0, 230], [0, 0, 250], [0, -40, 110], [0, 40, 90], [150, 0, -20],
    [280, 0, 0], [250, 0, 0], [-150, 0, -20], [-280, 0, 0], [-250, 0, 0],
], dtype=np.float64)


def _rot(rng, max_deg):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(rng.uniform(-max_deg, max_deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def h36m_poses(num_frames: int, rng, scale: np.ndarray | None = None) -> np.ndarray:
    """``(F, 17, 3)`` world mm; ``scale`` ``(17,)`` multiplies each bone length."""
    scale = np.ones(17) if scale is None else scale
    out = np.zeros((num_frames, 17, 3))
    for f in range(num_frames):
        R = [None] * 17
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        R[0] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ _rot(rng, 10)
        out[f, 0] = [rng.uniform(-800, 800), rng.uniform(-800, 800), 900 + rng.uniform(-40, 40)]
        for j in range(1, 17):
            p = H36M17.parents[j]
            R[j] = R[p] @ _rot(rng, 35)
            out[f, j] = out[f, p] + R[p] @ (H36M_OFFSETS[j] * scale[j])
    return out


def h36m_project(x_world: np.ndarray, cam: dict) -> np.ndarray:
    """Human3.6M's ``project_point_radial`` (its own tangential formula), ``(N, 2)`` px."""
    R, T = cam["R"], cam["T"]
    f = np.array([[cam["fx"]], [cam["fy"]]])
    c = np.array([[cam["cx"]], [cam["cy"]]])
    k, p = cam["k"], cam["p"]
    n = x_world.shape[0]
    xcam = R.dot(x_world.T - T)
    y = xcam[:2] / xcam[2]
    r2 = np.sum(y ** 2, axis=0)
    radial = 1 + np.einsum("ij,ij->j", np.tile(k, (1, n)), np.array([r2, r2 ** 2, r2 ** 3]))
    tan = p[0] * y[1] + p[1] * y[0]
    y = y * np.tile(radial + tan, (2, 1)) + np.outer(np.array([p[1], p[0]]).reshape(-1), r2)
    return (f * y + c).T


def toolbox_camera(cam: Camera) -> dict:
    return {"R": cam.R.copy(), "T": cam.center.reshape(3, 1), "fx": cam.K[0, 0],
            "fy": cam.K[1, 1], "cx": cam.K[0, 2], "cy": cam.K[1, 2],
            "k": cam.dist[[0, 1, 4]].reshape(3, 1), "p": cam.dist[2:4].reshape(2, 1)}


def infer_box(pose_cam: np.ndarray, cam: dict) -> np.ndarray:
    """``generate_labels._infer_box``: root +- (1000, 900/1100) mm, pinhole projection."""
    root = pose_cam[0]
    tl, br = root.copy(), root.copy()
    tl[:2] -= (1000.0, 900.0)
    br[:2] += (1000.0, 1100.0)

    def proj(x):
        return np.array([x[0] / x[2] * cam["fx"] + cam["cx"], x[1] / x[2] * cam["fy"] + cam["cy"]])

    return np.concatenate([proj(tl), proj(br)])


def h36m_entries(subjects=(9, 11), actions=(2, 15), num_frames: int = 3, seed: int = 0,
                 with_real_key: bool = True):
    """Entries as ``generate_labels.py`` writes them, and the true world poses by key."""
    rng = np.random.default_rng(seed)
    entries, truth, cnt = [], {}, 0
    universal = np.linspace(0.8, 1.2, 17)  # bone-length factors of the "universal" skeleton
    for s in subjects:
        rig = h36m_cameras(f"S{s}")
        for a in actions:
            for sa in (1,):
                world = h36m_poses(num_frames, rng)
                world_u = world.copy()
                for f in range(num_frames):  # same joint angles, other bone lengths
                    world_u[f] = world[f, :1] + (world[f] - world[f, :1]) * universal[:, None]
                for c, cam in enumerate(rig, start=1):
                    cd = toolbox_camera(cam)
                    sub = f"s_{s:02d}_act_{a:02d}_subact_{sa:02d}_ca_{c:02d}"
                    for i in range(num_frames):
                        truth[(s, a, sa, i + 1)] = world[i]
                        pose_cam = (cam.R @ world[i].T).T + cam.t
                        d = {
                            "image": f"{sub}/{sub}_{i + 1:06d}.jpg",
                            "joints_2d": h36m_project(world[i], cd),
                            "joints_3d": (cam.R @ world_u[i].T).T + cam.t,
                            "joints_vis": np.ones((17, 3)),
                            "video_id": cnt, "image_id": i + 1, "subject": s, "action": a,
                            "subaction": sa, "camera_id": c - 1, "source": "h36m",
                            "camera": cd,
                        }
                        if with_real_key:
                            d["joints_3d_camera"] = pose_cam
                        box = infer_box(pose_cam, cd)
                        d["center"] = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]))
                        d["scale"] = ((box[2] - box[0]) / 200.0, (box[3] - box[1]) / 200.0)
                        d["box"] = box
                        entries.append(d)
                    cnt += 1
    return entries, truth


def write_h36m_toolbox(root: Path, entries: list[dict], split: str = "validation",
                       images: str = "folder") -> Path:
    """``annot/h36m_<split>.pkl`` and flat-grey images of the cameras' sizes."""
    (root / "annot").mkdir(parents=True, exist_ok=True)
    pkl = root / "annot" / f"h36m_{split}.pkl"
    pkl.write_bytes(pickle.dumps(entries))
    blobs = {}
    for e in entries:
        W, H = H36M_IMAGE_SIZES[H36M_CAMERA_IDS[e["camera_id"]]]
        img = np.full((H, W, 3), 40 + 10 * e["camera_id"], np.uint8)
        blobs[e["image"]] = cv2.imencode(".jpg", img)[1].tobytes()
    if images == "folder":
        for name, data in blobs.items():
            (root / "images" / name).parent.mkdir(parents=True, exist_ok=True)
            (root / "images" / name).write_bytes(data)
    else:
        with zipfile.ZipFile(root / "images.zip", "w") as zf:
            for name, data in blobs.items():
                zf.writestr(f"images/{name}", data)
    return pkl


def write_camera_data(path: Path, subjects=(9, 11)) -> None:
    """``camera_data.pkl``: ``{(subject, camera 1..4): (R, T, f, c, k, p, name)}``."""
    data = {}
    for s in subjects:
        for c, cam in enumerate(h36m_cameras(f"S{s}"), start=1):
            cd = toolbox_camera(cam)
            data[(s, c)] = (cd["R"], cd["T"], np.array([[cd["fx"]], [cd["fy"]]]),
                            np.array([[cd["cx"]], [cd["cy"]]]), cd["k"], cd["p"], cam.name)
    path.write_bytes(pickle.dumps(data))
