//! `partpose eval` on an articulated object: the box fixture given a three-link URDF, joint
//! states in its scene_gt and a hand-written results.jsonl; summary.json's per-part and
//! per-joint rows and the report's "Articulated objects" section checked against hand-computed
//! values, and a URDF that does not load turned into a warning.

use assert_cmd::Command;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/eval/box")
}

/// Base with a lid on a revolute hinge and a drawer on a prismatic slide (box visuals, so no
/// mesh files are needed).
const URDF: &str = r#"<robot name="cabinet">
  <link name="base"><visual><geometry><box size="0.1 0.06 0.02"/></geometry></visual></link>
  <link name="lid"><visual><geometry><box size="0.1 0.06 0.01"/></geometry></visual></link>
  <link name="drawer"><visual><geometry><box size="0.05 0.05 0.02"/></geometry></visual></link>
  <joint name="hinge" type="revolute"><parent link="base"/><child link="lid"/>
    <origin xyz="0 0.03 0.01"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="base"/><child link="drawer"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.05" effort="1" velocity="1"/></joint>
</robot>
"#;

fn part(link: &str, rot_err_deg: f64, trans_err_mm: f64, iou_3d: f64, success: bool) -> Value {
    json!({
        "link": link,
        "part_id": 101,
        "camera_from_part": {"rotation": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                             "translation": [0.0, 0.0, 0.5]},
        "error": {"rot_err_deg": rot_err_deg, "trans_err_mm": trans_err_mm,
                  "iou_3d": iou_3d, "success": success},
    })
}

fn journal_line(im_id: u32, ok: bool, articulated: Option<Value>) -> Value {
    let mut v = json!({
        "pair": im_id, "scene_id": 1, "im_id": im_id, "obj_id": 1,
        "status": if ok { "ok" } else { "failed" },
        "reason": if ok { Value::Null } else { json!("pose: no hypothesis") },
        "method": "partpose", "score": if ok { json!(0.9) } else { Value::Null },
        "hypotheses": 0, "refined": 0, "perception_ms": 1.0, "time_s": 0.5,
    });
    if let Some(a) = articulated {
        v["articulated"] = a;
    }
    v
}

fn articulated(parts: Vec<Value>, hinge_deg: f64, slide_mm: f64) -> Value {
    json!({
        "anchor": "base", "parts": parts,
        "joint_states_gt": {"hinge": 0.1, "slide": 0.01},
        "joint_errors": {"hinge": hinge_deg, "slide": slide_mm},
        "score_before": 0.5, "score": 0.6, "evaluations": 10, "time_ms": 3.0,
    })
}

/// The box fixture with `urdf` as object 1's URDF, joint states in images 0–3 (not 4) and a
/// results.jsonl beside results.csv.
fn dataset(urdf: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("models")).unwrap();
    std::fs::create_dir_all(dir.path().join("test/000001")).unwrap();
    for f in [
        "models/models_info.json",
        "models/obj_000001.ply",
        "test/000001/scene_camera.json",
        "results.csv",
    ] {
        std::fs::copy(fixture().join(f), dir.path().join(f)).unwrap();
    }
    std::fs::write(dir.path().join("models/obj_000001.urdf"), urdf).unwrap();
    let gt_path = fixture().join("test/000001/scene_gt.json");
    let mut gt: Value = serde_json::from_str(&std::fs::read_to_string(gt_path).unwrap()).unwrap();
    for im in ["0", "1", "2", "3"] {
        gt[im][0]["joint_states"] = json!({"hinge": 0.1, "slide": 0.01});
    }
    std::fs::write(
        dir.path().join("test/000001/scene_gt.json"),
        serde_json::to_string_pretty(&gt).unwrap(),
    )
    .unwrap();
    let lines = [
        journal_line(
            0,
            true,
            Some(articulated(
                vec![
                    part("base", 2.0, 10.0, 0.8, true),
                    part("lid", 10.0, 40.0, 0.3, false),
                    part("drawer", 1.0, 5.0, 0.9, true),
                ],
                4.0,
                5.0,
            )),
        ),
        journal_line(
            1,
            true,
            Some(articulated(
                vec![
                    part("base", 4.0, 20.0, 0.6, true),
                    part("lid", 6.0, 20.0, 0.55, true),
                    part("drawer", 3.0, 35.0, 0.4, false),
                ],
                2.0,
                7.0,
            )),
        ),
        // Failed: its three parts are missing.
        journal_line(2, false, None),
        // Ok without `articulated` (the joint search could not use the truth): not counted.
        journal_line(3, true, None),
        // No ground-truth joint states in image 4: not counted.
        journal_line(4, false, None),
    ];
    let text: String = lines.iter().map(|l| format!("{l}\n")).collect();
    std::fs::write(dir.path().join("results.jsonl"), text).unwrap();
    dir
}

