//! Keypoint matches judged by the pose stage (`EstimatorConfig::keypoints`): where the
//! descriptor's best match lies on something else, the posed model's fit at the next matches
//! puts the ROI back on the object.
//!
//! The capture is from a development seed (11), where the built-in descriptor's two best
//! matches for a pouch's cap lie about 260 mm away and the third on the cap.

use assert_cmd::Command;
use serde_json::Value;
use std::path::Path;

fn partpose() -> Command {
    let mut c = Command::cargo_bin("partpose").unwrap();
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

/// The results line of image `im` and the ground truth's translation (mm).
fn line_and_truth(out: &Path, data: &Path, im: u32) -> (Value, [f64; 3]) {
    let text = std::fs::read_to_string(out.with_extension("jsonl")).unwrap();
    let line: Value = text
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|l| l["im_id"] == im)
        .unwrap_or_else(|| panic!("no line for image {im}:\n{text}"));
    let gt: Value = serde_json::from_str(
        &std::fs::read_to_string(data.join("test/000006/scene_gt.json")).unwrap(),
    )
    .unwrap();
    let t = gt[im.to_string()]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["obj_id"] == 2)
        .unwrap()["cam_t_m2c"]
        .clone();
    let t = [0, 1, 2].map(|i| t[i].as_f64().unwrap());
    (line, t)
}

fn distance_mm(p: &Value, t: [f64; 3]) -> f64 {
    (0..3)
        .map(|i| (p[i].as_f64().unwrap() - t[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn estimate(data: &Path, out: &Path, config: Option<&Path>) {
    let mut cmd = partpose();
    cmd.args([
        "estimate",
        "--roi",
        "rigid-box",
        "--scene",
        "6",
        "--obj-id",
        "2",
    ])
    .args([
        "--jobs",
        "2",
        "--quiet",
        "--allow-failures",
        "--no-view-cache",
    ])
    .arg("--dataset")
    .arg(data)
    .arg("--out")
    .arg(out);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let run = cmd.output().unwrap();
    assert!(
        run.status.success(),
        "estimate failed:\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

#[test]
fn the_pose_stage_moves_the_keypoint_off_a_look_alike() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let synth = partpose()
        .args(["synth", "--variants", "1", "--seed", "11"])
        .args(["--train-views", "1x1", "--test-views", "4x6", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );

    // The first match only, as the paper does: the ROI lands on something else.
    let first_only = dir.path().join("first.json");
    std::fs::write(&first_only, r#"{"keypoints": {"matches": 1}}"#).unwrap();
    let out = dir.path().join("first/rb.csv");
    estimate(&data, &out, Some(&first_only));
    let (line, t) = line_and_truth(&out, &data, 1);
    assert_eq!(
        line["keypoint_matches"].as_array().unwrap().len(),
        1,
        "{line}"
    );
    let off = distance_mm(&line["p_camera_mm"], t);
    assert!(off > 100.0, "first match {off:.0} mm from the cap: {line}");

    // The defaults pose the next matches too and keep the one the model fits.
    let out = dir.path().join("default/rb.csv");
    estimate(&data, &out, None);
    let (line, t) = line_and_truth(&out, &data, 1);
    let tries = line["keypoint_matches"].as_array().unwrap();
    assert!(tries.len() >= 3, "{line}");
    // Every posed match is within the similarity window (0.1) of the first.
    let s0 = tries[0]["similarity"].as_f64().unwrap();
    for m in tries {
        assert!(m["similarity"].as_f64().unwrap() >= s0 - 0.1 - 1e-6, "{m}");
    }
    assert!(distance_mm(&tries[0]["p_camera_mm"], t) > 100.0, "{line}");
    let merit =
        |m: &Value| m["score"].as_f64().unwrap() + 100.0 * m["similarity"].as_f64().unwrap();
    let chosen = tries
        .iter()
        .max_by(|a, b| merit(a).total_cmp(&merit(b)))
        .unwrap();
    assert_eq!(chosen["p_camera_mm"], line["p_camera_mm"], "{line}");
    let off = distance_mm(&line["p_camera_mm"], t);
    assert!(off < 30.0, "chosen match {off:.0} mm from the cap: {line}");
    assert_eq!(line["score"], chosen["score"], "{line}");
    let (t_err, r_err) = (
        line["t_err_mm"].as_f64().unwrap(),
        line["r_err_rad"].as_f64().unwrap(),
    );
    assert!(
        t_err <= 30.0 && r_err <= 0.3,
        "pose {t_err:.1} mm / {r_err:.3} rad off: {line}"
    );

    // A match posed at a score of at least `accept_score` (30) ends the search; below it,
    // the next match in the window is posed while there is one.
    let text = std::fs::read_to_string(out.with_extension("jsonl")).unwrap();
    for line in text
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
    {
        let tries = line["keypoint_matches"].as_array().unwrap();
        for (i, m) in tries.iter().enumerate() {
            let best_so_far = tries[..=i]
                .iter()
                .max_by(|a, b| merit(a).total_cmp(&merit(b)))
                .unwrap();
            if best_so_far["score"].as_f64().unwrap() >= 30.0 {
                assert_eq!(
                    i + 1,
                    tries.len(),
                    "posed past an accepted pose {m}: {line}"
                );
            }
        }
    }
}
