//! The one progress report of every long job: a bar with the count, items per second and the
//! ETA on a terminal (hidden when quiet or when stderr is no terminal), or with
//! `--log-format json` one JSON object per event on stderr for a cluster's log collector:
//! `{"job", "event": "start" | "item" | "end", "done", "total", "elapsed_s", "items_per_s",
//! "eta_s", …}` with the item's own fields (its ids, status, reason, time).

use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{json, Value};
use std::io::IsTerminal;
use std::time::Instant;

/// How a job reports progress.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// A progress bar on a terminal, nothing otherwise.
    #[default]
    Text,
    /// One JSON line per event on stderr (no bar).
    Json,
}

/// The bar alone, for jobs with no per-item events: hidden when quiet or when stderr is no
/// terminal. `template` is indicatif's (`{bar:40} {pos}/{len} …`).
pub fn progress_bar(len: u64, quiet: bool, template: &str) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len).with_style(
            ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    }
}

/// A job's progress: the bar, or JSON events.
pub struct Progress {
    job: &'static str,
    bar: ProgressBar,
    json: bool,
    started: Instant,
    /// Items already done when this run started (a resumed batch's), left out of the rate.
    first: Option<usize>,
}

impl Progress {
    /// `unit` names the items in the bar (`images·objects`).
    pub fn new(job: &'static str, unit: &str, quiet: bool, format: LogFormat) -> Progress {
        let json = format == LogFormat::Json;
        let template = format!("{{bar:40}} {{pos}}/{{len}} {unit} {{per_sec}} eta {{eta}}");
        Progress {
            job,
            bar: if json {
                ProgressBar::hidden()
            } else {
                progress_bar(0, quiet, &template)
            },
            json,
            started: Instant::now(),
            first: None,
        }
    }

    fn emit(&self, event: &str, done: usize, total: usize, fields: Value) {
        let elapsed = self.started.elapsed().as_secs_f64();
        let since = done.saturating_sub(self.first.unwrap_or(done));
        let rate = if elapsed > 0.0 {
            since as f64 / elapsed
        } else {
            0.0
        };
        let eta = (rate > 0.0).then(|| total.saturating_sub(done) as f64 / rate);
        let mut line = json!({
            "job": self.job,
            "event": event,
            "done": done,
            "total": total,
            "elapsed_s": elapsed,
            "items_per_s": rate,
            "eta_s": eta,
        });
        if let (Some(line), Value::Object(extra)) = (line.as_object_mut(), fields) {
            line.extend(extra);
        }
        // One write per line, so that lines of parallel jobs never interleave.
        eprintln!("{line}");
    }

    /// `done` of `total` items are finished; `item` describes the last one (its ids, status,
    /// reason, time), or is `None` for the count a run starts from.
    pub fn item(&mut self, done: usize, total: usize, item: Option<Value>) {
        self.bar.set_length(total as u64);
        self.bar.set_position(done as u64);
        if self.first.is_none() {
            // The rate and ETA count from the first item on (a job may prepare before it).
            self.started = Instant::now();
            self.first = Some(done);
            if self.json {
                self.emit("start", done, total, json!({}));
            }
        }
        if let (true, Some(item)) = (self.json, item) {
            self.emit("item", done, total, item);
        }
    }

    /// A message (`event` is e.g. `warning`): a JSON event in JSON mode, else printed above the
    /// bar (warnings on stderr, the rest on stdout unless quiet).
    pub fn message(&self, event: &str, text: &str, quiet: bool) {
        if self.json {
            let (done, total) = (self.bar.position() as usize, self.bar.length().unwrap_or(0));
            self.emit(event, done, total as usize, json!({ "text": text }));
        } else if event == "warning" {
            self.bar.suspend(|| eprintln!("warning: {text}"));
        } else if !quiet {
            self.bar.suspend(|| println!("{text}"));
        }
    }

    /// The job is over; `summary` holds its counts.
    pub fn finish(&self, done: usize, total: usize, summary: Value) {
        self.bar.finish_and_clear();
        if self.json {
            self.emit("end", done, total, summary);
        }
    }
}
