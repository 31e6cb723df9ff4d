"""Camera rigs for synthetic scenes, chosen by a short spec string (one grammar for the
scene builder, ``imupose synth`` and training)::

    SPEC := "h36m:" SUBJECT ("," SUBJECT)*    one real Human3.6M 4-camera rig per subject
          | "ring:" V                         V >= 2 cameras evenly on a circle

``"h36m:S9"`` is the real rig of subject S9 (world Z up, mm, floor at z = 0: the camera
centres are 1.48-1.59 m above it); ``"h36m"`` alone means S9. ``"ring:V"`` is generated
(:class:`RingConfig`), also Z up with the floor at z = 0. The kind is case-insensitive and
blanks around the parts are ignored. Every rig of this module shares that world
convention, so the synthetic motion is placed the same way on all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError
from imupose.geometry.camera import Camera
from imupose.synthetic.camera_rigs import h36m_cameras, ring_rig

WORLD_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class RingConfig:
    """A generated ring of cameras looking at the capture volume.

    Attributes:
        radius_mm: horizontal distance of every camera from the ring's centre.
        height_mm: camera height above the floor.
        target_height_mm: height of the point all cameras look at (above the ring centre).
        focal_px: focal length in pixels (square pixels, principal point at the centre).
        image_size: ``(width, height)`` of the full images.
    """

    radius_mm: float = 4500.0
    height_mm: float = 1600.0
    target_height_mm: float = 900.0
    focal_px: float = 1150.0
    image_size: tuple[int, int] = (1000, 1000)


class RigSpecError(ImuposeError):
    """A rig spec outside the grammar (module docstring); ``expected`` and ``got`` say how,
    so a config reader can name its own file and key."""

    def __init__(self, spec: str, expected: str, got: object | None = None) -> None:
        self.spec, self.expected, self.got = spec, expected, got
        tail = "" if got is None else f", got {got}"
        super().__init__(f"rig {spec!r}: expected {expected}{tail}")


@dataclass(frozen=True)
class RigSpec:
    """A parsed spec: ``kind`` ``"h36m"`` with its ``subjects``, or ``"ring"`` with
    ``views`` cameras."""

    kind: str
    subjects: tuple[str, ...] = ()
    views: int = 0

    @property
    def num_rigs(self) -> int:
        return len(self.subjects) if self.kind == "h36m" else 1


GRAMMAR = "'h36m:SUBJECT[,SUBJECT...]' or 'ring:V'"


def parse_rig_spec(spec: str) -> RigSpec:
    """The one parser of rig specs (module docstring); :class:`RigSpecError` otherwise."""
    if not isinstance(spec, str):
        raise RigSpecError(str(spec), GRAMMAR, type(spec).__name__)
    kind, _, arg = spec.partition(":")
    kind = kind.strip().lower()
    if kind == "h36m":
        subjects = tuple(s.strip() for s in arg.split(",")) if arg.strip() else ("S9",)
        if not all(subjects):
            raise RigSpecError(spec, "Human3.6M subjects S1 ... S11, separated by commas",
                               repr(arg))
        return RigSpec("h36m", subjects=subjects)
    if kind == "ring":
        try:
            views = int(arg.strip())
        except ValueError:
            views = 0
        if views < 2:
            raise RigSpecError(spec, "'ring:V' with V >= 2 cameras", repr(arg.strip()))
        return RigSpec("ring", views=views)
    raise RigSpecError(spec, GRAMMAR)


def make_rigs(spec: str, ring: RingConfig = RingConfig()) -> list[list[Camera]]:
    """The rigs of ``spec``: one per Human3.6M subject of ``"h36m:S1,S5"``, one ring."""
    parsed = parse_rig_spec(spec)
    if parsed.kind == "ring":
        return [ring_rig(
            parsed.views, radius_mm=ring.radius_mm, height_mm=ring.height_mm,
            target=(0.0, 0.0, ring.target_height_mm), image_size=ring.image_size,
            focal_px=ring.focal_px, up=WORLD_UP,
        )]
    rigs = []
    for subject in parsed.subjects:
        try:
            rigs.append(h36m_cameras(subject))
        except (KeyError, ValueError) as e:
            raise RigSpecError(spec, "Human3.6M subjects S1 ... S11",
                               f"{subject!r} ({e})") from None
    return rigs


def make_rig(spec: str, ring: RingConfig = RingConfig()) -> list[Camera]:
    """The cameras of a one-rig ``spec``: ``"h36m:S1"`` ... ``"h36m:S11"`` or ``"ring:V"``."""
    parsed = parse_rig_spec(spec)
    if parsed.num_rigs != 1:
        raise RigSpecError(spec, "one rig ('h36m:SUBJECT' or 'ring:V')",
                           f"{parsed.num_rigs} subjects")
    return make_rigs(spec, ring)[0]


def capture_center(cameras: list[Camera]) -> np.ndarray:
    """``(3,)`` floor point (z = 0) below the point closest to all optical axes, mm.

    The least-squares point ``argmin_x sum_v |P_v (x - C_v)|^2`` with ``P_v = I - d_v d_v^T``
    (``d_v`` the optical axis, ``C_v`` the centre) is where the cameras look; its floor
    projection is where the synthetic person is centred. For Human3.6M S9 it is
    (52, 372, 0): the cameras look at roughly the world origin.
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in cameras:
        d = cam.R[2]  # optical axis in the world (third row of R)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ cam.center
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    return x - WORLD_UP * (x @ WORLD_UP)
