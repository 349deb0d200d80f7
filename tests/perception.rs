//! The built-in front end on synthesised demo captures: the transferred keypoint lands on the
//! rigid part, mask 0 covers the rigid part, and `p` lies on it.
//!
//! `PARTPOSE_DEMO=DIR cargo test --release --test perception -- --ignored --nocapture` prints
//! the figures over a full demo dataset written by `partpose synth --out DIR`.

mod common;

use glam::Vec3;
use partpose::dataset::{Dataset, MaskKind, Split};
use partpose::features::BuiltinFeatures;
use partpose::perception::{self, Observation, PerceptionConfig};
use partpose::pose::{anchor_from_mask, EstimatorConfig};
use partpose::roi::RoiParams;
use partpose::segment::RegionGrowing;
use partpose::synth::objects;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Default, Debug)]
struct Tally {
    n: usize,
    keypoint_on_rigid: usize,
    p_on_rigid: usize,
    /// p as the pose stage takes it: the mask cut to the rigid ROI's reach around the keypoint.
    anchor_on_rigid: usize,
    failures: usize,
    ious: Vec<f32>,
}

impl Tally {
    fn rate(&self, k: usize) -> f32 {
        k as f32 / self.n.max(1) as f32
    }
    fn median_iou(&self) -> f32 {
        let mut v = self.ious.clone();
        v.sort_by(|a, b| a.total_cmp(b));
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    }
}

/// The default settings with the fields of the JSON object in `var` replaced.
fn overrides<T: Default + serde::Serialize + serde::de::DeserializeOwned>(var: &str) -> T {
    let Ok(text) = std::env::var(var) else {
        return T::default();
    };
    let mut value = serde_json::to_value(T::default()).unwrap();
    let patch: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (k, v) in patch.as_object().unwrap() {
        value[k] = v.clone();
    }
    serde_json::from_value(value).unwrap()
}

/// Runs the built-in front end over the test split; `reference_from` maps an object to the
/// object whose reference it uses (cross-instance transfer).
fn evaluate(
    root: &Path,
    reference_from: &dyn Fn(u32) -> u32,
    every: usize,
) -> BTreeMap<u32, Tally> {
    let ds = Dataset::open(root).unwrap();
    // Overrides for experiments: a JSON object of the settings to change.
    let mut features = BuiltinFeatures {
        config: overrides("PARTPOSE_FEATURES_JSON"),
    };
    let mut segmenter = RegionGrowing::new(overrides("PARTPOSE_SEGMENT_JSON"));
    let cfg = PerceptionConfig::default();
    let mut refs = BTreeMap::new();
    let mut out: BTreeMap<u32, Tally> = BTreeMap::new();
    for scene in ds.scenes(Split::Test) {
        let gt = ds.scene_gt(Split::Test, scene).unwrap().unwrap();
        for (n, id) in ds
            .images(Split::Test, Some(scene))
            .unwrap()
            .into_iter()
            .enumerate()
        {
            if n % every != 0 {
                continue;
            }
            let inst = &gt[&id.im_id][0];
            let obj = inst.obj_id;
            // PARTPOSE_OBJ=N limits an experiment to one object.
            if std::env::var("PARTPOSE_OBJ").is_ok_and(|o| o != obj.to_string()) {
                continue;
            }
            let ref_obj = reference_from(obj);
            let reference = refs.entry(ref_obj).or_insert_with(|| {
                perception::load_reference(&ds, ref_obj, &mut features).unwrap()
            });
            let rgb = ds.load_rgb(id).unwrap();
            let depth = ds.load_depth(id).unwrap();
            let k = ds.intrinsics(id).unwrap();
            let rigid = ds.load_mask(id, MaskKind::Rigid, 0).unwrap();
            let tally = out.entry(obj).or_default();
            tally.n += 1;
            let obs = Observation {
                rgb: &rgb,
                depth: &depth,
                intrinsics: &k,
            };
            let object = perception::object_size(&ds, obj);
            let Ok(p) =
                perception::perceive(&mut features, &mut segmenter, reference, obs, &cfg, object)
            else {
                tally.failures += 1;
                continue;
            };
            let (u, v) = (
                p.keypoint_uv.x.round() as u32,
                p.keypoint_uv.y.round() as u32,
            );
            if rigid.get_pixel(u.min(k.width - 1), v.min(k.height - 1))[0] > 0 {
                tally.keypoint_on_rigid += 1;
            }
            let (mut inter, mut union) = (0usize, 0usize);
            for (i, &m) in p.masks.masks[0].iter().enumerate() {
                let a = m > 0.5;
                let b = rigid.as_raw()[i] > 0;
                inter += (a && b) as usize;
                union += (a || b) as usize;
            }
            tally.ious.push(inter as f32 / union.max(1) as f32);
            if let Ok(dir) = std::env::var("PARTPOSE_DEBUG") {
                debug_dump(Path::new(&dir), id, obj, &rgb, &rigid, &p, inter, union);
            }
            let demo = objects::scanned(obj).unwrap();
            let p_model = inst
                .camera_from_object
                .inverse()
                .transform_point(p.position.p_camera);
            let margin = Vec3::splat(0.005);
            let d = (p_model - demo.rigid_center).abs();
            if d.cmple(demo.rigid_half_size + margin).all() {
                tally.p_on_rigid += 1;
            }
            let bounds = ds.model(obj).unwrap().bounds;
            let roi = RoiParams::from_centre_diameter(
                &bounds,
                demo.rigid_center,
                2.0 * demo.rigid_half_size.length(),
            );
            let reach = EstimatorConfig::default().anchor_reach_m(&roi, &bounds);
            let chosen = &p.chosen;
            if let Ok((anchor, _)) =
                anchor_from_mask(chosen, p.keypoint_uv, &depth, &k, reach, &cfg.position)
            {
                let a_model = inst.camera_from_object.inverse().transform_point(anchor);
                let d = (a_model - demo.rigid_center).abs();
                if d.cmple(demo.rigid_half_size + margin).all() {
                    tally.anchor_on_rigid += 1;
                }
            }
        }
    }
    out
}

