"""Hostile files (issue 17a): checkpoints never run code, outputs never destroy data,
evaluate/export refuse values that are not measurements.

Every command case runs the real CLI entry point (``imupose.cli.main``) and checks the
exit status, the one stderr line and the state of the files afterwards.
"""

from __future__ import annotations

import ast
import hashlib
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from imupose.cli import main
from imupose.errors import ImuposeError, InputFileError
from imupose.formats.bundle import load_bundle, save_bundle, write_npz
from imupose.formats.calibration.rig_json import save_rig
from imupose.io_safety import (
    TEMP_PREFIX,
    OutputError,
    atomic_output,
    check_output,
    command_inputs,
    stale_temps,
    write_text,
)
from imupose.models.checkpoint import FORMAT, VERSION, read_checkpoint
from imupose.skeleton import TOTALCAPTURE16
from imupose.synthetic.camera_rigs import h36m_cameras
from imupose.synthetic.toy import clean_bundle, toy_poses

ROOT = Path(__file__).resolve().parents[1]
SRC = Path(__import__("imupose").__file__).resolve().parents[1]  # the imupose under test


class Payload:
    """Unpickling this runs ``exec``: it would create the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('pwned')",))


def hostile_checkpoint(path: Path, marker: Path) -> Path:
    torch.save({"format": FORMAT, "version": VERSION, "config": {}, "skeleton": "h36m17",
                "limb_lengths": [], "model": {"w": torch.zeros(1)}, "x": Payload(marker)},
               path)
    return path


def sha(path) -> str:
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()


def run_cli(args, capsys) -> tuple[int, str]:
    code = main([str(a) for a in args])
    err = capsys.readouterr().err.strip()
    return code, err


def error_line(err: str) -> str:
    """The last stderr line (progress bars may precede it)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines, "no error printed"
    assert "Traceback" not in err
    return lines[-1]


@pytest.fixture(scope="module")
def bundle_path(tmp_path_factory) -> Path:
    poses = toy_poses(TOTALCAPTURE16, 6, seed=3)
    path = tmp_path_factory.mktemp("hostile") / "b.npz"
    save_bundle(path, clean_bundle(TOTALCAPTURE16, poses, h36m_cameras("S9"), (32, 32), 2.0))
    return path


