//! The sparse viewpoint model against the GPU renderer: the points a viewpoint sees lie on the
//! rendered surface, its splats cover what the renderer covers at the depth it renders, and
//! the score of a hypothesis is about the same on both.

mod common;

use glam::{Mat3, Vec3};
use partpose::geometry::{rotation_looking_along, Intrinsics, Pose};
use partpose::pose::viewmodel::{ViewModel, ViewModelConfig};
use partpose::render::{RenderConfig, RenderOptions, Renderer, View};

/// A camera `dist` metres from the mesh's centre, looking at it from direction `from`.
fn looking_from(centre: Vec3, from: Vec3, dist: f32) -> Pose {
    let eye = centre + from.normalize() * dist;
    // Camera axes in the model frame: z towards the centre.
    let r_model_from_camera: Mat3 = rotation_looking_along(centre - eye, Vec3::Z);
    let r = r_model_from_camera.transpose();
    Pose::new(r, -(r * eye))
}

fn tile(k_full: &Intrinsics, pose: &Pose, centre: Vec3, side_m: f32, px: u32) -> Intrinsics {
    let c = pose.transform_point(centre);
    let uv = k_full.project(c).unwrap();
    k_full.square_window(uv, side_m * k_full.fx / c.z, px)
}

/// The GPU's depth of `mesh` at `pose` in a tile of intrinsics `k`, and the view.
fn gpu_depth(
    renderer: &mut Renderer,
    mesh: &partpose::render::GpuMesh,
    pose: Pose,
    k: Intrinsics,
) -> (View, partpose::render::Renders) {
    let view = View {
        camera_from_object: pose,
        intrinsics: k,
    };
    let gpu = renderer
        .render(mesh, &[view], RenderOptions::depth_only())
        .unwrap();
    (view, gpu)
}

struct Comparison {
    /// Pixels both cover, and where only one does.
    both: usize,
    only_gpu: usize,
    only_points: usize,
    /// Median and 95th percentile |depth difference| over `both` (metres).
    median_m: f32,
    p95_m: f32,
}

fn compare(gpu: &[f32], points: &[f32]) -> Comparison {
    let mut diffs = Vec::new();
    let (mut only_gpu, mut only_points) = (0, 0);
    for (a, b) in gpu.iter().zip(points) {
        match (*a > 0.0, *b > 0.0) {
            (true, true) => diffs.push((a - b).abs()),
            (true, false) => only_gpu += 1,
            (false, true) => only_points += 1,
            _ => {}
        }
    }
    diffs.sort_by(f32::total_cmp);
    let at = |q: f32| diffs[((diffs.len() - 1) as f32 * q) as usize];
    Comparison {
        both: diffs.len(),
        only_gpu,
        only_points,
        median_m: at(0.5),
        p95_m: at(0.95),
    }
}

