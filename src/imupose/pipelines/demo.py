r"""The main job: the whole method on the embedded default scene (``imupose demo``).

Data (everything ships inside the package, nothing is downloaded or read from outside):

- motion: the held-out CMU clips in ``imupose/assets/mocap`` (test split, never trained on);
- rig: the real Human3.6M calibration of subject S9 (four cameras);
- IMUs: eight virtual sensors on the limb bones with :data:`imupose.imu.simulate.
  REALISTIC_NOISE` (1.5 deg white noise, bias random walk, heading drift, 1 % dropouts);
- views: the capsule body ray-cast into the 2000 mm root-box crops at the network's input
  size (:func:`imupose.synthetic.render.render_views`);
- 2D: the shipped trained network ``imupose/assets/models/orn_small.pt``.

Pipeline (a scene, then what ``imupose estimate`` and ``imupose evaluate`` do)::

    scene --network--> bundle with H_SN               (SN: per-view heatmaps)
    estimate(bundle, m)                    m in {triangulate, psm, orpsm}   -> SN rows
    estimate(bundle, triangulate, fuse)    ORN fusion, Eq. 3 (cross view)   -> H_ORN
    estimate(bundle, triangulate, fuse, mode=same)  Eq. 2 (same view)       (Table 1 only)
    estimate(bundle with H_ORN, m)         m in {psm, orpsm}                -> ORN rows
    imupose.evaluation: Table 1 (PCKh), Table 2 (MPJPE), triangulation, PA-MPJPE
    imupose.report: the HTML report; estimates/*.npz, bundle.npz for imupose evaluate

The ORN rows with PSM / ORPSM reuse the fused heatmaps of the ORN triangulation instead of
fusing again in each ``estimate(bundle, m, fuse=True)`` (fusion is the demo's slowest
stage).

SN here is the shipped network's output *before* its fusion layer (one network, as the
fusion layer has no parameters). Limb lengths for fusion and (OR)PSM are the training-set
medians of ``imupose/assets/limb_lengths_train.json`` (``scripts/make_limb_lengths.py``);
ground truth is only used for scoring.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from imupose.errors import ImuposeError
from imupose.evaluation import in_image as joints_in_image
from imupose.evaluation import mpjpe_table, pa_mpjpe_table, pckh_table
from imupose.formats.bundle import Bundle
from imupose.formats.estimate_file import Estimate
from imupose.fusion.config import FusionConfig
from imupose.metrics import joint_errors
from imupose.models.inference import crops_to_heatmaps
from imupose.pipelines.estimate import estimate
from imupose.psm.api import PSMConfig, load_limb_lengths
from imupose.report import ReportData
from imupose.synthetic.mocap import package_demo_dir
from imupose.synthetic.scene import SceneConfig, SyntheticDataset, build_synthetic_dataset
from imupose.synthetic.splits import SHIPPED_CLIPS
from imupose.tables import Table

MODEL_FILE = "orn_small.pt"
LIMB_LENGTHS_FILE = "limb_lengths_train.json"
# Heatmap sets and 3D methods of the tables, in print order.
SN, ORN_SAME, ORN = "SN", "ORN same-view", "ORN"
METHODS = (("triangulation", "triangulate"), ("PSM", "psm"), ("ORPSM", "orpsm"))
BASELINE, BEST = "SN + PSM", "ORN + ORPSM"
# Fusion settings for a network trained without fusion (SN): FusionConfig's defaults (the
# one place they live) with 32 depth hypotheses instead of 100, for the CPU.
SN_FUSION = replace(FusionConfig(), num_depths=32)
# The FusionConfig fields the demo's fuser takes from the model (the rest: the fuser's own).
FUSER_FIELDS = ("lam", "depth_min_mm", "depth_max_mm", "num_depths", "sampling",
                "root_band_mm")
SN_FUSION_OPTIONS = {k: getattr(SN_FUSION, k) for k in FUSER_FIELDS}


def asset_path(*parts: str) -> Path:
    return Path(str(resources.files("imupose").joinpath("assets", *parts)))


def shipped_model_path() -> Path:
    """The trained demo network (``imupose/assets/models/orn_small.pt``)."""
    return asset_path("models", MODEL_FILE)


def require_model(path: str | Path | None) -> Path:
    """``path`` (None: the shipped model) if it exists, else a clear :class:`ImuposeError`."""
    p = Path(path) if path is not None else shipped_model_path()
    if not p.is_file():
        what = "the shipped demo model" if path is None else "--model"
        raise ImuposeError(
            f"{what} {p} is missing: the demo needs the trained 2D network. Reinstall "
            "imupose with its assets, or train one (imupose train configs/orn_small.yaml) "
            "and pass its checkpoint with --model RUN_DIR/last.pt"
        )
    return p


@dataclass
class DemoConfig:
    """Settings of :func:`run_demo` (defaults: the documented demo).

    Attributes:
        frames: frames in total, spread evenly over the clips (each clip's frames evenly
            spaced in time).
        seed: the one random seed (placement, IMU noise, body shapes, rendering).
        model: a checkpoint path; None = the shipped model.
        clips: CMU clip ids (shipped test clips by default).
        rig: ``"h36m:S9"`` (real Human3.6M rig) or ``"ring:V"``.
        psm: (OR)PSM settings (paper defaults).
        fusion_depths: depth hypotheses K of the fusion at inference; None = as the model
            was trained. Default: the paper's K = 100. The shipped model was fine-tuned with
            K = 16 to keep CPU training cheap; at inference K = 100 costs ~2 s more for the
            demo and its denser cross-view lines help (measured on the demo: ORN PCKh@1/6
            of the six IMU joint types 73.8 -> 78.1, ORN + ORPSM 35.8 -> 34.2 mm).
        batch_size: views per network forward pass.
        progress: tqdm bars.
        device: torch device of the network and PSM.
    """

    frames: int = 120
    seed: int = 0
    model: str | None = None
    clips: tuple[str, ...] = SHIPPED_CLIPS
    rig: str = "h36m:S9"
    psm: PSMConfig = field(default_factory=PSMConfig)
    fusion_depths: int | None = 100
    batch_size: int = 16
    progress: bool = True
    device: str = "cpu"

    def __post_init__(self) -> None:
        if int(self.frames) < 1:
            raise ImuposeError(f"frames: expected >= 1, got {self.frames}")
        self.frames = int(self.frames)
        self.clips = tuple(self.clips)


@dataclass
class DemoResult:
    """Everything the demo computed (inputs of the tables and the report).

    Attributes:
        dataset: the synthetic scene (``dataset.bundle`` holds the SN heatmaps, the training
            limb-length prior and the ground truth; ``dataset.images`` the rendered crops).
        heatmaps: ``{SN, ORN_SAME, ORN}`` -> ``(N, V, J, h, w)`` float32.
        joints_2d: the same keys -> decoded ``(N, V, J, 2)`` image pixels.
        poses: ``"SN + PSM"`` etc. -> ``(N, J, 3)`` world mm.
        tables: Table 1, Table 2, triangulation, PA-MPJPE.
        seconds: wall time per stage; model_path: the checkpoint used.
        fusion_options: the ORN fuser's options (as the model was trained).
        estimates: the keys of ``poses`` -> what ``estimate()`` returned (labelled so;
            ``estimates/*.npz`` are these).
    """

    dataset: SyntheticDataset
    heatmaps: dict[str, np.ndarray]
    joints_2d: dict[str, np.ndarray]
    poses: dict[str, np.ndarray]
    tables: list[Table]
    seconds: dict[str, float]
    model_path: Path
    config: DemoConfig
    fusion_options: dict
    estimates: dict[str, Estimate] = field(default_factory=dict)

    @property
    def bundle(self) -> Bundle:
        return self.dataset.bundle

    def improvement(self) -> tuple[float, float, float]:
        """``(MPJPE of SN + PSM, of ORN + ORPSM, relative reduction)`` over all joints."""
        gt = self.bundle.joints_3d
        a = float(np.nanmean(joint_errors(self.poses[BASELINE], gt)))
        b = float(np.nanmean(joint_errors(self.poses[BEST], gt)))
        return a, b, (a - b) / a


def _scene(cfg: DemoConfig, image_size, heatmap_size) -> tuple[SceneConfig, int]:
    """The scene config spreading ``cfg.frames`` over the clips, and the frame count."""
    clips = cfg.clips[: cfg.frames]
    per_clip = math.ceil(cfg.frames / len(clips))
    # Every clip ships at least 84 frames after the T-pose: one step spans them all.
    step = max(1, 84 // per_clip)
    # The package's own clips (not the resolved CMU folder): the demo runs from a wheel too.
    return SceneConfig(clips=clips, mocap_dir=str(package_demo_dir()), rig=cfg.rig,
                       step=step, max_frames=per_clip,
                       image_size=tuple(image_size), heatmap_size=tuple(heatmap_size),
                       render_images=True, seed=cfg.seed), cfg.frames


def _trim(ds: SyntheticDataset, n: int) -> SyntheticDataset:
    if ds.bundle.num_frames <= n:
        return ds
    keep = np.arange(n)
    return replace(ds, bundle=ds.bundle.subset(keep), images=ds.images[keep],
                   crop_from_image=ds.crop_from_image[keep], clip_index=ds.clip_index[keep])


def network_heatmaps(model, images: np.ndarray, batch_size: int = 16,
                     progress: bool = True) -> np.ndarray:
    """Per-view heatmaps of ``model`` (SN, before any fusion):
    :func:`imupose.models.inference.crops_to_heatmaps`.

    Args:
        images: ``(N, V, H, W, 3)`` uint8 RGB crops at the model's input size.
    Returns:
        ``(N, V, J, H/4, W/4)`` float32, clipped at 0 (heatmaps are non-negative).
    """
    return crops_to_heatmaps(model, images, batch_size, progress=progress)


def fusion_options(model, cfg: DemoConfig) -> dict:
    """The fuser options of the model's fusion layer, as it was trained (depth range, K,
    lambda, sampling): :data:`SN_FUSION` for a model trained without fusion."""
    fusion = model.config.fusion if model.config.fusion is not None else SN_FUSION
    keep = {k: getattr(fusion, k) for k in FUSER_FIELDS}
    if cfg.fusion_depths is not None:
        keep["num_depths"] = int(cfg.fusion_depths)
    return keep


def in_image(bundle: Bundle) -> np.ndarray:
    """``(N, V, J)`` bool: the true 2D joint lies inside the view's image."""
    return joints_in_image(bundle.joints_2d, bundle.image_size)


def demo_tables(poses: dict[str, np.ndarray], joints_2d: dict[str, np.ndarray],
                bundle: Bundle) -> list[Table]:
    """Table 1 (PCKh), Table 2 (MPJPE of (OR)PSM), triangulation MPJPE, PA-MPJPE, all
    scored by :mod:`imupose.evaluation` (as ``imupose evaluate`` scores the estimates)."""
    gt, sk = bundle.joints_3d, bundle.skeleton

    def rows(*labels):
        return {k: poses[k] for k in labels}

    return [
        pckh_table("Table 1: PCKh of the 2D joints", joints_2d, bundle),
        mpjpe_table("Table 2: 3D MPJPE", rows("SN + PSM", "SN + ORPSM", "ORN + PSM",
                                              "ORN + ORPSM"), gt, sk),
        mpjpe_table("3D MPJPE of triangulation", rows("SN + triangulation",
                                                      "ORN + triangulation"), gt, sk),
        pa_mpjpe_table("PA-MPJPE (after similarity Procrustes)", poses, gt, sk),
    ]


def run_demo(cfg: DemoConfig | None = None) -> DemoResult:
    """Build the scene, run SN / ORN and triangulation / PSM / ORPSM, score them."""
    from imupose.models.checkpoint import load_model

    cfg = cfg or DemoConfig()
    seconds: dict[str, float] = {}
    tic = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal tic
        now = time.perf_counter()
        seconds[name] = now - tic
        tic = now

    model_path = require_model(cfg.model)
    model = load_model(model_path, device=cfg.device)
    image_size = tuple(model.config.image_size)
    heatmap_size = tuple(model.config.heatmap_size)
    if model.skeleton.name != "totalcapture16":
        raise ImuposeError(f"{model_path}: the demo needs a totalcapture16 model, got "
                           f"{model.skeleton.name!r}")
    scene, n = _scene(cfg, image_size, heatmap_size)
    ds = _trim(build_synthetic_dataset(scene, progress=cfg.progress), n)
    lap("scene (motion, IMUs, rendering)")

    prior = load_limb_lengths(asset_path(LIMB_LENGTHS_FILE), ds.bundle.skeleton)
    sn = network_heatmaps(model, ds.images, cfg.batch_size, cfg.progress)
    bundle = replace(ds.bundle, heatmaps=sn, limb_lengths_mm=prior)
    ds = replace(ds, bundle=bundle)
    lap("network")

    opts = fusion_options(model, cfg)
    # ORN: the fuser of `imupose estimate --fuse`, with the options the model was trained
    # with; the same-view variant only feeds Table 1.
    fused = {mode: estimate(bundle, "triangulate", fuse=True, progress=cfg.progress,
                            fuse_options={**opts, "mode": mode})
             for mode in ("same", "cross")}
    lap("ORN fusion")

    estimates = {}
    for hm_label in (SN, ORN):
        b = bundle if hm_label == SN else replace(bundle, heatmaps=fused["cross"].fused_heatmaps)
        for label, method in METHODS:
            key = f"{hm_label} + {label}"
            if method == "triangulate":
                est = fused["cross"] if hm_label == ORN else estimate(b, method,
                                                                       progress=cfg.progress)
            else:
                est = estimate(b, method, progress=cfg.progress, config=cfg.psm,
                               device=cfg.device)
            estimates[key] = replace(est, method=key)
    lap("3D (triangulation, PSM, ORPSM)")
    heatmaps = {SN: sn, ORN_SAME: fused["same"].fused_heatmaps,
                ORN: fused["cross"].fused_heatmaps}
    joints_2d = {SN: estimates[f"{SN} + triangulation"].joints_2d,
                 ORN_SAME: fused["same"].joints_2d, ORN: fused["cross"].joints_2d}
    poses = {k: e.poses_3d for k, e in estimates.items()}
    tables = demo_tables(poses, joints_2d, bundle)
    lap("tables (scoring)")
    return DemoResult(ds, heatmaps, joints_2d, poses, tables, seconds, model_path, cfg, opts,
                      estimates)


def describe(result: DemoResult) -> str:
    """The header the demo prints above its tables."""
    b, ds = result.bundle, result.dataset
    n_drop = int(np.isnan(b.limb_dirs).any(-1).sum())
    occl = 1.0 - float(b.visibility[in_image(b)].mean())
    W, H = ds.images.shape[3], ds.images.shape[2]
    return (
        f"imupose demo: {b.num_frames} frames of {len(ds.clips)} held-out CMU clips "
        f"({', '.join(ds.clips)}), {b.num_views} real Human3.6M cameras (S9), rendered "
        f"{W}x{H} crops -> {b.heatmap_size[0]}x{b.heatmap_size[1]} heatmaps\n"
        f"model {result.model_path.name}; 8 virtual IMUs (1.5 deg noise, bias walk, heading "
        f"drift; {n_drop} of {b.limb_dirs.shape[0] * b.limb_dirs.shape[1]} readings "
        f"dropped); {100 * occl:.0f}% of in-image joints occluded\n"
        f"limb lengths: training-set medians ({LIMB_LENGTHS_FILE}); PSM root triangulated"
    )


def summary_line(result: DemoResult) -> str:
    a, b, rel = result.improvement()
    verdict = "meets" if rel >= 0.10 else "does NOT meet"
    return (f"MPJPE {BASELINE} {a:.1f} mm -> {BEST} {b:.1f} mm: {100 * rel:.1f}% lower "
            f"(the paper: 28.3 -> 24.6 mm, 13%); {verdict} the 10% target")


def report_data(result: DemoResult) -> ReportData:
    """The demo's :class:`imupose.report.ReportData` (both ORN variants, all methods)."""
    from imupose.fusion import FusionConfig

    opts = result.fusion_options
    ds = result.dataset
    a, b, rel = result.improvement()
    return ReportData(
        title="imupose demo: IMUs + multi-view images (ORN + ORPSM)",
        gt=result.bundle, poses=result.poses, tables=result.tables, baseline=BASELINE,
        compared=BEST, intro=[*describe(result).split("\n"), summary_line(result)],
        images=ds.images, crop_from_image=ds.crop_from_image,
        heatmaps_after=result.heatmaps[ORN],
        fusion=FusionConfig(**{**opts, "mode": "cross"}),
        clip_index=ds.clip_index, clip_names=ds.clips,
        facts={"frames": result.bundle.num_frames, "clips": list(ds.clips),
               "model": result.model_path.name, "seconds": result.seconds,
               "mpjpe_baseline_mm": a, "mpjpe_orn_orpsm_mm": b, "relative_reduction": rel},
    )


def write_outputs(result: DemoResult, out_dir: str | Path, rerun: bool = False) -> list[str]:
    """Report, estimates and exports of a demo run in ``out_dir``; returns messages.

    Files: ``report.html``, ``tables.json``, ``tables.csv``, ``figures/*.png``,
    ``bundle.npz`` (SN heatmaps + ground truth: ``imupose evaluate`` / ``estimate`` input),
    ``estimates/<method>.npz`` (``imupose estimate`` format, one per table row),
    ``orn_orpsm.{json,bvh,trc}`` (:mod:`imupose.formats.poses`) and with ``rerun`` ``demo.rrd``.
    """
    from imupose.formats.bundle import save_bundle
    from imupose.formats.estimate_file import save_estimate
    from imupose.formats.poses import export_poses
    from imupose.io_safety import ensure_output_dir
    from imupose.report import write_report

    out = Path(out_dir)
    messages = [f"report: {write_report(out, report_data(result))}"]
    b = result.bundle
    save_bundle(out / "bundle.npz", b, compress=True)
    ensure_output_dir(out / "estimates")
    fps = 1.0 / (result.dataset.imu_raw["frame_time"][0])
    for label, est in _estimates(result).items():
        # Without the fused heatmaps (126 MB each for the default demo).
        save_estimate(out / "estimates" / f"{_file_label(label)}.npz",
                      replace(est, fused_heatmaps=None, fps=fps))
    for fmt in ("json", "bvh", "trc"):
        path = out / f"orn_orpsm.{fmt}"
        export_poses(path, result.poses[BEST], b.skeleton, fmt, fps=fps, frame_ids=b.frame_ids)
    messages.append(f"estimates: {out / 'estimates'}; ORN + ORPSM exported as "
                    f"{out / 'orn_orpsm'}.{{json,bvh,trc}}")
    if rerun:
        from imupose.viz.rerun_log import log_demo_rerun

        messages.append(log_demo_rerun(out / "demo.rrd", result, BEST))
    return messages


def _estimates(result: DemoResult) -> dict[str, Estimate]:
    """The run's estimates (from poses and 2D detections for a result made without them)."""
    if result.estimates:
        return result.estimates
    b = result.bundle
    return {label: Estimate(poses, b.skeleton, label, frame_ids=b.frame_ids,
                            joints_2d=result.joints_2d[ORN if label.startswith(ORN + " ")
                                                       else SN])
            for label, poses in result.poses.items()}


def _file_label(label: str) -> str:
    return label.lower().replace(" + ", "_").replace(" ", "_").replace("-", "_")
