//! `partpose estimate`: the full pipeline on every (image, object) of a split, written as a BOP
//! results CSV plus `results.jsonl` (one line per pair: status, reason, stage timings) and the
//! resolved configuration beside it.
//!
//! Also owns the per-thread [`Worker`] (renderer, stage models, caches) and the ROI choice that
//! `track` and `bench estimate` share.

use super::perceive::jobs_for;
use super::render::parse_split;
use super::stages::StageArgs;
use crate::dataset::{self, Dataset, DepthImage, Estimate, GtInstance, ImageId, MaskKind, Split};
use crate::features::FeatureExtractor;
use crate::geometry::{rotation_error_rad, Intrinsics, Pose};
use crate::mesh::Mesh;
use crate::perception::{self, Observation, PerceptionConfig, Reference};
use crate::pose::{self, Anchor, EstimatorConfig, ObjectModel, RoiFile, RoiParams};
use crate::render::{RenderConfig, Renderer};
use crate::segment::{MaskChoice, Segmenter};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::btree_map::Entry;
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Success thresholds of the PartPose paper (docs/dataset.md), for the summary line.
pub(super) const SUCCESS_T_M: f32 = 0.030;
pub(super) const SUCCESS_R_RAD: f32 = 0.3;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (BOP layout).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test", value_parser = parse_split)]
    split: Split,
    #[arg(long)]
    obj_id: Option<u32>,
    #[arg(long)]
    scene: Option<u32>,
    /// ROI parameters: a roi.json file, `mx,my,mz,md`, or `demo-rigid` (the rigid-part box
    /// from the dataset's models/rigid_parts.json, which `synth` writes). Default:
    /// trials/obj_XXXXXX/roi.json when present, else the whole box.
    #[arg(long, conflicts_with_all = ["training_free", "whole_object"])]
    roi: Option<String>,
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
    /// The BOP results CSV; `results.jsonl` and `<stem>.config.json` go beside it.
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    quiet: bool,
}

/// One scene's ground truth by image id.
pub(super) type SceneGt = BTreeMap<u32, Vec<GtInstance>>;

/// How one object's ROI was chosen.
#[derive(Debug, Clone, Serialize)]
pub(super) struct RoiChoice {
    pub roi: RoiParams,
    pub mask: MaskChoice,
    pub source: String,
}

/// The method flags, as the ROI choice and the anchor need them.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Method {
    pub training_free: bool,
    pub whole_object: bool,
}

impl Method {
    pub fn name(&self) -> &'static str {
        if self.whole_object {
            "whole-object"
        } else if self.training_free {
            "training-free"
        } else {
            "partpose"
        }
    }
}

#[derive(Serialize)]
struct Line {
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    status: &'static str,
    reason: Option<String>,
    method: &'static str,
    roi: RoiParams,
    roi_source: String,
    score: Option<f32>,
    hypotheses: usize,
    refined: usize,
    perception_ms: f64,
    /// The ROI position the hypotheses were built around (camera frame, mm) and the mask's area.
    p_camera_mm: Option<[f32; 3]>,
    mask_px: Option<usize>,
    pose_times: Option<pose::PoseTimes>,
    time_s: f64,
    /// Errors against scene_gt when the scene has it.
    t_err_mm: Option<f32>,
    r_err_rad: Option<f32>,
    /// The score the ground-truth pose gets from the same final rescoring: above `score`
    /// on a failure means the search missed it; below means the comparison preferred a wrong
    /// pose.
    score_at_truth: Option<f32>,
}

#[derive(Serialize)]
struct ResolvedConfig<'a> {
    method: &'static str,
    jobs: usize,
    estimator: &'a EstimatorConfig,
    render: RenderConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
}

/// The rigid-part box as ROI parameters (`--roi rigid-box`, alias `demo-rigid`): the
/// dataset's `models/rigid_parts.json`, written by `synth`.
fn demo_rigid(ds: &Dataset, obj_id: u32) -> anyhow::Result<RoiParams> {
    let (centre, half) = crate::dataset::rigid_box(&ds.root, obj_id)
        .map_err(|e| anyhow::anyhow!("--roi rigid-box: {e}"))?;
    let bounds = ds.model(obj_id)?.bounds;
    Ok(RoiParams::from_centre_diameter(
        &bounds,
        centre,
        2.0 * half.length(),
    ))
}

