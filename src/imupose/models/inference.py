"""Running the 2D network over crops: the one loop the demo, the bundle export and the
video backend share.

The network sees each view's crop on its own (SN, or the 2D part of ORN: no fusion), in
batches of ``batch_size`` crops taken in (frame, view) order. The output array is
allocated once and filled batch by batch, so memory beyond the input and the result is
one batch of activations.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tqdm import tqdm

from imupose.errors import ShapeError


def _predictor(net) -> Callable[[torch.Tensor], torch.Tensor]:
    """``(B, 3, H, W)`` uint8 RGB -> ``(B, J, h, w)``: an SN/ORN's ``pose_net``, or the
    callable itself."""
    return net.pose_net if hasattr(net, "pose_net") else net


def _device_of(net, device) -> torch.device:
    if device is not None:
        return torch.device(device)
    params = net.parameters() if hasattr(net, "parameters") else iter(())
    first = next(params, None)
    return first.device if first is not None else torch.device("cpu")


def crops_to_heatmaps(net, images: np.ndarray, batch_size: int = 16,
                      device: str | torch.device | None = None, progress: bool = False,
                      desc: str = "network (SN)") -> np.ndarray:
    """Per-view heatmaps of the 2D network, before any fusion.

    Args:
        net: an SN/ORN (its ``pose_net`` runs), or any callable ``(B, 3, H, W)`` uint8 RGB
            tensor -> ``(B, J, h, w)`` heatmaps.
        images: ``(N, V, H, W, 3)`` uint8 RGB crops at the network's input size.
        batch_size: crops per forward pass.
        device: where the crops go; None: the device of ``net``'s parameters (CPU when it
            has none).
        progress: a tqdm bar over the batches, labelled ``desc``.
    Returns:
        ``(N, V, J, h, w)`` float32, clipped at 0 (heatmaps are non-negative).
    """
    if images.ndim != 5 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ShapeError(f"crops_to_heatmaps: expected (N, V, H, W, 3) uint8 crops, got "
                         f"{images.shape} {images.dtype}")
    if isinstance(batch_size, bool) or int(batch_size) < 1:
        raise ShapeError(f"crops_to_heatmaps: batch_size must be >= 1, got {batch_size!r}")
    N, V = images.shape[:2]
    flat = images.reshape(N * V, *images.shape[2:])  # (N*V, H, W, 3)
    predict, dev = _predictor(net), _device_of(net, device)
    out = None
    with torch.no_grad():
        for s in tqdm(range(0, len(flat), batch_size), desc=desc, unit="batch",
                      disable=not progress):
            x = torch.from_numpy(np.ascontiguousarray(flat[s:s + batch_size]))
            x = x.permute(0, 3, 1, 2).contiguous().to(dev)  # (B, 3, H, W) uint8
            hm = predict(x).float().cpu().numpy()  # (B, J, h, w)
            if out is None:
                out = np.empty((N * V, *hm.shape[1:]), dtype=np.float32)
            np.maximum(hm, 0.0, out=out[s:s + len(hm)])
    if out is None:  # no crops
        raise ShapeError("crops_to_heatmaps: no crops (N * V = 0)")
    return out.reshape(N, V, *out.shape[1:])
