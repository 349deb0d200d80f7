//! Tracking one object through each scene's images in order: the first image gets a full
//! estimate; each next one starts from the previous pose (moved by the known camera motion
//! with [`Motion::Camera`], unchanged with `None`) and is refined; when the score says the
//! track is lost, a full estimate re-initialises it and its results.jsonl line says so.

use super::batch::{create_outputs, Outputs, Shard};
use super::{gt_of, pose_errors, pose_is_finite, AnchorOptions, Frame, Method, Outcome, Worker};
use crate::dataset::{self, Dataset, DatasetError, Estimate, ImageId, Split};
use crate::eval::{SUCCESS_R_RAD, SUCCESS_T_M};
use crate::geometry::Pose;
use crate::pose::{self, EstimatorConfig, PoseTimes, TrackConfig, TrackStep};
use crate::render::RenderConfig;
use crate::roi::{RoiChoice, RoiSpec};
use crate::stages::Stages;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

/// Where a tracking step starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// The previous pose moved by the camera's motion (scene_camera's cam_R_w2c, cam_t_w2c),
    /// as a robot arm's camera reports it; the object stays put in the world.
    Camera,
    /// The previous pose unchanged.
    None,
}

/// One image's results.jsonl line.
#[derive(Serialize)]
pub struct Line {
    /// The image's number in the whole batch (every scene, before sharding), which orders
    /// merged shards.
    pair: usize,
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    status: &'static str,
    reason: Option<String>,
    /// `estimate` (a full estimate) or `track` (a tracking step was kept).
    mode: &'static str,
    /// A full estimate replaced a lost track on this image.
    reinitialised: bool,
    /// Why the track was judged lost (quality and thresholds, or the step's error).
    lost: Option<String>,
    motion: Motion,
    score: Option<f32>,
    /// The tracking quality of the kept pose and the reference it is judged against.
    quality: Option<f32>,
    reference_quality: Option<f32>,
    perception_ms: Option<f64>,
    pose_times: Option<PoseTimes>,
    track_ms: Option<f64>,
    time_s: f64,
    t_err_mm: Option<f32>,
    r_err_rad: Option<f32>,
}

/// What decides a track's rows, written to `<stem>.config.json`; shards of one track differ
/// only in `shard` and `pairs` (and `dataset`, the root's path).
#[derive(Serialize)]
struct ResolvedConfig<'a> {
    dataset: String,
    split: Split,
    obj_id: u32,
    scene: Option<u32>,
    batch_scenes: &'a [u32],
    motion: Motion,
    estimator: &'a EstimatorConfig,
    track: &'a TrackConfig,
    render: RenderConfig,
    roi: &'a RoiChoice,
    /// This shard's images, the whole batch's, and the shard (`None`: the whole batch).
    pairs: usize,
    batch_pairs: usize,
    shard: Option<Shard>,
}

/// The pose being tracked, with the camera it is in and its reference quality.
#[derive(Clone, Copy)]
struct State {
    camera_from_object: Pose,
    world_from_camera: Option<Pose>,
    reference_quality: f32,
}

/// What happened on one image.
struct TrackFrame {
    pose: Pose,
    score: f32,
    quality: f32,
    reference_quality: f32,
    mode: &'static str,
    reinitialised: bool,
    lost: Option<String>,
    perception_ms: Option<f64>,
    pose_times: Option<PoseTimes>,
    track_ms: Option<f64>,
}

struct Tracker<'a> {
    ds: &'a Dataset,
    worker: Worker,
    obj_id: u32,
    choice: RoiChoice,
    est: EstimatorConfig,
    track: TrackConfig,
    motion: Motion,
    gt_rigid_mask: bool,
}

