"""3D pose estimation from a bundle: fuse (optionally), then one 3D method.

The methods (``triangulate``, ``psm``, ``orpsm``) and the fuser (``orn``) are the plain
tables of :mod:`imupose.pipelines.methods`. A method returns ``poses_3d`` and, optionally,
``drop_reason`` ``(N, J)`` int8 (why a joint is NaN, :mod:`imupose.dropped` codes) and
``views_behind`` ``(N, V, J)`` bool (view detections excluded for cheirality);
:func:`estimate` fills ``drop_reason`` for NaN joints the method does not explain.

IMU reliability (:mod:`imupose.pipelines.reliability`, over the weights of
:mod:`imupose.imu.reliability`): with ``reliability=True`` -- the default of ``imupose
estimate`` and ``imupose video``, ``--no-reliability`` to compare -- wherever IMU
directions enter (a fuser, or a method with a ``limb_weights`` parameter
such as ``orpsm``) :func:`estimate` computes the per-frame, per-sensor weights once, from
a vision-only PSM pass on the bundle's own heatmaps, and passes them to both, so a flipped
or stuck sensor cannot pull a pose away from what the cameras see. The library default
stays the paper's unweighted terms (``reliability=False``): with a weak 2D detector the
weights also take away part of the gain of good IMUs (the demo's ORN + ORPSM 31.9 ->
36.8 mm), so scripts that reproduce the paper keep its numbers.

Methods and fusers that declare a ``progress`` parameter (or ``**kwargs``) receive
``progress=True/False`` (show a tqdm bar).
"""

from __future__ import annotations

import dataclasses
import inspect
import time
from collections.abc import Callable

import numpy as np

from imupose.dropped import NO_SIGNAL, TOO_FEW_VIEWS
from imupose.errors import ImuposeError
from imupose.formats.bundle import Bundle
from imupose.formats.estimate_file import Estimate
from imupose.heatmaps import decode_to_image
from imupose.pipelines.methods import FUSERS, METHODS
from imupose.pipelines.reliability import bundle_reliability
from imupose.psm.api import PSMConfig


def available_methods() -> tuple[str, ...]:
    return tuple(METHODS)


def _accepts(fn: Callable, name: str) -> bool:
    """Whether ``fn`` names ``name`` as a parameter (``**kwargs`` does not count)."""
    return name in inspect.signature(fn).parameters


def _reliability_weights(bundle: Bundle, options: dict, progress: bool) -> np.ndarray:
    """``(N, L)`` sensor weights from a vision-only PSM pass (the method's PSM options)."""
    names = {f.name for f in dataclasses.fields(PSMConfig)}
    base = options.get("config") or PSMConfig()
    config = dataclasses.replace(base, **{k: v for k, v in options.items() if k in names})
    return bundle_reliability(bundle, options.get("reliability_source", "psm"),
                              psm_config=config, device=options.get("device"),
                              progress=progress)


def _call(kind: str, name: str, fn: Callable, *args, progress: bool, **options):
    """Call ``fn`` with ``options``; unknown options are a user error naming them."""
    params = inspect.signature(fn).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    unknown = [k for k in options if k not in params and not takes_any]
    if unknown:
        accepted = [k for k, p in params.items() if p.kind is p.KEYWORD_ONLY
                    or (p.default is not inspect.Parameter.empty)]
        raise ImuposeError(f"{kind} {name!r} has no option(s) {unknown}; options: {accepted}")
    if takes_any or "progress" in params:
        options["progress"] = progress
    return fn(*args, **options)


@dataclasses.dataclass
class EstimatePlan:
    """What :func:`estimate` will run, decided (and refused) before any work: the method,
    the fuser and their options, and whether IMU reliability weights are computed."""

    method: str
    options: dict
    fuse: bool = False
    fuser: str | None = None
    fuse_options: dict = dataclasses.field(default_factory=dict)
    reliability: bool = False
    needs_weights: bool = False  # a vision-only pass computes limb_weights

    @property
    def name(self) -> str:
        """The estimate's ``method`` (``"orpsm+fuse"``)."""
        return self.method + ("+fuse" if self.fuse else "")