#[test]
fn splatted_viewpoint_points_match_the_rendered_depth_of_every_demo_object() {
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let k_full = Intrinsics::new(612.0, 612.0, 320.0, 240.0, 640, 480);
    for obj_id in 1..=6 {
        let demo = partpose::synth::objects::scanned(obj_id).unwrap();
        let mesh = &demo.mesh;
        let bounds = mesh.bounds();
        let centre = demo.rigid_center;
        let d = 2.0 * demo.rigid_half_size.length();
        let part = mesh.within_sphere(centre, 0.75 * d);
        let cfg = ViewModelConfig::default();
        let spacing = ViewModel::spacing_for(d, 1.2, 96, &cfg);
        let vm = ViewModel::build(&part, centre, spacing, true, renderer.config(), &cfg);
        let gpu_mesh = renderer.upload(&part).unwrap();
        let directions = [
            Vec3::new(0.3, -0.5, 0.8),
            Vec3::new(-0.7, 0.2, 0.4),
            Vec3::new(0.1, 0.9, -0.3),
        ];
        for dir in directions {
            let pose = looking_from(centre, dir, 0.6);
            let k = tile(&k_full, &pose, centre, 1.2 * d, 96);
            let (view, gpu) = gpu_depth(&mut renderer, &gpu_mesh, pose, k);
            let splat = vm.render(&[view], false);
            let c = compare(gpu.depth_m(0), splat.depth_m(0));
            let covered = c.both + c.only_gpu;
            assert!(covered > 500, "object {obj_id}: only {covered} px rendered");
            // Splats grow the silhouette by up to their radius (~1 px) and may leave a stray
            // pixel uncovered; anything more is a visibility or sampling error.
            assert!(
                (c.only_gpu as f32) < 0.02 * covered as f32,
                "object {obj_id} from {dir}: {} of {covered} rendered px not covered",
                c.only_gpu
            );
            assert!(
                (c.only_points as f32) < 0.12 * covered as f32,
                "object {obj_id} from {dir}: {} px covered beyond the render ({covered})",
                c.only_points
            );
            assert!(
                c.median_m < 0.1 * spacing + 1e-4 && c.p95_m < 3.0 * spacing,
                "object {obj_id} from {dir}: depth differs by median {:.2} mm, p95 {:.2} mm \
                 (spacing {:.2} mm)",
                c.median_m * 1e3,
                c.p95_m * 1e3,
                spacing * 1e3
            );
            eprintln!(
                "object {obj_id}: {} points, {} px both, {} gpu only, {} points only, median {:.3} mm, p95 {:.3} mm, bounds {:?}",
                vm.points.len(),
                c.both,
                c.only_gpu,
                c.only_points,
                c.median_m * 1e3,
                c.p95_m * 1e3,
                bounds.size
            );
        }
    }
}

