//! The study and its journal: Optuna interoperability both ways, crash recovery, torn and
//! corrupt lines, locking, determinism and parallel workers.
//!
//! The interop tests run Python optuna (scripts/setup.sh installs it; `PARTPOSE_PYTHON`
//! picks the interpreter, default `python3`).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use partpose::optimize::{
    FrozenTrial, OptimizeError, SamplerKind, SearchSpace, Study, StudyConfig, TrialOutcome,
    TrialState, FAIL_REASON_ATTR, INTERRUPTED_REASON, JOURNAL_FILE, STALE_REASON, WORKERS_DIR,
};
use serde_json::{json, Value};

fn space() -> SearchSpace {
    SearchSpace::new(["mx", "my", "mz"])
}

fn sphere(p: &BTreeMap<String, f64>) -> f64 {
    p.values().map(|v| (v - 0.4) * (v - 0.4)).sum()
}

fn ok(p: &BTreeMap<String, f64>) -> Result<TrialOutcome, String> {
    Ok(TrialOutcome {
        value: sphere(p),
        user_attrs: BTreeMap::from([("pairs".to_string(), json!(20))]),
    })
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/optimize")
        .join(name)
}

fn python() -> String {
    std::env::var("PARTPOSE_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Runs a Python snippet (argv[1] = `arg`) and returns its stdout parsed as JSON.
fn run_python(code: &str, arg: &Path) -> Value {
    let out = Command::new(python())
        .arg("-c")
        .arg(code)
        .arg(arg)
        .output()
        .expect("python3 runs (scripts/setup.sh installs it with optuna)");
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("python printed JSON")
}

/// Python that loads study `fixture` (or argv[2]) from the journal argv[1] and prints its
/// trials as JSON.
const LOAD_WITH_OPTUNA: &str = r#"
import json, math, sys
import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
optuna.logging.set_verbosity(optuna.logging.WARNING)
storage = JournalStorage(JournalFileBackend(sys.argv[1]))
study = optuna.load_study(study_name="ours", storage=storage)
print(json.dumps({
    "direction": study.direction.name,
    "study_user_attrs": study.user_attrs,
    "trials": [{"number": t.number, "state": t.state.name, "value": t.value,
                "params": t.params, "user_attrs": t.user_attrs,
                "distributions": {k: [type(d).__name__, d.low, d.high, d.log, d.step]
                                  for k, d in t.distributions.items()},
                "has_start": t.datetime_start is not None,
                "has_complete": t.datetime_complete is not None} for t in study.trials],
    "best_number": study.best_trial.number,
}))
"#;

fn state_name(s: TrialState) -> &'static str {
    match s {
        TrialState::Running => "RUNNING",
        TrialState::Complete => "COMPLETE",
        TrialState::Pruned => "PRUNED",
        TrialState::Fail => "FAIL",
        TrialState::Waiting => "WAITING",
    }
}

#[test]
fn optuna_loads_a_study_we_wrote_with_the_same_numbers_params_states_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 5).unwrap();
    study.set_user_attr("obj_id", json!(3)).unwrap();
    let calls = AtomicUsize::new(0);
    study
        .optimize(
            14,
            1,
            |p| {
                if calls.fetch_add(1, Ordering::SeqCst) == 2 {
                    return Err("no estimate in 3 views".into());
                }
                ok(p)
            },
            |_| {},
        )
        .unwrap();
    let ours: Vec<FrozenTrial> = study.trials().to_vec();
    assert_eq!(ours.len(), 15, "14 complete + 1 failed");
    let best = study.best().unwrap().number;
    drop(study);

    let py = run_python(LOAD_WITH_OPTUNA, &dir.path().join(JOURNAL_FILE));
    assert_eq!(py["direction"], "MINIMIZE");
    assert_eq!(py["study_user_attrs"], json!({"obj_id": 3}));
    assert_eq!(py["best_number"], json!(best));
    let trials = py["trials"].as_array().unwrap();
    assert_eq!(trials.len(), ours.len());
    for (p, o) in trials.iter().zip(&ours) {
        assert_eq!(p["number"], json!(o.number));
        assert_eq!(p["state"], state_name(o.state), "trial {}", o.number);
        // Exact: the journal carries shortest round-trip decimal floats both ways.
        assert_eq!(p["value"], json!(o.value), "trial {}", o.number);
        assert_eq!(p["params"], json!(o.params), "trial {}", o.number);
        assert_eq!(p["user_attrs"], json!(o.user_attrs), "trial {}", o.number);
        for name in ["mx", "my", "mz"] {
            assert_eq!(
                p["distributions"][name],
                json!(["FloatDistribution", 0.0, 1.0, false, null])
            );
        }
        assert_eq!(p["has_start"], json!(true));
        assert_eq!(p["has_complete"], json!(true));
    }
    assert_eq!(trials[2]["state"], "FAIL");
    assert_eq!(
        trials[2]["user_attrs"][FAIL_REASON_ATTR],
        "no estimate in 3 views"
    );
}

