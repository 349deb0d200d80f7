//! The pose back end on the synthetic demo data: estimates from the ground-truth rigid mask's
//! ROI position, success rates per method, and the estimate job's outputs.

mod common;

use partpose::dataset::{Dataset, ImageId, MaskKind, Split};
use partpose::geometry::{rotation_error_rad, Pose};
use partpose::mesh::Mesh;
use partpose::perception::Observation;
use partpose::pose::{self, Anchor, EstimatorConfig, ObjectModel};
use partpose::render::{RenderConfig, Renderer};
use partpose::roi::RoiParams;
use std::path::{Path, PathBuf};

/// `PARTPOSE_DEMO` when set (a full `partpose synth` output); otherwise a small synthesis of
/// objects 2 and 3 (5 test patterns × 3 views), made once per test process.
fn demo_root() -> Option<PathBuf> {
    if let Ok(root) = std::env::var("PARTPOSE_DEMO") {
        return Some(PathBuf::from(root));
    }
    static SMALL: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    let dir = SMALL.get_or_init(|| common::small_dataset(&[2, 3], 5, 3, true));
    Some(dir.path().to_path_buf())
}

fn rigid_roi(ds: &Dataset, obj_id: u32) -> RoiParams {
    let demo = partpose::synth::objects::scanned(obj_id).unwrap();
    RoiParams::from_centre_diameter(
        &ds.model(obj_id).unwrap().bounds,
        demo.rigid_center,
        2.0 * demo.rigid_half_size.length(),
    )
}

struct Case {
    t_err_m: f32,
    r_err_rad: f32,
    gt_score: f32,
    score: f32,
    coarse_best_rad: f32,
    refined_best_rad: f32,
    ms: f64,
    times: pose::PoseTimes,
    /// (rotation error, translation error mm, score) of every refined candidate.
    candidates: Vec<(f32, f32, f32)>,
    /// The estimate's relative rotation to the truth in the model frame (axis·angle) and the
    /// smallest rotation error among its box turns.
    relative: glam::Vec3,
    turned_best_rad: f32,
    est_terms: pose::ScoreBreakdown,
    gt_terms: pose::ScoreBreakdown,
}

