//! Issue 18 ("dependable on messy datasets"), the ROI and training side: a roi.json is refused
//! for another object or mesh unless `--force-roi`, `train` goes on past unreadable train
//! views and counts them, `--jobs 0` is refused everywhere, and a mesh over the rescoring
//! budget is decimated for the rescoring with a note in results.jsonl.

mod common;

use common::partpose;

use partpose::dataset::Dataset;
use partpose::mesh::{write_ply, Mesh};
use partpose::pipeline::Method;
use partpose::roi::{mesh_hash, Provenance, RoiFile, RoiParams, RoiSpec};
use partpose::train::{self, StudyOptions, StudyProgress, TrainConfig};
use std::path::{Path, PathBuf};

fn stderr_of(assert: &assert_cmd::assert::Assert) -> String {
    String::from_utf8_lossy(&assert.get_output().stderr).into_owned()
}

const ROI: RoiParams = RoiParams {
    mx: 0.4,
    my: 0.5,
    mz: 0.6,
    md: 0.3,
};

/// A roi.json for `obj_id` recording `mesh` as the mesh it was learned on (`None`: no
/// provenance, as a hand-written file).
fn write_roi(path: &Path, obj_id: u32, mesh: Option<&str>) {
    RoiFile {
        obj_id,
        roi: ROI,
        mask_weights: None,
        provenance: mesh.map(|m| Provenance {
            study: "somewhere".into(),
            best_trial: 0,
            objective: 0.1,
            trials: 1,
            failed_views: Some(0),
            unreadable_views: None,
            sampler: "tpe".into(),
            seed: 0,
            train_mask: false,
            mesh_sha256: Some(m.to_string()),
            config: serde_json::Value::Null,
        }),
    }
    .write(path)
    .unwrap();
}

#[test]
fn a_roi_json_for_another_object_or_mesh_is_refused_unless_forced() {
    let data = common::small_dataset(&[3], 1, 1, false);
    let ds = Dataset::open(data.path()).unwrap();
    let model = ds.model_path(3).unwrap();
    let right_mesh = mesh_hash(&model).unwrap();
    let other_mesh = "sha256:0000";
    let dir = tempfile::tempdir().unwrap();
    let roi_of =
        |spec: &RoiSpec, force: bool| Method::default().roi(Some(spec), force, dir.path(), &ds, 3);

    // Learned for object 5, asked for object 3.
    let other_object = dir.path().join("obj5.json");
    write_roi(&other_object, 5, Some(&right_mesh));
    let spec = RoiSpec::File(other_object.clone());
    let e = format!("{:#}", roi_of(&spec, false).unwrap_err());
    assert!(
        e.contains(&other_object.display().to_string())
            && e.contains("learned for object 5, not object 3")
            && e.contains("--force-roi"),
        "{e}"
    );
    let forced = roi_of(&spec, true).unwrap();
    assert_eq!(forced.roi, ROI);
    assert!(
        forced.source.contains("learned for object 5; --force-roi"),
        "{}",
        forced.source
    );

    // Learned for object 3 on another mesh, as a file and through its trials folder.
    let trials = dir.path().join("trials");
    let other = RoiFile::path_for(&trials, 3);
    write_roi(&other, 3, Some(other_mesh));
    for spec in [RoiSpec::File(other.clone()), RoiSpec::Dir(trials.clone())] {
        let e = format!("{:#}", roi_of(&spec, false).unwrap_err());
        assert!(
            e.contains(&other.display().to_string())
                && e.contains("another mesh")
                && e.contains(&model.display().to_string())
                && e.contains("--force-roi"),
            "{e}"
        );
        let forced = roi_of(&spec, true).unwrap();
        assert_eq!(forced.roi, ROI);
        assert!(forced.source.contains("another mesh; --force-roi"));
    }
    // Without --roi, the study in trials/ on another mesh gives the whole box, saying how to
    // use it anyway; --force-roi uses it.
    let default = Method::default().roi(None, false, &trials, &ds, 3).unwrap();
    assert_eq!(default.roi, RoiParams::WHOLE_BOX);
    assert!(default.source.contains("--force-roi"), "{}", default.source);
    let forced = Method::default().roi(None, true, &trials, &ds, 3).unwrap();
    assert_eq!(forced.roi, ROI);

    // The right object and mesh: used as it is.
    let right = dir.path().join("right.json");
    write_roi(&right, 3, Some(&right_mesh));
    let choice = roi_of(&RoiSpec::File(right.clone()), false).unwrap();
    assert_eq!(
        (choice.roi, choice.source),
        (ROI, right.display().to_string())
    );
    // No mesh recorded (hand-written, or older than the hash): used, and said unchecked.
    let old = dir.path().join("old.json");
    write_roi(&old, 3, None);
    let choice = roi_of(&RoiSpec::File(old), false).unwrap();
    assert_eq!(choice.roi, ROI);
    assert!(choice.source.contains("not checked"), "{}", choice.source);
}