/// The committed fixture written by optuna 5.1 (tests/data/optimize/make_fixture.py).
#[test]
fn we_read_a_study_optuna_wrote() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    std::fs::copy(fixture("optuna_written.jsonl"), &journal).unwrap();
    let expected: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("optuna_written.expected.json")).unwrap(),
    )
    .unwrap();
    let space = SearchSpace::new(["mx", "my"]);
    let study = Study::open(dir.path(), "fixture", &space, SamplerKind::Tpe, 0).unwrap();
    assert_eq!(json!(study.user_attrs()), expected["study_user_attrs"]);
    let want = expected["trials"].as_array().unwrap();
    assert_eq!(study.trials().len(), want.len());
    for (t, w) in study.trials().iter().zip(want) {
        assert_eq!(json!(t.number), w["number"]);
        assert_eq!(json!(t.params), w["params"], "trial {}", t.number);
        assert_eq!(json!(t.value), w["value"], "trial {}", t.number);
        assert_eq!(
            json!(t.user_attrs).as_object().unwrap().get("pairs"),
            w["user_attrs"].get("pairs")
        );
        // The asked-but-never-told trial 12 is what a crash of an Optuna worker leaves: days
        // old, past the stale-trial timeout, so FAIL after our open.
        let want_state = if w["state"] == "RUNNING" {
            "FAIL"
        } else {
            w["state"].as_str().unwrap()
        };
        assert_eq!(state_name(t.state), want_state, "trial {}", t.number);
    }
    // Trial ids count the other study's 3 trials too.
    assert_eq!(study.trials()[0].trial_id, 3);
    assert_eq!(study.trials()[8].user_attrs["worst"], json!("Infinity"));
    assert_eq!(
        study.trials()[12].user_attrs[FAIL_REASON_ATTR],
        json!(STALE_REASON)
    );
    assert_eq!(study.completed(), 10);
    let best = study.best().unwrap();
    assert_eq!(
        json!(best.number),
        json!(
            want.iter()
                .filter(|w| w["state"] == "COMPLETE")
                .min_by(|a, b| a["value"]
                    .as_f64()
                    .unwrap()
                    .total_cmp(&b["value"].as_f64().unwrap()))
                .unwrap()["number"]
        )
    );
}

#[test]
fn optuna_and_we_take_turns_on_one_study() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    // Optuna starts the study (5 trials), we continue it to 12 COMPLETE, Optuna adds 3 more.
    let optuna_adds = r#"
import json, sys
import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
optuna.logging.set_verbosity(optuna.logging.WARNING)
storage = JournalStorage(JournalFileBackend(sys.argv[1]))
study = optuna.create_study(study_name="ours", storage=storage, load_if_exists=True,
                            sampler=optuna.samplers.TPESampler(seed=1))
n = 5 if len(study.trials) == 0 else 3
study.optimize(lambda t: sum((t.suggest_float(k, 0.0, 1.0) - 0.4) ** 2 for k in ["mx", "my", "mz"]),
               n_trials=n)
print(json.dumps([[t.number, t.state.name, t.value] for t in study.trials]))
"#;
    let first = run_python(optuna_adds, &journal);
    assert_eq!(first.as_array().unwrap().len(), 5);
    {
        let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 2).unwrap();
        assert_eq!(study.completed(), 5);
        study.optimize(12, 1, ok, |_| {}).unwrap();
        assert_eq!(study.trials().len(), 12);
    }
    let after = run_python(optuna_adds, &journal);
    let after = after.as_array().unwrap();
    assert_eq!(after.len(), 15);
    assert!(after.iter().all(|t| t[1] == "COMPLETE"));
    let study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 2).unwrap();
    assert_eq!(study.completed(), 15);
    for (t, p) in study.trials().iter().zip(after) {
        assert_eq!(json!(t.value), p[2]);
    }
}