def plan_estimate(
    method: str,
    has_imu: bool,
    fuse: bool = False,
    fuser: str | None = None,
    fuse_options: dict | None = None,
    reliability: bool = False,
    options: dict | None = None,
) -> EstimatePlan:
    """The :class:`EstimatePlan` of :func:`estimate`'s arguments for a bundle with
    (``has_imu``) or without IMU limb directions; raises ImuposeError for an unknown
    method or fuser, or ``fuse`` without a fuser or IMU directions."""
    if method not in METHODS:
        raise ImuposeError(f"unknown method {method!r}; available: {sorted(METHODS)}")
    options = dict(options or {})
    reliability = bool(options.pop("reliability", reliability))
    name = None
    if fuse:
        if not FUSERS:
            raise ImuposeError(
                "--fuse: no heatmap fusion is available; run without --fuse"
            )
        name = fuser or next(iter(FUSERS))
        if name not in FUSERS:
            raise ImuposeError(f"unknown fuser {name!r}; available: {sorted(FUSERS)}")
        if not has_imu:
            raise ImuposeError("--fuse needs IMU limb directions: the bundle has no 'limb_dirs'")
    fuser_fn = FUSERS[name] if name is not None else None
    imu_users = [fn for fn in (fuser_fn, METHODS[method])
                 if fn is not None and _accepts(fn, "limb_weights")]
    needs = bool(reliability and options.get("limb_weights") is None and imu_users
                 and has_imu)
    return EstimatePlan(method, options, bool(fuse), name, dict(fuse_options or {}),
                        reliability, needs)


def reliability_weights(bundle: Bundle, plan: EstimatePlan, progress: bool = False):
    """``(N, L)`` sensor weights of ``plan`` (a vision-only PSM pass with the method's PSM
    options), or None when the plan computes none."""
    if not plan.needs_weights or bundle.limb_dirs is None:
        return None
    return _reliability_weights(bundle, plan.options, progress)


def estimate_frames(
    bundle: Bundle,
    plan: EstimatePlan,
    weights: np.ndarray | None = None,
    progress: bool = False,
    timings: dict[str, float] | None = None,
    fused: np.ndarray | None = None,
    **extra_options,
) -> Estimate:
    """Run ``plan`` on ``bundle`` with the reliability ``weights`` ``(N, L)`` already
    computed (None: none, or ``plan``'s explicit ``limb_weights``); ``fused`` ``(N, V, J,
    H, W)``: the fuser's output when already computed. ``extra_options`` are added to
    the method's options (e.g. ``limb_lengths``). Stage seconds are *added* to
    ``timings`` (``fusion``, ``method``, ``decode``). Returns what :func:`estimate` does."""
    out: dict[str, np.ndarray] = {}
    timings = {} if timings is None else timings
    method = plan.method
    options = {**plan.options, **extra_options}
    heatmaps = bundle.heatmaps
    if weights is None:
        weights = options.get("limb_weights")
    if weights is not None:
        out["limb_weights"] = np.asarray(weights, dtype=np.float64)
        if _accepts(METHODS[method], "limb_weights"):
            options["limb_weights"] = weights
    elif not plan.reliability:  # methods that weight by default must not
        if _accepts(METHODS[method], "reliability"):
            options["reliability"] = False
    if plan.fuse:
        if fused is None:
            fused = fuse_frames(bundle, plan, weights, timings, progress)
        fused = np.asarray(fused, dtype=np.float32)
        if fused.shape != heatmaps.shape:
            raise ImuposeError(f"fuser {plan.fuser!r} returned shape {fused.shape}, "
                               f"expected {heatmaps.shape}")
        heatmaps = out["fused_heatmaps"] = fused
        if _accepts(METHODS[method], "fused_from"):  # so it need not count the IMUs twice
            options.setdefault("fused_from", bundle.heatmaps)
    tic = time.perf_counter()
    result = _call("method", method, METHODS[method], bundle, heatmaps, progress=progress,
                   **options)
    _add(timings, "method", time.perf_counter() - tic)
    result = dict(result) if isinstance(result, dict) else {"poses_3d": result}
    poses = np.asarray(result["poses_3d"], dtype=np.float64)
    expected = (bundle.num_frames, bundle.num_joints, 3)
    if poses.shape != expected:
        raise ImuposeError(f"method {method!r} returned shape {poses.shape}, expected {expected}")
    out["poses_3d"] = poses
    tic = time.perf_counter()
    out["joints_2d"], out["confidence_2d"] = decode_to_image(
        heatmaps, bundle.heatmap_from_image
    )
    _add(timings, "decode", time.perf_counter() - tic)
    out["drop_reason"] = _drop_reasons(poses, result.get("drop_reason"), out["confidence_2d"])
    behind = result.get("views_behind")
    if behind is not None and np.any(behind):
        out["views_behind"] = np.asarray(behind, dtype=bool)
    return Estimate(skeleton=bundle.skeleton, method=plan.name,
                    frame_ids=bundle.frame_ids, **out)


