//! `partpose eval` and `partpose grasp`: the issue's hand-computed cases checked against
//! summary.json through an independent computation from the CSV and scene_gt, the eval job end
//! to end on a small synthesis (all outputs, Tables III and IV, a study's history), and a grasp
//! on a box with known axes.

mod common;

use assert_cmd::Command;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/eval/box")
}

/// A copy of the box fixture with grey 128 × 96 rgb images (the size its K
/// principal point (63.5, 47.5) implies).
fn box_dataset() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for sub in ["models", "test/000001/rgb"] {
        std::fs::create_dir_all(dir.path().join(sub)).unwrap();
    }
    for f in [
        "models/models_info.json",
        "models/obj_000001.ply",
        "test/000001/scene_camera.json",
        "test/000001/scene_gt.json",
        "results.csv",
    ] {
        std::fs::copy(fixture().join(f), dir.path().join(f)).unwrap();
    }
    for k in 0..5 {
        image::RgbImage::from_pixel(128, 96, image::Rgb([120, 130, 140]))
            .save(dir.path().join(format!("test/000001/rgb/{k:06}.png")))
            .unwrap();
    }
    dir
}

type Mat = [[f64; 3]; 3];

fn mat(v: &[f64]) -> Mat {
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

fn floats(text: &str) -> Vec<f64> {
    text.split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect()
}

/// Angle of Aᵀ B from the trace, in f64 — a different route from the library's quaternions.
fn angle(a: &Mat, b: &Mat) -> f64 {
    let mut tr = 0.0;
    for i in 0..3 {
        for k in 0..3 {
            tr += a[k][i] * b[k][i];
        }
    }
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// (te mm, re rad) per image of the box fixture, from the highest-score row; `None` = missing.
fn independent_errors(root: &Path) -> Vec<Option<(f64, f64)>> {
    let gt: Value = serde_json::from_str(
        &std::fs::read_to_string(root.join("test/000001/scene_gt.json")).unwrap(),
    )
    .unwrap();
    let mut best: BTreeMap<u32, (f64, Mat, Vec<f64>)> = BTreeMap::new();
    let csv = std::fs::read_to_string(root.join("results.csv")).unwrap();
    for line in csv.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        let im: u32 = c[1].parse().unwrap();
        let score: f64 = c[3].parse().unwrap();
        if best.get(&im).is_none_or(|b| b.0 < score) {
            best.insert(im, (score, mat(&floats(c[4])), floats(c[5])));
        }
    }
    (0..5u32)
        .map(|im| {
            let g = &gt[im.to_string()][0];
            let r: Vec<f64> = g["cam_R_m2c"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let t: Vec<f64> = g["cam_t_m2c"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            best.get(&im).map(|(_, re, te)| {
                let d = ((te[0] - t[0]).powi(2) + (te[1] - t[1]).powi(2) + (te[2] - t[2]).powi(2))
                    .sqrt();
                (d, angle(re, &mat(&r)))
            })
        })
        .collect()
}

fn run_eval(root: &Path, extra: &[&str], out: &Path) {
    Command::cargo_bin("partpose")
        .unwrap()
        .args(["eval", "--dataset"])
        .arg(root)
        .arg("--results")
        .arg(root.join("results.csv"))
        .args(extra)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn summary_agrees_with_hand_computed_and_independent_metrics() {
    let data = box_dataset();
    let out = tempfile::tempdir().unwrap();
    run_eval(data.path(), &["--names", "box"], out.path());
    let summary = read_json(&out.path().join("summary.json"));
    let all = &summary["methods"]["box"]["all"];
    let obj = &summary["methods"]["box"]["objects"]["1"];
    assert_eq!(
        all, obj,
        "one object: its metrics are the all-object metrics"
    );

    // Hand-computed: perfect, 31 mm off, 0.31 rad off, a 180° flip, a missing estimate.
    assert_eq!(all["n"], 5);
    assert_eq!(all["estimated"], 4);
    assert!(close(all["success_t"].as_f64().unwrap(), 0.6, 1e-12)); // perfect, 0.31 rad, flip
    assert!(close(all["success_r"].as_f64().unwrap(), 0.4, 1e-12)); // perfect, 31 mm
    assert!(close(all["success"].as_f64().unwrap(), 0.2, 1e-12)); // perfect only
                                                                  // te over the 4 estimated: 0, 31, 0, 0 mm → mean 7.75, population std √180.1875.
    assert!(close(all["te_mm_mean"].as_f64().unwrap(), 7.75, 1e-3));
    assert!(close(
        all["te_mm_std"].as_f64().unwrap(),
        180.1875f64.sqrt(),
        1e-3
    ));
    let re_mean = (0.31 + std::f64::consts::PI) / 4.0;
    assert!(close(all["re_rad_mean"].as_f64().unwrap(), re_mean, 1e-3));
    // NOCS: 5°2cm only the perfect one; 10°5cm also the 31 mm one (3.1 cm, 0 rad).
    assert!(close(all["nocs"]["5deg2cm"].as_f64().unwrap(), 0.2, 1e-12));
    assert!(close(all["nocs"]["10deg5cm"].as_f64().unwrap(), 0.4, 1e-12));
    // MSSD average recall over 0.05…0.5·d (d = 123.29 mm): perfect 10/10, 31 mm 5/10
    // (≥ 0.3 d), 0.31 rad about z moves the corners by 2·58.31·sin(0.155) = 18.0 mm → 8/10,
    // the flip is a listed symmetry → 10/10, the missing one 0 → 33/50.
    assert!(close(all["mssd_ar"].as_f64().unwrap(), 0.66, 1e-12));

    // The same numbers from the CSV and scene_gt by an independent route.
    let errs = independent_errors(data.path());
    let n = errs.len() as f64;
    let t_ok = errs
        .iter()
        .filter(|e| e.is_some_and(|(t, _)| t <= 30.0))
        .count() as f64;
    let r_ok = errs
        .iter()
        .filter(|e| e.is_some_and(|(_, r)| r <= 0.3))
        .count() as f64;
    let both = errs
        .iter()
        .filter(|e| e.is_some_and(|(t, r)| t <= 30.0 && r <= 0.3))
        .count() as f64;
    assert!(close(all["success_t"].as_f64().unwrap(), t_ok / n, 1e-12));
    assert!(close(all["success_r"].as_f64().unwrap(), r_ok / n, 1e-12));
    assert!(close(all["success"].as_f64().unwrap(), both / n, 1e-12));
    let te: Vec<f64> = errs.iter().flatten().map(|e| e.0).collect();
    let re: Vec<f64> = errs.iter().flatten().map(|e| e.1).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let std = |v: &[f64]| {
        let m = mean(v);
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    assert!(close(all["te_mm_mean"].as_f64().unwrap(), mean(&te), 1e-3));
    assert!(close(all["te_mm_std"].as_f64().unwrap(), std(&te), 1e-3));
    assert!(close(all["re_rad_mean"].as_f64().unwrap(), mean(&re), 1e-4));
    assert!(close(all["re_rad_std"].as_f64().unwrap(), std(&re), 1e-4));

    // Per instance: the flip fails rotation yet ADD-S and MSSD see no error; the 31 mm shift
    // along the box's 100 mm x axis keeps IoU = 69 / 131.
    let csv = std::fs::read_to_string(out.path().join("instances.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 5);
    let flip = rows.iter().find(|r| r[col("im_id")] == "3").unwrap();
    assert_eq!(flip[col("success_r")], "false");
    assert!(flip[col("add_s_mm")].parse::<f64>().unwrap() < 0.01);
    assert!(flip[col("mssd_mm")].parse::<f64>().unwrap() < 0.01);
    assert!(flip[col("add_mm")].parse::<f64>().unwrap() > 50.0);
    let shifted = rows.iter().find(|r| r[col("im_id")] == "1").unwrap();
    assert!(close(
        shifted[col("iou")].parse::<f64>().unwrap(),
        69.0 / 131.0,
        1e-4
    ));
    let missing = rows.iter().find(|r| r[col("im_id")] == "4").unwrap();
    assert_eq!(missing[col("estimated")], "false");
    assert_eq!(missing[col("picking")], "false");
    let perfect = rows.iter().find(|r| r[col("im_id")] == "0").unwrap();
    assert_eq!(
        perfect[col("score")],
        "0.9",
        "the highest-scoring row is evaluated"
    );
    assert_eq!(perfect[col("picking")], "true");
}

/// GT poses of a dataset, perturbed: `shift_mm` along camera x, `turn_rad` about model z.
fn perturbed_csv(root: &Path, path: &Path, shift_mm: f64, turn_rad: f64) {
    let ds = partpose::dataset::Dataset::open(root).unwrap();
    let mut rows = Vec::new();
    for scene in ds.scenes(partpose::dataset::Split::Test) {
        let gt = ds
            .scene_gt(partpose::dataset::Split::Test, scene)
            .unwrap()
            .unwrap();
        for (im, list) in gt {
            for g in list {
                let mut p = g.camera_from_object;
                p.translation.x += (shift_mm / 1000.0) as f32;
                p.rotation *=
                    partpose::geometry::rotation_from_axis_angle(glam::Vec3::Z, turn_rad as f32);
                rows.push(partpose::dataset::Estimate {
                    scene_id: scene,
                    im_id: im,
                    obj_id: g.obj_id,
                    score: 1.0,
                    camera_from_object: p,
                    time_s: 0.25,
                });
            }
        }
    }
    partpose::dataset::write_results_csv(path, &rows).unwrap();
}

#[test]
fn eval_job_writes_every_output_on_a_small_synthesis() {
    let data = common::small_dataset(&[2, 5], 1, 3, false);
    let runs = tempfile::tempdir().unwrap();
    let good = runs.path().join("good.csv");
    let bad = runs.path().join("bad.csv");
    perturbed_csv(data.path(), &good, 5.0, 0.05);
    perturbed_csv(data.path(), &bad, 40.0, 0.5);
    // An Optuna journal: study, two trials (values 0.2, 0.1), one failed trial.
    let study = runs.path().join("study");
    std::fs::create_dir_all(&study).unwrap();
    std::fs::write(
        study.join("journal.jsonl"),
        [
            r#"{"op_code": 0, "worker_id": "w", "study_name": "obj_000002", "directions": [1]}"#,
            r#"{"op_code": 4, "worker_id": "w", "study_id": 0, "datetime_start": "2026-01-01T00:00:00"}"#,
            r#"{"op_code": 6, "worker_id": "w", "trial_id": 0, "state": 1, "values": [0.2]}"#,
            r#"{"op_code": 4, "worker_id": "w", "study_id": 0, "datetime_start": "2026-01-01T00:00:01"}"#,
            r#"{"op_code": 6, "worker_id": "w", "trial_id": 1, "state": 3, "values": null}"#,
            r#"{"op_code": 4, "worker_id": "w", "study_id": 0, "datetime_start": "2026-01-01T00:00:02"}"#,
            r#"{"op_code": 6, "worker_id": "w", "trial_id": 2, "state": 1, "values": [0.1]}"#,
        ]
        .join("\n")
            + "\n",
    )
    .unwrap();
    let out = runs.path().join("out");
    Command::cargo_bin("partpose")
        .unwrap()
        .args(["eval", "--dataset"])
        .arg(data.path())
        .arg("--results")
        .arg(&good)
        .arg(&bad)
        .args(["--names", "learned,baseline", "--roi", "demo-rigid"])
        .arg("--transfer")
        .arg(format!("semantic={}", bad.display()))
        .arg("--w-r")
        .arg(format!("1.0={}", bad.display()))
        .arg("--w-r")
        .arg(format!("0.1={}", good.display()))
        .arg("--study")
        .arg(format!("obj2={}", study.display()))
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    for f in [
        "summary.json",
        "instances.csv",
        "report.md",
        "report.html",
        "plots/success.png",
        "plots/cdf_translation.png",
        "plots/cdf_rotation.png",
        "plots/history.png",
        "overlays/learned/obj_000002.png",
        "overlays/baseline/obj_000005.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let s = read_json(&out.join("summary.json"));
    let learned = &s["methods"]["learned"];
    assert_eq!(learned["all"]["n"], 6, "2 objects × 3 test views");
    assert_eq!(learned["all"]["success"], 1.0);
    assert_eq!(learned["all"]["picking"], 1.0);
    assert_eq!(s["methods"]["baseline"]["all"]["success_t"], 0.0);
    assert_eq!(s["methods"]["baseline"]["all"]["success_r"], 0.0);
    assert_eq!(learned["categories"]["pouch_drink"]["n"], 3);
    assert_eq!(learned["categories"]["string_like"]["n"], 3);
    assert!(close(
        learned["all"]["te_mm_mean"].as_f64().unwrap(),
        5.0,
        0.01
    ));
    assert_eq!(s["transfer"]["semantic"]["all"]["success"], 0.0);
    assert_eq!(s["transfer_baseline"]["all"]["success"], 1.0);
    assert_eq!(s["w_r_order"], serde_json::json!(["0.1", "1.0"]));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for section in [
        "(Table II)",
        "### Translation",
        "### Picking (proxy)",
        "(Table III)",
        "(Table IV)",
        "Optimisation history",
        "Timings",
        "Settings",
        "obj2: 2 completed trials, 1 failed, best objective 0.1000",
    ] {
        assert!(md.contains(section), "report.md lacks {section:?}");
    }
    // The Table II translation row of the learned method: 100 % everywhere, bold as the best.
    assert!(md.contains("| learned | **100.0%** | **100.0%** |"), "{md}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("src=\"data:image/png;base64,"));
    assert!(
        !html.contains("src=\"plots/"),
        "report.html must be self-contained"
    );
    let overlay = image::open(out.join("overlays/learned/obj_000002.png"))
        .unwrap()
        .to_rgb8();
    // Three successful tiles in one row: their green borders are there, no red ones.
    let green = overlay.pixels().filter(|p| p.0 == [40, 230, 60]).count();
    let red = overlay.pixels().filter(|p| p.0 == [240, 40, 40]).count();
    assert!(green > 3 * 4 * 200 && red == 0, "green {green}, red {red}");
}

fn mat4(v: &Value) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in v.as_array().unwrap().iter().enumerate() {
        for (k, x) in row.as_array().unwrap().iter().enumerate() {
            m[i][k] = x.as_f64().unwrap();
        }
    }
    m
}

fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for i in 0..4 {
        for k in 0..4 {
            m[i][k] = (0..4).map(|j| a[i][j] * b[j][k]).sum();
        }
    }
    m
}

#[test]
fn grasp_on_a_box_closes_across_its_shortest_axis() {
    let data = box_dataset();
    let out = data.path().join("grasps.json");
    Command::cargo_bin("partpose")
        .unwrap()
        .args(["grasp", "--dataset"])
        .arg(data.path())
        .arg("--results")
        .arg(data.path().join("results.csv"))
        .args(["--roi", "0.5,0.5,0.5,1.0", "--out"])
        .arg(&out)
        .assert()
        .success();
    let g = read_json(&out);
    let grasps = g["grasps"].as_array().unwrap();
    assert_eq!(grasps.len(), 5, "one grasp per CSV row");
    let first = &grasps[0];
    // 100 × 60 × 40 mm: close across z (40 mm + 10 mm clearance), approach along y.
    assert_eq!(first["closing_axis"], "z");
    assert_eq!(first["approach_axis"], "y");
    assert!(close(first["opening_mm"].as_f64().unwrap(), 50.0, 1e-3));
    assert_eq!(first["frame"], "world");
    let o_g = mat4(&first["object_from_gripper"]);
    // Grasp point: the box centre; the gripper's x (closing) is the model's ±z.
    for row in &o_g[..3] {
        assert!(row[3].abs() < 1e-4);
    }
    assert!(close(o_g[2][0].abs(), 1.0, 1e-6));
    // world_from_gripper = world_from_camera · camera_from_object · object_from_gripper, with
    // world_from_camera the inverse of scene_camera's w2c.
    let cam = read_json(&data.path().join("test/000001/scene_camera.json"));
    let r: Vec<f64> = cam["0"]["cam_R_w2c"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let t: Vec<f64> = cam["0"]["cam_t_w2c"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let mut w_c = [[0.0; 4]; 4];
    for i in 0..3 {
        for k in 0..3 {
            w_c[i][k] = r[3 * k + i];
        }
        w_c[i][3] = -(0..3).map(|k| r[3 * k + i] * t[k]).sum::<f64>();
    }
    w_c[3][3] = 1.0;
    let csv = std::fs::read_to_string(data.path().join("results.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    let (rc, tc) = (floats(row[4]), floats(row[5]));
    let mut c_o = [[0.0; 4]; 4];
    for i in 0..3 {
        for k in 0..3 {
            c_o[i][k] = rc[3 * i + k];
        }
        c_o[i][3] = tc[i];
    }
    c_o[3][3] = 1.0;
    let want = mul(&w_c, &mul(&c_o, &o_g));
    let got = mat4(&first["world_from_gripper"]);
    for i in 0..4 {
        for k in 0..4 {
            let tol = if k == 3 { 0.05 } else { 1e-4 };
            assert!(
                close(got[i][k], want[i][k], tol),
                "[{i}][{k}] {} vs {}",
                got[i][k],
                want[i][k]
            );
        }
    }
    // The fingers approach from the camera's side: the approach axis points away from it.
    let c_g = mat4(&first["camera_from_gripper"]);
    assert!(c_g[2][2] > 0.0);
}

/// The results.jsonl lines `estimate` would write beside the box fixture's CSV, reduced to
/// what the confidence table reads: each image's runner-up margin (none for the missing one).
fn write_margins(root: &Path, margins: &[(u32, Option<f64>)]) {
    let lines: Vec<String> = margins
        .iter()
        .map(|&(im, m)| {
            let mut line = serde_json::json!({
                "scene_id": 1, "im_id": im, "obj_id": 1, "time_s": 0.5,
                "status": if m.is_some() { "ok" } else { "failed" },
            });
            if let Some(m) = m {
                line["runner_up"] = serde_json::json!({ "margin": m });
            }
            line.to_string()
        })
        .collect();
    std::fs::write(root.join("results.jsonl"), lines.join("\n") + "\n").unwrap();
}

#[test]
fn eval_counts_successes_by_the_runner_ups_margin() {
    let data = box_dataset();
    // Images 0–3: perfect, 31 mm off, 0.31 rad off, flipped (only image 0 succeeds); image 4
    // has no estimate.
    write_margins(
        data.path(),
        &[
            (0, Some(3.0)),
            (1, Some(0.5)),
            (2, Some(1.5)),
            (3, Some(0.2)),
            (4, None),
        ],
    );
    let out = tempfile::tempdir().unwrap();
    run_eval(
        data.path(),
        &["--names", "box", "--no-overlays"],
        out.path(),
    );
    let summary = read_json(&out.path().join("summary.json"));
    let bands: Vec<(u64, u64)> = summary["methods"]["box"]["margin_bands"]
        .as_array()
        .expect("margin_bands")
        .iter()
        .map(|b| {
            (
                b["successes"].as_u64().unwrap(),
                b["instances"].as_u64().unwrap(),
            )
        })
        .collect();
    // < 1: images 1 and 3; 1–2: image 2; ≥ 2: image 0, the only success.
    assert_eq!(bands, vec![(0, 2), (0, 1), (1, 1)]);
    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(
        md.contains("## Confidence: success by the runner-up's margin"),
        "{md}"
    );
    assert!(
        md.contains("| box | 0 / 2 (0 %) | 0 / 1 (0 %) | 1 / 1 (100 %) |"),
        "{md}"
    );

    // Other edges from the configuration.
    let cfg = data.path().join("eval.json");
    std::fs::write(&cfg, r#"{"margin_band_edges": [0.4]}"#).unwrap();
    let out2 = tempfile::tempdir().unwrap();
    let cfg_arg = cfg.to_str().unwrap();
    run_eval(
        data.path(),
        &["--no-overlays", "--config", cfg_arg],
        out2.path(),
    );
    let summary = read_json(&out2.path().join("summary.json"));
    let bands = &summary["methods"]["results"]["margin_bands"];
    assert_eq!(bands[0]["instances"], 1, "{bands}");
    assert_eq!(bands[1]["instances"], 3, "{bands}");
    assert_eq!(bands[1]["successes"], 1, "{bands}");

    // Edges out of order are refused, naming the field.
    std::fs::write(&cfg, r#"{"margin_band_edges": [2.0, 1.0]}"#).unwrap();
    let err = Command::cargo_bin("partpose")
        .unwrap()
        .args(["eval", "--no-overlays", "--dataset"])
        .arg(data.path())
        .arg("--results")
        .arg(data.path().join("results.csv"))
        .args(["--config", cfg_arg, "--out"])
        .arg(tempfile::tempdir().unwrap().path())
        .assert()
        .failure();
    let stderr = String::from_utf8_lossy(&err.get_output().stderr).to_string();
    assert!(stderr.contains("margin_band_edges"), "{stderr}");

    // Without a runner-up in results.jsonl there is no table.
    write_margins(data.path(), &[(0, None)]);
    let out3 = tempfile::tempdir().unwrap();
    run_eval(data.path(), &["--no-overlays"], out3.path());
    let summary = read_json(&out3.path().join("summary.json"));
    assert!(summary["methods"]["results"].get("margin_bands").is_none());
    let md = std::fs::read_to_string(out3.path().join("report.md")).unwrap();
    assert!(!md.contains("Confidence"));
}
