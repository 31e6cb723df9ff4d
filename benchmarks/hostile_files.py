"""Hostile files through the command line: checkpoints that run code, outputs that would
destroy data, values that are not measurements (issue 17a's before/after table).

Each case runs ``python -m imupose ...`` in a subprocess against the source tree
``--src`` (default: this one; pass another checkout's ``src`` to compare) in a fresh
folder, and prints one Markdown row: the case, the exit status, the last line the
command printed (``TRACEBACK`` when it printed one) and the state of the files after
it (was the checkpoint's payload run, is the input intact, what is at the output path,
which temporary files are left). Cases: a checkpoint whose unpickling creates a marker
file on the five paths that load one; ``-o`` equal to the input (also via a hard link
and a symlink), a copy of ``/dev/full`` (root only), a FIFO, a folder, a symlink, a
dangling symlink, ``/sys`` (permission denied even for root), a missing folder;
``export -o`` its own input; SIGTERM/SIGKILL during a write and the next run; ``evaluate``
with repeated frame ids or an infinite joint; ``export`` of poses x 1e300, of an infinite
joint, ``--fps inf/nan/0/-5`` and an estimate whose own ``fps`` is inf.

    python benchmarks/hostile_files.py [--src PATH/src] [--only ckpt,out,edge]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

FIXTURES = """
from imupose.formats import save_bundle
from imupose.synthetic import clean_bundle, toy_poses
from imupose.formats.calibration import save_rig
from imupose.synthetic import h36m_cameras
from imupose.skeleton import TOTALCAPTURE16
cams = h36m_cameras("S9")
poses = toy_poses(TOTALCAPTURE16, 8, seed=11)
save_bundle("b.npz", clean_bundle(TOTALCAPTURE16, poses, cams, (64, 64), 2.0))
save_rig("calib.json", cams)
print(",".join(c.name for c in cams))
"""

HOSTILE_CHECKPOINT = """
import sys, torch
class Payload:
    def __reduce__(self):
        return (exec, (f"open({sys.argv[2]!r}, 'w').write('pwned')",))
torch.save({"format": "imupose-pose-net", "version": 1, "x": Payload()}, sys.argv[1])
"""

TRAIN_CONFIG = """
model: {arch: resnet18, width: 8, deconv_channels: [16, 16, 16]}
data:
  image_size: [64, 64]
  heatmap_size: [16, 16]
  sigma: 1.0
  synthetic: {clips: ["002_03"], val_clips: ["006_03"], step: 20, val_step: 60,
              max_val_frames: 2, rig: "h36m:S1", val_rig: "h36m:S9", cache_dir: cache}
fusion: {enabled: false}
batch_size: 1
steps: 2
workers: 0
checkpoint_every: 2
seed: 0
threads: 1
run_dir: run
"""

# A write that is interrupted: the writer signals itself while the data are written.
KILLED_WRITE = """
import os, signal, sys
import numpy as np
real = np.savez
def interrupted(f, **arrays):
    f.write(b"x" * 1000000)
    os.kill(os.getpid(), getattr(signal, sys.argv[1]))
np.savez = interrupted
from imupose.cli import main
sys.exit(main(["estimate", "b.npz", "-o", "kill.npz", "--no-progress"]))
"""

KILLED_EXPORT = """
import os, pathlib, signal, sys
import numpy as np
import imupose.formats as ex
from imupose.formats import load_estimate
def die(*a, **k):
    os.kill(os.getpid(), signal.SIGTERM)