def fuse_frames(bundle: Bundle, plan: EstimatePlan, weights: np.ndarray | None = None,
                timings: dict[str, float] | None = None, progress: bool = False) -> np.ndarray:
    """The fuser of ``plan`` on ``bundle`` with reliability ``weights`` ``(N, L)`` (None:
    none, or ``plan``'s explicit ``limb_weights``): ``(N, V, J, H, W)`` fused heatmaps
    (their seconds added to ``timings["fusion"]``)."""
    name = plan.fuser
    if bundle.limb_dirs is None:
        raise ImuposeError("--fuse needs IMU limb directions: the bundle has no 'limb_dirs'")
    fuse_options = dict(plan.fuse_options)
    if weights is None:
        weights = plan.options.get("limb_weights")
    if weights is not None:
        fuse_options.setdefault("limb_weights", weights)
    elif not plan.reliability:  # fusers that weight by default must not
        fuse_options.setdefault("reliability", False)
    fn = FUSERS[name]
    fuse_options = {k: v for k, v in fuse_options.items()
                    if k not in ("limb_weights", "reliability") or _accepts(fn, k)}
    tic = time.perf_counter()
    fused = _call("fuser", name, fn, bundle, progress=progress, **fuse_options)
    if timings is not None:
        _add(timings, "fusion", time.perf_counter() - tic)
    return fused


def _add(timings: dict[str, float], stage: str, seconds: float) -> None:
    timings[stage] = timings.get(stage, 0.0) + seconds


def estimate(
    bundle: Bundle,
    method: str,
    fuse: bool = False,
    fuser: str | None = None,
    fuse_options: dict | None = None,
    progress: bool = False,
    reliability: bool = False,
    timings: dict[str, float] | None = None,
    **options,
) -> Estimate:
    """Estimate 3D poses for every frame of ``bundle``.

    Args:
        bundle: a validated :class:`Bundle`.
        method: a key of :data:`METHODS` (``"triangulate"``, ``"psm"``, ``"orpsm"``).
        fuse: fuse the heatmaps with the IMU directions first (a registered fuser).
        fuser: which fuser (default: the first registered, ORN's ``"orn"``).
        fuse_options: keyword options for the fuser.
        progress: show progress bars.
        reliability: weight the IMU terms by sensor reliability (module doc; the CLI's
            default); a method option ``reliability`` overrides it.
        timings: when a dict, filled with the seconds of the stages that ran:
            ``reliability``, ``fusion``, ``method``, ``decode``.
        **options: keyword options for the method.
    Returns:
        An :class:`~imupose.formats.estimate_file.Estimate` (what ``imupose estimate``
        writes): ``poses_3d`` ``(N, J, 3)`` float64 mm; ``drop_reason`` ``(N, J)`` int8
        (why a joint is NaN, :mod:`imupose.dropped`); ``joints_2d`` ``(N, V, J, 2)`` image
        pixels and ``confidence_2d`` ``(N, V, J)`` decoded from the heatmaps the method
        used; ``fused_heatmaps`` ``(N, V, J, H, W)`` float32 when ``fuse``;
        ``limb_weights`` ``(N, L)`` when reliability weighted the IMUs; ``views_behind``
        ``(N, V, J)`` bool when cheirality excluded view detections; ``method``
        (``"orpsm+fuse"``), the bundle's ``skeleton`` and ``frame_ids``.
    """
    timings = {} if timings is None else timings
    for stage in ("reliability", "fusion", "method", "decode"):
        timings.pop(stage, None)
    plan = plan_estimate(method, bundle.limb_dirs is not None, fuse, fuser, fuse_options,
                         reliability, options)
    tic = time.perf_counter()
    weights = reliability_weights(bundle, plan, progress)
    if weights is not None:
        timings["reliability"] = time.perf_counter() - tic
    return estimate_frames(bundle, plan, weights, progress, timings)


def _drop_reasons(poses: np.ndarray, reasons, confidence: np.ndarray) -> np.ndarray:
    """``(N, J)`` int8 codes: the method's, and for NaN joints it does not explain the
    evidence the heatmaps had (no view with a peak: no signal; one: too few views)."""
    missing = ~np.isfinite(poses).all(-1)  # (N, J)
    out = np.zeros(missing.shape, dtype=np.int8)
    if reasons is not None:
        out = np.where(missing, np.asarray(reasons, dtype=np.int8), 0).astype(np.int8)
    views = (confidence > 0).sum(axis=1)  # (N, J)
    unexplained = missing & (out == 0)
    out[unexplained] = np.where(views[unexplained] == 0, NO_SIGNAL, TOO_FEW_VIEWS)
    return out



