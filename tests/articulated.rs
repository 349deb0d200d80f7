//! Articulated objects: the joint search on hand-made captures (a hinged box and a drawer ray
//! cast onto a table, with sensor noise), and the synthetic articulated dataset's ground truth.

use glam::{Mat3, Vec3};
use partpose::articulated::{Articulated, Joint, JointKind, Link};
use partpose::dataset::DepthImage;
use partpose::geometry::{rotation_error_rad, Intrinsics, Pose};
use partpose::mesh::Mesh;
use partpose::perception::Observation;
use partpose::pose::joints::{estimate_joints, score_at, JointSearchConfig, LinkMeshes};
use partpose::pose::EstimatorConfig;
use partpose::render::raycast::RayCaster;
use partpose::render::{RenderConfig, Renderer};
use std::path::Path;

mod common;
use common::boxes::{add_box, empty, Noise};

fn boxed(min: Vec3, max: Vec3, colour: Vec3) -> Mesh {
    let mut m = empty();
    add_box(&mut m, min, max, colour);
    m
}

/// A 100 × 60 × 30 mm grey base with a blue end, and a red 8 mm lid hinged along the base's
/// back top edge (about −x: a positive state lifts the front), 0 to 110°.
fn hinged_box() -> Articulated {
    let mut base = boxed(
        Vec3::new(-0.05, -0.03, -0.015),
        Vec3::new(0.03, 0.03, 0.015),
        Vec3::splat(0.6),
    );
    add_box(
        &mut base,
        Vec3::new(0.03, -0.03, -0.015),
        Vec3::new(0.05, 0.03, 0.015),
        Vec3::new(0.1, 0.2, 0.8),
    );
    let lid = boxed(
        Vec3::new(-0.05, -0.06, 0.0),
        Vec3::new(0.05, 0.0, 0.008),
        Vec3::new(0.8, 0.15, 0.1),
    );
    let hinge = Joint {
        name: "hinge".into(),
        kind: JointKind::Revolute,
        parent: 0,
        child: 1,
        origin: Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.03, 0.015)),
        axis: Vec3::NEG_X,
        lower: 0.0,
        upper: 110f32.to_radians(),
    };
    let links = vec![
        Link {
            name: "base".into(),
            mesh: base,
        },
        Link {
            name: "lid".into(),
            mesh: lid,
        },
    ];
    Articulated::new("hinged".into(), links, vec![hinge], Path::new("hinged")).unwrap()
}

/// A 100 × 80 × 60 mm beige cabinet and an orange-fronted drawer sliding out of its front
/// (−y) by up to 60 mm.
fn drawer() -> Articulated {
    let cabinet = boxed(
        Vec3::new(-0.05, -0.04, -0.03),
        Vec3::new(0.05, 0.04, 0.03),
        Vec3::new(0.85, 0.78, 0.6),
    );
    let mut drawer = boxed(
        Vec3::new(-0.045, 0.0, -0.025),
        Vec3::new(0.045, 0.075, 0.02),
        Vec3::splat(0.9),
    );
    add_box(
        &mut drawer,
        Vec3::new(-0.05, -0.006, -0.028),
        Vec3::new(0.05, 0.0, 0.028),
        Vec3::new(0.95, 0.5, 0.1),
    );
    let slide = Joint {
        name: "slide".into(),
        kind: JointKind::Prismatic,
        parent: 0,
        child: 1,
        origin: Pose::new(Mat3::IDENTITY, Vec3::new(0.0, -0.04, 0.0)),
        axis: Vec3::NEG_Y,
        lower: 0.0,
        upper: 0.06,
    };
    let links = vec![
        Link {
            name: "cabinet".into(),
            mesh: cabinet,
        },
        Link {
            name: "drawer".into(),
            mesh: drawer,
        },
    ];
    Articulated::new("drawer".into(), links, vec![slide], Path::new("drawer")).unwrap()
}

struct Capture {
    k: Intrinsics,
    rgb: image::RgbImage,
    depth: DepthImage,
    truth: Pose,
}