#[test]
fn a_torn_last_line_is_dropped_and_the_study_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    {
        let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap();
        study.optimize(4, 1, ok, |_| {}).unwrap();
    }
    let intact = std::fs::read(&journal).unwrap();
    // A crash in the middle of writing a line.
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&journal)
        .unwrap();
    f.write_all(br#"{"op_code":4,"worker_id":"x","study_id":0,"datetime_st"#)
        .unwrap();
    drop(f);
    let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap();
    assert_eq!(study.trials().len(), 4);
    assert_eq!(
        std::fs::read(&journal).unwrap(),
        intact,
        "the torn tail is cut off"
    );
    study.optimize(6, 1, ok, |_| {}).unwrap();
    drop(study);
    let study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap();
    assert_eq!(study.completed(), 6);
}

#[test]
fn a_corrupt_line_elsewhere_is_an_error_naming_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    {
        let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap();
        study.optimize(3, 1, ok, |_| {}).unwrap();
    }
    let text = std::fs::read_to_string(&journal).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() > 4);
    lines[2] = r#"{"op_code":4,"worker_id": garbage"#;
    std::fs::write(&journal, lines.join("\n") + "\n").unwrap();
    let err = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap_err();
    match &err {
        OptimizeError::Corrupt { line, path, .. } => {
            assert_eq!(*line, 3);
            assert_eq!(path, &journal);
        }
        other => panic!("expected Corrupt, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("line 3") && msg.contains(JOURNAL_FILE),
        "{msg}"
    );

    // A valid JSON line that is not an operation is corrupt too.
    lines[2] = r#"{"op_code":6,"worker_id":"w","state":1}"#;
    std::fs::write(&journal, lines.join("\n") + "\n").unwrap();
    let err = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap_err();
    assert!(
        err.to_string().contains("line 3") && err.to_string().contains("trial_id"),
        "{err}"
    );
}

/// A RUNNING trial's CREATE_TRIAL line as worker `worker_id` writes it, started at `start`.
fn running_trial(worker_id: &str, start: &str) -> Value {
    json!({"op_code": 4, "worker_id": worker_id, "study_id": 0,
        "datetime_start": start, "state": 0, "value": null,
        "values": null, "params": {"mx": 0.5, "my": 0.5, "mz": 0.5},
        "distributions": {"mx": SearchSpace::distribution_json(),
            "my": SearchSpace::distribution_json(), "mz": SearchSpace::distribution_json()},
        "user_attrs": {}, "system_attrs": {}, "intermediate_values": {}})
}

fn append(journal: &Path, line: &Value) {
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(journal)
        .unwrap();
    writeln!(f, "{line}").unwrap();
}

/// A timestamp `secs_ago` seconds before now, as Python's isoformat writes UTC.
fn iso_ago(secs_ago: u64) -> String {
    let out = Command::new(python())
        .arg("-c")
        .arg("import datetime, sys; print((datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(seconds=int(sys.argv[1]))).isoformat(timespec='microseconds'))")
        .arg(secs_ago.to_string())
        .output()
        .expect("python3 runs");
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

#[test]
fn a_dead_workers_trial_is_failed_on_reopen_and_not_counted() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    {
        let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 1).unwrap();
        study.optimize(3, 1, ok, |_| {}).unwrap();
    }
    // What a SIGKILL during trial 3's objective leaves: its CREATE_TRIAL and nothing after,
    // and the dead worker's lock file, which nobody holds any more.
    let dead = "0b7e3c1a-6a0e-4d0c-9a51-3f1f2a0c9d11";
    std::fs::write(
        dir.path().join(WORKERS_DIR).join(format!("{dead}.lock")),
        "",
    )
    .unwrap();
    append(&journal, &running_trial(&format!("{dead}-0"), &iso_ago(1)));
    {
        let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 1).unwrap();
        let t = &study.trials()[3];
        assert_eq!(t.state, TrialState::Fail);
        assert_eq!(t.user_attrs[FAIL_REASON_ATTR], json!(INTERRUPTED_REASON));
        assert_eq!(study.completed(), 3);
        assert!(
            !dir.path()
                .join(WORKERS_DIR)
                .join(format!("{dead}.lock"))
                .exists(),
            "the dead worker's lock file is removed once its trial is failed"
        );
        // Resuming to 5 COMPLETE adds exactly two trials.
        study.optimize(5, 1, ok, |_| {}).unwrap();
        assert_eq!(study.trials().len(), 6);
        assert_eq!(study.completed(), 5);
    }
    // The FAIL was journaled: a plain reader (Optuna) sees it too.
    let py = run_python(LOAD_WITH_OPTUNA, &journal);
    assert_eq!(py["trials"][3]["state"], "FAIL");
    assert_eq!(
        py["trials"][3]["user_attrs"][FAIL_REASON_ATTR],
        INTERRUPTED_REASON
    );
    // A clean exit leaves no worker lock behind.
    assert_eq!(
        std::fs::read_dir(dir.path().join(WORKERS_DIR))
            .unwrap()
            .count(),
        0
    );
}

