//! ROI learning end to end: the objective on true poses, and a real `partpose train` process
//! killed with SIGKILL at random moments, resumed, and stopped at `--trials` completed trials.

mod common;

use partpose::dataset::{Dataset, Split};
use partpose::geometry::{rotation_from_axis_angle, Pose};
use partpose::optimize::{FrozenTrial, SamplerKind, SearchSpace, Study, TrialState};
use partpose::train::{self, consistency, make_pairs, ObjectiveConfig};
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// world_from_object of every train view of object 1 from the ground truth.
fn true_world_poses(ds: &Dataset) -> (Vec<partpose::dataset::ImageId>, Vec<Option<Pose>>) {
    let ids = train::train_images(ds, 1).unwrap();
    let poses = ids
        .iter()
        .map(|id| {
            let gt = ds.scene_gt(Split::Train, id.scene_id).unwrap().unwrap();
            let camera_from_object = gt[&id.im_id][0].camera_from_object;
            let world_from_camera = ds.camera(*id).unwrap().world_from_camera.unwrap();
            Some(world_from_camera.compose(&camera_from_object))
        })
        .collect();
    (ids, poses)
}

#[test]
fn true_poses_are_consistent_and_a_perturbed_pose_costs_its_error() {
    let dir = common::train_dataset(&[1], 2, 4, false);
    let ds = Dataset::open(dir.path()).unwrap();
    let (ids, mut poses) = true_world_poses(&ds);
    assert_eq!(ids.len(), 8);
    let pairs = make_pairs(&ids, 0);
    assert_eq!(pairs.len(), 4);
    let cfg = ObjectiveConfig::default();
    let truth = consistency(&poses, &pairs, &cfg);
    // The files keep poses to float precision in mm: the object does not move between views.
    assert!(truth.value < 1e-4, "{truth:?}");
    assert_eq!(truth.failed_views, 0);

    // 10 mm on one view of one pair: that pair costs 0.010, the mean over 4 pairs 0.0025.
    let a = pairs[0].0;
    let base = poses[a].unwrap();
    poses[a] = Some(Pose::new(
        base.rotation,
        base.translation + glam::Vec3::new(0.0, 0.010, 0.0),
    ));
    let moved = consistency(&poses, &pairs, &cfg);
    assert!((moved.value - 0.0025).abs() < 1e-4, "{moved:?}");
    // Turned by 0.2 rad as well: + 0.1 · 0.2 / 4 = 0.005.
    poses[a] = Some(Pose::new(
        rotation_from_axis_angle(glam::Vec3::X, 0.2) * base.rotation,
        poses[a].unwrap().translation,
    ));
    let turned = consistency(&poses, &pairs, &cfg);
    assert!((turned.value - 0.0075).abs() < 2e-4, "{turned:?}");
    // No estimate for the view: the stated penalty, 0.5 / 4.
    poses[a] = None;
    let missing = consistency(&poses, &pairs, &cfg);
    assert_eq!(missing.failed_views, 1);
    assert!((missing.value - 0.125).abs() < 1e-4, "{missing:?}");
}

const TRIALS: usize = 8;

fn train_cmd(data: &Path, study: &Path, trials: usize) -> Command {
    let mut cmd = Command::new(assert_cmd::cargo::cargo_bin("partpose"));
    cmd.args(["train", "--obj-id", "1", "--seed", "3", "--quiet"])
        .arg("--dataset")
        .arg(data)
        .arg("--study")
        .arg(study)
        .arg("--trials")
        .arg(trials.to_string());
    cmd
}