impl Tracker<'_> {
    /// A full estimate and the tracking quality of its pose (the reference for the lost test).
    fn full(&mut self, img: &Frame, gt_index: Option<usize>) -> anyhow::Result<(Outcome, f32)> {
        let opts = AnchorOptions {
            method: Method::default(),
            gt_rigid_mask: self.gt_rigid_mask.then_some(gt_index),
            reference_from: None,
            truth: None,
        };
        let out = self
            .worker
            .estimate(self.ds, img, self.obj_id, &self.choice, &self.est, opts)?;
        let q = self.quality_of(img, &out.estimate.camera_from_object)?;
        Ok((out, q))
    }

    fn quality_of(&mut self, img: &Frame, pose: &Pose) -> anyhow::Result<f32> {
        let (renderer, model) = self.worker.model(self.obj_id, &self.choice.roi)?;
        let (_, q) = pose::track_score(
            renderer,
            model,
            img.obs(),
            &self.choice.roi,
            &self.est,
            &self.track,
            pose,
        )?;
        Ok(q)
    }

    fn step(&mut self, state: &State, img: &Frame, cam: Option<Pose>) -> anyhow::Result<TrackStep> {
        let start = match (self.motion, state.world_from_camera, cam) {
            (Motion::Camera, Some(prev), Some(next)) => {
                pose::predict_camera_motion(&state.camera_from_object, &prev, &next)
            }
            _ => state.camera_from_object,
        };
        let (renderer, model) = self.worker.model(self.obj_id, &self.choice.roi)?;
        let step = pose::track_step(
            renderer,
            model,
            img.obs(),
            &self.choice.roi,
            &self.est,
            &self.track,
            &start,
        )?;
        Ok(step)
    }

    fn frame(
        &mut self,
        img: &Frame,
        state: Option<&State>,
        cam: Option<Pose>,
        gt_index: Option<usize>,
    ) -> anyhow::Result<TrackFrame> {
        let mut lost = None;
        let mut suspect: Option<TrackStep> = None;
        if let Some(state) = state {
            match self.step(state, img, cam) {
                Ok(step) if !self.track.is_lost(&step, state.reference_quality) => {
                    return Ok(TrackFrame {
                        pose: step.camera_from_object,
                        score: step.breakdown.score,
                        quality: step.quality,
                        reference_quality: state.reference_quality,
                        mode: "track",
                        reinitialised: false,
                        lost: None,
                        perception_ms: None,
                        pose_times: None,
                        track_ms: Some(step.total_ms),
                    });
                }
                Ok(step) => {
                    lost = Some(format!(
                        "quality {:.3} (reference {:.3}, {} rendered px) below the lost thresholds",
                        step.quality, state.reference_quality, step.breakdown.rendered
                    ));
                    suspect = Some(step);
                }
                Err(e) => lost = Some(format!("tracking step failed: {e:#}")),
            }
        }
        let (out, q) = self.full(img, gt_index)?;
        if let Some(step) = suspect {
            // The quality also drops when the view changes (less of the part in sight, a
            // flexible part in front), and the full estimate can then be the wrong one (a
            // keypoint transferred elsewhere, a flipped part): it replaces the track only when
            // its own tracking quality is clearly better.
            let kept = q <= step.quality * (1.0 + self.track.reinit_margin);
            let verdict = format!(
                "; the full estimate's quality {q:.3} against the track's {:.3}: {}",
                step.quality,
                if kept {
                    "kept the track"
                } else {
                    "re-initialised"
                }
            );
            lost = lost.map(|l| l + &verdict);
            if kept {
                return Ok(TrackFrame {
                    pose: step.camera_from_object,
                    score: step.breakdown.score,
                    quality: step.quality,
                    // Confirmed at this quality: judge the next images against it.
                    reference_quality: step.quality,
                    mode: "track",
                    reinitialised: false,
                    lost,
                    perception_ms: Some(out.perception_ms),
                    pose_times: Some(out.estimate.times),
                    track_ms: Some(step.total_ms),
                });
            }
        }
        let e = &out.estimate;
        Ok(TrackFrame {
            pose: e.camera_from_object,
            score: e.score,
            quality: q,
            reference_quality: q,
            mode: "estimate",
            reinitialised: lost.is_some(),
            lost,
            perception_ms: Some(out.perception_ms),
            pose_times: Some(e.times),
            track_ms: None,
        })
    }
}

/// Everything `partpose track` decides.
#[derive(Debug, Clone)]
pub struct TrackOptions {
    pub split: Split,
    /// One scene; `None`: every scene of the split whose ground truth names the object (and
    /// every scene without ground truth), each tracked on its own.
    pub scene: Option<u32>,
    pub obj_id: u32,
    pub motion: Motion,
    /// `--roi`; `None`: the learned ROI in `trials` when it fits the dataset's mesh.
    pub roi: Option<RoiSpec>,
    /// `--force-roi`: use a roi.json learned for another object or mesh anyway.
    pub force_roi: bool,
    pub training_free: bool,
    pub trials: PathBuf,
    /// Where viewpoint visibility is cached ([`Worker::view_cache`]).
    pub view_cache: Option<PathBuf>,
    pub stages: Stages,
    pub gt_rigid_mask: bool,
    pub estimator: EstimatorConfig,
    pub track: TrackConfig,
    /// The results CSV; `<stem>.jsonl` and `<stem>.config.json` go beside it.
    pub out: PathBuf,
    /// Only this shard of the scenes (dealt round-robin; a scene is never split).
    pub shard: Option<Shard>,
    /// Also write a Rerun recording of the track (`--rerun`), one step per image.
    pub rerun: Option<PathBuf>,
}