fn run_case(
    ds: &Dataset,
    renderer: &mut Renderer,
    model: &ObjectModel,
    id: ImageId,
    roi: &RoiParams,
    cfg: &EstimatorConfig,
) -> Case {
    let gt = ds.scene_gt(id.split, id.scene_id).unwrap().unwrap();
    let list = &gt[&id.im_id];
    let index = list.iter().position(|g| g.obj_id == model.obj_id).unwrap();
    let gt_pose: Pose = list[index].camera_from_object;
    let rgb = ds.load_rgb(id).unwrap();
    let depth = ds.load_depth(id).unwrap();
    let k = ds.intrinsics(id).unwrap();
    let obs = Observation {
        rgb: &rgb,
        depth: &depth,
        intrinsics: &k,
    };
    // Diagnostics: PARTPOSE_PERCEIVE takes the anchor from the built-in perception instead of
    // the ground-truth rigid mask.
    let (mask, p_camera) = if std::env::var("PARTPOSE_PERCEIVE").is_ok() {
        let mut features = partpose::features::BuiltinFeatures::default();
        let mut segmenter = partpose::segment::RegionGrowing::default();
        let reference =
            partpose::perception::load_reference(ds, model.obj_id, &mut features).unwrap();
        let per = partpose::perception::perceive(
            &mut features,
            &mut segmenter,
            &reference,
            obs,
            &Default::default(),
            None,
        )
        .unwrap();
        let m = ds.load_mask(id, MaskKind::Rigid, index).unwrap();
        let gt_mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
        let gt_pos = partpose::roi::position(&gt_mask, &depth, &k, &Default::default()).unwrap();
        println!(
            "      perception p − gt-mask p (mm): {:?}",
            (per.position.p_camera - gt_pos.p_camera) * 1000.0
        );
        println!(
            "      masks {:?} chosen {}",
            per.masks
                .masks
                .iter()
                .map(|m| m.iter().filter(|x| **x > 0.5).count())
                .collect::<Vec<_>>(),
            per.chosen.iter().filter(|x| **x).count()
        );
        let (p_near, near) = pose::anchor_from_mask(
            &per.chosen,
            per.keypoint_uv,
            &depth,
            &k,
            cfg.anchor_reach_m(roi, &model.bounds),
            &Default::default(),
        )
        .unwrap();
        println!(
            "      anchor p − gt-mask p (mm): {:?}",
            (p_near - gt_pos.p_camera) * 1000.0
        );
        match std::env::var("PARTPOSE_MIX").as_deref() {
            Ok("gt_p") => (near, gt_pos.p_camera),
            Ok("gt_mask") => (gt_mask, p_near),
            _ => (near, p_near),
        }
    } else {
        let m = ds.load_mask(id, MaskKind::Rigid, index).unwrap();
        let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
        let pos = partpose::roi::position(&mask, &depth, &k, &Default::default()).unwrap();
        (mask, pos.p_camera)
    };
    // Diagnostics: an anchor error as perception makes (PARTPOSE_SHIFT_MM along camera x).
    // `x` or `x,y,z` in millimetres.
    let shift_m: glam::Vec3 = std::env::var("PARTPOSE_SHIFT_MM").map_or(glam::Vec3::ZERO, |s| {
        let v: Vec<f32> = s
            .split(',')
            .map(|x| x.parse::<f32>().unwrap() / 1000.0)
            .collect();
        if v.len() == 3 {
            glam::Vec3::new(v[0], v[1], v[2])
        } else {
            glam::Vec3::X * v[0]
        }
    });
    let anchor = Anchor {
        p_camera: p_camera + shift_m,
        mask: Some(&mask),
    };
    let e = pose::estimate(renderer, model, obs, &anchor, roi, cfg).unwrap();
    let gt_score =
        pose::score_poses(renderer, model, obs, &anchor, roi, cfg, &[gt_pose]).unwrap()[0];
    let rerr = |p: &Pose| rotation_error_rad(&p.rotation, &gt_pose.rotation);
    if std::env::var("PARTPOSE_COARSE").is_ok() {
        for (p, s) in &e.coarse {
            println!(
                "      coarse r {:5.2} t {:6.1} mm score {s:6.2}",
                rerr(p),
                (p.translation - gt_pose.translation).length() * 1000.0
            );
        }
    }
    // Diagnostics: PARTPOSE_LINE prints the score along the straight path from the refined
    // candidate nearest the truth to the truth (is there a barrier, or did the search stop?).
    if std::env::var("PARTPOSE_LINE").is_ok() {
        if let Some((near, _)) = e
            .candidates
            .iter()
            .min_by(|a, b| rerr(&a.0).total_cmp(&rerr(&b.0)))
        {
            let (qa, qb) = (
                glam::Quat::from_mat3(&near.rotation),
                glam::Quat::from_mat3(&gt_pose.rotation),
            );
            let path: Vec<Pose> = (0..=10)
                .map(|i| {
                    let f = i as f32 / 10.0;
                    Pose::new(
                        glam::Mat3::from_quat(qa.slerp(qb, f)),
                        near.translation.lerp(gt_pose.translation, f),
                    )
                })
                .collect();
            let line = pose::score_poses(renderer, model, obs, &anchor, roi, cfg, &path).unwrap();
            let o = roi.centre(&model.bounds);
            println!(
                "      ROI centre error of the estimate (mm): {:?}",
                (e.camera_from_object.transform_point(o) - gt_pose.transform_point(o)) * 1000.0
            );
            let d = (near.translation - gt_pose.translation) * 1000.0;
            println!(
                "      line from near candidate (dt mm {d:?}, r {:.3}):",
                rerr(near)
            );
            for b in line {
                println!("        {b:?}");
            }
        }
    }
    if let Ok(dir) = std::env::var("PARTPOSE_DUMP") {
        dump_crop(
            Path::new(&dir),
            id,
            renderer,
            model,
            obs,
            &anchor,
            roi,
            cfg,
            &[gt_pose, e.camera_from_object],
        );
    }
    let est = e.camera_from_object;
    let rel = est.rotation.transpose() * gt_pose.rotation;
    let (axis, angle) = glam::Quat::from_mat3(&rel).to_axis_angle();
    Case {
        relative: axis * angle,
        est_terms: e.breakdown,
        gt_terms: gt_score,
        turned_best_rad: pose::refine::box_turns(&est, glam::Vec3::ZERO)
            .iter()
            .map(rerr)
            .fold(f32::MAX, f32::min),
        t_err_m: (e.camera_from_object.translation - gt_pose.translation).length(),
        r_err_rad: rerr(&e.camera_from_object),
        gt_score: gt_score.score,
        score: e.score,
        coarse_best_rad: e
            .coarse
            .iter()
            .map(|(p, _)| rerr(p))
            .fold(f32::MAX, f32::min),
        refined_best_rad: e
            .candidates
            .iter()
            .map(|(p, _)| rerr(p))
            .fold(f32::MAX, f32::min),
        ms: e.times.total_ms,
        times: e.times,
        candidates: e
            .candidates
            .iter()
            .map(|(p, s)| {
                (
                    rerr(p),
                    (p.translation - gt_pose.translation).length() * 1000.0,
                    *s,
                )
            })
            .collect(),
    }
}

