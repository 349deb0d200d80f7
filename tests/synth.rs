//! The synthetic demo dataset: determinism, ground truth that matches the images, depth that
//! follows the sensor model, flexible parts that really move, and committed assets that match
//! the generator.

use assert_cmd::Command;
use partpose::dataset::bop::MaskKind;
use partpose::dataset::reader::Dataset;
use partpose::dataset::{ImageId, Split};
use partpose::mesh::Mesh;
use partpose::render::raycast::{RayCaster, NO_TRIANGLE};
use partpose::synth::objects::{self, PART_FLEX, PART_RIGID};
use partpose::synth::{render_reference, synthesize, SynthConfig};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Image width of the default camera.
const WIDTH: usize = 640;

/// One train image and 2 × 2 test views per pattern, 2 test patterns: 9 images per object.
fn small_config(objects: Vec<u32>, noise: bool) -> SynthConfig {
    let mut c = SynthConfig {
        objects,
        noise,
        ..SynthConfig::default()
    };
    c.views.train_patterns = 1;
    c.views.train_views = 1;
    c.views.test_patterns = 2;
    c.views.test_elevations_deg = vec![50.0, 70.0];
    c.views.test_azimuths = 2;
    c
}

fn synth_into(cfg: &SynthConfig) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    synthesize(dir.path(), cfg, &|_, _| {}).unwrap();
    dir
}

/// Cable (3) and strap (5) objects without sensor noise: exact depth, no holes.
fn clean_dataset() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| synth_into(&small_config(vec![3, 5], false)))
        .path()
}

/// A pouch (1) with the full sensor model.
fn noisy_dataset() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| synth_into(&small_config(vec![1], true)))
        .path()
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// Per-pixel render of the committed (scanned) mesh at an image's ground-truth pose, next to
/// what the dataset holds for that image.
struct Comparison {
    render_label: Vec<u32>,
    render_depth_m: Vec<f32>,
    depth_m: Vec<f32>,
    mask_rigid: Vec<bool>,
    mask_visib: Vec<bool>,
}

fn compare_test_images(root: &Path) -> BTreeMap<(u32, u32, u32), Comparison> {
    let ds = Dataset::open(root).unwrap();
    assert_eq!(
        ds.problems(partpose::dataset::CheckDepth::Full),
        Vec::<partpose::dataset::Problem>::new()
    );
    let mut casters = BTreeMap::new();
    let mut out = BTreeMap::new();
    for scene_id in ds.scenes(Split::Test) {
        let gt = ds.scene_gt(Split::Test, scene_id).unwrap().unwrap();
        for (im_id, instances) in gt {
            assert_eq!(instances.len(), 1, "one object of interest per image");
            let inst = &instances[0];
            let rc = casters.entry(inst.obj_id).or_insert_with(|| {
                let mesh = Mesh::load(&ds.model_path(inst.obj_id).unwrap()).unwrap();
                let labels = objects::scanned(inst.obj_id).unwrap().part_labels;
                RayCaster::with_labels(&mesh, labels).unwrap()
            });
            let id = ImageId {
                split: Split::Test,
                scene_id,
                im_id,
            };
            let k = ds.intrinsics(id).unwrap();
            let img = rc.cast(&k, &inst.camera_from_object);
            let render_label = img
                .label
                .iter()
                .zip(&img.triangle)
                .map(|(&l, &t)| if t == NO_TRIANGLE { 0 } else { l })
                .collect();
            let mask = |kind| -> Vec<bool> {
                ds.load_mask(id, kind, 0)
                    .unwrap()
                    .pixels()
                    .map(|p| p.0[0] > 0)
                    .collect()
            };
            out.insert(
                (inst.obj_id, scene_id, im_id),
                Comparison {
                    render_label,
                    render_depth_m: img.depth_m,
                    depth_m: ds.load_depth(id).unwrap().depth_m,
                    mask_rigid: mask(MaskKind::Rigid),
                    mask_visib: mask(MaskKind::Visib),
                },
            );
        }
    }
    out
}

fn iou(a: impl Iterator<Item = (bool, bool)>) -> f32 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (x, y) in a {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f32 / union as f32
    }
}

