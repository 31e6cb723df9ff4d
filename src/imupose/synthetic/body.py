r"""A body made of capsules around the bones of a skeleton, for rendering and occlusion.

A capsule is the set of points within ``radius`` of the segment ``a -> b`` (world mm)::

    capsule(a, b, r) = { x : min_{s in [0, 1]} || x - (a + s (b - a)) || <= r }

The body (:func:`build_capsules`) is defined by joint *names*, so it works for any preset
that has the usual limb joints (``totalcapture16``, ``h36m17``):

- legs: hip -> knee (thigh), knee -> ankle (calf), a foot from the ankle pointing forward
  (the pelvis' forward direction made perpendicular to the shin);
- arms: shoulder -> elbow, elbow -> wrist, a hand extending the forearm past the wrist;
- torso: a thick central capsule root -> (just below) neck, two flanks hip -> shoulder for
  the width, a pelvis rhip -> lhip and a shoulder girdle lshoulder -> rshoulder;
- a neck neck -> head and a head sphere (a capsule with ``a == b``) at the head joint.

Which capsules can hide a joint (:func:`own_capsules`): none that contain it (one sees
their surface over the joint), and for the midline joints also the trunk they sit in
(``root``: the trunk and the tops of both thighs that merge into the pelvis; ``belly``:
the trunk; ``neck``: the trunk, neck and head; ``head``: neck and head). Without that, the
flanks and hip caps, which overlap inside the trunk, would hide the pelvis centre from a
side view; an annotator sees it through the pelvis. Side joints (hips, shoulders) get
containment only, so the near flank does hide the far shoulder from the side.

The person's forward direction is ``f = left x up`` with ``left = lhip - rhip`` and
``up = neck - root`` (a person facing +y with +z up has their left hand at -x).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from imupose.errors import ShapeError
from imupose.skeleton import TOTALCAPTURE16, Skeleton

LEFT, CENTRE, RIGHT = 1, 0, -1


@dataclass(frozen=True)
class BodyShape:
    """Capsule radii and extra segment lengths of the body, mm.

    Defaults are those of an average adult; :meth:`sample` varies them.
    """

    thigh: float = 75.0
    calf: float = 55.0
    foot: float = 40.0
    foot_length: float = 140.0
    upper_arm: float = 45.0
    forearm: float = 38.0
    hand: float = 40.0
    hand_length: float = 80.0
    torso: float = 150.0
    torso_top_inset: float = 150.0  # the top cap ends at the neck base, below the head
    flank: float = 95.0
    pelvis: float = 100.0
    shoulder_girdle: float = 65.0
    neck: float = 55.0
    head: float = 100.0

    @classmethod
    def sample(cls, rng: np.random.Generator, spread: float = 0.12) -> BodyShape:
        """A random body: a global log-normal scale times a smaller per-part one.

        Left and right parts share their radii (fields are per part type already).
        """
        base = cls()
        overall = float(np.exp(rng.normal(0.0, spread)))
        values = {
            f.name: getattr(base, f.name) * overall * float(np.exp(rng.normal(0.0, spread / 2)))
            for f in fields(cls)
        }
        return replace(base, **values)


@dataclass(frozen=True)
class Capsules:
    """Capsules of one or many bodies.

    Attributes:
        a, b: ``(..., C, 3)`` segment end points, world mm (``a == b`` for a sphere).
        radius: ``(C,)`` mm.
        side: ``(C,)`` int, ``LEFT`` (1), ``CENTRE`` (0) or ``RIGHT`` (-1).
        names: ``C`` part names, e.g. ``"lthigh"``.
    """

    a: torch.Tensor
    b: torch.Tensor
    radius: torch.Tensor
    side: np.ndarray
    names: tuple[str, ...]

    @property
    def num(self) -> int:
        return len(self.names)


def _unit(v: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(eps)


def build_capsules(
    joints: torch.Tensor | np.ndarray,
    shape: BodyShape | None = None,
    skeleton: Skeleton = TOTALCAPTURE16,
) -> Capsules:
    """The capsule body around ``joints``.

    Args:
        joints: ``(..., J, 3)`` world mm, in ``skeleton``'s joint order.
        shape: radii and lengths (default :class:`BodyShape`).
        skeleton: needs joints ``root rhip rknee rankle lhip lknee lankle neck head
            lshoulder lelbow lwrist rshoulder relbow rwrist``.
    Returns:
        :class:`Capsules` with ``a``, ``b`` of shape ``(..., C, 3)`` in ``joints``' dtype.
    """
    shape = BodyShape() if shape is None else shape
    x = torch.as_tensor(joints)
    if not x.is_floating_point():
        x = x.double()
    if x.ndim < 2 or x.shape[-2:] != (skeleton.num_joints, 3):
        raise ShapeError(
            f"joints: expected shape (..., {skeleton.num_joints}, 3), got {tuple(x.shape)}"
        )

    def j(name: str) -> torch.Tensor:
        return x[..., skeleton.index(name), :]  # (..., 3)

    root, neck, head = j("root"), j("neck"), j("head")
    up = _unit(neck - root)
    left = _unit(j("lhip") - j("rhip"))
    forward = _unit(torch.cross(left, up, dim=-1))
    torso_top = neck - up * shape.torso_top_inset

    parts: list[tuple[str, torch.Tensor, torch.Tensor, float, int]] = []
    for s, side in (("l", LEFT), ("r", RIGHT)):
        hip, knee, ankle = j(s + "hip"), j(s + "knee"), j(s + "ankle")
        shoulder, elbow, wrist = j(s + "shoulder"), j(s + "elbow"), j(s + "wrist")
        shin = _unit(ankle - knee)
        foot_dir = _unit(forward - (forward * shin).sum(-1, keepdim=True) * shin)
        hand_dir = _unit(wrist - elbow)
        parts += [
            (s + "thigh", hip, knee, shape.thigh, side),
            (s + "calf", knee, ankle, shape.calf, side),
            (s + "foot", ankle, ankle + foot_dir * shape.foot_length, shape.foot, side),
            (s + "upperarm", shoulder, elbow, shape.upper_arm, side),
            (s + "forearm", elbow, wrist, shape.forearm, side),
            (s + "hand", wrist, wrist + hand_dir * shape.hand_length, shape.hand, side),
            (s + "flank", hip, shoulder, shape.flank, side),
        ]
    parts += [
        ("torso", root, torso_top, shape.torso, CENTRE),
        ("pelvis", j("rhip"), j("lhip"), shape.pelvis, CENTRE),
        ("shoulders", j("rshoulder"), j("lshoulder"), shape.shoulder_girdle, CENTRE),
        ("neck", neck, head, shape.neck, CENTRE),
        ("head", head, head, shape.head, CENTRE),
    ]
    return Capsules(
        a=torch.stack([p[1] for p in parts], dim=-2),  # (..., C, 3)
        b=torch.stack([p[2] for p in parts], dim=-2),  # (..., C, 3)
        radius=torch.tensor([p[3] for p in parts], dtype=x.dtype, device=x.device),
        side=np.array([p[4] for p in parts], dtype=np.int64),
        names=tuple(p[0] for p in parts),
    )


_TRUNK = ("torso", "pelvis", "lflank", "rflank", "shoulders")
MIDLINE_OWN_PARTS: dict[str, tuple[str, ...]] = {
    "root": _TRUNK + ("lthigh", "rthigh"),
    "belly": _TRUNK,
    "neck": _TRUNK + ("neck", "head"),
    "head": ("neck", "head"),
}


def own_capsules(
    joints: torch.Tensor, capsules: Capsules, skeleton: Skeleton = TOTALCAPTURE16
) -> torch.Tensor:
    """``(..., J, C)`` bool: capsule ``c`` belongs to joint ``j`` (cannot occlude it).

    Args:
        joints: ``(..., J, 3)`` world mm, the joints ``capsules`` were built from.
        capsules: from :func:`build_capsules` (``a``, ``b`` ``(..., C, 3)``).
    """
    inside = point_segment_distance(
        joints.unsqueeze(-2), capsules.a.unsqueeze(-3), capsules.b.unsqueeze(-3)
    ) <= capsules.radius  # (..., J, C)
    extra = torch.zeros(inside.shape[-2:], dtype=torch.bool, device=inside.device)  # (J, C)
    for name, parts in MIDLINE_OWN_PARTS.items():
        if name in skeleton.joint_names:
            for part in parts:
                if part in capsules.names:
                    extra[skeleton.index(name), capsules.names.index(part)] = True
    return inside | extra


def point_segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distance from points ``p`` to segments ``a -> b``: ``(..., 3)`` broadcast -> ``(...)``."""
    ab = b - a
    s = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)
    s = s.clamp(0.0, 1.0)
    return (p - (a + s.unsqueeze(-1) * ab)).norm(dim=-1)


