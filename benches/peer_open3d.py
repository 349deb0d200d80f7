#!/usr/bin/env python3
"""A classical whole-object pose pipeline built from Open3D, the peer that partpose's speed and
accuracy are compared against. It knows nothing of parts: it registers the object's whole rest
mesh to the depth image, as Open3D's global-registration tutorial registers two scans.

    pip install open3d-cpu      # benches only; Debian may need apt libgomp1 libusb-1.0-0
    python3 benches/peer_open3d.py --dataset DIR [--split test] [--pairs PAIRS.json]
        [--every K] [--obj-id N] --out peer.csv [--threads N] [--eval]

Per (image, object) pair, with v = the object's voxel size (below):

1. Depth -> points: depth_mm = png * depth_scale; pixel centres at integer (u, v) (OpenCV),
   x = (u - cx) / fx * z, y = (v - cy) / fy * z; 0 = no reading. Metres from here on.
2. voxel_down_sample(v).
3. The table: segment_plane (RANSAC, 3 points, inliers within v) finds the dominant plane;
   its normal is turned towards the camera and the table's depth noise is measured from the
   data as sigma = 1.4826 * median |height| over all points (the MAD about the plane; robust
   while the table is most of the image; the inliers' own spread would be truncated at v,
   and depth noise grows with distance, from under 1 mm to over 10 mm in the variant sets'
   sensors). Removed: everything less than 3 sigma above the plane (the table itself, and what
   lies beneath it: floor past its edge). Whatever is thinner than 3 sigma cannot be told
   from the table in depth, by this or any depth-only method.
4. cluster_dbscan(eps = 2v, min_points = 3) on the rest. eps = 2v: voxel centres on one
   surface are v to sqrt(3) v apart, so 2v joins neighbours and bridges one missing voxel
   (a depth hole) but not a gap of two. min_points = 3: a point and its two neighbours along
   a strip one voxel wide (a cable, a string), so thin parts stay; lone specks do not.
5. Plausible clusters only. A point set's diameter lies between its axis-aligned box's longest
   side and its diagonal. Kept: longest side <= d + 2v (no cluster that is the object alone is
   wider than the object's diameter d, plus one voxel of quantisation at each end; a cluster
   merged with a neighbour or the background is wider) and diagonal >= 5v (the FPFH radius:
   a smaller cluster fits inside one feature's neighbourhood, so its features hold no shape to
   match). Flexible parts bend but do not stretch: checked on the ground truth's visible
   pixels (mask_visib, 306 pairs of the demo and a variant set), no object alone exceeds d+2v.
6. Global registration, Open3D's recipe written against its API: normals from a
   2v neighbourhood (max 30 neighbours), FPFH from 5v (max 100), both the tutorial's multiples;
   registration_ransac_based_on_feature_matching of the model's cloud (source) to the cluster
   (target): mutual filter, 3-point samples, inlier distance 1.5v, edge-length (0.9) and
   distance (1.5v) checkers, at most 100000 iterations / confidence 0.999.
7. Point-to-plane ICP from that pose, correspondences within the same 1.5v (so it starts with
   every RANSAC inlier), at most 30 iterations. Point-to-plane has no hold along a flat
   surface (its step is free in the plane) and on a small or flat cluster it can slide off
   to no correspondence at all; so of the RANSAC and the ICP pose, the one with the better
   fitness at 1.5v (ties: lower inlier RMSE) is the cluster's result (on the demo's every
   30th pair, ICP's for 35 of the 85 clusters registered, most of them not the object).
8. The pose of the cluster with the best fitness (ties: the lower inlier RMSE). Fitness is
   the share of the model's voxels with a scene voxel within 1.5v: the score column. A model
   seen from one side scores about half at best.

The model: its mesh (models/obj_XXXXXX.{ply,obj} in mm, .glb/.gltf in metres, the first that
exists, read with o3d.io.read_triangle_mesh), in metres, sampled uniformly with triangle
normals at 10 points per v^2 of surface (so every voxel the surface crosses gets several),
voxel_down_sample(v), normals re-estimated (they keep the outward orientation of the samples),
FPFH. Scene normals are turned towards the camera. Cached per object, and not timed.

Voxel size: v = d / N with N = 50, d = models_info's diameter. The FPFH radius 5v is then d/10:
local enough that features differ from place to place on the object, and since the neighbour
counts (~pi (2)^2 ~ 12 voxels for normals, ~pi (5)^2 ~ 80 for FPFH on a surface) depend only on
the radius/voxel ratios, which are the tutorial's, N fixes only the feature's scale against
the object's. The object spans ~50 voxels: a few hundred to a few thousand model points.

Reproducible: o3d.utility.random.seed(0) before the model's sampling and before each
cluster's RANSAC, so a result depends on that cluster alone, not on what ran before it.
segment_plane's plane is made reproducible by refitting it (step 3).
Threads: Open3D 0.20 runs RANSAC and ICP's correspondence search on TBB threads that race
(the best hypothesis, the order of correspondences, and point-to-plane ICP on a flat cluster
turns that last-bit difference into another pose), so only one thread gives the same CSV
every run (isl-org/Open3D#7475). Hence --threads defaults to 1 (checked: identical CSVs,
time aside, run after run); --threads N allows N (0: all cores), faster on a large machine
and no longer reproducible. It calls o3d.utility.set_max_threads (TBB, Open3D >= 0.20) and
sets OMP_NUM_THREADS (OpenMP, older Open3D).

Outputs: the BOP results CSV (header scene_id,im_id,obj_id,score,R,t,time; R row-major, t in
mm, time in s per image as BOP has it: the sum of the image's pairs' wall times, failed pairs
included). A pair's time covers reading its depth PNG and everything above, not the model's
loading (cached per object). A pair that fails (no depth, no plausible cluster, no model...)
has no row: its reason goes to stderr and to OUT.failures.json as
[{scene_id, im_id, obj_id, reason}]. At the end: pairs, failures, mean and median ms per pair.
--eval then scores the CSV against scene_gt.json: success = translation error <= 30 mm and
rotation error <= 0.3 rad (arccos((trace(R_est^T R_gt) - 1) / 2)), per object, a failed pair
counting as a miss.

Pairs: --pairs PAIRS.json ([{"scene_id", "im_id", "obj_id"}], exactly those, in that order;
partpose writes it so both tools run the same images), else every pair of the split's
scene_gt.json in partpose's order (scenes and images by id, each image's objects in scene_gt
order), filtered by --obj-id, then every K-th (--every, partpose's --stride).
"""

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