/// Diagnostics: writes `DIR/S_I.png`: the observed crop, then per pose its render and its
/// per-pixel colour agreement (green: agrees, red: depth inlier whose colour disagrees).
#[allow(clippy::too_many_arguments)]
fn dump_crop(
    dir: &Path,
    id: ImageId,
    renderer: &mut Renderer,
    model: &ObjectModel,
    obs: Observation<'_>,
    anchor: &Anchor<'_>,
    roi: &RoiParams,
    cfg: &EstimatorConfig,
    poses: &[Pose],
) {
    use partpose::render::{RenderOptions, View};
    let crop = pose::fine_crop(obs, anchor, roi, &model.bounds, cfg).unwrap();
    let window = crop.window;
    println!(
        "      crop mask {} anchored {} holes in mask {}",
        crop.mask.iter().filter(|m| **m).count(),
        crop.anchored.iter().filter(|m| **m).count(),
        (0..crop.mask.len())
            .filter(|&j| crop.mask[j] && crop.depth_m[j] <= 0.0)
            .count()
    );
    let views: Vec<View> = poses
        .iter()
        .map(|p| View {
            camera_from_object: *p,
            intrinsics: window.intrinsics,
        })
        .collect();
    let r = renderer
        .render(&model.full, &views, RenderOptions::default())
        .unwrap();
    let n = window.intrinsics.width;
    let mut img = image::RgbImage::new(n * (1 + 2 * poses.len() as u32), n);
    for (j, c) in crop.rgb.iter().enumerate() {
        // Anchored pixels (the silhouette term's) tinted blue.
        let b = if crop.anchored[j] { 0.5 } else { 1.0 };
        let px = image::Rgb([
            (c[0] * 255.0 * b) as u8,
            (c[1] * 255.0 * b) as u8,
            (c[2] * 255.0 * b + 127.0 * (1.0 - b)) as u8,
        ]);
        img.put_pixel(j as u32 % n, j as u32 / n, px);
    }
    for i in 0..poses.len() {
        let (cs, ds) = (r.color(i), r.depth_m(i));
        for j in 0..(n * n) as usize {
            let (x, y) = (j as u32 % n, j as u32 / n);
            let c = cs[j];
            img.put_pixel(
                n * (1 + 2 * i as u32) + x,
                y,
                image::Rgb([c[0], c[1], c[2]]),
            );
            let z = ds[j];
            let zo = crop.depth_m[j];
            let px = if z <= 0.0 {
                if crop.anchored[j] {
                    [0, 0, 255]
                } else {
                    [0, 0, 0]
                }
            } else if zo <= 0.0 {
                [80, 80, 80]
            } else if (zo - z).abs() > cfg.fine_score.depth_inlier_m {
                [255, 255, 0]
            } else {
                let a = pose::score::pixel_colour_agreement(
                    crop.rgb[j],
                    [c[0], c[1], c[2]],
                    &cfg.fine_score,
                );
                [((1.0 - a) * 255.0) as u8, (a * 255.0) as u8, 0]
            };
            img.put_pixel(n * (2 + 2 * i as u32) + x, y, image::Rgb(px));
        }
    }
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(format!("{}_{}.png", id.scene_id, id.im_id));
    image::imageops::resize(
        &img,
        img.width() * 3,
        img.height() * 3,
        image::imageops::Nearest,
    )
    .save(&path)
    .unwrap();
    println!("      wrote {}", path.display());
}

fn success(c: &Case) -> bool {
    c.t_err_m <= 0.03 && c.r_err_rad <= 0.3
}

fn setup(root: &Path, obj_id: u32, cfg: &EstimatorConfig) -> (Dataset, Renderer, ObjectModel) {
    let ds = Dataset::open(root).unwrap();
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mesh = Mesh::load(&ds.model_path(obj_id).unwrap()).unwrap();
    let roi = rigid_roi(&ds, obj_id);
    let model = ObjectModel::for_roi(&mut renderer, obj_id, &mesh, Some(&roi), None, cfg).unwrap();
    (ds, renderer, model)
}