/// `model` at state `q` resting on a wooden table (its lowest point on it), 0.45 m from a
/// camera looking down 40° off the table normal from the object's front, ray cast at
/// 320 × 240 with 1 mm depth noise and 1 % colour noise.
fn capture(model: &Articulated, q: &[f32], seed: u64) -> Capture {
    let k = Intrinsics::new(300.0, 300.0, 159.5, 119.5, 320, 240);
    let (mut scene, _) = model.mesh_at(q);
    let lowest = scene
        .positions
        .iter()
        .map(|p| p.z)
        .fold(f32::INFINITY, f32::min);
    let object_triangles = scene.triangles.len();
    let table = boxed(
        Vec3::new(-0.4, -0.4, lowest - 0.01),
        Vec3::new(0.4, 0.4, lowest),
        Vec3::new(0.55, 0.4, 0.25),
    );
    let offset = scene.positions.len() as u32;
    scene.positions.extend(table.positions);
    scene.normals.extend(table.normals);
    scene.colors.extend(table.colors);
    scene
        .triangles
        .extend(table.triangles.iter().map(|t| t.map(|i| i + offset)));
    let labels = (0..scene.triangles.len())
        .map(|t| if t < object_triangles { 1 } else { 2 })
        .collect();
    // Camera in front of the object (−y side), above it, looking at the origin.
    let tilt = Mat3::from_rotation_x(-40f32.to_radians());
    let camera_from_object = Pose::new(
        tilt * Mat3::from_rotation_x(std::f32::consts::PI) * Mat3::from_rotation_z(0.3),
        Vec3::new(0.0, 0.0, 0.45),
    );
    let caster = RayCaster::with_labels(&scene, labels).unwrap();
    let img = caster.cast(&k, &camera_from_object);
    let mut noise = Noise(seed);
    let depth_m = img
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
        let shade = 0.3 + 0.7 * img.normal_camera[i].z.abs();
        px.0 = [c.x, c.y, c.z]
            .map(|v| ((v * shade + 0.01 * noise.normal()).clamp(0.0, 1.0) * 255.0).round() as u8);
    }
    Capture {
        k,
        rgb,
        depth: DepthImage {
            width: k.width,
            height: k.height,
            depth_m,
        },
        truth: camera_from_object,
    }
}

fn renderer() -> Renderer {
    Renderer::new(RenderConfig::default()).expect("a wgpu adapter (lavapipe on CPU machines)")
}

/// Runs the joint search on `model` captured at `q_true`, starting from `start` (the pose
/// stage's estimate made with the model at the reference state 0), on renders.
fn search(
    model: &Articulated,
    q_true: f32,
    start: &Pose,
    seed: u64,
) -> (Capture, Vec<f32>, Vec<Pose>) {
    search_on(model, q_true, start, seed, false)
}

/// As [`search`], drawing the candidates from renders or from the links' viewpoint models.
fn search_on(
    model: &Articulated,
    q_true: f32,
    start: &Pose,
    seed: u64,
    points: bool,
) -> (Capture, Vec<f32>, Vec<Pose>) {
    search_with(
        model,
        q_true,
        start,
        seed,
        points,
        JointSearchConfig::default(),
    )
}

/// As [`search_on`], with the joint search's settings `cfg`.
fn search_with(
    model: &Articulated,
    q_true: f32,
    start: &Pose,
    seed: u64,
    points: bool,
    cfg: JointSearchConfig,
) -> (Capture, Vec<f32>, Vec<Pose>) {
    let c = capture(model, &[q_true], seed);
    let mut r = renderer();
    let view_model = EstimatorConfig::default().view_model;
    let links =
        LinkMeshes::upload(&mut r, model, &[0.0], &cfg, points.then_some(&view_model)).unwrap();
    assert_eq!(links.points.is_some(), points);
    let obs = Observation {
        rgb: &c.rgb,
        depth: &c.depth,
        intrinsics: &c.k,
    };
    let start = c.truth.compose(start);
    let est = estimate_joints(
        &mut r,
        model,
        &links,
        obs,
        &start,
        &[0.0],
        &EstimatorConfig::default().fine_score,
        &cfg,
    )
    .unwrap();
    (c, est.q, est.camera_from_links)
}

