//! Messy datasets, as a new user's captures are: corrupted copies of a tiny BOP capture
//! (`tests/data/bop_rigid/fixture.rs`, two objects in two scenes of three views), each run
//! through the job that reads it. Every case asserts the named error or the failed row with
//! its reason, and that the rows the corruption does not touch are exactly those of the
//! pristine run. The cases are numbered as in the reliability issue (docs/dataset.md,
//! "Messy data").

mod common;

use common::{copy_dir, partpose};

#[path = "data/bop_rigid/fixture.rs"]
#[allow(dead_code)]
mod fixture;

use partpose::dataset::{read_results_csv, Estimate};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const VIEWS: u32 = 3;
const STEP_DEG: f32 = 50.0;
const PAIRS: usize = 2 * VIEWS as usize;

fn pristine() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| fixture::build(VIEWS, STEP_DEG)).path()
}

/// A fresh copy of the capture in a temporary folder, and the folder.
fn copy() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("capture");
    copy_dir(pristine(), &root);
    (dir, root)
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn cameras(root: &Path, scene: u32) -> PathBuf {
    root.join(format!("test/{scene:06}/scene_camera.json"))
}

fn ground_truth(root: &Path, scene: u32) -> PathBuf {
    root.join(format!("test/{scene:06}/scene_gt.json"))
}

/// One `estimate` run: its exit code, stdout + stderr, its JSONL lines and its CSV rows.
struct Run {
    code: i32,
    said: String,
    lines: Vec<Value>,
    rows: Vec<Estimate>,
}

impl Run {
    fn line(&self, scene: u64, im: u64) -> &Value {
        self.lines
            .iter()
            .find(|l| l["scene_id"] == scene && l["im_id"] == im)
            .unwrap_or_else(|| panic!("no line for scene {scene} image {im}: {:#?}", self.lines))
    }

    /// The reasons of the failed lines.
    fn failed(&self) -> Vec<(u64, u64, String)> {
        self.lines
            .iter()
            .filter(|l| l["status"] != "ok")
            .map(|l| {
                (
                    l["scene_id"].as_u64().unwrap(),
                    l["im_id"].as_u64().unwrap(),
                    l["reason"].as_str().unwrap_or("").to_string(),
                )
            })
            .collect()
    }
}

/// `estimate` with the whole-box ROI and the ground-truth rigid mask (fast, and what it
/// estimates depends on nothing the corruptions below touch but the file they corrupt).
fn estimate(root: &Path, out: &Path, extra: &[&str]) -> Run {
    let a = partpose()
        .args(["estimate", "--training-free", "--gt-rigid-mask"])
        .arg("--dataset")
        .arg(root)
        .arg("--out")
        .arg(out)
        .args(extra)
        .assert();
    let o = a.get_output();
    let said =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    let jsonl = out.with_extension("jsonl");
    let lines = std::fs::read_to_string(&jsonl)
        .map(|t| {
            t.lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect()
        })
        .unwrap_or_default();
    let rows = read_results_csv(out).unwrap_or_default();
    Run {
        code: o.status.code().unwrap_or(-1),
        said,
        lines,
        rows,
    }
}

/// The pristine capture's rows by (scene, image, object).
fn baseline() -> &'static BTreeMap<(u32, u32, u32), Estimate> {
    static ROWS: std::sync::OnceLock<BTreeMap<(u32, u32, u32), Estimate>> =
        std::sync::OnceLock::new();
    ROWS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let run = estimate(pristine(), &dir.path().join("r.csv"), &["--quiet"]);
        assert_eq!(run.code, 0, "{}", run.said);
        assert_eq!(run.rows.len(), PAIRS);
        run.rows
            .into_iter()
            .map(|r| ((r.scene_id, r.im_id, r.obj_id), r))
            .collect()
    })
}

