"""Speed of imupose's (OR)PSM against the dense formulation of the paper's released code.

Both solve the same frames of the synthetic test scene (``psm_scene``: 4 views, 16
joints, 64x64 heatmaps) with the same triangulated root and the same limb lengths (median
of the triangulated limbs), 16^3 first-level bins, eps = 150 mm, plus recursion:

* ``dense``: a faithful port of ``lib/multiviews/pictorial.py`` (imu-human-pose-pytorch):
  4096 x 4096 limb-length 0/1 matrices precomputed once (the released code loads them
  from a pickle; not timed) and, for ORPSM, the 4096 x 4096 x 3 bin-pair direction
  tensor (``orient_grid.npy``), per frame ``pairwise * cos`` on the IMU limbs,
  linear-domain max-product (``torch.mul`` + ``torch.max`` per limb), 10 recursive
  levels of 2x2x2 local grids whose pairwise terms are rebuilt by Python double loops.
  The released code has no missing IMU readings; here a missing (NaN) reading drops its
  limb's orientation factor at every level (zeroing the direction instead would zero
  that limb's table and so, in the product domain, every energy of the tree).
* ``ours``: :func:`imupose.psm.psm_poses`: log-domain stencil max-sum, local 3^3 grids
  until the spacing is below 1 mm, batched over frames.

Dense and ours of the same kind run back to back (the load of a shared machine drifts);
seconds per frame are reported as wall time and as process CPU time, and each target is
stated met only if both speed-ups reach it.

Each configuration runs in its own process, so the reported peak resident memory (RSS,
includes the Python/torch runtime and the scene) belongs to that configuration alone.

    python benchmarks/psm_speed.py [--dense-frames 16] [--batch 64] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
import torch.nn.functional as F

from imupose.formats import load_bundle, save_bundle
from imupose.geometry import apply_affine, project_points
from imupose.imu import LimbDirections
from imupose.psm import (
    PSMConfig,
    estimate_limb_lengths,
    fill_roots,
    psm_poses,
    triangulate_heatmaps,
)
from imupose.synthetic import TEST_CLIPS

HERE = os.path.dirname(os.path.abspath(__file__))
TARGET_SPEEDUP = 50.0

# --------------------------------------------------------------------------- dense port


def compute_grid(box_size, box_center, n_bins):
    grid1d = np.linspace(-box_size / 2, box_size / 2, n_bins)
    gx, gy, gz = np.meshgrid(grid1d + box_center[0], grid1d + box_center[1],
                             grid1d + box_center[2])
    n = gx.size
    return np.concatenate((gx.reshape(n, -1), gy.reshape(n, -1), gz.reshape(n, -1)), axis=1)


class DenseBody:
    """The released code's ``HumanBody``: children, IMU bone index per child, by level."""

    def __init__(self, skeleton, imu_limbs):
        self.parents = skeleton.parents
        self.children = {j: list(skeleton.children(j)) for j in range(skeleton.num_joints)}
        imu = {int(c): i for i, (_, c) in enumerate(imu_limbs)}
        self.imubone = {j: [imu.get(c, -1) for c in self.children[j]]
                        for j in range(skeleton.num_joints)}
        self.sorted_by_level = list(reversed(skeleton.topological_order))  # leaves first
        self.root = skeleton.root


def dense_pairwise(body, limb_length, grid, tolerance):
    """Offline precompute (the released PAIRWISE_FILE): 0/1 float32 per limb, (4096, 4096)."""
    g = torch.as_tensor(grid, dtype=torch.float32)
    d = torch.cdist(g, g)  # (4096, 4096)
    return {(p, c): ((d - limb_length[(p, c)]).abs() <= tolerance).float()
            for p in body.children for c in body.children[p]}


def dense_orient_grid(grid):
    """``orient_grid.npy``: (grid_i - grid_j) / ||.||, (4096, 4096, 3) float32."""
    g = torch.as_tensor(grid, dtype=torch.float32)
    v = g[:, None, :] - g[None, :, :]
    return v / (v.norm(dim=-1, keepdim=True) + 1e-9)


