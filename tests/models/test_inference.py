"""crops_to_heatmaps against the loops it replaced (the demo's, the bundle export's, the
video backend's), bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imupose.errors import ShapeError
from imupose.models.config import ModelConfig
from imupose.models.inference import crops_to_heatmaps
from imupose.models.orn import SN
from imupose.skeleton import TOTALCAPTURE16


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    model = SN(TOTALCAPTURE16, "resnet18", 8, (16, 8, 8)).eval()
    model.config = ModelConfig("resnet18", 8, (16, 8, 8), image_size=(64, 96),
                               heatmap_size=(16, 24))
    torch.nn.init.normal_(model.pose_net.final_layer.weight, std=0.5)  # both signs come out
    return model


@pytest.fixture(scope="module")
def crops():
    return np.random.default_rng(0).integers(0, 256, (3, 2, 96, 64, 3), dtype=np.uint8)


def _naive(model, images, batch_size):
    """The demo's network_heatmaps loop before the helper (per_view over flat crops)."""
    N, V = images.shape[:2]
    flat = images.reshape(N * V, *images.shape[2:])
    out = []
    with torch.no_grad():
        for s in range(0, len(flat), batch_size):
            x = torch.from_numpy(flat[s:s + batch_size]).permute(0, 3, 1, 2)
            hm = model.per_view(x.contiguous()[:, None])[:, 0]
            out.append(hm.float().cpu().numpy())
    hm = np.concatenate(out)
    return np.maximum(hm.reshape(N, V, *hm.shape[1:]), 0.0).astype(np.float32)


def _naive_export(predict, images, batch_size):
    """datasets.export.ModelHeatmaps' loop before the helper (a list of crops)."""
    crops = list(images.reshape(-1, *images.shape[2:]))
    out = []
    with torch.no_grad():
        for b in range(0, len(crops), batch_size):
            x = torch.from_numpy(np.stack(crops[b:b + batch_size]))
            out.append(predict(x.permute(0, 3, 1, 2).contiguous()).float().cpu().numpy())
    hm = np.concatenate(out)
    return np.maximum(hm.reshape(*images.shape[:2], *hm.shape[1:]), 0)


def _naive_backend(model, crop_bgr):
    """detect.imupose_backend's single-crop forward before the helper."""
    rgb = np.ascontiguousarray(crop_bgr[..., ::-1].transpose(2, 0, 1))
    x = torch.from_numpy(rgb).unsqueeze(0)
    with torch.no_grad():
        return model.pose_net(x)[0].clamp_min(0).float().cpu().numpy()


@pytest.mark.parametrize("batch_size", [1, 4, 6, 16])
def test_same_heatmaps_as_the_old_loops(net, crops, batch_size):
    got = crops_to_heatmaps(net, crops, batch_size)
    assert got.shape == (3, 2, 16, 24, 16) and got.dtype == np.float32
    assert (got == 0).any() and (got > 0).any()  # the clip at 0 is exercised
    np.testing.assert_array_equal(got, _naive(net, crops, batch_size))
    np.testing.assert_array_equal(crops_to_heatmaps(net.pose_net, crops, batch_size),
                                  _naive_export(net.pose_net, crops, batch_size))


def test_same_heatmap_as_the_backend_on_one_crop(net, crops):
    bgr = crops[1, 0]
    rgb = np.ascontiguousarray(bgr[..., ::-1])[None, None]
    np.testing.assert_array_equal(crops_to_heatmaps(net, rgb, 1)[0, 0],
                                  _naive_backend(net, bgr))


def test_bad_crops_are_refused(net, crops):
    with pytest.raises(ShapeError, match="uint8"):
        crops_to_heatmaps(net, crops.astype(np.float32))
    with pytest.raises(ShapeError, match=r"\(N, V, H, W, 3\)"):
        crops_to_heatmaps(net, crops[0])
    with pytest.raises(ShapeError, match="batch_size"):
        crops_to_heatmaps(net, crops, 0)
