//! `partpose estimate`: the full pipeline on every (image, object) of a split, written as a BOP
//! results CSV plus `results.jsonl` (one line per pair: status, reason, stage timings) and the
//! resolved configuration beside it.

use super::perceive::jobs_for;
use super::render::parse_split;
use super::stages::StageArgs;
use crate::dataset::{self, Dataset, Estimate, ImageId, MaskKind, Split};
use crate::geometry::{rotation_error_rad, Pose};
use crate::mesh::Mesh;
use crate::perception::{self, Observation, PerceptionConfig, Reference};
use crate::pose::{self, Anchor, EstimatorConfig, ObjectModel, RoiFile, RoiParams};
use crate::render::{RenderConfig, Renderer};
use crate::segment::MaskChoice;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::btree_map::Entry;
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Success thresholds of the PartPose paper (DATASET.md), for the summary line.
const SUCCESS_T_M: f32 = 0.030;
const SUCCESS_R_RAD: f32 = 0.3;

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
    /// ROI parameters: a roi.json file, `mx,my,mz,md`, or `demo-rigid` (the demo object's
    /// rigid-part box, for the synthetic data). Default: trials/obj_XXXXXX/roi.json when
    /// present, else the whole box.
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
type SceneGt = BTreeMap<u32, Vec<dataset::GtInstance>>;

/// How one object's ROI was chosen.
#[derive(Debug, Clone, Serialize)]
struct RoiChoice {
    roi: RoiParams,
    mask: MaskChoice,
    source: String,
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
}

#[derive(Serialize)]
struct ResolvedConfig<'a> {
    method: &'static str,
    estimator: &'a EstimatorConfig,
    render: RenderConfig,
    rois: &'a BTreeMap<u32, RoiChoice>,
}

fn method_name(args: &Args) -> &'static str {
    if args.whole_object {
        "whole-object"
    } else if args.training_free {
        "training-free"
    } else {
        "partpose"
    }
}