fn true_links(model: &Articulated, c: &Capture, q: f32) -> Vec<Pose> {
    model
        .object_from_links(&[q])
        .iter()
        .map(|p| c.truth.compose(p))
        .collect()
}

fn assert_parts_within(est: &[Pose], truth: &[Pose], mm: f32, deg: f32) {
    for (l, (e, t)) in est.iter().zip(truth).enumerate() {
        let dt = (e.translation - t.translation).length() * 1000.0;
        let dr = rotation_error_rad(&e.rotation, &t.rotation).to_degrees();
        assert!(dt < mm && dr < deg, "link {l}: {dt:.2} mm, {dr:.2}°");
    }
}

#[test]
fn the_sweep_finds_a_lid_opened_to_50_degrees_from_the_bases_pose() {
    let model = hinged_box();
    let q = 50f32.to_radians();
    // On renders, and on the links' viewpoint models.
    for (seed, points) in [(1, false), (2, false), (1, true)] {
        // The pose stage got the base right (with the lid closed in its model).
        let (c, est, links) = search_on(&model, q, &Pose::IDENTITY, seed, points);
        let err = (est[0] - q).abs().to_degrees();
        assert!(err < 3.0, "seed {seed}: lid at {:.2}°", est[0].to_degrees());
        assert_parts_within(&links, &true_links(&model, &c, q), 5.0, 3.0);
    }
}

#[test]
fn the_truth_is_scored_as_the_joint_search_scores() {
    // A lid opened to 50°: in the search's crop the true state outscores the closed lid and a
    // lid opened 20° too far, and the search's own score is the same function at its estimate.
    let model = hinged_box();
    let q = 50f32.to_radians();
    let c = capture(&model, &[q], 1);
    let mut r = renderer();
    let cfg = JointSearchConfig::default();
    let links = LinkMeshes::upload(&mut r, &model, &[0.0], &cfg, None).unwrap();
    let obs = Observation {
        rgb: &c.rgb,
        depth: &c.depth,
        intrinsics: &c.k,
    };
    let weights = EstimatorConfig::default().fine_score;
    let mut at = |pose: &Pose, state: f32| {
        score_at(
            &mut r,
            &model,
            &links,
            obs,
            &c.truth,
            pose,
            &[state],
            &weights,
            &cfg,
        )
        .unwrap()
    };
    let truth = at(&c.truth, q);
    let closed = at(&c.truth, 0.0);
    let wider = at(&c.truth, q + 20f32.to_radians());
    assert!(
        truth > closed + 5.0 && truth > wider + 2.0,
        "truth {truth:.1}, closed {closed:.1}, 20° wider {wider:.1}"
    );
    let est = estimate_joints(
        &mut r,
        &model,
        &links,
        obs,
        &c.truth,
        &[0.0],
        &weights,
        &cfg,
    )
    .unwrap();
    let again = score_at(
        &mut r,
        &model,
        &links,
        obs,
        &c.truth,
        &est.camera_from_object,
        &est.q,
        &weights,
        &cfg,
    )
    .unwrap();
    assert!(
        (again - est.score).abs() < 1e-3,
        "search {:.4}, scored again {again:.4}",
        est.score
    );
}

/// The search from `start` finds the hinged box's lid at `q` within 3° and every part
/// within 5 mm and 3°, on renders and on points.
fn assert_lid_found(model: &Articulated, q: f32, start: &Pose, seed: u64) {
    for points in [false, true] {
        let (c, est, links) = search_on(model, q, start, seed, points);
        let err = (est[0] - q).abs().to_degrees();
        assert!(
            err < 3.0,
            "points {points}: lid at {:.2}°",
            est[0].to_degrees()
        );
        assert_parts_within(&links, &true_links(model, &c, q), 5.0, 3.0);
    }
}

#[test]
fn the_joint_refinement_undoes_a_roll_of_the_held_part() {
    // The pose stage, comparing the closed reference model with an opened object, left the
    // base tilted by 0.12 rad about its short axis (across the hinge) and 4 mm off: the
    // refinement's pattern search about the base's own axes takes it back, on renders and on
    // points.
    let model = hinged_box();
    let q = 40f32.to_radians();
    let centre = model.links[0].mesh.bounds().center();
    let roll = Mat3::from_rotation_y(0.12);
    let start = Pose::new(roll, centre - roll * centre + Vec3::new(0.004, 0.0, 0.0));
    assert_lid_found(&model, q, &start, 6);
}