def segment_segment_distance(
    p0: torch.Tensor, p1: torch.Tensor, q0: torch.Tensor, q1: torch.Tensor
) -> torch.Tensor:
    """Minimum distance between segments ``p0 -> p1`` and ``q0 -> q1``.

    All arguments ``(..., 3)``, broadcast; returns ``(...)``. Closest points by clamping
    (Ericson, Real-Time Collision Detection, 5.1.9), degenerate segments included.
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = (d1 * d1).sum(-1)
    e = (d2 * d2).sum(-1)
    f = (d2 * r).sum(-1)
    c = (d1 * r).sum(-1)
    b = (d1 * d2).sum(-1)
    eps = 1e-9
    a_safe, e_safe = a.clamp_min(eps), e.clamp_min(eps)
    denom = a * e - b * b  # >= 0; ~0 for parallel segments
    # General case: closest point of the lines, s clamped; parallel lines pick s = 0.
    s = torch.where(denom > 1e-9 * a * e, (b * f - c * e) / denom.clamp_min(eps), 0.0)
    s = s.clamp(0.0, 1.0)
    t = (b * s + f) / e_safe
    # t outside [0, 1]: clamp it and recompute s for the clamped t.
    s = torch.where(t < 0, (-c / a_safe).clamp(0.0, 1.0), s)
    s = torch.where(t > 1, ((b - c) / a_safe).clamp(0.0, 1.0), s)
    t = t.clamp(0.0, 1.0)
    # Degenerate second segment (a point): t = 0, s from the point.
    s = torch.where(e <= eps, (-c / a_safe).clamp(0.0, 1.0), s)
    t = torch.where(e <= eps, torch.zeros_like(t), t)
    # Degenerate first segment: s = 0, t from the point.
    t = torch.where(a <= eps, (f / e_safe).clamp(0.0, 1.0), t)
    s = torch.where(a <= eps, torch.zeros_like(s), s)
    c1 = p0 + s.unsqueeze(-1) * d1
    c2 = q0 + t.unsqueeze(-1) * d2
    return (c1 - c2).norm(dim=-1)
