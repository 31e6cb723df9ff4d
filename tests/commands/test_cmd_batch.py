"""``imupose batch``: sessions on a local Dask cluster, a failing session among good ones,
reruns that skip finished sessions and redo only the unfinished ones after a kill, and
manifests (YAML, CSV) checked before any work."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest

from imupose.cli import main
from imupose.formats.bundle import load_bundle, save_bundle
from imupose.pipelines.batch import (
    DONE,
    FAILED,
    Session,
    output_is_complete,
    run_session,
)
from imupose.pipelines.estimate import estimate
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.toy import clean_bundle, toy_poses


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    """A folder of 3 tiny bundles (2 frames, 16x16 heatmaps) and one broken file."""
    folder = tmp_path_factory.mktemp("sessions")
    for i in range(3):
        b = clean_bundle(TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, 2, seed=20 + i),
                         h36m_cameras("S9"), (16, 16), 1.0)
        save_bundle(folder / f"s{i}.npz", b)
    (folder / "broken.npz").write_bytes(b"PK\x03\x04 not a zip archive")
    return folder


def _counts(stdout: str) -> tuple[int, int, int]:
    m = re.search(r"(\d+) done, (\d+) skipped \(output complete\), (\d+) failed", stdout)
    assert m, stdout
    return tuple(int(g) for g in m.groups())


def test_run_session_returns_failures_and_writes_what_estimate_gives(bundles, tmp_path):
    out = tmp_path / "s0.npz"
    good = run_session(Session("s0", str(bundles / "s0.npz"), str(out)))
    assert good.status == DONE and good.frames == 2 and output_is_complete(out)
    want = estimate(load_bundle(bundles / "s0.npz"), "triangulate", reliability=True)
    with np.load(out) as f:
        np.testing.assert_array_equal(f["poses_3d"], want["poses_3d"])
    bad = run_session(Session("broken", str(bundles / "broken.npz"), str(tmp_path / "b.npz")))
    assert bad.status == FAILED and "broken.npz" in bad.error and "\n" not in bad.error
    assert not (tmp_path / "b.npz").exists()


def test_output_is_complete_refuses_truncated_and_foreign_files(bundles, tmp_path):
    out = tmp_path / "s0.npz"
    run_session(Session("s0", str(bundles / "s0.npz"), str(out)))
    data = out.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    np.savez(tmp_path / "other.npz", poses_3d=np.zeros((2, 16, 3)))  # no method, skeleton
    np.savez(tmp_path / "flat.npz", poses_3d=np.zeros(3), method="x", skeleton="y")
    assert output_is_complete(out)
    for name in ("cut.npz", "other.npz", "flat.npz", "absent.npz"):
        assert not output_is_complete(tmp_path / name), name


def test_batch_folder_fail_rerun_and_kill_rerun(bundles, tmp_path, capsys):
    """On 2 local worker processes: the broken session fails with one line while the
    others finish; a rerun skips all finished ones; after a simulated kill (one output
    missing, one truncated) a rerun redoes exactly those two."""
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    args = ["batch", str(bundles), "--out", str(out), "--workers", "2", "--no-progress"]
    assert main(args) == 1  # a session failed
    stdout = capsys.readouterr().out
    assert _counts(stdout) == (3, 0, 1)
    failures = [ln for ln in stdout.splitlines() if ln.startswith("broken: failed: ")]
    assert len(failures) == 1 and "broken.npz" in failures[0]
    assert re.search(r"^s1 +done +\d+\.\d\d$", stdout, flags=re.M)
    assert "sessions/min" in stdout
    assert sorted(p.name for p in out.iterdir()) == ["s0.npz", "s1.npz", "s2.npz"]
    want = estimate(load_bundle(bundles / "s2.npz"), "triangulate", reliability=True)
    with np.load(out / "s2.npz") as f:
        np.testing.assert_array_equal(f["poses_3d"], want["poses_3d"])

    shutil.move(bundles / "broken.npz", tmp_path / "broken.npz")  # fixed: no bad session
    try:
        assert main(args) == 0
        assert _counts(capsys.readouterr().out) == (0, 3, 0)

        (out / "s0.npz").unlink()  # killed before s0 was written
        data = (out / "s1.npz").read_bytes()  # ... and a half-written file where s1 goes
        (out / "s1.npz").write_bytes(data[:100])
        before = (out / "s2.npz").stat().st_mtime_ns
        assert main(args[:-2] + ["1", "--no-progress"]) == 0  # one worker this time
        stdout = capsys.readouterr().out
        assert _counts(stdout) == (2, 1, 0)
        assert re.search(r"^s2 +skipped +-$", stdout, flags=re.M)
        assert (out / "s2.npz").stat().st_mtime_ns == before
        assert output_is_complete(out / "s0.npz") and output_is_complete(out / "s1.npz")
    finally:
        shutil.move(tmp_path / "broken.npz", bundles / "broken.npz")


def test_manifest_yaml_and_csv_rows_set_method_and_options(bundles, tmp_path, capsys):
    pytest.importorskip("distributed")
    manifest = tmp_path / "sessions.yaml"
    manifest.write_text(
        "sessions:\n"
        f"  - {{bundle: {bundles / 's0.npz'}, output: o/a.npz, name: a}}\n"
        f"  - {{bundle: {bundles / 's1.npz'}, name: b, method: triangulate,\n"
        "      options: {ransac: true, threshold_px: 15}}\n"
        f"  - {{bundle: {bundles / 'broken.npz'}, name: c}}\n")
    out = tmp_path / "out"
    rc = main(["batch", str(manifest), "--out", str(out), "--workers", "1", "--no-progress"])
    stdout = capsys.readouterr().out
    assert rc == 1 and _counts(stdout) == (2, 0, 1)
    assert output_is_complete(tmp_path / "o" / "a.npz")  # relative to the manifest
    assert output_is_complete(out / "b.npz") and not (out / "c.npz").exists()
    want = estimate(load_bundle(bundles / "s1.npz"), "triangulate", reliability=True,
                    ransac=True, threshold_px=15.0)
    with np.load(out / "b.npz") as f:
        np.testing.assert_array_equal(f["poses_3d"], want["poses_3d"])

    csv = tmp_path / "sessions.csv"
    csv.write_text("name,bundle,output,method,options\n"
                   f"a,{bundles / 's0.npz'},o/a.npz,triangulate,\n"
                   f"d,{bundles / 's2.npz'},,triangulate,min_confidence=0.1\n")
    rc = main(["batch", str(csv), "--out", str(out), "--workers", "1", "--no-progress"])
    assert rc == 0 and _counts(capsys.readouterr().out) == (1, 1, 0)
    assert output_is_complete(out / "d.npz")


@pytest.mark.parametrize("text, field", [
    ("sessions:\n  - {output: x.npz}\n", "session 1: bundle"),
    ("- {bundle: a.npz, colour: red}\n", "session 1: colour"),
    ("- {bundle: a.npz}\n- {bundle: b.npz, options: {num_bins: 2.5}}\n", "session 2"),
    ("- {bundle: a.npz, method: nope}\n", "session 1"),
    ("- {bundle: a.npz, fuse: maybe}\n", "session 1: fuse"),
    ("- {bundle: a.npz}\n- {bundle: b/a.npz}\n", "name"),
    ("just text\n", "sessions"),
    ("- [unclosed\n", "contents"),
])
def test_bad_manifest_is_one_error_before_any_work(tmp_path, capsys, text, field):
    manifest = tmp_path / "m.yaml"
    manifest.write_text(text)
    rc = main(["batch", str(manifest), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(manifest) in err[0] and field in err[0], err[0]
    assert not (tmp_path / "out").exists()


def test_bad_sources_are_one_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "m.csv").write_text("path,output\nx.npz,y.npz\n")
    for source, what in [(tmp_path / "empty", "bundle .npz"), (tmp_path / "m.csv", "header"),
                         (tmp_path / "none", "no such folder")]:
        assert main(["batch", str(source), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and what in err[0], err


def test_without_dask_the_error_names_the_extra(bundles, tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if not installed
    out = tmp_path / "out"
    assert main(["batch", str(bundles), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "imupose[batch]" in err[0], err


def test_smooth_from_the_command_line_and_per_manifest_row(tmp_path, capsys):
    """``--smooth`` / ``--smooth-option`` reach every session, a manifest row's ``smooth``
    and ``smooth_options`` override them, and the output equals ``imupose estimate``'s."""
    pytest.importorskip("distributed")
    from imupose.pipelines.session import estimate_file
    from imupose.temporal import TemporalConfig

    folder = tmp_path / "in"
    folder.mkdir()
    b = clean_bundle(TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, 12, seed=5),
                     h36m_cameras("S9"), (16, 16), 1.0)
    save_bundle(folder / "s.npz", b)
    out = tmp_path / "out"
    rc = main(["batch", str(folder), "--out", str(out), "--workers", "1", "--no-progress",
               "--smooth", "--smooth-option", "window=5"])
    assert rc == 0 and _counts(capsys.readouterr().out) == (1, 0, 0)
    estimate_file(folder / "s.npz", tmp_path / "want.npz", "triangulate",
                  smooth=TemporalConfig(window=5))
    with np.load(out / "s.npz") as f, np.load(tmp_path / "want.npz") as w:
        assert "poses_3d_raw" in f.files and "smooth_status" in f.files
        np.testing.assert_array_equal(f["poses_3d"], w["poses_3d"])

    manifest = tmp_path / "m.yaml"
    manifest.write_text(f"- {{bundle: {folder / 's.npz'}, name: plain, smooth: false}}\n"
                        f"- {{bundle: {folder / 's.npz'}, name: w3, smooth: true,\n"
                        "   smooth_options: {window: 3}}\n")
    rc = main(["batch", str(manifest), "--out", str(out), "--workers", "1", "--no-progress",
               "--smooth"])
    assert rc == 0 and _counts(capsys.readouterr().out) == (2, 0, 0)
    estimate_file(folder / "s.npz", tmp_path / "w3.npz", "triangulate",
                  smooth=TemporalConfig(window=3))
    with np.load(out / "plain.npz") as f:
        assert "poses_3d_raw" not in f.files
    with np.load(out / "w3.npz") as f, np.load(tmp_path / "w3.npz") as w:
        np.testing.assert_array_equal(f["poses_3d"], w["poses_3d"])

    manifest.write_text(f"- {{bundle: {folder / 's.npz'}, smooth: true,\n"
                        "   smooth_options: {window: 4}}\n")
    rc = main(["batch", str(manifest), "--out", str(tmp_path / "o2"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "session 1" in err[0] and "window" in err[0], err
    assert main(["batch", str(folder), "--out", str(tmp_path / "o3"), "--no-progress",
                 "--smooth-option", "window=5"]) == 2
    assert "--smooth as well" in capsys.readouterr().err
