"""imupose.datasets.sources: a dataset by name -> its protocol split, heatmaps, bundles."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures_totalcapture import toolbox_entries, write_release, write_toolbox

from imupose.datasets.export import ModelHeatmaps, OracleHeatmaps
from imupose.datasets.protocols import H36M, TOTALCAPTURE
from imupose.datasets.sources import (
    DATASETS,
    bundle_namer,
    check_release,
    export_split,
    heatmap_source,
    protocol_cameras,
    read_split_frames,
)
from imupose.datasets.totalcapture.names import ACTION_IDS
from imupose.errors import ImuposeError
from imupose.formats.bundle import load_bundle
from imupose.skeleton import H36M17

# the protocol's test sequences of subjects 1 and 4 and the training sequences of subject 1
SEQUENCES = ([s for s in TOTALCAPTURE.sequences("test") if s[0] in (1, 4)]
             + [s for s in TOTALCAPTURE.sequences("train") if s[0] == 1])
TEST_KEYS = sorted((s, ACTION_IDS[a], i) for s, a, i in SEQUENCES[:6])


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("tc_sources")
    rig, truths = write_release(root, SEQUENCES, num_frames=4)
    return root, rig, truths


def test_protocol_cameras_and_unknown_datasets():
    assert protocol_cameras("totalcapture") == protocol_cameras("totalcapture-raw") == (1, 3, 5, 7)
    assert protocol_cameras("h36m") == H36M.cameras == (1, 2, 3, 4)
    for call in (protocol_cameras, bundle_namer, lambda d: read_split_frames(d, "x")):
        with pytest.raises(ImuposeError, match=r"unknown dataset 'mpii'.*totalcapture-raw"):
            call("mpii")


def test_bundle_names_of_both_datasets():
    tc, h36m = bundle_namer("totalcapture-raw"), bundle_namer("h36m")
    assert tc((1, ACTION_IDS["walking"], 2)) == ("s1_walking2", "S1", "walking2")
    assert bundle_namer("totalcapture")((4, ACTION_IDS["acting"], 3)) == ("s4_acting3", "S4",
                                                                         "acting3")
    assert h36m((9, 4, 1)) == ("s9_Eating-1", "S9", "Eating-1")
    assert h36m((11, 99, 2)) == ("s11_act99-2", "S11", "act99-2")  # an id outside the table


def _keys(frames):
    return sorted({(f.subject, f.action, f.subaction) for f in frames})


def test_raw_split_follows_the_protocol(release):
    root, _, _ = release
    test = read_split_frames("totalcapture-raw", root, "test", subjects=(1, 4))
    assert _keys(test) == TEST_KEYS
    assert all(f.camera_ids == TOTALCAPTURE.camera_ids for f in test)
    assert len(test) == 6 * 4  # 6 sequences x 4 frames
    only4 = read_split_frames("totalcapture-raw", root, "test", subjects=(4,), step=2,
                              cameras=(2, 8))
    assert _keys(only4) == [k for k in TEST_KEYS if k[0] == 4]
    assert [f.frame for f in only4] == [0, 2] * 3 and only4[0].camera_ids == (1, 7)
    # a sequence of the split missing from the release is named, not skipped
    with pytest.raises(ImuposeError, match=r"s2/walking2"):
        read_split_frames("totalcapture-raw", root, "test")


def test_toolbox_split_equals_the_raw_split(release, tmp_path):
    root, rig, truths = release
    entries = [e for t in truths for e in toolbox_entries(t, rig)]
    pkl = write_toolbox(tmp_path, entries)
    tool = read_split_frames("totalcapture", pkl, "test", images=tmp_path / "images")
    raw = read_split_frames("totalcapture-raw", root, "test", subjects=(1, 4))
    assert _keys(tool) == _keys(raw) == TEST_KEYS  # the pickle's training sequences are left
    by_key = {(f.subject, f.action, f.frame): f for f in raw}
    for f in tool:
        np.testing.assert_allclose(f.joints_3d, by_key[(f.subject, f.action, f.frame)].joints_3d,
                                   atol=1e-3)
    stepped = read_split_frames("totalcapture", pkl, "test", subjects=(1,), step=5,
                                with_images=False)
    assert len(stepped) == 3 and {f.subject for f in stepped} == {1}  # 12 frames, every 5th


def test_heatmap_sources():
    oracle = heatmap_source(crop_size=(128, 96), heatmap_size=(32, 24), sigma=1.5, noise_px=0.5,
                            seed=4)
    assert isinstance(oracle, OracleHeatmaps) and not oracle.needs_images
    assert (oracle.crop_size, oracle.heatmap_size, oracle.sigma, oracle.noise_px,
            oracle.seed) == ((128, 96), (32, 24), 1.5, 0.5, 4)


def test_export_split_writes_the_split_with_the_training_prior(release, tmp_path):
    root, _, _ = release
    heatmaps = heatmap_source(crop_size=(64, 64), heatmap_size=(16, 16))
    done = export_split("totalcapture-raw", root, tmp_path / "b", heatmaps, "test",
                        subjects=(1,), train_source=root)
    assert done.num_views == 4 and done.num_frames == 3 * 4
    index = json.loads((tmp_path / "b" / "index.json").read_text())["bundles"]
    assert index == done.index
    assert sorted(e["file"] for e in index) == ["s1_acting3.npz", "s1_freestyle3.npz",
                                                "s1_walking2.npz"]
    bundle = load_bundle(tmp_path / "b" / "s1_walking2.npz")
    assert bundle.heatmaps.shape == (4, 4, 16, 16, 16)
    # the prior: median limb lengths of the training split, not of the test split
    train = read_split_frames("totalcapture-raw", root, "train", subjects=(1,),
                              with_images=False)
    X = np.stack([f.joints_3d for f in train])
    pairs = np.array(train[0].skeleton.limbs)
    expected = np.median(np.linalg.norm(X[:, pairs[:, 1]] - X[:, pairs[:, 0]], axis=-1), 0)
    np.testing.assert_allclose(bundle.limb_lengths_mm, expected, rtol=1e-6)


def test_export_split_refuses_a_model_of_other_joints(release, tmp_path):
    root, _, _ = release
    model = ModelHeatmaps(lambda images: None, (64, 64))
    model.skeleton = H36M17  # the dataset is totalcapture16
    with pytest.raises(ImuposeError, match=r"predicts 'h36m17' joints.*'totalcapture16'"):
        export_split("totalcapture-raw", root, tmp_path / "b", model, subjects=(1,))
    assert not (tmp_path / "b").exists()
    with pytest.raises(ImuposeError, match=r"no frames of the test split"):
        export_split("totalcapture-raw", root, tmp_path / "b", heatmap_source(), subjects=(6,))


def test_check_release_reports_problems_per_sequence(release):
    root, _, _ = release
    checks = list(check_release(root, "test", subjects=(1, 5)))
    by_name = {c.name: c for c in checks}
    assert set(by_name) == {f"s{s}/{a}{i}" for s, a, i in TOTALCAPTURE.sequences("test")
                            if s in (1, 5)}
    good = by_name["s1/walking2"]
    assert good.ok and good.aligned and good.error is None
    assert list(good.counts.values()) == [4] * 6  # vicon, xsens, 4 cameras
    assert good.agreement_deg.shape == (8,) and good.agreement_deg.max() < 1e-3
    missing = by_name["s5/freestyle3"]  # not in this release
    assert not missing.ok and missing.error and missing.counts is None


def test_export_bundle_command_offers_every_dataset():
    import argparse

    from imupose.commands.export_bundle import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    action = next(a for a in parser._actions if a.dest == "dataset")
    assert tuple(action.choices) == DATASETS
