"""Kinematic skeletons: joint names, parents, limbs and the limbs that carry IMUs.

A :class:`Skeleton` is frozen and validates itself on construction. Joint ``j``'s limb is
the segment ``parents[j] -> j``; the root has parent ``-1`` and no limb. IMU limbs are
pairs of joint names ``(parent, child)``; an IMU limb direction is the unit vector from
parent to child in the world frame (docs/design.md, "Conventions"). Heatmap channels follow
``joint_names``.

Joint *types* group left/right joints for the paper's tables: ``"lknee"`` and
``"rknee"`` are both type ``"knee"``. The "six" group is the joints IMUs touch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imupose.errors import ImuposeError

SIX_JOINT_TYPES = ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree.

    Attributes:
        name: preset name (stored in bundles).
        joint_names: ``J`` unique names; heatmap channel ``j`` is joint ``j``.
        parents: ``J`` parent indices, ``-1`` for the single root.
        imu_limbs: ``L`` pairs ``(parent_name, child_name)``; each must be a limb.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    imu_limbs: tuple[tuple[str, str], ...] = field(default=())

    def __post_init__(self) -> None:
        J = len(self.joint_names)
        if len(set(self.joint_names)) != J:
            raise ImuposeError(f"skeleton {self.name!r}: joint names are not unique")
        if len(self.parents) != J:
            raise ImuposeError(
                f"skeleton {self.name!r}: {len(self.parents)} parents for {J} joints"
            )
        roots = [j for j, p in enumerate(self.parents) if p == -1]
        if len(roots) != 1:
            raise ImuposeError(f"skeleton {self.name!r}: expected one root, got {roots}")
        for j, p in enumerate(self.parents):
            if not -1 <= p < J or p == j:
                raise ImuposeError(f"skeleton {self.name!r}: bad parent {p} for joint {j}")
        # Every joint must reach the root: no cycles.
        for j in range(J):
            seen, k = set(), j
            while k != -1:
                if k in seen:
                    raise ImuposeError(f"skeleton {self.name!r}: cycle through joint {j}")
                seen.add(k)
                k = self.parents[k]
        for a, b in self.imu_limbs:
            if a not in self.joint_names or b not in self.joint_names:
                raise ImuposeError(f"skeleton {self.name!r}: IMU limb {a}->{b} names no joint")
            if self.parents[self.index(b)] != self.index(a):
                raise ImuposeError(f"skeleton {self.name!r}: IMU limb {a}->{b} is not a limb")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def root(self) -> int:
        return self.parents.index(-1)

    def index(self, joint_name: str) -> int:
        try:
            return self.joint_names.index(joint_name)
        except ValueError:
            raise ImuposeError(
                f"skeleton {self.name!r} has no joint {joint_name!r}; joints: {self.joint_names}"
            ) from None

    @property
    def limbs(self) -> tuple[tuple[int, int], ...]:
        """``(parent, child)`` index pairs, one per non-root joint, in joint order."""
        return tuple((p, j) for j, p in enumerate(self.parents) if p != -1)

    @property
    def imu_limb_indices(self) -> np.ndarray:
        """``(L, 2)`` int array of ``(parent, child)`` joint indices of the IMU limbs."""
        return np.array(
            [(self.index(a), self.index(b)) for a, b in self.imu_limbs], dtype=np.int64
        ).reshape(-1, 2)

    def children(self, joint: int) -> tuple[int, ...]:
        return tuple(j for j, p in enumerate(self.parents) if p == joint)

    @property
    def topological_order(self) -> tuple[int, ...]:
        """Joints ordered so that every parent comes before its children (root first)."""
        order, frontier = [], [self.root]
        while frontier:
            j = frontier.pop(0)
            order.append(j)
            frontier.extend(self.children(j))
        return tuple(order)

    def joint_type(self, joint: int | str) -> str:
        """``"lknee"`` -> ``"knee"``; joints without a side keep their name."""
        name = self.joint_names[joint] if isinstance(joint, int) else joint
        base = name[1:] if name[:1] in ("l", "r") and name[1:] in SIX_JOINT_TYPES else name
        return base

    @property
    def joint_types(self) -> tuple[str, ...]:
        """Distinct joint types in first-appearance order."""
        out: list[str] = []
        for j in range(self.num_joints):
            t = self.joint_type(j)
            if t not in out:
                out.append(t)
        return tuple(out)

    def group(self, group: str) -> np.ndarray:
        """Joint indices of ``"six"``, ``"others"``, ``"all"`` or a joint type."""
        types = [self.joint_type(j) for j in range(self.num_joints)]
        if group == "all":
            sel = [True] * self.num_joints
        elif group == "six":
            sel = [t in SIX_JOINT_TYPES for t in types]
        elif group == "others":
            sel = [t not in SIX_JOINT_TYPES for t in types]
        elif group in types:
            sel = [t == group for t in types]
        else:
            raise ImuposeError(f"skeleton {self.name!r}: unknown joint group {group!r}")
        return np.flatnonzero(sel)

    def mirror(self) -> np.ndarray:
        """``(J,)`` index of each joint's left/right counterpart (itself if none)."""
        out = np.arange(self.num_joints)
        for j, n in enumerate(self.joint_names):
            if n[:1] in ("l", "r") and n[1:] in SIX_JOINT_TYPES:
                out[j] = self.index(("r" if n[0] == "l" else "l") + n[1:])
        return out

    def is_left(self, joint: int) -> bool:
        n = self.joint_names[joint]
        return n[:1] == "l" and n[1:] in SIX_JOINT_TYPES


_IMU_LIMBS = (
    ("rhip", "rknee"), ("rknee", "rankle"), ("lhip", "lknee"), ("lknee", "lankle"),
    ("lshoulder", "lelbow"), ("lelbow", "lwrist"), ("rshoulder", "relbow"), ("relbow", "rwrist"),
)

TOTALCAPTURE16 = Skeleton(
    name="totalcapture16",
    joint_names=(
        "root", "rhip", "rknee", "rankle", "lhip", "lknee", "lankle", "belly",
        "neck", "head", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
    ),
    parents=(-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 8, 10, 11, 8, 13, 14),
    imu_limbs=_IMU_LIMBS,
)

H36M17 = Skeleton(
    name="h36m17",
    joint_names=(
        "root", "rhip", "rknee", "rankle", "lhip", "lknee", "lankle", "belly",
        "neck", "nose", "head", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
    ),
    parents=(-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 8, 11, 12, 8, 14, 15),
    imu_limbs=_IMU_LIMBS,
)

SKELETONS: dict[str, Skeleton] = {s.name: s for s in (TOTALCAPTURE16, H36M17)}


def get_skeleton(name: str) -> Skeleton:
    """The preset called ``name`` (``"totalcapture16"`` or ``"h36m17"``)."""
    try:
        return SKELETONS[name]
    except KeyError:
        raise ImuposeError(
            f"unknown skeleton {name!r}; expected one of {sorted(SKELETONS)}"
        ) from None
