//! A BOP-format capture of rigid, untextured objects with real-sensor-like depth
//! (`tests/data/bop_rigid/fixture.rs`): the same code as for the demo estimates them correctly
//! with the whole-box ROI, and bad inputs give errors naming the file and field, or recorded
//! per-image failures, with the CSV still valid.

mod common;

use common::{copy_dir, jsonl, partpose};

#[path = "data/bop_rigid/fixture.rs"]
mod fixture;

use partpose::dataset::{read_results_csv, Dataset, MaskKind, Split};
use partpose::geometry::rotation_error_rad;
use partpose::mesh::Mesh;
use partpose::perception::Observation;
use partpose::pose::{self, Anchor, EstimatorConfig, ObjectModel};
use partpose::render::{RenderConfig, Renderer};
use partpose::roi::RoiParams;
use std::path::Path;

/// Views per object and the camera's azimuth step between them.
const VIEWS: u32 = 3;
const STEP_DEG: f32 = 50.0;

fn fixture() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| fixture::build(VIEWS, STEP_DEG)).path()
}

/// Writes the fixture to `PARTPOSE_BOP_RIGID_OUT` for a look (`--ignored`).
#[test]
#[ignore]
fn write_fixture() {
    let out = std::env::var("PARTPOSE_BOP_RIGID_OUT").unwrap_or("/tmp/bop_rigid".into());
    fixture::write(Path::new(&out), 8, 20.0);
}

/// The capture reads back as written: 1 mm depth steps, the sensor's holes, the ground truth.
#[test]
fn capture_is_valid_bop_with_sensor_like_depth() {
    let ds = Dataset::open(fixture()).unwrap();
    assert!(
        ds.problems(partpose::dataset::CheckDepth::Full).is_empty(),
        "{:?}",
        ds.problems(partpose::dataset::CheckDepth::Full)
    );
    assert_eq!(
        ds.images(Split::Test, None).unwrap().len(),
        2 * VIEWS as usize
    );
    let id = ds.images(Split::Test, Some(1)).unwrap()[0];
    let cam = ds.camera(id).unwrap();
    assert_eq!(cam.depth_scale, 1.0);
    assert!(cam.world_from_camera.is_some());
    let depth = ds.load_depth(id).unwrap();
    let mask = ds.load_mask(id, MaskKind::Visib, 0).unwrap();
    let on_object: Vec<f32> = depth
        .depth_m
        .iter()
        .zip(mask.pixels())
        .filter(|(_, m)| m.0[0] > 0)
        .map(|(z, _)| *z)
        .collect();
    let holes = on_object.iter().filter(|z| **z == 0.0).count();
    // Edge and grazing holes plus dropouts, as a real sensor leaves on a small object.
    assert!(
        holes > on_object.len() / 50 && holes < on_object.len() / 2,
        "{holes} holes of {}",
        on_object.len()
    );
    // Whole millimetres (depth_scale 1.0) at about the camera distance.
    for z in on_object.iter().filter(|z| **z > 0.0) {
        let mm = z * 1000.0;
        assert!(
            (mm - mm.round()).abs() < 1e-3 && (0.3..0.5).contains(z),
            "{z}"
        );
    }
}

/// With the whole-box ROI and the ROI position from the object's mask, every view of both
/// untextured objects is estimated within 10 mm and 0.3 rad (PartPose's success is 30 mm).
#[test]
fn whole_box_estimates_are_correct_on_rigid_objects() {
    let ds = Dataset::open(fixture()).unwrap();
    let cfg = EstimatorConfig::default();
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mut report = Vec::new();
    for obj_id in fixture::OBJECTS {
        let mesh = Mesh::load(&ds.model_path(obj_id).unwrap()).unwrap();
        assert!(mesh.colors.is_empty() && mesh.texture.is_none());
        let model = ObjectModel::new(&mut renderer, obj_id, &mesh, &cfg).unwrap();
        let gt = ds.scene_gt(Split::Test, obj_id).unwrap().unwrap();
        for id in ds.images(Split::Test, Some(obj_id)).unwrap() {
            let truth = gt[&id.im_id][0].camera_from_object;
            let (rgb, depth, k) = (
                ds.load_rgb(id).unwrap(),
                ds.load_depth(id).unwrap(),
                ds.intrinsics(id).unwrap(),
            );
            let m = ds.load_mask(id, MaskKind::Visib, 0).unwrap();
            let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
            let pos = partpose::roi::position(&mask, &depth, &k, &Default::default()).unwrap();
            let obs = Observation {
                rgb: &rgb,
                depth: &depth,
                intrinsics: &k,
            };
            let anchor = Anchor {
                p_camera: pos.p_camera,
                mask: Some(&mask),
            };
            let e = pose::estimate(
                &mut renderer,
                &model,
                obs,
                &anchor,
                &RoiParams::WHOLE_BOX,
                &cfg,
            )
            .unwrap();
            let t_mm = (e.camera_from_object.translation - truth.translation).length() * 1000.0;
            let r = rotation_error_rad(&e.camera_from_object.rotation, &truth.rotation);
            report.push(format!(
                "obj {obj_id} im {}: {t_mm:.1} mm {r:.3} rad",
                id.im_id
            ));
            assert!(t_mm <= 10.0 && r <= 0.3, "{report:#?}");
        }
    }
}

