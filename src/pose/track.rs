//! Tracking (PartPose's tracking mode): a pose from the previous image, moved by the known
//! camera motion, is refined a couple of times on a crop around its own ROI centre instead of
//! being searched for from 252 hypotheses; a normalised score says when the track is lost.
//!
//! Owns the prediction from camera motion, the tracking step and the lost test. Owns no
//! perception: a tracking step needs no keypoint or mask, which is what makes it fast; the
//! re-initialisation with a full estimate is the caller's (see [`super::estimate`]).

use super::crop::{CropWindow, ObservedCrop};
use super::estimator::{EstimatorConfig, ObjectModel};
use super::refine::{icp, local_search, Hypothesis, RefineConfig, RefineContext, Surface};
use super::score::{ScoreBreakdown, ScoreWeights};
use super::PoseError;
use crate::geometry::Pose;
use crate::perception::Observation;
use crate::render::Renderer;
use crate::roi::RoiParams;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Every tunable of a tracking step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackConfig {
    /// Render–associate–solve iterations from the predicted pose (PartPose: 2).
    pub iterations: usize,
    /// Association gate of the first and the last iteration (metres): the prediction is close,
    /// so the gate starts tighter than a coarse hypothesis's.
    pub assoc_start_m: f32,
    pub assoc_end_m: f32,
    /// Rounds of the score-driven rotation search after ICP (0 = none): ICP keeps a cap's
    /// rotation about its axis where the prediction put it, which is right while tracking.
    pub search_rounds: usize,
    pub search_step_rad: f32,
    /// Score with the full mesh (slower) instead of the refinement mesh.
    pub score_full_mesh: bool,
    /// The track is lost when the normalised score ([`quality`]) falls below this fraction of
    /// the one measured right after the last full estimate … (On the demo's adapter, correct
    /// tracked poses stayed above 0.66 of it as the view changed, a 0.6 rad error sat at 0.61:
    /// a false alarm only costs a full estimate, a missed loss costs the track.)
    pub lost_relative: f32,
    /// … or below this absolute value …
    pub lost_quality: f32,
    /// … or when fewer rendered ROI pixels than this are left (the part left the crop).
    pub lost_min_rendered_px: u32,
    /// When the track looks lost, the full estimate replaces it only if its quality exceeds
    /// the tracked pose's by more than this fraction (on the demo, view changes dropped a
    /// correct track's quality to 0.4 of its reference, where a wrong full estimate scored
    /// the same as the track; real losses differ by 1.5× and more).
    pub reinit_margin: f32,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            iterations: 2,
            assoc_start_m: 0.01,
            assoc_end_m: 0.005,
            search_rounds: 0,
            search_step_rad: 0.05,
            score_full_mesh: false,
            lost_relative: 0.7,
            lost_quality: 0.15,
            lost_min_rendered_px: 50,
            reinit_margin: 0.2,
        }
    }
}

/// One tracking step's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackStep {
    pub camera_from_object: Pose,
    pub breakdown: ScoreBreakdown,
    /// [`quality`] of the refined pose.
    pub quality: f32,
    pub crop_ms: f64,
    pub refine_ms: f64,
    pub score_ms: f64,
    pub total_ms: f64,
}

/// The object's pose in the next camera for an object that stays put in the world:
/// `camera_next_from_object = camera_next_from_world · world_from_camera_prev ·
/// camera_prev_from_object`.
pub fn predict_camera_motion(
    camera_prev_from_object: &Pose,
    world_from_camera_prev: &Pose,
    world_from_camera_next: &Pose,
) -> Pose {
    world_from_camera_next
        .inverse()
        .compose(world_from_camera_prev)
        .compose(camera_prev_from_object)
}

/// The score normalised by the rendered ROI pixels instead of the crop's area, so that it does
/// not change with how much of the crop the part covers from this viewpoint: about 1 + colour
/// weight for a perfect fit of a coloured part, 1 for an untextured one, ≤ 0 for a pose that
/// mostly floats in front of the observed surface.
pub fn quality(b: &ScoreBreakdown, w: &ScoreWeights) -> f32 {
    if b.rendered == 0.0 {
        return 0.0;
    }
    (w.depth * b.depth + w.colour * b.colour
        - w.free_space * b.free_space
        - w.silhouette * b.missed)
        / b.rendered
}

impl TrackConfig {
    /// Whether a step's result means the track is lost, against the quality measured right
    /// after the last full estimate (`reference_quality`).
    pub fn is_lost(&self, step: &TrackStep, reference_quality: f32) -> bool {
        step.breakdown.rendered < self.lost_min_rendered_px as f32
            || !step.quality.is_finite()
            || step.quality < self.lost_quality
            || step.quality < self.lost_relative * reference_quality
    }