/// Diagnostics: `PARTPOSE_OBJ=1 PARTPOSE_STRIDE=5 cargo test --release --test pose -- --ignored
/// --nocapture diagnose`.
#[test]
#[ignore]
fn diagnose() {
    let Some(root) = demo_root() else { return };
    let obj_id: u32 = std::env::var("PARTPOSE_OBJ").map_or(1, |s| s.parse().unwrap());
    let stride: usize = std::env::var("PARTPOSE_STRIDE").map_or(5, |s| s.parse().unwrap());
    // PARTPOSE_CFG: an EstimatorConfig JSON (missing fields take their defaults).
    let cfg: EstimatorConfig = std::env::var("PARTPOSE_CFG").map_or_else(
        |_| EstimatorConfig::default(),
        |p| serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap(),
    );
    let (ds, mut renderer, model) = setup(&root, obj_id, &cfg);
    let roi = rigid_roi(&ds, obj_id);
    let images: Vec<ImageId> = ds
        .images(Split::Test, None)
        .unwrap()
        .into_iter()
        .filter(|id| id.scene_id > (obj_id - 1) * 5 && id.scene_id <= obj_id * 5)
        .step_by(stride)
        .filter(|id| {
            // PARTPOSE_IMAGES: only these `scene/im` pairs (comma-separated).
            std::env::var("PARTPOSE_IMAGES").map_or(true, |list| {
                list.split(',')
                    .any(|s| s == format!("{}/{}", id.scene_id, id.im_id))
            })
        })
        .collect();
    let mut ok = 0;
    for id in &images {
        let c = run_case(&ds, &mut renderer, &model, *id, &roi, &cfg);
        ok += success(&c) as usize;
        println!(
            "{:>3}/{:>2} t {:6.1} mm r {:5.2} | score {:6.2} gt {:6.2} | coarse best {:4.2} refined best {:4.2} | {:4.0} ms {}",
            id.scene_id,
            id.im_id,
            c.t_err_m * 1000.0,
            c.r_err_rad,
            c.score,
            c.gt_score,
            c.coarse_best_rad,
            c.refined_best_rad,
            c.ms,
            if success(&c) { "ok" } else { "FAIL" }
        );
        if !success(&c) {
            println!(
                "      relative {:?} turned best {:.2}\n      est {:?}\n      gt  {:?}",
                c.relative, c.turned_best_rad, c.est_terms, c.gt_terms
            );
            for (r, t, s) in &c.candidates {
                println!("      candidate r {r:5.2} t {t:6.1} mm score {s:6.2}");
            }
        }
        if std::env::var("PARTPOSE_TIMES").is_ok() {
            println!("    {:?}", c.times);
        }
    }
    println!("object {obj_id}: {ok}/{} successes", images.len());
}

/// With the ROI position from the ground-truth rigid mask and the rigid part's ROI, a subset of
/// the demo's test images of the adapter (3) and the second pouch (2) succeed (≤ 30 mm, ≤ 0.3
/// rad).
#[test]
fn rigid_roi_estimates_succeed_on_demo_subset() {
    let root = demo_root().expect("demo data");
    let cfg = EstimatorConfig::default();
    for obj_id in [2u32, 3] {
        let (ds, mut renderer, model) = setup(&root, obj_id, &cfg);
        let roi = rigid_roi(&ds, obj_id);
        let scene = (obj_id - 1) * 5 + 1;
        let images: Vec<ImageId> = ds
            .images(Split::Test, Some(scene))
            .unwrap()
            .into_iter()
            .step_by(9)
            .collect();
        let cases: Vec<Case> = images
            .iter()
            .map(|id| run_case(&ds, &mut renderer, &model, *id, &roi, &cfg))
            .collect();
        let ok = cases.iter().filter(|c| success(c)).count();
        assert_eq!(
            ok,
            cases.len(),
            "object {obj_id}: {ok}/{} successes",
            cases.len()
        );
        // The refined pose is at least as good as the truth under the score, to a margin.
        for c in &cases {
            assert!(
                c.score >= c.gt_score - 5.0,
                "score {} vs truth {}",
                c.score,
                c.gt_score
            );
            assert!(c.t_err_m < 0.005, "translation off by {} m", c.t_err_m);
        }
    }
}

