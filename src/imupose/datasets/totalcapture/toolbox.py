r"""The TotalCapture-Toolbox preprocessed form: ``totalcapture_{train,validation}.pkl``.

Each entry (``gendata/gendb.py``), one per image::

    image       's_01_act_03_subact_01_ca_01/000000.jpg' (0-based frame, action id)
    joints_2d   (16, 2) distorted image px        joints_vis  (16, 3) 1 in image, else 0
    joints_3d   (16, 3) camera frame mm           joints_gt   (16, 3) Vicon world mm
    center      (x, y) projected root px          scale       (w, h) box / 200 px
    box         (x_br, y_br, x_tl, y_tl)  (the code's order, despite its comment)
    subject, action (1 rom .. 5 freestyle), subaction, camera_id (0-based), image_id,
    video_id, source 'totalcapture', camera {R, T centre mm, fx, fy, cx, cy, distor, k, p,
    name}, bone_vec {Xsens bone: (3,) world bone vector in mm, = R(q_ref q_sensor
    conj(q_bone)) @ BVH offset}

imupose keeps the world ground truth ``joints_gt`` and turns ``bone_vec`` of the 8 limb
sensors into unit limb directions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from imupose.errors import InputFileError
from imupose.skeleton import TOTALCAPTURE16

from ..multiview_frames import MultiViewFrame
from ..toolbox_pickles import (
    ImageStore,
    camera_from_toolbox,
    entry_array,
    entry_keys,
    group_by_instant,
    load_pickle_list,
)
from .bones import limb_sensors
from .names import IMAGE_SIZE


def read_toolbox_frames(
    annotations: str | Path,
    images: str | Path | None = None,
    cameras: tuple[int, ...] = (0, 2, 4, 6),
    step: int = 1,
    image_size: tuple[int, int] = IMAGE_SIZE,
    check_images: bool = True,
    progress: bool = False,
    trusted: bool = False,
) -> list[MultiViewFrame]:
    """Multi-view frames of a TotalCapture-Toolbox pickle.

    Args:
        annotations: ``totalcapture_train.pkl`` or ``totalcapture_validation.pkl``.
        images: the ``images`` folder or ``images.zip`` (``None``: frames without images).
        cameras: 0-based camera ids, the views' order (paper: cameras 1, 3, 5, 7).
        step: keep every ``step``-th instant (the paper's code evaluates every 16th).
        check_images: verify that every referenced image exists (named error if not).
        trusted: unpickle any class (default: containers and numpy arrays only).
    Raises:
        InputFileError: a malformed pickle, an entry missing a key or with a wrong shape
            (naming the entry and key), or a missing image (naming the file or zip member).
    """
    path = Path(annotations)
    db = load_pickle_list(path, trusted)
    store = ImageStore(images) if images is not None else None
    groups, _ = group_by_instant(path, db, tuple(cameras))
    sensors = limb_sensors(TOTALCAPTURE16)
    J = TOTALCAPTURE16.num_joints
    frames = []
    for (subject, action, subaction, image_id), idx in tqdm(
        groups[::step], desc="totalcapture", disable=not progress
    ):
        cams, uv, vis, centers, scales, refs = [], [], [], [], [], []
        for i in idx:
            e = db[i]
            cams.append(camera_from_toolbox(path, i, e, image_size))
            uv.append(entry_array(path, i, e, "joints_2d", (J, 2)))
            vis.append(entry_array(path, i, e, "joints_vis", (J, None))[:, 0])
            centers.append(entry_array(path, i, e, "center", (2,)))
            scales.append(entry_array(path, i, e, "scale", (2,)))
            if store is not None:
                if "image" not in e:
                    raise InputFileError(path, f"entry {i}", "a key 'image'", entry_keys(e))
                if not isinstance(e["image"], str):
                    raise InputFileError(path, f"entry {i} key 'image'", "an image path",
                                         type(e["image"]).__name__)
                if check_images:
                    store.check(e["image"])
                refs.append(store.ref(e["image"]))
        first = db[idx[0]]
        joints_3d = entry_array(path, idx[0], first, "joints_gt", (J, 3))
        limb_dirs = _limb_dirs(path, idx[0], first, sensors)
        frames.append(MultiViewFrame(
            skeleton=TOTALCAPTURE16, subject=subject, action=action, subaction=subaction,
            frame=image_id, images=refs, cameras=cams, center=np.stack(centers),
            scale=np.stack(scales), joints_2d=np.stack(uv), visibility=np.stack(vis),
            joints_3d=joints_3d, limb_dirs=limb_dirs, camera_ids=tuple(cameras),
        ))
    return frames


def _limb_dirs(path, i: int, entry: dict, sensors: tuple[str, ...]) -> np.ndarray:
    bone_vec = entry.get("bone_vec")
    if not isinstance(bone_vec, dict):
        raise InputFileError(path, f"entry {i} key 'bone_vec'",
                             "a dict of Xsens bone -> (3,) vector", type(bone_vec).__name__)
    out = []
    for s in sensors:
        if s not in bone_vec:
            raise InputFileError(path, f"entry {i} key 'bone_vec'", f"a bone {s!r}",
                                 f"bones {entry_keys(bone_vec)}")
        where = f"entry {i} key 'bone_vec'[{s!r}]"
        try:
            v = np.asarray(bone_vec[s], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            raise InputFileError(path, where, "3 numbers", type(bone_vec[s]).__name__) from None
        if v.shape != (3,):
            raise InputFileError(path, where, "shape (3,)", v.shape)
        norm = float(np.linalg.norm(v))
        if not (np.isfinite(norm) and norm > 0):
            raise InputFileError(path, where, "a finite non-zero vector", v.tolist())
        out.append(v / norm)
    return np.stack(out)  # (8, 3)
