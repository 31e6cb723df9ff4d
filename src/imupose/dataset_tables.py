r"""The paper's result tables over its dataset protocols: Table 3 (Total Capture, seen and
unseen subjects by action), Table 4 (Human3.6M by joint type and by action).

Cells are means over frames; a group's "Mean" column is the mean over all its frames
(frame-weighted), not the mean of the action columns. Empty cells print "-". The tables are
:class:`imupose.tables.Table` objects (text, CSV, JSON). Which subjects and sequences the
protocols hold is :mod:`imupose.datasets.protocols`.
"""

from __future__ import annotations

import numpy as np

from imupose.datasets.protocols import H36M_ACTION_NAMES, TOTALCAPTURE, TotalCaptureProtocol
from imupose.datasets.totalcapture.names import ACTION_ABBREV, ACTION_NAMES
from imupose.errors import ImuposeError
from imupose.skeleton import Skeleton
from imupose.tables import Table, joint_group_table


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