#[test]
fn a_trial_without_a_partpose_worker_lock_is_failed_only_past_the_stale_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 1).unwrap();
    // A Python Optuna worker's trial (uuid and thread ident, no lock file), one minute old,
    // and one two days old.
    let python = "d61c9e05-1a73-43c0-8cfa-56deaca6e026-139700157762432";
    append(&journal, &running_trial(python, &iso_ago(60)));
    append(&journal, &running_trial(python, &iso_ago(2 * 86_400)));
    let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 1).unwrap();
    assert_eq!(study.trials()[0].state, TrialState::Running, "left alone");
    assert_eq!(study.trials()[1].state, TrialState::Fail);
    assert_eq!(
        study.trials()[1].user_attrs[FAIL_REASON_ATTR],
        json!(STALE_REASON)
    );
    // The young foreign trial does not hold the study back: 3 COMPLETE are reached without
    // waiting for it, and it stays RUNNING.
    study.optimize(3, 2, ok, |_| {}).unwrap();
    assert_eq!(study.completed(), 3);
    assert_eq!(study.trials().len(), 5);
    assert_eq!(study.trials()[0].state, TrialState::Running);
    drop(study);
    // With a one-minute timeout it is stale too.
    let config = StudyConfig {
        stale_trial_secs: 30.0,
        ..StudyConfig::default()
    };
    let study =
        Study::open_with(dir.path(), "ours", &space(), SamplerKind::Tpe, 1, config).unwrap();
    assert_eq!(study.trials()[0].state, TrialState::Fail);
    assert_eq!(
        study.trials()[0].user_attrs[FAIL_REASON_ATTR],
        json!(STALE_REASON)
    );
}

#[test]
fn two_openers_share_a_study_and_a_live_workers_trial_is_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 1).unwrap();
    // While `a` evaluates trial 0, a second opener must neither be refused nor fail that
    // trial, and sees it as running (a liar for its sampler).
    let opened = AtomicUsize::new(0);
    a.optimize(
        1,
        1,
        |p| {
            let b = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 2).unwrap();
            assert_eq!(b.trials().len(), 1);
            assert_eq!(b.trials()[0].state, TrialState::Running);
            opened.fetch_add(1, Ordering::SeqCst);
            ok(p)
        },
        |_| {},
    )
    .unwrap();
    assert_eq!(opened.load(Ordering::SeqCst), 1);
    let mut b = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 2).unwrap();
    assert_ne!(a.worker_prefix(), b.worker_prefix());
    b.optimize(3, 1, ok, |_| {}).unwrap();
    a.refresh().unwrap();
    for s in [&a, &b] {
        let numbers: Vec<usize> = s.trials().iter().map(|t| t.number).collect();
        assert_eq!(numbers, vec![0, 1, 2]);
        assert!(s.trials().iter().all(|t| t.state == TrialState::Complete));
    }
}

