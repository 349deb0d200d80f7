//! `partpose train`: arguments → [`StudyOptions`] → [`train::run_study`], with its progress
//! (bars, or JSON events).

use super::progress::Progress;
use super::StageArgs;
use crate::optimize::SamplerKind;
use crate::train::{self, StudyOptions, StudyProgress, TrainConfig};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: super::DatasetArgs,
    #[arg(long)]
    pub obj_id: u32,
    /// Study directory (journal.jsonl, cache/, roi.json, history.png). Default:
    /// trials/obj_XXXXXX.
    #[arg(long)]
    pub study: Option<PathBuf>,
    /// Completed trials wanted in total; more than the study has continues it.
    #[arg(long, default_value_t = 200)]
    pub trials: usize,
    #[arg(long, value_enum, default_value = "tpe")]
    pub sampler: SamplerKind,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// PartPose-Train-Mask: also learn the blend (1 − w1 − w2, w1, w2) of the three masks.
    #[arg(long)]
    pub train_mask: bool,
    /// Weight of the rotation term (per radian) against metres.
    #[arg(long)]
    pub w_r: Option<f64>,
    /// Parallel trials (each with its own renderer).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Training configuration (JSON, any subset of TrainConfig; the rest default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub stages: StageArgs,
    #[arg(long)]
    pub quiet: bool,
    /// `json`: one JSON line per event (views perceived, each finished trial with the best so
    /// far, warnings) on stderr instead of the bars.
    #[arg(long, value_enum, default_value = "text")]
    pub log_format: super::progress::LogFormat,
}

/// The progress of the views and of the trials (bars, or JSON events), and the study's lines.
struct Bars {
    quiet: bool,
    views: Progress,
    trials: Progress,
}

impl StudyProgress for Bars {
    fn info(&mut self, text: &str) {
        self.views.message("info", text, self.quiet);
    }
    fn warning(&mut self, text: &str) {
        self.trials.message("warning", text, self.quiet);
    }
    fn views(&mut self, done: usize, total: usize) {
        self.views
            .item(done, total, (done > 0).then(|| serde_json::json!({})));
        if done == total {
            self.views.finish(done, total, serde_json::json!({}));
        }
    }
    fn trials(&mut self, complete: usize, total: usize, best: Option<(f64, usize)>) {
        let item = serde_json::json!({
            "best_value": best.map(|b| b.0),
            "best_trial": best.map(|b| b.1),
        });
        self.trials.item(complete, total, Some(item));
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let mut config: TrainConfig = crate::config::read_config(args.config.as_deref(), "train")?;
    if let Some(w_r) = args.w_r {
        config.objective.w_r = w_r;
    }
    let opts = StudyOptions {
        obj_id: args.obj_id,
        study: args.study.clone(),
        trials: args.trials,
        sampler: args.sampler,
        seed: args.seed,
        train_mask: args.train_mask,
        jobs: args.jobs,
        config,
        estimator_given: crate::config::config_names(args.config.as_deref(), "estimator", "train")?,
        stages: args.stages.stages(),
    };
    let mut bars = Bars {
        quiet: args.quiet,
        views: Progress::new(
            "train-views",
            "views perceived (cached after)",
            args.quiet,
            args.log_format,
        ),
        trials: Progress::new("train", "trials", args.quiet, args.log_format),
    };
    let out = train::run_study(&ds, &opts, &mut bars)?;
    bars.trials.finish(
        out.completed,
        args.trials,
        serde_json::json!({ "ran": out.ran, "seconds": out.seconds }),
    );
    if args.quiet {
        return Ok(());
    }
    if out.ran > 0 {
        println!(
            "{} trials in {:.1} min ({:.0} ms per trial)",
            out.ran,
            out.seconds / 60.0,
            1000.0 * out.seconds / out.ran as f64
        );
    } else {
        println!(
            "study {} already has {} completed trials (--trials {})",
            out.dir.display(),
            out.completed,
            args.trials
        );
    }
    let m = out.roi.roi;
    println!(
        "object {}: best value {:.4} after {} trials: m = ({:.3}, {:.3}, {:.3}, {:.3}){}; wrote {} and {}",
        args.obj_id,
        out.roi.provenance.as_ref().map_or(f64::NAN, |p| p.objective),
        out.completed,
        m.mx,
        m.my,
        m.mz,
        m.md,
        out.roi
            .mask_weights
            .map(|w| format!(", mask weights ({:.3}, {:.3})", w.w1, w.w2))
            .unwrap_or_default(),
        out.roi_path.display(),
        out.history_path.display()
    );
    if let Some(p) = &out.roi.provenance {
        if let Some(unreadable) = p.unreadable_views.filter(|n| *n > 0) {
            println!(
                "object {}: {unreadable} train view(s) could not be read and count as views without an estimate ({} failed views in the best trial, roi.json `failed_views`)",
                args.obj_id,
                p.failed_views.unwrap_or(0)
            );
        }
    }
    Ok(())
}
