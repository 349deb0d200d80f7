//! The study's storage: Optuna's `JournalFileBackend` format, an append-only file with one
//! JSON operation per line, replayed on open.
//!
//! Two kinds of lock file:
//! - the **append lock**, Optuna's `JournalFileSymlinkLock` (`journal.jsonl.lock`, a symlink
//!   to the journal created atomically, removed by rename + unlink), held only while a batch
//!   of lines is read and written, so that any number of partpose and Optuna processes append
//!   to one file without interleaving lines; every batch first applies what the others
//!   appended;
//! - one **worker lock** per open [`Journal`]: an exclusive `flock` on
//!   `workers/<uuid>.lock`, the uuid being the prefix of this process's worker ids. The kernel
//!   drops it when the process dies, so another worker can tell a dead worker's RUNNING
//!   trials (lock free) from a live one's (lock held); see [`Journal::liveness`].
//!
//! Every operation is written with one `write` of the whole line, then flushed and fsynced
//! before the next, so a crash loses at most the line being written; such a torn last line
//! is dropped on the next open (with a warning), every other undecodable line is an error
//! naming its line number.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};

use super::{FrozenTrial, OptimizeError, TrialState};

/// The journal's file name inside a study directory.
pub const JOURNAL_FILE: &str = "journal.jsonl";
/// Optuna's lock file suffix (`LOCK_FILE_SUFFIX`).
const APPEND_LOCK_SUFFIX: &str = ".lock";
/// Optuna's suffix for the rename that releases a lock (`RENAME_FILE_SUFFIX`).
const RENAME_SUFFIX: &str = ".rename";
/// The folder, inside a study directory, of the partpose workers' liveness locks.
pub const WORKERS_DIR: &str = "workers";

/// Optuna's `JournalOperation` codes.
pub(crate) mod op {
    pub const CREATE_STUDY: u64 = 0;
    pub const DELETE_STUDY: u64 = 1;
    pub const SET_STUDY_USER_ATTR: u64 = 2;
    pub const SET_STUDY_SYSTEM_ATTR: u64 = 3;
    pub const CREATE_TRIAL: u64 = 4;
    pub const SET_TRIAL_PARAM: u64 = 5;
    pub const SET_TRIAL_STATE_VALUES: u64 = 6;
    pub const SET_TRIAL_INTERMEDIATE_VALUE: u64 = 7;
    pub const SET_TRIAL_USER_ATTR: u64 = 8;
    pub const SET_TRIAL_SYSTEM_ATTR: u64 = 9;
    pub const DISCARD_TRIALS: u64 = 10;
}

/// Optuna's `StudyDirection.MINIMIZE`.
pub(crate) const DIRECTION_MINIMIZE: u64 = 1;

/// Journal locking settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct JournalConfig {
    /// An append lock older than this is left over by a dead writer and is broken. Appends
    /// hold it for milliseconds; Optuna's own grace period is 30 s, measured from when it
    /// first sees the lock, which a SIGKILLed run must not have to wait out on every resume.
    pub stale_lock_secs: f64,
    /// Give up acquiring the append lock after this long (a live writer that never releases).
    pub lock_timeout_secs: f64,
}

impl Default for JournalConfig {
    fn default() -> Self {
        Self {
            stale_lock_secs: 5.0,
            lock_timeout_secs: 60.0,
        }
    }
}

/// One study as replayed.
#[derive(Debug, Clone, Default)]
pub(crate) struct StudyRecord {
    pub name: String,
    pub directions: Vec<u64>,
    pub user_attrs: BTreeMap<String, Value>,
    pub trials: Vec<FrozenTrial>,
    pub deleted: bool,
}

/// Everything in the journal, replayed as Optuna's `JournalStorageReplayResult` does.
#[derive(Debug, Clone, Default)]
pub(crate) struct Replay {
    /// Indexed by study id (ids are never reused, deleted studies stay as tombstones).
    pub studies: Vec<StudyRecord>,
    /// Trial id → (study id, index in that study's trials).
    pub trial_index: Vec<(usize, usize)>,
    /// Trial id → the `worker_id` that created it or last moved it to RUNNING ("" when the
    /// line had none).
    pub trial_workers: Vec<String>,
}