/// The ROI of one object: the baselines' whole box, `--roi` (file, text or `demo-rigid`), else
/// `trials/obj_XXXXXX/roi.json` when present, else the whole box.
pub(super) fn choose_roi(
    roi: Option<&str>,
    method: Method,
    trials: &Path,
    ds: &Dataset,
    obj_id: u32,
) -> anyhow::Result<RoiChoice> {
    let index0 = MaskChoice::Index { index: 0 };
    if method.whole_object {
        return Ok(RoiChoice {
            roi: RoiParams::WHOLE_BOX,
            mask: MaskChoice::Index { index: 2 },
            source: "whole-object baseline (whole box)".into(),
        });
    }
    if method.training_free {
        return Ok(RoiChoice {
            roi: RoiParams::WHOLE_BOX,
            mask: index0,
            source: "training-free (whole box)".into(),
        });
    }
    let from_file = |path: &Path| -> anyhow::Result<RoiChoice> {
        let f = RoiFile::read(path)?;
        Ok(RoiChoice {
            roi: f.roi,
            mask: f
                .mask_weights
                .map(|w| MaskChoice::Blend { w1: w.w1, w2: w.w2 })
                .unwrap_or(index0),
            source: path.display().to_string(),
        })
    };
    match roi {
        Some(text) if Path::new(text).is_file() => from_file(Path::new(text)),
        Some("demo-rigid" | "rigid-box") => Ok(RoiChoice {
            roi: demo_rigid(ds, obj_id)?,
            mask: index0,
            source: "the rigid-part box of the generator's record".into(),
        }),
        Some(text) => Ok(RoiChoice {
            roi: RoiParams::parse(text)?,
            mask: index0,
            source: "--roi".into(),
        }),
        None => {
            let path = RoiFile::path_for(trials, obj_id);
            if path.is_file() {
                from_file(&path)
            } else {
                Ok(RoiChoice {
                    roi: RoiParams::WHOLE_BOX,
                    mask: index0,
                    source: format!("default whole box (no {})", path.display()),
                })
            }
        }
    }
}

/// Reads `--config` (any subset of the fields) or the defaults. The file is merged into the
/// defaults field by field, at every depth: a file that sets one refinement field keeps every
/// other default of the job (the train job's light estimator stays light), and a field the
/// configuration does not have is an error that names it.
pub(super) fn read_config<T: serde::de::DeserializeOwned + serde::Serialize + Default>(
    path: Option<&Path>,
    what: &str,
) -> anyhow::Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let patch: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("invalid {what} config {}", path.display()))?;
    let mut merged = serde_json::to_value(T::default())?;
    merge_json(&mut merged, patch, "")
        .map_err(|field| anyhow::anyhow!("{what} config {}: no field `{field}`", path.display()))?;
    serde_json::from_value(merged)
        .with_context(|| format!("invalid {what} config {}", path.display()))
}