def compute_unary_term(heatmaps, grids, affines, rig):
    V, J, h, w = heatmaps.shape
    nbins = grids[0].shape[0]
    K, dist, R, t = rig
    grid_cords = np.zeros([V, J, nbins, 2], dtype=np.float32)
    for c in range(V):
        for j in range(J):
            grid_id = 0 if len(grids) == 1 else j
            xy = project_points(grids[grid_id], K[c], dist[c], R[c], t[c])
            xy = apply_affine(xy, affines[c])
            if len(grids) == 1:
                grid_cords[c, 0] = xy / np.array([h - 1, w - 1], dtype=np.float32) * 2.0 - 1.0
                for k in range(1, J):
                    grid_cords[c, k] = grid_cords[c, 0]
                break
            grid_cords[c, j] = xy / np.array([h - 1, w - 1], dtype=np.float32) * 2.0 - 1.0
    out = F.grid_sample(heatmaps, torch.as_tensor(grid_cords), align_corners=True)
    unary_all_views = torch.zeros(V, J, nbins)
    for j in range(J):
        unary_all_views[:, j, :] = out[:, j, j, :]
    unary = torch.zeros(J, nbins)
    for una in unary_all_views:
        unary = torch.add(unary, una)
    return unary


def dense_infer(unary, pairwise, body):
    states = {}
    for node in body.sorted_by_level:
        unary_current = unary[node]
        children = body.children[node]
        if len(children) == 0:
            energy = unary[node].squeeze()
            children_state = [[-1]] * len(energy)
        else:
            children_state = []
            for child in children:
                child_energy = states[child]["Energy"].squeeze()
                pairwise_mat = pairwise[(node, child)]
                unary_child = torch.tensor(child_energy, dtype=torch.float32).expand_as(
                    pairwise_mat)
                max_v, max_i = torch.max(torch.mul(pairwise_mat, unary_child), dim=1)
                unary_current = torch.mul(unary_current, max_v)
                children_state.append(max_i.detach().cpu().numpy())
            children_state = np.array(children_state).T
        states[node] = {"Energy": unary_current.detach().cpu().numpy(), "State": children_state}
    cube = [[body.root, int(np.argmax(states[body.root]["Energy"]))]]
    queue = cube.copy()
    while queue:
        joint, idx = queue.pop(0)
        state = states[joint]["State"][idx]
        if -1 not in state:
            for child, cidx in zip(body.children[joint], state):
                cube.append([child, cidx])
                queue.append([child, cidx])
    cube.sort()
    return cube


def dense_pairwise_python(body, limb_length, grids, tolerance, bone_vectors):
    out = {}
    for current in body.children:
        for k, child in enumerate(body.children[current]):
            expect = limb_length[(current, child)]
            bone = body.imubone[current][k] if bone_vectors is not None else -1
            # A missing (NaN) reading drops its term, as the first level does; the released
            # code has no missing readings, and zeroing the vector instead (o = 0) would zero
            # the whole table and so, in the product domain, every energy of the tree.
            if bone >= 0 and not np.isfinite(bone_vectors[bone]).all():
                bone = -1
            if bone >= 0:
                o = bone_vectors[bone] / (np.linalg.norm(bone_vectors[bone]) + 1e-9)
            a = np.zeros((len(grids[current]), len(grids[child])), dtype=np.float32)
            for i in range(len(grids[current])):
                for j in range(len(grids[child])):
                    actual = np.linalg.norm(grids[current][i] - grids[child][j]) + 1e-9
                    if np.abs(actual - expect) <= tolerance:
                        a[i, j] = 1
                    if bone >= 0:
                        a[i, j] *= np.dot(-o, (grids[current][i] - grids[child][j]) / actual)
            out[(current, child)] = torch.as_tensor(a)
    return out