impl Replay {
    pub fn study_id(&self, name: &str) -> Option<usize> {
        self.studies
            .iter()
            .position(|s| !s.deleted && s.name == name)
    }

    fn live_study(&self, id: usize) -> Option<&StudyRecord> {
        self.studies.get(id).filter(|s| !s.deleted)
    }

    /// The trial if it exists and is not finished (Optuna ignores updates to others).
    fn updatable(&mut self, trial_id: usize) -> Option<&mut FrozenTrial> {
        let &(s, i) = self.trial_index.get(trial_id)?;
        let t = &mut self.studies[s].trials[i];
        (!t.state.is_finished()).then_some(t)
    }

    pub fn trial_mut(&mut self, trial_id: usize) -> Option<&mut FrozenTrial> {
        let &(s, i) = self.trial_index.get(trial_id)?;
        Some(&mut self.studies[s].trials[i])
    }

    /// Applies one operation; `Err(reason)` when a field it needs is missing or malformed.
    fn apply(&mut self, log: &Map<String, Value>) -> Result<(), String> {
        let code = field_u64(log, "op_code")?;
        match code {
            op::CREATE_STUDY => {
                let name = field_str(log, "study_name")?;
                let directions = log
                    .get("directions")
                    .and_then(Value::as_array)
                    .ok_or("missing \"directions\"")?
                    .iter()
                    .map(|d| d.as_u64().ok_or("a direction is not an integer"))
                    .collect::<Result<Vec<_>, _>>()?;
                if self.study_id(name).is_none() {
                    self.studies.push(StudyRecord {
                        name: name.to_string(),
                        directions,
                        ..StudyRecord::default()
                    });
                }
            }
            op::DELETE_STUDY => {
                let id = field_usize(log, "study_id")?;
                if let Some(s) = self.studies.get_mut(id) {
                    s.deleted = true;
                }
            }
            op::SET_STUDY_USER_ATTR => {
                let id = field_usize(log, "study_id")?;
                let attrs = field_obj(log, "user_attr")?;
                if let Some(s) = self.studies.get_mut(id).filter(|s| !s.deleted) {
                    s.user_attrs.extend(user_attrs(attrs));
                }
            }
            op::SET_STUDY_SYSTEM_ATTR => {
                field_usize(log, "study_id")?;
                field_obj(log, "system_attr")?;
            }
            op::CREATE_TRIAL => self.apply_create_trial(log)?,
            op::SET_TRIAL_PARAM => {
                let id = field_usize(log, "trial_id")?;
                let name = field_str(log, "param_name")?;
                let value = field_f64(log, "param_value_internal")?;
                field_str(log, "distribution")?;
                if let Some(t) = self.updatable(id) {
                    t.params.insert(name.to_string(), value);
                }
            }
            op::SET_TRIAL_STATE_VALUES => {
                let id = field_usize(log, "trial_id")?;
                let state = trial_state(log.get("state"))?;
                let values = match log.get("values") {
                    None | Some(Value::Null) => None,
                    Some(Value::Array(v)) => Some(
                        v.iter()
                            .map(value_f64)
                            .collect::<Option<Vec<f64>>>()
                            .ok_or("a value is not a number")?,
                    ),
                    Some(_) => return Err("\"values\" is not a list".into()),
                };
                let start = opt_str(log, "datetime_start");
                let complete = opt_str(log, "datetime_complete");
                let mut started = false;
                if let Some(t) = self.updatable(id) {
                    // A RUNNING → RUNNING update is another worker losing a pop race.
                    if !(state == TrialState::Running && t.state == TrialState::Running) {
                        if state == TrialState::Running {
                            t.datetime_start = start;
                            started = true;
                        }
                        if state.is_finished() {
                            t.datetime_complete = complete;
                        }
                        t.state = state;
                        if let Some(v) = values {
                            t.value = v.first().copied();
                        }
                    }
                }
                // The worker that moved it to RUNNING (a WAITING trial popped) now owns it.
                if started {
                    if let Some(w) = self.trial_workers.get_mut(id) {
                        *w = opt_str(log, "worker_id").unwrap_or_default();
                    }
                }
            }
            op::SET_TRIAL_INTERMEDIATE_VALUE => {
                field_usize(log, "trial_id")?;
            }
            op::SET_TRIAL_USER_ATTR => {
                let id = field_usize(log, "trial_id")?;
                let attrs = user_attrs(field_obj(log, "user_attr")?);
                if let Some(t) = self.updatable(id) {
                    t.user_attrs.extend(attrs);
                }
            }
            op::SET_TRIAL_SYSTEM_ATTR => {
                field_usize(log, "trial_id")?;
                field_obj(log, "system_attr")?;
            }
            op::DISCARD_TRIALS => {}
            other => return Err(format!("unknown op_code {other}")),
        }
        Ok(())
    }

