"""``imupose estimate`` in frame chunks: the same file as the in-memory run, resumable,
and the bundle checks of ``load_bundle`` on a file read chunk by chunk."""

import dataclasses
import os
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

from imupose.errors import ImuposeError, InputFileError
from imupose.formats.bundle import load_bundle, save_bundle, write_npz
from imupose.formats.bundle_stream import open_bundle
from imupose.geometry.camera import Camera
from imupose.io_safety import OutputError
from imupose.pipelines import chunked
from imupose.pipelines.session import estimate_file
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.toy import clean_bundle, toy_poses
from imupose.temporal import TemporalConfig

N = 10


def _bundle(n=N, size=(16, 16)):
    """Noisy heatmaps, a flipped sensor, a missing reading, two clips (frame-id jump),
    no limb lengths (PSM takes the median of a triangulation pass of all frames)."""
    rng = np.random.default_rng(3)
    b = clean_bundle(TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, n, seed=1), h36m_cameras("S9"),
                     size, 1.2)
    h = b.heatmaps + rng.random(b.heatmaps.shape).astype(np.float32) * 0.05
    h[2, 1, 3] = 0
    d = b.limb_dirs.copy()
    d[n // 3:, 2] *= -1
    d[1, 0] = np.nan
    ids = np.arange(n)
    ids[n // 2:] += 1000
    return dataclasses.replace(b, heatmaps=h, limb_dirs=d, limb_lengths_mm=None, frame_ids=ids)


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    d = tmp_path_factory.mktemp("chunked")
    b = _bundle()
    save_bundle(d / "plain.npz", b)
    save_bundle(d / "deflated.npz", b, compress=True)
    return d


def _read(path):
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _same(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def _ref(paths, name, **kw):
    out = paths / f"ref-{name}.npz"
    if not out.exists():
        estimate_file(paths / "plain.npz", out, chunk_frames=0, **kw)
    return _read(out)


CASES = {
    "triangulate": dict(method="triangulate"),
    "psm": dict(method="psm"),
    "orpsm-reliability": dict(method="orpsm"),
    "orpsm-triangulated-reliability": dict(method="orpsm",
                                           options={"reliability_source": "triangulate"}),
    # the temporal stage over the two clips of 5 frames (halo across chunks of 1 and 3)
    "psm-smooth": dict(method="psm", smooth=TemporalConfig(window=3, polyorder=1, max_gap=1)),
    "orpsm-smooth-gaussian": dict(method="orpsm", smooth=TemporalConfig(method="gaussian")),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("chunk", [1, 3, N, N + 5])
@pytest.mark.parametrize("file", ["plain", "deflated"])
def test_chunked_equals_in_memory(paths, tmp_path, case, chunk, file):
    kw = CASES[case]
    out = tmp_path / "out.npz"
    done = estimate_file(paths / f"{file}.npz", out, chunk_frames=chunk, **kw)
    _same(_read(out), _ref(paths, case, **kw))
    assert done.summary.chunks == -(-N // chunk)
    assert not (tmp_path / "out.npz.partial").exists()
    assert sorted(os.listdir(tmp_path)) == ["out.npz"]
    if "smooth" in kw:
        got = _read(out)
        assert got["smooth_status"].shape == (N, TOTALCAPTURE16.num_joints)
        assert not np.array_equal(got["poses_3d"], got["poses_3d_raw"], equal_nan=True)
        assert done.summary.smoothing is not None
        assert np.isfinite(done.summary.mpjpe_raw) and np.isfinite(done.summary.mpjpe)
        assert done.summary.mpjpe != done.summary.mpjpe_raw


@pytest.mark.parametrize(("method", "chunk"), [("triangulate", 1), ("orpsm", 3)])
def test_chunked_fuse_equals_in_memory(tmp_path, method, chunk):
    # the in-memory fuser fuses frames 0-3 then 4-5; chunks of 1 or 3 frames cut across
    b = _bundle(6, (12, 12))
    save_bundle(tmp_path / "b.npz", b, compress=chunk == 1)
    estimate_file(tmp_path / "b.npz", tmp_path / "ref.npz", method, fuse=True, chunk_frames=0,
                  fuse_options={"num_depths": 8})
    estimate_file(tmp_path / "b.npz", tmp_path / "out.npz", method, fuse=True,
                  chunk_frames=chunk, fuse_options={"num_depths": 8})
    ref = _read(tmp_path / "ref.npz")
    assert "fused_heatmaps" in ref and "limb_weights" in ref
    _same(_read(tmp_path / "out.npz"), ref)


def test_views_behind_written_when_one_chunk_has_them(tmp_path):
    b = _bundle()
    cams = b.cameras()
    F = np.diag([-1.0, 1.0, -1.0])  # camera 0 turned 180 deg: sees the person behind it
    c = cams[0]
    cams[0] = Camera(c.K, c.dist, F @ c.R, F @ c.t, c.image_size, c.name)
    h = b.heatmaps.copy()
    h[:6, 0] = 0  # no detection in view 0 for the first chunks: nothing excluded there
    turned = b.__class__.from_cameras(TOTALCAPTURE16, h, cams, b.heatmap_from_image,
                                      joints_3d=b.joints_3d, frame_ids=b.frame_ids)
    save_bundle(tmp_path / "b.npz", turned)
    estimate_file(tmp_path / "b.npz", tmp_path / "ref.npz", "triangulate", chunk_frames=0)
    estimate_file(tmp_path / "b.npz", tmp_path / "out.npz", "triangulate", chunk_frames=3)
    ref = _read(tmp_path / "ref.npz")
    assert ref["views_behind"][:6].sum() == 0 and ref["views_behind"][6:].any()
    _same(_read(tmp_path / "out.npz"), ref)


class _Killed(BaseException):
    pass


def _kill_after(monkeypatch, name, count):
    seen = []

    def hook(pass_name, index):
        seen.append((pass_name, index))
        if pass_name == name and sum(p == name for p, _ in seen) == count:
            raise _Killed

    monkeypatch.setattr(chunked, "after_chunk", hook)
    return seen


def test_kill_and_resume_redoes_only_unfinished_chunks(paths, tmp_path, monkeypatch):
    out = tmp_path / "out.npz"
    kw = CASES["orpsm-reliability"]
    _kill_after(monkeypatch, "chunk", 2)
    with pytest.raises(_Killed):
        estimate_file(paths / "deflated.npz", out, chunk_frames=3, **kw)
    assert not out.exists()
    partial = tmp_path / "out.npz.partial"
    assert {p.name for p in partial.iterdir() if p.name.startswith("chunk.")} == {
        "chunk.000000.npz", "chunk.000001.npz"}
    seen = _kill_after(monkeypatch, "never", 1)
    notes = []
    done = estimate_file(paths / "deflated.npz", out, chunk_frames=3, log=notes.append, **kw)
    assert seen == [("chunk", 2), ("chunk", 3)]  # the vision pass was complete: not redone
    assert done.summary.chunks_resumed == 2
    assert any("resuming, 2 of 4 chunks" in n for n in notes)
    _same(_read(out), _ref(paths, "orpsm-reliability", **kw))
    assert not partial.exists()


def test_changed_options_start_over(paths, tmp_path, monkeypatch):
    out = tmp_path / "out.npz"
    _kill_after(monkeypatch, "chunk", 1)
    with pytest.raises(_Killed):
        estimate_file(paths / "plain.npz", out, "psm", chunk_frames=4)
    seen = _kill_after(monkeypatch, "never", 1)
    notes = []
    estimate_file(paths / "plain.npz", out, "psm", chunk_frames=4, log=notes.append,
                  options={"num_bins": 12})
    assert any("starting over" in n and "settings" in n for n in notes), notes
    assert [i for p, i in seen if p == "chunk"] == [0, 1, 2]
    ref = tmp_path / "ref.npz"
    estimate_file(paths / "plain.npz", ref, "psm", chunk_frames=0, options={"num_bins": 12})
    _same(_read(out), _read(ref))


def test_changed_input_starts_over(paths, tmp_path, monkeypatch):
    bundle = tmp_path / "b.npz"
    bundle.write_bytes((paths / "plain.npz").read_bytes())
    out = tmp_path / "out.npz"
    _kill_after(monkeypatch, "chunk", 1)
    with pytest.raises(_Killed):
        estimate_file(bundle, out, "triangulate", chunk_frames=4)
    b = load_bundle(bundle)
    save_bundle(bundle, b.subset(slice(0, 8)))
    _kill_after(monkeypatch, "never", 1)
    notes = []
    estimate_file(bundle, out, "triangulate", chunk_frames=4, log=notes.append)
    assert any("another input" in n for n in notes) and _read(out)["poses_3d"].shape[0] == 8


def test_foreign_partial_folder_is_never_touched(paths, tmp_path):
    partial = tmp_path / "out.npz.partial"
    partial.mkdir()
    (partial / "mine.txt").write_text("user data")
    with pytest.raises(OutputError, match="without an imupose manifest.json"):
        estimate_file(paths / "plain.npz", tmp_path / "out.npz", "triangulate", chunk_frames=4)
    assert (partial / "mine.txt").read_text() == "user data"


def test_killed_while_writing_the_manifest_is_not_a_foreign_folder(paths, tmp_path):
    """A kill between creating the folder and renaming the manifest into place leaves only
    a dead process's temp file: the rerun must go on (found by the batch kill-and-rerun)."""
    from imupose import io_safety

    partial = tmp_path / "out.npz.partial"
    partial.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    temp = partial / f"{io_safety.TEMP_PREFIX}{io_safety._HOST}.{dead}.abcd1234.manifest.json"
    temp.write_text("{")
    done = estimate_file(paths / "plain.npz", tmp_path / "out.npz", "triangulate",
                         chunk_frames=4)
    assert done.num_frames == N and (tmp_path / "out.npz").is_file()
    assert not partial.exists()


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_sigkill_then_rerun_resumes(paths, tmp_path):
    out = tmp_path / "out.npz"
    cmd = [sys.executable, "-m", "imupose", "estimate", str(paths / "plain.npz"), "--method",
           "psm", "-o", str(out), "--chunk-frames", "1", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    partial = tmp_path / "out.npz.partial"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if partial.is_dir() and any(p.name.startswith("chunk.") for p in partial.iterdir()):
            break
        time.sleep(0.01)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be killed")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    done_before = sum(p.name.startswith("chunk.") for p in partial.iterdir())
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"resuming, {done_before} of {N} chunks already done" in r.stderr
    assert "resumed" in r.stdout
    _same(_read(out), _ref(paths, "psm", method="psm"))
    assert not partial.exists()


# --------------------------------------------------------------------------- hostile


def _member_bytes(path):
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


def _write_members(path, members):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def _same_error(path):
    """The chunked reader fails like load_bundle: same file, key and expectation."""
    with pytest.raises(InputFileError) as full:
        load_bundle(path)
    with pytest.raises(InputFileError) as streamed:
        with open_bundle(path) as r:
            for _ in r.chunks(3):
                pass
    a, b = full.value, streamed.value
    assert (a.path, a.field, a.expected) == (b.path, b.field, b.expected)
    return a, b


def test_truncated_member(paths, tmp_path):
    members = _member_bytes(paths / "plain.npz")
    members["heatmaps.npy"] = members["heatmaps.npy"][:-100]
    _write_members(tmp_path / "bad.npz", members)
    a, b = _same_error(tmp_path / "bad.npz")
    assert a.field == "key 'heatmaps'" and str(a) == str(b)


def test_header_lying_about_shape(paths, tmp_path):
    members = _member_bytes(paths / "plain.npz")
    data = members["limb_dirs.npy"]
    members["limb_dirs.npy"] = data.replace(f"({N}, 8, 3)".encode(),
                                            f"({N + 2}, 8, 3)".encode(), 1)
    assert members["limb_dirs.npy"] != data
    _write_members(tmp_path / "bad.npz", members)
    a, b = _same_error(tmp_path / "bad.npz")
    assert a.field == "key 'limb_dirs'" and str(a) == str(b)


@pytest.mark.parametrize("key", ["heatmap_from_image", "limb_dirs", "joints_3d", "joints_2d",
                                 "visibility", "frame_ids"])
def test_frame_key_with_wrong_n(paths, tmp_path, key):
    arrays = _read(paths / "plain.npz")
    arrays[key] = arrays[key][:-1]
    write_npz(tmp_path / "bad.npz", arrays)
    a, b = _same_error(tmp_path / "bad.npz")
    assert a.field == f"key {key!r}" and str(a) == str(b)  # the same numbers, from headers


def test_bad_values_in_a_late_chunk(paths, tmp_path):
    arrays = _read(paths / "plain.npz")
    arrays["heatmaps"][N - 1, 0, 0, 0, 0] = -1.0
    write_npz(tmp_path / "bad.npz", arrays)
    _same_error(tmp_path / "bad.npz")
    with pytest.raises(InputFileError, match="heatmaps"):
        estimate_file(tmp_path / "bad.npz", tmp_path / "out.npz", "triangulate", chunk_frames=3)
    assert not (tmp_path / "out.npz").exists()


def test_repeated_frame_ids_refused_before_work(paths, tmp_path, monkeypatch):
    arrays = _read(paths / "plain.npz")
    arrays["frame_ids"][3] = arrays["frame_ids"][2]
    write_npz(tmp_path / "bad.npz", arrays)
    seen = _kill_after(monkeypatch, "never", 1)
    with pytest.raises(InputFileError, match="unique frame ids"):
        estimate_file(tmp_path / "bad.npz", tmp_path / "out.npz", "triangulate", chunk_frames=3)
    assert seen == []
    with pytest.raises(InputFileError, match="unique frame ids"):
        estimate_file(tmp_path / "bad.npz", tmp_path / "out.npz", "triangulate", chunk_frames=0)


def test_chunk_frames_must_be_positive(paths, tmp_path):
    with pytest.raises(ImuposeError, match="chunk-frames"):
        estimate_file(paths / "plain.npz", tmp_path / "o.npz", "triangulate", chunk_frames=-2)


@pytest.mark.parametrize("skeleton", ["totalcapture16", None])
def test_zero_dimensional_frame_key(paths, tmp_path, skeleton):
    """A frame key stored as a 0-d array (found by the fuzzer: with a bad skeleton too)."""
    arrays = _read(paths / "plain.npz")
    arrays["frame_ids"] = np.array("not frames")
    if skeleton is None:
        arrays["skeleton"] = np.array([1, 2])
    write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(InputFileError) as full:
        load_bundle(tmp_path / "bad.npz")
    with pytest.raises(InputFileError) as streamed:
        with open_bundle(tmp_path / "bad.npz") as r:
            for _ in r.chunks(3):
                pass
    assert full.value.path == streamed.value.path
    assert full.value.field == streamed.value.field
