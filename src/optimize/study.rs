//! The study: owns the optimisation loop, the sampler and the journal.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::journal::{op, utc_now_iso, Journal, JournalConfig, Liveness, DIRECTION_MINIMIZE};
use super::{
    FrozenTrial, OptimizeError, RandomSampler, Sampler, SamplerKind, SearchSpace, TpeConfig,
    TpeSampler, TrialOutcome, TrialState,
};

/// User attribute carrying why a trial failed (the objective's error, a panic, a crash).
pub const FAIL_REASON_ATTR: &str = "fail_reason";
/// The reason written for a RUNNING trial whose partpose worker died (its worker lock was
/// free).
pub const INTERRUPTED_REASON: &str = "left RUNNING by a partpose worker that died";
/// The reason written for a RUNNING trial of a worker without a partpose worker lock (a
/// Python Optuna worker, an older partpose) that started more than
/// [`StudyConfig::stale_trial_secs`] ago.
pub const STALE_REASON: &str =
    "left RUNNING past the stale-trial timeout by a worker without a partpose worker lock";

/// How often a worker waiting for other workers' trials re-reads the journal.
const WAIT_POLL: Duration = Duration::from_millis(100);

/// Study settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StudyConfig {
    pub tpe: TpeConfig,
    pub journal: JournalConfig,
    /// Stop with an error after this many trials in a row failed (a broken objective would
    /// otherwise loop for ever, since only COMPLETE trials count).
    pub max_consecutive_failures: usize,
    /// A RUNNING trial whose worker holds no partpose worker lock (a Python Optuna worker, a
    /// partpose run from before worker locks) is failed once it started this long ago; until
    /// then it is left alone. A partpose worker's trial is failed as soon as its lock is free.
    pub stale_trial_secs: f64,
}

impl Default for StudyConfig {
    fn default() -> Self {
        Self {
            tpe: TpeConfig::default(),
            journal: JournalConfig::default(),
            max_consecutive_failures: 20,
            stale_trial_secs: 86_400.0,
        }
    }
}

/// What `on_trial` hears after each trial this process ran is journaled.
#[derive(Debug, Clone)]
pub struct Finished {
    pub trial: FrozenTrial,
    /// COMPLETE trials in the study at that moment, every worker's.
    pub complete: usize,
    /// The study's best trial at that moment, every worker's.
    pub best: Option<FrozenTrial>,
}

/// A minimisation study stored in `DIR/journal.jsonl` (see the module docs of
/// [`crate::optimize`]). Holds a worker lock (`workers/<uuid>.lock`) while it lives, which
/// tells other processes on the study that its RUNNING trials are alive.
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
    consecutive_failures: usize,
    error: Option<OptimizeError>,
}

/// A worker thread's next move, decided under the append lock.
enum Step {
    Done,
    Wait,
    Run(usize, BTreeMap<String, f64>),
}

impl Study {
    /// Opens or creates `dir/journal.jsonl` (Optuna `JournalFileBackend` format) holding
    /// the study `study_name`, takes a worker lock, replays the journal and fails (in the
    /// journal) the RUNNING trials of dead workers (see [`reap`]). Any number of processes may
    /// have one study open at once.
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
            reap(j, id, config.stale_trial_secs)?;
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

    /// Sets a study-level user attribute unless another worker already has; returns the
    /// value the study holds afterwards (ours or theirs). Read and write share one hold of the
    /// append lock, so of several workers starting at once exactly one records its value.
    pub fn set_user_attr_if_absent(
        &mut self,
        key: &str,
        value: Value,
    ) -> Result<Value, OptimizeError> {
        let study_id = self.study_id;
        self.journal.transaction(|j| {
            if let Some(v) = j.replay.studies[study_id].user_attrs.get(key) {
                return Ok(v.clone());
            }
            j.write_op(
                op::SET_STUDY_USER_ATTR,
                0,
                json!({"study_id": study_id, "user_attr": {key: value.clone()}}),
            )?;
            Ok(value)
        })
    }

    /// Applies what other workers appended since this process last read the journal.
    pub fn refresh(&mut self) -> Result<(), OptimizeError> {
        self.journal.transaction(|_| Ok(()))
    }

