//! A batch of (image, object) pairs estimated on parallel workers, in pair order: the BOP
//! results CSV, `<stem>.jsonl` (the journal, one line per pair: status, reason, stage timings,
//! the estimate, errors against scene_gt) and the resolved configuration beside it, all written
//! as pairs finish and resumed from the journal after a kill.

use super::{pose_errors, AnchorOptions, Frame, Method, PlannedPair, Worker};
use crate::dataset::{self, Dataset, Estimate, ImageId, Split};
use crate::eval::{SUCCESS_R_RAD, SUCCESS_T_M};
use crate::geometry::Pose;
use crate::pose::{self, EstimatorConfig};
use crate::render::RenderConfig;
use crate::roi::{RoiChoice, RoiParams, RoiSpec};
use crate::stages::Stages;
use anyhow::Context;
use serde::{Deserialize, Serialize};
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
        // No items, no workers (a resumed run with nothing left starts no renderer).
        for _ in 0..threads.max(1).min(items.len()) {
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

/// One of N shards of a batch (`--shard I/N`, I from 0): the images of the batch, in order,
/// dealt round-robin, so that N processes cover every pair exactly once and an image's pairs
/// (whose times make its CSV time) stay in one shard.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    /// `I/N` with 0 ≤ I < N, as `$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT` or
    /// `$JOB_COMPLETION_INDEX/N` give it.
    fn from_str(text: &str) -> Result<Shard, String> {
        let bad = || format!("--shard {text:?}: expected I/N with 0 <= I < N, e.g. 0/4");
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// The items of this shard: those whose group (an image) is dealt to it, the groups
    /// numbered in order of first appearance.
    pub fn select<T, K: PartialEq>(&self, items: Vec<T>, group: impl Fn(&T) -> K) -> Vec<T> {
        let mut ordinal = 0usize;
        let mut last: Option<K> = None;
        let mut out = Vec::new();
        for item in items {
            let g = group(&item);
            if last.as_ref().is_some_and(|l| *l != g) {
                ordinal += 1;
            }
            last = Some(g);
            if ordinal % self.count == self.index {
                out.push(item);
            }
        }
        out
    }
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
    /// Where viewpoint visibility is cached ([`Worker::view_cache`]).
    pub view_cache: Option<PathBuf>,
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
    /// The results CSV; `<stem>.jsonl` and `<stem>.config.json` go beside it.
    pub out: PathBuf,
    /// Start over even when `out` holds a run of the same configuration (else it is resumed).
    pub fresh: bool,
    /// On resume, run the pairs that failed before again (their new lines replace the old).
    pub retry_failed: bool,
    /// Only this shard of the batch's pairs.
    pub shard: Option<Shard>,
    /// Also write a Rerun recording of the pairs this run estimates (`--rerun`).
    pub rerun: Option<PathBuf>,
}

/// What a batch did, for the summary the command prints.
#[derive(Debug, Clone, Default)]
pub struct BatchSummary {
    pub rois: BTreeMap<u32, RoiChoice>,
    /// Per object: (successes against scene_gt, estimated, failed), this run and the resumed
    /// one together.
    pub per_object: BTreeMap<u32, (usize, usize, usize)>,
    /// Pairs estimated, failed, and taken from an earlier run of the same output (resumed).
    pub ok: usize,
    pub failed: usize,
    pub resumed: usize,
    /// The most common failure reasons (digits and paths folded), with their counts, most
    /// common first.
    pub reasons: Vec<(String, usize)>,
    /// Milliseconds of each pair estimated in this run.
    pub pair_ms: Vec<f64>,
    pub threads: usize,
    pub jsonl: PathBuf,
    pub config: PathBuf,
}

/// One pair's line of `<stem>.jsonl`: what it did, why it failed, how long each stage took,
/// its estimate and its errors against the ground truth. Read back on resume.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Line {
    /// The pair's number in the whole batch (before sharding), which orders merged shards.
    #[serde(default)]
    pub pair: usize,
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    /// `ok` or `failed`.
    pub status: String,
    pub reason: Option<String>,
    pub method: String,
    pub roi: Option<RoiParams>,
    pub roi_source: Option<String>,
    pub score: Option<f32>,
    /// The estimate (camera from object, metres), exactly as the CSV row holds it.
    #[serde(default)]
    pub camera_from_object: Option<Pose>,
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
    /// The terms of the estimate's final score and of the truth's.
    #[serde(default)]
    pub breakdown: Option<pose::ScoreBreakdown>,
    #[serde(default)]
    pub breakdown_at_truth: Option<pose::ScoreBreakdown>,
    /// Why the pair's ground truth could not be used (its errors are then absent).
    #[serde(default)]
    pub gt_problem: Option<String>,
    /// Set when the mesh was over the rescoring budget and the final rescoring used it
    /// decimated (`EstimatorConfig::rescore_triangles_per_px`).
    #[serde(default)]
    pub rescoring_decimated: Option<pose::Decimation>,
    /// An articulated object's estimated joint states by joint name (radians or metres).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_states: Option<crate::articulated::JointStates>,
    /// An articulated object's parts, joint errors and search (docs/dataset.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub articulated: Option<ArticulatedLine>,
    /// What went wrong beside the pair's result (a visibility cache that could not be
    /// written); the estimate itself is unaffected.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// The keypoint matches the pose stage was run from, with the final score each gave
    /// (`EstimatorConfig::keypoints`); absent with the ground-truth mask.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub keypoint_matches: Vec<super::KeypointTry>,
    /// The best final candidate in another basin than the estimate, for a rigid object
    /// (`PoseEstimate::runner_up`): how near the choice was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runner_up: Option<RunnerUp>,
}

