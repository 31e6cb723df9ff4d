r"""IMU calibration from a vision-only pass: global frames and sensor limb axes from video.

Model (frames as in :mod:`imupose.imu.calibration`). Sensor ``s`` reports
``R_s(t) = R_global_sensor(t)`` (``sensor_quats``); vision gives the world limb direction
``d_s(t)`` (parent -> child, e.g. from triangulated or PSM poses). With the unknown
``G_s = R_world_global`` (one rotation shared by all sensors, or one per sensor) and the
unknown unit limb axis in sensor coordinates ``a_s = R_bone_sensor^T d_bone``::

    d_s(t) ≈ G_s R_s(t) a_s                               (every frame t)

A limb direction fixes only two of the bone's three rotational DoF per frame, but over a
moving sequence ``G`` and ``a_s`` are identifiable. Both sub-problems are closed-form:

    a-step  (G fixed):   a_s = normalise( sum_t w (G_s R_s(t))^T d_s(t) )
    G-step  (a fixed):   Wahba: G = argmax sum_{t,s} w d_s(t)^T G u_s(t),  u = R_s a_s,
                         G = U diag(1, 1, det(U V^T)) V^T  from  B = sum w d u^T = U S V^T;
                         or, with ``global_dof="heading"`` (gravity-referenced IMUs), the
                         rotation by theta about ``up`` with
                         theta = atan2( sum w up·(u × d),  sum w (u·d - (u·up)(d·up)) ).

Alternation (block coordinate ascent on the same objective) runs from several starts and
keeps the one of least robust cost; outlier frames (vision failures, a sensor that
fails) are down-weighted by IRLS with a Cauchy (or Huber) weight on the residual angle
``r = angle(G R a, d)``: ``w = 1 / (1 + (r/c)^2)``, with ``c`` annealed from 90 deg to
``robust_scale_deg``. Heading drift: :func:`track_heading` re-estimates a rotation about
``up`` over a sliding window, with the axes fixed.

Where the joint between two IMU limbs is a hinge (knee, elbow), the hinge axis
``n(t) = normalise(d_upper × d_lower)`` is a second constant direction in both sensors'
frames: :func:`estimate_hinge_axes` recovers it, and with ``a_s`` it fixes the full
sensor-to-bone rotation up to the constant bone-to-anatomical offset (``anatomical frame``:
x = limb axis, z = hinge axis). NaN readings or directions are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imupose.errors import ImuposeError, ShapeError, check_shape
from imupose.imu.heading_smoother import HeadingSmoothing, smooth_headings
from imupose.imu.quaternion import quat_wxyz_to_matrix

ROBUST_LOSSES = ("cauchy", "huber", "none")
GLOBAL_DOFS = ("full", "heading")


@dataclass(frozen=True)
class VideoCalibrationConfig:
    """Settings of :func:`calibrate_from_video`.

    Attributes:
        shared_global: one IMU-global-to-world rotation for all sensors (an Xsens-like
            suit) or one per sensor (Total Capture's per-sensor global frames).
        global_dof: ``"full"`` 3-DoF rotations or ``"heading"`` (about ``up`` only).
        up: world up axis (heading rotations turn about it).
        robust: ``"cauchy"``, ``"huber"`` or ``"none"`` (least squares).
        robust_scale_deg: final scale ``c`` of the robust weight (degrees).
        num_starts: initial global rotations tried (best robust cost wins).
        max_iters: alternation iterations per start.
        tol_deg: stop when neither ``G`` nor ``a`` moves by more than this.
        seed: random starts.
    """

    shared_global: bool = True
    global_dof: str = "full"
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    robust: str = "cauchy"
    robust_scale_deg: float = 10.0
    num_starts: int = 16
    max_iters: int = 100
    tol_deg: float = 1e-7
    seed: int = 0

    def __post_init__(self) -> None:
        if self.robust not in ROBUST_LOSSES:
            raise ImuposeError(f"VideoCalibrationConfig.robust: one of {ROBUST_LOSSES}")
        if self.global_dof not in GLOBAL_DOFS:
            raise ImuposeError(f"VideoCalibrationConfig.global_dof: one of {GLOBAL_DOFS}")
        if not (self.robust_scale_deg > 0 and self.num_starts >= 1 and self.max_iters >= 1):
            raise ImuposeError("VideoCalibrationConfig: robust_scale_deg > 0, num_starts >= 1 "
                               "and max_iters >= 1 required")
        if not np.linalg.norm(self.up) > 0:
            raise ImuposeError("VideoCalibrationConfig.up: expected a non-zero vector")


@dataclass
class VideoCalibration:
    """A calibration recovered from video.

    Attributes:
        world_from_global: ``(L, 3, 3)`` ``G_s = R_world_global`` per sensor (identical
            rows when shared).
        limb_axis_in_sensor: ``(L, 3)`` unit ``a_s``.
        residual_deg: ``(F, L)`` angle between ``G R a`` and the vision direction (NaN
            where either is missing).
        weight: ``(F, L)`` final IRLS weight (0 where missing).
        cost: robust cost of the solution (sum over valid frames).
    """

    world_from_global: np.ndarray
    limb_axis_in_sensor: np.ndarray
    residual_deg: np.ndarray
    weight: np.ndarray
    cost: float

    def limb_dirs(self, sensor_quats: np.ndarray,
                  world_from_global: np.ndarray | None = None) -> np.ndarray:
        """Calibrated world limb directions ``G_s R_s(t) a_s``.

        Args:
            sensor_quats: ``(F, L, 4)`` raw readings (NaN = missing).
            world_from_global: optional ``(F, L, 3, 3)`` per-frame global rotations (from
                :func:`track_heading`); default the constant ``self.world_from_global``.
        Returns:
            ``(F, L, 3)`` unit directions, NaN where the reading is missing.
        """
        Rs = _sensor_matrices(sensor_quats, len(self.limb_axis_in_sensor))
        G = self.world_from_global if world_from_global is None else world_from_global
        u = np.einsum("flij,lj->fli", Rs, self.limb_axis_in_sensor)  # (F, L, 3) global
        d = (G @ u[..., None])[..., 0]  # (F, L, 3) world
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


# --------------------------------------------------------------------------- helpers


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _sensor_matrices(sensor_quats: np.ndarray, L: int | None = None) -> np.ndarray:
    q = np.asarray(sensor_quats, dtype=np.float64)
    check_shape("sensor_quats", q, ("F", "L" if L is None else L, 4))
    return quat_wxyz_to_matrix(q)  # (F, L, 3, 3), NaN rows stay NaN


def rotation_about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations by ``angle`` ``(...)`` radians about the unit ``axis`` (3,)."""
    n = _unit(np.asarray(axis, dtype=np.float64))
    angle = np.asarray(angle, dtype=np.float64)
    Kx = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """``(...)`` angle (degrees) of ``Ra^T Rb`` for ``(..., 3, 3)`` rotations."""
    M = np.swapaxes(Ra, -1, -2) @ Rb
    # From the axis-angle pair (|sin| from the skew part, cos from the trace): accurate
    # at both tiny and near-180 angles.
    skew = np.stack((M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                     M[..., 1, 0] - M[..., 0, 1]), -1)
    return np.degrees(np.arctan2(np.linalg.norm(skew, axis=-1) / 2,
                                 (np.trace(M, axis1=-2, axis2=-1) - 1) / 2))


def vector_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(...)`` angle in degrees between ``(..., 3)`` vectors (NaN propagates)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
        raise ShapeError(f"vector_angle_deg: expected (..., 3) vectors, got {a.shape}, "
                         f"{b.shape}")
    # The cross product and the sums by components: the products and sums of
    # ``np.cross``, ``np.linalg.norm`` and ``np.sum`` in the same order (the same values),
    # without their generic axis handling (a third of the heading tracking's time).
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return np.degrees(np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2),
                                 a0 * b0 + a1 * b1 + a2 * b2))