/// The same hypotheses scored on GPU renders of the full (cropped) mesh and by the viewpoint
/// model's points, on synthetic captures: the scores agree within 15 % of their spread, keep
/// their order, and the truth wins on both.
#[test]
fn cpu_and_gpu_scoring_agree_on_the_same_hypotheses() {
    use partpose::dataset::{Dataset, MaskKind, Split};
    use partpose::mesh::Mesh;
    use partpose::perception::Observation;
    use partpose::pose::refine::{RefineContext, Surface};
    use partpose::pose::{
        self, Anchor, EstimatorConfig, InnerLoop, ObjectModel, ScoreModel, ScoreWeights,
    };
    use partpose::roi::RoiParams;

    let dir = common_small();
    let ds = Dataset::open(dir.path()).unwrap();
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let cfg = EstimatorConfig {
        inner_loop: InnerLoop::Points,
        ..EstimatorConfig::default()
    };
    let mut compared = 0;
    let mut edge_sums = Vec::new();
    for obj_id in [2u32, 3] {
        let mesh = Mesh::load(&ds.model_path(obj_id).unwrap()).unwrap();
        let demo = partpose::synth::objects::scanned(obj_id).unwrap();
        let bounds = ds.model(obj_id).unwrap().bounds;
        let roi = RoiParams::from_centre_diameter(
            &bounds,
            demo.rigid_center,
            2.0 * demo.rigid_half_size.length(),
        );
        let model =
            ObjectModel::for_roi(&mut renderer, obj_id, &mesh, Some(&roi), None, &cfg).unwrap();
        let points = model.points.clone().expect("a viewpoint model");
        for id in ds.images(Split::Test, None).unwrap() {
            let gt = ds.scene_gt(id.split, id.scene_id).unwrap().unwrap();
            let Some(index) = gt[&id.im_id].iter().position(|g| g.obj_id == obj_id) else {
                continue;
            };
            let truth = gt[&id.im_id][index].camera_from_object;
            let rgb = ds.load_rgb(id).unwrap();
            let depth = ds.load_depth(id).unwrap();
            let k = ds.intrinsics(id).unwrap();
            let obs = Observation {
                rgb: &rgb,
                depth: &depth,
                intrinsics: &k,
            };
            let m = ds.load_mask(id, MaskKind::Rigid, index).unwrap();
            let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
            let p = partpose::roi::position(&mask, &depth, &k, &Default::default())
                .unwrap()
                .p_camera;
            let anchor = Anchor {
                p_camera: p,
                mask: Some(&mask),
            };
            let crop = pose::fine_crop(obs, &anchor, &roi, &bounds, &cfg).unwrap();
            let d = roi.diameter(&bounds);
            let o = roi.centre(&bounds);
            // The truth, small and large turns about the ROI centre, and a shift.
            let turn = |axis: Vec3, angle: f32| {
                let r = Mat3::from_axis_angle(axis.normalize(), angle);
                let c = truth.transform_point(o);
                Pose::new(r * truth.rotation, r * (truth.translation - c) + c)
            };
            let mut shifted = truth;
            shifted.translation += Vec3::new(0.1 * d, 0.0, 0.0);
            let hyps = vec![
                truth,
                turn(Vec3::Z, 0.15),
                turn(Vec3::X, 0.4),
                turn(Vec3::new(1.0, 1.0, 0.0), std::f32::consts::PI),
                shifted,
            ];
            // Both scores: the weighted one (the default), without and with the colour edges
            // (the fine score's default weighs them at 4), and the likelihood.
            for (score_model, colour_edges) in [
                (ScoreModel::Weighted, 0.0),
                (ScoreModel::Weighted, 1.0),
                (ScoreModel::Likelihood, 0.0),
            ] {
                let weights = &ScoreWeights {
                    model: score_model,
                    colour_edges,
                    ..cfg.fine_score.clone()
                };
                let context = |surface| RefineContext {
                    obs: &crop,
                    surface,
                    roi_centre_model: o,
                    radius_m: cfg.fine_score.roi_radius_scale * d,
                    weights,
                    every_point: false,
                };
                let gpu = context(Surface::Mesh(&model.full))
                    .score_all(&mut renderer, &hyps)
                    .unwrap();
                let cpu = context(Surface::Points(&points))
                    .score_all(&mut renderer, &hyps)
                    .unwrap();
                if colour_edges > 0.0 {
                    // The print's borders at the truth: both paths find them, in about the
                    // same amount (one is a band of rendered pixels, the other of points).
                    edge_sums.push((gpu[0].edges, cpu[0].edges));
                    assert!(
                        gpu[0].edges >= 2.0 * gpu[0].edge_miss,
                        "object {obj_id} {id:?}: the truth's edges {:.0} against {:.0} missed",
                        gpu[0].edges,
                        gpu[0].edge_miss
                    );
                }
                let spread = gpu.iter().map(|s| s.score).fold(f32::MIN, f32::max)
                    - gpu.iter().map(|s| s.score).fold(f32::MAX, f32::min);
                // Not closer than ~15 %: 1000 random points carry ~3 % sampling error, the GPU draws the cropped mesh two-sided and so shows its
                // inside through the cut, where the points of a consistently wound mesh are culled
                // as back faces; and splat-free sums miss the renderer's one-pixel colour blur.
                for (i, (g, c)) in gpu.iter().zip(&cpu).enumerate() {
                    assert!(
                        (g.score - c.score).abs() <= 0.15 * spread.max(1.0),
                        "{score_model:?}: object {obj_id} {id:?} hypothesis {i}: GPU {:.2}, points {:.2} (spread {spread:.2})",
                        g.score,
                        c.score
                    );
                }
                // Hypotheses the GPU tells apart by more than the scores' own tolerance (15 %
                // of the spread) are ordered the same way by the points. (At a tenth, with the
                // fine score's chroma floor at 0.05 since 2026-12-24, object 3's shift and half
                // turn in test scene 6 image 1 were 10.5 % apart on the GPU, 0.43 against
                // −3.50, and −3.63 against −1.98 on the points: each within its tolerance.)
                for a in 0..hyps.len() {
                    for b in 0..hyps.len() {
                        if gpu[a].score > gpu[b].score + 0.15 * spread {
                            assert!(
                                cpu[a].score > cpu[b].score,
                                "{score_model:?}: object {obj_id} {id:?}: hypotheses {a} and {b} swap on points: GPU {:.2} {:.2}, points {:.2} {:.2} (spread {spread:.2})", gpu[a].score, gpu[b].score, cpu[a].score, cpu[b].score
                            );
                        }
                    }
                }
                let best = |s: &[partpose::pose::ScoreBreakdown]| {
                    (0..s.len())
                        .max_by(|&a, &b| s[a].score.total_cmp(&s[b].score))
                        .unwrap()
                };
                assert_eq!(
                    best(&gpu),
                    0,
                    "{score_model:?}: object {obj_id} {id:?}: GPU prefers a wrong pose"
                );
                assert_eq!(
                    best(&cpu),
                    0,
                    "{score_model:?}: object {obj_id} {id:?}: points prefer a wrong pose"
                );
            }
            compared += 1;
        }
    }
    assert!(compared >= 6, "only {compared} images compared");
    let (gpu, cpu): (f32, f32) = edge_sums
        .iter()
        .fold((0.0, 0.0), |(a, b), (g, c)| (a + g, b + c));
    assert!(
        gpu > 0.0 && (cpu / gpu - 1.0).abs() < 0.35,
        "edges at the truth: GPU {gpu:.0}, points {cpu:.0}"
    );
}

