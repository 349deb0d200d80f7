//! The track job on a BOP-format capture of rigid objects with a camera moving around them
//! (`tests/data/bop_rigid/fixture.rs`): a full estimate on the first image, tracking steps from
//! the camera-moved pose after it, re-initialisation when the track is lost, and its refusals.

mod common;

use common::{copy_dir, jsonl, partpose};

#[path = "data/bop_rigid/fixture.rs"]
mod fixture;

use partpose::dataset::{read_results_csv, read_scene_camera, write_scene_camera};
use std::path::Path;

/// Views per object of the small-step capture and the camera's azimuth step (degrees).
const VIEWS: u32 = 4;
const STEP_DEG: f32 = 20.0;

fn fixture() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| fixture::build(VIEWS, STEP_DEG)).path()
}

fn track(root: &Path, out: &Path, extra: &[&str]) -> Vec<serde_json::Value> {
    partpose()
        .args([
            "track",
            "--scene",
            "2",
            "--obj-id",
            "2",
            "--training-free",
            "--quiet",
        ])
        .args(extra)
        .arg("--dataset")
        .arg(root)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
    jsonl(&out.with_extension("jsonl"))
}

fn correct(l: &serde_json::Value, t_mm: f64, r_rad: f64) -> bool {
    l["t_err_mm"].as_f64().is_some_and(|t| t <= t_mm)
        && l["r_err_rad"].as_f64().is_some_and(|r| r <= r_rad)
}

/// With the camera's motion, every image after the first is a tracking step (no full
/// estimate, no re-initialisation) within 5 mm and 0.1 rad, and the CSV has a row per image.
#[test]
fn tracking_follows_the_camera_motion() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("track.csv");
    let lines = track(fixture(), &out, &["--motion", "camera"]);
    assert_eq!(lines.len(), VIEWS as usize);
    assert_eq!(lines[0]["mode"], "estimate");
    assert_eq!(lines[0]["reinitialised"], false);
    assert!(correct(&lines[0], 5.0, 0.1), "{}", lines[0]);
    for l in &lines[1..] {
        assert_eq!(l["mode"], "track", "{l}");
        assert_eq!(l["reinitialised"], false, "{l}");
        assert!(l["track_ms"].as_f64().is_some_and(|ms| ms > 0.0), "{l}");
        assert!(correct(l, 5.0, 0.1), "{l}");
    }
    let rows = read_results_csv(&out).unwrap();
    assert_eq!(
        rows.iter().map(|r| r.im_id).collect::<Vec<_>>(),
        (0..VIEWS).collect::<Vec<_>>()
    );
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("config.json")).unwrap())
            .unwrap();
    assert_eq!(config["track"]["iterations"], 2);
    assert_eq!(config["motion"], "camera");
}

/// Without the camera's motion, 60° between views loses the track: the line says
/// `"reinitialised": true` with the reason, and the full estimate that replaced it is correct.
#[test]
fn a_lost_track_is_reinitialised_and_says_so() {
    let wide = fixture::build(3, 60.0);
    let dir = tempfile::tempdir().unwrap();
    let lines = track(
        wide.path(),
        &dir.path().join("t.csv"),
        &["--motion", "none"],
    );
    let reinit: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l["reinitialised"] == true)
        .collect();
    assert!(!reinit.is_empty(), "{lines:#?}");
    for l in reinit {
        assert_eq!(l["mode"], "estimate");
        let lost = l["lost"].as_str().unwrap();
        assert!(lost.contains("below the lost thresholds"), "{lost}");
        assert!(correct(l, 10.0, 0.3), "{l}");
    }
}

/// `--motion camera` on a scene whose cameras have no pose names the file and the field;
/// an ROI outside [0, 1] names the parameter.
#[test]
fn pose_less_cameras_and_bad_roi_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("capture");
    copy_dir(fixture(), &root);
    let path = root.join("test/000002/scene_camera.json");
    let mut cams = read_scene_camera(&path).unwrap();
    for cam in cams.values_mut() {
        cam.world_from_camera = None;
    }
    write_scene_camera(&path, &cams).unwrap();
    let stderr = |extra: &[&str]| {
        let a = partpose()
            .args(["track", "--scene", "2", "--obj-id", "2", "--quiet"])
            .args(extra)
            .arg("--dataset")
            .arg(&root)
            .arg("--out")
            .arg(dir.path().join("t.csv"))
            .assert()
            .failure();
        String::from_utf8_lossy(&a.get_output().stderr).into_owned()
    };
    let e = stderr(&["--motion", "camera"]);
    assert!(
        e.contains("`0.cam_R_w2c`")
            && e.contains("--motion camera")
            && e.contains("000002/scene_camera.json"),
        "{e}"
    );
    let e = stderr(&["--roi", "0.5,0.5,0.5,1.5", "--motion", "none"]);
    assert!(e.contains("`md` = 1.5 is outside [0, 1]"), "{e}");
}

/// An image without depth is a failed line naming the file; the track goes on from the last
/// good pose and the CSV holds the other images.
#[test]
fn a_missing_depth_image_is_a_recorded_failure_and_the_track_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("capture");
    copy_dir(fixture(), &root);
    std::fs::remove_file(root.join("test/000002/depth/000001.png")).unwrap();
    let out = dir.path().join("t.csv");
    let lines = track(&root, &out, &[]);
    assert_eq!(lines[1]["status"], "failed");
    let reason = lines[1]["reason"].as_str().unwrap();
    assert!(reason.contains("000002/depth/000001.png"), "{reason}");
    assert_eq!(lines[2]["mode"], "track", "{}", lines[2]);
    assert!(correct(&lines[2], 5.0, 0.1), "{}", lines[2]);
    let rows = read_results_csv(&out).unwrap();
    assert_eq!(rows.len(), VIEWS as usize - 1);
    assert!(rows.iter().all(|r| r.im_id != 1));
}

/// Without `--scene`, an object that no scene's ground truth names is refused before any
/// work, naming the object and the split.
#[test]
fn an_object_in_no_scene_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("capture");
    copy_dir(fixture(), &root);
    std::fs::remove_dir_all(root.join("test/000001")).unwrap();
    let out = dir.path().join("t.csv");
    let a = partpose()
        .args(["track", "--obj-id", "1", "--training-free", "--quiet"])
        .arg("--dataset")
        .arg(&root)
        .arg("--out")
        .arg(&out)
        .assert()
        .failure();
    let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(
        err.contains("object 1 is in no scene's ground truth in the test split"),
        "{err}"
    );
    assert!(!out.with_extension("jsonl").exists());
}