def limb_dirs_from_poses(poses: np.ndarray, limbs: np.ndarray) -> np.ndarray:
    """Unit limb directions parent -> child of ``(F, J, 3)`` poses for ``(L, 2)`` limbs.

    Returns:
        ``(F, L, 3)``, NaN where a joint is missing or the limb has zero length.
    """
    poses = np.asarray(poses, dtype=np.float64)
    check_shape("poses", poses, ("F", "J", 3))
    limbs = np.asarray(limbs, dtype=np.int64).reshape(-1, 2)
    v = poses[:, limbs[:, 1]] - poses[:, limbs[:, 0]]  # (F, L, 3)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), np.nan)


def _robust_weight(r: np.ndarray, c: float, kind: str) -> np.ndarray:
    if kind == "cauchy":
        return 1.0 / (1.0 + (r / c) ** 2)
    if kind == "huber":
        return np.where(r <= c, 1.0, c / np.maximum(r, 1e-300))
    return np.ones_like(r)


def _robust_cost(r: np.ndarray, c: float, kind: str) -> np.ndarray:
    if kind == "cauchy":
        return 0.5 * c * c * np.log1p((r / c) ** 2)
    if kind == "huber":
        return np.where(r <= c, 0.5 * r * r, c * (r - 0.5 * c))
    return 0.5 * r * r


