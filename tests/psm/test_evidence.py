"""Per-joint, per-frame unary weights from the views' agreement (issue 19, psm.evidence)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imupose.errors import ImuposeError, ShapeError
from imupose.geometry.camera import project_points
from imupose.heatmaps import gaussian_heatmaps
from imupose.pipelines.psm import estimate_psm
from imupose.psm import PSMConfig
from imupose.psm.api import chain_roots, psm_poses
from imupose.psm.evidence import (
    agreement_factor,
    chain_root_weights,
    evidence_weights,
    view_disagreement_mm,
)


def _moved(scene, joint: int, views, offset_mm):
    """The scene's heatmaps with ``joint``'s peak moved by ``offset_mm`` in ``views``."""
    wrong = scene.joints_3d[:, joint] + np.asarray(offset_mm, dtype=float)
    px = project_points(wrong[:, None, None], scene.K[None], scene.dist[None], scene.R[None],
                        scene.t[None], scene.heatmap_from_image)  # (N, V, 1, 2)
    hm = scene.heatmaps.copy()
    W, H = scene.heatmap_size
    hm[:, views, joint] = gaussian_heatmaps(px[:, views], (W, H), 2.0)[:, :, 0]
    return hm.astype(np.float32)


def test_disagreement_is_small_when_the_views_agree_and_grows_with_one_wrong_view(scene):
    clean = view_disagreement_mm(scene.heatmaps, scene.rig, scene.heatmap_from_image)
    assert clean.shape == (scene.num_frames, scene.skeleton.num_joints)
    # peaks rendered at the true projections: only the sub-pixel decoding error remains
    assert np.nanmax(clean) < 10.0
    j = scene.skeleton.index("lelbow")
    across = 150.0 * scene.R[0, 0]  # along view 0's image x axis
    bad = view_disagreement_mm(_moved(scene, j, [0], across), scene.rig,
                               scene.heatmap_from_image)
    assert (bad[:, j] > 30.0).all()
    others = np.arange(scene.skeleton.num_joints) != j
    np.testing.assert_allclose(bad[:, others], clean[:, others])


def test_disagreement_is_unknown_below_three_views(scene):
    hm = scene.heatmaps.copy()
    hm[:, 1:, 3] = 0.0  # joint 3 seen by view 0 only
    hm[:, 2:, 5] = 0.0  # joint 5 by two views: two rays always nearly meet
    r = view_disagreement_mm(hm, scene.rig, scene.heatmap_from_image)
    assert np.isnan(r[:, [3, 5]]).all() and np.isfinite(np.delete(r, [3, 5], axis=1)).all()
    with pytest.raises(ShapeError):
        view_disagreement_mm(hm[:, :2], scene.rig, scene.heatmap_from_image)


def test_weights_known_answer():
    r = np.array([[0.0, 10.0, 10.0, 30.0, np.nan]])  # median of r^2: 100
    w = evidence_weights(r, floor_mm=10.0, power=1.0)
    np.testing.assert_allclose(w, [[2.0, 1.0, 1.0, 1.0, 1.0]])  # (100+100)/(100+0) = 2
    np.testing.assert_allclose(evidence_weights(r, 10.0, 2.0), [[4.0, 1.0, 1.0, 1.0, 1.0]])
    np.testing.assert_array_equal(evidence_weights(r, 10.0, 0.0), np.ones((1, 5)))
    np.testing.assert_allclose(evidence_weights(r, 10.0, 2.0, max_weight=3.0),
                               [[3.0, 1.0, 1.0, 1.0, 1.0]])
    # a frame without any known joint, and monotone: better agreement, larger weight
    assert (evidence_weights(np.full((2, 3), np.nan), 5.0, 2.0) == 1.0).all()
    w = evidence_weights(np.array([[0.0, 2.0, 5.0, 20.0, 20.0, 20.0]]), 5.0, 2.0)[0]
    assert (np.diff(w) <= 0).all() and w.min() == 1.0


def test_config_checks_and_off_by_default(scene):
    with pytest.raises(ImuposeError, match="evidence_weight"):
        PSMConfig(evidence_weight=-1.0)
    with pytest.raises(ImuposeError, match="evidence_floor_mm"):
        PSMConfig(evidence_floor_mm=0.0)
    with pytest.raises(ImuposeError, match="evidence_max"):
        PSMConfig(evidence_max=0.5)
    assert PSMConfig().evidence_weight == 0.0
    # a floor that makes every weight 1 is the paper's model exactly
    huge = PSMConfig(evidence_weight=1.0, evidence_floor_mm=1e9)
    np.testing.assert_array_equal(estimate_psm(scene, True, huge), estimate_psm(scene, True))


def test_a_clear_shoulder_is_not_dragged_by_a_wrong_elbow(scene):
    """The demo's trade in miniature: the left elbow detected 150 mm off in two of four
    views, the shoulder clear. The weight keeps the shoulder at least as well placed as
    the paper's ORPSM, on a clean scene still at mm accuracy."""
    sk = scene.skeleton
    e, s = sk.index("lelbow"), sk.index("lshoulder")
    bad = dataclasses.replace(scene, heatmaps=_moved(scene, e, [0, 1], [0.0, 150.0, 0.0]))

    def err(b, c, j):
        return np.linalg.norm(estimate_psm(b, True, c)[:, j] - scene.joints_3d[:, j], -1)

    paper = PSMConfig(chain_root_weight=1.0)
    cfg = dataclasses.replace(paper, evidence_weight=2.0)
    assert err(bad, cfg, s).mean() <= err(bad, paper, s).mean() + 0.5
    assert np.linalg.norm(estimate_psm(scene, True, cfg) - scene.joints_3d, axis=-1).mean() < 5