/// Every row of `run` is the pristine run's row for the same pair (pose and score; the time
/// column is measured), and there are `n` of them.
fn assert_good_rows_unchanged(run: &Run, n: usize) {
    assert_eq!(run.rows.len(), n, "{}", run.said);
    for r in &run.rows {
        let b = &baseline()[&(r.scene_id, r.im_id, r.obj_id)];
        assert_eq!(
            (r.score, r.camera_from_object),
            (b.score, b.camera_from_object),
            "scene {} image {} changed",
            r.scene_id,
            r.im_id
        );
    }
}

fn info(root: &Path, extra: &[&str]) -> (i32, String) {
    let a = partpose()
        .arg("info")
        .arg("--dataset")
        .arg(root)
        .args(extra)
        .assert();
    let o = a.get_output();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
    )
}

// --- 1. depth_scale is required ------------------------------------------------------------

/// An entry without `depth_scale` fails its image naming the file, the image and the field
/// (it was read as 1.0, putting the object metres away with status ok); `info` reports it;
/// the other images are estimated as before.
#[test]
fn case1_a_missing_depth_scale_fails_its_image_and_info_reports_it() {
    let (dir, root) = copy();
    edit_json(&cameras(&root, 2), |v| {
        v["1"].as_object_mut().unwrap().remove("depth_scale");
    });
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 3, "{}", run.said);
    let failed = run.failed();
    assert_eq!(failed.len(), 1, "{failed:?}");
    let (scene, im, reason) = &failed[0];
    assert_eq!((*scene, *im), (2, 1));
    assert!(
        reason.contains("`1.depth_scale`")
            && reason.contains("missing")
            && reason.contains("000002/scene_camera.json")
            && reason.contains("--depth-scale"),
        "{reason}"
    );
    assert_good_rows_unchanged(&run, PAIRS - 1);
    let (code, said) = info(&root, &[]);
    assert_ne!(code, 0);
    assert!(said.contains("problems: 1: 1 bad field"), "{said}");
    assert!(said.contains("`1.depth_scale`"), "{said}");
}

/// With `depth_scale` in no entry, every row fails and the run exits 1 saying why; stating
/// the scale with `--depth-scale` gives the pristine rows.
#[test]
fn case1_no_depth_scale_anywhere_fails_the_run_unless_stated() {
    let (dir, root) = copy();
    for scene in [1, 2] {
        edit_json(&cameras(&root, scene), |v| {
            for (_, e) in v.as_object_mut().unwrap() {
                e.as_object_mut().unwrap().remove("depth_scale");
            }
        });
    }
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 1, "{}", run.said);
    assert!(
        run.said.contains("every one of the 6 pairs failed") && run.said.contains("depth_scale"),
        "{}",
        run.said
    );
    assert!(run.rows.is_empty());
    let scale = fixture::DEPTH_SCALE.to_string();
    let run = estimate(
        &root,
        &dir.path().join("stated.csv"),
        &["--quiet", "--depth-scale", &scale],
    );
    assert_eq!(run.code, 0, "{}", run.said);
    assert_good_rows_unchanged(&run, PAIRS);
}

// --- 2. mesh units ------------------------------------------------------------------------

fn scaled_mesh(root: &Path, obj_id: u32, factor: f32) -> partpose::mesh::Mesh {
    let mut mesh =
        partpose::mesh::Mesh::load(&root.join(format!("models/obj_{obj_id:06}.ply"))).unwrap();
    for p in &mut mesh.positions {
        *p *= factor;
    }
    mesh
}

