//! The generalisation floor: a small variant set from the reporting range (seed 1000, one
//! instance per category, images no default was chosen on) run through `partpose bench suite`
//! with the rigid part's box as ROI. A change that breaks the pipeline on
//! objects and captures it has never seen fails here. The full suite (ten instances per
//! category, the learned ROI too) is a bench: `partpose bench suite --seed 1000 --variants 10`.

use assert_cmd::Command;
use serde_json::Value;
use std::collections::BTreeMap;

/// 6 of 18 were right when the floor was last set (5 before the pose stage judged between
/// keypoint matches; docs/generalisation.md has the run and why the others fail); the floor
/// sits one image below so that one unlucky image is not a failure. Raise it when the
/// pipeline gets better on unseen objects.
const RIGID_BOX_FLOOR: usize = 5;
const IMAGES: usize = 18;

#[test]
fn the_reporting_floor_holds_on_unseen_objects_and_captures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("suite");
    let run = Command::cargo_bin("partpose")
        .unwrap()
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .args([
            "bench",
            "suite",
            "--seed",
            "1000",
            "--variants",
            "1",
            "--train-views",
            "1x2",
            "--test-views",
            "2x3",
            "--methods",
            "rigid_box",
            "--jobs",
            "2",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "suite failed:\n{stderr}");
    // The table a user reads: every category, both methods, the failure causes.
    for want in [
        "reporting seed",
        "| cable_attached |",
        "| pouch_drink |",
        "| string_like |",
        "rigid_box %",
        "## failures by cause",
        "a turn the image cannot show",
        "## worst instances",
    ] {
        assert!(
            stdout.contains(want),
            "no '{want}' in the tables:\n{stdout}"
        );
    }
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("suite.json")).unwrap()).unwrap();
    assert_eq!(report["reporting"], true);
    let mut success: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for item in report["items"].as_array().unwrap() {
        let e = success
            .entry(item["method"].as_str().unwrap().to_string())
            .or_default();
        e.1 += 1;
        e.0 += (item["outcome"] == "success") as usize;
        // Every pose-stage failure says whether the image could show its turn.
        let pose_stage = item["outcome"] == "search_miss" || item["outcome"] == "score";
        assert_eq!(
            item["looks_alike"].is_boolean(),
            pose_stage,
            "looks_alike on a {} item: {item}",
            item["outcome"]
        );
    }
    println!("{stdout}\nsuccess (of {IMAGES}): {success:?}");
    let (rigid, n) = success["rigid_box"];
    assert_eq!(n, IMAGES, "every test image estimated once");
    assert!(
        rigid >= RIGID_BOX_FLOOR,
        "rigid-box ROI: {rigid}/{n} below the floor of {RIGID_BOX_FLOOR}\n{stdout}"
    );
}