    /// The uuid that starts every worker id this process writes (`<uuid>-<thread>`), and
    /// names its lock `workers/<uuid>.lock`.
    pub fn worker_prefix(&self) -> &str {
        self.journal.worker_prefix()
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

    /// Runs until the study holds `total_complete` COMPLETE trials, counting earlier runs'
    /// and every other worker's, with `jobs` worker threads in this process. Other processes
    /// (partpose or Optuna) may work on the study at the same time: before each trial the
    /// journal's new lines are applied, dead workers' trials failed ([`reap`]), and a trial is
    /// started only while COMPLETE plus the partpose workers' RUNNING trials fall short of
    /// `total_complete` — so partpose workers together never overshoot, and a worker whose
    /// remaining trials are all running elsewhere waits for them (one may fail). RUNNING
    /// trials, every worker's, are constant liars for the TPE. An objective `Err(reason)`,
    /// panic or non-finite value makes a FAIL trial with the reason in the
    /// [`FAIL_REASON_ATTR`] user attribute. `on_trial` is called (on this thread) after each
    /// of this process's trials is journaled.
    pub fn optimize<F, C>(
        &mut self,
        total_complete: usize,
        jobs: usize,
        objective: F,
        mut on_trial: C,
    ) -> Result<(), OptimizeError>
    where
        F: Fn(&BTreeMap<String, f64>) -> Result<TrialOutcome, String> + Sync,
        C: FnMut(&Finished),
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
        let stale_secs = config.stale_trial_secs;
        let shared = Mutex::new(Shared {
            journal,
            consecutive_failures: 0,
            error: None,
        });
        let wake = Condvar::new();
        let (tx, rx) = mpsc::channel::<Finished>();
        let objective = &objective;
        let worker = |worker: usize, tx: mpsc::Sender<Finished>| {
            let lock = || shared.lock().unwrap_or_else(|p| p.into_inner());
            let fail = |mut g: MutexGuard<'_, Shared<'_>>, e: OptimizeError| {
                g.error.get_or_insert(e);
                wake.notify_all();
            };
            loop {
                let mut g = lock();
                if g.error.is_some() {
                    return;
                }
                let step = g.journal.transaction(|j| {
                    let live = reap(j, study_id, stale_secs)?;
                    let trials = &j.replay.studies[study_id].trials;
                    let complete = count_complete(trials);
                    if complete >= total_complete {
                        return Ok(Step::Done);
                    }
                    if complete + live >= total_complete {
                        return Ok(Step::Wait);
                    }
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
                    Ok(Step::Run(trial_id, params))
                });
                let (trial_id, params) = match step {
                    Ok(Step::Run(trial_id, params)) => (trial_id, params),
                    Ok(Step::Done) => {
                        wake.notify_all();
                        return;
                    }
                    Ok(Step::Wait) => {
                        // Woken by a trial of ours ending, or after WAIT_POLL to look at the
                        // journal again for other workers' trials.
                        drop(wake.wait_timeout(g, WAIT_POLL));
                        continue;
                    }
                    Err(e) => return fail(g, e),
                };
                drop(g);

                let (state, value, attrs) = evaluate(objective, &params);

                let mut g = lock();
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
                    let trial = j.replay.trial_mut(trial_id).cloned();
                    let trials = &j.replay.studies[study_id].trials;
                    Ok(trial.map(|trial| Finished {
                        trial,
                        complete: count_complete(trials),
                        best: best_of(trials).cloned(),
                    }))
                });
                match told {
                    Ok(Some(finished)) => {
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
                        let _ = tx.send(finished);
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
            for finished in rx {
                on_trial(&finished);
            }
        });
        let shared = shared.into_inner().unwrap_or_else(|p| p.into_inner());
        match shared.error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// Fails the study's RUNNING trials whose worker is gone, inside a transaction (so on the
/// journal as just re-read), and returns how many RUNNING trials live partpose workers
/// (this process's included) hold. Gone means: a partpose worker whose lock is free
/// ([`INTERRUPTED_REASON`]), or a worker with no partpose lock whose trial started more than
/// `stale_secs` ago ([`STALE_REASON`]). Trials of workers without a lock count as neither
/// live nor gone until then, so a killed Python worker never holds the study back.
fn reap(j: &mut Journal, study_id: usize, stale_secs: f64) -> Result<usize, OptimizeError> {
    let running: Vec<(usize, String, Option<String>)> = j.replay.studies[study_id]
        .trials
        .iter()
        .filter(|t| t.state == TrialState::Running)
        .map(|t| {
            let worker = j.replay.trial_workers.get(t.trial_id).cloned();
            (
                t.trial_id,
                worker.unwrap_or_default(),
                t.datetime_start.clone(),
            )
        })
        .collect();
    if running.is_empty() {
        return Ok(0);
    }
    let now = time::OffsetDateTime::now_utc();
    let mut seen: BTreeMap<String, Liveness> = BTreeMap::new();
    let (mut live, mut gone) = (0, Vec::new());
    for (trial_id, worker, start) in running {
        if !seen.contains_key(&worker) {
            let l = j.liveness(&worker)?;
            seen.insert(worker.clone(), l);
        }
        match &seen[&worker] {
            Liveness::Own | Liveness::Alive => live += 1,
            Liveness::Dead(_) => gone.push((trial_id, INTERRUPTED_REASON)),
            Liveness::Unknown => {
                let age = start
                    .as_deref()
                    .and_then(parse_iso)
                    .map(|t| (now - t).as_seconds_f64());
                if age.is_some_and(|a| a > stale_secs) {
                    gone.push((trial_id, STALE_REASON));
                }
            }
        }
    }
    for (trial_id, reason) in gone {
        j.write_op(
            op::SET_TRIAL_USER_ATTR,
            0,
            json!({"trial_id": trial_id, "user_attr": {FAIL_REASON_ATTR: reason}}),
        )?;
        j.write_op(
            op::SET_TRIAL_STATE_VALUES,
            0,
            json!({"trial_id": trial_id, "state": TrialState::Fail.code(), "values": null,
                   "datetime_complete": utc_now_iso()}),
        )?;
    }
    for l in seen.into_values() {
        if let Liveness::Dead(d) = l {
            d.forget();
        }
    }
    Ok(live)
}

/// A journal timestamp: `YYYY-MM-DDTHH:MM:SS[.ffffff][±HH:MM]`. Optuna 5 and partpose write
/// UTC with its offset; a time without an offset (older Optuna wrote local time) is read as
/// UTC, a few hours off at most against a stale-trial timeout of a day.
fn parse_iso(s: &str) -> Option<time::OffsetDateTime> {
    let num = |r: std::ops::Range<usize>| s.get(r)?.parse::<i32>().ok();
    let b = s.as_bytes();
    if b.len() < 19 || b[4] != b'-' || b[7] != b'-' || b[10] != b'T' {
        return None;
    }
    let date = time::Date::from_calendar_date(
        num(0..4)?,
        time::Month::try_from(num(5..7)? as u8).ok()?,
        num(8..10)? as u8,
    )
    .ok()?;
    let clock =
        time::Time::from_hms(num(11..13)? as u8, num(14..16)? as u8, num(17..19)? as u8).ok()?;
    let rest = &s[19..];
    let offset = match rest.find(['+', '-']) {
        Some(i) => {
            let o = &rest[i..];
            let sign = if o.starts_with('-') { -1 } else { 1 };
            let h: i32 = o.get(1..3)?.parse().ok()?;
            let m: i32 = o.get(4..6)?.parse().ok()?;
            sign * (h * 3600 + m * 60)
        }
        None => 0,
    };
    Some(
        time::PrimitiveDateTime::new(date, clock).assume_utc()
            - time::Duration::seconds(offset as i64),
    )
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn journal_timestamps_parse_with_and_without_an_offset() {
        let utc = parse_iso("2026-12-17T02:20:42.123456+00:00").unwrap();
        assert_eq!(utc.unix_timestamp(), 1_797_474_042);
        // A time without an offset is read as UTC; an offset is honoured.
        assert_eq!(
            parse_iso("2026-12-17T02:20:42.5").unwrap(),
            utc.replace_nanosecond(0).unwrap()
        );
        let east = parse_iso("2026-12-17T04:20:42+02:00").unwrap();
        assert_eq!(east.unix_timestamp(), utc.unix_timestamp());
        assert!(parse_iso("17/12/2026").is_none());
        assert!(parse_iso("2026-13-17T02:20:42").is_none());
    }
}