fn common_small() -> tempfile::TempDir {
    common::small_dataset(&[2, 3], 2, 2, true)
}

/// What a viewpoint lists as visible lies on the GPU-rendered surface seen from that
/// viewpoint; what it leaves out (and faces the camera) lies behind it.
#[test]
fn points_visible_from_a_viewpoint_lie_on_its_rendered_depth() {
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let k_full = Intrinsics::new(612.0, 612.0, 320.0, 240.0, 640, 480);
    for obj_id in [1u32, 3, 6] {
        let demo = partpose::synth::objects::scanned(obj_id).unwrap();
        let centre = demo.rigid_center;
        let d = 2.0 * demo.rigid_half_size.length();
        // The whole mesh: its flexible part hides some of the rigid part from some sides.
        let mesh = &demo.mesh;
        let cfg = ViewModelConfig {
            viewpoints: 200,
            ..ViewModelConfig::default()
        };
        let spacing = ViewModel::spacing_for(d, 1.2, 96, &cfg);
        let vm = ViewModel::build(mesh, centre, spacing, true, renderer.config(), &cfg);
        let gpu_mesh = renderer.upload(mesh).unwrap();
        let (mut on, mut off, mut hidden_behind, mut hidden) = (0usize, 0usize, 0usize, 0usize);
        for v in (0..vm.viewpoints.len()).step_by(20) {
            let pose = looking_from(centre, vm.viewpoints[v], 0.8);
            let k = tile(&k_full, &pose, centre, 3.0 * d, 160);
            let (_, gpu) = gpu_depth(&mut renderer, &gpu_mesh, pose, k);
            let listed: std::collections::HashSet<u32> =
                vm.visible_from(v).iter().copied().collect();
            for (i, x) in vm.points.iter().enumerate() {
                let q = pose.transform_point(*x);
                let Some(uv) = k.project(q) else { continue };
                let (u, w) = (uv.x.round(), uv.y.round());
                if u < 0.0 || w < 0.0 || u >= k.width as f32 || w >= k.height as f32 {
                    continue;
                }
                let z = gpu.depth_at(0, u as u32, w as u32);
                if z <= 0.0 {
                    continue;
                }
                // The rendered depth is the nearest pixel centre's, up to 0.71 px away: on a face
                // at angle θ to the view ray that moves it by 0.71 px · tan θ. Faces seen almost
                // edge-on (tan θ > 4, 76°) cannot be checked this way.
                let n = pose.rotation * vm.normals[i];
                let cos = n.dot(q.normalize()).abs().max(1e-3);
                let tan = (1.0 - cos * cos).sqrt() / cos;
                if tan > 4.0 {
                    continue;
                }
                let pixel_m = q.z / k.fx;
                let tolerance = 2.0 * spacing + 0.71 * pixel_m * tan + 0.001;
                if listed.contains(&(i as u32)) {
                    if (q.z - z).abs() <= tolerance {
                        on += 1;
                    } else {
                        off += 1;
                    }
                } else if (pose.rotation * vm.normals[i]).dot(q) < 0.0 {
                    hidden += 1;
                    if q.z > z + tolerance {
                        hidden_behind += 1;
                    }
                }
            }
        }
        assert!(
            on > 10_000,
            "object {obj_id}: only {on} visible points checked"
        );
        assert!(
            (off as f32) < 0.03 * on as f32,
            "object {obj_id}: {off} of {} listed points are off the rendered surface",
            on + off
        );
        // Left out though on the surface: a hole in the splats.
        let missed = hidden - hidden_behind;
        assert!(
            (missed as f32) < 0.05 * on as f32,
            "object {obj_id}: {missed} front-facing points on the rendered surface are left out ({on} listed)"
        );
        if obj_id == 1 {
            // The pouch hides much of its cap from below: the z-buffer must leave those out.
            assert!(
                hidden_behind > 1000,
                "object 1: only {hidden_behind} hidden points left out"
            );
        }
    }
}

