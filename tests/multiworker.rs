//! Many worker processes on one study. The Rust workers are `partpose bench tpe --study DIR`
//! processes: the `Study` and journal code `partpose train` runs, on a toy objective (a
//! sphere, each trial sleeping `--sleep-ms`) so that the processes really overlap without
//! rendering anything. The Python worker is Optuna's own `study.optimize` on the same journal.
//!
//! The Python parts need Python optuna (scripts/setup.sh installs it; `PARTPOSE_PYTHON` picks
//! the interpreter, default `python3`); without it they print why and skip.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use partpose::optimize::{
    SamplerKind, SearchSpace, Study, TrialState, FAIL_REASON_ATTR, INTERRUPTED_REASON, JOURNAL_FILE,
};
use serde_json::{json, Value};

const STUDY: &str = "bench";

fn python() -> String {
    std::env::var("PARTPOSE_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Whether Python optuna can be imported; prints why not.
fn optuna_available() -> bool {
    let ok = Command::new(python())
        .args(["-c", "import optuna"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!(
            "skipping the Python Optuna part: `{} -c \"import optuna\"` fails (scripts/setup.sh installs it)",
            python()
        );
    }
    ok
}

/// A Rust worker process, its worker-id prefix (the first line it prints) and its stdout.
struct Worker {
    child: Child,
    prefix: String,
    _stdout: BufReader<ChildStdout>,
}

fn spawn_worker(dir: &Path, trials: usize, sleep_ms: u64, seed: u64) -> Worker {
    let mut child = Command::new(env!("CARGO_BIN_EXE_partpose"))
        .args(["bench", "tpe", "--dim", "3", "--study"])
        .arg(dir)
        .args(["--trials", &trials.to_string()])
        .args(["--sleep-ms", &sleep_ms.to_string()])
        .args(["--seed", &seed.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .expect("partpose runs");
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let prefix = line
        .strip_prefix("worker ")
        .unwrap_or_else(|| panic!("first line {line:?}"))
        .trim()
        .to_string();
    Worker {
        child,
        prefix,
        _stdout: stdout,
    }
}

fn finish(mut w: Worker) {
    let status = w.child.wait().unwrap();
    assert!(status.success(), "worker {} exited with {status}", w.prefix);
}

/// One trial as the journal's lines say: who created it and its last state.
#[derive(Debug, Clone)]
struct Line {
    worker: String,
    state: TrialState,
    fail_reason: Option<Value>,
    /// Who wrote the final state.
    finished_by: Option<String>,
}

/// The study's trials by trial id, from the journal's complete lines (a line being written
/// is skipped). One study per journal here, so trial id = number.
fn trials(journal: &Path) -> Vec<Line> {
    let text = std::fs::read_to_string(journal).unwrap_or_default();
    let mut out: Vec<Line> = Vec::new();
    for l in text.split_inclusive('\n').filter(|l| l.ends_with('\n')) {
        let v: Value = serde_json::from_str(l).unwrap();
        let worker = v["worker_id"].as_str().unwrap_or_default().to_string();
        match v["op_code"].as_u64().unwrap() {
            4 => out.push(Line {
                worker,
                state: TrialState::from_code(v["state"].as_u64().unwrap_or(0)).unwrap(),
                fail_reason: None,
                finished_by: None,
            }),
            6 => {
                let t = &mut out[v["trial_id"].as_u64().unwrap() as usize];
                t.state = TrialState::from_code(v["state"].as_u64().unwrap()).unwrap();
                if t.state.is_finished() {
                    t.finished_by = Some(worker);
                }
            }
            8 => {
                if let Some(r) = v["user_attr"].get(FAIL_REASON_ATTR) {
                    out[v["trial_id"].as_u64().unwrap() as usize].fail_reason = Some(r.clone());
                }
            }
            _ => {}
        }
    }
    out
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < Duration::from_secs(60), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn complete(t: &[Line]) -> usize {
    t.iter().filter(|t| t.state == TrialState::Complete).count()
}

/// Python: load the study and print every trial's number, state and params.
const LOAD: &str = r#"
import json, sys
import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
optuna.logging.set_verbosity(optuna.logging.WARNING)
storage = JournalStorage(JournalFileBackend(sys.argv[1]))
study = optuna.load_study(study_name="bench", storage=storage)
print(json.dumps([{"number": t.number, "state": t.state.name, "params": t.params,
                   "user_attrs": t.user_attrs} for t in study.trials]))
"#;

fn python_trials(journal: &Path) -> Value {
    let out = Command::new(python())
        .args(["-c", LOAD])
        .arg(journal)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "optuna could not load the study: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn state_name(s: TrialState) -> &'static str {
    match s {
        TrialState::Running => "RUNNING",
        TrialState::Complete => "COMPLETE",
        TrialState::Pruned => "PRUNED",
        TrialState::Fail => "FAIL",
        TrialState::Waiting => "WAITING",
    }
}

/// partpose replays the journal (it opens cleanly) and Optuna sees the same trials: numbers,
/// states and parameters.
fn both_replay_the_same(dir: &Path) -> Vec<partpose::optimize::FrozenTrial> {
    let space = SearchSpace::new(["x0", "x1", "x2"]);
    let ours = Study::open(dir, STUDY, &space, SamplerKind::Tpe, 0)
        .unwrap()
        .trials()
        .to_vec();
    let numbers: Vec<usize> = ours.iter().map(|t| t.number).collect();
    assert_eq!(
        numbers,
        (0..ours.len()).collect::<Vec<_>>(),
        "unique, none lost"
    );
    if optuna_available() {
        let theirs = python_trials(&dir.join(JOURNAL_FILE));
        let theirs = theirs.as_array().unwrap();
        assert_eq!(theirs.len(), ours.len());
        for (o, t) in ours.iter().zip(theirs) {
            assert_eq!(t["number"], json!(o.number));
            assert_eq!(t["state"], state_name(o.state), "trial {}", o.number);
            assert_eq!(t["params"], json!(o.params), "trial {}", o.number);
        }
    }
    ours
}

#[test]
fn three_workers_share_thirty_trials_and_a_killed_ones_trial_is_failed_not_counted() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    // The victim's first trial would take ten minutes: it is surely mid-trial when killed.
    let victim = spawn_worker(dir.path(), 30, 600_000, 2);
    let mine = |w: &str, t: &Line| t.worker.starts_with(&format!("{w}-"));
    wait_for("the victim's trial", || {
        trials(&journal).iter().any(|t| mine(&victim.prefix, t))
    });
    // 200 ms trials: a alone needs about 6 s for the 29 the victim leaves, so b surely starts
    // in time to take some.
    let a = spawn_worker(dir.path(), 30, 200, 0);
    let b = spawn_worker(dir.path(), 30, 200, 1);
    wait_for("both live workers' trials", || {
        let t = trials(&journal);
        t.iter().any(|t| mine(&a.prefix, t)) && t.iter().any(|t| mine(&b.prefix, t))
    });
    wait_for("10 COMPLETE", || complete(&trials(&journal)) >= 10);
    // The live workers left the victim's running trial alone.
    let before_kill = trials(&journal);
    let victims: Vec<usize> = (0..before_kill.len())
        .filter(|&i| mine(&victim.prefix, &before_kill[i]))
        .collect();
    assert_eq!(victims.len(), 1);
    assert_eq!(before_kill[victims[0]].state, TrialState::Running);

    let mut victim = victim;
    victim.child.kill().unwrap(); // SIGKILL
    victim.child.wait().unwrap();
    finish(a);
    finish(b);

    let t = trials(&journal);
    assert_eq!(
        complete(&t),
        30,
        "exactly --trials COMPLETE across the workers"
    );
    assert_eq!(t.len(), 31, "30 COMPLETE and the killed one");
    let killed = &t[victims[0]];
    assert_eq!(killed.state, TrialState::Fail);
    assert_eq!(killed.fail_reason, Some(json!(INTERRUPTED_REASON)));
    let reaper = killed.finished_by.clone().unwrap();
    assert!(
        !reaper.starts_with(&victim.prefix),
        "failed by a live worker"
    );
    assert!(t.iter().all(|t| t.state.is_finished()));
    let ours = both_replay_the_same(dir.path());
    assert_eq!(ours.len(), 31);
    assert_eq!(ours[victims[0]].state, TrialState::Fail);
}

#[test]
fn a_killed_lone_workers_trial_is_failed_by_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    let mut victim = spawn_worker(dir.path(), 5, 600_000, 0);
    wait_for("the victim's trial", || !trials(&journal).is_empty());
    victim.child.kill().unwrap();
    victim.child.wait().unwrap();
    assert_eq!(trials(&journal)[0].state, TrialState::Running);
    finish(spawn_worker(dir.path(), 3, 0, 1));
    let t = trials(&journal);
    assert_eq!(t[0].state, TrialState::Fail);
    assert_eq!(t[0].fail_reason, Some(json!(INTERRUPTED_REASON)));
    assert_eq!(complete(&t), 3);
    assert_eq!(t.len(), 4);
    both_replay_the_same(dir.path());
}

/// Python: an Optuna worker on the same study, `n_trials` argv[2], each trial 100 ms.
const PYTHON_WORKER: &str = r#"
import sys, time
import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
optuna.logging.set_verbosity(optuna.logging.WARNING)
storage = JournalStorage(JournalFileBackend(sys.argv[1]))
study = optuna.create_study(study_name="bench", storage=storage, load_if_exists=True,
                            sampler=optuna.samplers.TPESampler(seed=0, constant_liar=True))
def objective(t):
    time.sleep(0.1)
    return sum((t.suggest_float(f"x{i}", 0.0, 1.0) - 0.5) ** 2 for i in range(3))
study.optimize(objective, n_trials=int(sys.argv[2]))
"#;

#[test]
fn a_rust_and_a_python_optuna_worker_share_one_study() {
    if !optuna_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join(JOURNAL_FILE);
    let mut py = Command::new(python())
        .args(["-c", PYTHON_WORKER])
        .arg(&journal)
        .arg("15")
        .spawn()
        .unwrap();
    // Started once Optuna (slow to import) has created the study, so the two overlap.
    wait_for("Optuna's study", || {
        std::fs::read_to_string(&journal).is_ok_and(|t| t.contains("\"bench\""))
    });
    let rust = spawn_worker(dir.path(), 30, 50, 0);
    let prefix = format!("{}-", rust.prefix);
    finish(rust);
    assert!(py.wait().unwrap().success(), "the Optuna worker failed");

    let t = trials(&journal);
    let by_python: Vec<&Line> = t
        .iter()
        .filter(|t| !t.worker.starts_with(&prefix))
        .collect();
    let by_rust = t.len() - by_python.len();
    assert_eq!(by_python.len(), 15, "every Optuna trial is in the journal");
    assert!(
        by_rust >= 15,
        "the Rust worker ran the rest of 30: {by_rust}"
    );
    assert!(t.iter().all(|t| t.state == TrialState::Complete));
    assert!(complete(&t) >= 30, "Optuna's last trials may overshoot 30");
    // They really ran at the same time: the trial numbers interleave.
    let owners: Vec<bool> = t.iter().map(|t| t.worker.starts_with(&prefix)).collect();
    let switches = owners.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(
        switches >= 4,
        "only {switches} switches between the workers"
    );
    let ours = both_replay_the_same(dir.path());
    assert_eq!(ours.len(), t.len());
    // Optuna's trials have all three parameters too, as we read them.
    let counts: BTreeMap<usize, usize> = ours.iter().map(|t| (t.number, t.params.len())).collect();
    assert!(counts.values().all(|&n| n == 3), "{counts:?}");
}