/// A PLY written in metres (models_info in mm) is refused by `info` and by `estimate`, both
/// saying it looks like metres; `--mesh-unit m` reads it right and gives the pristine rows.
#[test]
fn case2_a_mesh_in_metres_is_refused_unless_its_unit_is_stated() {
    let (dir, root) = copy();
    // write_ply writes millimetres: a mesh scaled by 1/1000 is the numbers of a file in metres.
    let path = root.join("models/obj_000001.ply");
    partpose::mesh::write_ply(&path, &scaled_mesh(&root, 1, 1e-3)).unwrap();
    let (code, said) = info(&root, &["--quick"]);
    assert_ne!(code, 0);
    assert!(
        said.contains("bad mesh") && said.contains("looks like it is in m, not mm"),
        "{said}"
    );
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 3, "{}", run.said);
    let failed = run.failed();
    assert_eq!(failed.len(), VIEWS as usize, "{failed:?}");
    assert!(failed.iter().all(|(scene, _, reason)| *scene == 1
        && reason.contains("looks like it is in m, not mm")
        && reason.contains("--mesh-unit")));
    assert_good_rows_unchanged(&run, VIEWS as usize);
    // Object 2's PLY is in mm: --mesh-unit m would misread it, so state it per object's
    // scene by estimating object 1 alone.
    let run = estimate(
        &root,
        &dir.path().join("m.csv"),
        &["--quiet", "--mesh-unit", "m", "--obj-id", "1"],
    );
    assert_eq!(run.code, 0, "{}", run.said);
    assert_eq!(run.rows.len(), VIEWS as usize);
    for r in &run.rows {
        let b = &baseline()[&(r.scene_id, r.im_id, r.obj_id)];
        let off = (r.camera_from_object.translation - b.camera_from_object.translation).length();
        assert!(
            off < 1e-3,
            "scene {} image {}: {off} m",
            r.scene_id,
            r.im_id
        );
    }
}

/// A GLB written in millimetres (glTF is metres) is 1000× too large: refused, saying it looks
/// like mm; `--mesh-unit mm` reads it.
#[test]
fn case2_a_glb_in_millimetres_is_refused_unless_its_unit_is_stated() {
    let (dir, root) = copy();
    std::fs::remove_file(root.join("models/obj_000002.ply")).unwrap();
    let mm_numbers = scaled_mesh(pristine(), 2, 1000.0);
    partpose::mesh::write_glb(&root.join("models/obj_000002.glb"), &mm_numbers).unwrap();
    let run = estimate(
        &root,
        &dir.path().join("r.csv"),
        &["--quiet", "--obj-id", "2"],
    );
    assert_eq!(run.code, 1, "{}", run.said);
    let failed = run.failed();
    assert_eq!(failed.len(), VIEWS as usize);
    assert!(
        failed[0].2.contains("looks like it is in mm, not m")
            && failed[0].2.contains("obj_000002.glb"),
        "{failed:?}"
    );
    let run = estimate(
        &root,
        &dir.path().join("mm.csv"),
        &["--quiet", "--obj-id", "2", "--mesh-unit", "mm"],
    );
    assert_eq!(run.code, 0, "{}", run.said);
    assert_eq!(run.rows.len(), VIEWS as usize);
}

/// models_info.json in metres with the mesh in mm: the message blames models_info.json, since
/// its size is the implausible one.
#[test]
fn case2_models_info_in_metres_is_named_as_the_file_to_fix() {
    let (_dir, root) = copy();
    edit_json(&root.join("models/models_info.json"), |v| {
        for (_, e) in v.as_object_mut().unwrap() {
            for (_, x) in e.as_object_mut().unwrap() {
                *x = serde_json::json!(x.as_f64().unwrap() / 1000.0);
            }
        }
    });
    let (code, said) = info(&root, &["--quick"]);
    assert_ne!(code, 0);
    assert!(
        said.contains("2 bad mesh")
            && said
                .contains("models_info.json looks like it is in m, not mm (BOP writes mm); fix it"),
        "{said}"
    );
}

/// Mesh and models_info both in metres (a 0.1 mm object) agree with each other, and are
/// refused as implausible by `info` and `estimate`.
#[test]
fn case2_mesh_and_models_info_both_in_metres_are_refused_as_implausible() {
    let (dir, root) = copy();
    for obj in [1, 2] {
        let path = root.join(format!("models/obj_{obj:06}.ply"));
        partpose::mesh::write_ply(&path, &scaled_mesh(pristine(), obj, 1e-3)).unwrap();
    }
    edit_json(&root.join("models/models_info.json"), |v| {
        for (_, e) in v.as_object_mut().unwrap() {
            for (_, x) in e.as_object_mut().unwrap() {
                *x = serde_json::json!(x.as_f64().unwrap() / 1000.0);
            }
        }
    });
    let (code, said) = info(&root, &["--quick"]);
    assert_ne!(code, 0);
    assert!(said.contains("2 bad mesh"), "{said}");
    assert!(said.contains("outside the plausible"), "{said}");
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 1, "{}", run.said);
    assert!(run.said.contains("outside the plausible"), "{}", run.said);
}