#[test]
fn estimate_refuses_a_missing_or_foreign_roi_json_and_takes_it_with_force_roi() {
    let data = common::small_dataset(&[3], 1, 1, false);
    let dir = tempfile::tempdir().unwrap();
    let estimate = |roi: &Path, extra: &[&str], out: &str| {
        let mut cmd = partpose();
        cmd.args(["estimate", "--quiet", "--obj-id", "3", "--dataset"])
            .arg(data.path())
            .arg("--trials")
            .arg(dir.path().join("no_trials"))
            .arg("--roi")
            .arg(roi)
            .args(extra)
            .arg("--out")
            .arg(dir.path().join(out));
        cmd
    };
    let missing = PathBuf::from("/nonexistent.json");
    let e = stderr_of(&estimate(&missing, &[], "a.csv").assert().failure());
    assert!(
        e.contains("/nonexistent.json") && e.contains("no such file"),
        "{e}"
    );

    let foreign = dir.path().join("obj5_roi.json");
    write_roi(&foreign, 5, None);
    let e = stderr_of(&estimate(&foreign, &[], "b.csv").assert().failure());
    assert!(
        e.contains("obj5_roi.json") && e.contains("learned for object 5, not object 3"),
        "{e}"
    );
    assert!(
        !dir.path().join("b.jsonl").exists(),
        "nothing is estimated with a refused ROI"
    );

    estimate(&foreign, &["--force-roi"], "c.csv")
        .assert()
        .success();
    let jsonl = std::fs::read_to_string(dir.path().join("c.jsonl")).unwrap();
    let line: serde_json::Value = serde_json::from_str(jsonl.lines().next().unwrap()).unwrap();
    let source = line["roi_source"].as_str().unwrap();
    assert!(
        source.contains("learned for object 5; --force-roi"),
        "{source}"
    );
    assert_eq!(line["roi"]["md"], 0.3);
}

/// The lines a study reports, kept.
#[derive(Default)]
struct Lines {
    info: Vec<String>,
    warnings: Vec<String>,
}

impl StudyProgress for Lines {
    fn info(&mut self, text: &str) {
        self.info.push(text.to_string());
    }
    fn warning(&mut self, text: &str) {
        self.warnings.push(text.to_string());
    }
}

fn study_options(study: PathBuf, trials: usize) -> StudyOptions {
    StudyOptions {
        obj_id: 3,
        study: Some(study),
        trials,
        sampler: partpose::optimize::SamplerKind::Random,
        seed: 0,
        train_mask: false,
        jobs: 1,
        config: TrainConfig {
            anchor_every: 0,
            ..TrainConfig::default()
        },
        estimator_given: false,
        stages: Default::default(),
    }
}