/// The estimate job end to end (keypoint transfer, segmentation, whole-box ROI) on the
/// capture: a valid CSV in pair order, the same poses with one worker thread as with two, and
/// most views correct.
#[test]
fn estimate_job_on_the_capture() {
    let dir = tempfile::tempdir().unwrap();
    let run = |jobs: &str, out: &Path| {
        partpose()
            .args(["estimate", "--training-free", "--quiet", "--jobs", jobs])
            .arg("--dataset")
            .arg(fixture())
            .arg("--out")
            .arg(out)
            .assert()
            .success();
        read_results_csv(out).unwrap()
    };
    let out = dir.path().join("results.csv");
    let rows = run("2", &out);
    let single = run("1", &dir.path().join("single.csv"));
    let key =
        |r: &partpose::dataset::Estimate| (r.scene_id, r.im_id, r.obj_id, r.camera_from_object);
    assert_eq!(
        rows.iter().map(key).collect::<Vec<_>>(),
        single.iter().map(key).collect::<Vec<_>>()
    );
    let lines = jsonl(&dir.path().join("results.jsonl"));
    assert_eq!(lines.len(), 2 * VIEWS as usize);
    let order: Vec<(u64, u64)> = lines
        .iter()
        .map(|l| {
            (
                l["scene_id"].as_u64().unwrap(),
                l["im_id"].as_u64().unwrap(),
            )
        })
        .collect();
    let mut sorted = order.clone();
    sorted.sort();
    assert_eq!(order, sorted, "lines in pair order");
    let ok = lines
        .iter()
        .filter(|l| {
            l["t_err_mm"].as_f64().is_some_and(|t| t <= 30.0)
                && l["r_err_rad"].as_f64().is_some_and(|r| r <= 0.3)
        })
        .count();
    assert_eq!(
        rows.len(),
        lines.iter().filter(|l| l["status"] == "ok").count()
    );
    assert!(ok >= 2 * VIEWS as usize - 1, "{ok} correct: {lines:#?}");
}

/// A scene without depth images is a recorded failure per image naming the missing file; the
/// other scene is estimated and the CSV holds exactly its rows.
#[test]
fn a_scene_without_depth_fails_per_image_and_the_csv_stays_valid() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("capture");
    copy_dir(fixture(), &root);
    std::fs::remove_dir_all(root.join("test/000001/depth")).unwrap();
    let out = dir.path().join("results.csv");
    let run = partpose()
        .args(["estimate", "--training-free", "--gt-rigid-mask", "--quiet"])
        .arg("--dataset")
        .arg(&root)
        .arg("--out")
        .arg(&out)
        .assert()
        .code(3);
    let stderr = String::from_utf8_lossy(&run.get_output().stderr).into_owned();
    let said = format!("{VIEWS} of {} pairs failed", 2 * VIEWS);
    assert!(stderr.contains(&said), "{stderr}");
    let lines = jsonl(&dir.path().join("results.jsonl"));
    assert_eq!(lines.len(), 2 * VIEWS as usize);
    for l in &lines {
        if l["scene_id"] == 1 {
            assert_eq!(l["status"], "failed");
            let reason = l["reason"].as_str().unwrap();
            let file = format!("000001/depth/{:06}.png", l["im_id"].as_u64().unwrap());
            assert!(reason.contains(&file), "{reason}");
        } else {
            assert_eq!(l["status"], "ok", "{l}");
        }
    }
    let rows = read_results_csv(&out).unwrap();
    assert_eq!(rows.len(), VIEWS as usize);
    assert!(rows.iter().all(|r| r.scene_id == 2 && r.time_s > 0.0));
}

