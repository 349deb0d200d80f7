//! The variant families of the generalisation suite (`synth --variants`): the rigid part never
//! changes across a subset's views, masks agree with depth, every mesh format loads to the
//! same geometry, instances differ from each other and from the demo objects, and the capture
//! conditions the suite reports on all occur.

use partpose::dataset::bop::MaskKind;
use partpose::dataset::reader::Dataset;
use partpose::dataset::{ImageId, Split};
use partpose::mesh::Mesh;
use partpose::render::raycast::{RayCaster, NO_TRIANGLE};
use partpose::synth::objects::{self, Category, Rest, PART_RIGID};
use partpose::synth::variants::{self, plan, stable_faces, VariantConfig};
use partpose::synth::{synthesize, SynthConfig};
use rand::SeedableRng;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::OnceLock;

/// Development seed of these tests (below 1000: not a reporting seed).
const SEED: u64 = 5;

fn small_variant_config(noise: bool) -> SynthConfig {
    SynthConfig {
        seed: SEED,
        noise,
        variants: Some(VariantConfig {
            per_category: 2,
            train_patterns: 1,
            train_views: 1,
            test_patterns: 2,
            test_views: 2,
            ..VariantConfig::default()
        }),
        ..SynthConfig::default()
    }
}

/// Two instances per category, noise-free (exact depth up to quantisation).
fn clean_set() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        synthesize(dir.path(), &small_variant_config(false), &|_, _| {}).unwrap();
        dir
    })
    .path()
}

fn rigid_positions(obj: &objects::DemoObject) -> Vec<glam::Vec3> {
    let mut used = BTreeSet::new();
    for (t, tri) in obj.mesh.triangles.iter().enumerate() {
        if obj.part_labels[t] == PART_RIGID {
            used.extend(tri.iter().copied());
        }
    }
    used.into_iter()
        .map(|i| obj.mesh.positions[i as usize])
        .collect()
}

#[test]
fn the_rigid_part_is_the_same_in_every_rest_pose_and_shape() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for v in variants::variants(SEED, 3) {
        let scanned = v.scanned();
        let reference = rigid_positions(&scanned);
        let faces = stable_faces(&scanned);
        assert!(
            faces.len() >= 2,
            "object {}: only {} rest faces",
            v.obj_id,
            faces.len()
        );
        for (name, rotation) in faces {
            for crossing in [false, true] {
                let rest = Rest {
                    rotation,
                    crossing: crossing && v.category != Category::PouchDrink,
                };
                let d = objects::random_deformation_design(
                    &v.design,
                    &rest,
                    v.line_limits.map(|l| (l[0], l[1])),
                    &mut rng,
                );
                let posed = objects::build_design(v.obj_id, &v.design, &d, &rest);
                assert_eq!(
                    posed.part_labels, scanned.part_labels,
                    "object {}",
                    v.obj_id
                );
                let moved = rigid_positions(&posed)
                    .iter()
                    .zip(&reference)
                    .map(|(a, b)| a.distance(*b))
                    .fold(0.0f32, f32::max);
                assert!(
                    moved < 2e-6,
                    "object {} rest {name}: rigid part moved {moved} m",
                    v.obj_id
                );
                // Resting on the table: nothing below it in the rest pose.
                let world = posed.rest_rotation;
                let lowest = posed
                    .mesh
                    .positions
                    .iter()
                    .map(|p| (world * *p).z + posed.rest_height_m)
                    .fold(f32::MAX, f32::min);
                assert!(
                    lowest > -1e-4,
                    "object {} rest {name}: {lowest} m below the table",
                    v.obj_id
                );
            }
        }
    }
}