#[test]
fn the_search_recovers_the_base_when_the_pose_stage_matched_the_lid() {
    // Seen from above a nearly closed lid covers the base, and the pose stage's closed model
    // lines up with the lid instead: holding the lid and sweeping the hinge finds the base.
    let model = hinged_box();
    let q = 35f32.to_radians();
    let object_from_lid = |s: f32| model.object_from_links(&[s])[1];
    // The reference model placed so that its (closed) lid sits on the true lid.
    let start = object_from_lid(q).compose(&object_from_lid(0.0).inverse());
    let (c, est, links) = search(&model, q, &start, 3);
    assert!(
        (est[0] - q).abs().to_degrees() < 3.0,
        "lid at {:.2}°",
        est[0].to_degrees()
    );
    assert_parts_within(&links, &true_links(&model, &c, q), 5.0, 3.0);
}

#[test]
fn the_sweep_finds_a_drawer_pulled_out_by_37_mm() {
    let model = drawer();
    // On renders, and on the links' viewpoint models.
    for points in [false, true] {
        let (c, est, links) = search_on(&model, 0.037, &Pose::IDENTITY, 4, points);
        let err_mm = (est[0] - 0.037).abs() * 1000.0;
        assert!(err_mm < 3.0, "drawer at {:.2} mm", est[0] * 1000.0);
        assert_parts_within(&links, &true_links(&model, &c, 0.037), 5.0, 3.0);
    }
}

#[test]
fn a_closed_drawer_stays_closed() {
    let model = drawer();
    let (_, est, _) = search(&model, 0.0, &Pose::IDENTITY, 5);
    assert!(est[0] * 1000.0 < 3.0, "drawer at {:.2} mm", est[0] * 1000.0);
}

/// A tiny articulated set: object `obj_id` in one train view and one test pattern of two
/// views, without noise.
fn tiny_articulated_set(obj_id: u32) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = partpose::synth::SynthConfig {
        articulated: true,
        objects: vec![obj_id],
        noise: false,
        ..Default::default()
    };
    cfg.views.train_patterns = 1;
    cfg.views.train_views = 1;
    cfg.views.test_patterns = 1;
    cfg.views.test_elevations_deg = vec![55.0];
    cfg.views.test_azimuths = 2;
    partpose::synth::synthesize(dir.path(), &cfg, &|_, _| {}).unwrap();
    dir
}

fn mask_iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    inter as f64 / union.max(1) as f64
}

#[test]
fn the_articulated_sets_urdf_and_joint_states_reproduce_its_masks() {
    use partpose::dataset::{bop::MaskKind, Dataset, Split};
    for obj_id in [7, 9] {
        let dir = tiny_articulated_set(obj_id);
        let ds = Dataset::open(dir.path()).unwrap();
        let urdf = ds.urdf_path(obj_id).expect("models/obj_XXXXXX.urdf");
        let model = partpose::articulated::urdf::load(&urdf).unwrap();
        // One test pattern per object: scene id (obj − 1) · 1 + 0 + 1.
        let scene = obj_id;
        let gt = ds.scene_gt(Split::Test, scene).unwrap().unwrap();
        for (im_id, instances) in &gt {
            let g = &instances[0];
            assert_eq!(g.joint_states.len(), 1, "one movable joint");
            let q = model.state_vector(&g.joint_states).unwrap();
            let joint = &model.joints[0];
            assert!(q[0] >= joint.lower && q[0] <= joint.upper, "{q:?}");
            let id = partpose::dataset::ImageId {
                split: Split::Test,
                scene_id: scene,
                im_id: *im_id,
            };
            let k = ds.intrinsics(id).unwrap();
            let (mesh, links) = model.mesh_at(&q);
            let caster = RayCaster::with_labels(&mesh, links).unwrap();
            let img = caster.cast(&k, &g.camera_from_object);
            let visib: Vec<bool> = ds
                .load_mask(id, MaskKind::Visib, 0)
                .unwrap()
                .pixels()
                .map(|p| p.0[0] > 127)
                .collect();
            let rigid: Vec<bool> = ds
                .load_mask(id, MaskKind::Rigid, 0)
                .unwrap()
                .pixels()
                .map(|p| p.0[0] > 127)
                .collect();
            let whole: Vec<bool> = img.depth_m.iter().map(|&z| z > 0.0).collect();
            // The ray cast has no table or distractors in front, so its masks may only exceed
            // the visible ones where something occludes the object.
            let root: Vec<bool> = img
                .label
                .iter()
                .zip(&whole)
                .map(|(&l, &w)| w && l as usize == model.root)
                .collect();
            let (iw, ir) = (mask_iou(&whole, &visib), mask_iou(&root, &rigid));
            assert!(
                iw > 0.9,
                "object {obj_id} image {im_id}: whole-object IoU {iw:.3}"
            );
            assert!(
                ir > 0.85,
                "object {obj_id} image {im_id}: root-link IoU {ir:.3}"
            );
        }
    }
}

