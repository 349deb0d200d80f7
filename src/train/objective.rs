//! The two-view consistency objective (PartPose III-D): which views are paired, what a pair
//! costs, and how one trial turns ROI parameters into a value.

use super::{
    choose_mask, error_chain, ObjectiveConfig, TrainConfig, TrainError, TrainSet, TrainView,
    ViewPerception, ATTR_ANCHOR_IN_BOX, ATTR_FAILED_VIEWS, ATTR_UNREADABLE_VIEWS,
};
use crate::dataset::{ImageId, Split};
use crate::geometry::Pose;
use crate::perception::Observation;
use crate::pose::{self, Anchor, ObjectModel};
use crate::render::Renderer;
use crate::roi::{MaskWeights, RoiParams, MASK_PARAMS, ROI_PARAMS};
use crate::segment::MaskChoice;
use glam::{Quat, Vec3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

/// The searched parameter names: m, and the mask weights with `--train-mask`.
pub fn param_names(train_mask: bool) -> Vec<&'static str> {
    let mut names = ROI_PARAMS.to_vec();
    if train_mask {
        names.extend(MASK_PARAMS);
    }
    names
}

/// One trial's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialParams {
    pub roi: RoiParams,
    /// `Some` with `--train-mask`.
    pub mask_weights: Option<MaskWeights>,
}

impl TrialParams {
    /// From a sampler's named values; w1/w2 are read only when `train_mask`.
    pub fn from_map(map: &BTreeMap<String, f64>, train_mask: bool) -> Result<Self, TrainError> {
        let get = |name: &'static str| map.get(name).copied();
        Ok(TrialParams {
            roi: RoiParams::from_named(get)?,
            mask_weights: if train_mask {
                Some(MaskWeights::from_named(get)?)
            } else {
                None
            },
        })
    }

    pub fn to_map(&self) -> BTreeMap<String, f64> {
        let mut out: BTreeMap<String, f64> = self
            .roi
            .named()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v as f64))
            .collect();
        if let Some(w) = self.mask_weights {
            out.insert("w1".into(), w.w1 as f64);
            out.insert("w2".into(), w.w2 as f64);
        }
        out
    }
}

/// Pairs of views (indices into `views`): each scene's views shuffled with a seed of their
/// own (`seed` and the scene id, so adding a scene leaves the others' pairs alone) and taken
/// two by two; a scene with an odd count leaves its last shuffled view out.
pub fn make_pairs(views: &[ImageId], seed: u64) -> Vec<(usize, usize)> {
    let mut by_scene: BTreeMap<(Split, u32), Vec<usize>> = BTreeMap::new();
    for (i, id) in views.iter().enumerate() {
        by_scene.entry((id.split, id.scene_id)).or_default().push(i);
    }
    let mut pairs = Vec::new();
    for ((_, scene_id), mut list) in by_scene {
        list.sort_by_key(|&i| views[i].im_id);
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed ^ (scene_id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        list.shuffle(&mut rng);
        pairs.extend(list.chunks_exact(2).map(|c| (c[0], c[1])));
    }
    pairs
}

/// Disagreement of two world-from-object poses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairCost {
    pub t_m: f64,
    pub r_rad: f64,
    /// `t_m + w_r · r_rad`.
    pub cost: f64,
}

/// ‖t_a − t_b‖ + w_r · 2·acos|q_a·q_b|.
pub fn pair_cost(a: &Pose, b: &Pose, w_r: f64) -> PairCost {
    let t_m = (a.translation.as_dvec3() - b.translation.as_dvec3()).length();
    let qa = Quat::from_mat3(&a.rotation).normalize().as_dquat();
    let qb = Quat::from_mat3(&b.rotation).normalize().as_dquat();
    let r_rad = 2.0 * qa.dot(qb).abs().min(1.0).acos();
    PairCost {
        t_m,
        r_rad,
        cost: t_m + w_r * r_rad,
    }
}