@pytest.fixture(scope="module")
def estimate_path(bundle_path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("est") / "est.npz"
    assert main(["estimate", str(bundle_path), "-o", str(out), "--no-progress"]) == 0
    return out


def variant(estimate_path: Path, tmp_path: Path, name: str, **changes) -> Path:
    with np.load(estimate_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    out = tmp_path / name
    np.savez(out, **arrays)
    return out


# --------------------------------------------------------------------------- checkpoints


def test_hostile_checkpoint_is_refused_without_running_its_payload(tmp_path):
    marker = tmp_path / "PWNED"
    path = hostile_checkpoint(tmp_path / "evil.pt", marker)
    with pytest.raises(InputFileError) as e:
        read_checkpoint(path)
    assert not marker.exists()
    msg = str(e.value)
    assert str(path) in msg and "builtins.exec" in msg and "weights_only=True" in msg


TINY = {
    "model": {"arch": "resnet18", "width": 8, "deconv_channels": [16, 16, 16]},
    "data": {"image_size": [64, 64], "heatmap_size": [16, 16], "sigma": 1.0,
             "synthetic": {"clips": ["002_03"], "val_clips": ["006_03"], "step": 20,
                           "val_step": 60, "max_val_frames": 2, "rig": "h36m:S1",
                           "val_rig": "h36m:S9"}},
    "fusion": {"enabled": False},
    "batch_size": 1, "steps": 2, "workers": 0, "val_every": 100, "log_every": 1,
    "checkpoint_every": 2, "seed": 0, "threads": 1,
}


def _train_config(tmp_path: Path) -> Path:
    raw = yaml.safe_load(yaml.safe_dump(TINY))
    raw["run_dir"] = str(tmp_path / "run")
    raw["data"]["synthetic"]["cache_dir"] = str(tmp_path / "cache")
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


@pytest.mark.parametrize("path_kind", ["train --evaluate", "train --resume",
                                       "train model.init_from", "video --checkpoint",
                                       "export-bundle --model"])
def test_hostile_checkpoint_on_every_loading_path(tmp_path, capsys, path_kind):
    """The five command-line paths that load a checkpoint: exit 2, one line naming the
    file and what was expected, payload not run (checked before data or videos)."""
    marker = tmp_path / "PWNED"
    evil = hostile_checkpoint(tmp_path / "evil.pt", marker)
    cfg = _train_config(tmp_path)
    if path_kind == "train --evaluate":
        args = ["train", cfg, "--evaluate", evil, "--quiet"]
    elif path_kind == "train --resume":
        (tmp_path / "run").mkdir()
        named = hostile_checkpoint(tmp_path / "run" / "last.pt", marker)
        evil = named
        args = ["train", cfg, "--resume", "--quiet"]
    elif path_kind == "train model.init_from":
        args = ["train", cfg, "--set", f"model.init_from={evil}", "--quiet"]
    elif path_kind == "video --checkpoint":
        cams = h36m_cameras("S9")
        save_rig(tmp_path / "rig.json", cams)
        args = ["video", tmp_path / "rig.json", *[tmp_path / f"{c.name}.mp4" for c in cams],
                "--backend", "imupose", "--checkpoint", evil, "-o", tmp_path / "vout",
                "--no-progress"]
    else:
        args = ["export-bundle", "--dataset", "h36m", "--source", tmp_path / "none.pkl",
                "--images", tmp_path, "--model", evil, "-o", tmp_path / "bout",
                "--no-progress"]
    code, err = run_cli(args, capsys)
    assert not marker.exists(), "the checkpoint's payload ran"
    line = error_line(err)
    assert code == 2
    assert str(evil) in line and "weights_only=True" in line and "builtins.exec" in line
    assert not (tmp_path / "run" / "config.yaml").exists()  # failed before any work


def test_training_checkpoint_layout_loads_weights_only_and_restores_rng(tmp_path):
    """What a training checkpoint holds (optimizer, scheduler, RNG, config dict) loads
    with plain ``weights_only=True``, and the RNG state round-trips exactly."""
    import random

    from imupose.training.train import rng_state, set_rng_state

    m = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(m.parameters())
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [5], 0.1)
    m(torch.ones(2)).sum().backward()
    opt.step()
    sched.step()
    np.random.seed(7)
    np.random.normal()  # a cached Gaussian in the state
    state = rng_state()
    expect = (random.random(), np.random.normal(), np.random.rand(3), torch.rand(2))
    torch.save({"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "rng": state,
                "config": {"a": [1, 2], "b": {"c": None}}}, tmp_path / "t.pt")
    back = torch.load(tmp_path / "t.pt", weights_only=True)
    set_rng_state(back["rng"])
    got = (random.random(), np.random.normal(), np.random.rand(3), torch.rand(2))
    assert got[0] == expect[0] and got[1] == expect[1]
    np.testing.assert_array_equal(got[2], expect[2])
    torch.testing.assert_close(got[3], expect[3], rtol=0, atol=0)
    opt.load_state_dict(back["optimizer"])
    sched.load_state_dict(back["scheduler"])


def test_old_checkpoint_with_numpy_rng_state_still_reads(tmp_path):
    """Checkpoints written before the plain layout held np.random.get_state() (a uint32
    array): the scoped allow-list rebuilds it; any other numpy dtype is refused."""
    from imupose.training.train import set_rng_state

    old = {"format": FORMAT, "version": 1, "config": {}, "skeleton": "h36m17",
           "limb_lengths": [], "model": {},
           "rng": {"python": __import__("random").getstate(),
                   "numpy": np.random.get_state(), "torch": torch.get_rng_state()}}
    torch.save(old, tmp_path / "old.pt")
    ck = read_checkpoint(tmp_path / "old.pt")
    set_rng_state(ck["rng"])
    torch.save({**old, "x": np.zeros(2)}, tmp_path / "f64.pt")  # float64: not allowed
    with pytest.raises(InputFileError, match="f64.pt.*Float64DType"):
        read_checkpoint(tmp_path / "f64.pt")


def _calls(tree: ast.AST, module: str, name: str):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr == name and isinstance(node.func.value, ast.Name) \
                and node.func.value.id in module:
            yield node


@pytest.mark.parametrize("folder", ["src", "scripts", "benchmarks"])
def test_every_load_in_the_code_is_safe(folder):
    """Static check: every torch.load passes weights_only=True, every np.load
    allow_pickle=False (explicitly), so no file read by imupose can run code."""
    bad = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for call, key, want in [(c, "weights_only", True)
                                for c in _calls(tree, ("torch",), "load")] + \
                               [(c, "allow_pickle", False)
                                for c in _calls(tree, ("np", "numpy"), "load")]:
            kw = {k.arg: k.value for k in call.keywords}
            if not (key in kw and isinstance(kw[key], ast.Constant) and kw[key].value is want):
                bad.append(f"{path.relative_to(ROOT)}:{call.lineno} needs {key}={want}")
    assert not bad, bad


# --------------------------------------------------------------------------- outputs


def test_estimate_refuses_to_overwrite_its_input(bundle_path, tmp_path, capsys):
    b = tmp_path / "b.npz"
    b.write_bytes(bundle_path.read_bytes())
    before = sha(b)
    os.link(b, tmp_path / "hard.npz")
    os.symlink("b.npz", tmp_path / "soft.npz")
    for out in (b, tmp_path / "hard.npz", tmp_path / "soft.npz", tmp_path / "." / "b.npz"):
        code, err = run_cli(["estimate", b, "-o", out, "--no-progress"], capsys)
        line = error_line(err)
        assert code == 2 and "input" in line and str(out) in line
        assert sha(b) == before
    assert os.path.samefile(b, tmp_path / "hard.npz") and (tmp_path / "soft.npz").is_symlink()


def test_export_refuses_to_overwrite_its_input(estimate_path, tmp_path, capsys):
    same = tmp_path / "same.npz"
    same.write_bytes(estimate_path.read_bytes())
    before = sha(same)
    for fmt in ("bvh", "trc", "json", "npz"):
        code, err = run_cli(["export", same, "-o", same, "--format", fmt], capsys)
        assert code == 2 and "input" in error_line(err)
        assert sha(same) == before


def test_evaluate_report_never_replaces_an_input(bundle_path, estimate_path, tmp_path, capsys):
    report = tmp_path / "rep"
    report.mkdir()
    est = report / "tables.json"  # an estimate that happens to live where the report goes
    est.write_bytes(estimate_path.read_bytes())
    before = sha(est)
    code, err = run_cli(["evaluate", est, "--gt", bundle_path, "--report", report], capsys)
    assert code == 2 and "input" in error_line(err)
    assert sha(est) == before


def _special_files(tmp_path: Path) -> dict[str, Path]:
    out = {}
    d = tmp_path / "adir"
    d.mkdir()
    out["directory"] = d
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    out["FIFO"] = fifo
    if os.geteuid() == 0:  # a copy of /dev/full (character device 1, 7)
        dev = tmp_path / "full"
        os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 7))
        out["character device"] = dev
    return out