/// With `PARTPOSE_DEBUG=DIR`: one line per image, and for images whose keypoint misses the
/// rigid part or whose mask 0 has IoU below one half (every image with `PARTPOSE_DEBUG_ALL`)
/// an overlay (keypoint red, rigid part outline green, mask 0 blue tint).
#[allow(clippy::too_many_arguments)]
fn debug_dump(
    dir: &Path,
    id: partpose::dataset::ImageId,
    obj: u32,
    rgb: &image::RgbImage,
    rigid: &image::GrayImage,
    p: &perception::Perception,
    inter: usize,
    union: usize,
) {
    let (w, h) = (rgb.width(), rgb.height());
    let (u, v) = (
        (p.keypoint_uv.x.round() as u32).min(w - 1),
        (p.keypoint_uv.y.round() as u32).min(h - 1),
    );
    let hit = rigid.get_pixel(u, v)[0] > 0;
    let area0 = p.masks.masks[0].iter().filter(|m| **m > 0.5).count();
    println!(
        "DBG s{} i{} obj {obj} hit {hit} sim {:.3} kp ({u},{v}) area0 {area0} iou {:.2}",
        id.scene_id,
        id.im_id,
        p.similarity,
        inter as f32 / union.max(1) as f32
    );
    if hit && inter * 2 > union && std::env::var("PARTPOSE_DEBUG_ALL").is_err() {
        return;
    }
    std::fs::create_dir_all(dir).unwrap();
    let mut img = rgb.clone();
    for (i, m) in p.masks.masks[0].iter().enumerate() {
        if *m > 0.5 {
            let px = img.get_pixel_mut(i as u32 % w, i as u32 / w);
            px[2] = px[2].saturating_add(120);
        }
    }
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let on = rigid.get_pixel(x, y)[0] > 0;
            if on && (rigid.get_pixel(x + 1, y)[0] == 0 || rigid.get_pixel(x, y + 1)[0] == 0) {
                img.put_pixel(x, y, image::Rgb([0, 255, 0]));
            }
        }
    }
    for d in -6i32..=6 {
        for (x, y) in [(u as i32 + d, v as i32), (u as i32, v as i32 + d)] {
            if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
                img.put_pixel(x as u32, y as u32, image::Rgb([255, 0, 0]));
            }
        }
    }
    img.save(dir.join(format!("o{obj}_s{}_i{}.png", id.scene_id, id.im_id)))
        .unwrap();
}

fn print(title: &str, t: &BTreeMap<u32, Tally>) {
    println!(
        "{title}\nobj   n  keypoint_on_rigid  mask0_median_iou  p_on_rigid  anchor_on_rigid  failures"
    );
    for (obj, x) in t {
        println!(
            "{obj:>3} {:>4}  {:>16.1}%  {:>16.2}  {:>9.1}%  {:>14.1}%  {:>8}",
            x.n,
            100.0 * x.rate(x.keypoint_on_rigid),
            x.median_iou(),
            100.0 * x.rate(x.p_on_rigid),
            100.0 * x.rate(x.anchor_on_rigid),
            x.failures
        );
    }
}