/// The visibility cache: a second model of the same mesh reads what the first wrote and sees
/// exactly the same points from every viewpoint; a changed mesh (one vertex moved by a
/// millimetre) gets another file instead of the stale one; a file cut short is rebuilt.
#[test]
fn the_visibility_cache_round_trips_and_invalidates_when_the_mesh_changes() {
    use partpose::pose::viewmodel::CacheUse;
    let renderer_cfg = RenderConfig::default();
    let demo = partpose::synth::objects::scanned(1).unwrap();
    let centre = demo.rigid_center;
    let d = 2.0 * demo.rigid_half_size.length();
    let part = demo.mesh.within_sphere(centre, 0.75 * d);
    let cfg = ViewModelConfig {
        viewpoints: 120,
        ..ViewModelConfig::default()
    };
    let spacing = ViewModel::spacing_for(d, 1.2, 96, &cfg);
    let build = |mesh: &partpose::mesh::Mesh| {
        ViewModel::build(mesh, centre, spacing, true, &renderer_cfg, &cfg)
    };
    let dir = tempfile::tempdir().unwrap();

    let first = build(&part);
    let CacheUse::Built(path) = first.use_cache(dir.path()).unwrap() else {
        panic!("an empty cache folder must be built into");
    };
    assert!(path.exists(), "{} was not written", path.display());
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o644, "a shared cache must be readable by others");
    }
    let second = build(&part);
    assert_eq!(
        second.use_cache(dir.path()).unwrap(),
        CacheUse::Loaded(path.clone())
    );
    let fresh = build(&part);
    for v in 0..cfg.viewpoints {
        assert_eq!(
            second.visible_from(v),
            fresh.visible_from(v),
            "viewpoint {v}"
        );
    }
    let seeing = (0..cfg.viewpoints)
        .filter(|&v| fresh.visible_from(v).len() > 100)
        .count();
    assert_eq!(seeing, cfg.viewpoints, "every viewpoint sees the part");

    // The same mesh with one vertex moved: another key, so the old file is not used.
    let mut moved = part.clone();
    moved.positions[0] += Vec3::new(0.001, 0.0, 0.0);
    let changed = build(&moved);
    assert_ne!(changed.visibility_key(), first.visibility_key());
    match changed.use_cache(dir.path()).unwrap() {
        CacheUse::Built(p) => assert_ne!(p, path),
        other => panic!("a changed mesh must not read the old cache: {other:?}"),
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);

    // Settings are in the key too: fewer viewpoints, another file.
    let fewer = ViewModel::build(
        &part,
        centre,
        spacing,
        true,
        &renderer_cfg,
        &ViewModelConfig {
            viewpoints: 60,
            ..cfg.clone()
        },
    );
    assert_ne!(fewer.visibility_key(), first.visibility_key());

    // A file cut short is replaced, and what it then holds is right.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let third = build(&part);
    assert_eq!(
        third.use_cache(dir.path()).unwrap(),
        CacheUse::Replaced(path.clone())
    );
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
}

