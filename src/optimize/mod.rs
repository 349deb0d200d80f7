//! Black-box optimisation of the ROI parameters: the search space, the samplers (TPE with
//! Optuna 5's semantics, and random search), the crash-safe study loop and its journal.
//!
//! Owns proposing parameters and recording trials; it knows nothing about poses or images —
//! the objective is a closure handed to [`Study::optimize`].
//!
//! - [`SearchSpace`]: named floats in [0, 1], stored as Optuna's
//!   `FloatDistribution(0.0, 1.0)`.
//! - [`Sampler`]: [`TpeSampler`] (Optuna 5 semantics and defaults, multivariate, constant
//!   liar) and [`RandomSampler`]; each trial draws from its own ChaCha8 stream keyed by
//!   (seed, trial number), so a resumed study proposes what an uninterrupted one would.
//! - [`Study`]: the loop (`jobs` worker threads; any number of processes, partpose or
//!   Optuna, on one journal), crash recovery (a dead worker's RUNNING trial → FAIL).
//! - journal: `STUDY/journal.jsonl` in Optuna's `JournalFileBackend` format (one operation
//!   per line, fsynced), so `optuna.load_study` and optuna-dashboard open our studies and we
//!   open theirs. A trial is written as one `CREATE_TRIAL` carrying its params (Optuna's
//!   template-trial form), then its user attributes, then its final state.
//!
//! ```no_run
//! use partpose::optimize::{SamplerKind, SearchSpace, Study, TrialOutcome};
//! let space = SearchSpace::new(["x", "y"]);
//! let mut study = Study::open("trials/demo".as_ref(), "demo", &space, SamplerKind::Tpe, 0)?;
//! study.optimize(50, 1, |p| {
//!     let v = (p["x"] - 0.3).powi(2) + (p["y"] - 0.7).powi(2);
//!     Ok(TrialOutcome { value: v, user_attrs: Default::default() })
//! }, |_t| {})?;
//! println!("{:?}", study.best().map(|t| &t.params));
//! # Ok::<(), partpose::optimize::OptimizeError>(())
//! ```

mod journal;
mod sampler;
mod space;
mod study;
mod tpe;

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use journal::{JournalConfig, JOURNAL_FILE, WORKERS_DIR};
pub use sampler::{trial_rng, FixedValues, PartialFixedSampler, RandomSampler, Sampler};
pub use space::SearchSpace;
pub use study::{
    best_of, Finished, Study, StudyConfig, FAIL_REASON_ATTR, INTERRUPTED_REASON, STALE_REASON,
};
pub use tpe::{TpeConfig, TpeSampler};

/// Which sampler proposes the parameters (`--sampler tpe|random`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    Tpe,
    Random,
}

impl SamplerKind {
    pub fn name(self) -> &'static str {
        match self {
            SamplerKind::Tpe => "tpe",
            SamplerKind::Random => "random",
        }
    }
}

impl std::fmt::Display for SamplerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A trial's state, with Optuna's integer codes (`TrialState` in optuna/trial/_state.py).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrialState {
    Running,
    Complete,
    Pruned,
    Fail,
    Waiting,
}

impl TrialState {
    /// Optuna's integer code as written in the journal.
    pub fn code(self) -> u64 {
        match self {
            TrialState::Running => 0,
            TrialState::Complete => 1,
            TrialState::Pruned => 2,
            TrialState::Fail => 3,
            TrialState::Waiting => 4,
        }
    }

    pub fn from_code(code: u64) -> Option<TrialState> {
        Some(match code {
            0 => TrialState::Running,
            1 => TrialState::Complete,
            2 => TrialState::Pruned,
            3 => TrialState::Fail,
            4 => TrialState::Waiting,
            _ => return None,
        })
    }

    pub fn is_finished(self) -> bool {
        matches!(
            self,
            TrialState::Complete | TrialState::Pruned | TrialState::Fail
        )
    }
}

/// One trial as recorded: what was tried, and how it went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrozenTrial {
    /// Position within the study (0, 1, …), as Optuna numbers trials.
    pub number: usize,
    /// Parameter values (internal representation; for our [0,1] floats the value itself).
    pub params: BTreeMap<String, f64>,
    pub state: TrialState,
    /// The objective value (COMPLETE trials; minimised).
    pub value: Option<f64>,
    pub user_attrs: BTreeMap<String, serde_json::Value>,
    /// Journal-wide trial id (Optuna's `trial_id`; differs from `number` when the journal
    /// holds several studies).
    pub trial_id: usize,
    /// ISO-8601 UTC start and completion times, as written in the journal.
    pub datetime_start: Option<String>,
    pub datetime_complete: Option<String>,
}

/// What an objective returns for a successful evaluation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrialOutcome {
    pub value: f64,
    pub user_attrs: BTreeMap<String, serde_json::Value>,
}

#[derive(Debug, thiserror::Error)]
pub enum OptimizeError {
    #[error("{action} {path}: {source}")]
    Io {
        action: &'static str,
        source: std::io::Error,
        path: PathBuf,
    },
    #[error("corrupt journal line {line}: {reason} ({path})")]
    Corrupt {
        line: usize,
        reason: String,
        path: PathBuf,
    },
    /// The append lock stayed taken past `JournalConfig::lock_timeout_secs` (a live writer
    /// that never releases it).
    #[error("the journal's append lock {path} is still held after the lock timeout (a writer that never releases it; delete the symlink if no process is writing)")]
    Locked { path: PathBuf },
    #[error("invalid search space: {reason}")]
    InvalidSpace { reason: String },
    #[error("{count} trials in a row failed, last: {last_reason} ({path})")]
    TooManyFailures {
        count: usize,
        last_reason: String,
        path: PathBuf,
    },
    #[error("incompatible study: {reason} ({path})")]
    Incompatible { reason: String, path: PathBuf },
    #[error("study {study_name:?} was deleted from the journal by another writer ({path})")]
    StudyDeleted { study_name: String, path: PathBuf },
}
