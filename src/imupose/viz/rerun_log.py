"""An interactive 3D view of a demo run as a rerun recording (optional extra ``viewer``).

``DIR/demo.rrd`` holds, per frame (timeline ``frame``): the ground-truth and estimated
skeletons as 3D line strips (world mm; estimates coloured left blue / right red), the
cameras (pinhole + pose, world -> camera ``x_cam = R x + t``) with their rendered crops.
Open it with ``rerun DIR/demo.rrd``. Without rerun-sdk installed the demo says so and skips.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imupose.viz.common import GT_COLOUR, limb_colours

INSTALL_HINT = "pip install 'imupose[viewer]' (rerun-sdk)"


def _rgb(hex_colour: str) -> list[int]:
    return [int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)]


def log_demo_rerun(path: str | Path, result, method: str) -> str:
    """Write the recording of a :class:`imupose.pipelines.demo.DemoResult` with the poses of
    ``method`` (a key of ``result.poses``); returns a message."""
    try:
        import rerun as rr
    except ImportError:
        return f"--rerun: skipped, rerun-sdk is not installed ({INSTALL_HINT})"
    b, ds = result.bundle, result.dataset
    sk = b.skeleton
    limbs = np.array(sk.limbs)  # (J-1, 2)
    colours = np.array([_rgb(c) for c in limb_colours(sk)], dtype=np.uint8)
    from imupose.io_safety import check_output

    check_output(path)  # rerun streams into the file itself: checked, not atomic
    rr.init("imupose_demo", spawn=False)
    rr.save(str(path))
    for v in range(b.num_views):
        name = str(b.camera_names[v]) if b.camera_names is not None else str(v)
        rr.log(f"world/cam_{name}", rr.Transform3D(
            translation=-b.R[v].T @ b.t[v], mat3x3=b.R[v].T), static=True)
    for n in range(b.num_frames):
        if hasattr(rr, "set_time"):  # rerun >= 0.23
            rr.set_time("frame", sequence=n)
        else:
            rr.set_time_sequence("frame", n)
        rr.log("world/ground_truth", rr.LineStrips3D(
            b.joints_3d[n][limbs], colors=[_rgb(GT_COLOUR)] * len(limbs)))
        est = result.poses[method][n]
        ok = np.isfinite(est[limbs]).all(axis=(1, 2))
        rr.log("world/orn_orpsm", rr.LineStrips3D(est[limbs][ok], colors=colours[ok]))
        for v in range(b.num_views):
            name = str(b.camera_names[v]) if b.camera_names is not None else str(v)
            rr.log(f"views/{name}", rr.Image(ds.images[n, v]))
    return f"rerun recording: {path} (open with: rerun {path})"