/// The runner-up of a rigid estimate's final choice (`results.jsonl`, docs/cli.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunnerUp {
    /// Camera from object (metres), as the estimate's.
    pub camera_from_object: Pose,
    pub score: f32,
    /// The estimate's score less the runner-up's (≥ 0, score points).
    pub margin: f32,
    /// How far it is from the estimate: the rotation between the two (rad) and the distance
    /// between their translations (mm).
    pub from_estimate_rad: f32,
    pub from_estimate_mm: f32,
    /// Its errors against the ground truth, when the scene has it.
    pub t_err_mm: Option<f32>,
    pub r_err_rad: Option<f32>,
}

impl RunnerUp {
    /// The runner-up of estimate `e` (`PoseEstimate::runner_up` with `min_rad`), with its
    /// errors against `truth` when there is one.
    fn of(e: &pose::PoseEstimate, truth: Option<Pose>, min_rad: f32) -> Option<RunnerUp> {
        let (pose, score) = e.runner_up(min_rad)?;
        let (t, r) = pose_errors(&pose, &e.camera_from_object);
        let err = truth.map(|g| pose_errors(&pose, &g));
        Some(RunnerUp {
            camera_from_object: pose,
            score,
            margin: e.score - score,
            from_estimate_rad: r,
            from_estimate_mm: t * 1000.0,
            t_err_mm: err.map(|(t, _)| t * 1000.0),
            r_err_rad: err.map(|(_, r)| r),
        })
    }
}

/// The articulated part of a results line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArticulatedLine {
    /// The link the free part's pose came from.
    pub anchor: String,
    pub parts: Vec<PartLine>,
    /// Ground-truth joint states, when the scene has them.
    pub joint_states_gt: Option<crate::articulated::JointStates>,
    /// |estimate − truth| per joint, in degrees (revolute) or millimetres (prismatic).
    pub joint_errors: BTreeMap<String, f64>,
    pub score_before: f32,
    pub score: f32,
    /// The same composite score at the true pose and joint states, when the scene has them:
    /// above `score` on a failure, the joint search missed; below it, the score preferred the
    /// estimate. (The line's own `score_at_truth` is the pose stage's, on the reference model.)
    #[serde(default)]
    pub score_at_truth: Option<f32>,
    pub evaluations: usize,
    pub time_ms: f64,
}

/// One part (link) of an articulated estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartLine {
    pub link: String,
    /// The part's id in the parts CSV: 100 · obj_id + link index + 1 (links in URDF order).
    pub part_id: u32,
    pub camera_from_part: Pose,
    /// Errors against the ground truth (rotation in degrees, the part box centre's
    /// translation in millimetres, the part boxes' 3D IoU) and the rigid success rule.
    pub error: Option<crate::eval::articulated::PartError>,
}

impl Line {
    fn ok(&self) -> bool {
        self.status == "ok"
    }

    fn key(&self) -> (u32, u32, u32) {
        (self.scene_id, self.im_id, self.obj_id)
    }

    fn success(&self) -> bool {
        self.t_err_mm
            .zip(self.r_err_rad)
            .is_some_and(|(t, r)| t <= SUCCESS_T_M * 1000.0 && r <= SUCCESS_R_RAD)
    }
}

/// What decides a batch's results, written to `<stem>.config.json` before any work and
/// compared on resume (the thread count is left out: it does not change the rows).
#[derive(Serialize)]
struct ResolvedConfig<'a> {
    dataset: String,
    dataset_options: crate::dataset::DatasetOptions,
    split: Split,
    scene: Option<u32>,
    obj_ids: &'a [u32],
    stride: usize,
    stages: String,
    reference_from: Option<u32>,
    gt_rigid_mask: bool,
    method: &'static str,
    estimator: &'a EstimatorConfig,
    render: RenderConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
    /// This shard's pairs, the whole batch's, and the shard (`None`: the whole batch).
    pairs: usize,
    batch_pairs: usize,
    shard: Option<Shard>,
}

/// Everything a pair needs besides the worker, shared read-only by all threads.
struct Shared<'a> {
    ds: &'a Dataset,
    opts: &'a EstimateOptions,
    cfg: &'a EstimatorConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
    method: Method,
}

