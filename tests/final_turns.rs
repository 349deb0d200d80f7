//! The final half turns searched before they are rescored (`refine.final_half_turn_rounds`):
//! a tag turned over about an axis a little off its long one. The half turn about the box axis
//! lands too far from the truth for the alignment alone to close, and the search does.
//!
//! The capture is from a development seed (12, the 4th test pattern of its first string-like
//! instance, object 9), with the ground-truth rigid mask so that only the pose stage is judged.

use assert_cmd::Command;
use serde_json::Value;
use std::path::Path;

fn partpose() -> Command {
    let mut c = Command::cargo_bin("partpose").unwrap();
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

/// The results line of scene 36, image 0, object 9 with `config` (`None`: the defaults).
fn estimate(data: &Path, out: &Path, config: Option<&Path>) -> Value {
    let mut cmd = partpose();
    cmd.args(["estimate", "--roi", "rigid-box", "--gt-rigid-mask"])
        .args(["--scene", "36", "--obj-id", "9", "--jobs", "1"])
        .args([
            "--quiet",
            "--allow-failures",
            "--no-view-cache",
            "--dataset",
        ])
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
    let text = std::fs::read_to_string(out.with_extension("jsonl")).unwrap();
    text.lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|l| l["im_id"] == 0)
        .unwrap_or_else(|| panic!("no line for image 0:\n{text}"))
}

fn errors(line: &Value) -> (f64, f64) {
    (
        line["t_err_mm"].as_f64().unwrap(),
        line["r_err_rad"].as_f64().unwrap(),
    )
}

#[test]
fn a_tag_turned_over_about_a_tilted_axis_is_searched_back() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // One view per test pattern: the 4th pattern's first view is the one of the full set.
    let synth = partpose()
        .args(["synth", "--variants", "4", "--seed", "12", "--quiet"])
        .args(["--train-views", "1x1", "--test-views", "4x1", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );

    // Alignment only: the tag stays turned over although the truth scores higher. Without the
    // colour edges, as the case was found: with them, alignment only already ends within
    // 1.2 mm and 0.03 rad of the truth (measured 2026-12-23).
    let aligned_only = dir.path().join("aligned.json");
    std::fs::write(
        &aligned_only,
        r#"{"refine": {"final_half_turn_rounds": 0},
            "fine_score": {"render_blur_px": 1, "chroma_floor": 0.1,
                           "colour_disagreement": 0.75, "colour_edges": 0.0}}"#,
    )
    .unwrap();
    let line = estimate(
        &data,
        &dir.path().join("aligned/rb.csv"),
        Some(&aligned_only),
    );
    let (t, r) = errors(&line);
    assert!(
        t <= 30.0 && r > 2.5,
        "alignment only: {t:.1} mm, {r:.2} rad: {line}"
    );
    let (score, truth) = (
        line["score"].as_f64().unwrap(),
        line["score_at_truth"].as_f64().unwrap(),
    );
    // Not a look-alike tie: the image tells the truth from the turn.
    assert!(truth > score + 3.0, "score {score:.1}, truth {truth:.1}");
    // The wrong choice was a near one: its runner-up, turned back, within 2 points (0.61
    // measured), where the development seeds' estimates succeed about 6 times in 10
    // (docs/design.md, "The runner-up").
    let (margin, _) = runner_up(&line);
    assert!(margin < 2.0, "margin {margin:.2}: {line}");

    // The defaults search each aligned half turn and find the truth.
    let line = estimate(&data, &dir.path().join("default/rb.csv"), None);
    let (t, r) = errors(&line);
    assert!(
        t <= 30.0 && r <= 0.3,
        "defaults: {t:.1} mm, {r:.3} rad: {line}"
    );
    assert!(line["score"].as_f64().unwrap() > score, "{line}");
    // Now the half turn is the runner-up, far behind (5.6 points measured).
    let (margin, turned) = runner_up(&line);
    assert!(
        margin > 2.0 && turned > 2.5,
        "margin {margin:.2}, turned {turned:.2}: {line}"
    );
}

/// The runner-up's margin behind the estimate (checked against the two scores) and how far it
/// is turned from the estimate (rad); it carries its own errors against the truth.
fn runner_up(line: &Value) -> (f64, f64) {
    let ru = &line["runner_up"];
    let margin = ru["margin"]
        .as_f64()
        .unwrap_or_else(|| panic!("no runner_up: {line}"));
    let gap = line["score"].as_f64().unwrap() - ru["score"].as_f64().unwrap();
    assert!(margin >= 0.0 && (margin - gap).abs() < 1e-3, "{ru}");
    assert!(
        ru["t_err_mm"].as_f64().is_some() && ru["r_err_rad"].as_f64().is_some(),
        "{ru}"
    );
    (margin, ru["from_estimate_rad"].as_f64().unwrap())
}
