r"""The paper's dataset protocols: which subjects, sequences and cameras train and test.

Total Capture (Zhang et al. 2020, following Trumble et al.; the TotalCapture-Toolbox
``config.yaml``): train on subjects 1-3, ROM 1-3, Walking 1 and 3, Freestyle 1-2, Acting
1-2; test on Walking 2, Freestyle 3, Acting 3 of all five subjects; cameras 1, 3, 5, 7;
results by seen (S1-3) and unseen (S4-5) subjects (Table 3).
Human3.6M (H36M-Toolbox ``generate_labels.py``): train S1, 5, 6, 7, 8; test S9, 11; all
four cameras; actions 2-16 (Table 4, virtual IMUs from ground truth).

The paper's table layouts over these protocols are presentation:
:mod:`imupose.dataset_tables`.
"""

from __future__ import annotations

from dataclasses import dataclass

from imupose.errors import ImuposeError

from .totalcapture.names import ACTION_IDS


@dataclass(frozen=True)
class TotalCaptureProtocol:
    train_subjects: tuple[int, ...] = (1, 2, 3)
    train_sequences: tuple[tuple[str, int], ...] = (
        ("rom", 1), ("rom", 2), ("rom", 3), ("walking", 1), ("walking", 3),
        ("freestyle", 1), ("freestyle", 2), ("acting", 1), ("acting", 2),
    )
    test_subjects: tuple[int, ...] = (1, 2, 3, 4, 5)
    test_sequences: tuple[tuple[str, int], ...] = (("walking", 2), ("freestyle", 3), ("acting", 3))
    cameras: tuple[int, ...] = (1, 3, 5, 7)  # 1-based, as in the file names
    seen_subjects: tuple[int, ...] = (1, 2, 3)
    unseen_subjects: tuple[int, ...] = (4, 5)

    def sequences(self, split: str) -> list[tuple[int, str, int]]:
        """``(subject, action, subaction)`` of ``"train"`` or ``"test"``."""
        if split == "train":
            return [(s, a, i) for s in self.train_subjects for a, i in self.train_sequences]
        if split == "test":
            return [(s, a, i) for s in self.test_subjects for a, i in self.test_sequences]
        raise ImuposeError(f"unknown split {split!r}; expected 'train' or 'test'")

    @property
    def camera_ids(self) -> tuple[int, ...]:
        """0-based camera ids (the toolbox pickles' ``camera_id``)."""
        return tuple(c - 1 for c in self.cameras)


@dataclass(frozen=True)
class H36MProtocol:
    train_subjects: tuple[int, ...] = (1, 5, 6, 7, 8)
    test_subjects: tuple[int, ...] = (9, 11)
    actions: tuple[int, ...] = tuple(range(2, 17))
    cameras: tuple[int, ...] = (1, 2, 3, 4)

    def subjects(self, split: str) -> tuple[int, ...]:
        if split == "train":
            return self.train_subjects
        if split == "test":
            return self.test_subjects
        raise ImuposeError(f"unknown split {split!r}; expected 'train' or 'test'")

    @property
    def camera_ids(self) -> tuple[int, ...]:
        return tuple(c - 1 for c in self.cameras)


TOTALCAPTURE = TotalCaptureProtocol()
H36M = H36MProtocol()

H36M_ACTION_NAMES: dict[int, str] = {
    2: "Directions", 3: "Discussion", 4: "Eating", 5: "Greeting", 6: "Phoning", 7: "Photo",
    8: "Posing", 9: "Purchases", 10: "Sitting", 11: "SittingDown", 12: "Smoking",
    13: "Waiting", 14: "WalkDog", 15: "Walking", 16: "WalkTogether",
}


def totalcapture_action_id(name: str) -> int:
    return ACTION_IDS[name.lower()]
