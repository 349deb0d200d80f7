//! The study: owns the optimisation loop, the sampler and the journal.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Condvar, Mutex, MutexGuard};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::journal::{op, utc_now_iso, Journal, JournalConfig, DIRECTION_MINIMIZE};
use super::{
    FrozenTrial, OptimizeError, RandomSampler, Sampler, SamplerKind, SearchSpace, TpeConfig,
    TpeSampler, TrialOutcome, TrialState,
};

/// User attribute carrying why a trial failed (the objective's error, a panic, a crash).
pub const FAIL_REASON_ATTR: &str = "fail_reason";
/// The reason written for trials found RUNNING when a study is opened.
pub const INTERRUPTED_REASON: &str = "left RUNNING by an interrupted run";

/// Study settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StudyConfig {
    pub tpe: TpeConfig,
    pub journal: JournalConfig,
    /// Stop with an error after this many trials in a row failed (a broken objective would
    /// otherwise loop for ever, since only COMPLETE trials count).
    pub max_consecutive_failures: usize,
}

impl Default for StudyConfig {
    fn default() -> Self {
        Self {
            tpe: TpeConfig::default(),
            journal: JournalConfig::default(),
            max_consecutive_failures: 20,
        }
    }
}

/// A minimisation study stored in `DIR/journal.jsonl` (see the module docs of
/// [`crate::optimize`]). Holds the study's owner lock while it lives.
pub struct Study {
    dir: PathBuf,
    name: String,
    space: SearchSpace,
    kind: SamplerKind,
    seed: u64,
    config: StudyConfig,
    sampler: Box<dyn Sampler>,
    journal: Journal,
    study_id: usize,
}

impl std::fmt::Debug for Study {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Study")
            .field("dir", &self.dir)
            .field("name", &self.name)
            .field("sampler", &self.kind)
            .field("seed", &self.seed)
            .field("trials", &self.trials().len())
            .finish()
    }
}

/// State the workers share under one mutex.
struct Shared<'a> {
    journal: &'a mut Journal,
    in_flight: usize,
    consecutive_failures: usize,
    error: Option<OptimizeError>,
}

impl Study {
    /// Opens or creates `dir/journal.jsonl` (Optuna `JournalFileBackend` format) holding
    /// the study `study_name`, replays it, marks trials left RUNNING by a crash as FAIL (in
    /// the journal) and takes the study's owner lock.
    pub fn open(
        dir: &Path,
        study_name: &str,
        space: &SearchSpace,
        sampler: SamplerKind,
        seed: u64,
    ) -> Result<Study, OptimizeError> {
        Self::open_with(
            dir,
            study_name,
            space,
            sampler,
            seed,
            StudyConfig::default(),
        )
    }

    /// [`Study::open`] with explicit settings.
    pub fn open_with(
        dir: &Path,
        study_name: &str,
        space: &SearchSpace,
        kind: SamplerKind,
        seed: u64,
        config: StudyConfig,
    ) -> Result<Study, OptimizeError> {
        space.validate()?;
        let mut journal = Journal::open(dir, config.journal.clone())?;
        let study_id = journal.transaction(|j| {
            if j.replay.study_id(study_name).is_none() {
                j.write_op(
                    op::CREATE_STUDY,
                    0,
                    json!({"study_name": study_name, "directions": [DIRECTION_MINIMIZE]}),
                )?;
            }
            let id = j
                .replay
                .study_id(study_name)
                .ok_or_else(|| OptimizeError::StudyDeleted {
                    study_name: study_name.to_string(),
                    path: j.path.clone(),
                })?;
            let study = &j.replay.studies[id];
            if study.directions != [DIRECTION_MINIMIZE] {
                return Err(OptimizeError::Incompatible {
                    reason: format!(
                        "study {study_name:?} has directions {:?}, we minimise one value",
                        study.directions
                    ),
                    path: j.path.clone(),
                });
            }
            let running: Vec<usize> = study
                .trials
                .iter()
                .filter(|t| t.state == TrialState::Running)
                .map(|t| t.trial_id)
                .collect();
            for trial_id in running {
                j.write_op(
                    op::SET_TRIAL_USER_ATTR,
                    0,
                    json!({"trial_id": trial_id, "user_attr": {FAIL_REASON_ATTR: INTERRUPTED_REASON}}),
                )?;
                j.write_op(
                    op::SET_TRIAL_STATE_VALUES,
                    0,
                    json!({"trial_id": trial_id, "state": TrialState::Fail.code(), "values": null,
                           "datetime_complete": utc_now_iso()}),
                )?;
            }
            Ok(id)
        })?;
        let sampler: Box<dyn Sampler> = match kind {
            SamplerKind::Tpe => Box::new(TpeSampler::new(config.tpe.clone(), seed)),
            SamplerKind::Random => Box::new(RandomSampler::new(seed)),
        };
        Ok(Study {
            dir: dir.to_path_buf(),
            name: study_name.to_string(),
            space: space.clone(),
            kind,
            seed,
            config,
            sampler,
            journal,
            study_id,
        })
    }