/// Merges `patch` into `base`: objects field by field, anything else replaced. A patch field
/// that `base` lacks is returned as its dotted path, unless it is one of the fields left out
/// of the serialised defaults at their neutral value ([`crate::pose::OMITTED_WHEN_ZERO`]).
fn merge_json(
    base: &mut serde_json::Value,
    patch: serde_json::Value,
    at: &str,
) -> Result<(), String> {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                let field = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                match b.get_mut(&k) {
                    Some(slot) => merge_json(slot, v, &field)?,
                    None if crate::pose::OMITTED_WHEN_ZERO.contains(&k.as_str()) => {
                        b.insert(k, v);
                    }
                    None => return Err(field),
                }
            }
            Ok(())
        }
        (b, p) => {
            *b = p;
            Ok(())
        }
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;
    use crate::train::TrainConfig;

    #[test]
    fn a_partial_config_keeps_the_other_defaults_and_names_unknown_fields() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("train.json");
        std::fs::write(&file, r#"{"estimator": {"refine": {"search_rounds": 5}}}"#).unwrap();
        let cfg: TrainConfig = read_config(Some(&file), "train").unwrap();
        let light = TrainConfig::default();
        assert_eq!(cfg.estimator.refine.search_rounds, 5);
        // The train estimator's own settings survive (not the full estimator's).
        assert_eq!(cfg.estimator.crop.fine_px, light.estimator.crop.fine_px);
        assert_eq!(cfg.estimator.keep, light.estimator.keep);
        assert_eq!(
            cfg.estimator.refine.flip_hypotheses,
            light.estimator.refine.flip_hypotheses
        );
        std::fs::write(&file, r#"{"estimator": {"refine": {"serach_rounds": 5}}}"#).unwrap();
        let err = read_config::<TrainConfig>(Some(&file), "train").unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("estimator.refine.serach_rounds") && text.contains("train.json"),
            "{text}"
        );
        // A field the defaults omit at 0 can still be set.
        std::fs::write(
            &file,
            r#"{"estimator": {"fine_score": {"colour_disagreement": 0.5}}}"#,
        )
        .unwrap();
        let cfg: TrainConfig = read_config(Some(&file), "train").unwrap();
        assert_eq!(cfg.estimator.fine_score.colour_disagreement, 0.5);
        assert_eq!(light.estimator.fine_score.colour_disagreement, 0.0);
    }
}

/// One image's pixels and camera.
pub(super) struct Loaded {
    pub id: ImageId,
    pub rgb: image::RgbImage,
    pub depth: DepthImage,
    pub k: Intrinsics,
}

impl Loaded {
    pub fn read(ds: &Dataset, id: ImageId) -> anyhow::Result<Loaded> {
        Ok(Loaded {
            id,
            rgb: ds.load_rgb(id)?,
            depth: ds.load_depth(id)?,
            k: ds.intrinsics(id)?,
        })
    }

    pub fn obs(&self) -> Observation<'_> {
        Observation {
            rgb: &self.rgb,
            depth: &self.depth,
            intrinsics: &self.k,
        }
    }
}

/// A full estimate with what the front end found.
pub(super) struct Outcome {
    pub estimate: pose::PoseEstimate,
    pub perception_ms: f64,
    pub p_camera: glam::Vec3,
    pub mask_px: usize,
    /// The final rescoring's score of [`AnchorOptions::truth`], when given.
    pub truth_score: Option<f32>,
}

/// How a full estimate finds its anchor.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct AnchorOptions {
    pub method: Method,
    /// Ground-truth instance index for `--gt-rigid-mask`; `Some(None)` = asked for but absent.
    pub gt_rigid_mask: Option<Option<usize>>,
    pub reference_from: Option<u32>,
    /// The ground-truth pose, scored beside the estimate as a diagnostic: a failure whose
    /// truth scores higher than the estimate is a search miss, one whose truth scores lower is
    /// the score's (the ROI's) fault.
    pub truth: Option<Pose>,
}

/// What one thread owns: a renderer (wgpu resources are per renderer), the stage models, and
/// caches of references and uploaded meshes.
pub(super) struct Worker {
    pub renderer: Renderer,
    features: Box<dyn FeatureExtractor>,
    segmenter: Box<dyn Segmenter>,
    references: BTreeMap<u32, Reference>,
    /// Uploaded models by object and the ROI their meshes were cropped to (f32 bits).
    models: BTreeMap<(u32, [u32; 4]), ObjectModel>,
}

fn model_key(obj_id: u32, roi: &RoiParams) -> (u32, [u32; 4]) {
    (obj_id, [roi.mx, roi.my, roi.mz, roi.md].map(f32::to_bits))
}

impl Worker {
    pub fn new(stages: &StageArgs, render: RenderConfig) -> anyhow::Result<Worker> {
        let renderer = Renderer::new(render)?;
        let (features, segmenter) = stages.build()?;
        Ok(Worker {
            renderer,
            features,
            segmenter,
            references: BTreeMap::new(),
            models: BTreeMap::new(),
        })
    }

    pub fn feature_name(&self) -> String {
        self.features.name()
    }

    pub fn segmenter_name(&self) -> String {
        self.segmenter.name()
    }