#[cfg(unix)]
#[test]
fn we_wait_for_optunas_append_lock_and_break_a_stale_one() {
    let dir = tempfile::tempdir().unwrap();
    let lock = dir.path().join(format!("{JOURNAL_FILE}.lock"));
    let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 1).unwrap();
    // A live Optuna writer holds its symlink lock for 300 ms.
    std::os::unix::fs::symlink(JOURNAL_FILE, &lock).unwrap();
    let remover = {
        let lock = lock.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            std::fs::remove_file(lock).unwrap();
        })
    };
    let t0 = Instant::now();
    study.set_user_attr("k", json!(1)).unwrap();
    assert!(
        t0.elapsed() >= Duration::from_millis(250),
        "{:?}",
        t0.elapsed()
    );
    remover.join().unwrap();
    assert!(!lock.exists(), "released after the append");
    drop(study);

    // A lock left by a killed writer is broken once older than stale_lock_secs.
    std::os::unix::fs::symlink(JOURNAL_FILE, &lock).unwrap();
    let mut config = StudyConfig::default();
    config.journal.stale_lock_secs = 0.2;
    let t0 = Instant::now();
    let study =
        Study::open_with(dir.path(), "ours", &space(), SamplerKind::Random, 1, config).unwrap();
    assert!(t0.elapsed() >= Duration::from_millis(150));
    assert_eq!(study.user_attrs()["k"], json!(1));
    assert!(!lock.exists());
}

#[test]
fn the_same_seed_gives_the_same_trials_even_across_a_resume() {
    let run = |seed: u64, stops: &[usize]| -> Vec<BTreeMap<String, f64>> {
        let dir = tempfile::tempdir().unwrap();
        for &n in stops {
            let mut s = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, seed).unwrap();
            s.optimize(n, 1, ok, |_| {}).unwrap();
        }
        let s = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, seed).unwrap();
        s.trials().iter().map(|t| t.params.clone()).collect()
    };
    let straight = run(9, &[25]);
    assert_eq!(straight.len(), 25);
    assert_eq!(straight, run(9, &[25]));
    assert_eq!(
        straight,
        run(9, &[7, 12, 25]),
        "a resumed study proposes the same"
    );
    let other = run(10, &[25]);
    assert_ne!(straight[0], other[0]);
    assert_ne!(straight[24], other[24]);
}

#[test]
fn parallel_workers_stop_at_exactly_the_requested_complete_count() {
    let dir = tempfile::tempdir().unwrap();
    let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Tpe, 4).unwrap();
    let calls = AtomicUsize::new(0);
    let mut seen = Vec::new();
    study
        .optimize(
            24,
            3,
            |p| {
                std::thread::sleep(Duration::from_millis(5));
                if calls.fetch_add(1, Ordering::SeqCst) % 7 == 3 {
                    return Err("flaky".into());
                }
                ok(p)
            },
            |f| seen.push((f.trial.number, f.trial.state)),
        )
        .unwrap();
    assert_eq!(study.completed(), 24);
    let trials = study.trials();
    assert!(trials.iter().all(|t| t.state.is_finished()));
    assert_eq!(seen.len(), trials.len(), "on_trial once per trial");
    assert_eq!(trials.len(), calls.load(Ordering::SeqCst));
    let numbers: Vec<usize> = trials.iter().map(|t| t.number).collect();
    assert_eq!(numbers, (0..trials.len()).collect::<Vec<_>>());
    // Already done: a second call runs nothing.
    study
        .optimize(24, 3, ok, |_| panic!("no trial expected"))
        .unwrap();
}

#[test]
fn a_broken_objective_stops_with_an_error_instead_of_looping() {
    let dir = tempfile::tempdir().unwrap();
    let config = StudyConfig {
        max_consecutive_failures: 4,
        ..StudyConfig::default()
    };
    let mut study =
        Study::open_with(dir.path(), "ours", &space(), SamplerKind::Tpe, 1, config).unwrap();
    let err = study
        .optimize(10, 1, |_| Err("renderer lost".to_string()), |_| {})
        .unwrap_err();
    assert!(
        matches!(&err, OptimizeError::TooManyFailures { count: 4, last_reason, .. } if last_reason == "renderer lost"),
        "{err:?}"
    );
    assert_eq!(study.trials().len(), 4);
    // A panic and a NaN are FAIL trials too, with their reasons.
    study
        .optimize(
            1,
            1,
            |p| {
                if p["mx"] < 2.0 && COUNT.fetch_add(1, Ordering::SeqCst) == 0 {
                    panic!("boom");
                }
                if COUNT.load(Ordering::SeqCst) == 2 {
                    COUNT.fetch_add(1, Ordering::SeqCst);
                    return Ok(TrialOutcome {
                        value: f64::NAN,
                        user_attrs: BTreeMap::new(),
                    });
                }
                ok(p)
            },
            |_| {},
        )
        .unwrap();
    let t = study.trials();
    assert_eq!(
        t[4].user_attrs[FAIL_REASON_ATTR],
        json!("the objective panicked: boom")
    );
    assert_eq!(
        t[5].user_attrs[FAIL_REASON_ATTR],
        json!("the objective returned NaN")
    );
    assert_eq!(t[6].state, TrialState::Complete);
}