impl Comparison {
    /// Whether the render's depth is smooth around pixel i: at a self-occlusion edge the
    /// dataset and this render may see different surfaces by f32 rounding alone.
    fn smooth(&self, i: usize, width: usize) -> bool {
        let z = self.render_depth_m[i];
        [i.wrapping_sub(1), i + 1, i.wrapping_sub(width), i + width]
            .iter()
            .all(|&j| j < self.render_depth_m.len() && (self.render_depth_m[j] - z).abs() < 0.002)
    }
    /// A rendered pixel is visible unless the captured depth shows something nearer.
    fn visible(&self, i: usize) -> bool {
        !(self.depth_m[i] > 0.0 && self.depth_m[i] < self.render_depth_m[i] - 0.001)
    }
    fn rigid_iou(&self) -> f32 {
        iou((0..self.depth_m.len()).map(|i| {
            (
                self.render_label[i] == PART_RIGID && self.visible(i),
                self.mask_rigid[i],
            )
        }))
    }
    fn visib_iou(&self) -> f32 {
        iou((0..self.depth_m.len()).map(|i| {
            (
                self.render_label[i] != 0 && self.visible(i),
                self.mask_visib[i],
            )
        }))
    }
}

fn clean_comparisons() -> &'static BTreeMap<(u32, u32, u32), Comparison> {
    static C: OnceLock<BTreeMap<(u32, u32, u32), Comparison>> = OnceLock::new();
    C.get_or_init(|| compare_test_images(clean_dataset()))
}

#[test]
fn the_same_seed_writes_the_same_bytes_and_another_seed_does_not() {
    let cfg = small_config(vec![1], true);
    let again = synth_into(&cfg);
    let a = noisy_dataset();
    let files = files_under(a);
    assert_eq!(files, files_under(again.path()));
    // 9 images × (rgb, depth, 2 masks), 3 scenes × 2 json, models, reference, config.
    assert!(files.len() >= 9 * 4 + 6 + 5, "{} files", files.len());
    for f in &files {
        let x = std::fs::read(a.join(f)).unwrap();
        let y = std::fs::read(again.path().join(f)).unwrap();
        assert!(
            x == y,
            "{} differs between two runs with seed 0",
            f.display()
        );
    }
    let other = synth_into(&SynthConfig { seed: 7, ..cfg });
    let rgb = Path::new("test/000001/rgb/000000.png");
    assert_ne!(
        std::fs::read(a.join(rgb)).unwrap(),
        std::fs::read(other.path().join(rgb)).unwrap()
    );
}

#[test]
fn ground_truth_pose_projects_the_rigid_part_onto_mask_rigid() {
    let comps = clean_comparisons();
    assert_eq!(
        comps.len(),
        2 * 2 * 4,
        "2 objects × 2 test patterns × 4 views"
    );
    for (key, c) in comps {
        let iou = c.rigid_iou();
        assert!(iou > 0.9, "{key:?}: rigid-part IoU {iou}");
        assert!(c.mask_rigid.iter().filter(|&&m| m).count() > 200, "{key:?}");
    }
}

#[test]
fn noise_free_depth_is_the_ray_cast_depth_to_the_quantisation_step() {
    // depth_scale 0.1 mm: a value is off by at most half a step.
    for (key, c) in clean_comparisons() {
        let mut n = 0;
        for i in 0..c.depth_m.len() {
            if c.mask_rigid[i] && c.render_label[i] == PART_RIGID && c.smooth(i, WIDTH) {
                let err_mm = (c.depth_m[i] - c.render_depth_m[i]).abs() * 1000.0;
                // Half a step, plus f32 rounding of the pose, the mm mesh file and the depth.
                assert!(err_mm <= 0.052, "{key:?} pixel {i}: {err_mm} mm");
                n += 1;
            }
        }
        assert!(n > 200, "{key:?}: {n} pixels");
    }
}