    /// Uploads the object's meshes, cropped to `roi`, once per (object, ROI).
    pub fn ensure_model(
        &mut self,
        ds: &Dataset,
        obj_id: u32,
        roi: &RoiParams,
        cfg: &EstimatorConfig,
    ) -> anyhow::Result<()> {
        if let Entry::Vacant(slot) = self.models.entry(model_key(obj_id, roi)) {
            let path = ds.model_path(obj_id)?;
            let mesh = Mesh::load(&path)?;
            slot.insert(ObjectModel::for_roi(
                &mut self.renderer,
                obj_id,
                &mesh,
                Some(roi),
                cfg,
            )?);
        }
        Ok(())
    }

    /// The renderer and an uploaded model together (both borrowed from the worker).
    pub fn model(
        &mut self,
        obj_id: u32,
        roi: &RoiParams,
    ) -> anyhow::Result<(&mut Renderer, &ObjectModel)> {
        let model = self
            .models
            .get(&model_key(obj_id, roi))
            .with_context(|| format!("object {obj_id} with ROI {roi:?} was not uploaded"))?;
        Ok((&mut self.renderer, model))
    }

    /// Perception (or the ground-truth rigid mask) and the full estimate on one loaded image.
    pub fn estimate(
        &mut self,
        ds: &Dataset,
        img: &Loaded,
        obj_id: u32,
        choice: &RoiChoice,
        cfg: &EstimatorConfig,
        opts: AnchorOptions,
    ) -> anyhow::Result<Outcome> {
        self.ensure_model(ds, obj_id, &choice.roi, cfg)?;
        let id = img.id;
        let obs = img.obs();
        let t0 = Instant::now();
        let (p, mask): (glam::Vec3, Vec<bool>) = if let Some(index) = opts.gt_rigid_mask {
            let index = index.context("--gt-rigid-mask: no ground truth for this object")?;
            let m = ds.load_mask(id, MaskKind::Rigid, index)?;
            let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
            let pos = crate::roi::position(&mask, &img.depth, &img.k, &Default::default())?;
            (pos.p_camera, mask)
        } else {
            let ref_obj = opts.reference_from.unwrap_or(obj_id);
            if let Entry::Vacant(slot) = self.references.entry(ref_obj) {
                slot.insert(perception::load_reference(
                    ds,
                    ref_obj,
                    self.features.as_mut(),
                )?);
            }
            let pcfg = PerceptionConfig {
                mask_choice: choice.mask,
                ..Default::default()
            };
            let per = perception::perceive(
                self.features.as_mut(),
                self.segmenter.as_mut(),
                &self.references[&ref_obj],
                obs,
                &pcfg,
                perception::object_size(ds, obj_id),
            )?;
            if opts.method.whole_object {
                pose::anchor_whole_object(&per.masks, &img.depth, &img.k)?
            } else {
                let (_, model) = self.model(obj_id, &choice.roi)?;
                pose::anchor_from_mask(
                    &per.chosen,
                    per.keypoint_uv,
                    &img.depth,
                    &img.k,
                    cfg.anchor_reach_m(&choice.roi, &model.bounds),
                    &pcfg.position,
                )?
            }
        };
        let perception_ms = t0.elapsed().as_secs_f64() * 1000.0;
        let anchor = Anchor {
            p_camera: p,
            mask: Some(&mask),
        };
        let (renderer, model) = self.model(obj_id, &choice.roi)?;
        let estimate = pose::estimate(renderer, model, obs, &anchor, &choice.roi, cfg)?;
        let truth_score = match opts.truth {
            Some(t) => pose::score_poses(renderer, model, obs, &anchor, &choice.roi, cfg, &[t])?
                .first()
                .map(|s| s.score),
            None => None,
        };
        if !pose_is_finite(&estimate.camera_from_object) || !estimate.score.is_finite() {
            // The CSV refuses non-finite numbers; a per-image failure keeps the batch's CSV valid.
            anyhow::bail!("the estimate is not finite (score {})", estimate.score);
        }
        Ok(Outcome {
            estimate,
            perception_ms,
            p_camera: p,
            mask_px: mask.iter().filter(|m| **m).count(),
            truth_score,
        })
    }
}

pub(super) fn pose_is_finite(p: &Pose) -> bool {
    p.rotation.is_finite() && p.translation.is_finite()
}

