//! The likelihood score on hand-made captures (no GPU): a printed box on a table, ray cast with
//! sensor noise, scored through the viewpoint model as the inner loop scores it.

use glam::{Mat3, Vec3};
use partpose::dataset::DepthImage;
use partpose::geometry::{Intrinsics, Pose};
use partpose::mesh::Mesh;
use partpose::pose::score::{score_points, score_points_composite, Sphere};
use partpose::pose::{CropConfig, CropWindow, ObservedCrop, ScoreModel, ScoreWeights, ViewModel};
use partpose::render::raycast::RayCaster;
use partpose::render::RenderConfig;

mod common;
use common::boxes::{add_box, empty, Noise};

/// A 100 × 40 × 30 mm grey box with a red band over its last 20 mm (x from 30 to 50 mm),
/// centred on the origin: turned end to end about z it has the same shape, the band at the
/// other end.
fn printed_box() -> Mesh {
    let mut m = empty();
    let grey = Vec3::splat(0.6);
    add_box(
        &mut m,
        Vec3::new(-0.05, -0.02, -0.015),
        Vec3::new(0.03, 0.02, 0.015),
        grey,
    );
    add_box(
        &mut m,
        Vec3::new(0.03, -0.02, -0.015),
        Vec3::new(0.05, 0.02, 0.015),
        Vec3::new(0.75, 0.1, 0.1),
    );
    m
}

struct Capture {
    k: Intrinsics,
    rgb: image::RgbImage,
    depth: DepthImage,
    mask: Vec<bool>,
    truth: Pose,
}

/// The box lying on a wooden table 0.5 m below a camera looking down at it from 25° off the
/// table normal, ray cast at 320 × 240, depth with σ = 1 mm noise quantised to 0.1 mm, colour
/// with 1 % noise; the mask is the box's pixels.
fn capture(seed: u64) -> Capture {
    let k = Intrinsics::new(300.0, 300.0, 159.5, 119.5, 320, 240);
    let tilt = Mat3::from_rotation_x(25f32.to_radians());
    // Object frame: box centred on the origin, table at z = −15 mm (under the box).
    let world_from_object = Pose::new(Mat3::from_rotation_z(0.4), Vec3::ZERO);
    let camera_from_world = Pose::new(
        tilt * Mat3::from_rotation_x(std::f32::consts::PI),
        Vec3::new(0.0, 0.0, 0.5),
    );
    let truth = camera_from_world.compose(&world_from_object);
    let mut scene = printed_box();
    let mut table = empty();
    add_box(
        &mut table,
        Vec3::new(-0.4, -0.4, -0.025),
        Vec3::new(0.4, 0.4, -0.015),
        Vec3::new(0.55, 0.4, 0.25),
    );
    // The table is fixed in the world; put it in the object frame (the object sits at the
    // world origin, turned about the table normal).
    let object_from_world = world_from_object.inverse();
    for p in &mut table.positions {
        *p = object_from_world.transform_point(*p);
    }
    for n in &mut table.normals {
        *n = object_from_world.transform_vector(*n);
    }
    let base = scene.positions.len() as u32;
    scene.positions.extend(table.positions);
    scene.normals.extend(table.normals);
    scene.colors.extend(table.colors);
    let box_triangles = scene.triangles.len();
    scene
        .triangles
        .extend(table.triangles.iter().map(|t| t.map(|i| i + base)));
    let labels: Vec<u32> = (0..scene.triangles.len())
        .map(|t| if t < box_triangles { 1 } else { 2 })
        .collect();
    let caster = RayCaster::with_labels(&scene, labels).unwrap();
    let img = caster.cast(&k, &truth);
    let mut noise = Noise(seed);
    let depth_m: Vec<f32> = img
        .depth_m
        .iter()
        .map(|&z| {
            if z > 0.0 {
                ((z + 0.001 * noise.normal()) / 1e-4).round() * 1e-4
            } else {
                0.0
            }
        })
        .collect();
    let mut rgb = image::RgbImage::new(k.width, k.height);
    for (i, px) in rgb.pixels_mut().enumerate() {
        let c = img.color[i];
        // Lambert shading from a light at the camera, as the renderer shades.
        let shade = 0.3 + 0.7 * img.normal_camera[i].z.abs();
        px.0 = [c.x, c.y, c.z]
            .map(|v| ((v * shade + 0.01 * noise.normal()).clamp(0.0, 1.0) * 255.0).round() as u8);
    }
    let mask = img.label.iter().map(|&l| l == 1).collect();
    Capture {
        k,
        rgb,
        depth: DepthImage {
            width: k.width,
            height: k.height,
            depth_m,
        },
        mask,
        truth,
    }
}

