//! `partpose track`: arguments → [`TrackOptions`] → [`track::track_scenes`]; one object
//! through each scene's images in order. The first image gets a
//! full estimate; each next one starts from the previous pose (moved by the known camera motion
//! with `--motion camera`, unchanged with `none`) and is refined twice; when the score says the
//! track is lost, a full estimate re-initialises it and its results.jsonl line says so.

use super::StageArgs;
use crate::config::read_config;
use crate::dataset::Split;
use crate::pipeline::track::{self, Motion, TrackOptions};
use crate::roi::RoiSpec;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    dataset: super::DatasetArgs,
    #[arg(long, default_value = "test")]
    split: Split,
    /// The scene; without it, every scene of the split whose ground truth names the object,
    /// each tracked on its own.
    #[arg(long)]
    scene: Option<u32>,
    #[arg(long)]
    obj_id: u32,
    #[arg(long, value_enum, default_value = "camera")]
    motion: Motion,
    /// ROI as for `estimate`: a roi.json file, a trials folder, `mx,my,mz,md` or `rigid-box`.
    /// Default: trials/obj_XXXXXX/roi.json when its study was learned on this dataset's mesh,
    /// else the whole box.
    #[arg(long, conflicts_with = "training_free")]
    roi: Option<RoiSpec>,
    /// Use a roi.json learned for another object or on another mesh than the dataset's;
    /// without it, either is an error.
    #[arg(long)]
    force_roi: bool,
    /// The whole-box ROI, no learned parameters.
    #[arg(long)]
    training_free: bool,
    #[arg(long, default_value = "trials")]
    trials: PathBuf,
    #[command(flatten)]
    stages: StageArgs,
    #[command(flatten)]
    view_cache: crate::cli::ViewCacheArgs,
    /// Diagnostics: full estimates take the ROI position from the ground-truth rigid mask.
    #[arg(long)]
    gt_rigid_mask: bool,
    /// Estimator configuration (JSON, any subset of the fields).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Tracking configuration (JSON, any subset of [`TrackConfig`]'s fields).
    #[arg(long)]
    track_config: Option<PathBuf>,
    /// The BOP results CSV; `<stem>.jsonl` and `<stem>.config.json` go beside it.
    #[arg(long)]
    out: PathBuf,
    /// Only shard I of N (0 <= I < N): the scenes dealt round-robin (a scene is never split),
    /// so that N processes cover the batch exactly once; `partpose merge` joins their outputs.
    #[arg(long, conflicts_with = "scene")]
    shard: Option<crate::pipeline::batch::Shard>,
    /// Also write a Rerun recording (`.rrd`) of the track, one step per image on the `image`
    /// timeline. Needs a build with `--features rerun`.
    #[arg(long, value_name = "OUT.rrd")]
    rerun: Option<PathBuf>,
    #[arg(long)]
    quiet: bool,
    /// `json`: one JSON line per image (and at start and end) on stderr instead of the bar.
    #[arg(long, value_enum, default_value = "text")]
    log_format: super::progress::LogFormat,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let opts = TrackOptions {
        split: args.split,
        scene: args.scene,
        obj_id: args.obj_id,
        motion: args.motion,
        roi: args.roi.clone(),
        force_roi: args.force_roi,
        training_free: args.training_free,
        trials: args.trials.clone(),
        view_cache: args.view_cache.dir(&args.trials),
        stages: args.stages.stages(),
        gt_rigid_mask: args.gt_rigid_mask,
        estimator: read_config(args.config.as_deref(), "estimator")?,
        track: read_config(args.track_config.as_deref(), "tracking")?,
        out: args.out.clone(),
        shard: args.shard,
        rerun: args.rerun.clone(),
    };
    let mut progress =
        super::progress::Progress::new("track", "images", args.quiet, args.log_format);
    let quiet = args.quiet;
    let s = track::track_scenes(
        &ds,
        &opts,
        |choice| {
            if !quiet {
                let m = choice.roi;
                println!(
                    "object {}: ROI m = ({:.3}, {:.3}, {:.3}, {:.3}) from {}; motion {:?}",
                    opts.obj_id, m.mx, m.my, m.mz, m.md, choice.source, opts.motion
                );
            }
        },
        |done, total, warnings| {
            for w in warnings {
                progress.message("warning", w, quiet);
            }
            let item = (done > 0).then(|| serde_json::json!({}));
            progress.item(done, total, item);
        },
    )?;
    progress.finish(
        s.images,
        s.images,
        serde_json::json!({
            "tracked": s.tracked, "estimated": s.estimated, "failed": s.failed,
            "reinitialised": s.reinitialised,
        }),
    );
    if !quiet {
        let mut ms = s.track_ms.clone();
        ms.sort_by(|a, b| a.total_cmp(b));
        let median = ms.get(ms.len() / 2).copied().unwrap_or(f64::NAN);
        println!(
            "{} images of scene(s) {:?}: {} tracked, {} full estimates ({} re-initialisations), {} failed; \
             success vs scene_gt {}; tracking step median {median:.1} ms; wrote {}, {} and {}",
            s.images,
            s.scenes,
            s.tracked,
            s.estimated,
            s.reinitialised,
            s.failed,
            s.successes,
            args.out.display(),
            s.jsonl.display(),
            s.config.display()
        );
    }
    Ok(())
}
