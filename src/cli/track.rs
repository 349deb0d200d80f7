//! `partpose track`: one object through one scene's images in order. The first image gets a
//! full estimate; each next one starts from the previous pose (moved by the known camera motion
//! with `--motion camera`, unchanged with `none`) and is refined twice; when the score says the
//! track is lost, a full estimate re-initialises it and its results.jsonl line says so.

use super::estimate::{
    choose_roi, create_outputs, gt_of, pose_errors, pose_is_finite, progress_bar, read_config,
    AnchorOptions, Loaded, Method, Outcome, RoiChoice, Worker,
};
use super::render::parse_split;
use super::stages::StageArgs;
use crate::dataset::{self, Dataset, DatasetError, Estimate, Split};
use crate::geometry::Pose;
use crate::pose::{self, EstimatorConfig, PoseTimes, TrackConfig, TrackStep};
use crate::render::RenderConfig;
use anyhow::Context;
use serde::Serialize;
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

#[derive(clap::Args)]
pub struct Args {
    /// Dataset root (BOP layout).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test", value_parser = parse_split)]
    split: Split,
    #[arg(long)]
    scene: u32,
    #[arg(long)]
    obj_id: u32,
    #[arg(long, value_enum, default_value = "camera")]
    motion: Motion,
    /// ROI parameters as for `estimate`: a roi.json file, `mx,my,mz,md` or `demo-rigid`.
    /// Default: trials/obj_XXXXXX/roi.json when present, else the whole box.
    #[arg(long, conflicts_with = "training_free")]
    roi: Option<String>,
    /// The whole-box ROI, no learned parameters.
    #[arg(long)]
    training_free: bool,
    #[arg(long, default_value = "trials")]
    trials: PathBuf,
    #[command(flatten)]
    stages: StageArgs,
    /// Diagnostics: full estimates take the ROI position from the ground-truth rigid mask.
    #[arg(long)]
    gt_rigid_mask: bool,
    /// Estimator configuration (JSON, any subset of the fields).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Tracking configuration (JSON, any subset of [`TrackConfig`]'s fields).
    #[arg(long)]
    track_config: Option<PathBuf>,
    /// The BOP results CSV; `results.jsonl` and `<stem>.config.json` go beside it.
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    quiet: bool,
}

#[derive(Serialize)]
struct Line {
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

#[derive(Serialize)]
struct ResolvedConfig<'a> {
    motion: Motion,
    estimator: &'a EstimatorConfig,
    track: &'a TrackConfig,
    render: RenderConfig,
    roi: &'a RoiChoice,
}

/// The pose being tracked, with the camera it is in and its reference quality.
#[derive(Clone, Copy)]
struct State {
    camera_from_object: Pose,
    world_from_camera: Option<Pose>,
    reference_quality: f32,
}