    fn apply_create_trial(&mut self, log: &Map<String, Value>) -> Result<(), String> {
        let study_id = field_usize(log, "study_id")?;
        if self.live_study(study_id).is_none() {
            return Ok(());
        }
        let state = match log.get("state") {
            None => TrialState::Running,
            s => trial_state(s)?,
        };
        let mut params = BTreeMap::new();
        if let Some(p) = log.get("params") {
            let p = p.as_object().ok_or("\"params\" is not an object")?;
            for (k, v) in p {
                let x = value_f64(v).ok_or_else(|| format!("param {k:?} is not a number"))?;
                params.insert(k.clone(), x);
            }
        }
        let value = match log.get("value").and_then(value_f64) {
            Some(v) => Some(v),
            None => log
                .get("values")
                .and_then(Value::as_array)
                .and_then(|v| v.first())
                .and_then(value_f64),
        };
        let user_attrs = match log.get("user_attrs") {
            Some(Value::Object(m)) => user_attrs(m),
            _ => BTreeMap::new(),
        };
        let trial_id = self.trial_index.len();
        let study = &mut self.studies[study_id];
        let index = study.trials.len();
        study.trials.push(FrozenTrial {
            number: index,
            params,
            state,
            value,
            user_attrs,
            trial_id,
            datetime_start: opt_str(log, "datetime_start"),
            datetime_complete: opt_str(log, "datetime_complete"),
        });
        self.trial_index.push((study_id, index));
        self.trial_workers
            .push(opt_str(log, "worker_id").unwrap_or_default());
        Ok(())
    }
}

fn field_u64(log: &Map<String, Value>, key: &str) -> Result<u64, String> {
    log.get(key)
        .and_then(Value::as_u64)
        .ok_or_else(|| format!("missing or non-integer {key:?}"))
}

fn field_usize(log: &Map<String, Value>, key: &str) -> Result<usize, String> {
    field_u64(log, key).map(|v| v as usize)
}

fn field_str<'a>(log: &'a Map<String, Value>, key: &str) -> Result<&'a str, String> {
    log.get(key)
        .and_then(Value::as_str)
        .ok_or_else(|| format!("missing or non-string {key:?}"))
}

fn field_obj<'a>(log: &'a Map<String, Value>, key: &str) -> Result<&'a Map<String, Value>, String> {
    log.get(key)
        .and_then(Value::as_object)
        .ok_or_else(|| format!("missing or non-object {key:?}"))
}

fn field_f64(log: &Map<String, Value>, key: &str) -> Result<f64, String> {
    log.get(key)
        .and_then(value_f64)
        .ok_or_else(|| format!("missing or non-numeric {key:?}"))
}

fn opt_str(log: &Map<String, Value>, key: &str) -> Option<String> {
    log.get(key).and_then(Value::as_str).map(str::to_string)
}