    /// Replaces the sampler by `wrap(current)`, e.g. to add problem-specific proposals around
    /// it. The journal's sampler name stays the wrapped one's.
    pub fn wrap_sampler(&mut self, wrap: impl FnOnce(Box<dyn Sampler>) -> Box<dyn Sampler>) {
        let placeholder: Box<dyn Sampler> = Box::new(RandomSampler::new(self.seed));
        let inner = std::mem::replace(&mut self.sampler, placeholder);
        self.sampler = wrap(inner);
    }

    /// All trials of this study in number order.
    pub fn trials(&self) -> &[FrozenTrial] {
        &self.journal.replay.studies[self.study_id].trials
    }

    /// Number of COMPLETE trials.
    pub fn completed(&self) -> usize {
        self.trials()
            .iter()
            .filter(|t| t.state == TrialState::Complete)
            .count()
    }

    /// The COMPLETE trial with the smallest value (the first such on ties).
    pub fn best(&self) -> Option<&FrozenTrial> {
        best_of(self.trials())
    }

    /// Sets a study-level user attribute (journaled).
    pub fn set_user_attr(&mut self, key: &str, value: Value) -> Result<(), OptimizeError> {
        let study_id = self.study_id;
        self.journal.transaction(|j| {
            j.write_op(
                op::SET_STUDY_USER_ATTR,
                0,
                json!({"study_id": study_id, "user_attr": {key: value}}),
            )
        })
    }