/// Translation (m) and rotation (rad) error against the truth.
pub(super) fn pose_errors(est: &Pose, gt: &Pose) -> (f32, f32) {
    (
        (est.translation - gt.translation).length(),
        rotation_error_rad(&est.rotation, &gt.rotation),
    )
}

/// The ground truth of `obj_id` in one image: its instance index and pose.
pub(super) fn gt_of(gt: Option<&SceneGt>, im_id: u32, obj_id: u32) -> Option<(usize, Pose)> {
    let list = gt?.get(&im_id)?;
    let index = list.iter().position(|g| g.obj_id == obj_id)?;
    Some((index, list[index].camera_from_object))
}

/// Everything a pair needs besides the worker, shared read-only by all threads.
struct Shared<'a> {
    ds: &'a Dataset,
    args: &'a Args,
    cfg: &'a EstimatorConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
    gts: &'a BTreeMap<(Split, u32), Option<SceneGt>>,
    method: Method,
}

/// One pair: its results.jsonl line and, when it succeeded, its CSV row.
struct PairResult {
    line: Line,
    estimate: Option<Estimate>,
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
        gt_rigid_mask: sh.args.gt_rigid_mask.then_some(gt.map(|(i, _)| i)),
        reference_from: sh.args.reference_from,
        truth: gt.map(|(_, pose)| pose),
    };
    let result = Loaded::read(sh.ds, id)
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

/// What a worker thread sends back.
enum Message {
    /// The worker could not start (no renderer, no model file): the pairs it would have taken
    /// are left to the others.
    Failed(anyhow::Error),
    Done(usize, Box<PairResult>),
}

/// Creates the folder of `out` and the results.jsonl file beside it.
pub(super) fn create_outputs(out: &Path) -> anyhow::Result<(PathBuf, PathBuf)> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    Ok((
        out.with_extension("jsonl"),
        out.with_extension("config.json"),
    ))
}