fn partpose() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("partpose").unwrap()
}

/// The estimate job writes a valid BOP CSV, one results.jsonl line per pair with status and
/// stage timings, and the resolved config; a bad --roi names the field.
#[test]
fn estimate_job_writes_csv_jsonl_and_config() {
    let root = demo_root().expect("demo data");
    let n_images = Dataset::open(&root)
        .unwrap()
        .images(Split::Test, Some(6))
        .unwrap()
        .len();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("results.csv");
    partpose()
        .args(["estimate", "--dataset"])
        .arg(&root)
        .args(["--scene", "6", "--obj-id", "2", "--stride", "13", "--quiet"])
        .args(["--roi", "0.5,0.5,0.5,1.0", "--out"])
        .arg(&out)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .assert()
        .success();
    let rows = partpose::dataset::read_results_csv(&out).unwrap();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("results.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        lines.len(),
        n_images.div_ceil(13),
        "every 13th of {n_images} images"
    );
    let ok = lines.iter().filter(|l| l["status"] == "ok").count();
    assert_eq!(rows.len(), ok);
    for l in &lines {
        assert_eq!(l["obj_id"], 2);
        if l["status"] == "ok" {
            assert_eq!(l["hypotheses"], 252);
            let t = &l["pose_times"];
            let ms = |k: &str| {
                t[k].as_f64()
                    .unwrap_or_else(|| panic!("pose_times.{k}: {t}"))
            };
            assert!(ms("coarse_ms") > 0.0);
            // The search's and the rescoring's parts are within their wholes.
            let search_parts = ms("align_ms") + ms("box_turns_ms") + ms("local_search_ms");
            assert!(
                ms("box_turns_ms") > 0.0 && search_parts <= ms("search_ms") + 1e-6,
                "{t}"
            );
            let rescore_parts = ms("final_turns_ms") + ms("final_renders_ms") + ms("settle_ms");
            assert!(ms("final_renders_ms") > 0.0, "{t}");
            assert!((rescore_parts - ms("rescore_ms")).abs() < 1e-6, "{t}");
        } else {
            assert!(l["reason"].as_str().is_some_and(|r| !r.is_empty()));
        }
    }
    let config: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("results.config.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(config["estimator"]["refine"]["icp_iterations"], 5);
    assert_eq!(config["rois"]["2"]["roi"]["md"], 1.0);

    let bad = dir.path().join("roi.json");
    std::fs::write(
        &bad,
        r#"{"obj_id":2,"roi":{"mx":0.5,"my":-0.1,"mz":0.5,"md":0.5},"mask_weights":null}"#,
    )
    .unwrap();
    let assert = partpose()
        .args(["estimate", "--dataset"])
        .arg(&root)
        .args(["--scene", "6", "--obj-id", "2", "--quiet", "--roi"])
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("x.csv"))
        .assert()
        .failure();
    let stderr = String::from_utf8_lossy(&assert.get_output().stderr).into_owned();
    assert!(
        stderr.contains("`my` = -0.1") && stderr.contains("roi.json"),
        "{stderr}"
    );
}

/// Success of one estimate run on a dataset: (successes, pairs), from the jsonl's errors
/// against the ground truth (a failed pair counts as a failure).
fn run_method(root: &Path, obj_id: u32, method: &[&str], out: &Path) -> (usize, usize) {
    partpose()
        .args(["estimate", "--dataset"])
        .arg(root)
        .args(["--obj-id", &obj_id.to_string(), "--jobs", "2", "--quiet"])
        .args(method)
        .arg("--out")
        .arg(out)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .assert()
        .success();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.with_file_name(format!(
        "{}.jsonl",
        out.file_stem().unwrap().to_string_lossy()
    )))
    .unwrap()
    .lines()
    .map(|l| serde_json::from_str(l).unwrap())
    .collect();
    let ok = lines
        .iter()
        .filter(|l| {
            l["status"] == "ok"
                && l["t_err_mm"].as_f64().is_some_and(|t| t <= 30.0)
                && l["r_err_rad"].as_f64().is_some_and(|r| r <= 0.3)
        })
        .count();
    for l in &lines {
        if !(l["t_err_mm"].as_f64().is_some_and(|t| t <= 30.0)
            && l["r_err_rad"].as_f64().is_some_and(|r| r <= 0.3))
        {
            println!(
                "  failed: scene {} image {} {} {:?} mm {:?} rad, score {:?} (truth {:?}) {:?}",
                l["scene_id"],
                l["im_id"],
                l["status"],
                l["t_err_mm"].as_f64(),
                l["r_err_rad"].as_f64(),
                l["score"].as_f64(),
                l["score_at_truth"].as_f64(),
                l["reason"].as_str()
            );
        }
    }
    (ok, lines.len())
}