/// One pair's line and, for a recording, its refined hypotheses best first.
fn run_pair(worker: &mut Worker, sh: &Shared<'_>, pair: &PlannedPair) -> (Line, Vec<(Pose, f32)>) {
    let started = Instant::now();
    let (id, obj_id) = (pair.id, pair.obj_id);
    let choice = sh.rois.get(&obj_id);
    let mut line = Line {
        pair: pair.pair,
        scene_id: id.scene_id,
        im_id: id.im_id,
        obj_id,
        status: "failed".into(),
        reason: None,
        method: sh.method.name().into(),
        roi: choice.map(|c| c.roi),
        roi_source: choice.map(|c| c.source.clone()),
        score: None,
        camera_from_object: None,
        hypotheses: 0,
        refined: 0,
        perception_ms: 0.0,
        p_camera_mm: None,
        mask_px: None,
        pose_times: None,
        time_s: 0.0,
        t_err_mm: None,
        r_err_rad: None,
        score_at_truth: None,
        breakdown: None,
        breakdown_at_truth: None,
        gt_problem: pair.truth.problem().map(str::to_string),
        rescoring_decimated: None,
        joint_states: None,
        articulated: None,
        warnings: Vec::new(),
        keypoint_matches: Vec::new(),
        runner_up: None,
    };
    let result = match (&pair.fails, choice) {
        (Some(why), _) => Err(anyhow::anyhow!("{why}")),
        (None, None) => Err(anyhow::anyhow!("object {obj_id} has no ROI")),
        (None, Some(choice)) => {
            let opts = AnchorOptions {
                method: sh.method,
                gt_rigid_mask: sh.opts.gt_rigid_mask.then_some(pair.truth.index()),
                reference_from: sh.opts.reference_from,
                truth: pair.truth.pose(),
            };
            Frame::read(sh.ds, id).and_then(|img| {
                let out = worker.estimate(sh.ds, &img, obj_id, choice, sh.cfg, opts)?;
                // An articulated estimate's truth, scored as the joint search scores.
                let truth = match (&out.joints, pair.truth.pose(), pair.truth.joint_states()) {
                    (Some(_), Some(pose), Some(states)) => worker.joint_score_at_truth(
                        &img,
                        obj_id,
                        sh.cfg,
                        &out.estimate.camera_from_object,
                        &pose,
                        states,
                    ),
                    _ => Ok(None),
                };
                Ok((out, truth))
            })
        }
    };
    line.time_s = started.elapsed().as_secs_f64();
    line.warnings = worker.take_warnings();
    let mut hypotheses = Vec::new();
    match result {
        Ok((out, joint_truth)) => {
            if sh.opts.rerun.is_some() {
                hypotheses = out.estimate.candidates.clone();
                hypotheses.sort_by(|a, b| b.1.total_cmp(&a.1));
                hypotheses.truncate(crate::record::RECORDED_HYPOTHESES);
            }
            let e = &out.estimate;
            let camera_from_object = out
                .joints
                .as_ref()
                .map_or(e.camera_from_object, |(_, j)| j.camera_from_object);
            let errs = pair
                .truth
                .pose()
                .map(|g| pose_errors(&camera_from_object, &g));
            if let Some((anchor, joints)) = &out.joints {
                match articulated_line(worker, sh.ds, pair, *anchor, joints) {
                    Ok((states, mut a)) => {
                        match joint_truth {
                            Ok(s) => a.score_at_truth = s,
                            Err(err) => line.gt_problem = Some(format!("{err:#}")),
                        }
                        line.joint_states = Some(states);
                        line.articulated = Some(a);
                    }
                    Err(err) => line.gt_problem = Some(format!("{err:#}")),
                }
            }
            line.status = "ok".into();
            line.score = Some(e.score);
            line.camera_from_object = Some(camera_from_object);
            line.hypotheses = e.hypotheses;
            line.refined = e.refined;
            line.perception_ms = out.perception_ms;
            line.p_camera_mm = Some((out.p_camera * 1000.0).to_array());
            line.mask_px = Some(out.mask_px);
            line.keypoint_matches = out.keypoints.clone();
            line.pose_times = Some(e.times);
            line.t_err_mm = errs.map(|(t, _)| t * 1000.0);
            line.r_err_rad = errs.map(|(_, r)| r);
            line.score_at_truth = out.truth_score.map(|b| b.score);
            line.breakdown = Some(e.breakdown);
            line.breakdown_at_truth = out.truth_score;
            line.rescoring_decimated = out.rescoring_decimated;
            if out.joints.is_none() {
                line.runner_up = RunnerUp::of(e, pair.truth.pose(), sh.cfg.keep_min_separation_rad);
            }
        }
        Err(err) => line.reason = Some(format!("{err:#}")),
    }
    (line, hypotheses)
}

/// An articulated estimate's joint states and its line: every part's pose, and with the
/// scene's ground truth (pose and joint states) every part's and joint's error.
fn articulated_line(
    worker: &mut Worker,
    ds: &Dataset,
    pair: &PlannedPair,
    anchor: usize,
    est: &crate::pose::joints::JointEstimate,
) -> anyhow::Result<(crate::articulated::JointStates, ArticulatedLine)> {
    let object = worker
        .articulated(ds, pair.obj_id)?
        .context("the object's URDF is gone")?;
    let model = &object.model;
    let gt_states = pair.truth.joint_states();
    let gt = match (pair.truth.pose(), gt_states) {
        (Some(pose), Some(states)) => {
            let q = model.state_vector(states)?;
            let links: Vec<Pose> = model
                .object_from_links(&q)
                .iter()
                .map(|p| pose.compose(p))
                .collect();
            Some((q, links))
        }
        _ => None,
    };
    let parts = model
        .links
        .iter()
        .enumerate()
        .map(|(l, link)| {
            let b = link.mesh.bounds();
            PartLine {
                link: link.name.clone(),
                part_id: 100 * pair.obj_id + l as u32 + 1,
                camera_from_part: est.camera_from_links[l],
                error: gt.as_ref().map(|(_, g)| {
                    crate::eval::articulated::part_error(
                        &est.camera_from_links[l],
                        &g[l],
                        b.center(),
                        b.size * 0.5,
                    )
                }),
            }
        })
        .collect();
    let joint_errors = match &gt {
        Some((q, _)) => model
            .movable_joints()
            .into_iter()
            .map(|j| {
                let joint = &model.joints[j];
                let err = crate::eval::articulated::joint_error(joint.kind, est.q[j], q[j]);
                (joint.name.clone(), err)
            })
            .collect(),
        None => BTreeMap::new(),
    };
    Ok((
        model.named_states(&est.q),
        ArticulatedLine {
            anchor: model.links[anchor].name.clone(),
            parts,
            joint_states_gt: gt_states.cloned(),
            joint_errors,
            score_before: est.score_before,
            score: est.score,
            score_at_truth: None,
            evaluations: est.evaluations,
            time_ms: est.time_ms,
        },
    ))
}

/// The files beside a results CSV: `<stem>.config.json`, written now with the resolved
/// configuration, and `<stem>.jsonl`, created empty for the per-pair lines.
pub struct Outputs {
    pub jsonl: std::io::BufWriter<std::fs::File>,
    pub jsonl_path: PathBuf,
    pub config_path: PathBuf,
}

/// Refuses an output path that cannot be a results file (a folder, a path under a file)
/// before any work, and creates its folder.
pub fn check_out_path(out: &Path) -> anyhow::Result<()> {
    if out.is_dir() {
        anyhow::bail!(
            "--out {} is a folder; give the results CSV's file name (e.g. {})",
            out.display(),
            out.join("results.csv").display()
        );
    }
    if out.file_name().is_none() {
        anyhow::bail!("--out {} has no file name", out.display());
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("--out: cannot create the folder {}", parent.display()))?;
    }
    Ok(())
}

