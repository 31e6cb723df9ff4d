"""Bundle round trip and one clear error per kind of malformed bundle."""

import numpy as np
import pytest

from imupose.errors import InputFileError
from imupose.formats.bundle import Bundle, load_bundle, save_bundle, write_npz
from imupose.skeleton import H36M17, TOTALCAPTURE16
from imupose.synthetic.camera_rigs import ring_rig
from imupose.synthetic.toy import clean_bundle, toy_poses


@pytest.fixture(scope="module")
def bundle():
    poses = toy_poses(TOTALCAPTURE16, 3, seed=1)
    rig = ring_rig(3, dist=np.array([-0.2, 0.24, -0.001, -0.001, -0.003]))
    return clean_bundle(TOTALCAPTURE16, poses, rig, heatmap_size=(12, 10), sigma=1.5)


def test_round_trip(tmp_path, bundle):
    path = tmp_path / "b.npz"
    save_bundle(path, bundle)
    back = load_bundle(path)
    assert back.skeleton is TOTALCAPTURE16
    assert back.heatmaps.dtype == np.float32 and back.heatmaps.shape == (3, 3, 16, 10, 12)
    for key, value in bundle.to_arrays().items():
        np.testing.assert_array_equal(back.to_arrays()[key], value, err_msg=key)
    with np.load(path) as raw:
        assert str(raw["skeleton"]) == "totalcapture16"
        assert raw["imu_limbs"].dtype.kind == "U" and raw["imu_limbs"].shape == (8, 2)
    assert [c.name for c in back.cameras()] == ["ring00", "ring01", "ring02"]
    assert back.cameras()[1].image_size == (1000, 1000)
    np.testing.assert_allclose(back.cameras()[2].R, bundle.R[2])


def test_save_is_atomic_and_exact_path(tmp_path, bundle):
    path = tmp_path / "out.bundle"
    save_bundle(path, bundle, compress=True)
    assert path.exists() and not (tmp_path / "out.bundle.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bundle"]
    assert load_bundle(path).num_frames == 3


def test_subset(bundle):
    sub = bundle.subset([2, 0])
    assert sub.num_frames == 2
    np.testing.assert_array_equal(sub.frame_ids, [2, 0])
    np.testing.assert_array_equal(sub.heatmaps[1], bundle.heatmaps[0])
    np.testing.assert_array_equal(sub.limb_dirs[0], bundle.limb_dirs[2])
    np.testing.assert_array_equal(bundle.subset(np.array([True, False, True])).frame_ids, [0, 2])
    assert bundle.subset(slice(1, None)).num_frames == 2
    with pytest.raises(InputFileError, match="frames"):
        bundle.subset([5])


def test_minimal_bundle_and_skeleton_by_name(bundle):
    b = Bundle(skeleton="totalcapture16", heatmaps=bundle.heatmaps, K=bundle.K,
               dist=bundle.dist, R=bundle.R, t=bundle.t,
               heatmap_from_image=bundle.heatmap_from_image)
    assert b.skeleton is TOTALCAPTURE16 and b.imu_limb_indices.shape == (0, 2)
    assert len(b.cameras()) == 3


def test_limb_dirs_nan_is_a_missing_reading(tmp_path, bundle):
    d = bundle.limb_dirs.copy()
    d[1, 3] = np.nan
    arrays = dict(bundle.to_arrays(), limb_dirs=d)
    write_npz(tmp_path / "b.npz", arrays)
    assert np.isnan(load_bundle(tmp_path / "b.npz").limb_dirs[1, 3]).all()


def _bad(bundle, **changes):
    arrays = bundle.to_arrays()
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value(arrays[key]) if callable(value) else value
    return arrays


def _rot_not(R):
    R = R.copy()
    R[1] *= 1.5
    return R


def _nan_heat(h):
    h = h.copy()
    h[0, 1, 2, 3, 4] = np.nan
    return h


def _reflect(R):
    R = R.copy()
    R[0] = -R[0]
    return R


def _partial_nan(d):
    d = d.copy()
    d[0, 0, 1] = np.nan
    return d