/// Table II's contrast on a cable object (4) and a strap object (6), with the full built-in
/// perception: the rigid part's ROI succeeds, FoundationPose's whole-object way does not
/// (the flexible part is never where the scan has it).
#[test]
fn whole_object_baseline_fails_on_cable_and_strap_where_the_rigid_roi_succeeds() {
    let data = common::small_dataset(&[4, 6], 3, 2, true);
    let out = tempfile::tempdir().unwrap();
    for obj_id in [4u32, 6] {
        let rigid = run_method(
            data.path(),
            obj_id,
            &["--roi", "demo-rigid"],
            &out.path().join(format!("rigid_{obj_id}.csv")),
        );
        let whole = run_method(
            data.path(),
            obj_id,
            &["--whole-object"],
            &out.path().join(format!("whole_{obj_id}.csv")),
        );
        println!("object {obj_id}: rigid {rigid:?}, whole-object {whole:?}");
        assert_eq!(rigid.1, 6, "3 patterns × 2 views");
        // At most two of six lost: object 4's view 12/1 is a perception failure (p 218 mm
        // off) with any score, and since the colour-disagreement penalty its view 10/1 turns
        // end to end (11 mm, 3.14 rad; score 28.8 against the truth's 28.0), which the
        // penalty's net gain on the demo test split (800 → 805 of 810) does not undo here.
        assert!(rigid.0 >= 4, "object {obj_id}: rigid ROI {rigid:?}");
        assert!(
            whole.0 + 3 <= rigid.0,
            "object {obj_id}: whole-object {whole:?} vs rigid {rigid:?}"
        );
    }
}

/// Demo object 4 (the power strip) alone, one pattern per split: its test scene is the full
/// demo's scene 16 (`partpose::synth::scene_id(4, 1, 0)` here). The folder lives as long as
/// the first value.
fn power_strip_one_pattern() -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    let mut synth = partpose::synth::SynthConfig {
        objects: vec![4],
        ..Default::default()
    };
    synth.views.train_patterns = 1;
    synth.views.train_views = 1;
    synth.views.test_patterns = 1;
    partpose::synth::synthesize(dir.path(), &synth, &|_, _| {}).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    (dir, ds)
}

/// The power strip (object 4) seen in demo test image 16/8 with the ROI its shipped study
/// learned (`trials/obj_000004/roi.json`, a sphere over the socket face): turned end to end
/// about the table normal, the strip shows more of itself inside the sphere, so a score that
/// credits every depth inlier preferred that turn (17.7 mm, 3.13 rad off) although its red
/// switch lands on the cable end. The colour-disagreement penalty makes the truth win.
#[test]
fn a_box_turned_end_to_end_loses_to_the_truth_when_colour_disagrees() {
    let (_dir, ds) = power_strip_one_pattern();
    let roi_file = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/obj_000004/roi.json");
    let roi = partpose::roi::RoiFile::read(&roi_file).unwrap().roi;
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mesh = Mesh::load(&ds.model_path(4).unwrap()).unwrap();
    let id = ImageId {
        split: Split::Test,
        // Pattern 0 of object 4: scene 16 of the full demo, scene 4 of this one-pattern copy.
        scene_id: partpose::synth::scene_id(4, 1, 0),
        im_id: 8,
    };
    let mut results = Vec::new();
    for penalty in [None, Some(0.0)] {
        let mut cfg = EstimatorConfig::default();
        if let Some(w) = penalty {
            // The colour edges off too: with them on and no penalty the view no longer ended
            // turned end to end above the truth's score (2026-12-23), so the case would not
            // show what the penalty is for.
            cfg.fine_score.colour_disagreement = w;
            cfg.fine_score.colour_edges = 0.0;
        }
        let model = ObjectModel::for_roi(&mut renderer, 4, &mesh, Some(&roi), None, &cfg).unwrap();
        results.push(run_case(&ds, &mut renderer, &model, id, &roi, &cfg));
    }
    let (with, without) = (&results[0], &results[1]);
    assert!(
        success(with),
        "with the penalty: {:.1} mm, {:.2} rad (score {:.1}, truth {:.1})",
        with.t_err_m * 1000.0,
        with.r_err_rad,
        with.score,
        with.gt_score
    );
    assert!(with.score >= with.gt_score - 5.0);
    // The case still shows what the penalty is for (else it tests nothing).
    assert!(
        without.r_err_rad > 3.0 && without.score > without.gt_score,
        "without the penalty: {:.1} mm, {:.2} rad (score {:.1}, truth {:.1})",
        without.t_err_m * 1000.0,
        without.r_err_rad,
        without.score,
        without.gt_score
    );
}