fn eval(root: &Path, out: &Path) -> String {
    let output = Command::cargo_bin("partpose")
        .unwrap()
        .args(["eval", "--no-overlays", "--dataset"])
        .arg(root)
        .arg("--results")
        .arg(root.join("results.csv"))
        .arg("--out")
        .arg(out)
        .assert()
        .success();
    String::from_utf8_lossy(&output.get_output().stdout).into_owned()
}

fn close(v: &Value, want: f64) -> bool {
    v.as_f64().is_some_and(|x| (x - want).abs() <= 1e-9)
}

#[test]
fn eval_reports_per_part_and_per_joint_results_of_an_articulated_object() {
    let ds = dataset(URDF);
    let out = tempfile::tempdir().unwrap();
    let stdout = eval(ds.path(), out.path());
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    let a = &summary["methods"]["results"]["articulated"];
    let parts = a["parts"].as_array().expect("per-part rows");
    let names: Vec<&str> = parts.iter().map(|p| p["part"].as_str().unwrap()).collect();
    assert_eq!(names, ["base", "drawer", "lid"]);
    // Images 0 and 1 estimated, image 2 failed: n = 3 per part, 2 estimated.
    for p in parts {
        assert_eq!((p["obj_id"].as_u64(), p["n"].as_u64()), (Some(1), Some(3)));
        assert_eq!(p["estimated"].as_u64(), Some(2));
    }
    // drawer: success 1/3; rot 1, 3 → mean 2, median (upper middle) 3; trans 5, 35 → mean 20,
    // median 35; IoU 0.9, 0.4 → mean 0.65, ≥ 0.25 2/3, ≥ 0.5 1/3.
    let d = &parts[1];
    assert!(close(&d["success_rate"], 1.0 / 3.0), "{d}");
    assert!(close(&d["rot_err_deg_mean"], 2.0), "{d}");
    assert!(close(&d["rot_err_deg_median"], 3.0), "{d}");
    assert!(close(&d["trans_err_mm_mean"], 20.0), "{d}");
    assert!(close(&d["trans_err_mm_median"], 35.0), "{d}");
    assert!(close(&d["iou_3d_mean"], 0.65), "{d}");
    assert!(close(&d["iou25_rate"], 2.0 / 3.0), "{d}");
    assert!(close(&d["iou50_rate"], 1.0 / 3.0), "{d}");
    // base: both estimates successes, 2/3.
    assert!(close(&parts[0]["success_rate"], 2.0 / 3.0));

    // Joints over the two estimated pairs: hinge 4, 2 deg; slide 5, 7 mm.
    let joints = a["joints"].as_array().expect("per-joint rows");
    let rows: Vec<(&str, &str, u64)> = joints
        .iter()
        .map(|j| {
            (
                j["joint"].as_str().unwrap(),
                j["unit"].as_str().unwrap(),
                j["n"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(rows, [("hinge", "deg", 2), ("slide", "mm", 2)]);
    assert!(close(&joints[0]["err_mean"], 3.0) && close(&joints[0]["err_median"], 4.0));
    assert!(close(&joints[1]["err_mean"], 6.0) && close(&joints[1]["err_median"], 7.0));

    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(md.contains("## Articulated objects"), "{md}");
    assert!(
        md.contains(
            "| 1 | drawer | 3 | 33.3% | 2.00 / 3.00 | 20.0 / 35.0 | 0.650 | 66.7% | 33.3% |"
        ),
        "{md}"
    );
    assert!(md.contains("| 1 | slide | 2 | 7.00 | 6.00 | mm |"), "{md}");
    let html = std::fs::read_to_string(out.path().join("report.html")).unwrap();
    assert!(html.contains("Articulated objects"));
    assert!(
        stdout
            .contains("obj 1: base 66.7%, drawer 33.3%, lid 33.3%; hinge 4.00 deg, slide 7.00 mm"),
        "{stdout}"
    );
}

#[test]
fn a_urdf_that_does_not_load_is_a_warning_and_leaves_no_articulated_tables() {
    let ds = dataset("<robot name=\"broken\"><link name=\"base\">");
    let out = tempfile::tempdir().unwrap();
    eval(ds.path(), out.path());
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert!(summary["methods"]["results"].get("articulated").is_none());
    let warnings: Vec<&str> = summary["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|w| w.as_str())
        .collect();
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("object 1: its URDF does not load")),
        "{warnings:?}"
    );
    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(!md.contains("## Articulated objects"));
}
