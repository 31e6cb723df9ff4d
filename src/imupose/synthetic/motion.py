r"""Real motion placed in a rig's world: up axis, floor, centre, heading, rigid limbs.

The rigs of :mod:`imupose.synthetic.rigs` are Z up with the floor at z = 0. A BVH clip (Y up for
the shipped CC_Base clips) is turned so its up axis becomes Z, turned by a yaw ``psi``
about Z, then shifted::

    x_world = Rz(psi) @ U @ x_bvh + s       U: bvh up -> +Z (Rx(+90 deg) for Y up)
    R_world_bone = Rz(psi) @ U @ R_bvh_bone

The shift ``s`` puts the floor under the feet -- the ``floor_percentile`` low percentile of
the lower ankle's height sits at ``ankle_height_mm`` (a standing ankle joint is ~8 cm above
the sole) -- and the middle of the root's horizontal bounding box on the rig's capture
centre. Per clip, so walking on uneven terrain or a clip recorded off-centre both end up on
the floor in the middle of the room.

Rigid limbs: the torso limbs of ``totalcapture16`` (root-belly, belly-neck, neck-head,
neck-shoulders) span several BVH spine/neck/clavicle joints and change length by a few mm
as the spine bends. With ``rigid_limbs`` every limb is rebuilt root outwards with its
clip-median length along its true direction, so limb lengths are exactly constant, as the
pictorial-structure model assumes. Limb *directions* -- what the IMUs measure -- are
unchanged, and the eight IMU limbs are single rigid BVH bones anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError
from imupose.formats.bvh import SkeletonMotion, axis_rotation
from imupose.skeleton import Skeleton, get_skeleton


@dataclass(frozen=True)
class PlacementConfig:
    """How a clip is put into the rig's world (module docstring).

    Attributes:
        random_yaw: turn each clip by a uniformly random heading (else ``yaw_deg``).
        yaw_deg: heading used when ``random_yaw`` is False.
        ankle_height_mm: height of the ankle joints above the floor when standing.
        floor_percentile: low percentile of the lower ankle height put at that height.
        rigid_limbs: rebuild limbs with constant (clip-median) lengths.
    """

    random_yaw: bool = True
    yaw_deg: float = 0.0
    ankle_height_mm: float = 80.0
    floor_percentile: float = 5.0
    rigid_limbs: bool = True


@dataclass
class PlacedMotion:
    """One clip in the world frame of a rig.

    Attributes:
        joints: ``(F, J, 3)`` world mm (Z up, floor z = 0).
        bone_rotations: ``(F, L, 3, 3)`` bone -> world rotations of the IMU limbs' bones.
        limb_dirs: ``(F, L, 3)`` unit IMU limb directions parent -> child.
        yaw: heading applied, radians. skeleton: the preset.
    """

    joints: np.ndarray
    bone_rotations: np.ndarray
    limb_dirs: np.ndarray
    yaw: float
    skeleton: Skeleton


def up_to_z(up_axis: int) -> np.ndarray:
    """``(3, 3)`` right-handed rotation taking the unit ``up_axis`` (0/1/2) to +Z.

    Exact signed permutations (``Rx(+90 deg)`` for Y up, ``Ry(-90 deg)`` for X up), not
    ``axis_rotation`` of a quarter turn, whose ``cos(pi / 2)`` is 6e-17 instead of 0.
    """
    if up_axis == 2:
        return np.eye(3)
    if up_axis == 1:
        return np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # y -> z, z -> -y
    if up_axis == 0:
        return np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])  # x -> z, z -> -x
    raise ImuposeError(f"up_axis must be 0, 1 or 2, got {up_axis}")


def rigidify(joints: np.ndarray, skeleton: Skeleton, lengths: np.ndarray | None = None):
    """Rebuild ``(F, J, 3)`` joints root outwards with constant limb lengths.

    Args:
        joints: ``(F, J, 3)``. lengths: ``(J,)`` per joint (its limb to its parent; the
            root's entry unused); the per-limb median over frames if None.
    Returns:
        ``(F, J, 3)`` joints whose limbs have the same directions and constant lengths.
    """
    out = joints.copy()
    if lengths is None:
        lengths = np.zeros(skeleton.num_joints)
        for p, c in skeleton.limbs:
            lengths[c] = np.median(np.linalg.norm(joints[:, c] - joints[:, p], axis=-1))
    for c in skeleton.topological_order:
        p = skeleton.parents[c]
        if p < 0:
            continue
        d = joints[:, c] - joints[:, p]
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        out[:, c] = out[:, p] + lengths[c] * d
    return out


def place_motion(
    motion: SkeletonMotion,
    center: np.ndarray,
    config: PlacementConfig,
    rng: np.random.Generator | None,
    yaw: float | None = None,
) -> PlacedMotion:
    """Put ``motion`` on the floor of a Z-up rig, centred on ``center`` ``(3,)`` (mm).

    ``yaw`` (radians) overrides the config's heading; else it is drawn from ``rng`` when
    ``config.random_yaw``.
    """
    skeleton = get_skeleton(motion.skeleton)
    if yaw is None:
        yaw = float(rng.uniform(0, 2 * np.pi)) if config.random_yaw else np.deg2rad(
            config.yaw_deg)
    M = axis_rotation(2, yaw) @ up_to_z(motion.up_axis)  # (3, 3) bvh -> world
    joints = motion.joints @ M.T  # (F, J, 3)
    if config.rigid_limbs:
        joints = rigidify(joints, skeleton)
    ankles = joints[:, [skeleton.index("lankle"), skeleton.index("rankle")], 2].min(axis=1)
    shift = np.zeros(3)
    shift[2] = config.ankle_height_mm - np.percentile(ankles, config.floor_percentile)
    root_xy = joints[:, skeleton.root, :2]
    shift[:2] = np.asarray(center, dtype=np.float64)[:2] - (root_xy.min(0) + root_xy.max(0)) / 2
    joints = joints + shift
    bones = np.einsum("ij,fljk->flik", M, motion.bone_rotations)  # (F, L, 3, 3)
    idx = skeleton.imu_limb_indices
    d = joints[:, idx[:, 1]] - joints[:, idx[:, 0]]  # (F, L, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return PlacedMotion(joints=joints, bone_rotations=bones, limb_dirs=d, yaw=yaw,
                        skeleton=skeleton)
