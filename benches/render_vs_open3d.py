#!/usr/bin/env python3
"""partpose's batched renderer against Open3D's Embree ray caster, on the same meshes, poses
and intrinsics: 252 tiles of 128x128 px of a ~2k- and a ~16k-triangle mesh.

Runs `cargo run --release -- bench render --export-meshes DIR --json`, which writes the meshes
(binary PLY, mm) and poses.json and prints partpose's timings; then builds one Open3D
RaycastingScene per mesh (once) and casts one ray per pixel centre for every pose (all tiles
in one cast_rays call, Open3D's fastest way; the per-pose loop is timed too), and prints
both and the ratio.

    pip install open3d-cpu    # benches only; Debian may need libgomp1 libusb-1.0-0
    python3 benches/render_vs_open3d.py [--tiles 252] [--size 128] [--repeats 5]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

try:
    import open3d as o3d
except ImportError as e:  # the reason matters more than the traceback
    sys.exit(f"open3d is needed for this bench (pip install open3d-cpu): {e}")


def rays_for(poses, k, size):
    """Rays through OpenCV pixel centres (integer u, v) for every pose, in the object frame:
    origin = camera centre, direction = R^T K^-1 [u, v, 1] (unit camera z, so t_hit = depth)."""
    u, v = np.meshgrid(np.arange(size, dtype=np.float32), np.arange(size, dtype=np.float32))
    d_cam = np.stack(
        [(u - k["cx"]) / k["fx"], (v - k["cy"]) / k["fy"], np.ones_like(u)], axis=-1
    ).reshape(-1, 3)
    out = np.empty((len(poses), size * size, 6), dtype=np.float32)
    for i, p in enumerate(poses):
        r = np.asarray(p["r"], dtype=np.float32).reshape(3, 3)
        t = np.asarray(p["t_m"], dtype=np.float32)
        out[i, :, :3] = -r.T @ t
        out[i, :, 3:] = d_cam @ r  # (R^T d)^T = d^T R
    return out


def load_scene(path):
    mesh = o3d.io.read_triangle_mesh(path)
    mesh.scale(1e-3, center=(0.0, 0.0, 0.0))  # PLY is in mm
    tmesh = o3d.t.geometry.TriangleMesh.from_legacy(mesh)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tmesh)
    return scene, len(mesh.triangles)


def bench_open3d(scene, rays, repeats):
    n, px, _ = rays.shape
    all_rays = o3d.core.Tensor(rays.reshape(-1, 6))
    scene.cast_rays(all_rays)  # warm-up (builds the BVH)
    batched = []
    for _ in range(repeats):
        t = time.perf_counter()
        ans = scene.cast_rays(all_rays)
        depth = ans["t_hit"].numpy()
        batched.append(time.perf_counter() - t)
    per_pose = []
    per_pose_rays = [o3d.core.Tensor(rays[i]) for i in range(n)]
    for _ in range(max(1, repeats // 2)):
        t = time.perf_counter()
        for r in per_pose_rays:
            scene.cast_rays(r)["t_hit"].numpy()
        per_pose.append(time.perf_counter() - t)
    hit = np.isfinite(depth)
    return statistics.median(batched), statistics.median(per_pose), int(hit.sum()), float(
        depth[hit].mean()
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiles", type=int, default=252)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=10, help="partpose warm calls")
    ap.add_argument("--extra", default="", help="more args for `partpose bench render`")
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as d:
        cmd = [
            "cargo", "run", "--release", "--quiet", "--", "bench", "render",
            "--tiles", str(args.tiles), "--size", str(args.size),
            "--iterations", str(args.iterations), "--export-meshes", d, "--json",
        ] + args.extra.split()
        ours = json.loads(subprocess.run(cmd, cwd=root, check=True, capture_output=True,
                                         text=True).stdout)
        with open(os.path.join(d, "poses.json")) as f:
            poses = json.load(f)
        rays = rays_for(poses["poses"], poses["intrinsics"], args.size)
        rows = []
        for m in ours["meshes"]:
            scene, tris = load_scene(os.path.join(d, m["name"] + ".ply"))
            o3d_s, o3d_loop_s, o3d_hits, o3d_mean = bench_open3d(scene, rays, args.repeats)
            rows.append((m, tris, o3d_s, o3d_loop_s, o3d_hits, o3d_mean))

    print(f"partpose adapter: {ours['adapter']}; LP_NUM_THREADS={ours['lp_num_threads']}")
    print(f"open3d {o3d.__version__}; {args.tiles} tiles of {args.size}x{args.size} px; "
          f"medians (partpose of {ours['iterations']} warm calls, Open3D of {args.repeats})")
    hdr = (f"{'mesh':<10} {'tris':>6} | {'partpose':>9} {'tiles/s':>8} | {'open3d':>9} "
           f"{'per-pose':>9} {'tiles/s':>8} | {'speed-up':>8} | {'covered px (ours/o3d)':>22} "
           f"{'mean z mm (ours/o3d)':>22}")
    print(hdr)
    for m, tris, o3d_s, o3d_loop_s, hits, mean in rows:
        best_o3d = min(o3d_s, o3d_loop_s)
        print(f"{m['name']:<10} {tris:>6} | {m['warm_ms']:>7.1f}ms {m['tiles_per_s']:>8.0f} | "
              f"{o3d_s * 1e3:>7.1f}ms {o3d_loop_s * 1e3:>7.1f}ms {args.tiles / best_o3d:>8.0f} | "
              f"{best_o3d * 1e3 / m['warm_ms']:>7.2f}x | {m['covered_px']:>10} / {hits:<10} "
              f"{m['mean_depth_m'] * 1e3:>10.3f} / {mean * 1e3:<10.3f}")
    print("speed-up = Open3D's faster way (one batched cast or per pose) / partpose warm "
          "depth-only call; colour calls: " + ", ".join(
              f"{m['name']} {m['color_warm_ms']:.1f} ms" for m, *_ in rows))


if __name__ == "__main__":
    main()