/// `estimate --roi rigid-box` on a tiny articulated set, with `config` as its `--config` when
/// given: the output CSV's path (its `.jsonl` beside it).
fn estimate_tiny(dir: &tempfile::TempDir, config: Option<&str>) -> std::path::PathBuf {
    let out = dir.path().join("res/run.csv");
    let mut cmd = common::partpose();
    cmd.args(["estimate", "--roi", "rigid-box", "--quiet", "--jobs", "1"])
        .arg("--dataset")
        .arg(dir.path())
        .arg("--out")
        .arg(&out);
    if let Some(config) = config {
        let path = dir.path().join("config.json");
        std::fs::write(&path, config).unwrap();
        cmd.arg("--config").arg(&path);
    }
    cmd.assert().success();
    out
}

#[test]
fn estimate_writes_joint_states_part_poses_and_the_parts_csv() {
    let dir = tiny_articulated_set(8);
    let out = estimate_tiny(&dir, None);
    let jsonl = std::fs::read_to_string(out.with_extension("jsonl")).unwrap();
    let mut lines = 0;
    for line in jsonl.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["status"], "ok", "{line}");
        let q = v["joint_states"]["drawer_slide"].as_f64().unwrap();
        assert!((0.0..=0.07).contains(&q), "drawer at {q} m");
        let a = &v["articulated"];
        let parts = a["parts"].as_array().unwrap();
        let names: Vec<&str> = parts.iter().map(|p| p["link"].as_str().unwrap()).collect();
        assert_eq!(names, ["cabinet", "drawer"]);
        assert_eq!(parts[1]["part_id"], 802);
        assert!(parts[0]["error"]["rot_err_deg"].as_f64().is_some());
        assert!(a["joint_errors"]["drawer_slide"].as_f64().is_some());
        // The truth scored as the joint search scores, beside its own score.
        assert!(a["score_at_truth"].as_f64().is_some(), "{line}");
        lines += 1;
    }
    assert_eq!(lines, 2);
    let parts_csv = std::fs::read_to_string(dir.path().join("res/run_parts.csv")).unwrap();
    let ids: Vec<&str> = parts_csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap())
        .collect();
    assert_eq!(ids, ["801", "802", "801", "802"]);
}

#[test]
fn an_articulated_objects_keypoint_matches_are_judged_by_the_joint_search() {
    let dir = tiny_articulated_set(7);
    // Every match the transfer finds is in the window and none is accepted on the pose
    // stage's score alone, so several are posed.
    let config = r#"{"keypoints": {"similarity_window": 2.0, "accept_score": null}}"#;
    let out = estimate_tiny(&dir, Some(config));
    let jsonl = std::fs::read_to_string(out.with_extension("jsonl")).unwrap();
    let mut judged = 0;
    for line in jsonl.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let tries = v["keypoint_matches"].as_array().unwrap();
        assert!(tries.len() <= 3, "joints.keypoint_matches is 3: {line}");
        if tries.len() < 2 {
            continue;
        }
        judged += 1;
        // Each posed match's estimate was searched; the line's is the best composite.
        let scores: Vec<f64> = tries
            .iter()
            .map(|t| t["joint_score"].as_f64().expect("a joint score per match"))
            .collect();
        let best = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let score = v["articulated"]["score"].as_f64().unwrap();
        assert!((score - best).abs() < 1e-4, "{score} against {scores:?}");
    }
    assert!(judged > 0, "no pair posed two matches: {jsonl}");
}