#[test]
fn train_counts_unreadable_views_as_failed_and_refuses_when_none_can_be_read() {
    let data = common::train_dataset(&[3], 1, 4, false);
    let ds = Dataset::open(data.path()).unwrap();
    let ids = train::train_images(&ds, 3).unwrap();
    assert_eq!(ids.len(), 4);
    // One rgb missing, one depth truncated.
    let missing = ds.rgb_path(ids[0]);
    std::fs::remove_file(&missing).unwrap();
    let truncated = ds.depth_path(ids[1]);
    let bytes = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut lines = Lines::default();
    let out = train::run_study(&ds, &study_options(dir.path().join("a"), 2), &mut lines)
        .expect("the study goes on past unreadable views");
    assert_eq!(out.completed, 2);
    let p = out.roi.provenance.as_ref().unwrap();
    assert_eq!(p.unreadable_views, Some(2), "{p:?}");
    assert!(p.failed_views.unwrap() >= 2, "{p:?}");
    let summary = lines.info.join("\n");
    assert!(summary.contains("4 train views"), "{summary}");
    assert!(summary.contains("2 unreadable"), "{summary}");
    let warnings = lines.warnings.join("\n");
    for path in [&missing, &truncated] {
        let name = path.file_name().unwrap().to_string_lossy();
        assert!(warnings.contains(&*name), "{name} not in {warnings}");
    }
    assert!(warnings.contains("skipped"), "{warnings}");

    // Every view unreadable: an error naming the object and the first reason.
    for id in &ids[1..] {
        let _ = std::fs::remove_file(ds.rgb_path(*id));
    }
    let e = train::run_study(
        &ds,
        &study_options(dir.path().join("b"), 2),
        &mut Lines::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("none of the 4 train views of object 3")
            && e.contains(&*missing.file_name().unwrap().to_string_lossy()),
        "{e}"
    );
}

#[test]
fn jobs_zero_is_refused_by_train_and_demo() {
    let data = common::train_dataset(&[3], 1, 2, false);
    let dir = tempfile::tempdir().unwrap();
    let study = dir.path().join("study");
    let e = stderr_of(
        &partpose()
            .args(["train", "--obj-id", "3", "--trials", "1", "--jobs", "0"])
            .arg("--dataset")
            .arg(data.path())
            .arg("--study")
            .arg(&study)
            .assert()
            .failure(),
    );
    assert!(e.contains("--jobs must be at least 1"), "{e}");
    assert!(!study.exists(), "no study is opened");

    let demo = dir.path().join("demo");
    let e = stderr_of(
        &partpose()
            .args(["demo", "--jobs", "0", "--out"])
            .arg(&demo)
            .assert()
            .failure(),
    );
    assert!(e.contains("--jobs must be at least 1"), "{e}");
    assert!(!demo.exists(), "the demo starts nothing");
}

#[test]
fn a_mesh_over_the_rescoring_budget_is_decimated_and_the_pose_still_found() {
    let data = common::small_dataset(&[3], 1, 1, false);
    let ds = Dataset::open(data.path()).unwrap();
    let path = ds.model_path(3).unwrap();
    // 16 times the triangles, the same surface (a dense scan of the same object).
    let dense = Mesh::load(&path).unwrap().subdivided().subdivided();
    let triangles = dense.triangles.len();
    assert!(triangles > 100_000, "{triangles}");
    write_ply(&path, &dense).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("estimator.json");
    // 0.5 per pixel of the 96 px fine crop: a budget of 4608 triangles.
    std::fs::write(&config, r#"{"rescore_triangles_per_px": 0.5}"#).unwrap();
    partpose()
        .args(["estimate", "--quiet", "--obj-id", "3", "--roi", "rigid-box"])
        .arg("--dataset")
        .arg(data.path())
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(dir.path().join("r.csv"))
        .assert()
        .success();
    let jsonl = std::fs::read_to_string(dir.path().join("r.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(!lines.is_empty());
    for l in &lines {
        assert_eq!(l["status"], "ok", "{l}");
        let d = &l["rescoring_decimated"];
        assert_eq!(d["budget"], 4608, "{l}");
        let (from, to) = (
            d["from_triangles"].as_u64().unwrap(),
            d["to_triangles"].as_u64().unwrap(),
        );
        assert!(from > 4608 && from <= triangles as u64, "{d}");
        assert!(to <= 4608 && to > 1000, "{d}");
        let (t, r) = (
            l["t_err_mm"].as_f64().unwrap(),
            l["r_err_rad"].as_f64().unwrap(),
        );
        assert!(t <= 30.0 && r <= 0.3, "the pose is still found: {l}");
    }
}