def test_outputs_that_are_not_regular_files_are_never_replaced(bundle_path, tmp_path, capsys):
    for kind, path in _special_files(tmp_path).items():
        mode = os.lstat(path).st_mode
        code, err = run_cli(["estimate", bundle_path, "-o", path, "--no-progress"], capsys)
        line = error_line(err)
        assert code == 2 and str(path) in line and "regular file" in line, (kind, line)
        assert os.lstat(path).st_mode == mode, kind  # still the same kind of node
    code, err = run_cli(["estimate", bundle_path, "-o", f"{tmp_path / 'adir'}/",
                         "--no-progress"], capsys)
    assert code == 2 and "separator" in error_line(err)


def test_symlink_output_replaces_the_target_and_keeps_the_link(bundle_path, tmp_path, capsys):
    target = tmp_path / "target.npz"
    target.write_bytes(b"old")
    target.chmod(0o640)
    link = tmp_path / "link.npz"
    os.symlink("target.npz", link)
    code, _ = run_cli(["estimate", bundle_path, "-o", link, "--no-progress"], capsys)
    assert code == 0
    assert link.is_symlink() and os.readlink(link) == "target.npz"
    with np.load(target, allow_pickle=False) as z:
        assert "poses_3d" in z.files
    assert stat.S_IMODE(target.stat().st_mode) == 0o640  # the replaced file's mode kept
    os.symlink("nowhere.npz", tmp_path / "dangling.npz")
    code, err = run_cli(["estimate", bundle_path, "-o", tmp_path / "dangling.npz",
                         "--no-progress"], capsys)
    assert code == 2 and "dangling" in error_line(err)
    assert not (tmp_path / "nowhere.npz").exists()


