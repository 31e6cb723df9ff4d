"""The estimate file: Estimate round trip, the one reader's refusals, the mapping view."""

import numpy as np
import pytest

from imupose.errors import InputFileError
from imupose.formats.estimate_file import Estimate, load_estimate, save_estimate
from imupose.skeleton import H36M17, TOTALCAPTURE16

N, V, J = 5, 3, TOTALCAPTURE16.num_joints


def full_estimate(rng=None) -> Estimate:
    rng = rng or np.random.default_rng(0)
    poses = rng.normal(0, 500, (N, J, 3))
    poses[1, 4] = np.nan
    return Estimate(
        poses, TOTALCAPTURE16, "orpsm+fuse",
        joints_2d=rng.uniform(0, 1000, (N, V, J, 2)),
        confidence_2d=rng.uniform(0, 1, (N, V, J)),
        drop_reason=np.where(np.isnan(poses).any(-1), 1, 0).astype(np.int8),
        limb_weights=rng.uniform(0, 1, (N, 8)),
        views_behind=rng.uniform(size=(N, V, J)) < 0.1,
        fused_heatmaps=rng.uniform(0, 1, (N, V, J, 8, 6)).astype(np.float32),
        frame_ids=np.arange(N) * 2 + 7, fps=50.0,
        extras={"offsets": np.array([0, 2, -1]), "camera_names": np.array(["a", "b", "c"])})


def test_round_trip_keeps_every_field(tmp_path):
    est = full_estimate()
    path = save_estimate(tmp_path / "e.npz", est)
    back = load_estimate(path, fused_heatmaps=True)
    assert back.path == str(path) and back.skeleton is TOTALCAPTURE16
    assert back.method == "orpsm+fuse" and back.fps == 50.0
    for name in ("poses_3d", "joints_2d", "confidence_2d", "drop_reason", "limb_weights",
                 "views_behind", "fused_heatmaps", "frame_ids"):
        a, b = getattr(est, name), getattr(back, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert sorted(back.extras) == ["camera_names", "offsets"]
    np.testing.assert_array_equal(back.extras["offsets"], [0, 2, -1])
    # Scoring does not need the (large) fused heatmaps: left out unless asked for.
    assert load_estimate(path).fused_heatmaps is None
    with np.load(path) as z:  # the skeleton is described in the file too
        assert z["joint_names"].tolist() == list(TOTALCAPTURE16.joint_names)


def test_minimal_estimate_and_mapping_view(tmp_path):
    est = Estimate(np.zeros((2, J, 3), np.float32), "totalcapture16")
    assert est.skeleton is TOTALCAPTURE16 and est.poses_3d.dtype == np.float64
    assert est.num_views is None and est.num_frames == 2
    back = load_estimate(save_estimate(tmp_path / "m.npz", est))
    assert back.method == "estimate" and back.frame_ids is None and back.fps is None
    # The dict-style view of the file keys (code written against estimate()'s old dict).
    assert back["method"] == "estimate" and "joints_2d" not in back
    assert back.get("fps", 60.0) == 60.0 and back.get("poses_3d") is back.poses_3d
    with pytest.raises(KeyError):
        back["joints_2d"]
    assert set(back.keys()) == {"poses_3d", "skeleton", "method"}


def _write(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def _arrays(est: Estimate) -> dict:
    return dict(est.to_arrays())


@pytest.mark.parametrize("key, value, expected", [
    ("poses_3d", np.zeros((N, J, 2)), "float (N, 16, 3) mm"),
    ("poses_3d", np.full((N, J, 3), "x"), "float (N, 16, 3) mm"),
    ("skeleton", np.array("coco"), "one of"),
    ("skeleton", np.array(["totalcapture16"]), "one of"),
    ("method", np.array(3), "a string"),
    ("joints_2d", np.zeros((N + 1, V, J, 2)), "float (N=5, V, 16, 2) px"),
    ("confidence_2d", np.zeros((N, V + 1, J)), "float (N=5, V=3, 16)"),
    ("views_behind", np.zeros((N, V, J)), "bool (N=5, V=3, 16)"),
    ("drop_reason", np.zeros((N, J)), "int (N=5, 16) drop codes"),
    ("limb_weights", np.zeros((N,)), "float (N=5, L) weights"),
    ("fused_heatmaps", np.zeros((N, V, J, 4), np.float32), "heatmaps"),
    ("frame_ids", np.arange(N) * 1.5, "int (N=5,)"),
    ("frame_ids", np.array([0, 1, 1, 2, 3]), "unique frame ids"),
    ("fps", np.array(-1.0), "a finite frame rate > 0"),
    ("fps", np.array([25.0, 25.0]), "a finite frame rate > 0"),
    ("joint_names", np.array(H36M17.joint_names), "joint names of skeleton"),
    ("parents", np.zeros(J, np.int64), "parents of skeleton"),
])
def test_every_malformed_key_is_one_error_naming_file_and_key(tmp_path, key, value, expected):
    arrays = {**_arrays(full_estimate()), key: value}
    path = _write(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputFileError) as err:
        load_estimate(path, fused_heatmaps=True)
    msg = str(err.value)
    assert str(path) in msg and f"key {key!r}" in msg and expected in msg, msg


@pytest.mark.parametrize("value", [np.inf, -np.inf, 1e300])
def test_coordinates_that_are_not_measurements_are_refused(tmp_path, value):
    arrays = _arrays(full_estimate())
    arrays["poses_3d"] = arrays["poses_3d"].copy()
    arrays["poses_3d"][2, 3, 0] = value
    with pytest.raises(InputFileError, match=r"key 'poses_3d'.*finite coordinates.*\(2, 3, 0\)"):
        load_estimate(_write(tmp_path / "inf.npz", **arrays))
    # ... and never written either.
    with pytest.raises(InputFileError, match="poses_3d"):
        save_estimate(tmp_path / "out.npz", Estimate(arrays["poses_3d"], TOTALCAPTURE16))
    assert not (tmp_path / "out.npz").exists()


def test_files_that_are_not_estimates(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        load_estimate(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(InputFileError, match="text.npz: file: expected a .npz estimate"):
        load_estimate(tmp_path / "text.npz")
    np.save(tmp_path / "plain.npy", np.zeros(3))
    with pytest.raises(InputFileError, match="plain.npy: file"):
        load_estimate(tmp_path / "plain.npy")
    # A pickled object array never executes: refused as one error naming the key.
    arrays = _arrays(full_estimate())
    path = tmp_path / "obj.npz"
    with open(path, "wb") as f:
        np.savez(f, **arrays, evil=np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputFileError, match="key 'evil': expected a plain"):
        load_estimate(path)
    arrays.pop("poses_3d")
    with pytest.raises(InputFileError, match="key 'poses_3d': expected present"):
        load_estimate(_write(tmp_path / "nopose.npz", **arrays))


def test_save_is_atomic_and_replaces(tmp_path):
    path = tmp_path / "e.npz"
    save_estimate(path, full_estimate())
    save_estimate(path, Estimate(np.ones((1, J, 3)), TOTALCAPTURE16, "second"))
    assert load_estimate(path).method == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.npz"]  # no temp file left
    with pytest.raises(InputFileError, match="extra key"):
        Estimate(np.ones((1, J, 3)), TOTALCAPTURE16, extras={"poses_3d": np.zeros(1)})