/// A number, or one of the non-finite tokens Python's `json.dumps` writes (see
/// [`parse_line`]).
fn value_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => match s.as_str() {
            NAN_TOKEN => Some(f64::NAN),
            INF_TOKEN => Some(f64::INFINITY),
            NEG_INF_TOKEN => Some(f64::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

/// User attributes as values: Python's non-finite floats become the strings `"NaN"`,
/// `"Infinity"`, `"-Infinity"` (JSON values cannot hold them).
fn user_attrs(m: &Map<String, Value>) -> BTreeMap<String, Value> {
    fn unmark(v: &mut Value) {
        match v {
            Value::String(s) if s.starts_with('\u{0}') => {
                s.remove(0);
            }
            Value::Array(a) => a.iter_mut().for_each(unmark),
            Value::Object(o) => o.values_mut().for_each(unmark),
            _ => {}
        }
    }
    m.iter()
        .map(|(k, v)| {
            let mut v = v.clone();
            unmark(&mut v);
            (k.clone(), v)
        })
        .collect()
}

fn trial_state(v: Option<&Value>) -> Result<TrialState, String> {
    v.and_then(Value::as_u64)
        .and_then(TrialState::from_code)
        .ok_or_else(|| "missing or unknown trial \"state\"".to_string())
}

const NAN_TOKEN: &str = "\u{0}NaN";
const INF_TOKEN: &str = "\u{0}Infinity";
const NEG_INF_TOKEN: &str = "\u{0}-Infinity";

/// Parses one journal line. Python writes NaN and ±inf as the bare tokens `NaN`,
/// `Infinity`, `-Infinity`, which strict JSON rejects; outside strings they become marker
/// strings that [`value_f64`] reads back.
fn parse_line(line: &str) -> Result<Map<String, Value>, String> {
    let parsed = match serde_json::from_str::<Value>(line) {
        Ok(v) => v,
        Err(first) => match replace_non_finite(line) {
            Some(fixed) => serde_json::from_str(&fixed).map_err(|_| first.to_string())?,
            None => return Err(first.to_string()),
        },
    };
    match parsed {
        Value::Object(m) => Ok(m),
        _ => Err("not a JSON object".into()),
    }
}

/// `line` with Python's non-finite tokens outside strings quoted; `None` if it has none.
fn replace_non_finite(line: &str) -> Option<String> {
    let mut out = String::with_capacity(line.len() + 16);
    let (mut in_string, mut escaped, mut changed) = (false, false, false);
    let mut rest = line;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        let token = [
            ("-Infinity", NEG_INF_TOKEN),
            ("Infinity", INF_TOKEN),
            ("NaN", NAN_TOKEN),
        ]
        .into_iter()
        .find(|(t, _)| rest.starts_with(t));
        if let Some((t, marker)) = token {
            out.push_str(&serde_json::to_string(marker).ok()?);
            rest = &rest[t.len()..];
            changed = true;
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    changed.then_some(out)
}

/// The current UTC time as Python's `datetime.isoformat(timespec="microseconds")` writes it
/// (`2026-12-17T02:20:42.123456+00:00`).
pub(crate) fn utc_now_iso() -> String {
    let now = time::OffsetDateTime::now_utc();
    let format = time::macros::format_description!(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:6]+00:00"
    );
    now.format(&format)
        .unwrap_or_else(|_| now.unix_timestamp().to_string())
}

/// What a RUNNING trial's worker is, as far as the worker locks tell.
#[derive(Debug)]
pub(crate) enum Liveness {
    /// This journal's own worker (this process).
    Own,
    /// A partpose worker whose lock is held: it is running.
    Alive,
    /// A partpose worker whose lock is free: it died. Holds the lock until [`DeadWorker::forget`].
    Dead(DeadWorker),
    /// A worker without a partpose worker lock: a Python Optuna worker, a partpose run from
    /// before worker locks, or a worker id that is not `<uuid>-<n>`.
    Unknown,
}

/// A dead worker's lock file, locked by us.
#[derive(Debug)]
pub(crate) struct DeadWorker {
    path: PathBuf,
    _lock: File,
}

impl DeadWorker {
    /// Deletes the lock file once the worker's trials are failed (another reaper may already
    /// have deleted it).
    pub fn forget(self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// An open journal: the replayed state, the file, and this worker's lock.
#[derive(Debug)]
pub(crate) struct Journal {
    pub path: PathBuf,
    lock_path: PathBuf,
    file: File,
    /// Bytes and lines of the file already applied to `replay`.
    offset: u64,
    lines: usize,
    worker_prefix: String,
    workers_dir: PathBuf,
    config: JournalConfig,
    pub replay: Replay,
    /// `workers/<worker_prefix>.lock`, held (flock) for as long as this value lives.
    worker_lock: File,
}

impl Drop for Journal {
    /// Removes this worker's lock file unless one of its trials is still RUNNING (a journal
    /// error cut the run short): then the file stays, and the next worker to look finds it
    /// free once we exit and fails those trials at once.
    fn drop(&mut self) {
        let prefix = format!("{}-", self.worker_prefix);
        let running = self.replay.studies.iter().any(|s| {
            s.trials.iter().any(|t| {
                t.state == TrialState::Running
                    && self
                        .replay
                        .trial_workers
                        .get(t.trial_id)
                        .is_some_and(|w| w.starts_with(&prefix))
            })
        });
        if !running {
            let _ = std::fs::remove_file(self.worker_lock_path());
        }
        let _ = self.worker_lock.unlock();
    }
}

impl Journal {
    /// Takes a new worker lock, opens or creates `dir/journal.jsonl` and replays it.
    pub fn open(dir: &Path, config: JournalConfig) -> Result<Journal, OptimizeError> {
        let workers_dir = dir.join(WORKERS_DIR);
        std::fs::create_dir_all(&workers_dir).map_err(|source| OptimizeError::Io {
            action: "creating",
            source,
            path: workers_dir.clone(),
        })?;
        let worker_prefix = random_uuid();
        let worker_lock = take_worker_lock(&workers_dir.join(format!("{worker_prefix}.lock")))?;
        let path = dir.join(JOURNAL_FILE);
        let file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(&path)
            .map_err(|source| OptimizeError::Io {
                action: "opening",
                source,
                path: path.clone(),
            })?;
        let mut lock_name = path.file_name().unwrap_or_default().to_os_string();
        lock_name.push(APPEND_LOCK_SUFFIX);
        let mut journal = Journal {
            lock_path: path.with_file_name(lock_name),
            path,
            file,
            offset: 0,
            lines: 0,
            worker_prefix,
            workers_dir,
            config,
            replay: Replay::default(),
            worker_lock,
        };
        journal.transaction(|_| Ok(()))?;
        Ok(journal)
    }

    /// Optuna's worker id: a per-process uuid plus the worker (thread) index.
    pub fn worker_id(&self, worker: usize) -> String {
        format!("{}-{worker}", self.worker_prefix)
    }

    /// The uuid every worker id of this journal starts with.
    pub fn worker_prefix(&self) -> &str {
        &self.worker_prefix
    }

    fn worker_lock_path(&self) -> PathBuf {
        self.workers_dir
            .join(format!("{}.lock", self.worker_prefix))
    }

    /// Whether the worker `worker_id` (`<uuid>-<n>`, Optuna's form) is alive: a partpose
    /// worker holds `workers/<uuid>.lock` while it runs. A lock we can take belongs to a dead
    /// worker; a missing file means the worker is not one we can check.
    pub fn liveness(&self, worker_id: &str) -> Result<Liveness, OptimizeError> {
        let Some(prefix) = worker_id
            .rsplit_once('-')
            .map(|(p, _)| p)
            .filter(|p| uuid::Uuid::parse_str(p).is_ok())
        else {
            return Ok(Liveness::Unknown);
        };
        if prefix == self.worker_prefix {
            return Ok(Liveness::Own);
        }
        let path = self.workers_dir.join(format!("{prefix}.lock"));
        let io = |action, source| OptimizeError::Io {
            action,
            source,
            path: path.clone(),
        };
        // Opened for writing too: on NFS a `flock` is an fcntl lock, which needs it.
        let file = match OpenOptions::new().read(true).write(true).open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Liveness::Unknown),
            Err(e) => return Err(io("opening the worker lock", e)),
        };
        match file.try_lock() {
            Ok(()) => Ok(Liveness::Dead(DeadWorker { path, _lock: file })),
            Err(std::fs::TryLockError::WouldBlock) => Ok(Liveness::Alive),
            Err(std::fs::TryLockError::Error(e)) => Err(io("testing the worker lock", e)),
        }
    }

    /// Runs `f` holding the append lock, after applying what other writers appended.
    pub fn transaction<T>(
        &mut self,
        f: impl FnOnce(&mut Journal) -> Result<T, OptimizeError>,
    ) -> Result<T, OptimizeError> {
        self.acquire()?;
        let result = self.sync().and_then(|()| f(self));
        let released = self.release();
        let value = result?;
        released?;
        Ok(value)
    }

    /// Appends one operation (one line, flushed and fsynced) and applies it. Call inside
    /// [`Journal::transaction`].
    pub fn write_op(
        &mut self,
        op_code: u64,
        worker: usize,
        fields: Value,
    ) -> Result<(), OptimizeError> {
        let mut log = Map::new();
        log.insert("op_code".into(), json!(op_code));
        log.insert("worker_id".into(), json!(self.worker_id(worker)));
        if let Value::Object(extra) = fields {
            log.extend(extra);
        }
        let mut line = serde_json::to_string(&log).map_err(|e| OptimizeError::Corrupt {
            line: self.lines + 1,
            reason: format!("cannot encode an operation: {e}"),
            path: self.path.clone(),
        })?;
        line.push('\n');
        let io = |source| OptimizeError::Io {
            action: "appending to",
            source,
            path: self.path.clone(),
        };
        self.file.write_all(line.as_bytes()).map_err(io)?;
        self.file.flush().map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.offset += line.len() as u64;
        self.lines += 1;
        self.replay
            .apply(&log)
            .map_err(|reason| OptimizeError::Corrupt {
                line: self.lines,
                reason,
                path: self.path.clone(),
            })
    }

    /// Applies the lines appended since the last sync. A last line without its newline is a
    /// write cut short by a crash (we hold the append lock, so nobody is mid-write): it is
    /// dropped from the file, with a warning, so that the next append starts a clean line.
    fn sync(&mut self) -> Result<(), OptimizeError> {
        let io = |action, source| OptimizeError::Io {
            action,
            source,
            path: self.path.clone(),
        };
        let len = self
            .file
            .metadata()
            .map_err(|e| io("reading the size of", e))?
            .len();
        if len < self.offset {
            return Err(OptimizeError::Corrupt {
                line: self.lines,
                reason: format!(
                    "the file shrank to {len} bytes from the {} already read",
                    self.offset
                ),
                path: self.path.clone(),
            });
        }
        if len == self.offset {
            return Ok(());
        }
        let mut buf = Vec::with_capacity((len - self.offset) as usize);
        self.file
            .seek(SeekFrom::Start(self.offset))
            .map_err(|e| io("reading", e))?;
        (&mut self.file)
            .take(len - self.offset)
            .read_to_end(&mut buf)
            .map_err(|e| io("reading", e))?;
        let complete = buf.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        for raw in buf[..complete].split_inclusive(|&b| b == b'\n') {
            let number = self.lines + 1;
            let corrupt = |reason: String| OptimizeError::Corrupt {
                line: number,
                reason,
                path: self.path.clone(),
            };
            let text = std::str::from_utf8(raw).map_err(|e| corrupt(e.to_string()))?;
            let log = parse_line(text.trim_end()).map_err(&corrupt)?;
            self.replay.apply(&log).map_err(corrupt)?;
            self.offset += raw.len() as u64;
            self.lines += 1;
        }
        if complete < buf.len() {
            eprintln!(
                "warning: {}: dropping a torn last line {} ({} bytes, a write cut short by a crash)",
                self.path.display(),
                self.lines + 1,
                buf.len() - complete
            );
            self.file
                .set_len(self.offset)
                .map_err(|e| io("truncating the torn last line of", e))?;
            self.file.sync_data().map_err(|e| io("syncing", e))?;
        }
        Ok(())
    }

    /// Optuna's `JournalFileSymlinkLock.acquire`, breaking a lock older than
    /// `stale_lock_secs` (see [`JournalConfig`]).
    fn acquire(&self) -> Result<(), OptimizeError> {
        let start = Instant::now();
        let mut sleep = Duration::from_millis(1);
        let target = self.path.file_name().unwrap_or_default();
        loop {
            match make_lock(target, &self.lock_path) {
                Ok(()) => return Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(source) => {
                    return Err(OptimizeError::Io {
                        action: "creating the lock",
                        source,
                        path: self.lock_path.clone(),
                    })
                }
            }
            let age = std::fs::symlink_metadata(&self.lock_path)
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| SystemTime::now().duration_since(t).ok());
            if age.is_some_and(|a| a.as_secs_f64() > self.config.stale_lock_secs) {
                eprintln!(
                    "warning: breaking the stale journal lock {} (older than {} s)",
                    self.lock_path.display(),
                    self.config.stale_lock_secs
                );
                // Losing this race to another breaker is fine: we just retry.
                let _ = self.release();
                continue;
            }
            if start.elapsed().as_secs_f64() > self.config.lock_timeout_secs {
                return Err(OptimizeError::Locked {
                    path: self.lock_path.clone(),
                });
            }
            std::thread::sleep(sleep);
            sleep = (sleep * 2).min(Duration::from_millis(100));
        }
    }

    /// Optuna's release: rename to a unique name, then unlink, so two releasers never both
    /// delete a lock someone else has just taken.
    fn release(&self) -> Result<(), OptimizeError> {
        let mut renamed = self.lock_path.as_os_str().to_os_string();
        renamed.push(random_uuid());
        renamed.push(RENAME_SUFFIX);
        let renamed = PathBuf::from(renamed);
        let io = |source| OptimizeError::Io {
            action: "releasing the lock",
            source,
            path: self.lock_path.clone(),
        };
        std::fs::rename(&self.lock_path, &renamed).map_err(io)?;
        std::fs::remove_file(&renamed).map_err(io)
    }
}

#[cfg(unix)]
fn make_lock(target: &std::ffi::OsStr, lock: &Path) -> std::io::Result<()> {
    std::os::unix::fs::symlink(target, lock)
}

/// Optuna's `JournalFileOpenLock` where symlinks are not available.
#[cfg(not(unix))]
fn make_lock(_target: &std::ffi::OsStr, lock: &Path) -> std::io::Result<()> {
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(lock)
        .map(drop)
}

/// Creates and locks this worker's lock file, writing the pid and host into it for people
/// looking at a busy study.
fn take_worker_lock(path: &Path) -> Result<File, OptimizeError> {
    let io = |action, source| OptimizeError::Io {
        action,
        source,
        path: path.to_path_buf(),
    };
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| io("opening", e))?;
    // A fresh uuid's file: nobody else locks it except a reaper testing it, which only looks
    // at workers with RUNNING trials, and we have none yet.
    f.lock().map_err(|e| io("locking", e))?;
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    writeln!(f, "pid {} host {}", std::process::id(), host.trim()).map_err(|e| io("writing", e))?;
    Ok(f)
}