MALFORMED = {
    "missing heatmaps": (dict(heatmaps=None), "'heatmaps'", "present"),
    "missing R": (dict(R=None), "'R'", "present"),
    "missing heatmap_from_image": (dict(heatmap_from_image=None), "heatmap_from_image", "present"),
    "heatmaps 4-d": (dict(heatmaps=lambda h: h[0]), "'heatmaps'", r"\(N, V, J, H, W\)"),
    "heatmaps wrong J": (dict(heatmaps=lambda h: h[:, :, :15]), "'heatmaps'", "J = 16"),
    "NaN heatmaps": (dict(heatmaps=_nan_heat), "'heatmaps'", "finite"),
    "negative heatmaps": (dict(heatmaps=lambda h: h - 0.1), "'heatmaps'", "non-negative"),
    "K wrong V": (dict(K=lambda K: K[:2]), "'K'", "V = 3"),
    "K shape": (dict(K=lambda K: K[:, :2]), "'K'", r"\(V, 3, 3\)"),
    "dist 4 coefficients": (dict(dist=lambda d: d[:, :4]), "'dist'", r"\(V, 5\)"),
    "R not rotation": (dict(R=_rot_not), "'R'", "rotation"),
    "R reflection": (dict(R=_reflect), "'R'", "rotation"),
    "t wrong shape": (dict(t=lambda t: t[:, :2]), "'t'", r"\(V, 3\)"),
    "affine wrong N": (dict(heatmap_from_image=lambda A: A[:2]), "heatmap_from_image", "N = 3"),
    "limb_dirs not unit": (dict(limb_dirs=lambda d: 2 * d), "'limb_dirs'", "unit"),
    "limb_dirs partial NaN": (dict(limb_dirs=_partial_nan), "'limb_dirs'", "NaN"),
    "limb_dirs wrong L": (dict(limb_dirs=lambda d: d[:, :7]), "'limb_dirs'", "L = 8"),
    "imu limb not a limb": (
        dict(imu_limbs=lambda a: np.concatenate([a[:7], [["root", "head"]]])),
        "'imu_limbs'", "limbs of skeleton",
    ),
    "imu limb reversed": (dict(imu_limbs=lambda a: a[:, ::-1]), "'imu_limbs'", "limbs"),
    "unknown skeleton": (dict(skeleton=np.array("smpl24")), "'skeleton'", "preset"),
    "skeleton not a string": (dict(skeleton=np.array(3)), "'skeleton'", "string"),
    "heatmaps strings": (dict(heatmaps=np.array(["a"])), "'heatmaps'", "numeric"),
    "joints_3d wrong J": (dict(joints_3d=lambda j: j[:, :4]), "'joints_3d'", "J = 16"),
    "visibility wrong V": (dict(visibility=lambda v: v[:, :1]), "'visibility'", "V = 3"),
    "limb lengths": (dict(limb_lengths_mm=lambda x: x[:3]), "'limb_lengths_mm'", r"\(15,\)"),
    "frame ids float": (dict(frame_ids=lambda f: f + 0.5), "'frame_ids'", "integer"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_bundle_names_key(tmp_path, bundle, case):
    changes, key, expected = MALFORMED[case]
    path = tmp_path / "bad.npz"
    write_npz(path, _bad(bundle, **changes))
    with pytest.raises(InputFileError, match=key) as info:
        load_bundle(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    assert __import__("re").search(expected, message), message


def test_unreadable_files(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("not a zip")
    with pytest.raises(InputFileError, match="npz"):
        load_bundle(text)
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(InputFileError, match="single"):
        load_bundle(single)
    with pytest.raises(InputFileError, match="no such file"):
        load_bundle(tmp_path / "absent.npz")
    obj = tmp_path / "obj.npz"
    np.savez(obj, skeleton=np.array([{"a": 1}], dtype=object), heatmaps=0, K=0, dist=0,
             R=0, t=0, heatmap_from_image=0)
    with pytest.raises(InputFileError, match="skeleton"):
        load_bundle(obj)


def test_h36m_skeleton_bundle():
    poses = toy_poses(H36M17, 2)
    b = clean_bundle(H36M17, poses, ring_rig(2), heatmap_size=(8, 12))
    assert b.heatmaps.shape == (2, 2, 17, 12, 8)
    assert b.imu_limb_indices.tolist()[0] == [1, 2]