    /// Study-level user attributes.
    pub fn user_attrs(&self) -> &BTreeMap<String, Value> {
        &self.journal.replay.studies[self.study_id].user_attrs
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn journal_path(&self) -> &Path {
        &self.journal.path
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn space(&self) -> &SearchSpace {
        &self.space
    }

    pub fn sampler_kind(&self) -> SamplerKind {
        self.kind
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn config(&self) -> &StudyConfig {
        &self.config
    }

    /// Runs until `total_complete` COMPLETE trials exist (counting earlier runs), with
    /// `jobs` worker threads; running trials are constant liars for the TPE. An objective
    /// `Err(reason)`, panic or non-finite value makes a FAIL trial with the reason in the
    /// [`FAIL_REASON_ATTR`] user attribute. `on_trial` is called (on this thread) after each
    /// trial is journaled.
    pub fn optimize<F, C>(
        &mut self,
        total_complete: usize,
        jobs: usize,
        objective: F,
        mut on_trial: C,
    ) -> Result<(), OptimizeError>
    where
        F: Fn(&BTreeMap<String, f64>) -> Result<TrialOutcome, String> + Sync,
        C: FnMut(&FrozenTrial),
    {
        let Study {
            journal,
            sampler,
            space,
            study_id,
            config,
            ..
        } = self;
        let study_id = *study_id;
        let sampler: &dyn Sampler = sampler.as_ref();
        let space: &SearchSpace = space;
        let max_failures = config.max_consecutive_failures.max(1);
        let shared = Mutex::new(Shared {
            journal,
            in_flight: 0,
            consecutive_failures: 0,
            error: None,
        });
        let wake = Condvar::new();
        let (tx, rx) = mpsc::channel::<FrozenTrial>();
        let objective = &objective;
        let worker = |worker: usize, tx: mpsc::Sender<FrozenTrial>| {
            let lock = || shared.lock().unwrap_or_else(|p| p.into_inner());
            let fail = |mut g: MutexGuard<'_, Shared<'_>>, e: OptimizeError| {
                g.error.get_or_insert(e);
                wake.notify_all();
            };
            loop {
                let mut g = lock();
                loop {
                    if g.error.is_some() {
                        return;
                    }
                    let complete = count_complete(&g.journal.replay.studies[study_id].trials);
                    if complete >= total_complete {
                        return;
                    }
                    if complete + g.in_flight < total_complete {
                        break;
                    }
                    // Enough trials are running; one of them may yet fail.
                    g = wake.wait(g).unwrap_or_else(|p| p.into_inner());
                }
                let asked = g.journal.transaction(|j| {
                    let trials = &j.replay.studies[study_id].trials;
                    let number = trials.len();
                    let params = sampler.sample(space, trials, number);
                    let distribution = SearchSpace::distribution_json();
                    let distributions: serde_json::Map<String, Value> = params
                        .keys()
                        .map(|k| (k.clone(), json!(distribution)))
                        .collect();
                    j.write_op(
                        op::CREATE_TRIAL,
                        worker,
                        json!({
                            "study_id": study_id,
                            "datetime_start": utc_now_iso(),
                            "state": TrialState::Running.code(),
                            "value": null,
                            "values": null,
                            "distributions": distributions,
                            "params": params,
                            "user_attrs": {},
                            "system_attrs": {},
                            "intermediate_values": {},
                        }),
                    )?;
                    let trial_id = j.replay.trial_index.len() - 1;
                    Ok((trial_id, params))
                });
                let (trial_id, params) = match asked {
                    Ok(a) => a,
                    Err(e) => return fail(g, e),
                };
                g.in_flight += 1;
                drop(g);

                let (state, value, attrs) = evaluate(objective, &params);

                let mut g = lock();
                g.in_flight -= 1;
                let told = g.journal.transaction(|j| {
                    for (key, v) in &attrs {
                        j.write_op(
                            op::SET_TRIAL_USER_ATTR,
                            worker,
                            json!({"trial_id": trial_id, "user_attr": {key: v}}),
                        )?;
                    }
                    j.write_op(
                        op::SET_TRIAL_STATE_VALUES,
                        worker,
                        json!({"trial_id": trial_id, "state": state.code(),
                               "values": value.map(|v| vec![v]),
                               "datetime_complete": utc_now_iso()}),
                    )?;
                    Ok(j.replay.trial_mut(trial_id).cloned())
                });
                match told {
                    Ok(Some(frozen)) => {
                        if state == TrialState::Complete {
                            g.consecutive_failures = 0;
                        } else {
                            g.consecutive_failures += 1;
                        }
                        if g.consecutive_failures >= max_failures {
                            let last_reason = attrs
                                .get(FAIL_REASON_ATTR)
                                .and_then(Value::as_str)
                                .unwrap_or("")
                                .to_string();
                            let path = g.journal.path.clone();
                            g.error = Some(OptimizeError::TooManyFailures {
                                count: g.consecutive_failures,
                                last_reason,
                                path,
                            });
                        }
                        wake.notify_all();
                        drop(g);
                        // The receiver outlives every worker.
                        let _ = tx.send(frozen);
                    }
                    Ok(None) => wake.notify_all(),
                    Err(e) => return fail(g, e),
                }
            }
        };
        std::thread::scope(|s| {
            for w in 0..jobs.max(1) {
                let tx = tx.clone();
                let worker = &worker;
                s.spawn(move || worker(w, tx));
            }
            drop(tx);
            for trial in rx {
                on_trial(&trial);
            }
        });
        let shared = shared.into_inner().unwrap_or_else(|p| p.into_inner());
        match shared.error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

fn count_complete(trials: &[FrozenTrial]) -> usize {
    trials
        .iter()
        .filter(|t| t.state == TrialState::Complete)
        .count()
}

/// The COMPLETE trial with the smallest value (the first on ties).
pub fn best_of(trials: &[FrozenTrial]) -> Option<&FrozenTrial> {
    trials
        .iter()
        .filter(|t| t.state == TrialState::Complete && t.value.is_some())
        .fold(None, |best: Option<&FrozenTrial>, t| match best {
            Some(b) if b.value <= t.value => Some(b),
            _ => Some(t),
        })
}

/// Runs the objective, turning errors, panics and non-finite values into FAIL.
fn evaluate<F>(
    objective: &F,
    params: &BTreeMap<String, f64>,
) -> (TrialState, Option<f64>, BTreeMap<String, Value>)
where
    F: Fn(&BTreeMap<String, f64>) -> Result<TrialOutcome, String>,
{
    let failed = |reason: String, mut attrs: BTreeMap<String, Value>| {
        attrs.insert(FAIL_REASON_ATTR.to_string(), Value::String(reason));
        (TrialState::Fail, None, attrs)
    };
    match catch_unwind(AssertUnwindSafe(|| objective(params))) {
        Ok(Ok(out)) if out.value.is_finite() => {
            (TrialState::Complete, Some(out.value), out.user_attrs)
        }
        Ok(Ok(out)) => failed(
            format!("the objective returned {}", out.value),
            out.user_attrs,
        ),
        Ok(Err(reason)) => failed(reason, BTreeMap::new()),
        Err(panic) => {
            let msg = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown payload".into());
            failed(format!("the objective panicked: {msg}"), BTreeMap::new())
        }
    }
}
