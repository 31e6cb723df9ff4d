"""Training data for ``imupose train``: frame sources and the datasets built from a config.

Sources yield :class:`~imupose.training.samples.Frame`\\ s:

- :class:`SyntheticScene` + :class:`RenderSource`: BVH clips placed in a rig's world,
  simulated IMUs, crops rendered with :func:`imupose.synthetic.render.render_views` (2000 mm box
  around the projected root, :func:`~imupose.geometry.camera.root_box`). Rendering costs
  ~0.15 s per 4-view 128x128 frame on one core, several times a training step's share, so
  by default the frames are rendered once into a :class:`CachedSource` (``.npy`` memmaps
  written by worker processes; resumable, named by the motion it holds) and re-augmented
  every epoch.
- :class:`AdapterSource`: the Total Capture / Human3.6M adapters' ``MultiViewFrame`` lists
  (images cropped on the fly).

Motion and rigs come from the synthetic world, parsed and placed by the same functions as
the demo's scenes: :func:`imupose.synthetic.rigs.make_rigs` (one rig per Human3.6M subject
of ``"h36m:S1,S5"``, or ``"ring:V"``) and :func:`imupose.synthetic.motion.place_motion`
with :data:`PLACEMENT`: the clip's up axis onto z, a random heading, the root's xy range
centred on the world origin, the lowest ankle of the clip 80 mm above the floor, limbs as
recorded (no rigidifying: the 2D network sees the mocap's own small length changes).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from imupose.errors import ImuposeError, InputFileError
from imupose.geometry.camera import cameras_to_arrays, crop_affine, project_points, root_box
from imupose.io_safety import write_text
from imupose.skeleton import Skeleton
from imupose.synthetic.motion import PlacementConfig, place_motion
from imupose.synthetic.rigs import make_rigs
from imupose.training.config import TrainConfig
from imupose.training.samples import Frame, MultiViewDataset, check_frame

# Training's placement (module docstring): the clip's minimum ankle height (percentile 0)
# at 80 mm, centred on the world origin, as recorded; the heading is drawn per clip.
PLACEMENT = PlacementConfig(random_yaw=True, ankle_height_mm=80.0, floor_percentile=0.0,
                            rigid_limbs=False)
ORIGIN = np.zeros(3)


def rig_arrays(spec: str) -> list[dict[str, np.ndarray]]:
    """The K/dist/R/t arrays of every rig of ``spec`` (:func:`imupose.synthetic.rigs.
    make_rigs`: ``"h36m:S1,S5"`` one rig per subject, ``"ring:V"``)."""
    return [cameras_to_arrays(cams) for cams in make_rigs(spec)]


@dataclass
class SyntheticScene:
    """Placed motion of several clips: joints ``(N, J, 3)`` mm, IMU ``limb_dirs (N, L, 3)``,
    the rig index of each frame ``(N,)`` and the rigs (list of K/dist/R/t arrays)."""

    skeleton: Skeleton
    joints: np.ndarray
    limb_dirs: np.ndarray
    rig_index: np.ndarray
    rigs: list[dict[str, np.ndarray]]
    clip_names: list[str]

    @classmethod
    def from_clips(cls, clips: list[str], mocap_dir: str | None, rig: str, step: int,
                   max_frames: int | None, seed: int, imu_noise: bool = True) -> SyntheticScene:
        """``clips`` (ids or clip files) read from ``mocap_dir`` by the one rule of
        :func:`imupose.synthetic.mocap.resolve_mocap_dir` (None: env variable, else shipped)."""
        from imupose.formats.bvh import load_motion
        from imupose.imu.simulate import REALISTIC_NOISE, ImuNoiseConfig, simulate_imus
        from imupose.synthetic.mocap import clip_file

        rigs = rig_arrays(rig)
        rng = np.random.default_rng(seed)
        joints, dirs, rig_idx, skeleton = [], [], [], None
        for ci, clip in enumerate(clips):
            motion = load_motion(clip_file(clip, mocap_dir))
            # The heading from this scene's stream, in [-pi, pi), before its IMU noise.
            placed = place_motion(motion, ORIGIN, PLACEMENT, None,
                                  yaw=rng.uniform(-np.pi, np.pi))
            skeleton, x = placed.skeleton, placed.joints  # (F, J, 3) world mm
            noise = REALISTIC_NOISE if imu_noise else ImuNoiseConfig()
            imu = simulate_imus(placed.bone_rotations, placed.limb_dirs, motion.frame_time,
                                noise, rng)
            keep = slice(None, None, step)
            joints.append(x[keep])
            dirs.append(imu.limb_dirs[keep])
            rig_idx.append(np.full(len(x[keep]), ci % len(rigs)))
        joints, dirs, rig_idx = (np.concatenate(a) for a in (joints, dirs, rig_idx))
        if max_frames is not None and len(joints) > max_frames:
            sel = np.linspace(0, len(joints) - 1, max_frames).round().astype(int)
            joints, dirs, rig_idx = joints[sel], dirs[sel], rig_idx[sel]
        return cls(skeleton, joints, dirs, rig_idx, rigs, list(clips))

    def __len__(self) -> int:
        return len(self.joints)

    def limb_lengths(self) -> np.ndarray:
        """``(L,)`` mean IMU limb lengths over the scene's frames, mm (the fusion prior)."""
        limbs = self.skeleton.imu_limb_indices
        d = self.joints[:, limbs[:, 1]] - self.joints[:, limbs[:, 0]]
        return np.linalg.norm(d, axis=-1).mean(0)