def dense_rpsm(heatmaps, affines, rig, center, limb_length, pairwise, body, bone_vectors,
               orient_pairwise, grid_size=2000.0, first_nbins=16, recur_nbins=2,
               recur_depth=10, tolerance=150.0):
    grid = compute_grid(grid_size, center, first_nbins)
    pw = pairwise
    if bone_vectors is not None:
        pw = {}
        for p in body.children:
            for k, c in enumerate(body.children[p]):
                arr = pairwise[(p, c)]
                bone = body.imubone[p][k]
                if bone >= 0 and np.isfinite(bone_vectors[bone]).all():
                    o = torch.as_tensor(bone_vectors[bone], dtype=torch.float32)
                    o = (o / (torch.norm(o) + 1e-9)).view(-1)
                    arr = torch.mul(arr, torch.matmul(orient_pairwise, -o))
                pw[(p, c)] = arr
    unary = compute_unary_term(heatmaps, [grid], affines, rig)
    cube = dense_infer(unary, pw, body)
    pose = np.stack([grid[idx] for _, idx in cube])
    size = grid_size / first_nbins
    bv = bone_vectors
    for _ in range(recur_depth):
        grids = [compute_grid(size, pose[j], recur_nbins) for j in range(len(pose))]
        unary = compute_unary_term(heatmaps, grids, affines, rig)
        pw = dense_pairwise_python(body, limb_length, grids, tolerance, bv)
        cube = dense_infer(unary, pw, body)
        pose = np.stack([grids[j][idx] for j, idx in cube])
        size = size / recur_nbins
    return pose


# --------------------------------------------------------------------------- phases


def _rss_mb() -> float:
    """Peak resident set size (MB) since the last :func:`_reset_peak` (or process start)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reset_peak() -> None:
    """Restart peak-RSS accounting at the current RSS (Linux ``clear_refs`` 5)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def _setup(path):
    b = load_bundle(path)
    meta = np.load(path + ".meta.npz", allow_pickle=False)
    return b, meta["roots"], meta["lengths"], meta["dense_frames"]