/// What happened on one image.
struct Frame {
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
    fn full(&mut self, img: &Loaded, gt_index: Option<usize>) -> anyhow::Result<(Outcome, f32)> {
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

    fn quality_of(&mut self, img: &Loaded, pose: &Pose) -> anyhow::Result<f32> {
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

    fn step(
        &mut self,
        state: &State,
        img: &Loaded,
        cam: Option<Pose>,
    ) -> anyhow::Result<TrackStep> {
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
        img: &Loaded,
        state: Option<&State>,
        cam: Option<Pose>,
        gt_index: Option<usize>,
    ) -> anyhow::Result<Frame> {
        let mut lost = None;
        let mut suspect: Option<TrackStep> = None;
        if let Some(state) = state {
            match self.step(state, img, cam) {
                Ok(step) if !self.track.is_lost(&step, state.reference_quality) => {
                    return Ok(Frame {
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
                return Ok(Frame {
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
        Ok(Frame {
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

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let est: EstimatorConfig = read_config(args.config.as_deref(), "estimator")?;
    let track: TrackConfig = read_config(args.track_config.as_deref(), "tracking")?;
    let images = ds.images(args.split, Some(args.scene))?;
    let cams = ds.scene_camera(args.split, args.scene)?;
    if args.motion == Motion::Camera {
        let path = ds
            .scene_dir(args.split, args.scene)
            .join("scene_camera.json");
        if let Some((im_id, _)) = cams.iter().find(|(_, c)| c.world_from_camera.is_none()) {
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
    let gt = ds.scene_gt(args.split, args.scene)?;
    let method = Method {
        training_free: args.training_free,
        whole_object: false,
    };
    let choice = choose_roi(args.roi.as_deref(), method, &args.trials, &ds, args.obj_id)?;
    if !args.quiet {
        let m = choice.roi;
        println!(
            "object {}: ROI m = ({:.3}, {:.3}, {:.3}, {:.3}) from {}; motion {:?}",
            args.obj_id, m.mx, m.my, m.mz, m.md, choice.source, args.motion
        );
    }
    let render = RenderConfig::default();
    let (jsonl_path, config_path) = create_outputs(&args.out)?;
    let resolved = ResolvedConfig {
        motion: args.motion,
        estimator: &est,
        track: &track,
        render: render.clone(),
        roi: &choice,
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
    let mut tracker = Tracker {
        ds: &ds,
        worker: Worker::new(&args.stages, render)?,
        obj_id: args.obj_id,
        choice: choice.clone(),
        est,
        track,
        motion: args.motion,
        gt_rigid_mask: args.gt_rigid_mask,
    };
    tracker
        .worker
        .ensure_model(&ds, args.obj_id, &tracker.choice.roi, &tracker.est)?;
    let bar = progress_bar(images.len(), args.quiet, "images");
    let mut state: Option<State> = None;
    let mut estimates = Vec::new();
    let (mut tracked, mut reinit, mut failed, mut ok) = (0usize, 0usize, 0usize, 0usize);
    let mut track_ms = Vec::new();
    for id in images {
        let started = Instant::now();
        let cam = cams.get(&id.im_id).and_then(|c| c.world_from_camera);
        let gt_here = gt_of(gt.as_ref(), id.im_id, args.obj_id);
        // A bad image (no depth, unreadable) is a failed line that keeps the last pose and its
        // camera; a failed full estimate leaves nothing to track from.
        let loaded = Loaded::read(&ds, id);
        let keeps_track = loaded.is_err();
        let result = loaded
            .and_then(|img| tracker.frame(&img, state.as_ref(), cam, gt_here.map(|(i, _)| i)));
        let time_s = started.elapsed().as_secs_f64();
        let mut line = Line {
            scene_id: id.scene_id,
            im_id: id.im_id,
            obj_id: args.obj_id,
            status: "failed",
            reason: None,
            mode: "estimate",
            reinitialised: false,
            lost: None,
            motion: args.motion,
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
        match result {
            Ok(f) if pose_is_finite(&f.pose) && f.score.is_finite() => {
                let errs = gt_here.map(|(_, g)| pose_errors(&f.pose, &g));
                ok += errs.is_some_and(|(t, r)| {
                    t <= super::estimate::SUCCESS_T_M && r <= super::estimate::SUCCESS_R_RAD
                }) as usize;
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
                state = Some(State {
                    camera_from_object: f.pose,
                    world_from_camera: cam,
                    reference_quality: f.reference_quality,
                });
                estimates.push(Estimate {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id: args.obj_id,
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
        bar.inc(1);
    }
    bar.finish_and_clear();
    jsonl.flush()?;
    dataset::write_results_csv(&args.out, &estimates)?;
    if !args.quiet {
        track_ms.sort_by(|a, b| a.total_cmp(b));
        let median = track_ms
            .get(track_ms.len() / 2)
            .copied()
            .unwrap_or(f64::NAN);
        println!(
            "{} images: {tracked} tracked, {} full estimates ({reinit} re-initialisations), {failed} failed; \
             success vs scene_gt {ok}; tracking step median {median:.1} ms; wrote {}, {} and {}",
            estimates.len() + failed,
            estimates.len() - tracked,
            args.out.display(),
            jsonl_path.display(),
            config_path.display()
        );
    }
    Ok(())
}