/// The objective over all pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Consistency {
    /// Mean pair cost (the trial's value; minimised).
    pub value: f64,
    /// Views in pairs that had no estimate (each added the penalty).
    pub failed_views: usize,
    /// Means over the pairs where both views had an estimate (NaN when none had).
    pub mean_t_m: f64,
    pub mean_r_rad: f64,
    pub pair_costs: Vec<f64>,
}

/// The trial value from each view's world_from_object (`None`: no estimate).
pub fn consistency(
    world_from_object: &[Option<Pose>],
    pairs: &[(usize, usize)],
    cfg: &ObjectiveConfig,
) -> Consistency {
    let mut failed_views = 0;
    let (mut sum_t, mut sum_r, mut both) = (0.0, 0.0, 0usize);
    let pair_costs: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| {
            let pa = world_from_object.get(a).copied().flatten();
            let pb = world_from_object.get(b).copied().flatten();
            match (pa, pb) {
                (Some(pa), Some(pb)) => {
                    let c = pair_cost(&pa, &pb, cfg.w_r);
                    sum_t += c.t_m;
                    sum_r += c.r_rad;
                    both += 1;
                    c.cost
                }
                _ => {
                    let missing = usize::from(pa.is_none()) + usize::from(pb.is_none());
                    failed_views += missing;
                    missing as f64 * cfg.missing_view_penalty
                }
            }
        })
        .collect();
    let mean = |s: f64| if both > 0 { s / both as f64 } else { f64::NAN };
    Consistency {
        value: pair_costs.iter().sum::<f64>() / pair_costs.len().max(1) as f64,
        failed_views,
        mean_t_m: mean(sum_t),
        mean_r_rad: mean(sum_r),
        pair_costs,
    }
}

/// One view's result in a trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewResult {
    pub image: ImageId,
    pub world_from_object: Option<Pose>,
    /// Where this view's estimate puts the anchor p on the model (model frame, metres).
    pub p_model: Option<Vec3>,
    pub failure: Option<String>,
    pub ms: f64,
}

/// What one trial measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialEvaluation {
    pub params: TrialParams,
    pub consistency: Consistency,
    pub views: Vec<ViewResult>,
    pub ms: f64,
    /// Paired views whose images or camera could not be read (each also counted in
    /// [`Consistency::failed_views`], with the same penalty).
    pub unreadable_views: usize,
    /// The median over views of [`ViewResult::p_model`] as ROI parameters (`mx`, `my`, `mz`):
    /// where this trial's estimates say the keypoint's region lies in the model's box.
    pub anchor_in_box: Option<[f64; 3]>,
}

