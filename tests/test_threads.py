"""imupose.threads: one thread count for torch and numba, the --threads option, and the
torch fallback where numba does not import (reported, not a crash)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from imupose import threads
from imupose.cli import command_name, main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def restore_threads():
    saved = {k: os.environ.get(k) for k in threads._ENV}
    before = torch.get_num_threads()
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    torch.set_num_threads(before)


def test_default_is_the_affinity_capped_unless_omp_is_set(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads, "load_average", lambda: 0.0)  # an idle machine
    monkeypatch.setattr(threads, "available_cpus", lambda: 64)
    assert threads.default_threads() == threads.MAX_DEFAULT_THREADS
    monkeypatch.setattr(threads, "available_cpus", lambda: 3)
    assert threads.default_threads() == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "5")
    assert threads.default_threads() == 5
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")  # not a count: ignored
    assert threads.default_threads() == 3


def test_default_leaves_the_cpus_other_work_keeps_busy(monkeypatch):
    """On cores that other processes load, every extra torch thread makes each op wait
    for a scheduler slice: the default takes only the idle ones, at least one."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(threads, "available_cpus", lambda: 2)
    for load, want in ((0.0, 2), (0.4, 2), (0.6, 1), (1.0, 1), (6.5, 1)):
        monkeypatch.setattr(threads, "load_average", lambda load=load: load)
        assert threads.default_threads() == want, load
    monkeypatch.setattr(threads, "load_average", lambda: None)  # unknown: all of them
    assert threads.default_threads() == 2
    # pinned to 4 of 16 CPUs at load 8: half of the load falls on ours -> 2 idle
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 16)
    monkeypatch.setattr(threads, "available_cpus", lambda: 4)
    monkeypatch.setattr(threads, "load_average", lambda: 8.0)
    assert threads.default_threads() == 2
    assert threads.idle_cpus(4, float("nan")) == 4
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the user's count wins over the load
    assert threads.default_threads() == 3


def test_summary_says_what_the_default_saw(restore_threads, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(threads, "available_cpus", lambda: 2)
    monkeypatch.setattr(threads, "load_average", lambda: 5.0)
    assert threads.configure() == 1
    assert "1 threads (torch 1; default for 2 CPUs, load 5.0)" in threads.summary()
    threads.configure(2)
    assert "default for" not in threads.summary()


def test_available_cpus_is_the_affinity_mask():
    if hasattr(os, "sched_getaffinity"):
        assert threads.available_cpus() == len(os.sched_getaffinity(0))
    assert threads.available_cpus() >= 1


def test_configure_sets_torch_numba_and_the_environment(restore_threads):
    numba = pytest.importorskip("numba")
    assert threads.configure(1) == 1
    assert torch.get_num_threads() == 1
    assert numba.get_num_threads() == 1
    assert os.environ["OMP_NUM_THREADS"] == os.environ["MKL_NUM_THREADS"] == "1"
    # numba loaded: the variable keeps its pool's size (numba re-reads it when compiling)
    assert os.environ["NUMBA_NUM_THREADS"] == str(numba.config.NUMBA_NUM_THREADS)
    with pytest.raises(ValueError, match="threads"):
        threads.configure(0)


def test_a_new_count_after_numba_started_its_threads_still_compiles():
    """A second configure with another count (the load changed between two commands of
    one process) must not break numba's next compilation: it refuses a
    NUMBA_NUM_THREADS other than its launched pool's. Fresh interpreter: the pool."""
    pytest.importorskip("numba")
    code = """if True:
        from imupose import threads
        threads.configure(1)
        import numpy as np
        from numba import njit, prange

        @njit(parallel=True)
        def total(x):
            s = 0.0
            for i in prange(len(x)):
                s += x[i]
            return s

        total(np.ones(8))  # launches the pool
        threads.configure(2)

        @njit
        def inc(x):
            return x + 1

        print(inc(1), threads.configure(1))
    """
    env = {k: v for k, v in os.environ.items() if k not in threads._ENV}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-600:]
    assert r.stdout.split() == ["2", "1"]


def test_cli_threads_option_before_or_after_the_command(restore_threads, tmp_path, capsys):
    assert command_name(["--threads", "2", "imu", "inspect"]) == "imu"
    assert command_name(["--debug", "estimate", "--threads", "3"]) == "estimate"
    missing = str(tmp_path / "none.json")
    assert main(["--threads", "1", "imu", "inspect", missing]) == 2
    assert torch.get_num_threads() == 1 and os.environ["OMP_NUM_THREADS"] == "1"
    assert main(["imu", "--threads", "2", "inspect", missing]) == 2
    assert os.environ["OMP_NUM_THREADS"] == "2"
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:  # a usage error: argparse's exit
        main(["estimate", "--threads", "0", "b.npz", "-o", "o.npz"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--threads" in err[0] and "positive integer" in err[0]


def test_kernel_status_reports_the_torch_fallback(monkeypatch):
    pytest.importorskip("numba")
    assert threads.kernel_status().startswith("numba ")
    monkeypatch.setitem(sys.modules, "numba", None)  # as if numba were not installed
    status = threads.kernel_status()
    assert status.startswith("torch fallback (numba not importable")


def test_estimate_with_fusion_runs_without_numba(tmp_path):
    """A process where numba cannot be imported fuses with the torch path, gives the same
    poses as with numba, and its summary says which kernel ran."""
    from imupose.formats.bundle import save_bundle
    from imupose.skeleton import TOTALCAPTURE16
    from imupose.synthetic.camera_rigs import h36m_cameras
    from imupose.synthetic.toy import clean_bundle, toy_poses

    bundle = clean_bundle(TOTALCAPTURE16, toy_poses(TOTALCAPTURE16, 2, seed=3),
                          h36m_cameras("S9"), (16, 16), 1.0)
    path = tmp_path / "b.npz"
    save_bundle(path, bundle)
    code = ("import sys\nif sys.argv[1] == 'off': sys.modules['numba'] = None\n"
            "from imupose.cli import main; sys.exit(main(sys.argv[2:]))")
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    poses = {}
    for mode in ("off", "on"):
        if mode == "on" and not _has_numba():
            continue
        out = tmp_path / f"{mode}.npz"
        r = subprocess.run([sys.executable, "-c", code, mode, "--threads", "1", "estimate",
                            str(path), "--fuse", "--fuse-option", "num_depths=16", "-o",
                            str(out), "--no-progress"], env=env, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        want = "torch fallback (numba not importable" if mode == "off" else "numba "
        assert f"compiled kernels: {want}" in r.stdout
        assert "1 threads" in r.stdout and "fusion " in r.stdout
        import numpy as np

        with np.load(out) as f:
            poses[mode] = f["poses_3d"]
    if len(poses) == 2:
        import numpy as np

        # float32 rounding apart (the kernel reads in float64): 1e-4 mm seen
        np.testing.assert_allclose(poses["on"], poses["off"], atol=1e-2, equal_nan=True)


def _has_numba() -> bool:
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def test_load_average_is_a_non_negative_count_or_unknown():
    load = threads.load_average()
    assert load is None or load >= 0.0