/// The nearest viewpoint found by the lattice's y-ordered scan is the one a full scan finds.
#[test]
fn nearest_viewpoint_is_the_brute_force_nearest() {
    let demo = partpose::synth::objects::scanned(2).unwrap();
    let centre = demo.rigid_center;
    let d = 2.0 * demo.rigid_half_size.length();
    let part = demo.mesh.within_sphere(centre, 0.75 * d);
    for viewpoints in [1usize, 7, 1000] {
        let cfg = ViewModelConfig {
            viewpoints,
            ..ViewModelConfig::default()
        };
        let spacing = ViewModel::spacing_for(d, 1.2, 96, &cfg);
        let vm = ViewModel::build(&part, centre, spacing, true, &RenderConfig::default(), &cfg);
        let mut state = 12345u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        for _ in 0..3000 {
            let dir = Vec3::new(next(), next(), next());
            let d = dir.normalize_or_zero();
            let brute = (0..vm.viewpoints.len())
                .max_by(|&a, &b| vm.viewpoints[a].dot(d).total_cmp(&vm.viewpoints[b].dot(d)))
                .unwrap();
            let found = vm.nearest_viewpoint(dir);
            assert!(
                vm.viewpoints[found].dot(d) >= vm.viewpoints[brute].dot(d),
                "{viewpoints} viewpoints, direction {dir}: found {found}, nearest {brute}"
            );
        }
    }
}

/// A visibility cache that cannot be written is a warning, not a failure: with
/// `--log-format json` it arrives as a JSON `warning` event (every stderr line stays JSON),
/// the pair's results line records it, and the estimate is made.
#[test]
fn an_unwritable_view_cache_is_a_json_warning_and_the_estimate_is_made() {
    let data = common::small_dataset(&[3], 1, 1, false);
    let dir = tempfile::tempdir().unwrap();
    // A cache folder inside a regular file cannot be created, even by root.
    let blocker = dir.path().join("not-a-folder");
    std::fs::write(&blocker, b"x").unwrap();
    let out = common::partpose()
        .args(["estimate", "--quiet", "--obj-id", "3", "--roi", "rigid-box"])
        .args(["--log-format", "json", "--dataset"])
        .arg(data.path())
        .arg("--view-cache")
        .arg(blocker.join("cache"))
        .arg("--out")
        .arg(dir.path().join("r.csv"))
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events: Vec<serde_json::Value> = stderr
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    let warning = events
        .iter()
        .find(|e| e["event"] == "warning")
        .unwrap_or_else(|| panic!("no warning event: {stderr}"));
    let text = warning["text"].as_str().unwrap();
    assert!(text.contains("not-a-folder"), "{text}");
    let jsonl = std::fs::read_to_string(dir.path().join("r.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.iter().all(|l| l["status"] == "ok"), "{jsonl}");
    assert!(
        lines
            .iter()
            .any(|l| l["warnings"][0].as_str() == Some(text)),
        "{jsonl}"
    );
}

/// `bench estimate` with two inner loops runs the same pairs with each, reports one stage
/// table and one tools' row per inner loop, and names the one this adapter runs faster at
/// the most successes.
#[test]
fn the_bench_compares_the_inner_loops_on_this_adapter() {
    let data = common::small_dataset(&[3], 1, 2, false);
    let out = common::partpose()
        .args([
            "bench",
            "estimate",
            "--roi",
            "rigid-box",
            "--json",
            "--no-view-cache",
        ])
        .args([
            "--inner-loop",
            "points",
            "--inner-loop",
            "render",
            "--dataset",
        ])
        .arg(data.path())
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let runs = report["runs"].as_array().unwrap();
    let names: Vec<&str> = runs
        .iter()
        .map(|r| r["inner_loop"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["points", "render"]);
    let tools: Vec<&str> = report["tools"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["tool"].as_str().unwrap())
        .collect();
    assert_eq!(tools, ["partpose/points", "partpose/render"]);
    let pose_ms = |run: &serde_json::Value| {
        run["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["stage"] == "pose total")
            .unwrap()["mean_ms"]
            .as_f64()
            .unwrap()
    };
    assert!(pose_ms(&runs[0]) > 0.0 && pose_ms(&runs[1]) > 0.0);
    let choice = report["choice"].as_str().unwrap();
    assert!(
        choice.contains("`points`") || choice.contains("`render`"),
        "{choice}"
    );
}