def _wahba(B: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations maximising ``trace(G^T B)`` (``B = sum w d u^T``)."""
    U, _, Vt = np.linalg.svd(B)
    D = np.ones(B.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    D[..., -1] = np.where(D[..., -1] == 0, 1.0, D[..., -1])
    return (U * D[..., None, :]) @ Vt


def _heading_solve(d: np.ndarray, u: np.ndarray, w: np.ndarray, up: np.ndarray,
                   axes: tuple[int, ...]) -> np.ndarray:
    """Angle about ``up`` maximising ``sum w d·Rot(theta) u`` (sums over ``axes``)."""
    s = np.sum(w * np.einsum("...i,i->...", np.cross(u, d), up), axis=axes)
    c = np.sum(w * (np.sum(u * d, -1) - (u @ up) * (d @ up)), axis=axes)
    return np.arctan2(s, c)


# --------------------------------------------------------------------------- calibration


def _check_inputs(sensor_quats, vision_dirs):
    Rs = _sensor_matrices(sensor_quats)
    F, L = Rs.shape[:2]
    d = np.asarray(vision_dirs, dtype=np.float64)
    check_shape("vision_dirs", d, (F, L, 3))
    valid = np.isfinite(Rs).all((-1, -2)) & np.isfinite(d).all(-1)  # (F, L)
    if not valid.any(axis=0).all():
        bad = np.flatnonzero(~valid.any(axis=0)).tolist()
        raise ImuposeError(f"calibrate_from_video: sensors {bad} have no frame with both a "
                           "reading and a vision direction")
    Rs = np.where(valid[..., None, None], Rs, 0.0)
    d = np.where(valid[..., None], _unit(np.where(valid[..., None], d, 1.0)), 0.0)
    return Rs, d, valid


def _initial_globals(config: VideoCalibrationConfig, rng: np.random.Generator) -> np.ndarray:
    """``(S, 3, 3)`` starting global rotations."""
    S = config.num_starts
    up = _unit(np.asarray(config.up, dtype=np.float64))
    if config.global_dof == "heading":
        return rotation_about(up, np.linspace(-np.pi, np.pi, S, endpoint=False))
    q = rng.normal(size=(S, 4))
    q[0] = (1.0, 0.0, 0.0, 0.0)  # identity: the IMU global frame is often near the world's
    return quat_wxyz_to_matrix(q)


def _skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 3, 3)`` cross-product matrices ``[v]x``."""
    z = np.zeros(v.shape[:-1])
    return np.stack((np.stack((z, -v[..., 2], v[..., 1]), -1),
                     np.stack((v[..., 2], z, -v[..., 0]), -1),
                     np.stack((-v[..., 1], v[..., 0], z), -1)), -2)


def _residuals(Rs, d, valid, G, a, c, kind):
    """Residual angles ``(S, F, L)`` (radians) and IRLS weights of ``G (S,L,3,3)``, ``a``."""
    u = np.einsum("flij,slj->sfli", Rs, a)  # (S, F, L, 3) global-frame axis
    pred = (G[:, None] @ u[..., None])[..., 0]  # (S, F, L, 3) world
    r = np.radians(vector_angle_deg(pred, d))
    return u, r, np.where(valid[None], _robust_weight(r, c, kind), 0.0)


def _heading_angles(G: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``(...)`` angles of ``(..., 3, 3)`` rotations about the unit ``up`` (their sine is
    ``up · vee(G - G^T) / 2``, their cosine ``(trace G - 1) / 2``)."""
    vee = np.stack((G[..., 2, 1] - G[..., 1, 2], G[..., 0, 2] - G[..., 2, 0],
                    G[..., 1, 0] - G[..., 0, 1]), -1)
    return np.arctan2(0.5 * vee @ up, 0.5 * (np.trace(G, axis1=-2, axis2=-1) - 1.0))


# Frames per chunk of :func:`_alternate_heading`: its temporaries are (L, chunk, S) arrays,
# a few MB whatever the recording's length.
ALTERNATE_CHUNK = 4096


def _alternate_heading(Rs, d, valid, theta, G, config, up, iters, anneal_from=0,
                       chunk=ALTERNATE_CHUNK):
    """:func:`_alternate` for heading globals ``G_s = Rot_up(theta_s)``: the same steps
    without ``(S, F, L, 3)`` arrays. With ``P1 = R^T d``, ``P2 = R^T (up x d)`` and
    ``P3 = (up·d) R^T up`` per frame (``(F, L, 3)`` each, computed once):

    - the a-step's ``sum_t w R^T G^T d = c W1 - s W2 + (1 - c) W3`` (``c, s`` of theta,
      ``W_k = sum_t w P_k``, one matrix product per sensor),
    - the heading step's ``sum w up·(u x d) = -a·W2`` and
      ``sum w (u·d - (u·up)(d·up)) = a·(W1 - W3)`` (``u = R a``, same weights),
    - the residual cosine ``d · G R a = c a·P1 - s a·P2 + (1 - c) a·P3`` (its sine from
      ``|G R a| = |d| = 1``).

    The new weights are summed into the next ``W_k`` chunk by chunk of frames, never
    stored. ``theta`` ``(S, L)``: the starts' angles, ``G`` their matrices."""
    shared, kind = config.shared_global, config.robust
    c_final = np.radians(config.robust_scale_deg)
    F, L = valid.shape
    RsT = np.swapaxes(Rs, -1, -2)
    P = np.concatenate((_matvec(RsT, d), _matvec(RsT, np.cross(up, d)),
                        (d @ up)[..., None] * _matvec(RsT, up)), -1)  # (F, L, 9)
    P = np.ascontiguousarray(P.transpose(1, 0, 2))  # (L, F, 9)
    dd = np.sum(d * d, -1).T  # (L, F): 1 where valid, 0 elsewhere
    vT = valid.T

    def sweep(theta, a, c, with_cost=False):
        """Weighted sums ``W`` ``(L, S, 9)`` of the weights at scale ``c`` of the
        residuals of ``(theta (S, L), a (S, L, 3))``, and their cost ``(S, L)`` (zeros
        unless ``with_cost``)."""
        ct, st = np.cos(theta).T[:, None], np.sin(theta).T[:, None]  # (L, 1, S)
        aT = a.transpose(1, 2, 0)  # (L, 3, S)
        Q = np.concatenate((ct * aT, -st * aT, (1.0 - ct) * aT), 1)  # (L, 9, S)
        W = np.zeros((L, theta.shape[0], 9))
        cost = np.zeros((L, theta.shape[0]))
        for lo in range(0, F, chunk):
            Pc = P[:, lo:lo + chunk]  # (L, f, 9)
            dot = Pc @ Q  # (L, f, S)
            r = np.arctan2(np.sqrt(np.maximum(dd[:, lo:lo + chunk, None] - dot**2, 0.0)), dot)
            ok = vT[:, lo:lo + chunk, None]
            W += np.swapaxes(np.where(ok, _robust_weight(r, c, kind), 0.0), 1, 2) @ Pc
            if with_cost:
                cost += np.sum(np.where(ok, _robust_cost(r, c_final, kind), 0.0), axis=1)
        return W, cost.T

    W = np.broadcast_to(np.einsum("lf,lfk->lk", vT.astype(np.float64), P)[:, None],
                        (L, theta.shape[0], 9))
    a = None
    for it in range(iters):
        ct, st = np.cos(theta).T[..., None], np.sin(theta).T[..., None]  # (L, S, 1)
        W1, W2, W3 = W[..., 0:3], W[..., 3:6], W[..., 6:9]
        a_new = _unit(ct * W1 - st * W2 + (1.0 - ct) * W3 + 1e-300)  # (L, S, 3)
        s_h = -np.sum(a_new * W2, -1)  # (L, S)
        c_h = np.sum(a_new * (W1 - W3), -1)
        if shared:
            s_h, c_h = (np.broadcast_to(x.sum(0, keepdims=True), x.shape) for x in (s_h, c_h))
        theta_new = np.arctan2(s_h, c_h).T  # (S, L)
        G_new = rotation_about(up, theta_new)
        a_new = a_new.transpose(1, 0, 2)  # (S, L, 3)
        c = max(c_final, np.radians(90.0) * 0.7 ** (it + anneal_from))
        W, _ = sweep(theta_new, a_new, c)
        converged = a is not None and max(rotation_angle_deg(G, G_new).max(),
                                          vector_angle_deg(a, a_new).max()) < config.tol_deg
        G, a, theta = G_new, a_new, theta_new
        if converged and c == c_final:
            break
    _, cost = sweep(theta, a, c_final, with_cost=True)
    return G, a, cost


def _alternate(Rs, d, valid, G, config, up, iters, anneal_from=0):
    """Alternation from starts ``G`` ``(S, L, 3, 3)``; returns ``G, a, cost (S, L)``.

    Heading-only globals take :func:`_alternate_heading` (the same iterations on
    per-frame sufficient statistics, frames in chunks); full rotations this loop."""
    if config.global_dof == "heading":
        theta = _heading_angles(G, up)
        if np.allclose(rotation_about(up, theta), G, atol=1e-12):
            return _alternate_heading(Rs, d, valid, theta, G, config, up, iters, anneal_from)
    shared, kind = config.shared_global, config.robust
    c_final = np.radians(config.robust_scale_deg)
    w = np.broadcast_to(valid.astype(np.float64), (G.shape[0],) + valid.shape)  # (S, F, L)
    a = None
    for it in range(iters):
        # a-step: sensor-frame limb axis (G R)^T d summed over frames.
        gd = np.einsum("slkj,flk->sflj", G, d)  # (S, F, L, 3) = G^T d
        v = np.einsum("flji,sflj->sfli", Rs, gd)  # (S, F, L, 3) = R^T G^T d
        a_new = _unit(np.sum(w[..., None] * v, axis=1) + 1e-300)  # (S, L, 3)
        u = np.einsum("flij,slj->sfli", Rs, a_new)  # (S, F, L, 3)
        if config.global_dof == "full":
            B = np.einsum("sfl,fli,sflj->slij", w, d, u)  # (S, L, 3, 3)
            if shared:
                B = np.broadcast_to(B.sum(1, keepdims=True), B.shape)
            G_new = _wahba(B)
        else:
            theta = _heading_solve(d[None], u, w, up, (1, 2) if shared else (1,))
            if shared:
                theta = np.broadcast_to(theta[:, None], G.shape[:2])  # (S, L)
            G_new = rotation_about(up, theta)
        c = max(c_final, np.radians(90.0) * 0.7 ** (it + anneal_from))
        _, r, w = _residuals(Rs, d, valid, G_new, a_new, c, kind)
        converged = a is not None and max(rotation_angle_deg(G, G_new).max(),
                                          vector_angle_deg(a, a_new).max()) < config.tol_deg
        G, a = G_new, a_new
        if converged and c == c_final:
            break
    _, r, w = _residuals(Rs, d, valid, G, a, c_final, kind)
    cost = np.sum(np.where(valid[None], _robust_cost(r, c_final, kind), 0.0), axis=1)  # (S, L)
    return G, a, cost


def _tangent_basis(a: np.ndarray) -> np.ndarray:
    """``(L, 3, 2)`` orthonormal bases of the planes orthogonal to unit ``a`` ``(L, 3)``."""
    helper = np.where(np.abs(a[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = _unit(np.cross(a, helper))
    return np.stack((e1, np.cross(a, e1)), axis=-1)


def _gauss_newton(Rs, d, valid, G, a, config, up, iters=30):
    """Joint IRLS Gauss-Newton on ``(G, a)`` from the alternation's solution ``(L,3,3), (L,3)``.

    Alternation converges linearly (slowly when ``G`` and ``a`` are coupled, as with
    per-sensor full globals); Gauss-Newton on the chordal residual ``G R a - d`` with
    ``G <- G exp([w]x)`` (or ``Rot_up(theta) G``) and ``a <- normalise(a + T b)`` finishes
    quadratically.
    """
    F, L = valid.shape
    shared, heading = config.shared_global, config.global_dof == "heading"
    ng = 1 if shared else L
    k = 1 if heading else 3
    P = ng * k + 2 * L
    c = np.radians(config.robust_scale_deg)
    for _ in range(iters):
        u = np.einsum("flij,lj->fli", Rs, a)  # (F, L, 3)
        Gu = (G[None] @ u[..., None])[..., 0]  # (F, L, 3) world
        e = Gu - d  # (F, L, 3)
        r = np.radians(vector_angle_deg(Gu, d))
        w = np.where(valid, _robust_weight(r, c, config.robust), 0.0)  # (F, L)
        if heading:
            Jg = np.cross(up, Gu)[..., None]  # (F, L, 3, 1) d/dtheta of Rot_up(theta) G u
        else:
            Jg = -G[None] @ _skew(u)  # (F, L, 3, 3) d/dw of G exp([w]x) u
        T = _tangent_basis(a)  # (L, 3, 2)
        Ja = G[None] @ Rs @ T[None]  # (F, L, 3, 2)
        H = np.zeros((P, P))
        g = np.zeros(P)
        for li in range(L):
            gi = slice(0, k) if shared else slice(li * k, (li + 1) * k)
            ai = slice(ng * k + 2 * li, ng * k + 2 * li + 2)
            J = np.concatenate((Jg[:, li], Ja[:, li]), axis=-1)  # (F, 3, k + 2)
            JtJ = np.einsum("f,fri,frj->ij", w[:, li], J, J)
            Jte = np.einsum("f,fri,fr->i", w[:, li], J, e[:, li])
            idx = np.r_[np.arange(P)[gi], np.arange(P)[ai]]
            H[np.ix_(idx, idx)] += JtJ
            g[idx] += Jte
        step = -np.linalg.lstsq(H + 1e-9 * np.eye(P), g, rcond=None)[0]
        for gi_ in range(ng):
            s_g = step[gi_ * k:(gi_ + 1) * k]
            sel = slice(None) if shared else gi_
            if heading:
                G[sel] = rotation_about(up, s_g[0]) @ G[sel]
            else:
                angle = np.linalg.norm(s_g)
                R_inc = rotation_about(s_g / angle, angle) if angle > 0 else np.eye(3)
                G[sel] = G[sel] @ R_inc
        b = step[ng * k:].reshape(L, 2)
        a = _unit(a + np.einsum("lij,lj->li", T, b))
        if np.degrees(np.abs(step).max()) < config.tol_deg:
            break
    return G, a


def calibrate_from_video(
    sensor_quats: np.ndarray,
    vision_dirs: np.ndarray,
    config: VideoCalibrationConfig | None = None,
) -> VideoCalibration:
    """Estimate the global rotation(s) and sensor-frame limb axes (module docstring).

    All ``num_starts`` starts run a short annealed alternation; the start of least robust
    cost (over all sensors when shared, per sensor otherwise) continues to convergence and
    is polished by IRLS Gauss-Newton.

    Args:
        sensor_quats: ``(F, L, 4)`` raw readings ``R_global_sensor`` (w, x, y, z), NaN =
            missing.
        vision_dirs: ``(F, L, 3)`` world limb directions from a vision-only pass (unit or
            not; NaN = missing), e.g. :func:`limb_dirs_from_poses` of triangulated poses.
    Returns:
        the :class:`VideoCalibration`.
    """
    config = config or VideoCalibrationConfig()
    Rs, d, valid = _check_inputs(sensor_quats, vision_dirs)
    L = Rs.shape[1]
    up = _unit(np.asarray(config.up, dtype=np.float64))
    rng = np.random.default_rng(config.seed)
    G0 = np.broadcast_to(_initial_globals(config, rng)[:, None], (config.num_starts, L, 3, 3))
    screen = min(config.max_iters, 12)
    G, a, cost = _alternate(Rs, d, valid, G0.copy(), config, up, screen)
    if config.shared_global:
        best = np.broadcast_to(np.argmin(cost.sum(1)), (L,))
    else:
        best = np.argmin(cost, axis=0)  # each sensor its own best start
    idx = np.arange(L)
    G, a, _ = _alternate(Rs, d, valid, G[best, idx][None].copy(), config, up,
                            max(config.max_iters - screen, 1), anneal_from=screen)
    G, a = _gauss_newton(Rs, d, valid, G[0].copy(), a[0].copy(), config, up)
    c = np.radians(config.robust_scale_deg)
    _, r, w = _residuals(Rs, d, valid, G[None], a[None], c, config.robust)
    cost = np.sum(np.where(valid, _robust_cost(r[0], c, config.robust), 0.0))
    return VideoCalibration(
        world_from_global=G, limb_axis_in_sensor=a,
        residual_deg=np.where(valid, np.degrees(r[0]), np.nan), weight=w[0], cost=float(cost),
    )


# --------------------------------------------------------------------------- heading drift


def _smoothed_delta(phi, h, r, valid, config, smoothing, frame_time_s):
    """``(F, L)`` headings of :func:`smooth_headings` per sensor (or one shared); ``r``
    ``(F, L)``: the current residual angles (radians)."""
    if frame_time_s is None:
        raise ImuposeError("track_heading: frame_time_s is required with smoothing")
    # Direction noise per sensor: the median of a 2D isotropic error's angle is 1.177 sigma.
    sigma = np.array([np.median(r[valid[:, s], s]) / 1.1774 if valid[:, s].any() else 1.0
                      for s in range(r.shape[1])])
    W = np.where(valid, h / np.maximum(sigma, np.radians(0.1)) ** 2, 0.0)  # (F, L)
    phi = np.where(valid, phi, 0.0)
    if config.shared_global:
        tot = W.sum(1, keepdims=True)
        mean = np.sum(W * phi, 1, keepdims=True) / np.where(tot > 0, tot, 1.0)
        delta = smooth_headings(mean, tot, frame_time_s, smoothing)
        return np.repeat(delta, r.shape[1], 1)
    return smooth_headings(phi, W, frame_time_s, smoothing)


def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M v`` of ``(..., 3, 3)`` matrices and ``(..., 3)`` vectors (broadcast)."""
    return np.einsum("...ij,...j->...i", M, v)


def _turned(u0: np.ndarray, up_x_u0: np.ndarray, u0_up: np.ndarray, up: np.ndarray,
            delta: np.ndarray) -> np.ndarray:
    """``(F, L, 3)``: ``u0`` turned by ``delta`` ``(F, L)`` about ``up`` (Rodrigues on the
    vectors: the ``(F, L, 3, 3)`` matrices of :func:`rotation_about` cost three times as
    much on a long recording)."""
    c, s = np.cos(delta)[..., None], np.sin(delta)[..., None]
    return c * u0 + s * up_x_u0 + ((1.0 - c[..., 0]) * u0_up)[..., None] * up


def track_heading(
    calibration: VideoCalibration,
    sensor_quats: np.ndarray,
    vision_dirs: np.ndarray,
    window: int = 61,
    config: VideoCalibrationConfig | None = None,
    iters: int = 3,
    smoothing: HeadingSmoothing | None = None,
    frame_time_s: float | None = None,
) -> np.ndarray:
    """Per-frame global rotations that follow heading drift.

    Each frame gives a heading residual ``phi(t) = atan2(up·(u × d), u·d - (u·up)(d·up))``
    between the calibrated direction ``u = G_s R_s(t) a_s`` and the vision one, with
    confidence ``|u_h| |d_h|`` (horizontal parts). ``delta(t)`` is the robust, locally
    linear fit of ``phi`` over the centred window (a local line, not a mean, so a linear
    drift is followed without lag and without bias at the ends of the clip), re-weighted
    by the Cauchy weight ``iters`` times; ``G_s(t) = Rot_up(delta(t)) G_s``. Per-sensor
    globals drift independently, a shared global as one. Frames whose window holds no
    evidence take ``delta`` of the nearest frame that has some (0 if none).

    With ``smoothing`` (and ``frame_time_s``), ``delta`` is instead the MAP estimate of a
    heading random walk with a slowly varying drift rate
    (:func:`imupose.imu.heading_smoother.smooth_headings`), each frame weighted by its
    Cauchy weight times ``|u_h| |d_h| / sigma_d^2`` (``sigma_d``: the sensor's direction
    noise, from the median residual): the smoothing adapts to how well each sensor's
    heading is observed, where a window of fixed length either chases the noise of a
    near-vertical limb or lags a well-observed drift. ``window`` is then unused.

    Args:
        sensor_quats: ``(F, L, 4)``; vision_dirs: ``(F, L, 3)`` as in
            :func:`calibrate_from_video`. window: frames per window.
        smoothing: the state-space priors (None: the sliding window).
        frame_time_s: seconds between frames (required with ``smoothing``).
    Returns:
        ``(F, L, 3, 3)`` world_from_global per frame.
    """
    config = config or VideoCalibrationConfig()
    if window < 1:
        raise ImuposeError("track_heading: window must be >= 1")
    Rs, d, valid = _check_inputs(sensor_quats, vision_dirs)
    return _track_heading(calibration, Rs, d, valid, window, config, iters, smoothing,
                          frame_time_s)


def _track_heading(calibration, Rs, d, valid, window, config, iters, smoothing,
                   frame_time_s):
    """:func:`track_heading` on the checked inputs of :func:`_check_inputs`."""
    F, L = valid.shape
    up = _unit(np.asarray(config.up, dtype=np.float64))
    u0 = _matvec(calibration.world_from_global[None],
                 _matvec(Rs, calibration.limb_axis_in_sensor[None]))  # (F, L, 3) world
    c_final = np.radians(config.robust_scale_deg)
    half = window // 2
    tau = np.arange(F, dtype=np.float64)[:, None] - F / 2  # (F, 1) centred frame index
    lo = np.clip(np.arange(F) - half, 0, F)
    hi = np.clip(np.arange(F) + half + 1, 0, F)

    def win(x):  # sums over each frame's window, (F, L)
        cs = np.concatenate((np.zeros((1, L)), np.cumsum(x, axis=0)))
        return cs[hi] - cs[lo]

    # Turning u0 by delta about up turns its horizontal part: the heading residual's
    # sine and cosine parts are those of delta = 0 rotated by -delta (no vectors needed).
    up_x_u0 = np.cross(up, u0)
    u0_up, d_up = u0 @ up, d @ up
    S0 = np.sum(up_x_u0 * d, -1)  # up·(u0 × d)
    C0 = np.sum(u0 * d, -1) - u0_up * d_up
    delta = np.zeros((F, L))
    w = valid.astype(np.float64)
    r = np.radians(vector_angle_deg(u0, d))  # (F, L) residuals at the current delta
    for _ in range(iters + 1):
        cd, sd = np.cos(delta), np.sin(delta)
        s_t, c_t = cd * S0 - sd * C0, cd * C0 + sd * S0
        phi = delta + np.arctan2(s_t, c_t)  # (F, L) heading residual of each frame
        h = w * np.hypot(s_t, c_t)
        if smoothing is not None:
            delta = _smoothed_delta(phi, h, r, valid, config, smoothing, frame_time_s)
        else:
            sums = [h, h * tau, h * tau**2, h * phi, h * tau * phi]
            if config.shared_global:
                sums = [np.repeat(x.sum(1, keepdims=True), L, 1) for x in sums]
            S0w, S1, S2, Y0, Y1 = (win(x) for x in sums)
            det = S0w * S2 - S1**2
            line = det > 1e-9 * np.maximum(S0w * S2, 1e-300)
            safe = np.where(line, det, 1.0)
            alpha = (S2 * Y0 - S1 * Y1) / safe
            beta = (S0w * Y1 - S1 * Y0) / safe
            mean = Y0 / np.where(S0w > 0, S0w, 1.0)
            delta = np.where(line, alpha + beta * tau, mean)
            for li in np.flatnonzero(~(S0w > 0).all(0)):  # windows without evidence
                ok = S0w[:, li] > 0
                if not ok.any():
                    delta[:, li] = 0.0
                else:
                    good = np.flatnonzero(ok)
                    delta[:, li] = delta[good[np.abs(good[None, :] - np.arange(F)[:, None])
                                              .argmin(1)], li]
        pred = _turned(u0, up_x_u0, u0_up, up, delta)
        r = np.radians(vector_angle_deg(pred, d))
        w = np.where(valid, _robust_weight(r, c_final, config.robust), 0.0)
    # Rot_up(delta) G = G + sin(delta) [up]x G + (1 - cos(delta)) [up]x^2 G.
    G = calibration.world_from_global
    K = _skew(up)
    sd, cd1 = np.sin(delta)[..., None, None], (1.0 - np.cos(delta))[..., None, None]
    return G[None] + sd * (K @ G)[None] + cd1 * (K @ K @ G)[None]


def calibrate_with_heading_drift(
    sensor_quats: np.ndarray,
    vision_dirs: np.ndarray,
    window: int = 61,
    config: VideoCalibrationConfig | None = None,
    rounds: int = 60,
    tol_deg: float = 1e-4,
    smoothing: HeadingSmoothing | None = None,
    frame_time_s: float | None = None,
) -> tuple[VideoCalibration, np.ndarray]:
    """:func:`calibrate_from_video`, then alternate heading tracking and the axis step.

    A constant fit of drifting readings biases the limb axes (they absorb part of the
    drift); re-fitting ``a_s = normalise(sum_t w (G_s(t) R_s(t))^T d_s(t))`` with the
    tracked ``G_s(t)`` and tracking again removes that bias in a few rounds.

    Returns:
        the calibration (``world_from_global`` = the first frame's tracked rotation) and
        ``(F, L, 3, 3)`` per-frame world_from_global.
    """
    config = config or VideoCalibrationConfig()
    cal = calibrate_from_video(sensor_quats, vision_dirs, config)
    Rs, d, valid = _check_inputs(sensor_quats, vision_dirs)
    c = np.radians(config.robust_scale_deg)
    if window < 1:
        raise ImuposeError("track_heading: window must be >= 1")
    G_t = _track_heading(cal, Rs, d, valid, window, config, 3, smoothing, frame_time_s)
    RsT = np.swapaxes(Rs, -1, -2)
    for _ in range(rounds):
        # Matrix-vector products only: (G R)^T d = R^T (G^T d), G R a = G (R a).
        v = _matvec(RsT, _matvec(np.swapaxes(G_t, -1, -2), d))  # (F, L, 3) sensor frame
        pred = _matvec(G_t, _matvec(Rs, cal.limb_axis_in_sensor[None]))
        w = np.where(valid, _robust_weight(np.radians(vector_angle_deg(pred, d)), c,
                                           config.robust), 0.0)
        a_new = _unit(np.sum(w[..., None] * v, axis=0) + 1e-300)
        moved = vector_angle_deg(a_new, cal.limb_axis_in_sensor).max()
        cal.limb_axis_in_sensor = a_new
        G_t = _track_heading(cal, Rs, d, valid, window, config, 3, smoothing, frame_time_s)
        if moved < tol_deg:
            break
    pred = _matvec(G_t, _matvec(Rs, cal.limb_axis_in_sensor[None]))
    r = vector_angle_deg(pred, d)
    cal.residual_deg = np.where(valid, r, np.nan)
    cal.weight = np.where(valid, _robust_weight(np.radians(r), c, config.robust), 0.0)
    cal.world_from_global = G_t[0].copy()
    return cal, G_t


def calibration_sensitivity(
    sensor_quats: np.ndarray,
    vision_dirs: np.ndarray,
    world_from_global: np.ndarray,
    limb_axis_in_sensor: np.ndarray,
    config: VideoCalibrationConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    r"""How far a vision error can move each sensor's calibration: degrees per degree.

    The calibration of a sensor is the ``(G, a)`` that best explains the vision directions
    ``d(t) = G(t) R(t) a``. Linearised at the solution, a change ``x`` of the parameters
    (the heading angle, or three rotation angles with ``global_dof="full"``, and the two
    tangent angles of ``a``) moves each predicted direction ``p(t)`` by ``J(t) x``, with
    ``J`` the columns ``up x p`` (or ``e_k x p``) and ``G R e_1``, ``G R e_2``, projected
    orthogonal to ``p``. With the mean information ``I = sum w J^T J / sum w`` (``w``
    the robust weights of the residuals against ``vision_dirs``, as in the fit;
    ``config.global_dof`` and ``config.up`` as there), a vision error that is *the same
    in every frame* and ``epsilon`` in size can move the parameters by up to
    ``epsilon sqrt(I^-1)``: the returned factors are ``sqrt((I^-1)_gg)`` of the global
    block (for ``"full"`` the largest marginal) and ``sqrt(tr((I^-1)_aa))`` of the axis.

    Why the mean and not the sum: vision's limb errors persist over many frames (a
    detector's bias on a limb lasts), so frames do not average them away; the factor is
    the conditioning of the motion, not a standard error. A limb that keeps one
    orientation (a thigh in a lunge held for the clip, or standing straight) cannot
    separate its heading from its axis: the factor is large (10 and more), and
    ``factor x residual`` bounds the calibration's error where its residual is vision's.

    Args:
        sensor_quats: ``(F, L, 4)`` readings at the video instants (NaN = none).
        vision_dirs: ``(F, L, 3)`` the vision directions the calibration was fitted to.
        world_from_global: ``(F, L, 3, 3)`` or ``(L, 3, 3)``. limb_axis_in_sensor: ``(L, 3)``.
    Returns:
        ``(L,)`` global and ``(L,)`` axis factors (NaN where a sensor has fewer than
        three frames or the information is singular: nothing to tell them apart).
    """
    config = config or VideoCalibrationConfig()
    Rs, d, valid = _check_inputs(sensor_quats, vision_dirs)
    F, L = Rs.shape[:2]
    a = _unit(np.asarray(limb_axis_in_sensor, dtype=np.float64))
    check_shape("limb_axis_in_sensor", a, (L, 3))
    G = np.asarray(world_from_global, dtype=np.float64)
    G = np.broadcast_to(G, (F, L, 3, 3)) if G.shape == (L, 3, 3) else G
    check_shape("world_from_global", G, (F, L, 3, 3))
    ok = valid & np.isfinite(G).all((-1, -2))
    G = np.where(ok[..., None, None], G, 0.0)
    GR = G @ Rs  # (F, L, 3, 3)
    p = _matvec(GR, a[None])  # (F, L, 3)
    with np.errstate(invalid="ignore"):
        r = np.radians(vector_angle_deg(p, d))
    w = np.where(ok, _robust_weight(np.nan_to_num(r), np.radians(config.robust_scale_deg),
                                    config.robust), 0.0)
    basis = _tangent_basis(a)  # (L, 3, 2)
    if config.global_dof == "heading":
        up = _unit(np.asarray(config.up, dtype=np.float64))
        rot = np.cross(up, p)[..., None]  # (F, L, 3, 1)
    else:
        rot = np.stack([np.cross(e, p) for e in np.eye(3)], -1)  # (F, L, 3, 3)
    J = np.concatenate((rot, GR @ basis[None]), -1)  # (F, L, 3, K)
    J = J - p[..., None] * np.einsum("fli,flik->flk", p, J)[..., None, :]
    total = w.sum(0)  # (L,)
    info = np.einsum("fl,flik,flim->lkm", w, J, J) / np.where(total > 0, total, 1.0)[:, None,
                                                                                       None]
    g_out, a_out = np.full(L, np.nan), np.full(L, np.nan)
    n_rot = rot.shape[-1]
    for s in np.flatnonzero((w > 0).sum(0) >= 3):
        if np.linalg.cond(info[s]) > 1e12:
            continue
        cov = np.linalg.inv(info[s])
        g_out[s] = np.sqrt(max(np.linalg.eigvalsh(cov[:n_rot, :n_rot]).max(), 0.0))
        a_out[s] = np.sqrt(max(np.trace(cov[n_rot:, n_rot:]), 0.0))
    return g_out, a_out


# --------------------------------------------------------------------------- hinge axes


def hinge_partners(limbs: np.ndarray, parents) -> list[tuple[int, int, bool]]:
    """For each ``(parent, child)`` limb, the adjacent limb across a hinge.

    Returns one ``(upper_child, lower_child, is_upper)`` per limb: the hinge joint is
    ``upper_child`` (the child of the upper segment), ``lower_child`` is the end of the
    lower segment, and ``is_upper`` tells whether the limb is the upper segment. The
    partner of an upper segment is its child's first child; of a lower segment, its
    parent's limb. Raises when a limb has neither.
    """
    parents = list(parents)
    out = []
    for p, c in np.asarray(limbs, dtype=np.int64).reshape(-1, 2):
        kids = [j for j, q in enumerate(parents) if q == c]
        if kids:
            out.append((int(c), int(kids[0]), True))
        elif parents[p] >= 0:
            out.append((int(p), int(c), False))
        else:
            raise ImuposeError(f"limb ({p}, {c}) has no adjacent limb to define a hinge")
    return out


def hinge_dirs_from_poses(poses: np.ndarray, limbs: np.ndarray, parents,
                          min_bend_deg: float = 20.0) -> np.ndarray:
    """World hinge axes ``normalise(d_upper × d_lower)`` per IMU limb ``(F, L, 3)``.

    NaN where the joint is straighter than ``min_bend_deg`` (the axis is then undefined).
    """
    poses = np.asarray(poses, dtype=np.float64)
    out = []
    for hinge, lower, _ in hinge_partners(limbs, parents):
        up_dir = poses[:, hinge] - poses[:, parents[hinge]]
        lo_dir = poses[:, lower] - poses[:, hinge]
        n = np.cross(_unit(up_dir), _unit(lo_dir))
        s = np.linalg.norm(n, axis=-1, keepdims=True)
        ok = s > np.sin(np.radians(min_bend_deg))
        out.append(np.where(ok, n / np.where(ok, s, 1.0), np.nan))
    return np.stack(out, axis=1)


def estimate_hinge_axes(
    calibration: VideoCalibration,
    sensor_quats: np.ndarray,
    hinge_dirs: np.ndarray,
    world_from_global: np.ndarray | None = None,
) -> np.ndarray:
    """Sensor-frame hinge axes ``b_s`` (unit, orthogonal to ``a_s``), ``(L, 3)``.

    ``b_s`` is the normalised mean of ``(G_s R_s(t))^T n_s(t)`` over the frames where the
    hinge axis ``n`` (:func:`hinge_dirs_from_poses`) is defined, projected orthogonal to
    the limb axis. NaN for a sensor without such a frame.
    """
    L = len(calibration.limb_axis_in_sensor)
    Rs = _sensor_matrices(sensor_quats, L)
    n = np.asarray(hinge_dirs, dtype=np.float64)
    check_shape("hinge_dirs", n, (Rs.shape[0], L, 3))
    G = calibration.world_from_global if world_from_global is None else world_from_global
    GR = G @ Rs  # (F, L, 3, 3) sensor -> world
    v = np.einsum("flji,flj->fli", GR, n)  # (F, L, 3) sensor frame
    ok = np.isfinite(v).all(-1)
    b = np.where(ok[..., None], v, 0.0).sum(0)  # (L, 3)
    a = calibration.limb_axis_in_sensor
    b = b - np.sum(b * a, -1, keepdims=True) * a
    norm = np.linalg.norm(b, axis=-1, keepdims=True)
    return np.where(norm > 0, b / np.where(norm > 0, norm, 1.0), np.nan)


def anatomical_from_axes(limb_axis: np.ndarray, hinge_axis: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` ``R_sensor_anatomical``: columns limb axis, hinge × limb, hinge."""
    a = _unit(limb_axis)
    b = hinge_axis - np.sum(hinge_axis * a, -1, keepdims=True) * a
    b = _unit(b)
    return np.stack((a, np.cross(b, a), b), axis=-1)


# --------------------------------------------------------------------------- truth


def calibration_errors(
    calibration: VideoCalibration,
    true_world_from_global: np.ndarray,
    true_limb_axis_in_sensor: np.ndarray,
    hinge_axis: np.ndarray | None = None,
    true_hinge_axis: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-sensor errors in degrees against a known calibration.

    Args:
        true_world_from_global: ``(L, 3, 3)``; true_limb_axis_in_sensor: ``(L, 3)``;
        hinge_axis, true_hinge_axis: optional ``(L, 3)`` sensor-frame hinge axes.
    Returns:
        ``global_deg`` ``(L,)``, ``limb_axis_deg`` ``(L,)`` and, with hinge axes,
        ``sensor_to_bone_deg`` ``(L,)`` (angle between the full sensor-to-anatomical
        rotations built from limb and hinge axes).
    """
    L = len(calibration.limb_axis_in_sensor)
    G = np.asarray(true_world_from_global, dtype=np.float64)
    a = np.asarray(true_limb_axis_in_sensor, dtype=np.float64)
    if G.shape != (L, 3, 3) or a.shape != (L, 3):
        raise ShapeError(f"truth: expected ({L}, 3, 3) and ({L}, 3), got {G.shape}, {a.shape}")
    out = {
        "global_deg": rotation_angle_deg(calibration.world_from_global, G),
        "limb_axis_deg": vector_angle_deg(calibration.limb_axis_in_sensor, a),
    }
    if hinge_axis is not None and true_hinge_axis is not None:
        Re = anatomical_from_axes(calibration.limb_axis_in_sensor, np.asarray(hinge_axis))
        Rt = anatomical_from_axes(a, np.asarray(true_hinge_axis, dtype=np.float64))
        out["sensor_to_bone_deg"] = rotation_angle_deg(Re, Rt)
    return out