def test_chain_roots_are_the_torso_ends_of_the_imu_chains(scene):
    sk = scene.skeleton
    limbs = np.asarray(scene.imu_limb_indices)
    reading = np.ones((3, len(limbs)), dtype=bool)
    thigh = [li for li, (p, c) in enumerate(limbs) if sk.joint_names[c] == "lknee"][0]
    reading[1, thigh] = False  # frame 1: no left thigh reading: the left knee starts a chain
    reading[2] = False  # frame 2: no reading at all
    roots = chain_roots(limbs, reading, sk.num_joints)
    names = lambda row: sorted(sk.joint_names[j] for j in np.flatnonzero(row))  # noqa: E731
    assert names(roots[0]) == ["lhip", "lshoulder", "rhip", "rshoulder"]
    assert names(roots[1]) == ["lknee", "lshoulder", "rhip", "rshoulder"]
    assert names(roots[2]) == []


def test_chain_root_weight_changes_orpsm_only_and_holds_the_shoulder(scene):
    with pytest.raises(ImuposeError, match="chain_root_weight"):
        PSMConfig(chain_root_weight=0.0)
    cfg = PSMConfig(chain_root_weight=3.0, chain_root_agree_mm=0.0)  # on every chain root
    paper = PSMConfig(chain_root_weight=1.0)
    np.testing.assert_array_equal(estimate_psm(scene, False, cfg),
                                  estimate_psm(scene, False, paper))
    sk = scene.skeleton
    e, s = sk.index("lelbow"), sk.index("lshoulder")
    across = 150.0 * scene.R[0, 0]
    bad = dataclasses.replace(scene, heatmaps=_moved(scene, e, [0, 1, 2, 3], across))

    def err(c, j):
        return np.linalg.norm(estimate_psm(bad, True, c)[:, j] - scene.joints_3d[:, j], -1)

    # the elbow wrong the same way in every view (the demo's failure): the paper's ORPSM
    # moves the clear shoulder toward it, the chain-root weight keeps it nearer the truth
    assert err(cfg, s).mean() < err(paper, s).mean()
    assert np.linalg.norm(estimate_psm(scene, True, cfg) - scene.joints_3d, axis=-1).mean() < 5