/// Creates the folder of `out`, writes the resolved configuration beside it and opens the
/// results.jsonl.
pub fn create_outputs(out: &Path, resolved: &impl Serialize) -> anyhow::Result<Outputs> {
    check_out_path(out)?;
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

/// A batch's pairs in order, and the ROI of each object that has a model.
pub type Plan = (Vec<PlannedPair>, BTreeMap<u32, RoiChoice>);

/// The pairs of a batch and each object's ROI, without estimating anything; `on_roi` hears
/// every object's choice as it is made. A batch with no pairs is an error that says why.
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
    let known: Vec<String> = ds.models().keys().map(u32::to_string).collect();
    for obj in &opts.obj_ids {
        if !ds.models().contains_key(obj) {
            anyhow::bail!(
                "--obj-id {obj}: no such object in {} (objects: {})",
                dataset::models_info_path(&ds.root).display(),
                known.join(", ")
            );
        }
    }
    let images = ds.images(opts.split, opts.scene)?;
    let where_ = match opts.scene {
        Some(s) => format!("scene {s} of the {} split", opts.split.dir_name()),
        None => format!("the {} split", opts.split.dir_name()),
    };
    if images.is_empty() {
        anyhow::bail!(
            "no images in {where_} of {} (no scene_camera.json entries or rgb/ files)",
            ds.root.display()
        );
    }
    let all = super::plan_pairs(ds, &images, &opts.obj_ids)?;
    if all.is_empty() {
        if opts.obj_ids.is_empty() {
            anyhow::bail!(
                "no (image, object) pairs in {where_} of {}: no image's scene_gt.json names an \
                 object",
                ds.root.display()
            );
        }
        anyhow::bail!(
            "object(s) {} are in no image's ground truth in {where_} of {}",
            opts.obj_ids
                .iter()
                .map(u32::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            ds.root.display()
        );
    }
    let mut jobs: Vec<PlannedPair> = all.into_iter().step_by(opts.stride).collect();
    for (n, pair) in jobs.iter_mut().enumerate() {
        pair.pair = n;
    }
    let mut rois: BTreeMap<u32, RoiChoice> = BTreeMap::new();
    for pair in &jobs {
        if !ds.models().contains_key(&pair.obj_id) {
            continue;
        }
        if let Entry::Vacant(slot) = rois.entry(pair.obj_id) {
            let choice = opts.method.roi(
                opts.roi.as_ref(),
                opts.force_roi,
                &opts.trials,
                ds,
                pair.obj_id,
            )?;
            on_roi(pair.obj_id, &choice);
            slot.insert(choice);
        }
    }
    Ok((jobs, rois))
}

/// The output files of one batch, appended as pairs finish: `<stem>.jsonl` (the journal: one
/// line per finished pair, in the order they finish) and the results CSV (an image's rows once
/// all its pairs are done, since BOP's time column is the image's; put back in pair order at the
/// end). Both are flushed and synced per write, so a run killed at any moment leaves a journal
/// that a resume replays.
struct Journal {
    jsonl: std::fs::File,
    jsonl_path: PathBuf,
    csv: std::fs::File,
    csv_path: PathBuf,
    /// Each pair's image: the range of pair indices that share it (pairs are grouped by image).
    images: Vec<std::ops::Range<usize>>,
}

/// The lines of finished pairs by pair index.
type Done = BTreeMap<usize, Line>;

impl Journal {
    /// Opens the outputs of `opts.out` for `config`: a fresh run writes the config and empty
    /// files; a run whose config file matches resumes, returning the pairs already done (every
    /// journal line must be one of `planned`'s pairs; the last line for a pair counts). With
    /// `retry_failed`, failed lines are dropped so that their pairs run again. A mismatch is an
    /// error naming the file.
    fn open(
        out: &Path,
        config: &serde_json::Value,
        planned: &[PlannedPair],
        fresh: bool,
        retry_failed: bool,
    ) -> anyhow::Result<(Journal, Done)> {
        check_out_path(out)?;
        let jsonl_path = out.with_extension("jsonl");
        let config_path = out.with_extension("config.json");
        let text = serde_json::to_string_pretty(config)? + "\n";
        let previous = match std::fs::read_to_string(&config_path) {
            Ok(t) => Some(t),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => {
                return Err(e).with_context(|| format!("cannot read {}", config_path.display()))
            }
        };
        let resume = match previous {
            _ if fresh => false,
            Some(prev) => {
                let prev: serde_json::Value = serde_json::from_str(&prev).with_context(|| {
                    format!(
                        "{} is not a results configuration; pass --fresh to start over",
                        config_path.display()
                    )
                })?;
                if &prev != config {
                    anyhow::bail!(
                        "{} holds a run with another configuration ({}); pass --fresh to \
                         replace it, or choose another --out",
                        config_path.display(),
                        name_differences(&prev, config)
                    );
                }
                true
            }
            None if out.exists() || jsonl_path.exists() => anyhow::bail!(
                "{} exists without its {}; pass --fresh to replace it, or choose another --out",
                out.display(),
                config_path.display()
            ),
            None => false,
        };
        let index: BTreeMap<(u32, u32, u32), usize> = planned
            .iter()
            .enumerate()
            .map(|(i, p)| ((p.id.scene_id, p.id.im_id, p.obj_id), i))
            .collect();
        let mut done = Done::new();
        if resume {
            for (n, line) in read_journal(&jsonl_path)?.into_iter().enumerate() {
                let Some(&i) = index.get(&line.key()) else {
                    anyhow::bail!(
                        "{} line {}: pair (scene {}, image {}, object {}) is not one of this \
                         batch's (the dataset changed?); pass --fresh to start over",
                        jsonl_path.display(),
                        n + 1,
                        line.scene_id,
                        line.im_id,
                        line.obj_id
                    );
                };
                if retry_failed && !line.ok() {
                    done.remove(&i);
                } else {
                    done.insert(i, line);
                }
            }
        } else {
            crate::files::write_atomic(&config_path, text.as_bytes())
                .with_context(|| format!("cannot write {}", config_path.display()))?;
        }
        let mut images = Vec::with_capacity(planned.len());
        let mut start = 0;
        for i in 0..planned.len() {
            if i + 1 == planned.len() || planned[i + 1].id != planned[i].id {
                images.extend(std::iter::repeat_n(start..i + 1, i + 1 - start));
                start = i + 1;
            }
        }
        // The journal is rewritten with exactly the lines kept (a torn last line, retried
        // failures and superseded lines are dropped), in pair order.
        let mut jsonl_text = String::new();
        for line in done.values() {
            jsonl_text += &serde_json::to_string(line)?;
            jsonl_text.push('\n');
        }
        crate::files::write_atomic(&jsonl_path, jsonl_text.as_bytes())
            .with_context(|| format!("cannot write {}", jsonl_path.display()))?;
        let append = |p: &Path| {
            std::fs::OpenOptions::new()
                .append(true)
                .open(p)
                .with_context(|| format!("cannot open {}", p.display()))
        };
        write_csv(out, &images, &done)?;
        let journal = Journal {
            jsonl: append(&jsonl_path)?,
            jsonl_path,
            csv: append(out)?,
            csv_path: out.to_path_buf(),
            images,
        };
        Ok((journal, done))
    }

    /// Records pair `k`'s line, and its image's rows once the image is complete.
    fn finish(&mut self, k: usize, line: Line, done: &mut Done) -> anyhow::Result<()> {
        let text = serde_json::to_string(&line)? + "\n";
        self.jsonl
            .write_all(text.as_bytes())
            .and_then(|_| self.jsonl.sync_data())
            .with_context(|| format!("cannot write {}", self.jsonl_path.display()))?;
        done.insert(k, line);
        let range = self.images[k].clone();
        if range.clone().all(|j| done.contains_key(&j)) {
            let lines: Vec<Line> = range.map(|j| done[&j].clone()).collect();
            let rows = image_rows(&lines, &self.csv_path)?;
            self.csv
                .write_all(rows.as_bytes())
                .and_then(|_| self.csv.sync_data())
                .with_context(|| format!("cannot write {}", self.csv_path.display()))?;
        }
        Ok(())
    }
}

/// Writes the results CSV afresh (atomically): the rows of every image whose pairs are all
/// done, in pair order. `images` gives each pair's image as the range of pairs sharing it.
fn write_csv(path: &Path, images: &[std::ops::Range<usize>], done: &Done) -> anyhow::Result<()> {
    let mut text = String::from(dataset::RESULTS_HEADER);
    text.push('\n');
    let mut i = 0;
    while i < images.len() {
        let range = images[i].clone();
        if range.clone().all(|j| done.contains_key(&j)) {
            let lines: Vec<Line> = range.clone().map(|j| done[&j].clone()).collect();
            text += &image_rows(&lines, path)?;
        }
        i = range.end;
    }
    crate::files::write_atomic(path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// `<stem>_parts.csv` beside the results CSV when any pair is of an articulated object: one
/// BOP row per part, its `obj_id` the part id (100 · obj_id + link index + 1), written afresh
/// from the journal's lines (so a resumed run writes it whole).
pub fn parts_csv_path(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map_or("results".into(), |s| s.to_string_lossy());
    out.with_file_name(format!("{stem}_parts.csv"))
}

fn write_parts_csv(out: &Path, done: &Done) -> anyhow::Result<()> {
    let path = parts_csv_path(out);
    let mut estimates = Vec::new();
    for line in done.values() {
        let (Some(a), Some(score)) = (&line.articulated, line.score) else {
            continue;
        };
        for part in &a.parts {
            estimates.push(Estimate {
                scene_id: line.scene_id,
                im_id: line.im_id,
                obj_id: part.part_id,
                score,
                camera_from_object: part.camera_from_part,
                time_s: line.time_s as f32,
            });
        }
    }
    if estimates.is_empty() {
        return Ok(());
    }
    let text = format!(
        "{}\n{}",
        dataset::RESULTS_HEADER,
        dataset::results_csv_rows(&path, &estimates)?
    );
    crate::files::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The CSV rows of one image's pairs (its estimated ones), each with the image's time: BOP's
/// time column is per image, the sum of its pairs' times (failed pairs cost time too).
fn image_rows(lines: &[Line], path: &Path) -> anyhow::Result<String> {
    let time_s: f64 = lines.iter().map(|l| l.time_s).sum();
    let estimates: Vec<Estimate> = lines
        .iter()
        .filter_map(|l| {
            Some(Estimate {
                scene_id: l.scene_id,
                im_id: l.im_id,
                obj_id: l.obj_id,
                score: l.score?,
                camera_from_object: l.camera_from_object?,
                time_s: time_s as f32,
            })
        })
        .collect();
    Ok(dataset::results_csv_rows(path, &estimates)?)
}

/// The lines of a journal; a last line cut off by a kill (no newline, or not JSON) is dropped,
/// any other unreadable line is an error naming it.
fn read_journal(path: &Path) -> anyhow::Result<Vec<Line>> {
    let lines = complete_lines(path)?;
    let mut out = Vec::new();
    for (i, raw) in lines.iter().enumerate() {
        let line: Line = serde_json::from_str(raw).with_context(|| {
            format!(
                "{} line {}: not a results line; pass --fresh to start over",
                path.display(),
                i + 1
            )
        })?;
        out.push(line);
    }
    Ok(out)
}

/// The paths of the fields where two JSON values differ (`estimator.icp_iterations`), in key
/// order.
fn differences(a: &serde_json::Value, b: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for key in keys {
                let here = if at.is_empty() {
                    key.clone()
                } else {
                    format!("{at}.{key}")
                };
                match (x.get(key), y.get(key)) {
                    (Some(va), Some(vb)) => differences(va, vb, &here, out),
                    _ => out.push(here),
                }
            }
        }
        _ if a != b => out.push(at.to_string()),
        _ => {}
    }
}

/// The differing fields, named for a message: up to three, then how many more.
fn name_differences(a: &serde_json::Value, b: &serde_json::Value) -> String {
    let mut all = Vec::new();
    differences(a, b, "", &mut all);
    let mut text = all
        .iter()
        .take(3)
        .map(|d| format!("`{d}`"))
        .collect::<Vec<_>>()
        .join(", ");
    if all.len() > 3 {
        text += &format!(" and {} more", all.len() - 3);
    }
    text + if all.len() == 1 {
        " differs"
    } else {
        " differ"
    }
}

/// A failure reason with its specifics folded (numbers to `#`, paths dropped), so that the same
/// failure on many images counts as one reason.
pub fn reason_kind(reason: &str) -> String {
    let mut out = String::new();
    for word in reason.split(' ') {
        if !out.is_empty() {
            out.push(' ');
        }
        if word.contains('/') {
            out.push('…');
            continue;
        }
        let mut last_digit = false;
        for c in word.chars() {
            if c.is_ascii_digit() {
                if !last_digit {
                    out.push('#');
                }
                last_digit = true;
            } else {
                out.push(c);
                last_digit = false;
            }
        }
    }
    out
}

/// Estimates every pair of the batch, appending each pair's line to `<stem>.jsonl` and each
/// image's rows to the results CSV as they finish (pair order whatever the thread count), and
/// resumes a killed run of the same configuration. `on_roi` hears each object's ROI choice,
/// `on_pair` each pair done (done, total, its line; no line for the count a resumed run starts
/// from).
pub fn estimate_batch(
    ds: &Dataset,
    opts: &EstimateOptions,
    on_roi: impl FnMut(u32, &RoiChoice),
    mut on_pair: impl FnMut(usize, usize, Option<&Line>),
) -> anyhow::Result<BatchSummary> {
    check_out_path(&opts.out)?;
    let mut recorder = match &opts.rerun {
        Some(path) => Some(crate::record::Recorder::create(path, "partpose estimate")?),
        None => None,
    };
    let (all, rois) = plan(ds, opts, on_roi)?;
    let batch_pairs = all.len();
    let jobs = match opts.shard {
        Some(shard) => shard.select(all, |p| p.id),
        None => all,
    };
    let render_cfg = RenderConfig::default();
    let resolved = ResolvedConfig {
        dataset: ds.root.display().to_string(),
        dataset_options: ds.options,
        split: opts.split,
        scene: opts.scene,
        obj_ids: &opts.obj_ids,
        stride: opts.stride,
        stages: format!("{:?}", opts.stages),
        reference_from: opts.reference_from,
        gt_rigid_mask: opts.gt_rigid_mask,
        method: opts.method.name(),
        estimator: &opts.estimator,
        render: render_cfg.clone(),
        rois: &rois,
        pairs: jobs.len(),
        batch_pairs,
        shard: opts.shard,
    };
    let config = serde_json::to_value(&resolved)?;
    let (mut journal, mut done) =
        Journal::open(&opts.out, &config, &jobs, opts.fresh, opts.retry_failed)?;
    let resumed = done.len();
    let todo: Vec<usize> = (0..jobs.len()).filter(|i| !done.contains_key(i)).collect();
    let threads = opts.jobs.min(todo.len()).max(1);
    let shared = Shared {
        ds,
        opts,
        cfg: &opts.estimator,
        rois: &rois,
        method: opts.method,
    };
    let mut pair_ms = Vec::new();
    // The recording's `image` timeline: each image's place in this batch.
    let mut sequence: BTreeMap<ImageId, i64> = BTreeMap::new();
    for p in &jobs {
        let next = sequence.len() as i64;
        sequence.entry(p.id).or_insert(next);
    }
    on_pair(resumed, jobs.len(), None);
    ordered_map(
        &todo,
        threads,
        || {
            Worker::new(&opts.stages, render_cfg.clone())
                .map(|w| w.with_view_cache(opts.view_cache.clone()))
        },
        |worker, &k| run_pair(worker, &shared, &jobs[k]),
        |i, (line, hypotheses): (Line, Vec<(Pose, f32)>)| {
            if line.ok() {
                pair_ms.push(line.time_s * 1000.0);
            }
            if let Some(rec) = recorder.as_mut() {
                let p = &jobs[todo[i]];
                let record = crate::record::PairRecord {
                    sequence: sequence[&p.id],
                    obj_id: p.obj_id,
                    estimate: line.camera_from_object,
                    score: line.score,
                    reason: line.reason.as_deref(),
                    truth: p.truth.pose(),
                    roi: line.roi,
                    hypotheses: &hypotheses,
                    t_err_mm: line.t_err_mm,
                    r_err_rad: line.r_err_rad,
                    note: None,
                };
                rec.log_pair(ds, p.id, &record)?;
            }
            on_pair(resumed + i + 1, jobs.len(), Some(&line));
            journal.finish(todo[i], line, &mut done)?;
            Ok(())
        },
    )?;
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    // Rows were appended as images completed; a resumed run's may be out of pair order.
    write_csv(&opts.out, &journal.images, &done)?;
    write_parts_csv(&opts.out, &done)?;
    let mut summary = BatchSummary {
        threads,
        jsonl: journal.jsonl_path.clone(),
        config: opts.out.with_extension("config.json"),
        resumed,
        pair_ms,
        ..Default::default()
    };
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    for line in done.values() {
        let entry = summary.per_object.entry(line.obj_id).or_default();
        if line.ok() {
            summary.ok += 1;
            entry.1 += 1;
            entry.0 += line.success() as usize;
        } else {
            summary.failed += 1;
            entry.2 += 1;
            *reasons
                .entry(reason_kind(
                    line.reason.as_deref().unwrap_or("no reason recorded"),
                ))
                .or_default() += 1;
        }
    }
    let mut reasons: Vec<(String, usize)> = reasons.into_iter().collect();
    reasons.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    summary.reasons = reasons;
    summary.rois = rois;
    Ok(summary)
}

/// What `merge_shards` joined.
#[derive(Debug, Clone, Default)]
pub struct MergeSummary {
    pub shards: usize,
    pub pairs: usize,
    pub ok: usize,
    pub failed: usize,
}

/// One shard's outputs as `merge_shards` reads them: its journal's lines as JSON by pair
/// number (an `estimate` line or a `track` line).
struct ShardOutput {
    csv: PathBuf,
    config: serde_json::Value,
    shard: Option<Shard>,
    pairs: usize,
    batch_pairs: usize,
    lines: BTreeMap<usize, serde_json::Value>,
}

fn read_shard(csv: &Path) -> anyhow::Result<ShardOutput> {
    let config_path = csv.with_extension("config.json");
    let text = std::fs::read_to_string(&config_path).with_context(|| {
        format!(
            "cannot read {} (every shard's CSV needs its config beside it)",
            config_path.display()
        )
    })?;
    let config: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a results configuration", config_path.display()))?;
    let field = |key: &str| -> anyhow::Result<usize> {
        config[key].as_u64().map(|v| v as usize).with_context(|| {
            format!(
                "{}: no `{key}` (written by an older partpose? re-run the shard)",
                config_path.display()
            )
        })
    };
    let (pairs, batch_pairs) = (field("pairs")?, field("batch_pairs")?);
    let shard: Option<Shard> = serde_json::from_value(config["shard"].clone())
        .with_context(|| format!("{}: `shard` is not I/N", config_path.display()))?;
    let mut lines = BTreeMap::new();
    let jsonl = csv.with_extension("jsonl");
    for (i, raw) in complete_lines(&jsonl)?.iter().enumerate() {
        let line: serde_json::Value = serde_json::from_str(raw)
            .ok()
            .filter(|l: &serde_json::Value| l["pair"].is_u64())
            .with_context(|| {
                format!(
                    "{} line {}: not a results line with a `pair` number",
                    jsonl.display(),
                    i + 1
                )
            })?;
        lines.insert(line["pair"].as_u64().unwrap_or_default() as usize, line);
    }
    Ok(ShardOutput {
        csv: csv.to_path_buf(),
        config,
        shard,
        pairs,
        batch_pairs,
        lines,
    })
}

/// The complete lines of a journal (a last line cut off by a kill, without its newline, is
/// left out); none when the file does not exist.
fn complete_lines(path: &Path) -> anyhow::Result<Vec<String>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    Ok(complete.lines().map(str::to_string).collect())
}

/// Joins the outputs of a sharded batch (`estimate --shard I/N` for every I) into one CSV,
/// JSONL and config, in the batch's pair order, after checking that the shards are of one
/// batch (the same configuration but for the shard and the dataset's path), that every shard is
/// there once and complete, and that no pair is in two shards; each problem is an error naming
/// the shards and pairs concerned. The joined CSV is the one a single process writes (the time
/// column aside).
pub fn merge_shards(inputs: &[PathBuf], out: &Path) -> anyhow::Result<MergeSummary> {
    if inputs.is_empty() {
        anyhow::bail!("merge: no shard CSVs given");
    }
    check_out_path(out)?;
    if inputs.iter().any(|i| i == out) {
        anyhow::bail!("merge: --out {} is one of the shards", out.display());
    }
    let shards: Vec<ShardOutput> = inputs
        .iter()
        .map(|p| read_shard(p))
        .collect::<anyhow::Result<_>>()?;
    let comparable = |c: &serde_json::Value| {
        let mut c = c.clone();
        if let Some(m) = c.as_object_mut() {
            for key in ["dataset", "shard", "pairs"] {
                m.remove(key);
            }
        }
        c
    };
    let first = comparable(&shards[0].config);
    for s in &shards[1..] {
        let c = comparable(&s.config);
        if c != first {
            anyhow::bail!(
                "{} is not a shard of the same batch as {} ({})",
                s.csv.display(),
                shards[0].csv.display(),
                name_differences(&first, &c)
            );
        }
    }
    let count = shards[0].shard.map_or(1, |s| s.count);
    let mut by_index: BTreeMap<usize, &ShardOutput> = BTreeMap::new();
    for s in &shards {
        let shard = s.shard.unwrap_or(Shard { index: 0, count: 1 });
        if shard.count != count {
            anyhow::bail!(
                "{} is shard {shard}, {} is of {count} shards",
                s.csv.display(),
                shards[0].csv.display()
            );
        }
        if let Some(other) = by_index.insert(shard.index, s) {
            anyhow::bail!(
                "shard {shard} is given twice: {} and {}",
                other.csv.display(),
                s.csv.display()
            );
        }
    }
    let missing: Vec<String> = (0..count)
        .filter(|i| !by_index.contains_key(i))
        .map(|i| format!("{i}/{count}"))
        .collect();
    if !missing.is_empty() {
        anyhow::bail!("shard(s) {} missing", missing.join(", "));
    }
    let mut merged: BTreeMap<usize, serde_json::Value> = BTreeMap::new();
    for s in by_index.values() {
        if s.lines.len() != s.pairs {
            anyhow::bail!(
                "{} is incomplete: {} of its {} pairs are done (resume it with the same command)",
                s.csv.display(),
                s.lines.len(),
                s.pairs
            );
        }
        for (pair, line) in &s.lines {
            if let Some(other) = merged.insert(*pair, line.clone()) {
                let in_other = by_index
                    .values()
                    .find(|o| o.csv != s.csv && o.lines.contains_key(pair))
                    .map_or(String::new(), |o| o.csv.display().to_string());
                anyhow::bail!(
                    "pair {pair} (scene {}, image {}, object {}) is in two shards: {} and {}",
                    other["scene_id"],
                    other["im_id"],
                    other["obj_id"],
                    in_other,
                    s.csv.display()
                );
            }
        }
    }
    let batch_pairs = shards[0].batch_pairs;
    if merged.len() != batch_pairs {
        let absent: Vec<String> = (0..batch_pairs)
            .filter(|p| !merged.contains_key(p))
            .take(5)
            .map(|p| p.to_string())
            .collect();
        anyhow::bail!(
            "the shards hold {} of the batch's {batch_pairs} pairs (missing pair numbers: {}…)",
            merged.len(),
            absent.join(", ")
        );
    }
    // The joined files: config without the shard, journal and CSV in pair order.
    let mut config = shards[0].config.clone();
    let is_track = config.get("track").is_some();
    if let Some(m) = config.as_object_mut() {
        m.insert("shard".into(), serde_json::Value::Null);
        m.insert("pairs".into(), batch_pairs.into());
    }
    crate::files::write_atomic(
        &out.with_extension("config.json"),
        (serde_json::to_string_pretty(&config)? + "\n").as_bytes(),
    )?;
    let mut jsonl = String::new();
    for line in merged.values() {
        jsonl += &serde_json::to_string(line)?;
        jsonl.push('\n');
    }
    let csv = if is_track {
        // A track's rows are one per image with a pose, in the images' (pairs') order.
        let order: BTreeMap<(u64, u64), usize> = merged
            .iter()
            .map(|(pair, l)| {
                let id = (
                    l["scene_id"].as_u64().unwrap_or_default(),
                    l["im_id"].as_u64().unwrap_or_default(),
                );
                (id, *pair)
            })
            .collect();
        // The shards' rows are copied as written (read back and rewritten, a float could
        // change in its last digit); each is checked to be a results row first.
        let mut rows: Vec<(Option<usize>, String)> = Vec::new();
        for s in by_index.values() {
            dataset::read_results_csv(&s.csv)?;
            let text = std::fs::read_to_string(&s.csv)
                .with_context(|| format!("cannot read {}", s.csv.display()))?;
            for row in text.lines().skip(1).filter(|r| !r.trim().is_empty()) {
                let mut cols = row.split(',').map(|c| c.trim().parse::<u64>().ok());
                let id = cols.next().flatten().zip(cols.next().flatten());
                rows.push((
                    id.and_then(|id| order.get(&id).copied()),
                    format!("{row}\n"),
                ));
            }
        }
        rows.sort_by_key(|(pair, _)| *pair);
        rows.into_iter().map(|(_, r)| r).collect()
    } else {
        let lines: Vec<Line> = merged
            .iter()
            .map(|(pair, l)| {
                serde_json::from_value(l.clone())
                    .with_context(|| format!("pair {pair}: not an estimate's results line"))
            })
            .collect::<anyhow::Result<_>>()?;
        let mut csv = String::new();
        let mut start = 0;
        while start < lines.len() {
            let image = (lines[start].scene_id, lines[start].im_id);
            let end = (start..lines.len())
                .find(|&j| (lines[j].scene_id, lines[j].im_id) != image)
                .unwrap_or(lines.len());
            csv += &image_rows(&lines[start..end], out)?;
            start = end;
        }
        csv
    };
    let csv = format!("{}\n{csv}", dataset::RESULTS_HEADER);
    crate::files::write_atomic(&out.with_extension("jsonl"), jsonl.as_bytes())?;
    crate::files::write_atomic(out, csv.as_bytes())?;
    let ok = merged.values().filter(|l| l["status"] == "ok").count();
    Ok(MergeSummary {
        shards: count,
        pairs: merged.len(),
        ok,
        failed: merged.len() - ok,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_deal_whole_groups_round_robin_and_cover_everything_once() {
        let items: Vec<(u32, u32)> = vec![(1, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 1), (3, 0)];
        let shard = |text: &str| text.parse::<Shard>().unwrap();
        let parts: Vec<Vec<(u32, u32)>> = (0..3)
            .map(|i| shard(&format!("{i}/3")).select(items.clone(), |x| x.0 * 10 + x.1))
            .collect();
        assert_eq!(parts[0], vec![(1, 0), (1, 0), (2, 1), (2, 1)]);
        assert_eq!(parts[1], vec![(1, 1), (3, 0)]);
        assert_eq!(parts[2], vec![(2, 0)]);
        assert_eq!(parts.iter().map(Vec::len).sum::<usize>(), items.len());
        for bad in ["3/3", "1", "a/2", "0/0"] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains("expected I/N"), "{e}");
        }
    }

    #[test]
    fn reasons_fold_numbers_and_paths() {
        assert_eq!(
            reason_kind("field `12.depth_scale`: missing: /data/test/000001/scene_camera.json"),
            "field `#.depth_scale`: missing: …"
        );
        assert_eq!(reason_kind("image 3 has 0.5 m"), "image # has #.# m");
    }

    #[test]
    fn differences_are_named_by_their_paths() {
        let a = serde_json::json!({"estimator": {"icp": 3, "x": 1}, "m": "a", "s": 1});
        let b = serde_json::json!({"estimator": {"icp": 4, "x": 1}, "m": "a", "s": 2});
        assert_eq!(name_differences(&a, &b), "`estimator.icp`, `s` differ");
    }
}
