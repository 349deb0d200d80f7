//! `partpose bench estimate`: per-stage milliseconds of the full estimate (perception, coarse
//! scoring of the 252 hypotheses, refinement, rescoring) and of one tracking step, over a
//! split's (image, object) pairs. Image loading is not timed; the first pair is a warm-up
//! (mesh upload, first atlas allocation) and is not counted.

use crate::cli::StageArgs;
use crate::dataset::{Dataset, Split};
use crate::pipeline::{gt_of, AnchorOptions, Frame, Method, Worker};
use crate::pose::{self, EstimatorConfig, TrackConfig};
use crate::render::RenderConfig;
use crate::roi::RoiChoice;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EstimateArgs {
    /// Dataset root (BOP layout).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: Split,
    /// Use every K-th (image, object) pair.
    #[arg(long, default_value_t = 1)]
    every: usize,
    #[arg(long)]
    obj_id: Option<u32>,
    /// ROI as for `estimate` (a roi.json, a trials folder, `mx,my,mz,md` or `rigid-box`);
    /// default trials/obj_XXXXXX/roi.json when its study was learned on this dataset's mesh,
    /// else the whole box.
    #[arg(long)]
    roi: Option<crate::roi::RoiSpec>,
    #[arg(long, default_value = "trials")]
    trials: PathBuf,
    #[command(flatten)]
    stages: StageArgs,
    /// Take the ROI position from the ground-truth rigid mask (times the back end alone).
    #[arg(long)]
    gt_rigid_mask: bool,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
}

/// Milliseconds of one timed pair.
#[derive(Debug, Clone, Copy, Default, Serialize)]
struct PairTimes {
    perception_ms: f64,
    pose: pose::PoseTimes,
    total_ms: f64,
    track: TrackTimes,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
struct TrackTimes {
    crop_ms: f64,
    refine_ms: f64,
    score_ms: f64,
    total_ms: f64,
}

#[derive(Serialize)]
struct Row {
    stage: &'static str,
    mean_ms: f64,
    median_ms: f64,
}

#[derive(Serialize)]
struct Report {
    adapter: String,
    features: String,
    segmenter: String,
    pairs: usize,
    failed: usize,
    rows: Vec<Row>,
}

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    (v.iter().sum::<f64>() / v.len() as f64, v[v.len() / 2])
}

pub fn run(args: EstimateArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let est = EstimatorConfig::default();
    let track = TrackConfig::default();
    let images = ds.images(args.split, None)?;
    let jobs: Vec<_> = crate::pipeline::pairs(&ds, &images, args.obj_id.as_slice())?
        .into_iter()
        .step_by(args.every.max(1))
        .collect();
    let mut worker = Worker::new(&args.stages.stages(), RenderConfig::default())?;
    let mut rois: BTreeMap<u32, RoiChoice> = BTreeMap::new();
    let mut gts = BTreeMap::new();
    let mut times: Vec<PairTimes> = Vec::new();
    let mut failed = 0usize;
    for (n, (id, obj_id)) in jobs.iter().copied().enumerate() {
        if let std::collections::btree_map::Entry::Vacant(e) = rois.entry(obj_id) {
            e.insert(Method::default().roi(args.roi.as_ref(), &args.trials, &ds, obj_id)?);
        }
        if let std::collections::btree_map::Entry::Vacant(e) = gts.entry(id.scene_id) {
            e.insert(ds.scene_gt(id.split, id.scene_id)?);
        }
        let gt_index = gt_of(gts[&id.scene_id].as_ref(), id.im_id, obj_id).map(|(i, _)| i);
        let opts = AnchorOptions {
            method: Method::default(),
            gt_rigid_mask: args.gt_rigid_mask.then_some(gt_index),
            reference_from: None,
            truth: None,
        };
        let choice = &rois[&obj_id];
        let result = (|| -> anyhow::Result<PairTimes> {
            let img = Frame::read(&ds, id)?;
            worker.ensure_model(&ds, obj_id, &choice.roi, &est)?;
            let out = worker.estimate(&ds, &img, obj_id, choice, &est, opts)?;
            // The tracking step from the estimate on the same image: its cost is a fixed
            // number of renders whatever the motion, so this times it without a second load.
            let (renderer, model) = worker.model(obj_id, &choice.roi)?;
            let step = pose::track_step(
                renderer,
                model,
                img.obs(),
                &choice.roi,
                &est,
                &track,
                &out.estimate.camera_from_object,
            )?;
            Ok(PairTimes {
                perception_ms: out.perception_ms,
                pose: out.estimate.times,
                total_ms: out.perception_ms + out.estimate.times.total_ms,
                track: TrackTimes {
                    crop_ms: step.crop_ms,
                    refine_ms: step.refine_ms,
                    score_ms: step.score_ms,
                    total_ms: step.total_ms,
                },
            })
        })();
        match result {
            Ok(t) if n > 0 || jobs.len() == 1 => times.push(t),
            Ok(_) => {}
            Err(_) => failed += 1,
        }
    }
    type Get = fn(&PairTimes) -> f64;
    let table: [(&'static str, Get); 12] = [
        ("perception", |t| t.perception_ms),
        ("crop", |t| t.pose.crop_ms),
        ("coarse 252", |t| t.pose.coarse_ms),
        ("refine", |t| t.pose.refine_ms),
        ("  icp", |t| t.pose.icp_ms),
        ("  search", |t| t.pose.search_ms),
        ("rescore", |t| t.pose.rescore_ms),
        ("pose total", |t| t.pose.total_ms),
        ("total/image", |t| t.total_ms),
        ("track step", |t| t.track.total_ms),
        ("  refine", |t| t.track.refine_ms),
        ("  score", |t| t.track.score_ms),
    ];
    let rows: Vec<Row> = table
        .iter()
        .map(|(stage, get)| {
            let (mean_ms, median_ms) = stats(times.iter().map(get).collect());
            Row {
                stage,
                mean_ms,
                median_ms,
            }
        })
        .collect();
    let report = Report {
        adapter: worker.renderer.adapter_info(),
        features: worker.feature_name(),
        segmenter: worker.segmenter_name(),
        pairs: times.len(),
        failed,
        rows,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "estimate on {} (image, object) pairs ({} failed, not timed; first pair a warm-up); \
         features {}, segmenter {}; {}",
        report.pairs, report.failed, report.features, report.segmenter, report.adapter
    );
    println!("{:<12} {:>9} {:>11}", "stage", "mean ms", "median ms");
    for r in &report.rows {
        println!("{:<12} {:>9.1} {:>11.1}", r.stage, r.mean_ms, r.median_ms);
    }
    Ok(())
}