    fn refine_config(&self, base: &RefineConfig) -> RefineConfig {
        RefineConfig {
            assoc_start_m: self.assoc_start_m,
            assoc_end_m: self.assoc_end_m,
            search_rounds: self.search_rounds,
            search_step_rad: self.search_step_rad,
            ..base.clone()
        }
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// Refines `start` on `obs`: a fine crop around the ROI centre under `start` (no mask, so the
/// silhouette term is off), [`TrackConfig::iterations`] ICP iterations, the optional rotation
/// search, and one scoring render.
pub fn track_step(
    renderer: &mut Renderer,
    model: &ObjectModel,
    obs: Observation<'_>,
    roi: &RoiParams,
    est: &EstimatorConfig,
    cfg: &TrackConfig,
    start: &Pose,
) -> Result<TrackStep, PoseError> {
    let started = Instant::now();
    let k = obs.intrinsics;
    let o = roi.centre(&model.bounds);
    let d = roi.diameter(&model.bounds).max(1e-3);
    let p = start.transform_point(o);
    let window = CropWindow::around(k, p, d, est.crop.scale, est.crop.fine_px)?;
    let crop = ObservedCrop::new(&window, k, obs.rgb, obs.depth, None, &est.crop)?;
    let crop_ms = ms(started);

    let t0 = Instant::now();
    let refine_cfg = cfg.refine_config(&est.refine);
    let fine_score = est.resolved().fine_score;
    let ctx = RefineContext {
        obs: &crop,
        surface: model.inner_surface(&model.refine, d, est),
        roi_centre_model: o,
        radius_m: est.fine_score.roi_radius_scale * d,
        weights: &fine_score,
        every_point: false,
    };
    let mut hyps = [Hypothesis {
        pose: *start,
        score: ScoreBreakdown::default(),
        step_rad: cfg.search_step_rad,
    }];
    icp(renderer, &ctx, &mut hyps, cfg.iterations, &refine_cfg)?;
    if cfg.search_rounds > 0 {
        let poses = [hyps[0].pose];
        hyps[0].score = ctx.score_all(renderer, &poses)?[0];
        local_search(renderer, &ctx, &mut hyps, &refine_cfg)?;
    }
    let refine_ms = ms(t0);

    let t0 = Instant::now();
    let scoring = RefineContext {
        surface: if cfg.score_full_mesh {
            Surface::Mesh(&model.full)
        } else {
            model.inner_surface(&model.refine, d, est)
        },
        ..ctx
    };
    let pose = hyps[0].pose;
    let breakdown = scoring
        .score_all(renderer, &[pose])?
        .first()
        .copied()
        .ok_or(PoseError::NoHypothesis)?;
    let score_ms = ms(t0);
    Ok(TrackStep {
        camera_from_object: pose,
        breakdown,
        quality: quality(&breakdown, &est.fine_score),
        crop_ms,
        refine_ms,
        score_ms,
        total_ms: ms(started),
    })
}

/// The tracking score of given poses without refining them: the crop around each pose's own
/// ROI centre, as [`track_step`] scores (e.g. the reference quality right after a full
/// estimate).
pub fn track_score(
    renderer: &mut Renderer,
    model: &ObjectModel,
    obs: Observation<'_>,
    roi: &RoiParams,
    est: &EstimatorConfig,
    cfg: &TrackConfig,
    pose: &Pose,
) -> Result<(ScoreBreakdown, f32), PoseError> {
    let k = obs.intrinsics;
    let o = roi.centre(&model.bounds);
    let d = roi.diameter(&model.bounds).max(1e-3);
    let window = CropWindow::around(
        k,
        pose.transform_point(o),
        d,
        est.crop.scale,
        est.crop.fine_px,
    )?;
    let crop = ObservedCrop::new(&window, k, obs.rgb, obs.depth, None, &est.crop)?;
    let fine_score = est.resolved().fine_score;
    let ctx = RefineContext {
        obs: &crop,
        surface: if cfg.score_full_mesh {
            Surface::Mesh(&model.full)
        } else {
            model.inner_surface(&model.refine, d, est)
        },
        roi_centre_model: o,
        radius_m: est.fine_score.roi_radius_scale * d,
        weights: &fine_score,
        every_point: false,
    };
    let b = ctx
        .score_all(renderer, &[*pose])?
        .first()
        .copied()
        .ok_or(PoseError::NoHypothesis)?;
    Ok((b, quality(&b, &est.fine_score)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat3, Vec3};

    #[test]
    fn camera_motion_keeps_the_object_fixed_in_the_world() {
        let world_from_object = Pose::new(Mat3::from_rotation_z(0.3), Vec3::new(0.01, 0.0, 0.02));
        let a = Pose::new(Mat3::from_rotation_x(2.5), Vec3::new(0.0, -0.2, 0.3));
        let b = Pose::new(
            Mat3::from_rotation_y(0.4) * Mat3::from_rotation_x(2.4),
            Vec3::new(0.1, -0.2, 0.28),
        );
        let in_a = a.inverse().compose(&world_from_object);
        let in_b = predict_camera_motion(&in_a, &a, &b);
        let want = b.inverse().compose(&world_from_object);
        assert!((in_b.translation - want.translation).length() < 1e-6);
        assert!(crate::geometry::rotation_error_rad(&in_b.rotation, &want.rotation) < 1e-5);
    }

    #[test]
    fn quality_is_per_rendered_pixel_and_lost_follows_the_thresholds() {
        let w = ScoreWeights::default();
        let b = ScoreBreakdown {
            score: 0.0,
            rendered: 200.0,
            depth: 160.0,
            colour: 0.0,
            free_space: 20.0,
            missed: 0.0,
            ..Default::default()
        };
        // (160 − 20) / 200.
        assert!((quality(&b, &w) - 0.7).abs() < 1e-6);
        assert_eq!(quality(&ScoreBreakdown::default(), &w), 0.0);
        let cfg = TrackConfig::default();
        let step = |q: f32, rendered: f32| TrackStep {
            camera_from_object: Pose::default(),
            breakdown: ScoreBreakdown { rendered, ..b },
            quality: q,
            crop_ms: 0.0,
            refine_ms: 0.0,
            score_ms: 0.0,
            total_ms: 0.0,
        };
        assert!(!cfg.is_lost(&step(0.7, 200.0), 0.8));
        // Below 0.7 of the reference.
        assert!(cfg.is_lost(&step(0.55, 200.0), 0.8));
        assert!(cfg.is_lost(&step(0.1, 200.0), 0.12));
        assert!(cfg.is_lost(&step(0.7, 10.0), 0.8));
        assert!(cfg.is_lost(&step(f32::NAN, 200.0), 0.8));
    }
}