fn choose_roi(args: &Args, ds: &Dataset, obj_id: u32) -> anyhow::Result<RoiChoice> {
    let index0 = MaskChoice::Index { index: 0 };
    if args.whole_object {
        return Ok(RoiChoice {
            roi: RoiParams::WHOLE_BOX,
            mask: MaskChoice::Index { index: 2 },
            source: "whole-object baseline (whole box)".into(),
        });
    }
    if args.training_free {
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
    match &args.roi {
        Some(text) if Path::new(text).is_file() => from_file(Path::new(text)),
        Some(text) if text == "demo-rigid" => {
            let demo = crate::dataset::synth::objects::scanned(obj_id)
                .with_context(|| format!("--roi demo-rigid: object {obj_id} is no demo object"))?;
            let bounds = ds.model(obj_id)?.bounds;
            Ok(RoiChoice {
                roi: RoiParams::from_centre_diameter(
                    &bounds,
                    demo.rigid_center,
                    2.0 * demo.rigid_half_size.length(),
                ),
                mask: index0,
                source: "the demo object's rigid-part box".into(),
            })
        }
        Some(text) => Ok(RoiChoice {
            roi: RoiParams::parse(text)?,
            mask: index0,
            source: "--roi".into(),
        }),
        None => {
            let path = RoiFile::path_for(&args.trials, obj_id);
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

struct Outcome {
    estimate: pose::PoseEstimate,
    perception_ms: f64,
    p_camera: glam::Vec3,
    mask_px: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.stride == 0 {
        anyhow::bail!("--stride must be at least 1");
    }
    let ds = Dataset::open(&args.dataset)?;
    let method = method_name(&args);
    let cfg: EstimatorConfig = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("invalid estimator config {}", path.display()))?
        }
        None => EstimatorConfig::default(),
    };
    let images = ds.images(args.split, args.scene)?;
    let jobs: Vec<(ImageId, u32)> = jobs_for(&ds, &images, args.obj_id)?
        .into_iter()
        .step_by(args.stride)
        .collect();
    let mut rois: BTreeMap<u32, RoiChoice> = BTreeMap::new();
    for (_, obj) in &jobs {
        if !rois.contains_key(obj) {
            let choice = choose_roi(&args, &ds, *obj)?;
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
    let render_cfg = RenderConfig::default();
    let mut renderer = Renderer::new(render_cfg.clone())?;
    let (mut features, mut segmenter) = args.stages.build()?;
    let mut references: BTreeMap<u32, Reference> = BTreeMap::new();
    let mut models: BTreeMap<u32, ObjectModel> = BTreeMap::new();
    let mut gts: BTreeMap<(Split, u32), Option<SceneGt>> = BTreeMap::new();

    let jsonl_path = args.out.with_extension("jsonl");
    let config_path = args.out.with_extension("config.json");
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let resolved = ResolvedConfig {
        method,
        estimator: &cfg,
        render: render_cfg,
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
    let bar = if args.quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(jobs.len() as u64).with_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} images·objects {per_sec} eta {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    };

    let mut estimates: Vec<Estimate> = Vec::new();
    // Per object: (successes, estimated, failed).
    let mut summary: BTreeMap<u32, (usize, usize, usize)> = BTreeMap::new();
    let mut total_ms = Vec::new();
    let mut image_started: Option<(ImageId, Instant, usize)> = None;
    for (id, obj_id) in jobs {
        // BOP's time column is per image: the same value for all estimates of one image.
        match image_started {
            Some((prev, t, first)) if prev != id => {
                let secs = t.elapsed().as_secs_f32();
                estimates[first..].iter_mut().for_each(|e| e.time_s = secs);
                image_started = Some((id, Instant::now(), estimates.len()));
            }
            None => image_started = Some((id, Instant::now(), estimates.len())),
            _ => {}
        }
        let started = Instant::now();
        let choice = rois[&obj_id].clone();
        let gt_key = (id.split, id.scene_id);
        if let Entry::Vacant(slot) = gts.entry(gt_key) {
            slot.insert(ds.scene_gt(id.split, id.scene_id)?);
        }
        let gt_list = gts[&gt_key].as_ref().and_then(|g| g.get(&id.im_id));
        let gt_index = gt_list.and_then(|l| l.iter().position(|g| g.obj_id == obj_id));
        let gt_pose: Option<Pose> = gt_list.zip(gt_index).map(|(l, i)| l[i].camera_from_object);
        let result = (|| -> anyhow::Result<Outcome> {
            if let Entry::Vacant(slot) = models.entry(obj_id) {
                let path = ds.model_path(obj_id)?;
                let mesh = Mesh::load(&path)?;
                slot.insert(ObjectModel::new(&mut renderer, obj_id, &mesh, &cfg)?);
            }
            let rgb = ds.load_rgb(id)?;
            let depth = ds.load_depth(id)?;
            let k = ds.intrinsics(id)?;
            let obs = Observation {
                rgb: &rgb,
                depth: &depth,
                intrinsics: &k,
            };
            let t0 = Instant::now();
            let (p, mask): (glam::Vec3, Vec<bool>) = if args.gt_rigid_mask {
                let index = gt_index.context("--gt-rigid-mask: no ground truth for this object")?;
                let m = ds.load_mask(id, MaskKind::Rigid, index)?;
                let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
                let pos = crate::roi::position(&mask, &depth, &k, &Default::default())?;
                (pos.p_camera, mask)
            } else {
                let ref_obj = args.reference_from.unwrap_or(obj_id);
                if let Entry::Vacant(slot) = references.entry(ref_obj) {
                    slot.insert(perception::load_reference(&ds, ref_obj, features.as_mut())?);
                }
                let pcfg = PerceptionConfig {
                    mask_choice: choice.mask,
                    ..Default::default()
                };
                let per = perception::perceive(
                    features.as_mut(),
                    segmenter.as_mut(),
                    &references[&ref_obj],
                    obs,
                    &pcfg,
                    None,
                )?;
                if args.whole_object {
                    pose::anchor_whole_object(&per.masks, &depth, &k)?
                } else {
                    (per.position.p_camera, per.chosen)
                }
            };
            let perception_ms = t0.elapsed().as_secs_f64() * 1000.0;
            let model = &models[&obj_id];
            let anchor = Anchor {
                p_camera: p,
                mask: Some(&mask),
            };
            let estimate = pose::estimate(&mut renderer, model, obs, &anchor, &choice.roi, &cfg)?;
            Ok(Outcome {
                estimate,
                perception_ms,
                p_camera: p,
                mask_px: mask.iter().filter(|m| **m).count(),
            })
        })();
        let time_s = started.elapsed().as_secs_f64();
        let entry = summary.entry(obj_id).or_default();
        let line = match result {
            Ok(out) => {
                let e = &out.estimate;
                let errs = gt_pose.map(|g| {
                    (
                        (e.camera_from_object.translation - g.translation).length(),
                        rotation_error_rad(&e.camera_from_object.rotation, &g.rotation),
                    )
                });
                entry.1 += 1;
                if errs.is_some_and(|(t, r)| t <= SUCCESS_T_M && r <= SUCCESS_R_RAD) {
                    entry.0 += 1;
                }
                total_ms.push(time_s * 1000.0);
                estimates.push(Estimate {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id,
                    score: e.score,
                    camera_from_object: e.camera_from_object,
                    time_s: time_s as f32,
                });
                Line {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id,
                    status: "ok",
                    reason: None,
                    method,
                    roi: choice.roi,
                    roi_source: choice.source,
                    score: Some(e.score),
                    hypotheses: e.hypotheses,
                    refined: e.refined,
                    perception_ms: out.perception_ms,
                    p_camera_mm: Some((out.p_camera * 1000.0).to_array()),
                    mask_px: Some(out.mask_px),
                    pose_times: Some(e.times),
                    time_s,
                    t_err_mm: errs.map(|(t, _)| t * 1000.0),
                    r_err_rad: errs.map(|(_, r)| r),
                }
            }
            Err(err) => {
                entry.2 += 1;
                Line {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id,
                    status: "failed",
                    reason: Some(format!("{err:#}")),
                    method,
                    roi: choice.roi,
                    roi_source: choice.source,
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
                }
            }
        };
        serde_json::to_writer(&mut jsonl, &line)?;
        jsonl.write_all(b"\n")?;
        bar.inc(1);
    }
    if let Some((_, t, first)) = image_started {
        let secs = t.elapsed().as_secs_f32();
        estimates[first..].iter_mut().for_each(|e| e.time_s = secs);
    }
    bar.finish_and_clear();
    jsonl.flush()?;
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
                "{method}: {:.0} ms mean, {:.0} ms median per image·object; wrote {}, {} and {}",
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