/// A depth_scale of 0 in one scene_camera entry fails that image's row, naming the file and
/// the field, while the rest of the batch runs; an ROI outside [0, 1] is refused before any
/// work.
#[test]
fn zero_depth_scale_fails_its_image_and_out_of_range_roi_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("capture");
    copy_dir(fixture(), &root);
    let cams = root.join("test/000002/scene_camera.json");
    let text = std::fs::read_to_string(&cams).unwrap();
    assert!(text.contains("\"depth_scale\": 1}"), "{text}");
    std::fs::write(
        &cams,
        text.replacen("\"depth_scale\": 1}", "\"depth_scale\": 0}", 1),
    )
    .unwrap();
    let out = dir.path().join("r.csv");
    partpose()
        .args(["estimate", "--quiet", "--training-free", "--gt-rigid-mask"])
        .arg("--dataset")
        .arg(&root)
        .arg("--out")
        .arg(&out)
        .assert()
        .code(3);
    let lines = jsonl(&dir.path().join("r.jsonl"));
    assert_eq!(lines.len(), 2 * VIEWS as usize);
    for l in &lines {
        if l["scene_id"] == 2 && l["im_id"] == 0 {
            let e = l["reason"].as_str().unwrap();
            assert!(
                e.contains("`0.depth_scale`")
                    && e.contains("must be a positive number, got 0")
                    && e.contains("000002/scene_camera.json"),
                "{e}"
            );
        } else {
            assert_eq!(l["status"], "ok", "{l}");
        }
    }
    assert_eq!(
        read_results_csv(&out).unwrap().len(),
        2 * VIEWS as usize - 1
    );
    let a = partpose()
        .args(["estimate", "--scene", "1", "--roi", "0.5,1.5,0.5,0.5"])
        .arg("--dataset")
        .arg(&root)
        .arg("--out")
        .arg(dir.path().join("r2.csv"))
        .assert()
        .failure();
    let e = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(e.contains("`my` = 1.5 is outside [0, 1]"), "{e}");
}

/// A learned ROI is taken by default only from a study learned on the dataset's own mesh: run
/// from a folder holding the shipped demo study of object 1, `estimate` on this capture (whose
/// object 1 is another mesh) uses the whole box and says why; the same study recorded with
/// this capture's mesh is used.
#[test]
fn a_shipped_study_of_another_mesh_is_not_used_by_default() {
    let cwd = tempfile::tempdir().unwrap();
    let study = cwd.path().join("trials/obj_000001");
    std::fs::create_dir_all(&study).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/obj_000001/roi.json");
    std::fs::copy(&shipped, study.join("roi.json")).unwrap();
    let run = |name: &str| {
        let out = cwd.path().join(name).join("results.csv");
        let a = partpose()
            .current_dir(cwd.path())
            .args(["estimate", "--obj-id", "1", "--stride", "100", "--dataset"])
            .arg(fixture())
            .arg("--out")
            .arg(&out)
            .assert()
            .success();
        let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
        let config: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.with_extension("config.json")).unwrap(),
        )
        .unwrap();
        (stdout, config["rois"]["1"].clone())
    };
    let (stdout, roi) = run("other_mesh");
    assert!(
        stdout.contains("default whole box")
            && stdout.contains("trials/obj_000001/roi.json was learned on another mesh"),
        "{stdout}"
    );
    assert_eq!(roi["roi"]["md"], 1.0, "{roi}");
    assert_eq!(roi["roi"]["mx"], 0.5, "{roi}");

    // The same study, recorded as learned on this capture's mesh, is this object's ROI.
    let mut file = partpose::roi::RoiFile::read(&study.join("roi.json")).unwrap();
    let mesh = Dataset::open(fixture()).unwrap().model_path(1).unwrap();
    file.provenance.as_mut().unwrap().mesh_sha256 = Some(partpose::roi::mesh_hash(&mesh).unwrap());
    file.write(&study.join("roi.json")).unwrap();
    let (stdout, roi) = run("same_mesh");
    assert!(
        stdout.contains("from trials/obj_000001/roi.json"),
        "{stdout}"
    );
    assert_eq!(roi["roi"]["md"].as_f64().unwrap() as f32, file.roi.md);
    assert_eq!(roi["source"], "trials/obj_000001/roi.json");
}
