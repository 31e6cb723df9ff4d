"""Multi-view samples: augmentation keeps image, affine and targets consistent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from imupose.geometry.camera import (
    apply_affine,
    cameras_to_arrays,
    crop_affine,
    invert_affine,
    project_points,
    root_box,
    scale_affine,
)
from imupose.heatmaps import decode_heatmaps
from imupose.synthetic.camera_rigs import ring_rig
from imupose.training.config import AugmentConfig
from imupose.training.samples import Frame, MultiViewDataset


class DotSource:
    """Crops that are black except a bright 3x3 dot at one joint's projection."""

    def __init__(self, n=3, size=(96, 64), joint=5):
        rig = cameras_to_arrays(ring_rig(3))
        rng = np.random.default_rng(0)
        self.rig, self.size, self.joint = rig, size, joint
        self.joints = rng.normal([0, 0, 1000], 300, size=(n, 16, 3))

    def __len__(self):
        return len(self.joints)

    def __getitem__(self, i):
        r, x = self.rig, self.joints[i]
        c, s = root_box(x[0], r["K"], r["R"], r["t"])
        A = crop_affine(c, s, self.size)  # (V, 2, 3)
        uv = project_points(x, r["K"], r["dist"], r["R"], r["t"])  # (V, J, 2)
        crop_uv = apply_affine(uv, A)
        imgs = np.zeros((3, self.size[1], self.size[0], 3), np.uint8)
        for v in range(3):
            px, py = np.round(crop_uv[v, self.joint]).astype(int)
            imgs[v, py - 1:py + 2, px - 1:px + 2] = 255
        return Frame(imgs, A, r["K"], r["dist"], r["R"], r["t"], uv, x, np.zeros((8, 3)))


@pytest.mark.parametrize("flip", [0.0, 1.0])
def test_augmented_image_matches_augmented_geometry(flip):
    src = DotSource()
    aug = AugmentConfig(scale=0.3, rotation_deg=40, rotation_prob=1.0, flip_prob=flip,
                        color_jitter=0.0)
    ds = MultiViewDataset(src, (24, 16), 1.0, np.full(8, 300.0), aug)
    for key in (0, 1, 2 * len(ds) + 2):  # later epochs draw other augmentations
        s = ds[key]
        hm_from_image = s["heatmap_from_image"].double()  # (V, 2, 3)
        if flip:
            assert (torch.linalg.det(hm_from_image[:, :, :2]) < 0).all()
        # The world joint projected through the augmented affine lands on the dot ...
        proj = project_points(s["joints_3d"].double(), s["K"].double(), s["dist"].double(),
                              s["R"].double(), s["t"].double(), hm_from_image)  # (V, J, 2)
        crop_from_hm = invert_affine(scale_affine(torch.eye(3, dtype=torch.float64)[:2],
                                                  (96, 64), (24, 16)))
        crop_pts = apply_affine(proj[:, src.joint], crop_from_hm)  # (V, 2) crop px
        img = s["images"].float().mean(1)  # (V, H, W)
        for v in range(3):
            ys, xs = torch.nonzero(img[v] > 60, as_tuple=True)
            centroid = torch.stack((xs.double().mean(), ys.double().mean()))
            assert torch.linalg.norm(centroid - crop_pts[v]) < 1.5
        # ... and the target peak is there too.
        coords, conf = decode_heatmaps(s["target"].double())
        # (points on the border row/column lack a neighbour for sub-pixel decoding)
        ok = ((proj >= 1) & (proj <= torch.tensor([22.0, 14.0], dtype=torch.float64))).all(-1)
        assert (s["weight"][ok] > 0).all() and ok.sum() > 20
        torch.testing.assert_close(coords[ok], proj[ok], atol=1e-3, rtol=0)


def test_no_augmentation_is_deterministic_and_weights_mark_outside():
    src = DotSource()
    ds = MultiViewDataset(src, (24, 16), 1.0, np.full(8, 300.0), None)
    a, b = ds[1], ds[1]
    assert torch.equal(a["images"], b["images"]) and torch.equal(a["target"], b["target"])
    assert a["images"].dtype == torch.uint8 and a["images"].shape == (3, 3, 64, 96)
    assert a["target"].shape == (3, 16, 16, 24)
    pts = apply_affine(a["joints_2d"].double(), a["heatmap_from_image"].double())
    inside = ((pts >= -0.5) & (pts <= torch.tensor([23.5, 15.5], dtype=torch.float64))).all(-1)
    assert torch.equal(a["weight"] > 0, inside)
    assert (a["target"][~inside] == 0).all()


def test_same_key_same_augmentation_across_instances():
    aug = AugmentConfig()
    a = MultiViewDataset(DotSource(), (24, 16), 1.0, np.full(8, 300.0), aug, seed=3)[4]
    b = MultiViewDataset(DotSource(), (24, 16), 1.0, np.full(8, 300.0), aug, seed=3)[4]
    c = MultiViewDataset(DotSource(), (24, 16), 1.0, np.full(8, 300.0), aug, seed=3)[1]
    assert torch.equal(a["heatmap_from_image"], b["heatmap_from_image"])
    assert not torch.equal(a["heatmap_from_image"], c["heatmap_from_image"])  # epoch 1 vs 0