o3d = None  # imported in main(), after --threads is known

N_VOXELS = 50  # voxels across the object's diameter (docstring: voxel size)
SEED = 0


def load_json(path):
    with open(path) as f:
        return json.load(f)


def list_pairs(split_dir, obj_id, every):
    """Every (scene, image, object) of the split's scene_gt.json files, in partpose's order."""
    pairs = []
    scenes = sorted((p for p in split_dir.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    for scene in scenes:
        gt_path = scene / "scene_gt.json"
        if not gt_path.exists():
            continue
        gt = load_json(gt_path)
        for im in sorted(gt, key=int):
            for inst in gt[im]:
                if obj_id is None or inst["obj_id"] == obj_id:
                    pairs.append((int(scene.name), int(im), int(inst["obj_id"])))
    return pairs[::every]


def mesh_path(models_dir, obj_id):
    for ext, to_mm in (("ply", 1.0), ("obj", 1.0), ("glb", 1000.0), ("gltf", 1000.0)):
        p = models_dir / f"obj_{obj_id:06d}.{ext}"
        if p.exists():
            return p, to_mm
    return None, None


def features(pcd, voxel, towards_camera=False):
    """Normals from 2 voxels, FPFH from 5: Open3D's tutorial multiples. FPFH depends on the
    normals' signs, so a scene's are turned towards the camera (the model's stay outward)."""
    kd = o3d.geometry.KDTreeSearchParamHybrid
    pcd.estimate_normals(kd(radius=2 * voxel, max_nn=30))
    if towards_camera:
        pcd.orient_normals_towards_camera_location(np.zeros(3))
    return o3d.pipelines.registration.compute_fpfh_feature(pcd, kd(radius=5 * voxel, max_nn=100))


class Model:
    """An object's sampled, downsampled cloud (metres) with normals and FPFH; not timed."""

    def __init__(self, models_dir, obj_id, info):
        path, to_mm = mesh_path(models_dir, obj_id)
        if path is None:
            raise ValueError(f"no mesh obj_{obj_id:06d}.ply|obj|glb|gltf in {models_dir}")
        mesh = o3d.io.read_triangle_mesh(str(path))
        if len(mesh.triangles) == 0:
            raise ValueError(f"{path}: no triangles read")
        mesh.scale(to_mm / 1000.0, center=(0.0, 0.0, 0.0))
        self.diameter = info["diameter"] / 1000.0
        self.voxel = self.diameter / N_VOXELS
        mesh.compute_triangle_normals()
        n = max(1000, int(10 * mesh.get_surface_area() / self.voxel**2))
        o3d.utility.random.seed(SEED)
        samples = mesh.sample_points_uniformly(n, use_triangle_normal=True)
        self.pcd = samples.voxel_down_sample(self.voxel)
        self.fpfh = features(self.pcd, self.voxel)


def read_depth_points(scene_dir, im_id, cam):
    """Back-projected depth in metres (OpenCV pixel centres), one point per valid pixel."""
    img = o3d.io.read_image(str(scene_dir / "depth" / f"{im_id:06d}.png"))
    depth = np.asarray(img)
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise ValueError(f"depth is {depth.dtype} {depth.shape}, not a 16-bit grayscale PNG")
    k = cam["cam_K"]
    fx, cx, fy, cy = k[0], k[2], k[4], k[5]
    v, u = np.nonzero(depth)
    z = depth[v, u] * (cam.get("depth_scale", 1.0) / 1000.0)
    return np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=1)


def objects_above_table(scene, voxel):
    """Drop the dominant plane and everything less than 3 sigma of its noise above it."""
    plane, _ = scene.segment_plane(distance_threshold=voxel, ransac_n=3, num_iterations=1000)
    pts = np.asarray(scene.points)
    normal, offset = np.asarray(plane[:3]), plane[3]
    # segment_plane's RANSAC runs on racing threads, so its plane can differ slightly from run
    # to run. A few least-squares refits on the points within v of the plane converge to the
    # same plane from any nearby start: reproducible, and fitted to all the inliers.
    for _ in range(10):
        inliers = pts[np.abs(pts @ normal + offset) < voxel]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
        new_normal = vt[2] * np.sign(vt[2] @ normal)
        done = np.allclose(new_normal, normal, atol=1e-9)
        normal, offset = new_normal, -float(new_normal @ centre)
        if done:
            break
    if offset < 0:  # make the camera (the origin) lie on the positive side
        normal, offset = -normal, -offset
    height = pts @ normal + offset
    sigma = 1.4826 * float(np.median(np.abs(height)))  # the table is most of the points
    return scene.select_by_index(np.nonzero(height > 3 * sigma)[0])


def rank(result):
    """Better registrations rank higher: more fitness, then less inlier RMSE."""
    return result.fitness, -result.inlier_rmse


def register(model, cluster, voxel):
    """RANSAC on FPFH matches, then point-to-plane ICP; both poses scored at 1.5v, the better
    kept (see the module docstring, step 7)."""
    reg = o3d.pipelines.registration
    fpfh = features(cluster, voxel, towards_camera=True)
    o3d.utility.random.seed(SEED)  # RANSAC's draws depend on this cluster alone
    coarse = reg.registration_ransac_based_on_feature_matching(
        model.pcd, cluster, model.fpfh, fpfh, True, 1.5 * voxel,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    fine = reg.registration_icp(
        model.pcd, cluster, 1.5 * voxel, coarse.transformation,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=30))
    return max(coarse, fine, key=rank)


def estimate(model, scene_dir, im_id, cam):
    """The best (fitness, -rmse) registration over the plausible clusters, or a failure reason."""
    v = model.voxel
    pts = read_depth_points(scene_dir, im_id, cam)
    if len(pts) < 3:
        return None, "empty depth"
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(v)
    rest = objects_above_table(scene, v)
    if len(rest.points) == 0:
        return None, "nothing above the table plane"
    labels = np.asarray(rest.cluster_dbscan(eps=2 * v, min_points=3))
    best, n_clusters, n_plausible = None, int(labels.max()) + 1, 0
    for c in range(n_clusters):
        cluster = rest.select_by_index(np.nonzero(labels == c)[0])
        box = cluster.get_axis_aligned_bounding_box().get_extent()
        if box.max() > model.diameter + 2 * v or np.linalg.norm(box) < 5 * v:
            continue
        n_plausible += 1
        result = register(model, cluster, v)
        if best is None or rank(result) > rank(best):
            best = result
    if best is None:
        return None, f"no plausible cluster ({n_clusters} clusters, none of extent 5v..d+2v)"
    if best.fitness == 0:
        return None, f"no correspondence after registering {n_plausible} plausible clusters"
    return best, None


def evaluate(dataset, split, rows, pairs):
    """Success (te <= 30 mm, re <= 0.3 rad) per object over all pairs run, a failed pair
    counting as a miss; and the median errors of the pairs that have a pose."""
    est = {(r[0], r[1], r[2]): (r[4], r[5]) for r in rows}
    gts, per_obj = {}, {}
    for s, i, o in pairs:
        if s not in gts:
            gts[s] = load_json(dataset / split / f"{s:06d}" / "scene_gt.json")
        gt = next((g for g in gts[s].get(str(i), []) if g["obj_id"] == o), None)
        if gt is None:
            continue
        errors = None
        if (s, i, o) in est:
            r, t = est[(s, i, o)]
            r_gt = np.asarray(gt["cam_R_m2c"]).reshape(3, 3)
            te = float(np.linalg.norm(t - np.asarray(gt["cam_t_m2c"])))
            re = math.acos(max(-1.0, min(1.0, (np.trace(r.T @ r_gt) - 1) / 2)))
            errors = (te, re)
        per_obj.setdefault(o, []).append(errors)
    print(f"{'obj':>5} {'pairs':>6} {'success':>8} {'te<=30':>7} {'med te mm':>10} "
          f"{'med re rad':>11}")

    def row(name, errs):
        posed = [e for e in errs if e is not None]
        ok = sum(te <= 30 and re <= 0.3 for te, re in posed)
        near = sum(te <= 30 for te, _ in posed)
        med_te = statistics.median(te for te, _ in posed) if posed else float("nan")
        med_re = statistics.median(re for _, re in posed) if posed else float("nan")
        print(f"{name:>5} {len(errs):>6} {100 * ok / len(errs):>7.1f}% "
              f"{100 * near / len(errs):>6.1f}% {med_te:>10.1f} {med_re:>11.2f}")

    for o in sorted(per_obj):
        row(str(o), per_obj[o])
    every = [e for errs in per_obj.values() for e in errs]
    if every:
        row("all", every)
        print("success: te <= 30 mm and re <= 0.3 rad; a failed pair is a miss; "
              "te<=30: translation alone; medians over the pairs with a pose")


def main():
    global o3d
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--pairs", type=Path,
                    help='JSON [{"scene_id", "im_id", "obj_id"}]: exactly these pairs')
    ap.add_argument("--every", type=int, default=1, help="every K-th pair (not with --pairs)")
    ap.add_argument("--obj-id", type=int, help="only this object (not with --pairs)")
    ap.add_argument("--out", type=Path, required=True, help="BOP results CSV")
    ap.add_argument("--threads", type=int, default=1,
                    help="Open3D's threads (default 1, the only reproducible count; 0: all cores)")
    ap.add_argument("--eval", action="store_true", help="score against scene_gt.json after")
    args = ap.parse_args()
    if args.every < 1:
        ap.error("--every must be at least 1")
    if args.pairs and (args.every != 1 or args.obj_id is not None):
        ap.error("--pairs names the exact pairs; --every and --obj-id do not apply to it")
    if args.threads < 0:
        ap.error("--threads must be 0 (all cores) or more")
    if args.threads:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)  # Open3D <= 0.19 (OpenMP)
    try:
        import open3d
    except ImportError as e:
        sys.exit(f"open3d is needed: pip install open3d-cpu (Debian may also need "
                 f"apt-get install libgomp1 libusb-1.0-0): {e}")
    o3d = open3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    if args.threads and hasattr(o3d.utility, "set_max_threads"):
        o3d.utility.set_max_threads(args.threads)  # Open3D >= 0.20 (TBB)

    split_dir = args.dataset / args.split
    if args.pairs:
        pairs = [(int(p["scene_id"]), int(p["im_id"]), int(p["obj_id"]))
                 for p in load_json(args.pairs)]
    else:
        pairs = list_pairs(split_dir, args.obj_id, args.every)
    info = load_json(args.dataset / "models" / "models_info.json")

    models, cameras, rows, failures, times = {}, {}, [], [], []
    image_time = {}
    for n, (s, i, o) in enumerate(pairs):
        scene_dir = split_dir / f"{s:06d}"
        reason, t0 = None, None
        try:
            if o not in models:  # a model that fails to load fails its pairs, once each
                try:
                    if str(o) not in info:
                        raise ValueError(f"object {o} not in models_info.json")
                    models[o] = Model(args.dataset / "models", o, info[str(o)])
                except Exception as e:
                    models[o] = e
            if isinstance(models[o], Exception):
                raise models[o]
            if s not in cameras:
                cameras[s] = load_json(scene_dir / "scene_camera.json")
            cam = cameras[s].get(str(i))
            if cam is None:
                raise ValueError(f"image {i} not in scene_camera.json")
            t0 = time.perf_counter()
            result, reason = estimate(models[o], scene_dir, i, cam)
        except Exception as e:  # a bad item fails its pair, not the run
            result, reason = None, f"{type(e).__name__}: {e}"
        if t0 is not None:
            dt = time.perf_counter() - t0
            times.append(dt)
            image_time[(s, i)] = image_time.get((s, i), 0.0) + dt
        if result is None:
            failures.append({"scene_id": s, "im_id": i, "obj_id": o, "reason": reason})
            print(f"failed scene {s} im {i} obj {o}: {reason}", file=sys.stderr)
        else:
            t = np.asarray(result.transformation)
            rows.append((s, i, o, result.fitness, t[:3, :3].copy(), t[:3, 3] * 1000.0))
        if (n + 1) % 20 == 0:
            print(f"{n + 1}/{len(pairs)} pairs", file=sys.stderr)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
        f.write("scene_id,im_id,obj_id,score,R,t,time\n")
        for s, i, o, score, r, t in rows:
            f.write(f"{s},{i},{o},{score:.6f},{' '.join(f'{x:.8f}' for x in r.ravel())},"
                    f"{' '.join(f'{x:.4f}' for x in t)},{image_time.get((s, i), -1):.6f}\n")
    with open(f"{args.out}.failures.json", "w") as f:
        json.dump(failures, f, indent=1)
    ms = [1000 * t for t in times]
    print(f"pairs {len(pairs)}, failures {len(failures)}, "
          f"mean {statistics.mean(ms) if ms else float('nan'):.1f} ms/pair, "
          f"median {statistics.median(ms) if ms else float('nan'):.1f} ms "
          f"(open3d {o3d.__version__}, threads {args.threads or 'all'}); "
          f"wrote {args.out}")
    if args.eval:
        evaluate(args.dataset, args.split, rows, pairs)


if __name__ == "__main__":
    main()