/// One term of the final breakdown, per pair, of the tiny articulated set estimated with
/// `config`.
fn final_terms(config: Option<&str>, term: &str) -> Vec<f64> {
    let dir = tiny_articulated_set(8);
    let out = estimate_tiny(&dir, config);
    let jsonl = std::fs::read_to_string(out.with_extension("jsonl")).unwrap();
    jsonl
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["breakdown"][term].as_f64().unwrap()
        })
        .collect()
}

#[test]
fn an_articulated_object_is_scored_without_colour_edges_unless_its_joints_ask() {
    // The rigid objects' fine score weighs colour edges at 4; an articulated one's pose stage
    // compares the reference model, whose moved parts' borders lie where the capture has none.
    let off = final_terms(None, "edges");
    assert_eq!(off.len(), 2);
    assert!(off.iter().all(|&e| e == 0.0), "{off:?}");
    let on = final_terms(Some(r#"{"joints": {"colour_edges": 4.0}}"#), "edges");
    assert!(on.iter().all(|&e| e > 0.0), "{on:?}");
}

#[test]
fn an_articulated_object_takes_its_chroma_floor_from_its_joints() {
    // Rigid objects' fine score counts a pixel as grey below chroma 0.05; an articulated
    // object's keeps 0.1 (`joints.chroma_floor`), whatever the fine score says.
    let default = final_terms(None, "chroma");
    assert_eq!(default.len(), 2);
    let fine = final_terms(Some(r#"{"fine_score": {"chroma_floor": 0.3}}"#), "chroma");
    assert_eq!(
        fine, default,
        "the fine score's floor reached an articulated object"
    );
    let joints = final_terms(Some(r#"{"joints": {"chroma_floor": 0.3}}"#), "chroma");
    assert!(
        joints
            .iter()
            .zip(&default)
            .any(|(a, b)| (a - b).abs() > 1.0),
        "joints.chroma_floor 0.3 left the chroma term as it was: {joints:?} against {default:?}"
    );
}

#[test]
fn info_names_a_broken_urdf_as_a_problem() {
    let dir = tiny_articulated_set(8);
    let urdf = dir.path().join("models/obj_000008.urdf");
    let text = std::fs::read_to_string(&urdf).unwrap();
    std::fs::write(
        &urdf,
        text.replace("type=\"prismatic\"", "type=\"helical\""),
    )
    .unwrap();
    let out = common::partpose()
        .args(["info", "--quick", "--dataset"])
        .arg(dir.path())
        .assert()
        .failure();
    let stdout = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    assert!(
        stdout.contains("[urdf]") && stdout.contains("drawer_slide") && stdout.contains("helical"),
        "{stdout}"
    );
}

#[test]
fn the_polish_walks_the_lid_back_after_the_base_settles() {
    // The pose stage left the base turned by 0.15 rad about the hinge's direction and 10 mm
    // off, which turns the lid with it, so the sweep finds the lid short of its 80°. The base
    // settles in the polish; the lid must then walk back by more than the state refinement's
    // last steps (under 0.5° each): the search as it was left it about 8° short.
    let model = hinged_box();
    let q = 80f32.to_radians();
    let centre = model.links[0].mesh.bounds().center();
    let roll = Mat3::from_rotation_x(-0.15);
    let start = Pose::new(roll, centre - roll * centre + Vec3::new(0.01, 0.0, 0.0));
    assert_lid_found(&model, q, &start, 7);
    // The search as it was: one start, the polish's state steps the refinement's last, no
    // second sweep.
    let before = JointSearchConfig {
        refined_starts: 1,
        polish_state_step: 0.0,
        resweeps: 0,
        ..Default::default()
    };
    let (_, est, _) = search_with(&model, q, &start, 7, true, before);
    let err = (est[0] - q).abs().to_degrees();
    assert!(err > 5.0, "lid at {:.2}° without them", est[0].to_degrees());
}