#[test]
fn sensor_depth_on_the_rigid_part_follows_the_noise_model() {
    let comps = compare_test_images(noisy_dataset());
    let mut errors = Vec::new();
    let mut beyond = 0usize;
    let mut holes = 0usize;
    let mut rigid = 0usize;
    for c in comps.values() {
        for i in 0..c.depth_m.len() {
            if !(c.mask_rigid[i] && c.render_label[i] == PART_RIGID && c.smooth(i, WIDTH)) {
                continue;
            }
            rigid += 1;
            if c.depth_m[i] == 0.0 {
                holes += 1;
                continue;
            }
            let z = c.render_depth_m[i];
            let sigma = SynthConfig::default().depth_noise.sigma_at_1m_m * z * z;
            let err = c.depth_m[i] - z;
            if err.abs() > 3.5 * sigma + 0.00005 {
                beyond += 1;
            }
            errors.push(err / sigma);
        }
    }
    assert!(errors.len() > 1000, "{} valid rigid pixels", errors.len());
    // Unbiased, unit spread in units of σ(z) = k·z² (≈ 0.4 mm at 0.3 m), nothing outside 3.5 σ.
    let mean = errors.iter().sum::<f32>() / errors.len() as f32;
    let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f32>() / errors.len() as f32;
    assert!(mean.abs() < 0.1, "mean error {mean} σ");
    assert!((var.sqrt() - 1.0).abs() < 0.1, "spread {} σ", var.sqrt());
    assert_eq!(beyond, 0);
    // Holes exist (edges, highlights, dropouts) but most of the part is measured.
    assert!(holes > 0 && holes * 4 < rigid, "{holes} holes of {rigid}");
}

#[test]
fn test_patterns_deform_the_flexible_part_so_whole_object_matching_fails() {
    let comps = clean_comparisons();
    for obj in [3u32, 5] {
        let mut visib: Vec<f32> = comps
            .iter()
            .filter(|((o, _, _), _)| *o == obj)
            .map(|(_, c)| c.visib_iou())
            .collect();
        visib.sort_by(f32::total_cmp);
        let median = visib[visib.len() / 2];
        assert!(
            median < 0.75,
            "obj {obj}: whole-object IoU median {median} ({visib:?})"
        );
        // Yet the flexible part is in the image: the visible mask is more than the rigid part.
        for (key, c) in comps.iter().filter(|((o, _, _), _)| *o == obj) {
            let flex = (0..c.mask_visib.len())
                .filter(|&i| c.mask_visib[i] && !c.mask_rigid[i])
                .count();
            assert!(flex > 100, "{key:?}: {flex} flexible-part pixels");
        }
    }
}

#[test]
fn committed_objects_match_the_generator() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for id in objects::DEMO_OBJECT_IDS {
        let path = root.join(format!("objects/obj_{id:06}.ply"));
        let committed = Mesh::load(&path).unwrap();
        let generated = objects::scanned(id).unwrap();
        let hint = "regenerate with `partpose synth --write-assets .`";
        assert_eq!(
            committed.triangles, generated.mesh.triangles,
            "obj {id}: {hint}"
        );
        assert_eq!(committed.positions.len(), generated.mesh.positions.len());
        for (a, b) in committed.positions.iter().zip(&generated.mesh.positions) {
            assert!(a.distance(*b) < 1e-6, "obj {id}: vertex {a} vs {b}: {hint}");
        }
        for (a, b) in committed.colors.iter().zip(&generated.mesh.colors) {
            assert!(
                (*a - *b).abs().max_element() < 0.5 / 255.0,
                "obj {id}: colour: {hint}"
            );
        }
    }
    let cats: BTreeMap<String, String> = serde_json::from_str(
        &std::fs::read_to_string(root.join("objects/categories.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(cats["1"], "pouch_drink");
    assert_eq!(cats["4"], "cable_attached");
    assert_eq!(cats["6"], "string_like");
}

#[test]
fn committed_reference_images_match_the_generator_and_keypoints_lie_on_the_rigid_part() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = SynthConfig::default();
    for id in [2u32, 5] {
        let dir = root.join(format!("reference_images/obj_{id:06}"));
        let committed = image::open(dir.join("rgb.png")).unwrap().to_rgb8();
        let (img, kp) = render_reference(&cfg, id).unwrap();
        assert!(
            committed.as_raw() == &img.rgb,
            "obj {id}: reference image changed"
        );
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("keypoint.json")).unwrap())
                .unwrap();
        assert_eq!(json["obj_id"], id);
        let uv = [
            json["uv"][0].as_f64().unwrap() as f32,
            json["uv"][1].as_f64().unwrap() as f32,
        ];
        assert_eq!(uv, kp.uv);
        let i = uv[1].round() as usize * img.width as usize + uv[0].round() as usize;
        assert_eq!(
            img.mask_rigid[i], 255,
            "obj {id}: keypoint {uv:?} off the rigid part"
        );
    }
}