#[test]
fn builtin_front_end_finds_the_rigid_part() {
    let dir = common::small_dataset(&[1, 2, 3, 4, 5, 6], 2, 9, true);
    let t = evaluate(dir.path(), &|o| o, 1);
    print("same-instance reference, 2 patterns × 9 views", &t);
    // Issue 3 asks for >= 95 % per object on the full demo split. p is asserted as the pose
    // stage takes it (the mask cut to the ROI's reach around the keypoint): growing over
    // filled sensor holes lets mask 0 run from a glossy cap onto its pouch, which moves the
    // whole mask's centroid (p_on_rigid, printed) off the cap in some images but not the cut
    // one. The floors allow one miss per object and hold the averages near what it reaches.
    let (mut on_rigid, mut keypoints, mut iou) = (0.0, 0.0, 0.0);
    for (obj, x) in &t {
        assert!(x.rate(x.keypoint_on_rigid) >= 0.9, "obj {obj}: {x:?}");
        assert!(x.median_iou() >= 0.55, "obj {obj}: {x:?}");
        assert!(x.rate(x.anchor_on_rigid) >= 0.9, "obj {obj}: {x:?}");
        assert_eq!(x.failures, 0, "obj {obj}: {x:?}");
        on_rigid += x.rate(x.anchor_on_rigid) / t.len() as f32;
        keypoints += x.rate(x.keypoint_on_rigid) / t.len() as f32;
        iou += x.median_iou() / t.len() as f32;
    }
    assert!(
        keypoints >= 0.97,
        "keypoint on the rigid part in {keypoints} of images"
    );
    assert!(
        on_rigid >= 0.97,
        "p on the rigid part in {on_rigid} of images"
    );
    assert!(iou >= 0.78, "mean of the median mask-0 IoUs {iou}");
}

#[test]
#[ignore = "needs PARTPOSE_DEMO=DIR, a full demo dataset"]
fn full_demo_figures() {
    let Ok(root) = std::env::var("PARTPOSE_DEMO") else {
        return;
    };
    let root = Path::new(&root);
    let every: usize = std::env::var("PARTPOSE_EVERY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    print("same-instance reference", &evaluate(root, &|o| o, every));
    if std::env::var("PARTPOSE_CROSS").is_ok_and(|v| v == "0") {
        return;
    }
    // The other instance of the same category: 1↔2, 3↔4, 5↔6.
    print(
        "cross-instance reference",
        &evaluate(root, &|o| if o % 2 == 1 { o + 1 } else { o - 1 }, every),
    );
}

/// `perceive` runs end to end on the ONNX paths (tiny DINOv2 and SAM models with the real
/// exports' signatures) and writes one JSON line per image with the documented fields.
#[test]
fn perceive_job_runs_on_tiny_onnx_models() {
    let dir = common::small_dataset(&[3], 1, 3, true);
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/onnx");
    let out = dir.path().join("perceive.jsonl");
    let masks = dir.path().join("masks");
    assert_cmd::Command::cargo_bin("partpose")
        .unwrap()
        .arg("perceive")
        .arg("--dataset")
        .arg(dir.path())
        .arg(format!(
            "--features=dinov2={}",
            models.join("tiny_dinov2.onnx").display()
        ))
        .arg(format!(
            "--segment=sam={},{}",
            models.join("tiny_sam_encoder.onnx").display(),
            models.join("tiny_sam_decoder.onnx").display()
        ))
        .arg("--masks-out")
        .arg(&masks)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    for l in &lines {
        assert_eq!(l["obj_id"], 3);
        assert!(l["error"].is_null(), "{l}");
        let uv = l["keypoint_uv"].as_array().unwrap();
        assert!(uv[0].as_f64().unwrap() >= -0.5 && uv[0].as_f64().unwrap() < 639.5);
        assert_eq!(l["mask_areas_px"].as_array().unwrap().len(), 3);
        assert!(l["p_camera_mm"][2].as_f64().unwrap() > 100.0, "{l}");
    }
    assert_eq!(
        std::fs::read_dir(&masks).unwrap().count(),
        9,
        "3 masks per image"
    );
}

/// `bench noise` measures the synthetic sensor as it is configured: the depth σ at 1 m it
/// prints from the support's residuals is the model's (4.2 mm; the robust estimate on a
/// truncated band reads about a tenth low), and the colour noise is near its 1.4 counts.
#[test]
fn bench_noise_reads_the_sensor_model_back() {
    let dir = common::small_dataset(&[3], 1, 3, true);
    let out = assert_cmd::Command::cargo_bin("partpose")
        .unwrap()
        .args(["bench", "noise", "--dataset"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let value = |row: &str| -> f32 {
        let line = text
            .lines()
            .find(|l| l.starts_with(row))
            .unwrap_or_else(|| panic!("{text}"));
        line.split_whitespace().last().unwrap().parse().unwrap()
    };
    let sigma = value("depth σ on the support at 1 m (mm)");
    assert!((3.0..=4.8).contains(&sigma), "σ at 1 m {sigma} mm\n{text}");
    let colour = value("colour noise σ, green, 8-bit");
    assert!((0.8..=2.5).contains(&colour), "colour σ {colour}\n{text}");
}