static COUNT: AtomicUsize = AtomicUsize::new(0);

#[test]
fn tpe_study_beats_random_study_on_a_sphere() {
    let best = |kind| {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Study::open(dir.path(), "ours", &space(), kind, 3).unwrap();
        s.optimize(60, 1, ok, |_| {}).unwrap();
        s.best().unwrap().value.unwrap()
    };
    let (tpe, random) = (best(SamplerKind::Tpe), best(SamplerKind::Random));
    assert!(tpe < random, "tpe {tpe} random {random}");
}

#[test]
fn optuna_and_we_write_one_journal_at_the_same_time_without_mixing_lines() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    let mut study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 6).unwrap();
    // Optuna writes its own study into the same file, through its default symlink lock.
    let writer = r#"
import sys, time, optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
optuna.logging.set_verbosity(optuna.logging.WARNING)
storage = JournalStorage(JournalFileBackend(sys.argv[1]))
study = optuna.create_study(study_name="theirs", storage=storage,
                            sampler=optuna.samplers.RandomSampler(seed=0))
# Each trial takes a while, so Optuna is still writing for the whole of our run (on a loaded
# machine its 40 quick trials could otherwise finish before ours begin).
def objective(t):
    time.sleep(0.02)
    return t.suggest_float("z", 0.0, 1.0)
study.optimize(objective, n_trials=40)
"#;
    let mut child = Command::new(python())
        .arg("-c")
        .arg(writer)
        .arg(&journal)
        .spawn()
        .expect("python3 runs");
    // Start once Optuna has created its study, so the two really write at the same time.
    let t0 = Instant::now();
    while !std::fs::read_to_string(&journal)
        .unwrap()
        .contains("\"theirs\"")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "optuna never started"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // Each of our trials waits until Optuna has suggested more values than we have finished
    // trials, so the two writers alternate however the machine schedules them (a loaded
    // machine once let our 40 trials run between two of Optuna's).
    let ours_done = AtomicUsize::new(0);
    let theirs = || {
        std::fs::read_to_string(&journal)
            .unwrap()
            .lines()
            .filter(|l| serde_json::from_str::<Value>(l).is_ok_and(|v| v["param_name"] == "z"))
            .count()
    };
    study
        .optimize(
            40,
            2,
            |p| {
                let t0 = Instant::now();
                while theirs() <= ours_done.load(Ordering::SeqCst).min(39)
                    && t0.elapsed() < Duration::from_secs(30)
                {
                    std::thread::sleep(Duration::from_millis(5));
                }
                ours_done.fetch_add(1, Ordering::SeqCst);
                ok(p)
            },
            |_| {},
        )
        .unwrap();
    assert!(child.wait().unwrap().success());
    drop(study);
    // The writers' lines interleave (each worker id starts with its process's uuid).
    let text = std::fs::read_to_string(&journal).unwrap();
    let owners: Vec<String> = text
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["worker_id"]
                .as_str()
                .unwrap()[..36]
                .to_string()
        })
        .collect();
    let switches = owners.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(switches >= 4, "only {switches} switches between writers");
    let counts = run_python(
        r#"
import json, sys, optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
storage = JournalStorage(JournalFileBackend(sys.argv[1]))
print(json.dumps({s.study_name: [len(s.trials), sum(t.state.name == "COMPLETE" for t in s.trials)]
                  for s in (optuna.load_study(study_name=n, storage=storage) for n in ["ours", "theirs"])}))
"#,
        &journal,
    );
    assert_eq!(counts, json!({"ours": [40, 40], "theirs": [40, 40]}));
    let study = Study::open(dir.path(), "ours", &space(), SamplerKind::Random, 6).unwrap();
    assert_eq!(study.completed(), 40);
    assert!(study.trials().iter().all(|t| t.params.len() == 3));
}
