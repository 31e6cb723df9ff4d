"""imupose.evaluation: the mask policy, frame matching, the tables, training validation."""

import numpy as np
import pytest
import torch

from imupose.errors import InputFileError
from imupose.evaluation import (
    MaskPolicy,
    MissingPrediction,
    PCKhJoints,
    bundle_pckh_outcomes,
    evaluate,
    match_frames,
)
from imupose.formats.bundle import Bundle
from imupose.formats.estimate_file import Estimate
from imupose.geometry.camera import project_points
from imupose.skeleton import TOTALCAPTURE16

N, V, J = 4, 2, TOTALCAPTURE16.num_joints
F, Z = 1000.0, 3000.0  # focal length px, camera distance mm: PCKh@1/2 radius 50 px


def scene():
    """A bundle (2 cameras 3 m away, 1000x1000 images) with some joints outside the
    image and some occluded, and predictions 12 px off (correct @1/2 and @1/6, not @1/12)
    with a few missing."""
    rng = np.random.default_rng(1)
    joints_3d = rng.uniform(-300, 300, (N, J, 3))
    joints_3d[:, 0] = 0.0  # root at the origin: radius t * 300 * F / Z
    K = np.tile(np.array([[F, 0, 500.0], [0, F, 500.0], [0, 0, 1]]), (V, 1, 1))
    R = np.stack([np.eye(3), np.diag([-1.0, 1.0, -1.0])])  # the second behind, turned
    t = np.array([[0, 0, Z], [0, 0, Z]])
    dist = np.zeros((V, 5))
    joints_2d = project_points(joints_3d[:, None], K[None], dist[None], R[None], t[None])
    joints_2d[0, 0, 3] = [1200.0, 500.0]  # outside the image
    joints_2d[1, 1, 5] = [500.0, -3.0]
    visibility = np.ones((N, V, J), bool)
    visibility[2, 0, [4, 6, 8]] = False  # occluded, inside the image
    bundle = Bundle(
        skeleton=TOTALCAPTURE16, heatmaps=np.zeros((N, V, J, 4, 4), np.float32), K=K,
        dist=dist, R=R, t=t, heatmap_from_image=np.tile(np.eye(2, 3) * 0.004, (N, V, 1, 1)),
        joints_3d=joints_3d, joints_2d=joints_2d, visibility=visibility,
        image_size=np.array([[1000, 1000]] * V), frame_ids=np.arange(N) + 100)
    pred = joints_2d + np.array([12.0, 0.0])
    pred[3, 1, 7] = np.nan  # missing detections (inside the image, visible)
    pred[3, 0, 9] = np.nan
    return bundle, pred


@pytest.mark.parametrize("joints, counted", [("in-image", N * V * J - 2),
                                              ("visible", N * V * J - 2 - 3),
                                              ("known", N * V * J)])
@pytest.mark.parametrize("missing", ["wrong", "left-out"])
def test_mask_policy_decides_which_joints_count(joints, counted, missing):
    bundle, pred = scene()
    policy = MaskPolicy(joints, missing)
    assert policy.pckh_joints is PCKhJoints(joints)
    out, notes = bundle_pckh_outcomes(pred, bundle, policy)
    assert notes == []
    n_missing = 2 if missing == "wrong" else 0
    assert int(np.isfinite(out["1/2"]).sum()) == counted - (2 - n_missing)
    # 12 px off: right at 50 and 16.7 px, wrong at 8.3 px; missing ones wrong or left out.
    assert np.nansum(out["1/2"]) == np.nansum(out["1/6"]) == counted - 2
    assert np.nansum(out["1/12"]) == 0
    assert ("left out" in policy.note()) == (missing == "left-out")


def test_policy_notes_and_fallbacks():
    bundle, pred = scene()
    assert "every joint inside the image, occluded or not" in MaskPolicy().note()
    with pytest.raises(ValueError):
        MaskPolicy("everything")
    from dataclasses import replace

    no_vis = replace(bundle, visibility=None)
    a, notes = bundle_pckh_outcomes(pred, no_vis, MaskPolicy(PCKhJoints.VISIBLE))
    b, _ = bundle_pckh_outcomes(pred, bundle, MaskPolicy(PCKhJoints.IN_IMAGE))
    assert "no visibility" in notes[0]
    np.testing.assert_array_equal(a["1/2"], b["1/2"])
    _, notes = bundle_pckh_outcomes(pred, replace(bundle, image_size=None))
    assert "no image size" in notes[0]