def test_agreement_factor_and_chain_root_weights_known_answer():
    a = agreement_factor(np.array([[0.0, 20.0, np.nan, 60.0]]), 20.0)
    np.testing.assert_allclose(a, [[1.0, 0.5, 1.0, 0.1]])  # unknown r: as without the gate
    roots = np.array([[True, True, False, True]])
    np.testing.assert_allclose(chain_root_weights(roots, 3.0, a), [[3.0, 2.0, 1.0, 1.2]])
    np.testing.assert_allclose(chain_root_weights(roots, 3.0), [[3.0, 3.0, 1.0, 3.0]])
    with pytest.raises(ImuposeError, match="scale_mm"):
        agreement_factor(a, 0.0)
    with pytest.raises(ShapeError):
        chain_root_weights(roots, 3.0, a[:, :2])
    with pytest.raises(ImuposeError, match="chain_root_agree_mm"):
        PSMConfig(chain_root_agree_mm=-1.0)


def test_agreeing_shoulder_holds_against_a_wrong_elbow(scene):
    sk = scene.skeleton
    e, s = sk.index("lelbow"), sk.index("lshoulder")
    across = 150.0 * scene.R[0, 0]
    bad = dataclasses.replace(scene, heatmaps=_moved(scene, e, [0, 1, 2, 3], across))
    paper = PSMConfig(chain_root_weight=1.0)
    agree = PSMConfig(chain_root_weight=3.0, chain_root_agree_mm=20.0)

    def err(c):
        return np.linalg.norm(estimate_psm(bad, True, c)[:, s] - scene.joints_3d[:, s], -1)

    # the shoulder's views agree (r of a few mm): it keeps most of the boost and holds
    r = view_disagreement_mm(bad.heatmaps, scene.rig, scene.heatmap_from_image)[:, s]
    assert (agreement_factor(r[:, None], 20.0) > 0.8).all()
    assert err(agree).mean() < err(paper).mean()


def test_swapped_shoulder_is_not_boosted(scene):
    sk = scene.skeleton
    s, m = sk.index("lshoulder"), sk.index("rshoulder")
    offset = scene.joints_3d[:, m] - scene.joints_3d[:, s]  # (N, 3): its mirror's place
    hm = _moved(scene, s, [0], offset)  # view 0 sees the left shoulder at the right one
    a = agreement_factor(view_disagreement_mm(hm, scene.rig, scene.heatmap_from_image), 20.0)
    clean = agreement_factor(view_disagreement_mm(scene.heatmaps, scene.rig,
                                                  scene.heatmap_from_image), 20.0)
    assert (a[:, s] < 0.1).all() and (clean[:, s] > 0.8).all()  # the swap shows
    is_root = np.zeros(a.shape, dtype=bool)
    is_root[:, s] = True
    assert (chain_root_weights(is_root, 3.0, a)[:, s] < 1.2).all()
    assert (chain_root_weights(is_root, 3.0, clean)[:, s] > 2.6).all()
    # end to end: with the swap the agreement-gated weight solves like the paper's ORPSM
    bad = dataclasses.replace(scene, heatmaps=hm)
    paper = PSMConfig(chain_root_weight=1.0)
    agree = PSMConfig(chain_root_weight=3.0, chain_root_agree_mm=20.0)
    np.testing.assert_allclose(estimate_psm(bad, True, agree)[:, s],
                               estimate_psm(bad, True, paper)[:, s], atol=15.0)


def test_agreement_is_read_from_the_bundles_own_maps(scene):
    # ORN-fused maps put a peak in every view; the gate reads the detector's (the bundle's)
    sk = scene.skeleton
    e, s, m = sk.index("lelbow"), sk.index("lshoulder"), sk.index("rshoulder")
    bad = _moved(scene, e, [0, 1, 2, 3], 150.0 * scene.R[0, 0])  # elbow wrong in every view
    swapped = _moved(dataclasses.replace(scene, heatmaps=bad), s, [0],
                     scene.joints_3d[:, m] - scene.joints_3d[:, s])
    paper = PSMConfig(chain_root_weight=1.0)
    agree = PSMConfig(chain_root_weight=3.0, chain_root_agree_mm=20.0)
    own = dataclasses.replace(scene, heatmaps=bad)
    boosted = estimate_psm(own, True, agree, heatmaps=bad)[:, s]
    # the same maps solved, but the bundle's own maps show the shoulder swapped: no boost
    gated = estimate_psm(dataclasses.replace(scene, heatmaps=swapped), True, agree,
                         heatmaps=bad)[:, s]
    np.testing.assert_allclose(gated, estimate_psm(own, True, paper, heatmaps=bad)[:, s],
                               atol=2.0)
    assert np.abs(boosted - gated).max() > 2.0
    with pytest.raises(ShapeError, match="agreement_heatmaps"):
        psm_poses(bad, scene.rig, scene.heatmap_from_image, sk,
                  np.full(sk.num_joints - 1, 300.0), config=agree, agreement_heatmaps=bad[:, :2])


