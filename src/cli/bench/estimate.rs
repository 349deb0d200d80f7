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
    /// Use a roi.json learned for another object or on another mesh (as for `estimate`).
    #[arg(long)]
    force_roi: bool,
    #[arg(long, default_value = "trials")]
    trials: PathBuf,
    #[command(flatten)]
    stages: StageArgs,
    #[command(flatten)]
    view_cache: crate::cli::ViewCacheArgs,
    /// Take the ROI position from the ground-truth rigid mask (times the back end alone).
    #[arg(long)]
    gt_rigid_mask: bool,
    /// Estimator configuration (JSON, any subset of the fields; the rest default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// What the inner loop draws from (overrides the configuration's `inner_loop`). Given
    /// more than once (`--inner-loop points --inner-loop render`), the pairs are run with each
    /// and the tools' table compares them on this adapter.
    #[arg(long, value_enum)]
    inner_loop: Vec<pose::InnerLoop>,
    /// Also run the Open3D whole-object peer (`benches/peer_open3d.py`, needs
    /// `pip install open3d-cpu`) on the same pairs, and print both times, both success
    /// rates and the ratio.
    #[arg(long)]
    peer: bool,
    /// The peer's script.
    #[arg(long, default_value = "benches/peer_open3d.py")]
    peer_script: PathBuf,
    /// Threads the peer may use (Open3D is reproducible only with 1).
    #[arg(long, default_value_t = 1)]
    peer_threads: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
}

/// Success and time of one tool on the bench's pairs.
#[derive(Debug, Clone, Serialize)]
struct ToolRow {
    tool: String,
    pairs: usize,
    /// Pairs with a ground truth, and those within 30 mm and 0.3 rad of it.
    judged: usize,
    successes: usize,
    mean_ms: f64,
    median_ms: f64,
}

/// Milliseconds of one timed pair.
#[derive(Debug, Clone, Copy, Default, Serialize)]
struct PairTimes {
    load_ms: f64,
    perception_ms: f64,
    pose: pose::PoseTimes,
    /// An articulated object's joint search (0 for a rigid one).
    joints_ms: f64,
    total_ms: f64,
    track: TrackTimes,
    /// Keypoint matches the pose stage ran from (its times are their sums).
    matches_posed: f64,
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
    /// The stage table of the first (or only) run.
    rows: Vec<Row>,
    /// Every run's stage table, one per `--inner-loop`.
    runs: Vec<RunRows>,
    tools: Vec<ToolRow>,
    /// With several inner loops, which one this adapter runs faster at the most successes.
    choice: Option<String>,
}

