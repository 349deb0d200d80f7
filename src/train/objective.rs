//! The two-view consistency objective (PartPose III-D): which views are paired, what a pair
//! costs, and how one trial turns ROI parameters into a value.
//!
//! An articulated object (one with `models/obj_XXXXXX.urdf`) runs the joint search after each
//! view's pose, as the estimate job does: its anchor part is the link the trial's ROI centre
//! falls in ([`anchor_link`]), so the ROI's offset (mx, my, mz) in the search space also
//! chooses which part is the anchor. A pair then also costs its joint states' disagreement.

use super::{
    choose_mask, error_chain, ObjectiveConfig, TrainConfig, TrainError, TrainSet, TrainView,
    ViewPerception, ATTR_ANCHOR_IN_BOX, ATTR_ANCHOR_LINK, ATTR_FAILED_VIEWS, ATTR_MEAN_JOINT_M,
    ATTR_MEAN_JOINT_RAD, ATTR_UNREADABLE_VIEWS, ATTR_VIEW_POSES,
};
use crate::articulated::JointKind;
use crate::dataset::{ImageId, Split};
use crate::geometry::Pose;
use crate::perception::Observation;
use crate::pipeline::ArticulatedObject;
use crate::pose::joints::{anchor_link, estimate_joints, LinkMeshes};
use crate::pose::{self, Anchor, EstimatorConfig, ObjectModel};
use crate::render::Renderer;
use crate::roi::{MaskWeights, RoiParams, MASK_PARAMS, ROI_PARAMS};
use crate::segment::MaskChoice;
use glam::{Quat, Vec3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;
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

/// Disagreement of two world-from-object poses (and, for an articulated object, joint states).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairCost {
    pub t_m: f64,
    pub r_rad: f64,
    /// Sum over the revolute joints of |q_a − q_b| (radians, the shorter way round) and over
    /// the prismatic joints (metres); 0 for a rigid object.
    #[serde(default)]
    pub joint_rad: f64,
    #[serde(default)]
    pub joint_m: f64,
    /// `t_m + w_r · r_rad`, plus `w_r · joint_rad + joint_m` for an articulated object.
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
        joint_rad: 0.0,
        joint_m: 0.0,
        cost: t_m + w_r * r_rad,
    }
}

/// [`pair_cost`] plus the joint states' disagreement (`qa`, `qb`: one entry per joint, as
/// `kinds`): per movable joint |q_a − q_b|, a revolute one's in radians weighted by w_r like
/// the rotation term, a prismatic one's in metres like the translation term, so the cost
/// keeps its units.
pub fn articulated_pair_cost(
    a: &Pose,
    b: &Pose,
    qa: &[f32],
    qb: &[f32],
    kinds: &[JointKind],
    w_r: f64,
) -> PairCost {
    let mut c = pair_cost(a, b, w_r);
    for ((kind, &x), &y) in kinds.iter().zip(qa).zip(qb) {
        let d = (x as f64 - y as f64).abs();
        match kind {
            // A continuous joint's states ±π apart are one rotation.
            JointKind::Revolute => {
                let d = d.rem_euclid(std::f64::consts::TAU);
                c.joint_rad += d.min(std::f64::consts::TAU - d);
            }
            JointKind::Prismatic => c.joint_m += d,
            JointKind::Fixed => {}
        }
    }
    c.cost += w_r * c.joint_rad + c.joint_m;
    c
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
    /// An articulated object's mean |q_a − q_b| over those pairs and over its revolute joints
    /// (radians) and its prismatic joints (metres); `None` for a rigid object or a model
    /// without joints of that kind.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_joint_rad: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_joint_m: Option<f64>,
    pub pair_costs: Vec<f64>,
}

/// An articulated object's joint states per view (one entry per joint; `None`: no estimate)
/// and its joints' kinds.
#[derive(Debug, Clone, Copy)]
pub struct ViewJoints<'a> {
    pub kinds: &'a [JointKind],
    pub states: &'a [Option<Vec<f32>>],
}