def test_unwritable_outputs_are_one_clear_error(bundle_path, tmp_path, capsys, monkeypatch):
    code, err = run_cli(["estimate", bundle_path, "-o", tmp_path / "no" / "x.npz",
                         "--no-progress"], capsys)
    assert code == 2 and "does not exist" in error_line(err)
    # PermissionError on the temporary file (as a read-only folder gives; also as root)
    import imupose.io_safety as io_safety

    real_open = os.open

    def denied(path, *a, **k):
        if os.fspath(path).startswith(str(tmp_path)) and TEMP_PREFIX in os.fspath(path):
            raise PermissionError(13, "Permission denied", os.fspath(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(io_safety.os, "open", denied)
    code, err = run_cli(["estimate", bundle_path, "-o", tmp_path / "x.npz", "--no-progress"],
                        capsys)
    line = error_line(err)
    assert code == 2 and str(tmp_path / "x.npz") in line and "permission denied" in line
    monkeypatch.undo()
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        code, err = run_cli(["estimate", bundle_path, "-o", ro / "x.npz", "--no-progress"],
                            capsys)
        assert code == 2 and "permission denied" in error_line(err)


def _writers(tmp_path: Path, estimate_path: Path):
    """Every writer imupose has, as (name, callable(path))."""
    from imupose.formats.calibration.totalcapture import write_totalcapture_cal
    from imupose.formats.estimate_file import load_estimate, save_estimate
    from imupose.formats.poses import export_poses
    from imupose.models.checkpoint import save_checkpoint
    from imupose.models.config import ModelConfig
    from imupose.models.orn import SN
    from imupose.psm.api import save_limb_lengths
    from imupose.report import write_tables
    from imupose.tables import Table

    est = load_estimate(estimate_path)
    poses, sk = est.poses_3d, est.skeleton
    cams = h36m_cameras("S9")
    net = SN(sk, "resnet18", 8, (8, 8, 8))

    def tables(p):
        write_tables(p.parent, [Table("t", ("a",))])  # tables.json (then tables.csv)

    out = [("write_npz", lambda p: write_npz(p, {"a": np.zeros(2)})),
           ("save_estimate", lambda p: save_estimate(p, est)),
           ("save_rig", lambda p: save_rig(p, cams)),
           ("write_totalcapture_cal", lambda p: write_totalcapture_cal(p, cams)),
           ("save_limb_lengths", lambda p: save_limb_lengths(p, sk, np.full(sk.num_joints - 1,
                                                                             300.0))),
           ("save_checkpoint", lambda p: save_checkpoint(p, net, ModelConfig(
               "resnet18", 8, (8, 8, 8), sk.name), [300.0] * 8)),
           ("write_tables", tables)]
    out += [(f"export {fmt}", (lambda f: lambda p: export_poses(p, poses, sk, f))(fmt))
            for fmt in ("bvh", "trc", "json", "npz")]
    return out


def test_every_writer_is_atomic_and_refuses_inputs_and_special_files(tmp_path, estimate_path):
    for name, write in _writers(tmp_path, estimate_path):
        d = tmp_path / name.replace(" ", "_")
        d.mkdir()
        inp = d / ("tables.json" if name == "write_tables" else "input.bin")
        inp.write_bytes(b"precious")
        with command_inputs(inp), pytest.raises(OutputError, match="input"):
            write(inp)
        assert inp.read_bytes() == b"precious", name
        fifo = d / ("tables.json" if name == "write_tables" else "fifo")
        inp.unlink()
        os.mkfifo(fifo)
        with pytest.raises(OutputError, match="FIFO"):
            write(fifo)
        assert stat.S_ISFIFO(os.lstat(fifo).st_mode), name
        fifo.unlink()
        write(d / ("tables.json" if name == "write_tables" else "ok.out"))
        assert not [f for f in os.listdir(d) if f.startswith(TEMP_PREFIX)], name


_KILL_SCRIPT = """
import os, signal, sys, time
# A shell's background job starts with SIGINT ignored; a user's Ctrl-C is Python's default.
signal.signal(signal.SIGINT, signal.default_int_handler)
from imupose.io_safety import atomic_output
with atomic_output(sys.argv[1], "wb") as f:
    f.write(b"new" * 100000)
    f.flush()
    os.kill(os.getpid(), getattr(signal, sys.argv[2]))
    time.sleep(5)
print("completed")
"""


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT", "SIGKILL"])
def test_signal_during_a_write_keeps_the_old_file(tmp_path, sig):
    """SIGTERM/SIGINT mid-write: the temp file is removed and the old file is intact;
    SIGKILL (cannot be caught) leaves a temp file that the next write removes."""
    target = tmp_path / "out.npz"
    target.write_bytes(b"old")
    env = dict(os.environ, PYTHONPATH=str(SRC))
    r = subprocess.run([sys.executable, "-c", _KILL_SCRIPT, str(target), sig], env=env,
                       capture_output=True, text=True, timeout=60)
    assert "completed" not in r.stdout
    assert r.returncode in ({"SIGTERM": (-15,), "SIGINT": (1, -2, 130),
                             "SIGKILL": (-9,)}[sig]), r.stderr
    assert target.read_bytes() == b"old"
    left = [f for f in os.listdir(tmp_path) if f.startswith(TEMP_PREFIX)]
    if sig == "SIGKILL":
        assert len(left) == 1 and stale_temps(tmp_path)
        write_text(tmp_path / "other.txt", "x")  # any write in the folder cleans up
        left = [f for f in os.listdir(tmp_path) if f.startswith(TEMP_PREFIX)]
    assert left == []


def test_temp_files_of_live_processes_are_left_alone(tmp_path):
    from imupose.io_safety import _HOST

    live = tmp_path / f"{TEMP_PREFIX}{_HOST}.{os.getppid()}.abcd1234.out.npz"
    live.write_bytes(b"being written")
    other_host = tmp_path / f"{TEMP_PREFIX}00000000.999999.abcd1234.out.npz"
    other_host.write_bytes(b"on another machine")
    write_text(tmp_path / "x.txt", "x")
    assert live.exists() and other_host.exists()


def test_a_programs_own_sigterm_handler_is_kept(tmp_path):
    """Training handles SIGTERM itself (checkpoint, then stop): a write during it must
    not replace that handler, and the default is restored after a write."""
    seen = []
    previous = signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
    try:
        with atomic_output(tmp_path / "a.txt", "w") as f:
            f.write("x")
            os.kill(os.getpid(), signal.SIGTERM)
        assert seen == [signal.SIGTERM] and (tmp_path / "a.txt").read_text() == "x"
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert signal.getsignal(signal.SIGTERM) == previous


def test_an_exception_while_writing_leaves_the_old_file(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(target, "w") as f:
        f.write("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["t.txt"]


def test_check_output_names_the_path(tmp_path):
    with pytest.raises(OutputError) as e:
        check_output(tmp_path)
    assert isinstance(e.value, ImuposeError) and str(tmp_path) in str(e.value)


# --------------------------------------------------------------------------- evaluate


def test_evaluate_refuses_repeated_frame_ids(bundle_path, estimate_path, tmp_path, capsys):
    dup = variant(estimate_path, tmp_path, "dup.npz", frame_ids=np.zeros(6, np.int64))
    code, err = run_cli(["evaluate", dup, "--gt", bundle_path], capsys)
    line = error_line(err)
    assert code == 2 and str(dup) in line and "frame_ids" in line and "unique" in line


def test_evaluate_refuses_repeated_ground_truth_frame_ids(estimate_path, bundle_path):
    from imupose.evaluation import evaluate
    from imupose.formats.estimate_file import load_estimate

    gt = load_bundle(bundle_path)
    gt.frame_ids = np.array([0, 1, 2, 2, 4, 5])
    est = load_estimate(estimate_path)
    est.frame_ids = np.arange(6)
    with pytest.raises(InputFileError, match="gt.npz.*frame_ids.*unique"):
        evaluate([est], gt, gt_path="gt.npz")


@pytest.mark.parametrize("value", [np.inf, -np.inf, 1e300])
def test_evaluate_and_export_refuse_coordinates_that_are_not_measurements(
        bundle_path, estimate_path, tmp_path, capsys, value):
    with np.load(estimate_path, allow_pickle=False) as z:
        poses = z["poses_3d"].copy()
    poses[2, 5, 1] = value
    bad = variant(estimate_path, tmp_path, "bad.npz", poses_3d=poses)
    code, err = run_cli(["evaluate", bad, "--gt", bundle_path], capsys)
    line = error_line(err)
    assert code == 2 and "poses_3d" in line and "(2, 5, 1)" in line
    for fmt in ("bvh", "trc", "json"):
        out = tmp_path / f"bad.{fmt}"
        code, err = run_cli(["export", bad, "-o", out], capsys)
        assert code == 2 and "poses_3d" in error_line(err)
        assert not out.exists()


def test_nan_joints_stay_missing_and_are_said_so(bundle_path, estimate_path, tmp_path, capsys):
    """NaN is the missing marker: evaluate leaves it out with a note; every export
    format writes a file with only finite numbers (BVH interpolates over time)."""
    with np.load(estimate_path, allow_pickle=False) as z:
        poses = z["poses_3d"].copy()
    poses[1, 4] = np.nan
    nan = variant(estimate_path, tmp_path, "nan.npz", poses_3d=poses)
    assert main(["evaluate", str(nan), "--gt", str(bundle_path)]) == 0
    out = capsys.readouterr().out
    assert "1 joint predictions missing (NaN), left out" in out and "inf" not in out
    assert main(["export", str(nan), "-o", str(tmp_path / "nan.bvh")]) == 0
    text = (tmp_path / "nan.bvh").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()


@pytest.mark.parametrize("fps", ["inf", "nan", "0", "-5", "1e400"])
@pytest.mark.parametrize("fmt", ["bvh", "trc", "json", "npz"])
def test_export_refuses_a_frame_rate_that_is_not_finite_and_positive(
        estimate_path, tmp_path, capsys, fps, fmt):
    out = tmp_path / f"o.{fmt}"
    code, err = run_cli(["export", estimate_path, "-o", out, "--fps", fps], capsys)
    assert code == 2 and "--fps" in error_line(err) and "finite frame rate" in error_line(err)
    assert not out.exists()


@pytest.mark.parametrize("fps", [np.inf, np.nan, 0.0, -1.0])
def test_export_refuses_the_estimates_own_bad_frame_rate(estimate_path, tmp_path, capsys, fps):
    bad = variant(estimate_path, tmp_path, "fps.npz", fps=np.array(fps))
    out = tmp_path / "o.trc"
    code, err = run_cli(["export", bad, "-o", out], capsys)
    assert code == 2 and "'fps'" in error_line(err) and str(bad) in error_line(err)
    assert not out.exists()