fn likelihood() -> ScoreWeights {
    ScoreWeights {
        model: ScoreModel::Likelihood,
        ..ScoreWeights::default()
    }
}

fn crop_of(c: &Capture, d: f32, w: &ScoreWeights) -> ObservedCrop {
    let p = c.truth.translation;
    let cfg = CropConfig::default();
    let window = CropWindow::around(&c.k, p, d, cfg.scale, 64).unwrap();
    let mut crop = ObservedCrop::new(&window, &c.k, &c.rgb, &c.depth, Some(&c.mask), &cfg).unwrap();
    crop.anchor_at(p, w.roi_radius_scale * d);
    crop
}

fn model_of(mesh: &Mesh, d: f32) -> ViewModel {
    let cfg = partpose::pose::ViewModelConfig::default();
    let spacing = ViewModel::spacing_for(d, CropConfig::default().scale, 64, &cfg);
    ViewModel::build(
        mesh,
        Vec3::ZERO,
        spacing,
        false,
        &RenderConfig::default(),
        &cfg,
    )
}

fn score(crop: &ObservedCrop, vm: &ViewModel, pose: &Pose, d: f32, w: &ScoreWeights) -> f32 {
    let sphere = Sphere {
        centre: pose.translation,
        radius: w.roi_radius_scale * d,
    };
    score_points(crop, vm, pose, &sphere, usize::MAX, w).score
}

/// The truth turned end to end: half a turn about the box's vertical axis (model z) through
/// its centre, which maps the box's shape onto itself and the band onto the other end.
fn end_to_end(truth: &Pose) -> Pose {
    Pose::new(
        truth.rotation * Mat3::from_rotation_z(std::f32::consts::PI),
        truth.translation,
    )
}

#[test]
fn an_end_to_end_turn_of_a_printed_box_loses_to_the_truth() {
    let mesh = printed_box();
    let d = 0.11; // the box's diagonal, about: the ROI is the whole box
    let vm = model_of(&mesh, d);
    let w = likelihood();
    for seed in 1..4u64 {
        let c = capture(seed);
        let crop = crop_of(&c, d, &w);
        let truth = score(&crop, &vm, &c.truth, d, &w);
        let turned = score(&crop, &vm, &end_to_end(&c.truth), d, &w);
        // A turned pose shifted by a few millimetres fits no better.
        let mut nudged = end_to_end(&c.truth);
        nudged.translation += Vec3::new(0.003, 0.0, 0.0);
        let nudged = score(&crop, &vm, &nudged, d, &w);
        assert!(
            truth > turned + 5.0 && truth > nudged + 5.0,
            "seed {seed}: truth {truth:.1}, turned {turned:.1}, turned and nudged {nudged:.1}"
        );
        // It is the colour that decides: without colour evidence the two tie.
        let mut blind = w.clone();
        blind.likelihood.colour_prior = 0.0;
        let (t, u) = (
            score(&crop, &vm, &c.truth, d, &blind),
            score(&crop, &vm, &end_to_end(&c.truth), d, &blind),
        );
        assert!(
            (t - u).abs() < 2.0,
            "seed {seed}: without colour, truth {t:.1}, turned {u:.1}"
        );
    }
}

/// The weighted score's colour edges (`colour_edges`: 0 in `ScoreWeights::default`, 4 in the
/// estimator's fine score): at the truth the model's band border lands on the capture's;
/// turned end to end it lands on plain grey, where the capture shows no contrast, and the term
/// widens the truth's lead.
#[test]
fn the_band_border_lands_on_the_captures_edge_at_the_truth_only() {
    let mesh = printed_box();
    let d = 0.11;
    let vm = model_of(&mesh, d);
    let plain = ScoreWeights::default();
    let edged = ScoreWeights {
        colour_edges: 1.0,
        ..plain.clone()
    };
    let breakdown = |crop: &ObservedCrop, pose: &Pose, w: &ScoreWeights| {
        let sphere = Sphere {
            centre: pose.translation,
            radius: w.roi_radius_scale * d,
        };
        score_points(crop, &vm, pose, &sphere, usize::MAX, w)
    };
    for seed in 1..4u64 {
        let c = capture(seed);
        let crop = crop_of(&c, d, &edged);
        let turned_pose = end_to_end(&c.truth);
        let (truth, turned) = (
            breakdown(&crop, &c.truth, &edged),
            breakdown(&crop, &turned_pose, &edged),
        );
        assert!(
            truth.edges > 3.0 * truth.edge_miss && truth.edges > 20.0,
            "seed {seed}: at the truth {:.0} on edges, {:.0} missed",
            truth.edges,
            truth.edge_miss
        );
        // Where the turned border crosses the box's creases and outline the capture does show
        // contrast, a few pixels of each crossing.
        assert!(
            turned.edge_miss > 2.0 * turned.edges,
            "seed {seed}: turned {:.0} on edges, {:.0} missed",
            turned.edges,
            turned.edge_miss
        );
        let lead_plain =
            breakdown(&crop, &c.truth, &plain).score - breakdown(&crop, &turned_pose, &plain).score;
        let lead_edged = truth.score - turned.score;
        assert!(
            lead_edged > lead_plain + 0.3,
            "seed {seed}: the truth's lead {lead_edged:.2} with edges, {lead_plain:.2} without"
        );
    }
}