def _shoulder_scene(scene):
    """The demo's trade in miniature: the left elbow detected 150 mm off the same way in
    every view (its rays meet at the wrong point, so no view agreement can flag it), the
    left shoulder clear, the upper arm's direction pinned by its IMU."""
    e = scene.skeleton.index("lelbow")
    return dataclasses.replace(scene, heatmaps=_moved(scene, e, [0, 1, 2, 3],
                                                      150.0 * scene.R[0, 0]))


def test_shipped_default_keeps_a_clear_shoulder_against_a_consistently_wrong_elbow(scene):
    sk = scene.skeleton
    s = sk.index("lshoulder")
    bad = _shoulder_scene(scene)
    default, off = PSMConfig(), PSMConfig(chain_root_weight=1.0)
    assert (default.chain_root_weight, default.chain_root_agree_mm) == (5.0, 20.0)

    def err(c, orientation=True):
        est = estimate_psm(bad, orientation, c)[:, s]
        return np.linalg.norm(est - scene.joints_3d[:, s], axis=-1).mean()

    shipped, paper, psm = err(default), err(off), err(off, False)
    # the paper's ORPSM moves the clear shoulder toward the wrong elbow (measured: 15.0 mm
    # against PSM's 1.6, which has no IMU term); the default holds it (3.7 mm)
    assert paper > psm + 10.0
    assert shipped < psm + 4.0 and shipped < paper / 3.0
    # off (weight 1) is the paper's ORPSM exactly, whatever the gate's scale
    np.testing.assert_array_equal(
        estimate_psm(bad, True, off),
        estimate_psm(bad, True, PSMConfig(chain_root_weight=1.0, chain_root_agree_mm=0.0)))
    # PSM is not touched by the chain-root boost
    np.testing.assert_array_equal(estimate_psm(bad, False, default),
                                  estimate_psm(bad, False, off))
    # a clean scene stays at mm accuracy under the default
    assert np.linalg.norm(estimate_psm(scene, True) - scene.joints_3d, axis=-1).mean() < 5


@pytest.mark.parametrize("field,value", [
    ("chain_root_weight", 0.0), ("chain_root_weight", -3.0),
    ("chain_root_weight", float("nan")), ("chain_root_weight", float("inf")),
    ("chain_root_weight", "5"), ("chain_root_weight", None), ("chain_root_weight", True),
    ("chain_root_agree_mm", -1.0), ("chain_root_agree_mm", float("nan")),
    ("chain_root_agree_mm", float("inf")), ("chain_root_agree_mm", "20"),
])
def test_chain_root_options_reject_hostile_values(field, value):
    with pytest.raises(ImuposeError, match=field):
        PSMConfig(**{field: value})


@pytest.mark.parametrize("option", ["chain_root_weight=0", "chain_root_weight=.inf",
                                    "chain_root_agree_mm=-5", "chain_root_agree_mm=wide"])
def test_estimate_command_names_a_hostile_chain_root_option(scene, tmp_path, option, capsys):
    from imupose.cli import main
    from imupose.formats.bundle import save_bundle

    path = tmp_path / "scene.npz"
    save_bundle(path, scene.subset(slice(0, 1)))
    rc = main(["estimate", str(path), "--method", "orpsm", "-o", str(tmp_path / "o.npz"),
               "--no-progress", "-O", option])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert option.split("=")[0] in err and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()
