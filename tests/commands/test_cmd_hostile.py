"""Issue 17: every command ends in ONE stderr line and exit 2 on bad input, --debug shows
the traceback; option values are typed (numbers in any notation, ints, booleans, ranges,
devices, unknown keys named with the valid ones)."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from imupose.cli import main
from imupose.errors import InputFileError

NO_DEVICE = f"cuda:{torch.cuda.device_count()}"  # one past the last GPU: never present


def _one_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    return err[0]


@pytest.fixture()
def deep_json(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text('{"format": "imupose-rig", "version": 1, "cameras": '
                 + "[" * 100_000 + "]" * 100_000 + "}")
    return p


ESTIMATE_CASES = {
    "num_bins=2.5": (["--method", "psm", "-O", "num_bins=2.5"],
                     "-O num_bins: expected an integer, got 2.5"),
    "device missing": (["--method", "psm", "-O", f"device={NO_DEVICE}"],
                       "-O device: expected a device of this machine: one of ['cpu'"),
    "fuse batch_frames=0": (["--fuse", "--fuse-option", "batch_frames=0"],
                            "--fuse-option batch_frames: expected an integer >= 1, got 0"),
    "batch_frames=0": (["-O", "batch_frames=0"], "-O batch_frames: expected an integer >= 1"),
    "ransac=maybe": (["-O", "ransac=maybe"], "-O ransac: expected true or false, got 'maybe'"),
    "threshold nan": (["-O", "threshold_px=.nan"], "-O threshold_px: expected a finite number"),
    "unknown psm option": (["--method", "psm", "-O", "bogus=1"],
                           "-O bogus: expected an option of method 'psm': one of "
                           "['batch_size', "),
    "psm config object": (["--method", "psm", "-O", "config=5"], "-O config: expected an "
                          "option of method 'psm'"),
    "unknown fuse option": (["--fuse", "--fuse-option", "lamda=0.5"],
                            "--fuse-option lamda: expected an option of fuser 'orn'"),
    "fuse option without --fuse": (["--fuse-option", "lam=0.5"],
                                   "--fuse-option: expected --fuse as well"),
    "lam out of range": (["--fuse", "--fuse-option", "lam=2e0"], "lam"),
    "not KEY=VALUE": (["-O", "noequals"], "-O 'noequals': expected KEY=VALUE"),
}


@pytest.mark.parametrize("case", sorted(ESTIMATE_CASES))
def test_estimate_bad_options_one_line(tmp_path, clean_bundle_path, capsys, case):
    extra, message = ESTIMATE_CASES[case]
    out = tmp_path / "out.npz"
    rc = main(["estimate", str(clean_bundle_path), "-o", str(out), "--no-progress", *extra])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith("imupose estimate: error: ") and message in line, line
    assert not out.exists()  # refused before any work: nothing written


def test_numbers_in_exponent_notation_work(tmp_path, clean_bundle_path, capsys):
    out = tmp_path / "out.npz"
    assert main(["estimate", str(clean_bundle_path), "-o", str(out), "--no-progress",
                 "-O", "ransac=true", "-O", "threshold_px=1.2e1", "-O", "batch_frames=4e0"]) == 0
    assert out.is_file()


def test_deep_limb_lengths_json_is_one_line(tmp_path, clean_bundle_path, capsys):
    deep = tmp_path / "limbs.json"
    deep.write_text('{"skeleton": "totalcapture16", "limb_lengths_mm": '
                    + '{"a":' * 50_000 + "1" + "}" * 50_000 + "}")
    rc = main(["estimate", str(clean_bundle_path), "-o", str(tmp_path / "o.npz"),
               "--method", "psm", "--no-progress", "-O", f"limb_lengths_file={deep}"])
    line = _one_line(capsys)
    assert rc == 2 and "limbs.json: nesting: expected JSON nested at most" in line, line


def test_video_deep_calibration_json_is_one_line(tmp_path, capsys, deep_json):
    rc = main(["video", str(deep_json), str(tmp_path / "cam01.mp4"), "-o", str(tmp_path / "o"),
               "--no-progress"])
    line = _one_line(capsys)
    assert rc == 2 and "deep.json: nesting: expected JSON nested at most 64" in line, line


@pytest.mark.parametrize("extra, message", [
    (["--method", "psm", "-O", "num_bins=2.5"], "-O num_bins: expected an integer, got 2.5"),
    (["--backend", "imupose", "--checkpoint", "x.pt", "--device", NO_DEVICE],
     "--device: expected a device of this machine"),
])
def test_video_bad_options_one_line_before_any_work(tmp_path, capsys, deep_json, extra,
                                                    message):
    # The calibration is hostile too: the options must be refused before it is read.
    rc = main(["video", str(deep_json), "cam01.mp4", "-o", str(tmp_path / "o"), *extra])
    line = _one_line(capsys)
    assert rc == 2 and message in line, line


def test_video_missing_tmp_dir_one_line_before_any_work(tmp_path, capsys, deep_json):
    rc = main(["video", str(deep_json), "cam01.mp4", "-o", str(tmp_path / "o"), "--tmp-dir",
               str(tmp_path / "nowhere")])
    line = _one_line(capsys)
    assert rc == 2 and "nowhere: --tmp-dir: expected an existing folder" in line, line


def test_train_bad_config_one_line(tmp_path, capsys):
    p = tmp_path / "cfg.yaml"
    p.write_text("optim: {lr: .nan}\n")
    assert main(["train", str(p)]) == 2
    assert "cfg.yaml: key 'optim.lr': expected a finite number, got nan" in _one_line(capsys)
    assert main(["train", str(p), "--set", "optim.lr=1e-3", "--set", "threads=-3"]) == 2
    assert "key 'threads': expected an integer >= 1, got -3" in _one_line(capsys)


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_shows_the_traceback(tmp_path, clean_bundle_path, where):
    argv = ["estimate", str(clean_bundle_path), "-o", str(tmp_path / "o.npz"),
            "-O", "num_bins=2.5", "--method", "psm"]
    argv = ["--debug", *argv] if where == "before" else [*argv, "--debug"]
    with pytest.raises(InputFileError, match="num_bins"):
        main(argv)


@pytest.mark.parametrize("exc, message", [
    (RuntimeError("boom\n  second line"), "RuntimeError: boom second line (an internal error: "
                                          "rerun with --debug"),
    (PermissionError(13, "Permission denied", "/nope/x.npz"), "/nope/x.npz: Permission denied"),
    (IsADirectoryError(21, "Is a directory", "/tmp"), "/tmp: Is a directory"),
    (MemoryError(), "out of memory"),
    (RecursionError("maximum recursion depth exceeded"), "nested too deeply"),
])
def test_any_exception_is_one_line_exit_2(monkeypatch, capsys, exc, message):
    import imupose.commands.evaluate as evaluate_cmd

    def explode(args):
        raise exc

    monkeypatch.setattr(evaluate_cmd, "run", explode)
    assert main(["evaluate", "x.npz", "--gt", "y.npz"]) == 2
    line = _one_line(capsys)
    assert line.startswith("imupose evaluate: error: ") and message in line, line


def test_keyboard_interrupt_exits_130(monkeypatch, capsys):
    import imupose.commands.evaluate as evaluate_cmd

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate_cmd, "run", interrupted)
    assert main(["evaluate", "x.npz", "--gt", "y.npz"]) == 130
    assert "interrupted" in _one_line(capsys)


def test_closed_stdout_is_quiet_and_exits_141(tmp_path, clean_bundle_path):
    """``imupose estimate ... | head``: the reader leaving is no error line and no
    traceback; the status is a SIGPIPE'd command's (141), the output still written."""
    p = subprocess.Popen([sys.executable, "-m", "imupose", "estimate", str(clean_bundle_path),
                          "-o", str(tmp_path / "o.npz"), "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141 and err == "", err
    assert (tmp_path / "o.npz").is_file()


def test_real_process_prints_one_line(tmp_path, clean_bundle_path):
    r = subprocess.run([sys.executable, "-m", "imupose", "estimate", str(clean_bundle_path),
                        "-o", str(tmp_path / "o.npz"), "--method", "psm",
                        "-O", "epsilon_mm=1e2", "-O", "num_bins=2.5"],
                       capture_output=True, text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and lines == [
        "imupose estimate: error: -O num_bins: expected an integer, got 2.5"], r.stderr


@pytest.mark.parametrize("argv, message", [
    (["video", "c.json", "v.mp4", "-o", "o", "--min-confidence", "nan"],
     "argument --min-confidence: expected a finite number in [0.0, 1.0], got 'nan'"),
    (["video", "c.json", "v.mp4", "-o", "o", "--max-offset", "-1"],
     "argument --max-offset: expected an integer >= 0, got '-1'"),
    (["video", "c.json", "v.mp4", "-o", "o", "--heatmap-size", "1x1"], "at least 2x2"),
    (["video", "c.json", "v.mp4", "-o", "o", "--chunk-frames", "-5"],
     "argument --chunk-frames: expected an integer >= 0, got '-5'"),
    (["video", "c.json", "v.mp4", "-o", "o", "--chunk-frames", "2.5"],
     "argument --chunk-frames: expected an integer"),
    (["estimate"], "the following arguments are required"),
    (["bogus"], "invalid choice: 'bogus'"),
])
def test_usage_errors_are_one_line(capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    line = _one_line(capsys)
    assert message in line and line.endswith("--help)"), line


def test_video_numbers_in_any_notation_parse():
    from imupose.cli import build_parser

    argv = ["video", "c.json", "v.mp4", "-o", "o", "--min-confidence", "2.5e-1",
            "--max-offset", "1e1"]
    args = build_parser(argv).parse_args(argv)
    assert args.min_confidence == 0.25 and args.max_offset == 10


def test_video_deep_imu_json_fails_before_any_video_is_decoded(tmp_path, capsys):
    imu = tmp_path / "imu.json"
    imu.write_text('{"limb_dirs": ' + "[" * 100_000 + "]" * 100_000 + "}")
    rc = main(["video", str(tmp_path / "missing-calibration.json"), "cam01.mp4", "-o",
               str(tmp_path / "o"), "--imu", str(imu), "--method", "orpsm"])
    line = _one_line(capsys)
    assert rc == 2 and "imu.json: nesting: expected JSON nested at most 64" in line, line