// --- 3. one bad entry fails one image -----------------------------------------------------

/// A zero `cam_K` in one entry fails that image only.
#[test]
fn case3_a_zero_cam_k_fails_only_its_image() {
    let (dir, root) = copy();
    edit_json(&cameras(&root, 1), |v| {
        v["2"]["cam_K"] = serde_json::json!([0, 0, 0, 0, 0, 0, 0, 0, 0]);
    });
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 3, "{}", run.said);
    let failed = run.failed();
    assert_eq!(failed.len(), 1, "{failed:?}");
    assert_eq!((failed[0].0, failed[0].1), (1, 2));
    assert!(failed[0].2.contains("`2.cam_K`"), "{failed:?}");
    assert_good_rows_unchanged(&run, PAIRS - 1);
    // An image that is not selected does not matter at all.
    let run = estimate(
        &root,
        &dir.path().join("s2.csv"),
        &["--quiet", "--scene", "2"],
    );
    assert_eq!(run.code, 0, "{}", run.said);
    assert_good_rows_unchanged(&run, VIEWS as usize);
}

/// A 2×3 `cam_R_m2c` in one ground-truth instance: the estimate does not need it, so the
/// pair is estimated as before, with no errors and the ground truth's problem on its line.
#[test]
fn case3_a_bad_ground_truth_pose_only_loses_that_pairs_errors() {
    let (dir, root) = copy();
    edit_json(&ground_truth(&root, 2), |v| {
        v["0"][0]["cam_R_m2c"] = serde_json::json!([1, 0, 0, 0, 1, 0]);
    });
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 0, "{}", run.said);
    assert_good_rows_unchanged(&run, PAIRS);
    let line = run.line(2, 0);
    assert_eq!(line["status"], "ok");
    assert!(line["t_err_mm"].is_null());
    let problem = line["gt_problem"].as_str().unwrap();
    assert!(
        problem.contains("`0[0].cam_R_m2c`") && problem.contains("expected 9 numbers"),
        "{problem}"
    );
    assert!(run.line(2, 1)["t_err_mm"].is_number());
}

/// An unknown `obj_id` in one image's ground truth fails that pair, naming the object; the
/// rest runs. With `--obj-id` the unknown object is not asked for and nothing fails.
#[test]
fn case3_an_unknown_object_in_the_ground_truth_fails_its_pair() {
    let (dir, root) = copy();
    edit_json(&ground_truth(&root, 1), |v| {
        v["1"][0]["obj_id"] = serde_json::json!(9);
    });
    let run = estimate(&root, &dir.path().join("r.csv"), &["--quiet"]);
    assert_eq!(run.code, 3, "{}", run.said);
    let failed = run.failed();
    assert_eq!(failed.len(), 1, "{failed:?}");
    assert!(failed[0].2.contains("object 9 has no model"), "{failed:?}");
    assert_good_rows_unchanged(&run, PAIRS - 1);
    let run = estimate(
        &root,
        &dir.path().join("o2.csv"),
        &["--quiet", "--obj-id", "2"],
    );
    assert_eq!(run.code, 0, "{}", run.said);
    assert_good_rows_unchanged(&run, VIEWS as usize);
}

// --- 4. streamed, resumable batches ------------------------------------------------------