def phase(name: str, path: str, batch: int, device: str) -> dict:
    torch.set_num_threads(int(os.environ.get("PSM_THREADS", "1")))
    b, roots, lengths, dense_frames = _setup(path)
    sk = b.skeleton
    _reset_peak()
    base = _rss_mb()
    orient = name.endswith("orpsm")
    if name.startswith("dense"):
        body = DenseBody(sk, b.imu_limb_indices)
        ll = {(p, c): float(lengths[i]) for i, (p, c) in enumerate(sk.limbs)}
        grid0 = compute_grid(2000.0, np.zeros(3), 16)
        pairwise = dense_pairwise(body, ll, grid0, 150.0)
        og = dense_orient_grid(grid0) if orient else None
        rig = (b.K, b.dist, b.R, b.t)
        frames = dense_frames
        start, cpu_start = time.perf_counter(), time.process_time()
        poses = []
        for n in frames:
            hm = torch.as_tensor(b.heatmaps[n])
            dirs = b.limb_dirs[n] if orient else None
            poses.append(dense_rpsm(hm, b.heatmap_from_image[n], rig, roots[n], ll, pairwise,
                                    body, dirs, og))
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        poses = np.stack(poses)
    else:
        frames = dense_frames if name.startswith("ours1") else np.arange(b.num_frames)
        cfg = PSMConfig(use_orientation=orient, batch_size=batch)
        if device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()

        def run(sel):
            imu = LimbDirections(b.limb_dirs[sel], b.imu_limb_indices)
            return psm_poses(b.heatmaps[sel], b.rig, b.heatmap_from_image[sel], sk, lengths,
                             imu, cfg, roots=roots[sel], device=device)

        run(frames[:1])  # warm-up (allocator, kernels)
        start, cpu_start = time.perf_counter(), time.process_time()
        poses = run(frames)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    err = np.linalg.norm(poses - b.joints_3d[frames], axis=-1)
    out = {"name": name, "frames": len(frames), "sec_per_frame": seconds / len(frames),
           "cpu_per_frame": cpu / len(frames),
           "mpjpe": float(err.mean()), "rss_base_mb": base, "rss_peak_mb": _rss_mb()}
    if device.startswith("cuda") and not name.startswith("dense"):
        out["cuda_peak_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--dense-frames", type=int, default=16)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--phase", help=argparse.SUPPRESS)
    parser.add_argument("--scene", help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="2 clips x 2 frames, 1 dense frame, "
                        "batch 4: a check that it runs (CI), not a measurement")
    args = parser.parse_args()
    if args.quick:
        args.dense_frames, args.batch = 1, 4
    if args.phase:
        print(json.dumps(phase(args.phase, args.scene, args.batch, args.device)))
        return
    from psm_scene import build_scene, heatmap_source

    data = build_scene(TEST_CLIPS[:2], frames=2) if args.quick else build_scene()
    b = data.bundle
    tri = triangulate_heatmaps(b.heatmaps, b.rig, b.heatmap_from_image)
    roots = fill_roots(tri, b.skeleton.root)
    lengths = estimate_limb_lengths(tri, b.skeleton)
    dense_frames = np.linspace(0, b.num_frames - 1, args.dense_frames).round().astype(int)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "scene.npz")
        save_bundle(path, b)
        np.savez(path + ".meta.npz", roots=roots, lengths=lengths, dense_frames=dense_frames)
        results = {}
        # Each dense run next to ours of the same kind: the machine's load drifts.
        plan = [("dense_psm", 1), ("ours1_psm", 1), ("dense_orpsm", 1), ("ours1_orpsm", 1),
                ("oursB_psm", args.batch), ("oursB_orpsm", args.batch)]
        for name, batch in plan:
            cmd = [sys.executable, os.path.abspath(__file__), "--phase", name, "--scene", path,
                   "--batch", str(batch), "--device", args.device]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise SystemExit(f"phase {name} failed:\n{proc.stderr[-3000:]}")
            results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"scene: {b.num_frames} frames, {b.num_views} views, {b.num_joints} joints, heatmaps "
          f"{b.heatmap_size}, {heatmap_source()}; device {args.device}, torch threads "
          f"{os.environ.get('PSM_THREADS', '1')}; dense on {len(dense_frames)} frames")
    print(f"{'configuration':<44} {'frames':>6} {'s/frame':>9} {'CPU s/fr':>9} "
          f"{'frames/s':>9} {'MPJPE mm':>9} {'RSS base':>9} {'RSS peak':>9}")
    labels = {"dense_psm": "dense PSM (released formulation)",
              "dense_orpsm": "dense ORPSM (released formulation)",
              "ours1_psm": "ours PSM, batch 1 (same frames)",
              "ours1_orpsm": "ours ORPSM, batch 1 (same frames)",
              "oursB_psm": f"ours PSM, batch {args.batch} (all frames)",
              "oursB_orpsm": f"ours ORPSM, batch {args.batch} (all frames)"}
    for name in labels:
        r = results[name]
        print(f"{labels[name]:<44} {r['frames']:>6} {r['sec_per_frame']:>9.4f} "
              f"{r['cpu_per_frame']:>9.4f} {1 / r['sec_per_frame']:>9.1f} {r['mpjpe']:>9.1f} "
              f"{r['rss_base_mb']:>8.0f}M {r['rss_peak_mb']:>8.0f}M"
              + (f"  cuda peak {r['cuda_peak_mb']:.0f}M" if "cuda_peak_mb" in r else ""))
    print(f"target (issue 5): >= {TARGET_SPEEDUP:.0f}x faster per frame than dense, MPJPE <= "
          f"dense on the same frames; wall = elapsed s/frame, CPU = process CPU s/frame "
          f"(less sensitive to other jobs on a shared machine)")
    for kind in ("psm", "orpsm"):
        dense = results[f"dense_{kind}"]
        same = results[f"ours1_{kind}"]
        accurate = same["mpjpe"] <= dense["mpjpe"]
        for label, ours in (("batch 1", same), (f"batch {args.batch}", results[f"oursB_{kind}"])):
            wall = dense["sec_per_frame"] / ours["sec_per_frame"]
            cpu = dense["cpu_per_frame"] / ours["cpu_per_frame"]
            met = wall >= TARGET_SPEEDUP and cpu >= TARGET_SPEEDUP and accurate
            print(f"{kind.upper():>5} {label:<9} speed-up wall {wall:5.0f}x, CPU {cpu:5.0f}x; "
                  f"MPJPE {same['mpjpe']:.1f} vs dense {dense['mpjpe']:.1f} (same frames): "
                  f"{'met' if met else 'NOT met'}")

if __name__ == "__main__":
    main()