def test_evaluate_matches_frames_by_id_and_scores_them():
    bundle, pred = scene()
    order = np.array([2, 0, 3])
    poses = bundle.joints_3d[order] + np.array([0.0, 0.0, 10.0])
    poses[1, 2] = np.nan
    est = Estimate(poses, TOTALCAPTURE16, "shifted", joints_2d=pred[order],
                   frame_ids=bundle.frame_ids[order])
    np.testing.assert_array_equal(match_frames(est, bundle), order)
    mpjpe, pa, pck = evaluate([est, est], bundle)
    assert [r[0] for r in mpjpe.rows] == ["shifted", "shifted (2)"]
    assert mpjpe.rows[0][1][-1] == pytest.approx(10.0)
    assert pa.rows[0][1][-1] == pytest.approx(0.0, abs=1e-9)
    assert mpjpe.notes == ["shifted: 1 joint predictions missing (NaN), left out",
                           "shifted (2): 1 joint predictions missing (NaN), left out"]
    assert pck.notes == [MaskPolicy().note()]
    # frame 0 (one joint outside) and frame 3 (two missing detections) among the three.
    assert pck.rows[0][1][-1] == pytest.approx(100 * (3 * V * J - 1 - 2) / (3 * V * J - 1))
    unknown = Estimate(poses, TOTALCAPTURE16, frame_ids=np.array([1, 2, 3]))
    with pytest.raises(InputFileError, match="frame_ids.*unknown"):
        evaluate([unknown], bundle, gt_path="gt.npz")
    with pytest.raises(InputFileError, match="N = 4 frames"):
        evaluate([Estimate(poses, TOTALCAPTURE16)], bundle)


class _FixedNetwork(torch.nn.Module):
    """A 'network' whose per-view heatmaps are the batch's (stored in the images)."""

    skeleton = TOTALCAPTURE16

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))

    def per_view(self, images):
        return images.float()


def test_training_validation_scores_through_evaluation():
    """predict_correct on known heatmaps: every sample's own cameras set its radius."""
    from imupose.heatmaps import gaussian_heatmaps
    from imupose.training.validation import VALIDATION_POLICY, predict_correct

    assert VALIDATION_POLICY.pckh_joints is PCKhJoints.KNOWN
    assert VALIDATION_POLICY.missing_2d is MissingPrediction.WRONG
    B, size = 2, (64, 64)
    rng = np.random.default_rng(0)
    peaks = rng.integers(8, 56, (B, V, J, 2)).astype(np.float64)  # heatmap px
    heatmaps = gaussian_heatmaps(torch.from_numpy(peaks), size, 2.0)  # (B, V, J, h, w)
    scale = 0.1  # image px -> heatmap px
    A = np.tile(np.eye(2, 3) * scale, (B, V, 1, 1))
    truth = peaks / scale
    truth[..., 8:, 0] += 30.0  # joints 8.. are 30 px off
    truth[1, 0, 2] = np.nan  # unknown ground truth: not counted
    t = np.zeros((B, V, 3))
    t[0, :, 2], t[1, :, 2] = Z, 2 * Z  # radius @1/2: 50 px, then 25 px
    batch = {"images": heatmaps, "heatmap_from_image": torch.from_numpy(A),
             "joints_2d": torch.from_numpy(truth), "joints_3d": torch.zeros(B, J, 3),
             "K": torch.from_numpy(np.tile(np.diag([F, F, 1.0]), (B, V, 1, 1))),
             "R": torch.from_numpy(np.tile(np.eye(3), (B, V, 1, 1))),
             "t": torch.from_numpy(t)}
    out = predict_correct(_FixedNetwork(), [batch], None, "cpu", fusion_modes=())
    ok = out["net"]
    assert set(ok) == {"1/2", "1/6", "1/12"} and ok["1/2"].shape == (B, V, J)
    assert np.isnan(ok["1/2"][1, 0, 2]) and np.isfinite(ok["1/2"]).sum() == B * V * J - 1
    for thr in ok:
        np.testing.assert_array_equal(np.nan_to_num(ok[thr][:, :, :8], nan=1.0), 1.0)
    np.testing.assert_array_equal(ok["1/2"][0, :, 8:], 1.0)  # 30 <= 50 px
    np.testing.assert_array_equal(ok["1/2"][1, :, 8:], 0.0)  # 30 > 25 px
    np.testing.assert_array_equal(ok["1/6"][:, :, 8:], 0.0)
