//! `partpose estimate`: arguments → [`EstimateOptions`] → [`batch::estimate_batch`], with a
//! progress bar and the summary lines.

use super::{DatasetArgs, StageArgs};
use crate::dataset::Split;
use crate::pipeline::batch::{self, EstimateOptions};
use crate::pipeline::Method;
use crate::pose::EstimatorConfig;
use crate::roi::RoiSpec;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    dataset: DatasetArgs,
    #[arg(long, default_value = "test")]
    split: Split,
    /// Only these objects, comma-separated (default: every object of each image's scene_gt,
    /// or every object with a model where there is none).
    #[arg(long, value_delimiter = ',')]
    obj_id: Vec<u32>,
    #[arg(long)]
    scene: Option<u32>,
    /// ROI: a roi.json file, a trials folder, `mx,my,mz,md`, or `rigid-box` / `demo-rigid`
    /// (the rigid-part box in the dataset's models/rigid_parts.json). Default:
    /// trials/obj_XXXXXX/roi.json when its study was learned on this dataset's mesh, else the
    /// whole box.
    #[arg(long, conflicts_with_all = ["training_free", "whole_object"])]
    roi: Option<RoiSpec>,
    /// Use a roi.json learned for another object (geometric knowledge transfer) or on another
    /// mesh than the dataset's; without it, either is an error.
    #[arg(long)]
    force_roi: bool,
    /// Baseline: the whole-box ROI, no learned parameters.
    #[arg(long, conflicts_with = "whole_object")]
    training_free: bool,
    /// Baseline (FoundationPose's way): SAM's largest mask, translation from its box centre and
    /// median depth, whole-object crop and comparison.
    #[arg(long)]
    whole_object: bool,
    /// Where learned ROI parameters live (`DIR/obj_XXXXXX/roi.json`).
    #[arg(long, default_value = "trials")]
    trials: PathBuf,
    #[command(flatten)]
    stages: StageArgs,
    #[command(flatten)]
    view_cache: super::ViewCacheArgs,
    /// Use another object's reference image and keypoint (cross-instance transfer).
    #[arg(long)]
    reference_from: Option<u32>,
    /// Diagnostics: take the ROI position from the ground-truth rigid mask (`mask_rigid/`)
    /// instead of keypoint transfer and segmentation.
    #[arg(long)]
    gt_rigid_mask: bool,
    /// Only every N-th (image, object) pair (a quick subset).
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Worker threads, each with its own renderer and stage models; rows keep the order of
    /// the pairs whatever the number.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Estimator configuration (JSON, any subset of the fields; the rest default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The BOP results CSV; `<stem>.jsonl` (one line per pair) and `<stem>.config.json` go
    /// beside it. Rows are appended as images finish; when the files hold a run of the same
    /// configuration it is resumed (its finished pairs are skipped).
    #[arg(long)]
    out: PathBuf,
    /// Start over, replacing what `--out` holds, instead of resuming it.
    #[arg(long)]
    fresh: bool,
    /// Only shard I of N (0 <= I < N): the batch's images dealt round-robin, so that N
    /// processes cover it exactly once; `partpose merge` joins their outputs.
    #[arg(long)]
    shard: Option<batch::Shard>,
    /// Also write a Rerun recording (`.rrd`, for the Rerun viewer) of the pairs this run
    /// estimates: camera, images, observed points, mesh at the estimate and the truth, ROI,
    /// best hypotheses, grasp. Needs a build with `--features rerun`.
    #[arg(long, value_name = "OUT.rrd")]
    rerun: Option<PathBuf>,
    /// On resume, run the pairs that failed before again (after fixing their data).
    #[arg(long, conflicts_with = "fresh")]
    retry_failed: bool,
    /// Exit 0 when some pairs failed (their reasons are in the JSONL); without it such a run
    /// exits 3. A run where every pair failed always exits 1.
    #[arg(long)]
    allow_failures: bool,
    #[arg(long)]
    quiet: bool,
    /// `json`: one JSON line per pair (and at start and end) on stderr instead of the bar.
    #[arg(long, value_enum, default_value = "text")]
    log_format: super::progress::LogFormat,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let opts = EstimateOptions {
        split: args.split,
        obj_ids: args.obj_id.clone(),
        scene: args.scene,
        roi: args.roi.clone(),
        force_roi: args.force_roi,
        trials: args.trials.clone(),
        view_cache: args.view_cache.dir(&args.trials),
        method: Method {
            training_free: args.training_free,
            whole_object: args.whole_object,
        },
        stages: args.stages.stages(),
        reference_from: args.reference_from,
        gt_rigid_mask: args.gt_rigid_mask,
        stride: args.stride,
        jobs: args.jobs,
        estimator: crate::config::read_config::<EstimatorConfig>(
            args.config.as_deref(),
            "estimator",
        )?,
        out: args.out.clone(),
        fresh: args.fresh,
        retry_failed: args.retry_failed,
        shard: args.shard,
        rerun: args.rerun.clone(),
    };
    let mut progress =
        super::progress::Progress::new("estimate", "images·objects", args.quiet, args.log_format);
    let quiet = args.quiet;
    let summary = batch::estimate_batch(
        &ds,
        &opts,
        |obj, choice| {
            if !quiet {
                let m = choice.roi;
                println!(
                    "object {obj}: ROI m = ({:.3}, {:.3}, {:.3}, {:.3}), {} from {}",
                    m.mx, m.my, m.mz, m.md, choice.mask, choice.source
                );
            }
        },
        |done, total, line| {
            for w in line.map_or(&[][..], |l| &l.warnings[..]) {
                progress.message("warning", w, quiet);
            }
            let item = line.map(|l| {
                serde_json::json!({
                    "scene_id": l.scene_id, "im_id": l.im_id, "obj_id": l.obj_id,
                    "status": l.status, "reason": l.reason, "time_s": l.time_s,
                    "score": l.score, "t_err_mm": l.t_err_mm, "r_err_rad": l.r_err_rad,
                })
            });
            progress.item(done, total, item);
        },
    )?;
    let total = summary.ok + summary.failed;
    progress.finish(
        total,
        total,
        serde_json::json!({
            "ok": summary.ok, "failed": summary.failed, "skipped": summary.resumed,
            "reasons": summary.reasons.iter().take(3).collect::<Vec<_>>(),
        }),
    );
    let reasons: Vec<String> = summary
        .reasons
        .iter()
        .take(3)
        .map(|(r, n)| format!("{n}× {r}"))
        .collect();
    if !quiet {
        for (obj, (ok, n, failed)) in &summary.per_object {
            let all = n + failed;
            println!(
                "object {obj}: {n} estimated, {failed} failed; success vs scene_gt {ok}/{all} ({:.1} %)",
                100.0 * *ok as f64 / all.max(1) as f64
            );
        }
        let mut ms = summary.pair_ms.clone();
        ms.sort_by(|a, b| a.total_cmp(b));
        if !ms.is_empty() {
            let mean = ms.iter().sum::<f64>() / ms.len() as f64;
            println!(
                "{}: {:.0} ms mean, {:.0} ms median per image·object ({} thread(s))",
                opts.method.name(),
                mean,
                ms[ms.len() / 2],
                summary.threads,
            );
        }
        println!(
            "{total} pairs: {} ok, {} failed, {} skipped (done by an earlier run of this output); wrote {}, {} and {}",
            summary.ok,
            summary.failed,
            summary.resumed,
            args.out.display(),
            summary.jsonl.display(),
            summary.config.display()
        );
        for r in &reasons {
            println!("  failed: {r}");
        }
    }
    if total == 0 {
        // Only a shard can be empty (more shards than images); the batch's emptiness is an
        // error before any work.
        eprintln!(
            "shard {}: no pairs",
            args.shard.map(|s| s.to_string()).unwrap_or_default()
        );
        return Ok(());
    }
    if summary.failed == total {
        anyhow::bail!(
            "every one of the {total} pairs failed (see {}); most common: {}",
            summary.jsonl.display(),
            reasons.join("; ")
        );
    }
    if summary.failed > 0 && !args.allow_failures {
        return Err(super::SomeFailed {
            failed: summary.failed,
            total,
            jsonl: summary.jsonl.clone(),
        }
        .into());
    }
    Ok(())
}
