"""Write ``src/imupose/assets/limb_lengths_train.json``: training-set limb-length prior.

For every clip of the TRAIN split (``imupose.synthetic.splits.TRAIN_CLIPS``) the CMU BVH file is
read and mapped onto ``totalcapture16`` (:func:`imupose.formats.bvh.load_motion`, mm); the
prior of each limb (non-root joint -> its parent) is the median of ``||X_child - X_parent||``
over all frames of all training clips. No test clip enters. The demo's PSM/ORPSM and ORN
fusion read this file (``imupose.psm.api.load_limb_lengths``), never test ground truth.

    python scripts/make_limb_lengths.py [--mocap-dir DIR] [--out FILE]

The clips come from ``--mocap-dir``, else ``$IMUPOSE_MOCAP_DIR``, else the repository's
``data/mocap/cmu`` (:func:`imupose.synthetic.mocap.resolve_mocap_dir`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from imupose.formats.bvh import load_motion
from imupose.psm.api import save_limb_lengths
from imupose.skeleton import get_skeleton
from imupose.synthetic.mocap import clip_file
from imupose.synthetic.splits import TRAIN_CLIPS

OUT = Path(__file__).resolve().parents[1] / "src/imupose/assets/limb_lengths_train.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mocap-dir", default=None,
                        help="folder of the CMU clips (default: $IMUPOSE_MOCAP_DIR, else the "
                        "repository's data/mocap/cmu)")
    parser.add_argument("--out", default=str(OUT), help="output JSON (default: the shipped "
                        "src/imupose/assets/limb_lengths_train.json)")
    args = parser.parse_args()
    per_frame, skeleton = [], None
    for clip in TRAIN_CLIPS:
        motion = load_motion(clip_file(clip, args.mocap_dir))
        skeleton = get_skeleton(motion.skeleton)
        limbs = np.array(skeleton.limbs)  # (J-1, 2) parent, child
        d = np.linalg.norm(motion.joints[:, limbs[:, 1]] - motion.joints[:, limbs[:, 0]], axis=-1)
        per_frame.append(d)  # (F, J-1) mm
    d = np.concatenate(per_frame)
    lengths = np.median(d, axis=0)
    save_limb_lengths(args.out, skeleton, np.round(lengths, 1))
    print(f"{len(TRAIN_CLIPS)} training clips, {len(d)} frames -> {args.out}")
    for (p, c), m, lo, hi in zip(skeleton.limbs, lengths, *np.percentile(d, [5, 95], axis=0)):
        print(f"  {skeleton.joint_names[p]:>10} -> {skeleton.joint_names[c]:<10} "
              f"median {m:6.1f} mm  (5-95%: {lo:6.1f} .. {hi:6.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
