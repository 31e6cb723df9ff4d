"""The fixed train/test split of the shared CMU clips, by clip (the one place it lives).

Clips are ``SSS_TT`` (CMU subject, trial), the files of the repository's ``data/mocap/cmu``
(read through :func:`imupose.synthetic.mocap.resolve_mocap_dir`). The test split
holds a variety of motions: walks (flat and uneven), a run, a dance pair, basketball
dribbles and swordplay; the train split holds the rest (including the jump, the punches and
the other dances). Four test clips ship in ``imupose/assets/mocap`` for the tests and demo.
"""

from __future__ import annotations

from imupose.errors import ImuposeError

TEST_CLIPS: tuple[str, ...] = (
    "002_03",  # run/jog
    "002_07",  # swordplay
    "003_02",  # walk on uneven terrain
    "005_03",  # dance: sideways arabesque, turn step, folding arms
    "005_11",  # dance: sideways steps, pirouette
    "006_03",  # basketball: forward dribble
    "006_06",  # basketball: backward dribble
    "007_02",  # walk
)

TRAIN_CLIPS: tuple[str, ...] = (
    "002_01", "002_02", "002_04", "002_05",
    "003_01",
    "005_01", "005_02", "005_04", "005_05", "005_06", "005_07", "005_08", "005_09", "005_10",
    "005_12",
    "006_01", "006_02", "006_04", "006_05", "006_07",
    "007_01", "007_03", "007_04", "007_05", "007_06", "007_07",
)

# Clips copied into imupose/assets/mocap (all from TEST_CLIPS).
SHIPPED_CLIPS: tuple[str, ...] = ("002_03", "002_07", "005_03", "006_03")

# Short action label per clip (from the CMU motion list's descriptions), the bundles' action.
CLIP_ACTIONS: dict[str, str] = {
    "002_01": "walk", "002_02": "walk", "002_03": "run", "002_04": "jump",
    "002_05": "punch", "002_07": "swordplay", "003_01": "terrain-walk", "003_02": "terrain-walk",
    "005_01": "walk",
    **{f"005_{t:02d}": "dance" for t in range(2, 13)},
    "006_01": "walk",
    **{f"006_{t:02d}": "basketball" for t in range(2, 8)},
    **{f"007_{t:02d}": "walk" for t in range(1, 8)},
}

SPLITS: dict[str, tuple[str, ...]] = {"train": TRAIN_CLIPS, "test": TEST_CLIPS}


def clip_action(clip_id: str) -> str:
    """The short action label of a CMU clip id, ``"unknown"`` for clips not listed."""
    return CLIP_ACTIONS.get(clip_id, "unknown")


def split_clips(split: str) -> tuple[str, ...]:
    """The clip ids of ``split`` (``"train"`` or ``"test"``)."""
    try:
        return SPLITS[split]
    except KeyError:
        raise ImuposeError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}") from None