#[test]
fn free_space_costs_more_than_occlusion_and_a_shift_costs_depth() {
    let mesh = printed_box();
    let d = 0.11;
    let vm = model_of(&mesh, d);
    let w = likelihood();
    let c = capture(7);
    let crop = crop_of(&c, d, &w);
    let at = |dz: f32| {
        let mut p = c.truth;
        p.translation += p.translation.normalize() * dz;
        score(&crop, &vm, &p, d, &w)
    };
    let truth = at(0.0);
    // 15 mm towards the camera: the model floats in front of what the sensor sees (free space);
    // 15 mm away: the model is behind the observed surface (as if occluded by it).
    let (front, behind) = (at(-0.015), at(0.015));
    assert!(
        truth > behind && behind > front,
        "truth {truth:.1}, behind {behind:.1}, front {front:.1}"
    );
    // Rising as the pose nears the truth.
    assert!(at(-0.002) > at(-0.006) && at(-0.006) > at(-0.012));
}

#[test]
fn the_crop_measures_the_sensors_depth_noise() {
    // Plane at 0.6 m, σ = 1.5 mm; the box (an edge in the crop) does not spoil the median.
    let c = capture(11);
    let k = c.k;
    let mut noise = Noise(5);
    let depth_m: Vec<f32> = (0..k.width * k.height)
        .map(|_| ((0.6 + 0.0015 * noise.normal()) / 1e-4).round() * 1e-4)
        .collect();
    let depth = DepthImage {
        width: k.width,
        height: k.height,
        depth_m,
    };
    let cfg = CropConfig::default();
    let window = CropWindow::around(&k, Vec3::new(0.0, 0.0, 0.6), 0.1, cfg.scale, 64).unwrap();
    let crop = ObservedCrop::new(&window, &k, &c.rgb, &depth, None, &cfg).unwrap();
    let s = crop.stats();
    assert!(
        (s.noise_m - 0.0015).abs() < 0.0003,
        "measured σ {:.2} mm, made 1.5 mm",
        s.noise_m * 1000.0
    );
    // σ grows as z²: twice as far, four times the noise.
    assert!((s.depth_sigma(1.2) / s.depth_sigma(0.6) - 4.0).abs() < 1e-3);
    // The capture's own noise (σ = 1 mm on the box and the table).
    let crop = crop_of(&c, 0.11, &likelihood());
    assert!(
        (crop.stats().noise_m - 0.001).abs() < 0.0003,
        "measured σ {:.2} mm, made 1 mm",
        crop.stats().noise_m * 1000.0
    );
}

