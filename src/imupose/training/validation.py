"""Validation of SN/ORN during training: PCKh per joint type, as the paper's Table 1.

For every validation sample the network's own heatmaps ("net") are decoded, and so are
the heatmaps after applying the fusion layer in same-view and cross-view mode (the
parameter-free layer can be applied to any heatmaps). For an SN run the rows read
"SN", "SN + fusion same-view", "SN + fusion cross-view"; for an ORN run the network's own
output is the pre-fusion heatmap and "ORN cross-view" is what ORN outputs. Predictions
are decoded (argmax + sub-pixel), mapped to original-image pixels through the crop affine
and scored by :mod:`imupose.evaluation` with PCKh@t (threshold ``t * 300 mm`` at the root
depth) under :data:`VALIDATION_POLICY`: every joint of known ground truth counts (the
batches carry no image size), a missing detection is wrong.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from imupose.evaluation import MaskPolicy, PCKhJoints, pckh_mask, pckh_outcomes
from imupose.heatmaps import decode_heatmaps, heatmap_to_image
from imupose.metrics import PCKH_THRESHOLDS
from imupose.skeleton import Skeleton
from imupose.tables import JOINT_TYPE_COLUMNS, joint_group_values

VALIDATION_POLICY = MaskPolicy(PCKhJoints.KNOWN)


def _row_names(fusion_enabled: bool) -> dict[str, str]:
    if fusion_enabled:
        return {"net": "ORN before fusion", "same": "ORN same-view", "cross": "ORN cross-view"}
    return {"net": "SN", "same": "SN + fusion same-view", "cross": "SN + fusion cross-view"}


@torch.no_grad()
def predict_correct(model, loader, cfg, device, max_batches=None, quiet=True,
                    fusion_modes=("same", "cross")) -> dict[str, dict[str, np.ndarray]]:
    """PCKh outcomes per method and threshold: ``{method: {"1/2": (N, V, J) 0/1/NaN}}``."""
    from imupose.models.checkpoint import build_fusion

    model.eval()
    skeleton = model.skeleton
    fusions = {}
    for mode in fusion_modes:
        try:
            fusions[mode] = build_fusion(cfg.fusion_config(), skeleton, mode).to(device)
        except ImportError:  # no fusion layer installed: the network's rows only
            break
    out: dict[str, dict[str, list]] = {}
    total = len(loader) if max_batches is None else min(len(loader), max_batches)
    for bi, batch in enumerate(tqdm(loader, total=total, desc="validate", disable=quiet,
                                    leave=False, dynamic_ncols=True)):
        if max_batches is not None and bi >= max_batches:
            break
        b = {k: v.to(device) for k, v in batch.items()}
        hm = model.per_view(b["images"])  # (B, V, J, h, w)
        outputs = {"net": hm}
        for mode, fusion in fusions.items():
            outputs[mode] = fusion(hm, b["K"], b["dist"], b["R"], b["t"],
                                   b["heatmap_from_image"], b["limb_dirs"], b["limb_lengths"])
        gt = batch["joints_2d"].double().numpy()  # (B, V, J, 2)
        root = batch["joints_3d"][:, skeleton.root].double().numpy()  # (B, 3)
        K, R, t = (batch[k].double().numpy() for k in ("K", "R", "t"))  # (B, V, ...)
        mask, _ = pckh_mask(gt, VALIDATION_POLICY)  # (B, V, J)
        A = batch["heatmap_from_image"].double()
        for method, h in outputs.items():
            coords, _ = decode_heatmaps(h.double().cpu())  # (B, V, J, 2) heatmap px
            pred = heatmap_to_image(coords, A).numpy()  # (B, V, J, 2) image px
            for i in range(len(root)):  # each sample has its own cameras
                ok = pckh_outcomes(pred[i:i + 1], gt[i:i + 1], root[i:i + 1], K[i], R[i],
                                   t[i], mask[i:i + 1], VALIDATION_POLICY)  # (1, V, J) each
                for name, o in ok.items():
                    out.setdefault(method, {}).setdefault(name, []).append(o)
    return {m: {k: np.concatenate(v) for k, v in d.items()} for m, d in out.items()}


def evaluate(model, loader, skeleton: Skeleton, cfg, device, max_batches=None,
             quiet=True) -> dict[str, dict[str, dict[str, float]]]:
    """``{row name: {column: {"1/2": %, "1/6": %, "1/12": %}}}`` over the validation set."""
    modes = ("same", "cross") if cfg.fusion.validate else ()
    correct = predict_correct(model, loader, cfg, device, max_batches, quiet, modes)
    names = _row_names(cfg.fusion.enabled)
    tables: dict[str, dict[str, dict[str, float]]] = {}
    for method, per_thr in correct.items():
        row = {}
        for thr, ok in per_thr.items():
            cells = joint_group_values(ok, skeleton)
            for col, v in zip(JOINT_TYPE_COLUMNS, cells):
                row.setdefault(col, {})[thr] = 100.0 * v
        tables[names[method]] = row
    return tables


def format_tables(tables: dict, skeleton: Skeleton) -> str:
    """One paper-style text table per PCKh threshold (rows: methods)."""
    from imupose.tables import Table

    out = []
    for thr in PCKH_THRESHOLDS:
        t = Table(f"PCKh@{thr}", JOINT_TYPE_COLUMNS, unit="%", decimals=1)
        for method, row in tables.items():
            t.add_row(method, [row[c][thr] for c in JOINT_TYPE_COLUMNS])
        out.append(t.render())
    return "\n\n".join(out)