/// One run's stage table.
#[derive(Serialize)]
struct RunRows {
    inner_loop: String,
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
    if args.peer_threads == 0 {
        anyhow::bail!("--peer-threads must be at least 1");
    }
    let ds = Dataset::open(&args.dataset)?;
    let base: EstimatorConfig =
        crate::config::read_config(args.config.as_deref(), "estimator configuration")?;
    let images = ds.images(args.split, None)?;
    let jobs: Vec<_> = crate::pipeline::pairs(&ds, &images, args.obj_id.as_slice())?
        .into_iter()
        .step_by(args.every.max(1))
        .collect();
    let loops: Vec<Option<pose::InnerLoop>> = if args.inner_loop.is_empty() {
        vec![None]
    } else {
        args.inner_loop.iter().copied().map(Some).collect()
    };
    let mut runs = Vec::with_capacity(loops.len());
    for inner in &loops {
        let mut est = base.clone();
        if let Some(inner) = inner {
            est.inner_loop = *inner;
        }
        runs.push(measure(&args, &ds, &jobs, &est)?);
    }
    let timed: Vec<_> = jobs
        .iter()
        .copied()
        .skip(usize::from(jobs.len() > 1))
        .collect();
    let label = |inner: &Option<pose::InnerLoop>| match inner {
        Some(l) if loops.len() > 1 => format!("partpose/{}", l.name()),
        _ => "partpose".to_string(),
    };
    let mut tools: Vec<ToolRow> = loops
        .iter()
        .zip(&runs)
        .map(|(l, r)| tool_row(&label(l), &r.ours))
        .collect();
    if args.peer {
        tools.push(run_peer(&args, &ds, &timed)?);
    }
    type Get = fn(&PairTimes) -> f64;
    let table: [(&'static str, Get); 22] = [
        ("load", |t| t.load_ms),
        ("perception", |t| t.perception_ms),
        ("crop", |t| t.pose.crop_ms),
        ("coarse 252", |t| t.pose.coarse_ms),
        ("refine", |t| t.pose.refine_ms),
        ("  icp", |t| t.pose.icp_ms),
        ("  search", |t| t.pose.search_ms),
        ("    align", |t| t.pose.align_ms),
        ("    box turns", |t| t.pose.box_turns_ms),
        ("    local search", |t| t.pose.local_search_ms),
        ("  polish", |t| t.pose.polish_ms),
        ("rescore", |t| t.pose.rescore_ms),
        ("  half turns", |t| t.pose.final_turns_ms),
        ("  settle", |t| t.pose.settle_ms),
        ("  renders", |t| t.pose.final_renders_ms),
        ("pose total", |t| t.pose.total_ms),
        ("joints", |t| t.joints_ms),
        ("free part", |t| t.total_ms - t.joints_ms),
        ("total/image", |t| t.total_ms),
        ("track step", |t| t.track.total_ms),
        ("  refine", |t| t.track.refine_ms),
        ("  score", |t| t.track.score_ms),
    ];
    let rows_of = |times: &[PairTimes]| -> Vec<Row> {
        table
            .iter()
            .map(|(stage, get)| {
                let (mean_ms, median_ms) = stats(times.iter().map(get).collect());
                Row {
                    stage,
                    mean_ms,
                    median_ms,
                }
            })
            .collect()
    };
    let first = &runs[0];
    // With several inner loops: the faster of those with the most successes on this adapter.
    let choice = (loops.len() > 1).then(|| {
        let best = (0..loops.len())
            .max_by(|&a, &b| {
                (tools[a].successes, -tools[a].mean_ms)
                    .partial_cmp(&(tools[b].successes, -tools[b].mean_ms))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .unwrap_or(0);
        let auto = pose::InnerLoop::Auto.resolved(first.cpu).name();
        format!(
            "on this adapter `{}` is the faster at the most successes ({}/{}, {:.1} ms per \
             image); `auto` takes `{auto}` here",
            loops[best].map_or("auto", pose::InnerLoop::name),
            tools[best].successes,
            tools[best].judged,
            tools[best].mean_ms
        )
    });
    let report = Report {
        adapter: first.adapter.clone(),
        features: first.features.clone(),
        segmenter: first.segmenter.clone(),
        pairs: first.times.len(),
        failed: first.failed,
        rows: rows_of(&first.times),
        runs: loops
            .iter()
            .zip(&runs)
            .map(|(l, r)| RunRows {
                inner_loop: l.map_or("configured", pose::InnerLoop::name).to_string(),
                failed: r.failed,
                rows: rows_of(&r.times),
            })
            .collect(),
        tools,
        choice,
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
    for (run, measured) in report.runs.iter().zip(&runs) {
        if report.runs.len() > 1 {
            println!("inner loop {} ({} failed):", run.inner_loop, run.failed);
        }
        println!("{:<12} {:>9} {:>11}", "stage", "mean ms", "median ms");
        for r in &run.rows {
            println!("{:<12} {:>9.1} {:>11.1}", r.stage, r.mean_ms, r.median_ms);
        }
        let mean_of = |get: Get| stats(measured.times.iter().map(get).collect()).0;
        println!(
            "keypoint matches posed per pair: {:.2} (the pose stage's times are their sums)",
            mean_of(|t| t.matches_posed)
        );
        let joints_ms = mean_of(|t| t.joints_ms);
        if joints_ms > 0.0 {
            println!(
                "articulated: the joint search makes a pair {:.2}× the free part's time alone \
                 (perception and pose stage, what a rigid object of this size costs)",
                mean_of(|t| t.total_ms) / mean_of(|t| t.total_ms - t.joints_ms)
            );
        }
    }
    println!();
    println!(
        "{:<16} {:>6} {:>16} {:>12} {:>11}",
        "tool", "pairs", "success", "mean ms", "median ms"
    );
    for t in &report.tools {
        println!(
            "{:<16} {:>6} {:>7.1} % {:>3}/{:<3} {:>12.1} {:>11.1}",
            t.tool,
            t.pairs,
            100.0 * t.successes as f64 / t.judged.max(1) as f64,
            t.successes,
            t.judged,
            t.mean_ms,
            t.median_ms
        );
    }
    if let Some(peer) = report.tools.get(loops.len()) {
        for ours in &report.tools[..loops.len()] {
            println!(
                "ratio: {} takes {:.2}× the peer's mean time per image (loading included)",
                ours.tool,
                ours.mean_ms / peer.mean_ms
            );
        }
    }
    if let Some(choice) = &report.choice {
        println!("{choice}");
    }
    Ok(())
}

/// The tools' table row from per-pair (success, ms): failures count as misses and are not
/// timed.
fn tool_row(tool: &str, pairs: &[(Option<bool>, f64)]) -> ToolRow {
    let ms: Vec<f64> = pairs
        .iter()
        .map(|p| p.1)
        .filter(|t| t.is_finite())
        .collect();
    let (mean_ms, median_ms) = stats(ms);
    ToolRow {
        tool: tool.to_string(),
        pairs: pairs.len(),
        judged: pairs.iter().filter(|p| p.0.is_some()).count(),
        successes: pairs.iter().filter(|p| p.0 == Some(true)).count(),
        mean_ms,
        median_ms,
    }
}

/// Runs the Open3D peer on exactly `pairs` and judges its CSV against the same ground truth.
fn run_peer(
    args: &EstimateArgs,
    ds: &Dataset,
    pairs: &[(crate::dataset::ImageId, u32)],
) -> anyhow::Result<ToolRow> {
    use anyhow::Context;
    let dir = tempfile::tempdir()?;
    let list: Vec<serde_json::Value> = pairs
        .iter()
        .map(|(id, obj)| serde_json::json!({"scene_id": id.scene_id, "im_id": id.im_id, "obj_id": obj}))
        .collect();
    let pairs_path = dir.path().join("pairs.json");
    std::fs::write(&pairs_path, serde_json::to_vec(&list)?)?;
    let csv = dir.path().join("peer.csv");
    let status = std::process::Command::new("python3")
        .arg(&args.peer_script)
        .arg("--dataset")
        .arg(&args.dataset)
        .arg("--split")
        .arg(args.split.dir_name())
        .arg("--pairs")
        .arg(&pairs_path)
        .arg("--threads")
        .arg(args.peer_threads.to_string())
        .arg("--out")
        .arg(&csv)
        .status()
        .with_context(|| format!("running the peer {}", args.peer_script.display()))?;
    anyhow::ensure!(
        status.success(),
        "the peer {} failed ({status})",
        args.peer_script.display()
    );
    let rows = crate::dataset::read_results_csv(&csv)?;
    let mut per_pair = Vec::with_capacity(pairs.len());
    let mut gts = BTreeMap::new();
    for (id, obj_id) in pairs {
        if let std::collections::btree_map::Entry::Vacant(e) = gts.entry(id.scene_id) {
            e.insert(ds.scene_gt(id.split, id.scene_id)?);
        }
        let truth = gt_of(gts[&id.scene_id].as_ref(), id.im_id, *obj_id).map(|(_, p)| p);
        let row = rows
            .iter()
            .find(|r| r.scene_id == id.scene_id && r.im_id == id.im_id && r.obj_id == *obj_id);
        per_pair.push(match row {
            Some(r) => (
                truth.map(|gt| {
                    let (t, rot) = crate::pipeline::pose_errors(&r.camera_from_object, &gt);
                    t <= crate::eval::SUCCESS_T_M && rot <= crate::eval::SUCCESS_R_RAD
                }),
                r.time_s as f64 * 1000.0,
            ),
            None => (truth.map(|_| false), f64::NAN),
        });
    }
    Ok(tool_row("open3d", &per_pair))
}

/// One run of the bench's pairs with one estimator configuration.
struct Measured {
    times: Vec<PairTimes>,
    /// Per pair: (success, ms per image with loading) for the tools' table.
    ours: Vec<(Option<bool>, f64)>,
    failed: usize,
    adapter: String,
    cpu: bool,
    features: String,
    segmenter: String,
}

/// Runs every pair of `jobs` with `est` on a fresh worker (its models are built for that
/// estimator's inner loop).
fn measure(
    args: &EstimateArgs,
    ds: &Dataset,
    jobs: &[(crate::dataset::ImageId, u32)],
    est: &EstimatorConfig,
) -> anyhow::Result<Measured> {
    let track = TrackConfig::default();
    let mut worker = Worker::new(&args.stages.stages(), RenderConfig::default())?
        .with_view_cache(args.view_cache.dir(&args.trials));
    let mut rois: BTreeMap<u32, RoiChoice> = BTreeMap::new();
    let mut gts = BTreeMap::new();
    let mut times: Vec<PairTimes> = Vec::new();
    let mut failed = 0usize;
    // Per pair: (success, ms per image with loading) for the tools' table.
    let mut ours: Vec<(Option<bool>, f64)> = Vec::new();
    for (n, (id, obj_id)) in jobs.iter().copied().enumerate() {
        if let std::collections::btree_map::Entry::Vacant(e) = rois.entry(obj_id) {
            e.insert(Method::default().roi(
                args.roi.as_ref(),
                args.force_roi,
                &args.trials,
                ds,
                obj_id,
            )?);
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
        let truth = gt_of(gts[&id.scene_id].as_ref(), id.im_id, obj_id).map(|(_, p)| p);
        let result = (|| -> anyhow::Result<(PairTimes, Option<bool>)> {
            let loaded = std::time::Instant::now();
            let img = Frame::read(ds, id)?;
            let load_ms = loaded.elapsed().as_secs_f64() * 1000.0;
            worker.ensure_model(ds, obj_id, choice, est)?;
            let out = worker.estimate(ds, &img, obj_id, choice, est, opts)?;
            for w in worker.take_warnings() {
                eprintln!("warning: {w}");
            }
            // The tracking step from the estimate on the same image: its cost is a fixed
            // number of renders whatever the motion, so this times it without a second load.
            let (renderer, model) = worker.model(obj_id, &choice.roi)?;
            let step = pose::track_step(
                renderer,
                model,
                img.obs(),
                &choice.roi,
                est,
                &track,
                &out.estimate.camera_from_object,
            )?;
            let joints_ms = out.joints.as_ref().map_or(0.0, |(_, j)| j.time_ms);
            let camera_from_object = out
                .joints
                .as_ref()
                .map_or(out.estimate.camera_from_object, |(_, j)| {
                    j.camera_from_object
                });
            let success = truth.map(|gt| {
                let (t, r) = crate::pipeline::pose_errors(&camera_from_object, &gt);
                t <= crate::eval::SUCCESS_T_M && r <= crate::eval::SUCCESS_R_RAD
            });
            let times = PairTimes {
                load_ms,
                perception_ms: out.perception_ms,
                pose: out.estimate.times,
                joints_ms,
                total_ms: out.perception_ms + out.estimate.times.total_ms + joints_ms,
                matches_posed: out.keypoints.len().max(1) as f64,
                track: TrackTimes {
                    crop_ms: step.crop_ms,
                    refine_ms: step.refine_ms,
                    score_ms: step.score_ms,
                    total_ms: step.total_ms,
                },
            };
            Ok((times, success))
        })();
        match result {
            Ok((t, success)) if n > 0 || jobs.len() == 1 => {
                ours.push((success, t.load_ms + t.total_ms));
                times.push(t);
            }
            Ok(_) => {}
            Err(_) => {
                failed += 1;
                ours.push((truth.map(|_| false), f64::NAN));
            }
        }
    }
    Ok(Measured {
        times,
        ours,
        failed,
        adapter: worker.renderer.adapter_info(),
        cpu: worker.renderer.is_cpu(),
        features: worker.feature_name(),
        segmenter: worker.segmenter_name(),
    })
}