real_write_text, real_savez = pathlib.Path.write_text, np.savez
pathlib.Path.write_text = lambda self, *a, **k: (real_write_text(self, *a, **k), die())[0]
np.savez = lambda *a, **k: (real_savez(*a, **k), die())[0]
os.fsync = die
est = load_estimate("est.npz")
ex.export_poses(sys.argv[1], est.poses_3d, est.skeleton, sys.argv[2])
"""


class Runner:
    def __init__(self, src: str, work: Path) -> None:
        self.work = work
        self.env = dict(os.environ, PYTHONPATH=src)
        self.marker = work / "PWNED"

    def python(self, code: str, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", code, *args], cwd=self.work,
                              env=self.env, capture_output=True, text=True, timeout=600)

    def imupose(self, *args) -> tuple[int, str]:
        r = subprocess.run([sys.executable, "-m", "imupose", *map(str, args)], cwd=self.work,
                           env=self.env, capture_output=True, text=True, timeout=600)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "%|" not in ln]
        last = lines[-1] if lines else (r.stdout.strip().splitlines() or [""])[-1]
        return r.returncode, ("TRACEBACK " if "Traceback" in r.stderr else "") + last.strip()

    def path(self, name: str) -> Path:
        return self.work / name

    def payload(self) -> str:
        if self.marker.exists():
            self.marker.unlink()
            return "PAYLOAD RAN (marker file created)"
        return "payload not run"

    def temps(self) -> list[str]:
        return sorted(f for f in os.listdir(self.work) if f.startswith(".") and "tmp" in f)


def sha(path: Path) -> str:
    try:
        return hashlib.sha1(path.read_bytes()).hexdigest()
    except OSError as e:
        return type(e).__name__


def kind(path: Path) -> str:
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return "absent"
    for test, name in ((stat.S_ISLNK, None), (stat.S_ISCHR, "char device"),
                       (stat.S_ISFIFO, "fifo"), (stat.S_ISDIR, "dir")):
        if test(mode):
            return f"symlink->{os.readlink(path)}" if name is None else name
    return f"file {path.stat().st_size} B"


def row(case: str, result: tuple[int, str], state: str) -> None:
    code, message = result
    cells = [case, str(code), message[:150], state]
    print("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |", flush=True)


def checkpoint_cases(r: Runner, cameras: list[str]) -> None:
    evil = r.path("mal.pt")
    r.python(HOSTILE_CHECKPOINT, str(evil), str(r.marker))
    row("ckpt: train --evaluate mal.pt",
        r.imupose("train", "tiny.yaml", "--evaluate", evil.name, "--quiet"), r.payload())
    r.path("run").mkdir()
    shutil.copy(evil, r.path("run") / "last.pt")
    row("ckpt: train --resume (run/last.pt replaced)",
        r.imupose("train", "tiny.yaml", "--resume", "--quiet"), r.payload())
    shutil.rmtree(r.path("run"))
    row("ckpt: train --set model.init_from=mal.pt",
        r.imupose("train", "tiny.yaml", "--set", "model.init_from=mal.pt", "--quiet"),
        r.payload())
    shutil.rmtree(r.path("run"), ignore_errors=True)
    row("ckpt: video --backend imupose --checkpoint mal.pt",
        r.imupose("video", "calib.json", *[f"{n}.mp4" for n in cameras], "--backend",
                  "imupose", "--checkpoint", "mal.pt", "-o", "vout", "--no-progress"),
        r.payload())
    row("ckpt: export-bundle --model mal.pt",
        r.imupose("export-bundle", "--dataset", "h36m", "--source", "nope.pkl", "--images",
                  "imgs", "--model", "mal.pt", "-o", "bout", "--no-progress"), r.payload())


def output_cases(r: Runner) -> None:
    bundle = r.path("b.npz")
    original = sha(bundle)

    def estimate(out):
        return r.imupose("estimate", "b.npz", "-o", out, "--no-progress")

    shutil.copy(bundle, r.path("b2.npz"))
    res = r.imupose("estimate", "b2.npz", "-o", "b2.npz", "--no-progress")
    row("out: estimate b.npz -o b.npz", res,
        "input intact" if sha(r.path("b2.npz")) == original else "input DESTROYED")
    shutil.copy(bundle, r.path("hard.npz"))
    os.link(r.path("hard.npz"), r.path("hardlink.npz"))
    res = r.imupose("estimate", "hard.npz", "-o", "hardlink.npz", "--no-progress")
    intact = sha(r.path("hard.npz")) == original and os.path.samefile(
        r.path("hard.npz"), r.path("hardlink.npz"))
    row("out: estimate b.npz -o hard link to b.npz", res,
        "input intact" if intact else "hard link broken / input changed")
    if os.geteuid() == 0:
        os.mknod(r.path("full"), 0o666 | stat.S_IFCHR, os.makedev(1, 7))
        row("out: estimate -o ./full (mknod c 1 7, as /dev/full)", estimate("full"),
            kind(r.path("full")))
    os.mkfifo(r.path("fifo"))
    row("out: estimate -o FIFO", estimate("fifo"), kind(r.path("fifo")))
    r.path("adir").mkdir()
    row("out: estimate -o existing folder", estimate("adir"), kind(r.path("adir")))
    row("out: estimate -o adir/ (trailing slash)", estimate("adir/"), kind(r.path("adir")))
    r.path("target.npz").write_bytes(b"old")
    os.symlink("target.npz", r.path("link.npz"))
    row("out: estimate -o link.npz (symlink -> target.npz)", estimate("link.npz"),
        f"link.npz: {kind(r.path('link.npz'))}; target.npz: {kind(r.path('target.npz'))}")
    os.symlink("b.npz", r.path("blink.npz"))
    res = estimate("blink.npz")
    row("out: estimate b.npz -o symlink to b.npz", res,
        f"b.npz {'intact' if sha(bundle) == original else 'DESTROYED'}; "
        f"blink.npz: {kind(r.path('blink.npz'))}")
    os.symlink("nowhere.npz", r.path("dangling.npz"))
    row("out: estimate -o dangling symlink", estimate("dangling.npz"),
        f"dangling.npz: {kind(r.path('dangling.npz'))}; "
        f"nowhere.npz: {kind(r.path('nowhere.npz'))}")
    if Path("/sys").is_dir():
        row("out: estimate -o /sys/imupose.npz (permission denied, even as root)",
            estimate("/sys/imupose.npz"), kind(Path("/sys/imupose.npz")))
    row("out: estimate -o missing_dir/x.npz", estimate("missing_dir/x.npz"),
        kind(r.path("missing_dir")))
    shutil.copy(r.path("est.npz"), r.path("same.npz"))
    est_sha = sha(r.path("same.npz"))
    res = r.imupose("export", "same.npz", "-o", "same.npz", "--format", "bvh")
    head = r.path("same.npz").read_bytes()[:9]
    row("out: export same.npz -o same.npz --format bvh", res,
        "input intact" if sha(r.path("same.npz")) == est_sha else f"OVERWRITTEN ({head!r}...)")
    res = r.imupose("evaluate", "est.npz", "--gt", "b.npz", "--report", "est.npz")
    row("out: evaluate est.npz --report est.npz", res,
        "est.npz intact" if sha(r.path("est.npz")) == est_sha else "est.npz CHANGED")
    for fmt in ("bvh", "trc", "json", "npz"):
        out = r.path(f"sigterm.{fmt}")
        p = r.python(KILLED_EXPORT, out.name, fmt)
        row(f"out: SIGTERM during export --format {fmt}", (p.returncode, "(killed)"),
            f"{out.name}: {kind(out)}; temp files left: {r.temps()}")
        for t in r.temps():
            r.path(t).unlink()
    for sig in ("SIGTERM", "SIGKILL"):
        p = r.python(KILLED_WRITE, sig)
        row(f"out: {sig} during estimate -o kill.npz", (p.returncode, "(killed)"),
            f"kill.npz: {kind(r.path('kill.npz'))}; temp files left: {r.temps()}")
    left = len(r.temps())
    row("out: next estimate in that folder", estimate("kill.npz"),
        f"stale temp files before {left} -> after {len(r.temps())}")


def edge_cases(r: Runner) -> None:
    def variant(name: str, change: str) -> str:
        r.python("import numpy as np\nz = dict(np.load('est.npz'))\np = z['poses_3d'].copy()\n"
                 f"{change}\nz['poses_3d'] = p\nnp.savez({name!r}, **z)")
        return name

    r.python("import numpy as np\nz = dict(np.load('est.npz'))\n"
             "z['frame_ids'] = np.zeros(len(z['poses_3d']), np.int64)\nnp.savez('dup.npz', **z)")
    row("evaluate: repeated estimate frame_ids (all 0)",
        r.imupose("evaluate", "dup.npz", "--gt", "b.npz"), "")
    code, last = r.imupose("evaluate", variant("inf.npz", "p[0, 3] = np.inf"), "--gt", "b.npz")
    if code == 0:
        out = subprocess.run([sys.executable, "-m", "imupose", "evaluate", "inf.npz", "--gt",
                              "b.npz"], cwd=r.work, env=r.env, capture_output=True,
                             text=True).stdout
        last = " / ".join(ln.strip() for ln in out.splitlines()
                          if " inf" in ln or "left out" in ln)
    row("evaluate: one joint = inf", (code, last), "")
    res = r.imupose("export", variant("huge.npz", "p = p * 1e300"), "-o", "huge.bvh")
    text = r.path("huge.bvh").read_text() if r.path("huge.bvh").exists() else ""
    nan = [ln.strip() for ln in text.splitlines() if "OFFSET" in ln and "nan" in ln][:1]
    row("export: poses x 1e300 --format bvh", res,
        f"huge.bvh: {kind(r.path('huge.bvh'))} {nan[0] if nan else ''}".strip())
    res = r.imupose("export", variant("inf1.npz", "p[2, 5] = np.inf"), "-o", "inf1.bvh")
    row("export: one joint = inf --format bvh", res, f"inf1.bvh: {kind(r.path('inf1.bvh'))}")
    for fps in ("inf", "nan", "0", "-5"):
        for fmt in ("bvh", "trc", "json"):
            out = r.path(f"fps_{fps}.{fmt}")
            row(f"export --fps {fps} --format {fmt}",
                r.imupose("export", "est.npz", "-o", out.name, "--fps", fps), kind(out))
    r.python("import numpy as np\nz = dict(np.load('est.npz'))\nz['fps'] = np.array(np.inf)\n"
             "np.savez('fpsinf.npz', **z)")
    row("export: estimate file with fps = inf", r.imupose("export", "fpsinf.npz", "-o",
                                                          "fpsinf.trc"),
        kind(r.path("fpsinf.trc")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--src", default=str(HERE.parent / "src"),
                        help="source tree to run (default: this checkout's src)")
    parser.add_argument("--only", default="ckpt,out,edge",
                        help="comma-separated groups: ckpt, out, edge (default: all)")
    args = parser.parse_args()
    groups = set(args.only.split(","))
    with tempfile.TemporaryDirectory(prefix="imupose-hostile-files-") as tmp:
        r = Runner(os.path.abspath(args.src), Path(tmp))
        fixtures = r.python(FIXTURES)
        if fixtures.returncode != 0:
            sys.exit(fixtures.stderr)
        cameras = fixtures.stdout.strip().splitlines()[-1].split(",")
        assert r.imupose("estimate", "b.npz", "-o", "est.npz", "--no-progress")[0] == 0
        r.path("tiny.yaml").write_text(TRAIN_CONFIG)
        print(f"source tree: {args.src}")
        print("| case | exit | last line printed | files after |")
        print("|---|---|---|---|")
        if "ckpt" in groups:
            checkpoint_cases(r, cameras)
        if "out" in groups:
            output_cases(r)
        if "edge" in groups:
            edge_cases(r)


if __name__ == "__main__":
    main()
