//! A batch of (image, object) pairs estimated on parallel workers, in pair order: the BOP
//! results CSV, `results.jsonl` (one line per pair: status, reason, stage timings, errors
//! against scene_gt) and the resolved configuration beside it.

use super::{gt_of, pairs, pose_errors, AnchorOptions, Frame, Method, SceneGt, Worker};
use crate::dataset::{self, Dataset, Estimate, ImageId, Split};
use crate::eval::{SUCCESS_R_RAD, SUCCESS_T_M};
use crate::pose::{self, EstimatorConfig};
use crate::render::RenderConfig;
use crate::roi::{RoiChoice, RoiParams, RoiSpec};
use crate::stages::Stages;
use anyhow::Context;
use serde::Serialize;
use std::collections::btree_map::Entry;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Runs `work` on every item on `threads` workers (each made once by `make`), and hands each
/// result to `take` in item order as soon as every earlier one is done: the output does not
/// depend on the number of threads, and a run killed midway leaves a valid prefix. A worker
/// that cannot start leaves its items to the others; if none can, the error says how many
/// items were not done and why.
pub fn ordered_map<I, W, R>(
    items: &[I],
    threads: usize,
    make: impl Fn() -> anyhow::Result<W> + Sync,
    work: impl Fn(&mut W, &I) -> R + Sync,
    mut take: impl FnMut(usize, R) -> anyhow::Result<()>,
) -> anyhow::Result<()>
where
    I: Sync,
    R: Send,
{
    enum Message<R> {
        Failed(anyhow::Error),
        Done(usize, R),
    }
    let next = AtomicUsize::new(0);
    let mut worker_error: Option<anyhow::Error> = None;
    let mut taken = 0usize;
    let (tx, rx) = std::sync::mpsc::channel::<Message<R>>();
    std::thread::scope(|scope| -> anyhow::Result<()> {
        for _ in 0..threads.clamp(1, items.len().max(1)) {
            let tx = tx.clone();
            let (next, make, work) = (&next, &make, &work);
            scope.spawn(move || {
                let mut worker = match make() {
                    Ok(w) => w,
                    Err(e) => {
                        let _ = tx.send(Message::Failed(e));
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else {
                        break;
                    };
                    let r = work(&mut worker, item);
                    if tx.send(Message::Done(i, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut pending: BTreeMap<usize, R> = BTreeMap::new();
        for msg in rx {
            match msg {
                Message::Failed(e) => {
                    worker_error.get_or_insert(e);
                }
                Message::Done(i, r) => {
                    pending.insert(i, r);
                }
            }
            while let Some(r) = pending.remove(&taken) {
                take(taken, r)?;
                taken += 1;
            }
        }
        Ok(())
    })?;
    if taken < items.len() {
        let e = worker_error.unwrap_or_else(|| anyhow::anyhow!("a worker stopped early"));
        return Err(e.context(format!(
            "{} of {} pairs were not estimated",
            items.len() - taken,
            items.len()
        )));
    }
    Ok(())
}

/// Everything `partpose estimate` decides.
#[derive(Debug, Clone)]
pub struct EstimateOptions {
    pub split: Split,
    /// Only these objects (empty: every object of each image).
    pub obj_ids: Vec<u32>,
    pub scene: Option<u32>,
    /// `--roi`; `None`: the learned ROI in `trials` when it fits the dataset's mesh.
    pub roi: Option<RoiSpec>,
    /// `--force-roi`: use a roi.json learned for another object or mesh anyway.
    pub force_roi: bool,
    pub trials: PathBuf,
    pub method: Method,
    pub stages: Stages,
    /// Use another object's reference image and keypoint (cross-instance transfer).
    pub reference_from: Option<u32>,
    /// Take the ROI position from the ground-truth rigid mask (a diagnostic).
    pub gt_rigid_mask: bool,
    /// Every N-th (image, object) pair.
    pub stride: usize,
    pub jobs: usize,
    pub estimator: EstimatorConfig,
    /// The results CSV; results.jsonl and `<stem>.config.json` go beside it.
    pub out: PathBuf,
}

/// What a batch did, for the summary the command prints.
#[derive(Debug, Clone, Default)]
pub struct BatchSummary {
    pub rois: BTreeMap<u32, RoiChoice>,
    /// Per object: (successes against scene_gt, estimated, failed).
    pub per_object: BTreeMap<u32, (usize, usize, usize)>,
    /// Milliseconds of each estimated pair.
    pub pair_ms: Vec<f64>,
    pub threads: usize,
    pub jsonl: PathBuf,
    pub config: PathBuf,
}

#[derive(Serialize)]
pub struct Line {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    pub status: &'static str,
    pub reason: Option<String>,
    pub method: &'static str,
    pub roi: RoiParams,
    pub roi_source: String,
    pub score: Option<f32>,
    pub hypotheses: usize,
    pub refined: usize,
    pub perception_ms: f64,
    /// The ROI position the hypotheses were built around (camera frame, mm) and the mask's area.
    pub p_camera_mm: Option<[f32; 3]>,
    pub mask_px: Option<usize>,
    pub pose_times: Option<pose::PoseTimes>,
    pub time_s: f64,
    /// Errors against scene_gt when the scene has it.
    pub t_err_mm: Option<f32>,
    pub r_err_rad: Option<f32>,
    /// The score the ground-truth pose gets from the same final rescoring: above `score`
    /// on a failure means the search missed it; below means the comparison preferred a wrong
    /// pose.
    pub score_at_truth: Option<f32>,
    /// Set when the mesh was over the rescoring budget and the final rescoring used it
    /// decimated (`EstimatorConfig::rescore_triangles_per_px`).
    pub rescoring_decimated: Option<pose::Decimation>,
}

#[derive(Serialize)]
struct ResolvedConfig<'a> {
    method: &'static str,
    jobs: usize,
    estimator: &'a EstimatorConfig,
    render: RenderConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
}

/// Everything a pair needs besides the worker, shared read-only by all threads.
struct Shared<'a> {
    ds: &'a Dataset,
    opts: &'a EstimateOptions,
    cfg: &'a EstimatorConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
    gts: &'a BTreeMap<(Split, u32), Option<SceneGt>>,
    method: Method,
}

/// One pair: its results.jsonl line and, when it succeeded, its CSV row.
pub struct PairResult {
    pub line: Line,
    pub estimate: Option<Estimate>,
}

fn run_pair(worker: &mut Worker, sh: &Shared<'_>, id: ImageId, obj_id: u32) -> PairResult {
    let started = Instant::now();
    let choice = &sh.rois[&obj_id];
    let gt = gt_of(
        sh.gts
            .get(&(id.split, id.scene_id))
            .and_then(|g| g.as_ref()),
        id.im_id,
        obj_id,
    );
    let opts = AnchorOptions {
        method: sh.method,
        gt_rigid_mask: sh.opts.gt_rigid_mask.then_some(gt.map(|(i, _)| i)),
        reference_from: sh.opts.reference_from,
        truth: gt.map(|(_, pose)| pose),
    };
    let result = Frame::read(sh.ds, id)
        .and_then(|img| worker.estimate(sh.ds, &img, obj_id, choice, sh.cfg, opts));
    let time_s = started.elapsed().as_secs_f64();
    let mut line = Line {
        scene_id: id.scene_id,
        im_id: id.im_id,
        obj_id,
        status: "failed",
        reason: None,
        method: sh.method.name(),
        roi: choice.roi,
        roi_source: choice.source.clone(),
        score: None,
        hypotheses: 0,
        refined: 0,
        perception_ms: 0.0,
        p_camera_mm: None,
        mask_px: None,
        pose_times: None,
        time_s,
        t_err_mm: None,
        r_err_rad: None,
        score_at_truth: None,
        rescoring_decimated: None,
    };
    match result {
        Ok(out) => {
            let e = &out.estimate;
            let errs = gt.map(|(_, g)| pose_errors(&e.camera_from_object, &g));
            line.status = "ok";
            line.score = Some(e.score);
            line.hypotheses = e.hypotheses;
            line.refined = e.refined;
            line.perception_ms = out.perception_ms;
            line.p_camera_mm = Some((out.p_camera * 1000.0).to_array());
            line.mask_px = Some(out.mask_px);
            line.pose_times = Some(e.times);
            line.t_err_mm = errs.map(|(t, _)| t * 1000.0);
            line.r_err_rad = errs.map(|(_, r)| r);
            line.score_at_truth = out.truth_score;
            line.rescoring_decimated = out.rescoring_decimated;
            PairResult {
                estimate: Some(Estimate {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id,
                    score: e.score,
                    camera_from_object: e.camera_from_object,
                    time_s: time_s as f32,
                }),
                line,
            }
        }
        Err(err) => {
            line.reason = Some(format!("{err:#}"));
            PairResult {
                line,
                estimate: None,
            }
        }
    }
}

/// The files beside a results CSV: `<stem>.config.json`, written now with the resolved
/// configuration, and `<stem>.jsonl`, created empty for the per-pair lines.
pub struct Outputs {
    pub jsonl: std::io::BufWriter<std::fs::File>,
    pub jsonl_path: PathBuf,
    pub config_path: PathBuf,
}

/// Creates the folder of `out`, writes the resolved configuration beside it and opens the
/// results.jsonl.
pub fn create_outputs(out: &Path, resolved: &impl Serialize) -> anyhow::Result<Outputs> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let (jsonl_path, config_path) = (
        out.with_extension("jsonl"),
        out.with_extension("config.json"),
    );
    std::fs::write(&config_path, serde_json::to_string_pretty(resolved)? + "\n")
        .with_context(|| format!("cannot write {}", config_path.display()))?;
    let jsonl = std::io::BufWriter::new(
        std::fs::File::create(&jsonl_path)
            .with_context(|| format!("cannot create {}", jsonl_path.display()))?,
    );
    Ok(Outputs {
        jsonl,
        jsonl_path,
        config_path,
    })
}

/// BOP's time column is per image: every estimate of an image gets the sum of its pairs'
/// times (failed pairs cost time too).
fn set_image_times(estimates: &mut [Estimate], lines: &[(ImageId, f64)]) {
    let mut per_image: BTreeMap<(u32, u32), f64> = BTreeMap::new();
    for (id, t) in lines {
        *per_image.entry((id.scene_id, id.im_id)).or_default() += t;
    }
    for e in estimates {
        if let Some(t) = per_image.get(&(e.scene_id, e.im_id)) {
            e.time_s = *t as f32;
        }
    }
}

/// A batch's (image, object) pairs in order, and each object's ROI.
pub type Plan = (Vec<(ImageId, u32)>, BTreeMap<u32, RoiChoice>);

/// The pairs of a batch and each object's ROI, without estimating anything; `on_roi` hears
/// every object's choice as it is made.
pub fn plan(
    ds: &Dataset,
    opts: &EstimateOptions,
    mut on_roi: impl FnMut(u32, &RoiChoice),
) -> anyhow::Result<Plan> {
    if opts.stride == 0 {
        anyhow::bail!("--stride must be at least 1");
    }
    if opts.jobs == 0 {
        anyhow::bail!("--jobs must be at least 1");
    }
    let images = ds.images(opts.split, opts.scene)?;
    let jobs: Vec<(ImageId, u32)> = pairs(ds, &images, &opts.obj_ids)?
        .into_iter()
        .step_by(opts.stride)
        .collect();
    let mut rois: BTreeMap<u32, RoiChoice> = BTreeMap::new();
    for (_, obj) in &jobs {
        if let Entry::Vacant(slot) = rois.entry(*obj) {
            let choice =
                opts.method
                    .roi(opts.roi.as_ref(), opts.force_roi, &opts.trials, ds, *obj)?;
            on_roi(*obj, &choice);
            slot.insert(choice);
        }
    }
    Ok((jobs, rois))
}

/// Estimates every pair of the batch and writes the results CSV, results.jsonl and the
/// resolved configuration. `on_roi` hears each object's ROI choice, `on_pair` each pair done
/// (done, total).
pub fn estimate_batch(
    ds: &Dataset,
    opts: &EstimateOptions,
    on_roi: impl FnMut(u32, &RoiChoice),
    mut on_pair: impl FnMut(usize, usize),
) -> anyhow::Result<BatchSummary> {
    let (jobs, rois) = plan(ds, opts, on_roi)?;
    let mut gts: BTreeMap<(Split, u32), Option<SceneGt>> = BTreeMap::new();
    for (id, _) in &jobs {
        if let Entry::Vacant(slot) = gts.entry((id.split, id.scene_id)) {
            slot.insert(ds.scene_gt(id.split, id.scene_id)?);
        }
    }
    let render_cfg = RenderConfig::default();
    let threads = opts.jobs.min(jobs.len()).max(1);
    let resolved = ResolvedConfig {
        method: opts.method.name(),
        jobs: threads,
        estimator: &opts.estimator,
        render: render_cfg.clone(),
        rois: &rois,
    };
    let Outputs {
        mut jsonl,
        jsonl_path,
        config_path,
    } = create_outputs(&opts.out, &resolved)?;
    let shared = Shared {
        ds,
        opts,
        cfg: &opts.estimator,
        rois: &rois,
        gts: &gts,
        method: opts.method,
    };
    let mut summary = BatchSummary {
        threads,
        jsonl: jsonl_path.clone(),
        config: config_path,
        ..Default::default()
    };
    let mut estimates: Vec<Estimate> = Vec::new();
    let mut times: Vec<(ImageId, f64)> = Vec::new();
    let result = ordered_map(
        &jobs,
        threads,
        || Worker::new(&opts.stages, render_cfg.clone()),
        |worker, &(id, obj_id)| run_pair(worker, &shared, id, obj_id),
        |i, r: PairResult| {
            let PairResult { line, estimate } = r;
            let entry = summary.per_object.entry(line.obj_id).or_default();
            if line.status == "ok" {
                entry.1 += 1;
                summary.pair_ms.push(line.time_s * 1000.0);
                let ok = line
                    .t_err_mm
                    .zip(line.r_err_rad)
                    .is_some_and(|(t, r)| t <= SUCCESS_T_M * 1000.0 && r <= SUCCESS_R_RAD);
                entry.0 += ok as usize;
            } else {
                entry.2 += 1;
            }
            times.push((jobs[i].0, line.time_s));
            estimates.extend(estimate);
            serde_json::to_writer(&mut jsonl, &line)
                .and_then(|_| jsonl.write_all(b"\n").map_err(serde_json::Error::io))
                .with_context(|| format!("cannot write {}", jsonl_path.display()))?;
            on_pair(i + 1, jobs.len());
            Ok(())
        },
    );
    jsonl
        .flush()
        .with_context(|| format!("cannot write {}", jsonl_path.display()))?;
    result?;
    set_image_times(&mut estimates, &times);
    dataset::write_results_csv(&opts.out, &estimates)?;
    summary.rois = rois;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;

    #[test]
    fn image_time_is_the_sum_of_its_pairs() {
        let id = |im_id| ImageId {
            split: Split::Test,
            scene_id: 1,
            im_id,
        };
        let est = |im_id, obj_id| Estimate {
            scene_id: 1,
            im_id,
            obj_id,
            score: 1.0,
            camera_from_object: Pose::default(),
            time_s: 0.0,
        };
        let mut e = vec![est(0, 1), est(0, 2), est(1, 1)];
        set_image_times(&mut e, &[(id(0), 0.5), (id(0), 0.25), (id(1), 2.0)]);
        assert_eq!(
            e.iter().map(|e| e.time_s).collect::<Vec<_>>(),
            [0.75, 0.75, 2.0]
        );
    }
}