/// What a tracking run did.
#[derive(Debug, Clone)]
pub struct TrackSummary {
    pub roi: RoiChoice,
    /// The scenes this run (shard) tracked.
    pub scenes: Vec<u32>,
    pub images: usize,
    pub tracked: usize,
    pub estimated: usize,
    pub reinitialised: usize,
    pub failed: usize,
    /// Images whose pose is a success against scene_gt.
    pub successes: usize,
    pub track_ms: Vec<f64>,
    pub jsonl: PathBuf,
    pub config: PathBuf,
}

/// The scenes a track covers before sharding: the one asked for, or every scene of the split
/// whose ground truth names the object (a scene without ground truth is kept: nothing says
/// the object is absent).
fn batch_scenes(ds: &Dataset, opts: &TrackOptions) -> anyhow::Result<Vec<u32>> {
    if let Some(scene) = opts.scene {
        return Ok(vec![scene]);
    }
    let mut out = Vec::new();
    for scene in ds.scenes(opts.split) {
        let named = match ds.scene_gt(opts.split, scene)? {
            Some(gt) => gt
                .values()
                .any(|objects| objects.iter().any(|o| o.obj_id == opts.obj_id)),
            None => true,
        };
        if named {
            out.push(scene);
        }
    }
    if out.is_empty() {
        anyhow::bail!(
            "object {} is in no scene's ground truth in the {} split of {}",
            opts.obj_id,
            opts.split.dir_name(),
            ds.root.display()
        );
    }
    Ok(out)
}