/// A version-4 UUID string (Optuna prefixes worker ids with one).
fn random_uuid() -> String {
    uuid::Uuid::new_v4().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_non_finite_tokens_are_read_outside_strings_only() {
        let m = parse_line(r#"{"a":NaN,"b":[-Infinity,Infinity],"c":"NaN and Infinity"}"#).unwrap();
        assert!(value_f64(&m["a"]).unwrap().is_nan());
        let b = m["b"].as_array().unwrap();
        assert_eq!(value_f64(&b[0]), Some(f64::NEG_INFINITY));
        assert_eq!(value_f64(&b[1]), Some(f64::INFINITY));
        assert_eq!(m["c"], json!("NaN and Infinity"));
        assert!(parse_line("{\"a\":1").is_err());
    }

    #[test]
    fn timestamps_have_pythons_isoformat_shape() {
        let s = utc_now_iso();
        assert_eq!(s.len(), "2024-01-01T00:00:00.000000+00:00".len(), "{s}");
        assert!(s.ends_with("+00:00") && s.as_bytes()[10] == b'T', "{s}");
        assert!(s.starts_with("20"), "{s}");
    }

    #[test]
    fn uuids_are_version_4() {
        let u = random_uuid();
        assert_eq!(u.len(), 36);
        assert_eq!(&u[14..15], "4");
    }
}