/// The polish's two optimisers (the score-driven search and argmin's Nelder–Mead) both climb
/// from a pose 0.12 rad and 6.7 mm off back to within 2 mm of the truth and 0.08 rad (weighted
/// score) or 0.03 rad (likelihood).
#[test]
fn both_polish_solvers_climb_back_to_the_truth() {
    use partpose::pose::refine::{
        local_search, nelder_mead, Hypothesis, PolishSolver, RefineConfig, RefineContext, Surface,
    };
    let mesh = printed_box();
    let d = 0.11;
    let vm = model_of(&mesh, d);
    let c = capture(3);
    let mut renderer = partpose::render::Renderer::new(RenderConfig::default()).unwrap();
    for w in [ScoreWeights::default(), likelihood()] {
        let crop = crop_of(&c, d, &w);
        let ctx = RefineContext {
            obs: &crop,
            surface: Surface::Points(&vm),
            roi_centre_model: Vec3::ZERO,
            radius_m: w.roi_radius_scale * d,
            weights: &w,
            every_point: false,
        };
        let mut start = c.truth;
        start.rotation =
            Mat3::from_axis_angle(Vec3::new(1.0, 1.0, 0.0).normalize(), 0.12) * start.rotation;
        start.translation += Vec3::new(0.006, -0.003, 0.0);
        for solver in [PolishSolver::Search, PolishSolver::NelderMead] {
            let cfg = RefineConfig {
                search_rounds: 10,
                polish_solver: solver,
                ..RefineConfig::default()
            };
            let mut hyps = vec![Hypothesis {
                pose: start,
                score: ctx.score_all(&mut renderer, &[start]).unwrap()[0],
                step_rad: 0.5 * cfg.search_step_rad,
            }];
            let before = hyps[0].score.score;
            match solver {
                PolishSolver::Search => local_search(&mut renderer, &ctx, &mut hyps, &cfg),
                PolishSolver::NelderMead => nelder_mead(&mut renderer, &ctx, &mut hyps, &cfg),
            }
            .unwrap();
            let h = &hyps[0];
            let t_mm = (h.pose.translation - c.truth.translation).length() * 1000.0;
            let r = partpose::geometry::rotation_error_rad(&h.pose.rotation, &c.truth.rotation);
            // The likelihood's depth term is as sharp as the sensor and the search's resolution
            // (σ of a few mm); the weighted one is flat within its 8 mm band.
            let max_rad = if w.model == ScoreModel::Likelihood {
                0.03
            } else {
                0.08
            };
            assert!(
                h.score.score > before && t_mm < 2.0 && r < max_rad,
                "{:?} {solver:?}: score {before:.1} → {:.1}, {t_mm:.1} mm, {r:.3} rad off",
                w.model,
                h.score.score
            );
        }
    }
}

/// The composite score of several parts (an articulated object's links): the printed box as
/// two parts (its grey body and its red band) scores as the whole box does, and a second box
/// hidden behind the first adds next to nothing, since only the nearest surface in a pixel
/// counts, whichever part it belongs to.
#[test]
fn parts_scored_together_occlude_each_other_as_one_surface() {
    let d = 0.11;
    let w = ScoreWeights::default();
    let whole = model_of(&printed_box(), d);
    let mut body = empty();
    add_box(
        &mut body,
        Vec3::new(-0.05, -0.02, -0.015),
        Vec3::new(0.03, 0.02, 0.015),
        Vec3::splat(0.6),
    );
    let mut band = empty();
    add_box(
        &mut band,
        Vec3::new(0.03, -0.02, -0.015),
        Vec3::new(0.05, 0.02, 0.015),
        Vec3::new(0.75, 0.1, 0.1),
    );
    let (body, band) = (model_of(&body, d), model_of(&band, d));
    let c = capture(2);
    let crop = crop_of(&c, d, &w);
    // A sphere holding both the box and the copy behind it.
    let sphere = Sphere {
        centre: c.truth.translation,
        radius: 0.15,
    };
    let one = score_points_composite(&crop, &[(&whole, c.truth)], &sphere, usize::MAX, &w);
    let two = score_points_composite(
        &crop,
        &[(&body, c.truth), (&band, c.truth)],
        &sphere,
        usize::MAX,
        &w,
    );
    assert!(one.rendered > 500.0, "the box covers {} px", one.rendered);
    for (name, a, b) in [
        ("covered area", one.rendered, two.rendered),
        ("depth agreement", one.depth, two.depth),
        ("colour agreement", one.colour, two.colour),
    ] {
        assert!(
            (a - b).abs() < 0.05 * a,
            "{name}: whole box {a:.0}, two parts {b:.0}"
        );
    }
    // The same box 30 mm further along the line of sight: on its own it covers most of the
    // box's area; behind the box, next to none.
    let mut behind = c.truth;
    behind.translation *= 1.0 + 0.03 / c.truth.translation.length();
    let alone = score_points_composite(&crop, &[(&whole, behind)], &sphere, usize::MAX, &w);
    let both = score_points_composite(
        &crop,
        &[(&whole, c.truth), (&whole, behind)],
        &sphere,
        usize::MAX,
        &w,
    );
    assert!(
        alone.rendered > 0.7 * one.rendered,
        "the copy alone covers {:.0} px against {:.0}",
        alone.rendered,
        one.rendered
    );
    assert!(
        both.rendered < 1.1 * one.rendered && (both.depth - one.depth).abs() < 0.05 * one.depth,
        "behind the box the copy adds {:.0} px and {:.0} of depth agreement",
        both.rendered - one.rendered,
        both.depth - one.depth
    );
}