/// The trial value from each view's world_from_object (`None`: no estimate).
pub fn consistency(
    world_from_object: &[Option<Pose>],
    pairs: &[(usize, usize)],
    cfg: &ObjectiveConfig,
) -> Consistency {
    consistency_with_joints(world_from_object, None, pairs, cfg)
}

/// [`consistency`], with an articulated object's joint states: each pair costs
/// [`articulated_pair_cost`], and a view without states counts as one without an estimate.
pub fn consistency_with_joints(
    world_from_object: &[Option<Pose>],
    joints: Option<ViewJoints<'_>>,
    pairs: &[(usize, usize)],
    cfg: &ObjectiveConfig,
) -> Consistency {
    let mut failed_views = 0;
    let (mut sum_t, mut sum_r, mut both) = (0.0, 0.0, 0usize);
    let (mut sum_jr, mut sum_jm) = (0.0, 0.0);
    let view = |i: usize| -> Option<(Pose, Option<&[f32]>)> {
        let pose = world_from_object.get(i).copied().flatten()?;
        match joints {
            None => Some((pose, None)),
            Some(j) => Some((pose, Some(j.states.get(i)?.as_deref()?))),
        }
    };
    let pair_costs: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| {
            let (pa, pb) = (view(a), view(b));
            match (pa, pb) {
                (Some((pa, qa)), Some((pb, qb))) => {
                    let c = match (joints, qa, qb) {
                        (Some(j), Some(qa), Some(qb)) => {
                            articulated_pair_cost(&pa, &pb, qa, qb, j.kinds, cfg.w_r)
                        }
                        _ => pair_cost(&pa, &pb, cfg.w_r),
                    };
                    sum_t += c.t_m;
                    sum_r += c.r_rad;
                    sum_jr += c.joint_rad;
                    sum_jm += c.joint_m;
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
    let per_joint = |kind: JointKind, sum: f64| {
        let n = joints?.kinds.iter().filter(|&&k| k == kind).count();
        (n > 0).then(|| mean(sum) / n as f64)
    };
    Consistency {
        value: pair_costs.iter().sum::<f64>() / pair_costs.len().max(1) as f64,
        failed_views,
        mean_t_m: mean(sum_t),
        mean_r_rad: mean(sum_r),
        mean_joint_rad: per_joint(JointKind::Revolute, sum_jr),
        mean_joint_m: per_joint(JointKind::Prismatic, sum_jm),
        pair_costs,
    }
}

/// One view's result in a trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewResult {
    pub image: ImageId,
    pub world_from_object: Option<Pose>,
    /// Where this view's estimate puts the anchor p on the model (model frame, metres; for an
    /// articulated object, on the anchor part placed at the reference state).
    pub p_model: Option<Vec3>,
    /// An articulated object's joint states (one entry per joint).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_states: Option<Vec<f32>>,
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
    /// An articulated object's anchor link, the one the trial's ROI centre falls in (by name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor_link: Option<String>,
}

impl TrialEvaluation {
    /// The user attributes a trial records: failed view count (and how many of those could not
    /// be read), mean translation and rotation disagreement, and its duration; for an
    /// articulated object also the mean joint disagreement ([`ATTR_MEAN_JOINT_RAD`],
    /// [`ATTR_MEAN_JOINT_M`], for the kinds of joint it has) and the anchor link's name.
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
        .chain(c.mean_joint_rad.map(|v| (ATTR_MEAN_JOINT_RAD, num(v))))
        .chain(c.mean_joint_m.map(|v| (ATTR_MEAN_JOINT_M, num(v))))
        .chain(
            self.anchor_link
                .as_ref()
                .map(|l| (ATTR_ANCHOR_LINK, serde_json::Value::from(l.as_str()))),
        )
        .chain(std::iter::once((
            ATTR_VIEW_POSES,
            serde_json::Value::Array(self.views.iter().map(view_pose_record).collect()),
        )))
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// One view of [`ATTR_VIEW_POSES`]: its scene and image, and `world_R_object` (row-major, as
/// BOP writes rotations) with `world_t_object_m` (metres), or `failure`; an articulated
/// object's `joint_states` too.
fn view_pose_record(v: &ViewResult) -> serde_json::Value {
    let mut out = serde_json::json!({
        "scene_id": v.image.scene_id,
        "im_id": v.image.im_id,
    });
    match (&v.world_from_object, &v.failure) {
        (Some(pose), _) => {
            let r = pose.rotation.transpose().to_cols_array();
            let t = pose.translation;
            let round = |x: f32| serde_json::Value::from((x as f64 * 1e6).round() / 1e6);
            out["world_R_object"] = r.iter().map(|&x| round(x)).collect();
            out["world_t_object_m"] = [t.x, t.y, t.z].iter().map(|&x| round(x)).collect();
        }
        (None, failure) => {
            out["failure"] = serde_json::Value::from(failure.clone().unwrap_or_default());
        }
    }
    if let Some(q) = &v.joint_states {
        out["joint_states"] = serde_json::Value::from(q.clone());
    }
    out
}

/// An articulated object on one worker's renderer: the model from its URDF (loaded once per
/// study, shared by the workers) and its links, uploaded for the joint search on first use.
pub struct ArticulatedModel {
    pub object: Arc<ArticulatedObject>,
    links: Option<LinkMeshes>,
}

/// What the joint search of one trial uses: the object, its anchor link and the links' meshes.
#[derive(Clone, Copy)]
struct Anchored<'a> {
    object: &'a ArticulatedObject,
    links: &'a LinkMeshes,
    anchor: usize,
    /// The anchor link's pose in the object frame at the reference state.
    object_from_anchor: Pose,
}

impl ArticulatedModel {
    pub fn new(object: Arc<ArticulatedObject>) -> Self {
        ArticulatedModel {
            object,
            links: None,
        }
    }

    /// The anchor link of a ROI centred at `roi_centre` (object frame, reference state), its
    /// links uploaded on first use.
    fn anchored(
        &mut self,
        renderer: &mut Renderer,
        roi_centre: Vec3,
        estimator: &EstimatorConfig,
    ) -> Result<Anchored<'_>, String> {
        let cfg = &estimator.joints;
        let (model, q_ref) = (&self.object.model, &self.object.q_ref);
        let anchor = anchor_link(model, q_ref, roi_centre, cfg).map_err(|e| error_chain(&e))?;
        if self.links.is_none() {
            let points = estimator
                .inner_loop
                .uses_points(renderer.is_cpu())
                .then_some(&estimator.view_model);
            let links = LinkMeshes::upload(renderer, model, q_ref, cfg, points)
                .map_err(|e| format!("cannot upload the links: {}", error_chain(&e)))?;
            self.links = Some(links);
        }
        let links = self
            .links
            .as_ref()
            .ok_or("the links' meshes were not uploaded")?;
        let object_from_anchor = model
            .object_from_links(q_ref)
            .get(anchor)
            .copied()
            .ok_or("the anchor link is not in the model")?;
        Ok(Anchored {
            object: &self.object,
            links,
            anchor,
            object_from_anchor,
        })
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

/// Estimates every paired view's pose with `params` and scores the pairs' consistency. With
/// `articulated` (the object has a URDF) each view's pose is followed by the joint search,
/// anchored on the link the ROI's centre falls in; its object pose is the view's, and the
/// pairs also score their joint states ([`consistency_with_joints`]).
pub fn evaluate(
    renderer: &mut Renderer,
    model: &ObjectModel,
    articulated: Option<&mut ArticulatedModel>,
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
    // The anchor part is the link the trial's ROI centre falls in: the ROI's offset chooses it.
    let joints = articulated.map(|a| {
        let centre = params.roi.centre(&model.clone()?.bounds);
        a.anchored(renderer, centre, &cfg.estimator)
    });
    let mut world = vec![None; set.views.len()];
    let mut states = vec![None; set.views.len()];
    let mut views = Vec::new();
    for (i, view) in set.views.iter().enumerate().filter(|(i, _)| used[*i]) {
        let t0 = Instant::now();
        let result = (|| -> Result<(Pose, Vec3, Option<Vec<f32>>), String> {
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
            let Some(joints) = &joints else {
                return Ok((
                    view.world_from_camera.compose(&e.camera_from_object),
                    e.camera_from_object.inverse().transform_point(p),
                    None,
                ));
            };
            let a = joints.clone()?;
            let j = estimate_joints(
                renderer,
                &a.object.model,
                a.links,
                obs,
                &e.camera_from_object,
                &a.object.q_ref,
                &cfg.estimator.fine_score,
                &cfg.estimator.joints,
            )
            .map_err(|e| format!("joint search: {}", error_chain(&e)))?;
            // p on the anchor part, placed where the reference model has it (where the ROI's
            // parameters are measured).
            let camera_from_anchor = j.camera_from_links.get(a.anchor).ok_or("no anchor pose")?;
            let p_model = a
                .object_from_anchor
                .transform_point(camera_from_anchor.inverse().transform_point(p));
            Ok((
                view.world_from_camera.compose(&j.camera_from_object),
                p_model,
                Some(j.q),
            ))
        })();
        world[i] = result.as_ref().ok().map(|r| r.0);
        states[i] = result.as_ref().ok().and_then(|r| r.2.clone());
        views.push(ViewResult {
            image: view.id,
            world_from_object: world[i],
            p_model: result.as_ref().ok().map(|r| r.1),
            joint_states: states[i].clone(),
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
    let articulated = joints.is_some();
    let anchored = joints.and_then(Result::ok);
    let kinds: Vec<JointKind> = anchored
        .map(|a| a.object.model.joints.iter().map(|j| j.kind).collect())
        .unwrap_or_default();
    let view_joints = articulated.then_some(ViewJoints {
        kinds: &kinds,
        states: &states,
    });
    TrialEvaluation {
        params: *params,
        consistency: consistency_with_joints(&world, view_joints, &set.pairs, &cfg.objective),
        views,
        ms: started.elapsed().as_secs_f64() * 1000.0,
        unreadable_views: set
            .views
            .iter()
            .zip(&used)
            .filter(|(v, used)| **used && v.unreadable)
            .count(),
        anchor_in_box,
        anchor_link: anchored
            .and_then(|a| a.object.model.links.get(a.anchor))
            .map(|l| l.name.clone()),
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
    fn an_articulated_pair_adds_its_joints_in_the_pose_terms_units() {
        // 3 mm and 0.1 rad apart; a revolute joint at 0.5 and 0.6 rad, a prismatic one at 20
        // and 25 mm, a fixed one (ignored whatever its entries).
        let a = Pose::new(Mat3::IDENTITY, Vec3::new(0.1, 0.0, 0.3));
        let b = Pose::new(
            crate::geometry::rotation_from_axis_angle(Vec3::X, 0.1),
            Vec3::new(0.1, 0.003, 0.3),
        );
        let kinds = [JointKind::Revolute, JointKind::Prismatic, JointKind::Fixed];
        let c = articulated_pair_cost(&a, &b, &[0.5, 0.02, 0.0], &[0.6, 0.025, 0.3], &kinds, 0.1);
        assert!((c.joint_rad - 0.1).abs() < 1e-6, "{c:?}");
        assert!((c.joint_m - 0.005).abs() < 1e-8, "{c:?}");
        // 0.003 m + 0.1 · 0.1 rad + 0.1 · 0.1 rad + 0.005 m.
        assert!((c.cost - 0.028).abs() < 1e-6, "{c:?}");
        // The rigid terms are the rigid pair's, bit for bit, and a rigid pair has no joint terms.
        let rigid = pair_cost(&a, &b, 0.1);
        assert_eq!((c.t_m, c.r_rad), (rigid.t_m, rigid.r_rad));
        assert_eq!(rigid.cost, rigid.t_m + 0.1 * rigid.r_rad);
        assert_eq!((rigid.joint_rad, rigid.joint_m), (0.0, 0.0));
        // A continuous joint's states either side of ±π are 2π − 6.2 rad apart.
        let wrap = articulated_pair_cost(&a, &a, &[3.1], &[-3.1], &[JointKind::Revolute], 0.1);
        assert!((wrap.joint_rad - (std::f64::consts::TAU - 6.2)).abs() < 1e-6);
    }

    #[test]
    fn joint_consistency_averages_per_joint_and_needs_every_views_states() {
        let p = Pose::IDENTITY;
        let cfg = ObjectiveConfig::default();
        let world = [Some(p), Some(p), Some(p), Some(p)];
        let pairs = [(0, 1), (2, 3)];
        let kinds = [JointKind::Revolute, JointKind::Revolute];
        let states = [
            Some(vec![0.0, 0.0]),
            Some(vec![0.2, 0.4]),
            Some(vec![1.0, 1.0]),
            None,
        ];
        let joints = ViewJoints {
            kinds: &kinds,
            states: &states,
        };
        let c = consistency_with_joints(&world, Some(joints), &pairs, &cfg);
        // Pair 0: 0.1 · (0.2 + 0.4); pair 1: view 3 has no states, one missing view.
        assert_eq!(c.failed_views, 1);
        assert!((c.pair_costs[0] - 0.06).abs() < 1e-7, "{c:?}");
        assert_eq!(c.pair_costs[1], cfg.missing_view_penalty);
        assert!((c.mean_joint_rad.unwrap() - 0.3).abs() < 1e-7, "{c:?}");
        assert_eq!(c.mean_joint_m, None);
        // A rigid object's consistency is the one without joints, and records none.
        let rigid = consistency(&world, &pairs, &cfg);
        assert_eq!(rigid, consistency_with_joints(&world, None, &pairs, &cfg));
        assert_eq!((rigid.value, rigid.mean_joint_rad), (0.0, None));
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

    #[test]
    fn each_views_pose_is_recorded_row_major_in_metres_or_with_its_failure() {
        let turned = Pose::new(
            Mat3::from_rotation_z(std::f32::consts::FRAC_PI_2),
            Vec3::new(0.1, -0.2, 0.75),
        );
        let view = |im_id, pose: Option<Pose>, failure: Option<&str>| ViewResult {
            image: id(3, im_id),
            world_from_object: pose,
            p_model: None,
            joint_states: None,
            failure: failure.map(str::to_string),
            ms: 1.0,
        };
        let eval = TrialEvaluation {
            params: TrialParams {
                roi: RoiParams::from_named(|_| Some(0.5)).unwrap(),
                mask_weights: None,
            },
            consistency: consistency(
                &[Some(turned), None],
                &[(0, 1)],
                &ObjectiveConfig::default(),
            ),
            views: vec![
                view(4, Some(turned), None),
                view(5, None, Some("no keypoint")),
            ],
            ms: 2.0,
            unreadable_views: 0,
            anchor_in_box: None,
            anchor_link: None,
        };
        let attrs = eval.user_attrs();
        let views = attrs[ATTR_VIEW_POSES].as_array().unwrap();
        assert_eq!(views.len(), 2);
        assert_eq!(views[0]["scene_id"], 3);
        assert_eq!(views[0]["im_id"], 4);
        let numbers = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        // A quarter turn about z maps x to y: its first row is (0, -1, 0).
        let r = numbers(&views[0]["world_R_object"]);
        let expected = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        for (a, b) in r.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{r:?}");
        }
        assert_eq!(
            numbers(&views[0]["world_t_object_m"]),
            vec![0.1, -0.2, 0.75]
        );
        assert_eq!(views[1]["failure"], "no keypoint");
        assert!(views[1].get("world_R_object").is_none());
    }
}