#[test]
fn every_view_of_a_scene_sees_the_rigid_part_at_the_same_world_pose() {
    let ds = Dataset::open(clean_set()).unwrap();
    for split in [Split::Train, Split::Test] {
        for scene in ds.scenes(split) {
            let cams = ds.scene_camera(split, scene).unwrap();
            let gt = ds.scene_gt(split, scene).unwrap().unwrap();
            let mut first: Option<partpose::geometry::Pose> = None;
            for (im, inst) in &gt {
                let world = cams[im]
                    .world_from_camera
                    .unwrap()
                    .compose(&inst[0].camera_from_object);
                match &first {
                    None => first = Some(world),
                    Some(f) => {
                        let dt = (f.translation - world.translation).length();
                        assert!(
                            dt < 1e-5,
                            "scene {scene} image {im}: world pose moved {dt} m"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn masks_agree_with_depth_and_the_model_at_its_ground_truth_pose() {
    let ds = Dataset::open(clean_set()).unwrap();
    assert_eq!(
        ds.problems(partpose::dataset::CheckDepth::Full),
        Vec::<partpose::dataset::Problem>::new()
    );
    let set = variants::variants(SEED, 2);
    let mut checked = 0;
    for scene in ds.scenes(Split::Test) {
        let gt = ds.scene_gt(Split::Test, scene).unwrap().unwrap();
        for (im_id, instances) in gt {
            let inst = &instances[0];
            let v = &set[(inst.obj_id - 1) as usize];
            // The rigid part alone: the flexible part lies elsewhere in every capture.
            let mut mesh = Mesh::load(&ds.model_path(inst.obj_id).unwrap()).unwrap();
            let labels = v.scanned().part_labels;
            mesh.triangles = mesh
                .triangles
                .iter()
                .zip(&labels)
                .filter(|(_, l)| **l == PART_RIGID)
                .map(|(t, _)| *t)
                .collect();
            let n = mesh.triangles.len();
            let caster = RayCaster::with_labels(&mesh, vec![PART_RIGID; n]).unwrap();
            let id = ImageId {
                split: Split::Test,
                scene_id: scene,
                im_id,
            };
            let cam = ds.camera(id).unwrap();
            let k = ds.intrinsics(id).unwrap();
            let img = caster.cast(&k, &inst.camera_from_object);
            let depth = ds.load_depth(id).unwrap().depth_m;
            let mask = |kind| -> Vec<bool> {
                ds.load_mask(id, kind, 0)
                    .unwrap()
                    .pixels()
                    .map(|p| p.0[0] > 0)
                    .collect()
            };
            let (rigid, visib) = (mask(MaskKind::Rigid), mask(MaskKind::Visib));
            // Quantisation of the depth PNG, plus float slack.
            let tol = 0.5 * cam.depth_scale / 1000.0 + 2e-5;
            let (mut in_mask, mut agree, mut hidden, mut hidden_ok) = (0, 0, 0, 0);
            for i in 0..rigid.len() {
                assert!(
                    !rigid[i] || visib[i],
                    "{scene}/{im_id}: rigid pixel {i} not visible"
                );
                let model_rigid = img.triangle[i] != NO_TRIANGLE && img.label[i] == PART_RIGID;
                if rigid[i] {
                    in_mask += 1;
                    agree += (model_rigid && (depth[i] - img.depth_m[i]).abs() <= tol) as usize;
                } else if model_rigid {
                    // Not visible: something nearer covers it, or the sensor had no reading.
                    hidden += 1;
                    hidden_ok += (depth[i] == 0.0 || depth[i] < img.depth_m[i] - tol) as usize;
                }
            }
            if in_mask > 50 {
                let f = agree as f32 / in_mask as f32;
                assert!(
                    f > 0.97,
                    "{scene}/{im_id}: {agree}/{in_mask} rigid pixels agree"
                );
                checked += 1;
            }
            if hidden > 50 {
                let f = hidden_ok as f32 / hidden as f32;
                assert!(
                    f > 0.97,
                    "{scene}/{im_id}: {hidden_ok}/{hidden} hidden pixels covered"
                );
            }
        }
    }
    assert!(
        checked >= 8,
        "only {checked} images had a visible rigid part"
    );
}

#[test]
fn every_mesh_format_loads_to_the_same_geometry() {
    let root = clean_set();
    let set = variants::variants(SEED, 2);
    for v in &set {
        let load = |ext: &str| {
            Mesh::load(
                &root
                    .join("models")
                    .join("formats")
                    .join(format!("obj_{:06}.{ext}", v.obj_id)),
            )
            .unwrap_or_else(|e| panic!("object {} .{ext}: {e}", v.obj_id))
        };
        let ply = load("ply");
        assert_eq!(ply.triangles.len(), v.scanned().mesh.triangles.len());
        for ext in ["obj", "glb"] {
            let mut other = load(ext);
            other.bake_texture_into_colors();
            assert_eq!(
                other.triangles.len(),
                ply.triangles.len(),
                "object {} .{ext}: triangle count",
                v.obj_id
            );
            // Same triangles in the same order, corner by corner (a loader may renumber
            // vertices).
            let (mut dp, mut dc) = (0.0f32, 0.0f32);
            for (a, b) in other.triangles.iter().zip(&ply.triangles) {
                for k in 0..3 {
                    let (i, j) = (a[k] as usize, b[k] as usize);
                    dp = dp.max(other.positions[i].distance(ply.positions[j]));
                    dc = dc.max((other.colors[i] - ply.colors[j]).abs().max_element());
                }
            }
            assert!(
                dp < 1e-6,
                "object {} .{ext}: positions differ by {dp} m",
                v.obj_id
            );
            assert!(
                dc <= 1.0 / 255.0 + 1e-4,
                "object {} .{ext}: colours differ by {dc}",
                v.obj_id
            );
        }
        // models/ holds the instance's own format, and it is the one the dataset reads.
        let ds = Dataset::open(root).unwrap();
        let path = ds.model_path(v.obj_id).unwrap();
        assert_eq!(path.extension().unwrap(), v.format.as_str());
    }
}

#[test]
fn instances_differ_from_each_other_and_from_the_demo_objects() {
    let set = variants::variants(1000, 10);
    assert_eq!(set.len(), 30);
    let demo: Vec<glam::Vec3> = (1..=6)
        .map(|id| objects::scanned(id).unwrap().rigid_half_size)
        .collect();
    let mut families = BTreeSet::new();
    for cat in variants::CATEGORIES {
        let sizes: Vec<glam::Vec3> = set
            .iter()
            .filter(|v| v.category == cat)
            .map(|v| {
                families.insert(v.family.clone());
                v.scanned().rigid_half_size
            })
            .collect();
        // Box volumes of the rigid parts (cm³) spread over at least a factor of 2.5.
        let volume: Vec<f32> = sizes.iter().map(|s| 8e6 * s.x * s.y * s.z).collect();
        let (lo, hi) = volume
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), x| (l.min(*x), h.max(*x)));
        assert!(
            hi / lo > 2.5,
            "{cat:?}: rigid boxes {lo:.1}–{hi:.1} cm³, too alike"
        );
        for (i, a) in sizes.iter().enumerate() {
            for b in &sizes[i + 1..] {
                assert!(
                    (*a - *b).length() > 1e-4,
                    "{cat:?}: two instances of one size"
                );
            }
            for d in &demo {
                assert!(
                    (*a - *d).length() > 5e-4,
                    "{cat:?}: an instance is a demo object"
                );
            }
        }
    }
    for f in ["housing", "pouch", "buckle", "clip", "tag", "carabiner"] {
        assert!(families.contains(f), "no {f} among {families:?}");
    }
    // The pouch family's caps span the 15–40 mm diameters.
    let caps: Vec<f32> = set
        .iter()
        .filter_map(|v| match &v.design {
            objects::Design::Pouch(p) => Some(2000.0 * p.cap_radius),
            _ => None,
        })
        .collect();
    assert!(caps.iter().all(|c| (15.0..=40.0).contains(c)), "{caps:?}");
}

#[test]
fn the_reporting_set_covers_every_capture_condition() {
    let cfg = SynthConfig {
        seed: 1000,
        variants: Some(VariantConfig::default()),
        ..SynthConfig::default()
    };
    let vc = cfg.variants.clone().unwrap();
    let scenes = plan(&cfg, &vc);
    let test: Vec<_> = scenes
        .iter()
        .filter(|(s, _, _)| *s == Split::Test)
        .map(|(_, _, r)| r)
        .collect();
    let mut seen: BTreeMap<&str, BTreeSet<String>> = BTreeMap::new();
    for r in &test {
        seen.entry("sensor").or_default().insert(r.sensor.clone());
        seen.entry("depth_scale")
            .or_default()
            .insert(format!("{}", r.depth_scale));
        seen.entry("rest").or_default().insert(r.rest.clone());
        seen.entry("table").or_default().insert(r.table.clone());
        for l in &r.lighting {
            seen.entry("lighting").or_default().insert(l.clone());
        }
    }
    let want: [(&str, &[&str]); 5] = [
        (
            "sensor",
            &["realsense_640x480", "stereo_1280x720", "tof_wide_512x424"],
        ),
        ("depth_scale", &["0.1", "1", "0.05"]),
        ("rest", &["bottom", "upside_down", "side_a", "side_b"]),
        (
            "lighting",
            &["coloured", "several_lights", "dim", "glossy", "plain"],
        ),
        (
            "table",
            &["textured", "plain", "plain_like_object", "tiles", "dark"],
        ),
    ];
    for (key, values) in want {
        for v in values {
            assert!(
                seen[key].contains(*v),
                "{key} {v} never occurs in the test scenes: {:?}",
                seen[key]
            );
        }
    }
    let count = |f: &dyn Fn(&&&variants::SceneVariant) -> bool| test.iter().filter(f).count();
    assert!(
        count(&|r| r.lean_rad != 0.0) >= 5,
        "too few leaning rest poses"
    );
    assert!(count(&|r| r.crossing) >= 5, "too few crossings");
    assert!(count(&|r| r.occluder) >= 10, "too few occluders");
    assert!(count(&|r| r.same_category_distractors > 0) == test.len());
    // Sensors change between scenes of one object, not only between objects.
    let mut per_obj: BTreeMap<u32, BTreeSet<String>> = BTreeMap::new();
    for r in &test {
        per_obj
            .entry(r.obj_id)
            .or_default()
            .insert(r.sensor.clone());
    }
    assert!(per_obj.values().filter(|s| s.len() > 1).count() >= 15);
}

#[test]
fn occlusion_is_recorded_per_image() {
    let root = clean_set();
    let ds = Dataset::open(root).unwrap();
    let mut fractions = Vec::new();
    for scene in ds.scenes(Split::Test) {
        let text =
            std::fs::read_to_string(ds.scene_dir(Split::Test, scene).join("scene_gt_info.json"))
                .unwrap();
        let info: BTreeMap<u32, Vec<variants::Visibility>> = serde_json::from_str(&text).unwrap();
        for (im_id, v) in info {
            let v = v[0];
            let id = ImageId {
                split: Split::Test,
                scene_id: scene,
                im_id,
            };
            let visible = ds
                .load_mask(id, MaskKind::Rigid, 0)
                .unwrap()
                .pixels()
                .filter(|p| p.0[0] > 0)
                .count();
            assert_eq!(v.rigid_px_count_visib, visible, "{scene}/{im_id}");
            assert!(v.rigid_px_count_visib <= v.rigid_px_count_all);
            assert!((0.0..=1.0).contains(&v.rigid_visib_fract));
            fractions.push(v.rigid_visib_fract);
        }
    }
    assert!(!fractions.is_empty());
}

#[test]
fn the_same_seed_writes_the_same_variant_bytes() {
    let mut cfg = small_variant_config(true);
    if let Some(vc) = &mut cfg.variants {
        vc.per_category = 1;
        vc.test_patterns = 1;
        vc.test_views = 1;
    }
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    synthesize(a.path(), &cfg, &|_, _| {}).unwrap();
    synthesize(b.path(), &cfg, &|_, _| {}).unwrap();
    let read = |root: &Path, rel: &str| std::fs::read(root.join(rel)).unwrap();
    for rel in [
        "models/variants.json",
        "models/rigid_parts.json",
        "models/obj_000001.ply",
        "test/000001/rgb/000000.png",
        "test/000001/depth/000000.png",
        "reference/obj_000002/rgb.png",
    ] {
        assert!(read(a.path(), rel) == read(b.path(), rel), "{rel} differs");
    }
}