#[test]
fn the_cli_writes_one_object_with_its_category_and_resolved_config() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_config(vec![1], false);
    let mut cfg_json = serde_json::to_value(&cfg).unwrap();
    cfg_json["views"]["test_patterns"] = 0.into();
    let cfg_path = dir.path().join("cfg.json");
    std::fs::write(&cfg_path, cfg_json.to_string()).unwrap();
    let out = dir.path().join("data");
    Command::cargo_bin("partpose")
        .unwrap()
        .args(["synth", "--quiet", "--seed", "3", "--objects", "6", "--out"])
        .arg(&out)
        .arg("--config")
        .arg(&cfg_path)
        .assert()
        .success();
    let cats = std::fs::read_to_string(out.join("models/categories.json")).unwrap();
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&cats).unwrap(),
        serde_json::json!({"6": "string_like"})
    );
    let resolved: SynthConfig =
        serde_json::from_str(&std::fs::read_to_string(out.join("synth_config.json")).unwrap())
            .unwrap();
    assert_eq!(resolved.seed, 3);
    assert_eq!(resolved.objects, vec![6]);
    assert!(out.join("train/000006/rgb/000000.png").exists());
    assert!(out.join("reference/obj_000006/keypoint.json").exists());
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(
        ds.problems(partpose::dataset::CheckDepth::Full),
        Vec::<partpose::dataset::Problem>::new()
    );

    let assert = Command::cargo_bin("partpose")
        .unwrap()
        .args(["synth", "--quiet", "--objects", "9", "--out"])
        .arg(dir.path().join("bad"))
        .assert()
        .failure();
    let stderr = String::from_utf8_lossy(&assert.get_output().stderr).to_string();
    assert!(stderr.contains("object 9 is not a demo object"), "{stderr}");
}

#[test]
fn flexible_and_rigid_labels_cover_every_triangle() {
    for id in objects::DEMO_OBJECT_IDS {
        let o = objects::scanned(id).unwrap();
        assert_eq!(o.part_labels.len(), o.mesh.triangles.len());
        assert!(o
            .part_labels
            .iter()
            .all(|&l| l == PART_RIGID || l == PART_FLEX));
    }
}

#[test]
fn the_demo_writes_each_rigid_part_box_and_rigid_box_reads_it_back_bit_for_bit() {
    // Models, references and records only: no pattern is rendered.
    let mut cfg = SynthConfig::default();
    cfg.views.train_patterns = 0;
    cfg.views.test_patterns = 0;
    let dir = synth_into(&cfg);
    let bits = |v: glam::Vec3| v.to_array().map(f32::to_bits);
    for id in objects::DEMO_OBJECT_IDS {
        let generated = objects::scanned(id).unwrap();
        let (centre, half) = partpose::dataset::rigid_box(dir.path(), id).unwrap();
        assert_eq!(
            bits(centre),
            bits(generated.rigid_center),
            "obj {id}: centre"
        );
        assert_eq!(
            bits(half),
            bits(generated.rigid_half_size),
            "obj {id}: half size"
        );
    }
    let missing = partpose::dataset::rigid_box(dir.path(), 9).unwrap_err();
    assert!(
        missing.contains("rigid_parts.json") && missing.contains("object 9"),
        "{missing}"
    );
    std::fs::remove_file(partpose::dataset::rigid_parts_path(dir.path())).unwrap();
    let err = partpose::dataset::rigid_box(dir.path(), 1).unwrap_err();
    assert!(
        err.contains("rigid_parts.json")
            && err.contains("object 1")
            && err.contains("partpose synth"),
        "{err}"
    );
}