pub(super) fn progress_bar(len: usize, quiet: bool, what: &str) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len as u64).with_style(
            ProgressStyle::with_template(&format!(
                "{{bar:40}} {{pos}}/{{len}} {what} {{per_sec}} eta {{eta}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    }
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

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.stride == 0 {
        anyhow::bail!("--stride must be at least 1");
    }
    if args.jobs == 0 {
        anyhow::bail!("--jobs must be at least 1");
    }
    let ds = Dataset::open(&args.dataset)?;
    let method = Method {
        training_free: args.training_free,
        whole_object: args.whole_object,
    };
    let cfg: EstimatorConfig = read_config(args.config.as_deref(), "estimator")?;
    let images = ds.images(args.split, args.scene)?;
    let jobs: Vec<(ImageId, u32)> = jobs_for(&ds, &images, args.obj_id)?
        .into_iter()
        .step_by(args.stride)
        .collect();
    let mut rois: BTreeMap<u32, RoiChoice> = BTreeMap::new();
    for (_, obj) in &jobs {
        if !rois.contains_key(obj) {
            let choice = choose_roi(args.roi.as_deref(), method, &args.trials, &ds, *obj)?;
            if !args.quiet {
                let m = choice.roi;
                println!(
                    "object {obj}: ROI m = ({:.3}, {:.3}, {:.3}, {:.3}), mask {:?} from {}",
                    m.mx, m.my, m.mz, m.md, choice.mask, choice.source
                );
            }
            rois.insert(*obj, choice);
        }
    }
    let mut gts: BTreeMap<(Split, u32), Option<SceneGt>> = BTreeMap::new();
    for (id, _) in &jobs {
        if let Entry::Vacant(slot) = gts.entry((id.split, id.scene_id)) {
            slot.insert(ds.scene_gt(id.split, id.scene_id)?);
        }
    }
    let render_cfg = RenderConfig::default();
    let (jsonl_path, config_path) = create_outputs(&args.out)?;
    let threads = args.jobs.min(jobs.len()).max(1);
    let resolved = ResolvedConfig {
        method: method.name(),
        jobs: threads,
        estimator: &cfg,
        render: render_cfg.clone(),
        rois: &rois,
    };
    std::fs::write(
        &config_path,
        serde_json::to_string_pretty(&resolved)? + "\n",
    )
    .with_context(|| format!("cannot write {}", config_path.display()))?;
    let mut jsonl = std::io::BufWriter::new(
        std::fs::File::create(&jsonl_path)
            .with_context(|| format!("cannot create {}", jsonl_path.display()))?,
    );
    let bar = progress_bar(jobs.len(), args.quiet, "images·objects");
    let shared = Shared {
        ds: &ds,
        args: &args,
        cfg: &cfg,
        rois: &rois,
        gts: &gts,
        method,
    };

    let mut estimates: Vec<Estimate> = Vec::new();
    let mut times: Vec<(ImageId, f64)> = Vec::new();
    // Per object: (successes, estimated, failed).
    let mut summary: BTreeMap<u32, (usize, usize, usize)> = BTreeMap::new();
    let mut total_ms = Vec::new();
    let mut worker_error: Option<anyhow::Error> = None;
    let mut written = 0usize;
    let next = AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<Message>();
    let io_result = std::thread::scope(|scope| -> anyhow::Result<()> {
        for _ in 0..threads {
            let tx = tx.clone();
            let (shared, jobs, next, stages) = (&shared, &jobs, &next, &args.stages);
            let render_cfg = render_cfg.clone();
            scope.spawn(move || {
                let mut worker = match Worker::new(stages, render_cfg) {
                    Ok(w) => w,
                    Err(e) => {
                        let _ = tx.send(Message::Failed(e));
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(id, obj_id)) = jobs.get(i) else {
                        break;
                    };
                    let r = run_pair(&mut worker, shared, id, obj_id);
                    if tx.send(Message::Done(i, Box::new(r))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Lines are written in pair order as soon as every earlier pair is done, so the
        // output does not depend on --jobs and a killed run leaves a valid prefix.
        let mut pending: BTreeMap<usize, Box<PairResult>> = BTreeMap::new();
        for msg in rx {
            match msg {
                Message::Failed(e) => {
                    worker_error.get_or_insert(e);
                }
                Message::Done(i, r) => {
                    pending.insert(i, r);
                }
            }
            while let Some(r) = pending.remove(&written) {
                let PairResult { line, estimate } = *r;
                let entry = summary.entry(line.obj_id).or_default();
                if line.status == "ok" {
                    entry.1 += 1;
                    total_ms.push(line.time_s * 1000.0);
                    let ok = line
                        .t_err_mm
                        .zip(line.r_err_rad)
                        .is_some_and(|(t, r)| t <= SUCCESS_T_M * 1000.0 && r <= SUCCESS_R_RAD);
                    entry.0 += ok as usize;
                } else {
                    entry.2 += 1;
                }
                times.push((jobs[written].0, line.time_s));
                estimates.extend(estimate);
                serde_json::to_writer(&mut jsonl, &line)?;
                jsonl.write_all(b"\n")?;
                bar.inc(1);
                written += 1;
            }
        }
        Ok(())
    });
    bar.finish_and_clear();
    jsonl.flush()?;
    io_result.with_context(|| format!("cannot write {}", jsonl_path.display()))?;
    if written < jobs.len() {
        let e = worker_error.unwrap_or_else(|| anyhow::anyhow!("a worker stopped early"));
        return Err(e.context(format!(
            "{} of {} pairs were not estimated",
            jobs.len() - written,
            jobs.len()
        )));
    }
    set_image_times(&mut estimates, &times);
    dataset::write_results_csv(&args.out, &estimates)?;
    if !args.quiet {
        for (obj, (ok, n, failed)) in &summary {
            let all = n + failed;
            println!(
                "object {obj}: {n} estimated, {failed} failed; success vs scene_gt {ok}/{all} ({:.1} %)",
                100.0 * *ok as f64 / all.max(1) as f64
            );
        }
        total_ms.sort_by(|a, b| a.total_cmp(b));
        if !total_ms.is_empty() {
            let mean = total_ms.iter().sum::<f64>() / total_ms.len() as f64;
            println!(
                "{}: {:.0} ms mean, {:.0} ms median per image·object ({threads} thread(s)); wrote {}, {} and {}",
                method.name(),
                mean,
                total_ms[total_ms.len() / 2],
                args.out.display(),
                jsonl_path.display(),
                config_path.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