/// Demo test image 16/8 of [`power_strip_one_pattern`]: the capture, the power strip's true
/// pose, its ground-truth rigid mask and the p that mask gives.
struct Capture168 {
    rgb: image::RgbImage,
    depth: partpose::dataset::DepthImage,
    k: partpose::geometry::Intrinsics,
    truth: Pose,
    mask: Vec<bool>,
    p: glam::Vec3,
}

impl Capture168 {
    fn observation(&self) -> Observation<'_> {
        Observation {
            rgb: &self.rgb,
            depth: &self.depth,
            intrinsics: &self.k,
        }
    }

    fn anchor(&self) -> Anchor<'_> {
        Anchor {
            p_camera: self.p,
            mask: Some(&self.mask),
        }
    }
}

fn image_16_8(ds: &Dataset) -> Capture168 {
    let id = ImageId {
        split: Split::Test,
        scene_id: partpose::synth::scene_id(4, 1, 0),
        im_id: 8,
    };
    let gt = ds.scene_gt(id.split, id.scene_id).unwrap().unwrap();
    let index = gt[&id.im_id].iter().position(|g| g.obj_id == 4).unwrap();
    let (rgb, depth, k) = (
        ds.load_rgb(id).unwrap(),
        ds.load_depth(id).unwrap(),
        ds.intrinsics(id).unwrap(),
    );
    let m = ds.load_mask(id, MaskKind::Rigid, index).unwrap();
    let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
    let p = partpose::roi::position(&mask, &depth, &k, &Default::default())
        .unwrap()
        .p_camera;
    Capture168 {
        rgb,
        depth,
        k,
        truth: gt[&id.im_id][index].camera_from_object,
        mask,
        p,
    }
}

/// The final choice's half turns (`refine.final_half_turns`): the power strip of demo test
/// image 16/8 with its rigid part's box as ROI, estimated from hypotheses that are all the
/// truth turned by π about one of the box's axes, and without the refiner's own box turns,
/// stays turned unless the winner's half turns are rescored; with them the truth wins at full
/// detail (its print tells the two apart). The refiner's box turns alone (the half turns off)
/// bring it back too.
#[test]
fn the_final_half_turns_undo_a_part_turned_end_to_end() {
    let (_dir, ds) = power_strip_one_pattern();
    let roi = partpose::roi::RoiChoice::rigid_box(&ds, 4).unwrap().roi;
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mesh = Mesh::load(&ds.model_path(4).unwrap()).unwrap();
    let c = image_16_8(&ds);
    let (truth, obs, anchor) = (c.truth, c.observation(), c.anchor());
    let turned: Vec<glam::Mat3> = [
        glam::Vec3::new(1.0, -1.0, -1.0),
        glam::Vec3::new(-1.0, 1.0, -1.0),
        glam::Vec3::new(-1.0, -1.0, 1.0),
    ]
    .iter()
    .map(|d| truth.rotation * glam::Mat3::from_diagonal(*d))
    .collect();
    let mut errors = Vec::new();
    let box_turns = EstimatorConfig::default().refine.flip_hypotheses;
    assert!(box_turns > 0, "the box turns are on by default");
    for (flip_hypotheses, final_half_turns) in [(0, false), (0, true), (box_turns, false)] {
        let mut cfg = EstimatorConfig::default();
        cfg.refine.flip_hypotheses = flip_hypotheses;
        cfg.refine.final_half_turns = final_half_turns;
        let model = ObjectModel::for_roi(&mut renderer, 4, &mesh, Some(&roi), None, &cfg).unwrap();
        let e =
            pose::estimate_with(&mut renderer, &model, obs, &anchor, &roi, &cfg, &turned).unwrap();
        let r = rotation_error_rad(&e.camera_from_object.rotation, &truth.rotation);
        let t = (e.camera_from_object.translation - truth.translation).length() * 1000.0;
        errors.push((t, r));
    }
    let (without, with, boxed) = (errors[0], errors[1], errors[2]);
    // The case shows what the stage is for: from turned hypotheses alone the pose stays turned.
    assert!(without.1 > 2.5, "without the final half turns: {without:?}");
    assert!(
        with.0 <= 30.0 && with.1 <= 0.3,
        "with the final half turns: {with:.3?} (mm, rad)"
    );
    assert!(
        boxed.0 <= 30.0 && boxed.1 <= 0.3,
        "with the box turns only: {boxed:.3?} (mm, rad)"
    );
}