class RenderSource:
    """Renders frame ``i`` of a :class:`SyntheticScene` on demand (deterministic in ``i``)."""

    def __init__(self, scene: SyntheticScene, image_size: tuple[int, int], seed: int,
                 random_body: bool = True) -> None:
        self.scene, self.image_size, self.seed = scene, tuple(image_size), seed
        self.random_body = random_body

    def __len__(self) -> int:
        return len(self.scene)

    def __getitem__(self, i: int) -> Frame:
        from imupose.synthetic.body import BodyShape
        from imupose.synthetic.render import RenderConfig, render_views

        s = self.scene
        rig = s.rigs[int(s.rig_index[i])]
        K, dist, R, t = rig["K"], rig["dist"], rig["R"], rig["t"]
        x = s.joints[i]
        rng = np.random.default_rng((self.seed, int(i)))
        center, size = root_box(x[s.skeleton.root], K, R, t)  # (V, 2), (V, 2)
        A = crop_affine(center, size, self.image_size)  # (V, 2, 3)
        shape = BodyShape.sample(rng) if self.random_body else BodyShape()
        torch.set_num_threads(1)
        r = render_views(x, K, dist, R, t, A, self.image_size, rng,
                         RenderConfig(shape=shape), s.skeleton)
        return Frame(images=r.images, crop_from_image=A, K=K, dist=dist, R=R, t=t,
                     joints_2d=project_points(x, K, dist, R, t), joints_3d=x,
                     limb_dirs=s.limb_dirs[i], visibility=r.visibility)


_CACHE_FIELDS = ("images", "crop_from_image", "K", "dist", "R", "t", "joints_2d", "joints_3d",
                 "limb_dirs", "visibility")


