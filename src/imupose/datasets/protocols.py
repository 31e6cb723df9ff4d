r"""The paper's dataset protocols and its table layouts, in one place.

Total Capture (Zhang et al. 2020, following Trumble et al.; the TotalCapture-Toolbox
``config.yaml``): train on subjects 1-3, ROM 1-3, Walking 1 and 3, Freestyle 1-2, Acting
1-2; test on Walking 2, Freestyle 3, Acting 3 of all five subjects; cameras 1, 3, 5, 7;
results by seen (S1-3) and unseen (S4-5) subjects (Table 3).
Human3.6M (H36M-Toolbox ``generate_labels.py``): train S1, 5, 6, 7, 8; test S9, 11; all
four cameras; actions 2-16 (Table 4, virtual IMUs from ground truth).

Table cells are means over frames; a group's "Mean" column is the mean over all its
frames (frame-weighted), not the mean of the action columns. Empty cells print "-". The
tables are :class:`imupose.tables.Table` objects (text, CSV, JSON).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError
from imupose.skeleton import Skeleton
from imupose.tables import Table, joint_group_table

from .totalcapture.names import ACTION_ABBREV, ACTION_IDS, ACTION_NAMES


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


# --------------------------------------------------------------------------- tables


def _action_name(a) -> str:
    if isinstance(a, str):
        return a.lower()
    return ACTION_NAMES[int(a)]


def _mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def totalcapture_table3(
    errors: dict[str, np.ndarray],
    subjects: np.ndarray,
    actions: np.ndarray,
    subactions: np.ndarray,
    title: str = "Table 3: MPJPE on Total Capture",
    protocol: TotalCaptureProtocol = TOTALCAPTURE,
    unit: str = "mm",
) -> Table:
    """The paper's Table 3 from per-frame errors.

    Args:
        errors: method name -> ``(N,)`` per-frame error (mm; MPJPE or PA-MPJPE per frame).
        subjects: ``(N,)`` subject numbers. actions: ``(N,)`` action names or toolbox ids.
        subactions: ``(N,)`` sequence numbers (``2`` of Walking 2).
    Returns:
        an :class:`imupose.tables.Table`: rows = methods; columns = seen subjects W2 FS3 A3
        Mean, then unseen subjects W2 FS3 A3 Mean (the title names the subjects).
    """
    subjects = np.asarray(subjects).astype(int)
    names = np.array([_action_name(a) for a in np.asarray(actions).tolist()])
    subactions = np.asarray(subactions).astype(int)
    seqs = [f"{n}{i}" for n, i in zip(names, subactions)]
    test = [f"{a}{i}" for a, i in protocol.test_sequences]
    columns, masks = [], []
    for gname, subs in (("seen", protocol.seen_subjects), ("unseen", protocol.unseen_subjects)):
        in_group = np.isin(subjects, subs)
        for a, i in protocol.test_sequences:
            columns.append(f"{gname} {ACTION_ABBREV[a]}{i}")
            masks.append(in_group & (names == a) & (subactions == i))
        columns.append(f"{gname} Mean")
        masks.append(in_group & np.isin(seqs, test))
    seen = ",".join(map(str, protocol.seen_subjects))
    unseen = ",".join(map(str, protocol.unseen_subjects))
    table = Table(f"{title}; seen subjects S{seen} | unseen subjects S{unseen}",
                  tuple(columns), unit=unit)
    for method, e in errors.items():
        e = np.asarray(e, dtype=np.float64)
        if e.shape != subjects.shape:
            raise ImuposeError(f"table 3: errors of {method!r} have shape {e.shape}, "
                               f"metadata {subjects.shape}")
        table.add_row(method, [_mean(e[m]) for m in masks])
    return table


def action_table(
    errors: dict[str, np.ndarray], actions: np.ndarray, title: str,
    names: dict[int, str] = H36M_ACTION_NAMES, unit: str = "mm",
) -> Table:
    """Mean per-frame error per action (Human3.6M's customary layout) and the average.

    Args:
        errors: method -> ``(N,)`` per-frame errors. actions: ``(N,)`` action ids.
    """
    actions = np.asarray(actions).astype(int)
    present = [a for a in sorted(names) if np.any(actions == a)]
    table = Table(title, tuple(names[a] for a in present) + ("Avg",), unit=unit)
    for method, e in errors.items():
        e = np.asarray(e, dtype=np.float64)
        if e.shape != actions.shape:
            raise ImuposeError(f"{title}: errors of {method!r} have shape {e.shape}, "
                               f"actions {actions.shape}")
        table.add_row(method, [_mean(e[actions == a]) for a in present] + [_mean(e)])
    return table


def joint_type_table(
    errors: dict[str, np.ndarray], skeleton: Skeleton, title: str, unit: str = "mm"
) -> Table:
    """The paper's joint-type layout (Tables 1, 2, 4): :func:`imupose.tables.joint_group_table`.

    Args:
        errors: method -> ``(N, J)`` per-frame per-joint errors.
    """
    return joint_group_table(title, errors, skeleton, unit=unit)


def totalcapture_action_id(name: str) -> int:
    return ACTION_IDS[name.lower()]