/// CREATE_TRIAL records (op 4) written so far; a torn last line is not counted.
fn trials_created(study: &Path) -> usize {
    std::fs::read_to_string(study.join("journal.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["op_code"] == 4)
        .count()
}

fn open(study: &Path) -> Study {
    let space = SearchSpace::new(train::param_names(false));
    Study::open(study, "obj_000001", &space, SamplerKind::Tpe, 3).unwrap()
}

fn completed(trials: &[FrozenTrial]) -> BTreeMap<usize, (f64, BTreeMap<String, f64>)> {
    trials
        .iter()
        .filter(|t| t.state == TrialState::Complete)
        .map(|t| (t.number, (t.value.unwrap(), t.params.clone())))
        .collect()
}

#[test]
fn a_killed_train_run_resumes_without_losing_trials_and_stops_at_the_total() {
    let data = common::train_dataset(&[1], 1, 4, true);
    let work = tempfile::tempdir().unwrap();
    let study = work.path().join("study");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut seen: BTreeMap<usize, (f64, BTreeMap<String, f64>)> = BTreeMap::new();
    let mut kills = 0;
    let started = Instant::now();
    for round in 0..5 {
        let mut child = train_cmd(data.path(), &study, TRIALS)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // The first kill lands at a random moment of start-up (perception, renderer); the
        // others at a random moment after this run created a trial of its own.
        let before = trials_created(&study);
        let deadline = Instant::now() + Duration::from_secs(60);
        if round > 0 {
            while trials_created(&study) == before && Instant::now() < deadline {
                if child.try_wait().unwrap().is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        std::thread::sleep(Duration::from_millis(rng.random_range(0..1500)));
        if child.try_wait().unwrap().is_some() {
            break; // finished before the kill: nothing left to interrupt
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        kills += 1;
        let s = open(&study);
        let now = completed(s.trials());
        for (number, old) in &seen {
            assert_eq!(
                now.get(number),
                Some(old),
                "completed trial {number} lost or changed"
            );
        }
        assert!(now.len() <= TRIALS);
        seen = now;
    }
    assert!(kills >= 3, "only {kills} kills landed");

    // Rerunning the same command completes the study: exactly TRIALS completed in total.
    let out = train_cmd(data.path(), &study, TRIALS).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = open(&study);
    let trials = s.trials().to_vec();
    let done = completed(&trials);
    assert_eq!(
        done.len(),
        TRIALS,
        "states: {:?}",
        trials.iter().map(|t| t.state).collect::<Vec<_>>()
    );
    for (number, old) in &seen {
        assert_eq!(
            done.get(number),
            Some(old),
            "completed trial {number} lost or changed"
        );
    }
    // Every other trial is one a kill left RUNNING, now FAIL with the reason, not counted.
    let failed: Vec<&FrozenTrial> = trials
        .iter()
        .filter(|t| t.state != TrialState::Complete)
        .collect();
    assert!(!failed.is_empty(), "no kill interrupted a trial");
    assert!(failed.len() <= kills);
    for t in &failed {
        assert_eq!(t.state, TrialState::Fail);
        assert_eq!(t.value, None);
        assert!(t.user_attrs.contains_key("fail_reason"), "{t:?}");
    }
    assert_eq!(trials.len(), TRIALS + failed.len());
    let failed_count = failed.len();
    // Every completed trial records its failed views.
    assert!(trials
        .iter()
        .filter(|t| t.state == TrialState::Complete)
        .all(|t| t.user_attrs.contains_key(train::ATTR_FAILED_VIEWS)));

    // roi.json holds the best trial; history.png is written.
    let best = s.best().unwrap().clone();
    drop(s);
    let roi = partpose::roi::RoiFile::read(&study.join("roi.json")).unwrap();
    assert_eq!(roi.roi.md as f64, best.params["md"] as f32 as f64);
    let provenance = roi
        .provenance
        .as_ref()
        .expect("train records how the ROI was learned");
    assert_eq!(provenance.trials, TRIALS);
    assert_eq!(Some(provenance.objective), best.value);
    assert_eq!(provenance.best_trial, best.number);
    assert!(roi.mesh_sha256().is_some_and(|h| h.starts_with("sha256:")));
    assert!(image::open(study.join("history.png")).is_ok());

    // The cache holds the 4 views; a corrupt entry is recomputed with a warning, and asking
    // for 2 more trials continues the study to TRIALS + 2.
    let cache: Vec<_> = std::fs::read_dir(study.join("cache"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    assert_eq!(cache.len(), 4, "{cache:?}");
    std::fs::write(&cache[0], "{not json").unwrap();
    let out = train_cmd(data.path(), &study, TRIALS + 2).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("perception cache entry") && stderr.contains("recomputed"),
        "{stderr}"
    );
    assert_eq!(open(&study).completed(), TRIALS + 2);
    eprintln!(
        "kill test: {kills} kills, {failed_count} interrupted trials, {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

/// The anchored proposals start from where the reference keypoint lies on the model, found
/// without any pose by transferring it into renders of the mesh. On a pouch (object 1) and a
/// cable appliance (object 4) it must land on the rigid part (the cap, the adapter body).
#[test]
fn the_reference_keypoint_is_found_on_the_rigid_part_of_the_model() {
    let data = common::train_dataset(&[1, 4], 1, 1, true);
    let ds = Dataset::open(data.path()).unwrap();
    let mut renderer =
        partpose::render::Renderer::new(partpose::render::RenderConfig::default()).unwrap();
    for obj_id in [1u32, 4] {
        let mut features = partpose::features::BuiltinFeatures::default();
        let reference = partpose::perception::load_reference(&ds, obj_id, &mut features).unwrap();
        let mesh = partpose::mesh::Mesh::load(&ds.model_path(obj_id).unwrap()).unwrap();
        let found = train::keypoint_on_model(&mut renderer, &mesh, &reference, &mut features)
            .unwrap()
            .expect("a render matched");
        let demo = partpose::synth::objects::scanned(obj_id).unwrap();
        // Inside the rigid part's box, with 5 mm for the match's grid step.
        let off = (found.point - demo.rigid_center).abs() - demo.rigid_half_size;
        assert!(
            off.max_element() < 0.005,
            "object {obj_id}: keypoint at {:?} mm, rigid box {:?} ± {:?} mm",
            found.point * 1000.0,
            demo.rigid_center * 1000.0,
            demo.rigid_half_size * 1000.0
        );
        assert!(found.in_box.iter().all(|c| (0.0..=1.0).contains(c)));
    }
}

/// The studies shipped in `trials/` (which `demo --quick` starts from) resume under the current
/// defaults: their recorded settings equal what `train` writes now, so a change to the train
/// estimator's configuration cannot silently orphan them.
#[test]
fn the_shipped_studies_resume_under_the_current_settings() {
    let ids = [1u32, 2, 3, 4, 5, 6];
    let dir = common::train_dataset(&ids, 1, 1, false);
    let trials = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials");
    for obj_id in ids {
        let name = format!("obj_{obj_id:06}");
        let study = dir.path().join(&name);
        std::fs::create_dir_all(&study).unwrap();
        std::fs::copy(
            trials.join(&name).join("journal.jsonl"),
            study.join("journal.jsonl"),
        )
        .unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_partpose"))
            .args(["train", "--dataset"])
            .arg(dir.path())
            .args([
                "--obj-id",
                &obj_id.to_string(),
                "--trials",
                "200",
                "--study",
            ])
            .arg(&study)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("already has 200 completed trials"),
            "object {obj_id}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let roi = partpose::roi::RoiFile::read(&study.join("roi.json")).unwrap();
        let shipped = partpose::roi::RoiFile::read(&trials.join(&name).join("roi.json")).unwrap();
        assert_eq!(roi.roi, shipped.roi, "object {obj_id}");
        assert_eq!(roi.mask_weights, shipped.mask_weights, "object {obj_id}");
        let (now, then) = (roi.provenance.unwrap(), shipped.provenance.unwrap());
        assert_eq!(
            (now.best_trial, now.objective, now.trials),
            (then.best_trial, then.objective, then.trials),
            "object {obj_id}"
        );
        // The shipped study was learned on the demo mesh this dataset has.
        assert_eq!(now.mesh_sha256, then.mesh_sha256, "object {obj_id}");
    }
}

/// `train --log-format json`: the views' and the trials' progress as JSON events on stderr,
/// one `item` per finished trial with the best value so far, and an `end` with the count.
#[test]
fn train_reports_json_events_per_trial() {
    let data = common::train_dataset(&[1], 1, 2, true);
    let study = data.path().join("study");
    let out = train_cmd(data.path(), &study, 2)
        .args(["--log-format", "json"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let events: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stderr)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    let trials: Vec<&serde_json::Value> = events
        .iter()
        .filter(|e| e["job"] == "train" && e["event"] == "item" && e["done"].as_u64() > Some(0))
        .collect();
    assert_eq!(trials.len(), 2, "{events:#?}");
    assert!(trials
        .iter()
        .all(|e| e["best_value"].is_number() && e["total"] == 2));
    let end = events
        .iter()
        .find(|e| e["job"] == "train" && e["event"] == "end")
        .unwrap();
    assert_eq!(end["ran"], 2);
    assert!(events
        .iter()
        .any(|e| e["job"] == "train-views" && e["event"] == "end"));
    // The new study recorded the inner loop `auto` resolved to on this adapter, so that it
    // resumes on the same one anywhere.
    let settings = recorded_settings(&study);
    let cpu = partpose::render::Renderer::new(partpose::render::RenderConfig::default())
        .unwrap()
        .is_cpu();
    let expected = if cpu { "points" } else { "render" };
    assert_eq!(settings["estimator"]["inner_loop"], expected, "{settings}");
}

/// The `partpose_settings` a study's journal records.
fn recorded_settings(study: &Path) -> serde_json::Value {
    let journal = std::fs::read_to_string(study.join("journal.jsonl")).unwrap();
    let text = journal
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find_map(|v| {
            v["user_attr"]["partpose_settings"]
                .as_str()
                .map(str::to_string)
        })
        .expect("a partpose_settings record");
    serde_json::from_str(&text).unwrap()
}