/// With the rigid part's box as ROI (`--roi rigid-box`) the meshes are cropped to the box,
/// grown by `PART_BOX_MARGIN_M`, instead of the ROI's sphere: the power strip's cable next to
/// its housing is left out of the comparison, and the housing is still found on demo test
/// image 16/8 from its ground-truth rigid mask.
#[test]
fn the_rigid_box_roi_crops_the_meshes_to_the_box() {
    let (_dir, ds) = power_strip_one_pattern();
    let choice = partpose::roi::RoiChoice::rigid_box(&ds, 4).unwrap();
    let part = choice
        .part_box
        .expect("the rigid-box choice carries its box");
    let roi = choice.roi;
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mesh = Mesh::load(&ds.model_path(4).unwrap()).unwrap();
    let cfg = EstimatorConfig::default();
    let boxed =
        ObjectModel::for_roi(&mut renderer, 4, &mesh, Some(&roi), Some(&part), &cfg).unwrap();
    let sphere = ObjectModel::for_roi(&mut renderer, 4, &mesh, Some(&roi), None, &cfg).unwrap();
    let grown = part.half + glam::Vec3::splat(pose::PART_BOX_MARGIN_M);
    let in_box = mesh.within_box(part.centre, grown).triangles.len();
    assert_eq!(boxed.full.triangle_count(), in_box);
    assert!(
        in_box < sphere.full.triangle_count(),
        "box {in_box} against sphere {} triangles",
        sphere.full.triangle_count()
    );
    assert_eq!(boxed.cropped_for, Some(roi));
    let c = image_16_8(&ds);
    let (truth, obs, anchor) = (c.truth, c.observation(), c.anchor());
    let e = pose::estimate(&mut renderer, &boxed, obs, &anchor, &roi, &cfg).unwrap();
    let r = rotation_error_rad(&e.camera_from_object.rotation, &truth.rotation);
    let t = (e.camera_from_object.translation - truth.translation).length() * 1000.0;
    assert!(t <= 30.0 && r <= 0.3, "{t:.1} mm, {r:.3} rad off");
}

/// A ROI far smaller than the part and in a corner of the mesh's box where the mesh has no
/// surface compares nothing at any pose: the estimate says so, naming the pixels it had,
/// instead of returning a pose that the hypotheses' order chose (score 0, as training's
/// random trials met it, 1.2–3.0 rad off the truth on every view).
#[test]
fn a_roi_that_compares_nothing_is_an_error_not_a_pose() {
    let (_dir, ds) = power_strip_one_pattern();
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mesh = Mesh::load(&ds.model_path(4).unwrap()).unwrap();
    let cfg = EstimatorConfig::default();
    let roi = RoiParams {
        mx: 0.99,
        my: 0.99,
        mz: 0.99,
        md: 0.01,
    };
    let model = ObjectModel::for_roi(&mut renderer, 4, &mesh, Some(&roi), None, &cfg).unwrap();
    let c = image_16_8(&ds);
    let err = pose::estimate(
        &mut renderer,
        &model,
        c.observation(),
        &c.anchor(),
        &roi,
        &cfg,
    )
    .unwrap_err();
    assert!(
        matches!(err, pose::PoseError::NothingCompared { needed: 30, .. }),
        "{err}"
    );
    assert!(
        err.to_string().contains("too small or off the mesh"),
        "{err}"
    );
    // The rigid part's box compares thousands of pixels and gives a pose.
    let rigid = partpose::roi::RoiChoice::rigid_box(&ds, 4).unwrap().roi;
    let model = ObjectModel::for_roi(&mut renderer, 4, &mesh, Some(&rigid), None, &cfg).unwrap();
    let e = pose::estimate(
        &mut renderer,
        &model,
        c.observation(),
        &c.anchor(),
        &rigid,
        &cfg,
    )
    .unwrap();
    assert!(e.breakdown.rendered > 1000.0, "{}", e.breakdown.rendered);
}