/// A missing scene_camera entry no longer drops its image (which shifted `--stride`'s
/// selection): the image's row fails saying so, and the selection is the pristine one.
#[test]
fn case4_a_missing_camera_entry_fails_its_image_and_keeps_the_stride() {
    let (dir, root) = copy();
    let chosen = |run: &Run| -> Vec<(u64, u64)> {
        run.lines
            .iter()
            .map(|l| {
                (
                    l["scene_id"].as_u64().unwrap(),
                    l["im_id"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    let before = estimate(
        pristine(),
        &dir.path().join("p.csv"),
        &["--quiet", "--stride", "2"],
    );
    edit_json(&cameras(&root, 1), |v| {
        v.as_object_mut().unwrap().remove("0");
    });
    let run = estimate(
        &root,
        &dir.path().join("r.csv"),
        &["--quiet", "--stride", "2"],
    );
    assert_eq!(chosen(&run), chosen(&before));
    assert_eq!(run.code, 3, "{}", run.said);
    let failed = run.failed();
    assert_eq!(failed.len(), 1, "{failed:?}");
    assert_eq!((failed[0].0, failed[0].1), (1, 0));
    assert!(failed[0].2.contains("no camera entry"), "{failed:?}");
}

/// `--out` naming a folder is refused before any work.
#[test]
fn case4_out_naming_a_folder_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let run = estimate(pristine(), dir.path(), &["--quiet"]);
    assert_eq!(run.code, 1);
    assert!(run.said.contains("is a folder"), "{}", run.said);
    // Nothing was written beside it either.
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
    assert!(!dir.path().with_extension("jsonl").exists());
}

/// Killed with SIGKILL partway, the same command again resumes: it skips the finished pairs
/// and the CSV is the uninterrupted run's (poses and scores; the time column is measured).
/// Rows and lines are on disk as they finish.
#[test]
fn case4_a_killed_estimate_resumes_to_the_same_csv() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.csv");
    let jsonl = out.with_extension("jsonl");
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("partpose"))
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .args([
            "estimate",
            "--training-free",
            "--gt-rigid-mask",
            "--quiet",
            "--dataset",
        ])
        .arg(pristine())
        .arg("--out")
        .arg(&out)
        .spawn()
        .unwrap();
    let lines_now = || {
        std::fs::read_to_string(&jsonl)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while lines_now() < 2 && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let at_kill = lines_now();
    assert!(
        (2..PAIRS).contains(&at_kill),
        "killed after {at_kill} lines"
    );
    // Streamed: the finished images' rows are in the CSV already.
    let partial = read_results_csv(&out).unwrap();
    assert!(partial.len() <= at_kill);
    let run = estimate(pristine(), &out, &[]);
    assert_eq!(run.code, 0, "{}", run.said);
    assert!(
        run.said.contains(&format!("{at_kill} skipped")),
        "{}",
        run.said
    );
    assert_eq!(run.lines.len(), PAIRS);
    assert_good_rows_unchanged(&run, PAIRS);
    let keys: Vec<_> = run.rows.iter().map(|r| (r.scene_id, r.im_id)).collect();
    let expected: Vec<_> = baseline().keys().map(|k| (k.0, k.1)).collect();
    assert_eq!(keys, expected, "rows in pair order");
}

/// After fixing the data, `--retry-failed` runs the failed pairs again and keeps the rest: the
/// CSV is then the pristine run's, in pair order.
#[test]
fn case4_retry_failed_reruns_only_the_failed_pairs_after_a_fix() {
    let (dir, root) = copy();
    let depth = root.join("test/000001/depth/000001.png");
    let kept = dir.path().join("kept.png");
    std::fs::rename(&depth, &kept).unwrap();
    let out = dir.path().join("r.csv");
    let run = estimate(&root, &out, &["--quiet"]);
    assert_eq!(run.code, 3, "{}", run.said);
    std::fs::rename(&kept, &depth).unwrap();
    // A plain resume keeps the failure: the run is complete.
    let run = estimate(&root, &out, &[]);
    assert_eq!(run.code, 3, "{}", run.said);
    assert!(
        run.said.contains("6 pairs: 5 ok, 1 failed, 6 skipped"),
        "{}",
        run.said
    );
    let run = estimate(&root, &out, &["--retry-failed"]);
    assert_eq!(run.code, 0, "{}", run.said);
    assert!(
        run.said.contains("6 pairs: 6 ok, 0 failed, 5 skipped"),
        "{}",
        run.said
    );
    assert_eq!(run.lines.len(), PAIRS);
    assert_good_rows_unchanged(&run, PAIRS);
    let keys: Vec<_> = run.rows.iter().map(|r| (r.scene_id, r.im_id)).collect();
    let expected: Vec<_> = baseline().keys().map(|k| (k.0, k.1)).collect();
    assert_eq!(keys, expected, "rows in pair order");
}

/// The same output with another configuration is refused, naming the field; `--fresh`
/// starts over.
#[test]
fn case4_another_configuration_is_refused_and_fresh_starts_over() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.csv");
    let run = estimate(pristine(), &out, &["--quiet", "--scene", "2"]);
    assert_eq!(run.code, 0, "{}", run.said);
    let run = estimate(pristine(), &out, &["--quiet", "--scene", "1"]);
    assert_eq!(run.code, 1);
    assert!(
        run.said.contains("another configuration") && run.said.contains("`scene`"),
        "{}",
        run.said
    );
    let run = estimate(pristine(), &out, &["--quiet", "--scene", "1", "--fresh"]);
    assert_eq!(run.code, 0, "{}", run.said);
    assert!(run.rows.iter().all(|r| r.scene_id == 1) && run.rows.len() == VIEWS as usize);
}

// --- 5. no silent empty runs, honest summaries --------------------------------------------

#[test]
fn case5_no_work_is_an_error_that_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let run = estimate(pristine(), &dir.path().join("a.csv"), &["--obj-id", "99"]);
    assert_eq!(run.code, 1);
    assert!(
        run.said.contains("--obj-id 99: no such object"),
        "{}",
        run.said
    );
    let run = estimate(
        pristine(),
        &dir.path().join("b.csv"),
        &["--obj-id", "1", "--scene", "2"],
    );
    assert_eq!(run.code, 1);
    assert!(
        run.said.contains("are in no image's ground truth"),
        "{}",
        run.said
    );
    let (_d, root) = copy();
    std::fs::remove_dir_all(root.join("test")).unwrap();
    let run = estimate(&root, &dir.path().join("c.csv"), &[]);
    assert_eq!(run.code, 1);
    assert!(
        run.said.contains("no images in the test split"),
        "{}",
        run.said
    );
}

/// The summary counts ok / failed / skipped and names the most common reasons; with
/// `--allow-failures` a partly failed run exits 0.
#[test]
fn case5_the_summary_counts_and_names_the_reasons() {
    let (dir, root) = copy();
    std::fs::remove_file(root.join("test/000001/depth/000001.png")).unwrap();
    std::fs::remove_file(root.join("test/000002/depth/000002.png")).unwrap();
    let run = estimate(&root, &dir.path().join("r.csv"), &["--allow-failures"]);
    assert_eq!(run.code, 0, "{}", run.said);
    assert!(
        run.said.contains("6 pairs: 4 ok, 2 failed, 0 skipped"),
        "{}",
        run.said
    );
    assert!(
        run.said.contains("failed: 2× missing image: …"),
        "{}",
        run.said
    );
    assert_good_rows_unchanged(&run, PAIRS - 2);
}

/// `info` decodes every image: a truncated RGB and a truncated depth PNG are found, which the
/// header-only `--quick` pass does not see.
#[test]
fn case5_info_finds_truncated_pngs() {
    let (_dir, root) = copy();
    for file in ["test/000001/rgb/000001.png", "test/000002/depth/000000.png"] {
        let path = root.join(file);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    }
    let (code, said) = info(&root, &[]);
    assert_ne!(code, 0);
    assert!(said.contains("problems: 2: 2 bad image"), "{said}");
    assert!(
        said.contains("rgb/000001.png") && said.contains("depth/000000.png"),
        "{said}"
    );
    let (code, said) = info(&root, &["--quick"]);
    assert_eq!(code, 0, "{said}");
}

#[test]
fn case5_the_help_names_the_jsonl_beside_the_csv() {
    let a = partpose().args(["estimate", "--help"]).assert().success();
    let help = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(help.contains("<stem>.jsonl"), "{help}");
    assert!(!help.contains("results.jsonl"), "{help}");
}