class CachedSource:
    """Frames stored as ``.npy`` arrays (memory-mapped), e.g. by :func:`prerender`."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.dir = Path(directory)
        self.arrays = {}
        for name in _CACHE_FIELDS:
            p = self.dir / f"{name}.npy"
            if not p.is_file():
                raise InputFileError(p, "file", "a cached frame array (re-run to re-render)")
            self.arrays[name] = np.load(p, mmap_mode="r", allow_pickle=False)
        n = {len(a) for a in self.arrays.values()}
        if len(n) != 1:
            raise InputFileError(self.dir, "arrays", "the same number of frames", sorted(n))

    def __len__(self) -> int:
        return len(self.arrays["images"])

    def __getitem__(self, i: int) -> Frame:
        return Frame(**{k: np.array(a[i]) for k, a in self.arrays.items()})


class _Indexed(torch.utils.data.Dataset):
    def __init__(self, source) -> None:
        self.source = source

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i):
        f = self.source[i]
        return i, {k: getattr(f, k) for k in _CACHE_FIELDS}


class RenderInterrupted(KeyboardInterrupt):
    """Rendering into the cache stopped on request (SIGTERM/SIGINT); what was rendered is
    kept and the next run continues from there. A KeyboardInterrupt, so that ``except
    Exception`` does not swallow it and the command line ends it as an interruption."""


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def ignore_stop_signals(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: workers ignore SIGINT/SIGTERM.

    A terminal's Ctrl-C or a scheduler's SIGTERM reaches the whole process group; a worker
    killed by it makes the main process fail with "DataLoader worker exited unexpectedly".
    The main process alone decides to stop, then shuts its workers down. Workers start with
    the signals blocked (:func:`stop_signals_deferred`), so one arriving before this runs
    stays pending and is dropped here.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)


@contextmanager
def stop_signals_deferred():
    """Block SIGINT/SIGTERM in this thread meanwhile; pending ones arrive on exit.

    Wrap the start of DataLoader workers (``iter(loader)``) in it: a forked worker inherits
    the blocked mask, so a signal to the process group cannot kill it before its
    ``worker_init_fn`` (:func:`ignore_stop_signals`) runs.
    """
    if not hasattr(signal, "pthread_sigmask"):  # Windows: no fork, no process groups
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _write_json(path: Path, obj) -> None:
    write_text(path, json.dumps(obj))  # atomic: a kill leaves the old or the new file


def _frames_done(directory: Path, n: int) -> int:
    """Frames ``[0, k)`` already rendered into ``directory`` by an interrupted run."""
    try:
        info = json.loads((directory / "progress.json").read_text())
        k = int(info["frames_done"])
        if int(info["frames"]) != n or not 0 <= k <= n:
            return 0
        for name in _CACHE_FIELDS:  # the arrays must be there with n frames
            if np.load(directory / f"{name}.npy", mmap_mode="r", allow_pickle=False).shape[0] != n:
                return 0
        return k
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def prerender(source, directory: str | os.PathLike, workers: int = 0,
              desc: str = "render", should_stop=None, quiet: bool = False) -> CachedSource:
    """Render every frame of ``source`` into ``directory`` (parallel over ``workers``).

    Frames are written in order and ``progress.json`` records how many are done, so a run
    stopped by ``should_stop()`` (checked after every frame; raises :class:`RenderInterrupted`)
    or killed continues where it stopped. ``DONE`` marks a complete cache, read at once.
    """
    directory = Path(directory)
    done = directory / "DONE"
    if done.is_file():
        return CachedSource(directory)
    n = len(source)
    start = _frames_done(directory, n)
    directory.mkdir(parents=True, exist_ok=True)
    first = source[0]
    check_frame(first, first.joints_3d.shape[0])
    arrays = {}
    for k in _CACHE_FIELDS:
        a = np.asarray(getattr(first, k))
        path = directory / f"{k}.npy"
        arrays[k] = (np.load(path, mmap_mode="r+", allow_pickle=False) if start else
                     np.lib.format.open_memmap(path, mode="w+", dtype=a.dtype,
                                               shape=(n,) + a.shape))
    if start and not quiet:
        print(f"{desc}: {start} of {n} frames already in {directory}, continuing")
    todo = torch.utils.data.Subset(_Indexed(source), range(start, n))
    loader = torch.utils.data.DataLoader(todo, batch_size=None, shuffle=False,
                                         num_workers=workers,
                                         worker_init_fn=ignore_stop_signals)
    count = start
    stopped = False
    bar = tqdm(total=n, initial=start, desc=desc, dynamic_ncols=True, disable=quiet)
    try:
        with stop_signals_deferred():
            frames = iter(loader)  # starts the workers
        for i, fields in frames:  # in order (shuffle=False): frames [0, count) are written
            for k, v in fields.items():
                arrays[k][i] = v.numpy() if isinstance(v, torch.Tensor) else v
            count = int(i) + 1
            bar.update(1)
            if count % 200 == 0:  # a SIGKILL loses at most 200 frames
                for a in arrays.values():
                    a.flush()
                _write_json(directory / "progress.json", {"frames": n, "frames_done": count})
            if should_stop is not None and should_stop():
                stopped = True
                break
    finally:  # also on errors and kills between frames: keep what is written
        bar.close()
        for a in arrays.values():
            a.flush()
        _write_json(directory / "progress.json", {"frames": n, "frames_done": count})
    if stopped and count < n:
        raise RenderInterrupted(f"stopped after rendering {count} of {n} frames into "
                                f"{directory}; the next run continues from there")
    write_text(done, json.dumps({"frames": n}))  # last, atomically: marks the cache complete
    return CachedSource(directory)


class AdapterSource:
    """The dataset adapters' frames (Total Capture, Human3.6M: lists of
    :class:`~imupose.datasets.multiview_frames.MultiViewFrame`) as a training source of
    :class:`~imupose.training.samples.MultiViewDataset`: ``len`` and ``[i]`` give its
    ``Frame`` (RGB crops of the toolbox boxes, crop affines, rig, ground truth with the
    2D joints outside the image NaN, IMU directions, NaN where the frame has none).

    Args:
        frames: the adapter's frames. crop_size: ``(W, H)`` of the network input.
        convention: crop convention, see :func:`imupose.datasets.multiview_frames.box_affine`.
    """

    def __init__(self, frames: list, crop_size: tuple[int, int],
                 convention: str = "imupose") -> None:
        self.frames = frames
        self.crop_size = (int(crop_size[0]), int(crop_size[1]))
        self.convention = convention

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> Frame:
        fr = self.frames[index]
        crops = fr.crops(self.crop_size, self.convention)[..., ::-1]  # BGR -> RGB
        L = len(fr.skeleton.imu_limbs)
        limb_dirs = fr.limb_dirs if fr.limb_dirs is not None else np.full((L, 3), np.nan)
        uv = np.where(fr.visibility[..., None] > 0, fr.joints_2d, np.nan)  # no label outside
        rig = cameras_to_arrays(fr.cameras)
        return Frame(
            images=np.ascontiguousarray(crops),
            crop_from_image=fr.crop_affines(self.crop_size, self.convention),
            K=rig["K"], dist=rig["dist"], R=rig["R"], t=rig["t"],
            joints_2d=uv, joints_3d=fr.joints_3d, limb_dirs=limb_dirs,
            visibility=fr.visibility > 0,
        )


@dataclass
class TrainData:
    train: MultiViewDataset
    val: MultiViewDataset
    skeleton: Skeleton
    limb_lengths: np.ndarray  # (L,) mm, from the training frames
    num_views: int


def _cache_key(scene: SyntheticScene, rig: str, size, seed: int, random_body: bool) -> str:
    """Names a cache by what its frames are made of: the placed motion and IMU directions
    themselves (so the folder or form the clips were read from does not matter, and other
    motion never reuses a stale cache), the rigs' cameras themselves (not only their spec:
    ``ring:V`` took the scene builder's ring geometry in cache version 3), the crop size
    and the render seed."""
    h = hashlib.sha1()
    for a in (scene.joints, scene.limb_dirs, scene.rig_index):
        h.update(np.ascontiguousarray(a).tobytes())
    for cams in scene.rigs:
        for k in ("K", "dist", "R", "t"):
            h.update(np.ascontiguousarray(cams[k], dtype=np.float64).tobytes())
    h.update(json.dumps([rig, list(size), seed, random_body, 3]).encode())
    return h.hexdigest()[:12]


def _prerender_split(src: RenderSource, directory: Path, what: str, cfg: TrainConfig,
                     should_stop, quiet: bool) -> None:
    """Render one split into the cache, saying what it costs and what it buys."""
    n, views = len(src), len(src.scene.rigs[0]["K"])
    w, h = src.image_size
    if not quiet and not (directory / "DONE").is_file():
        print(f"rendering the {n} {what} frames ({views} views, {w}x{h} crops) once into "
              f"{directory}, {max(cfg.workers, 1)} process(es); later runs with the same "
              "data settings read them from there and start at once (stop with Ctrl-C: "
              "the next run continues the rendering)", flush=True)
    prerender(src, directory, cfg.workers, f"render {what}", should_stop, quiet)


def build_datasets(cfg: TrainConfig, rank: int = 0, *, should_stop=None,
                   quiet: bool = False) -> TrainData:
    """The training and validation datasets described by ``cfg.data``.

    ``should_stop()`` (e.g. a SIGTERM flag) is polled while rendering the cache; when it
    turns true rendering stops with :class:`RenderInterrupted`.
    """
    d = cfg.data
    if d.source == "synthetic":
        from imupose.synthetic.splits import TEST_CLIPS, TRAIN_CLIPS

        sc = d.synthetic
        mocap = sc.mocap_dir  # None: the one rule of imupose.synthetic.mocap.resolve_mocap_dir
        train_clips = list(sc.clips) if sc.clips is not None else list(TRAIN_CLIPS)
        val_clips = list(sc.val_clips) if sc.val_clips is not None else list(TEST_CLIPS)
        train_scene = SyntheticScene.from_clips(train_clips, mocap, sc.rig, sc.step,
                                                sc.max_frames, cfg.seed, sc.imu_noise)
        val_scene = SyntheticScene.from_clips(val_clips, mocap, sc.val_rig, sc.val_step,
                                              sc.max_val_frames, cfg.seed + 1, sc.imu_noise)
        train_src = RenderSource(train_scene, d.image_size, cfg.seed)
        val_src = RenderSource(val_scene, d.image_size, cfg.seed + 1, random_body=False)
        if sc.prerender:
            root = Path(sc.cache_dir or os.path.join(cfg.run_dir, "cache"))
            tkey = _cache_key(train_scene, sc.rig, d.image_size, cfg.seed, True)
            vkey = _cache_key(val_scene, sc.val_rig, d.image_size, cfg.seed + 1, False)
            tdir, vdir = root / f"train-{tkey}", root / f"val-{vkey}"
            if rank == 0:
                _prerender_split(train_src, tdir, "training", cfg, should_stop, quiet)
                _prerender_split(val_src, vdir, "validation", cfg, should_stop, quiet)
            if torch.distributed.is_initialized():
                torch.distributed.barrier()
            train_src, val_src = CachedSource(tdir), CachedSource(vdir)
        skeleton, limb_lengths = train_scene.skeleton, train_scene.limb_lengths()
    else:
        raise ImuposeError(f"data.source {d.source!r} is not wired into training yet")
    views = d.views
    train = MultiViewDataset(train_src, d.heatmap_size, d.sigma, limb_lengths, d.augment,
                             views, cfg.seed)
    val = MultiViewDataset(val_src, d.heatmap_size, d.sigma, limb_lengths, None, views,
                           cfg.seed)
    num_views = len(views) if views is not None else train_src[0].images.shape[0]
    return TrainData(train, val, skeleton, limb_lengths, num_views)