/// Tracks one object through each scene's images in order (each scene on its own: the first
/// image of a scene gets a full estimate) and writes the results CSV, results.jsonl and the
/// resolved configuration. `on_roi` hears the ROI choice, `on_image` each image done (done,
/// total, and the worker's warnings since the image before).
pub fn track_scenes(
    ds: &Dataset,
    opts: &TrackOptions,
    on_roi: impl FnOnce(&RoiChoice),
    mut on_image: impl FnMut(usize, usize, &[String]),
) -> anyhow::Result<TrackSummary> {
    let (est, track) = (opts.estimator.clone(), opts.track.clone());
    let all_scenes = batch_scenes(ds, opts)?;
    // Every image of the batch, numbered before sharding (a line's `pair`).
    let mut batch_images = Vec::new();
    for &scene in &all_scenes {
        batch_images.extend(ds.images(opts.split, Some(scene))?);
    }
    let scenes = match opts.shard {
        Some(shard) => shard.select(all_scenes.clone(), |s| *s),
        None => all_scenes.clone(),
    };
    let mut cams = BTreeMap::new();
    let mut gts = BTreeMap::new();
    for &scene in &scenes {
        let scene_cams = ds.scene_camera(opts.split, scene)?;
        if opts.motion == Motion::Camera {
            let path = ds.scene_dir(opts.split, scene).join("scene_camera.json");
            if let Some((im_id, _)) = scene_cams
                .iter()
                .find(|(_, c)| c.world_from_camera.is_none())
            {
                return Err(DatasetError::Field {
                    field: format!("{im_id}.cam_R_w2c"),
                    reason: "missing; --motion camera needs every image's camera pose \
                             (cam_R_w2c and cam_t_w2c), or use --motion none"
                        .into(),
                    path,
                }
                .into());
            }
        }
        cams.insert(scene, scene_cams);
        gts.insert(scene, ds.scene_gt(opts.split, scene)?);
    }
    let method = Method {
        training_free: opts.training_free,
        whole_object: false,
    };
    let choice = method.roi(
        opts.roi.as_ref(),
        opts.force_roi,
        &opts.trials,
        ds,
        opts.obj_id,
    )?;
    on_roi(&choice);
    let render = RenderConfig::default();
    let images: Vec<(usize, ImageId)> = batch_images
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, id)| scenes.contains(&id.scene_id))
        .collect();
    let resolved = ResolvedConfig {
        dataset: ds.root.display().to_string(),
        split: opts.split,
        obj_id: opts.obj_id,
        scene: opts.scene,
        batch_scenes: &all_scenes,
        motion: opts.motion,
        estimator: &est,
        track: &track,
        render: render.clone(),
        roi: &choice,
        pairs: images.len(),
        batch_pairs: batch_images.len(),
        shard: opts.shard,
    };
    let mut recorder = match &opts.rerun {
        Some(path) => Some(crate::record::Recorder::create(path, "partpose track")?),
        None => None,
    };
    let Outputs {
        mut jsonl,
        jsonl_path,
        config_path,
    } = create_outputs(&opts.out, &resolved)?;
    let mut tracker = Tracker {
        ds,
        worker: Worker::new(&opts.stages, render)?.with_view_cache(opts.view_cache.clone()),
        obj_id: opts.obj_id,
        choice: choice.clone(),
        est,
        track,
        motion: opts.motion,
        gt_rigid_mask: opts.gt_rigid_mask,
    };
    tracker
        .worker
        .ensure_model(ds, opts.obj_id, &tracker.choice, &tracker.est)?;
    let total = images.len();
    let mut state: Option<State> = None;
    let mut estimates = Vec::new();
    let (mut tracked, mut reinit, mut failed, mut ok) = (0usize, 0usize, 0usize, 0usize);
    let mut track_ms = Vec::new();
    let mut scene_now = None;
    for (pair, id) in images {
        if scene_now != Some(id.scene_id) {
            // A new scene starts afresh: its first image gets a full estimate.
            scene_now = Some(id.scene_id);
            state = None;
        }
        let started = Instant::now();
        let cam = cams[&id.scene_id]
            .get(&id.im_id)
            .and_then(|c| c.world_from_camera);
        let gt_here = gt_of(gts[&id.scene_id].as_ref(), id.im_id, opts.obj_id);
        // A bad image (no depth, unreadable) is a failed line that keeps the last pose and its
        // camera; a failed full estimate leaves nothing to track from.
        let loaded = Frame::read(ds, id);
        let keeps_track = loaded.is_err();
        let result = loaded
            .and_then(|img| tracker.frame(&img, state.as_ref(), cam, gt_here.map(|(i, _)| i)));
        let time_s = started.elapsed().as_secs_f64();
        let mut line = Line {
            pair,
            scene_id: id.scene_id,
            im_id: id.im_id,
            obj_id: opts.obj_id,
            status: "failed",
            reason: None,
            mode: "estimate",
            reinitialised: false,
            lost: None,
            motion: opts.motion,
            score: None,
            quality: None,
            reference_quality: None,
            perception_ms: None,
            pose_times: None,
            track_ms: None,
            time_s,
            t_err_mm: None,
            r_err_rad: None,
        };
        let mut pose = None;
        match result {
            Ok(f) if pose_is_finite(&f.pose) && f.score.is_finite() => {
                let errs = gt_here.map(|(_, g)| pose_errors(&f.pose, &g));
                ok += errs.is_some_and(|(t, r)| t <= SUCCESS_T_M && r <= SUCCESS_R_RAD) as usize;
                tracked += (f.mode == "track") as usize;
                reinit += f.reinitialised as usize;
                track_ms.extend(f.track_ms);
                line.status = "ok";
                line.mode = f.mode;
                line.reinitialised = f.reinitialised;
                line.lost = f.lost;
                line.score = Some(f.score);
                line.quality = Some(f.quality);
                line.reference_quality = Some(f.reference_quality);
                line.perception_ms = f.perception_ms;
                line.pose_times = f.pose_times;
                line.track_ms = f.track_ms;
                line.t_err_mm = errs.map(|(t, _)| t * 1000.0);
                line.r_err_rad = errs.map(|(_, r)| r);
                pose = Some(f.pose);
                state = Some(State {
                    camera_from_object: f.pose,
                    world_from_camera: cam,
                    reference_quality: f.reference_quality,
                });
                estimates.push(Estimate {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id: opts.obj_id,
                    score: f.score,
                    camera_from_object: f.pose,
                    time_s: time_s as f32,
                });
            }
            Ok(_) => {
                failed += 1;
                line.reason = Some("the pose is not finite".into());
                state = None;
            }
            Err(e) => {
                failed += 1;
                line.reason = Some(format!("{e:#}"));
                if !keeps_track {
                    state = None;
                }
            }
        }
        serde_json::to_writer(&mut jsonl, &line)?;
        jsonl.write_all(b"\n")?;
        if let Some(rec) = recorder.as_mut() {
            let note = match (pose.is_some(), line.reinitialised) {
                (true, true) => format!(
                    "{}: re-initialised ({})",
                    line.mode,
                    line.lost.as_deref().unwrap_or("")
                ),
                (true, false) => format!("{} step", line.mode),
                (false, _) => String::new(),
            };
            let record = crate::record::PairRecord {
                sequence: pair as i64,
                obj_id: opts.obj_id,
                estimate: pose,
                score: line.score,
                reason: line.reason.as_deref(),
                truth: gt_here.map(|(_, g)| g),
                roi: Some(choice.roi),
                hypotheses: &[],
                t_err_mm: line.t_err_mm,
                r_err_rad: line.r_err_rad,
                note: Some(note.as_str()),
            };
            rec.log_pair(ds, id, &record)?;
        }
        on_image(
            estimates.len() + failed,
            total,
            &tracker.worker.take_warnings(),
        );
    }
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    jsonl.flush()?;
    dataset::write_results_csv(&opts.out, &estimates)?;
    Ok(TrackSummary {
        roi: choice,
        scenes,
        images: estimates.len() + failed,
        tracked,
        estimated: estimates.len() - tracked,
        reinitialised: reinit,
        failed,
        successes: ok,
        track_ms,
        jsonl: jsonl_path,
        config: config_path,
    })
}