impl TrialEvaluation {
    /// The user attributes a trial records: failed view count (and how many of those could not
    /// be read), mean translation and rotation disagreement, and its duration.
    pub fn user_attrs(&self) -> BTreeMap<String, serde_json::Value> {
        let c = &self.consistency;
        let num = |v: f64| {
            serde_json::Number::from_f64(v)
                .map(serde_json::Value::Number)
                .unwrap_or(serde_json::Value::Null)
        };
        [
            (ATTR_FAILED_VIEWS, serde_json::Value::from(c.failed_views)),
            (
                ATTR_UNREADABLE_VIEWS,
                serde_json::Value::from(self.unreadable_views),
            ),
            ("mean_t_m", num(c.mean_t_m)),
            ("mean_r_rad", num(c.mean_r_rad)),
            ("trial_ms", num(self.ms)),
            (
                ATTR_ANCHOR_IN_BOX,
                self.anchor_in_box
                    .map(|a| serde_json::Value::Array(a.iter().map(|&v| num(v)).collect()))
                    .unwrap_or(serde_json::Value::Null),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// The anchor of a view for these parameters: the cached mask (or, with mask weights, the
/// blend's mask) cut to the trial's ROI around the keypoint, and its p.
fn anchor_of(
    view: &TrainView,
    per: &ViewPerception,
    params: &TrialParams,
    cfg: &TrainConfig,
    bounds: &crate::mesh::Bounds,
) -> Result<(Vec3, Vec<bool>), String> {
    let blended = match (params.mask_weights, &per.masks_u8) {
        (Some(w), Some(masks)) => Some(choose_mask(
            masks,
            &MaskChoice::Blend { w1: w.w1, w2: w.w2 },
        )),
        _ => {
            // The cached p says whether the chosen mask gives a position at all.
            per.p_camera.clone()?;
            None
        }
    };
    crate::pose::anchor_from_mask(
        blended.as_deref().unwrap_or(&per.chosen),
        per.keypoint_uv,
        &view.depth,
        &view.intrinsics,
        cfg.estimator.anchor_reach_m(&params.roi, bounds),
        &cfg.perception.position,
    )
    .map_err(|e| error_chain(&e))
}

/// Estimates every paired view's pose with `params` and scores the pairs' consistency.
pub fn evaluate(
    renderer: &mut Renderer,
    model: &ObjectModel,
    set: &TrainSet,
    params: &TrialParams,
    cfg: &TrainConfig,
) -> TrialEvaluation {
    let started = Instant::now();
    let mut used = vec![false; set.views.len()];
    for &(a, b) in &set.pairs {
        used[a] = true;
        used[b] = true;
    }
    // The estimate job renders the mesh cropped to its ROI; a trial does the same with its own.
    let cropped =
        if cfg.estimator.mesh_crop_diameters > 0.0 && model.cropped_for != Some(params.roi) {
            Some(
                model
                    .cropped_to(renderer, &params.roi, &cfg.estimator)
                    .map_err(|e| error_chain(&e)),
            )
        } else {
            None
        };
    let model: Result<&ObjectModel, String> = match &cropped {
        Some(Ok(m)) => Ok(m),
        Some(Err(e)) => Err(format!("cannot crop the model to the trial's ROI: {e}")),
        None => Ok(model),
    };
    let mut world = vec![None; set.views.len()];
    let mut views = Vec::new();
    for (i, view) in set.views.iter().enumerate().filter(|(i, _)| used[*i]) {
        let t0 = Instant::now();
        let result = (|| -> Result<(Pose, Vec3), String> {
            let model = model.clone()?;
            let per = view.perception.as_ref().map_err(|e| e.clone())?;
            let (p, mask) = anchor_of(view, per, params, cfg, &model.bounds)?;
            let mask = &mask;
            let obs = Observation {
                rgb: &view.rgb,
                depth: &view.depth,
                intrinsics: &view.intrinsics,
            };
            let anchor = Anchor {
                p_camera: p,
                mask: Some(mask),
            };
            let e = pose::estimate(renderer, model, obs, &anchor, &params.roi, &cfg.estimator)
                .map_err(|e| error_chain(&e))?;
            Ok((
                view.world_from_camera.compose(&e.camera_from_object),
                e.camera_from_object.inverse().transform_point(p),
            ))
        })();
        world[i] = result.as_ref().ok().map(|r| r.0);
        views.push(ViewResult {
            image: view.id,
            world_from_object: world[i],
            p_model: result.as_ref().ok().map(|r| r.1),
            failure: result.err(),
            ms: t0.elapsed().as_secs_f64() * 1000.0,
        });
    }
    let anchor_in_box = model.ok().and_then(|m| {
        let points: Vec<Vec3> = views.iter().filter_map(|v| v.p_model).collect();
        let centre = median_point(&points)?;
        let r = RoiParams::from_centre_diameter(&m.bounds, centre, 0.0);
        Some([r.mx as f64, r.my as f64, r.mz as f64])
    });
    TrialEvaluation {
        params: *params,
        consistency: consistency(&world, &set.pairs, &cfg.objective),
        views,
        ms: started.elapsed().as_secs_f64() * 1000.0,
        unreadable_views: set
            .views
            .iter()
            .zip(&used)
            .filter(|(v, used)| **used && v.unreadable)
            .count(),
        anchor_in_box,
    }
}

/// The per-axis median of `points`, or None when there are none.
fn median_point(points: &[Vec3]) -> Option<Vec3> {
    if points.is_empty() {
        return None;
    }
    let axis = |f: fn(&Vec3) -> f32| {
        let mut v: Vec<f32> = points.iter().map(f).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    Some(Vec3::new(axis(|p| p.x), axis(|p| p.y), axis(|p| p.z)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Mat3;

    fn id(scene_id: u32, im_id: u32) -> ImageId {
        ImageId {
            split: Split::Train,
            scene_id,
            im_id,
        }
    }

    #[test]
    fn pairs_stay_within_scenes_and_follow_the_seed() {
        let views: Vec<ImageId> = (1..=5)
            .flat_map(|s| (0..8).map(move |i| id(s, i)))
            .collect();
        let pairs = make_pairs(&views, 0);
        assert_eq!(pairs.len(), 20);
        let mut seen = vec![0; views.len()];
        for &(a, b) in &pairs {
            assert_eq!(views[a].scene_id, views[b].scene_id);
            seen[a] += 1;
            seen[b] += 1;
        }
        assert!(
            seen.iter().all(|&n| n == 1),
            "every view in exactly one pair"
        );
        assert_eq!(make_pairs(&views, 0), pairs);
        assert_ne!(make_pairs(&views, 1), pairs);
        // A scene of 3 views makes one pair.
        assert_eq!(make_pairs(&[id(1, 0), id(1, 1), id(1, 2)], 0).len(), 1);
    }

    #[test]
    fn pair_cost_adds_metres_and_weighted_radians() {
        let a = Pose::new(Mat3::IDENTITY, Vec3::new(0.1, 0.0, 0.3));
        let b = Pose::new(
            crate::geometry::rotation_from_axis_angle(Vec3::Z, 0.2),
            Vec3::new(0.1, 0.01, 0.3),
        );
        let c = pair_cost(&a, &b, 0.1);
        assert!((c.t_m - 0.01).abs() < 1e-7, "{c:?}");
        assert!((c.r_rad - 0.2).abs() < 1e-5, "{c:?}");
        assert!((c.cost - 0.03).abs() < 1e-5, "{c:?}");
        // q and −q are the same rotation.
        let flip = Pose::new(
            crate::geometry::rotation_from_axis_angle(Vec3::X, std::f32::consts::PI * 1.999),
            a.translation,
        );
        assert!(pair_cost(&a, &flip, 0.1).r_rad < 0.01);
    }

    #[test]
    fn a_missing_view_adds_the_stated_penalty() {
        let p = Pose::IDENTITY;
        let cfg = ObjectiveConfig::default();
        let c = consistency(&[Some(p), None, Some(p), Some(p)], &[(0, 1), (2, 3)], &cfg);
        assert_eq!(c.failed_views, 1);
        assert!((c.value - 0.25).abs() < 1e-12, "{c:?}");
        assert_eq!(c.pair_costs, vec![0.5, 0.0]);
        let none = consistency(&[None, None], &[(0, 1)], &cfg);
        assert_eq!((none.failed_views, none.value), (2, 1.0));
        assert!(none.mean_t_m.is_nan());
    }

    #[test]
    fn params_read_by_name_and_refuse_out_of_range() {
        let mut map: BTreeMap<String, f64> = // Exact in f32, so the round trip through RoiParams is exact too.
            [("mx", 0.125), ("my", 0.25), ("mz", 0.375), ("md", 0.5)]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        let p = TrialParams::from_map(&map, false).unwrap();
        assert_eq!((p.roi.my, p.mask_weights), (0.25, None));
        assert_eq!(p.to_map(), map);
        let e = TrialParams::from_map(&map, true).unwrap_err().to_string();
        assert!(e.contains("`w1` is missing"), "{e}");
        map.insert("md".into(), 1.5);
        let e = TrialParams::from_map(&map, false).unwrap_err().to_string();
        assert!(e.contains("`md` = 1.5"), "{e}");
    }

    #[test]
    fn the_anchor_location_is_a_per_axis_median() {
        let pts = [
            Vec3::new(0.0, 5.0, 1.0),
            Vec3::new(1.0, 4.0, 100.0),
            Vec3::new(2.0, 3.0, 2.0),
        ];
        assert_eq!(median_point(&pts), Some(Vec3::new(1.0, 4.0, 2.0)));
        assert_eq!(median_point(&pts[..2]), Some(Vec3::new(0.5, 4.5, 50.5)));
        assert_eq!(median_point(&[]), None);
    }
}
