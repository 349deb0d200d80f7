//! The pipeline for one (image, object) and for a batch: perception → ROI → pose, composed
//! once for every command.
//!
//! Owns the [`Worker`] (one renderer, the stage models and the caches one thread needs), the
//! choice of each object's ROI by method ([`Method::roi`]), the (image, object) pairs of a
//! split ([`pairs`]) and the ordered parallel batch ([`batch`]). Owns no stage's internals:
//! those are [`crate::perception`], [`crate::roi`] and [`crate::pose`].

pub mod batch;
pub mod track;

use crate::articulated::Articulated;
use crate::dataset::{Dataset, DepthImage, GtInstance, ImageId, MaskKind, Split};
use crate::features::FeatureExtractor;
use crate::geometry::{rotation_error_rad, Intrinsics, Pose};
use crate::perception::{self, Observation, PerceptionConfig, Reference};
use crate::pose::joints::{anchor_link, estimate_joints, JointEstimate, LinkMeshes};
use crate::pose::viewmodel::ViewModel;
use crate::pose::{self, Anchor, EstimatorConfig, ObjectModel};
use crate::render::{RenderConfig, Renderer};
use crate::roi::{RoiChoice, RoiFile, RoiParams, RoiSpec};
use crate::segment::Segmenter;
use crate::stages::Stages;
use anyhow::Context;
use std::collections::btree_map::Entry;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// One scene's ground truth by image id.
pub type SceneGt = BTreeMap<u32, Vec<GtInstance>>;

/// The method flags, as the ROI choice and the anchor need them.
#[derive(Debug, Clone, Copy, Default)]
pub struct Method {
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

    /// The ROI of one object: the baselines' whole box; else `spec` (`--roi`), falling back to
    /// the whole box for an object it has nothing for; else the learned ROI in `trials` when it
    /// was learned on this dataset's mesh ([`RoiChoice::learned_or_whole_box`]). `force_roi`
    /// (`--force-roi`) takes a roi.json learned for another object or mesh anyway.
    pub fn roi(
        &self,
        spec: Option<&RoiSpec>,
        force_roi: bool,
        trials: &Path,
        ds: &Dataset,
        obj_id: u32,
    ) -> anyhow::Result<RoiChoice> {
        if self.whole_object {
            return Ok(RoiChoice::whole_box(
                2,
                "whole-object baseline (whole box)".into(),
            ));
        }
        if self.training_free {
            return Ok(RoiChoice::whole_box(0, "training-free (whole box)".into()));
        }
        Ok(
            match (
                spec,
                spec.map(|s| s.resolve(ds, obj_id, force_roi))
                    .transpose()?
                    .flatten(),
            ) {
                (None, _) => RoiChoice::learned_or_whole_box(trials, ds, obj_id, force_roi)?,
                (Some(_), Some(choice)) => choice,
                // Only a trials folder can lack the object.
                (Some(spec), None) => {
                    let missing = match spec {
                        RoiSpec::Dir(dir) => RoiFile::path_for(dir, obj_id).display().to_string(),
                        other => format!("{other:?}"),
                    };
                    RoiChoice::whole_box(0, format!("default whole box (no {missing})"))
                }
            },
        )
    }
}

/// One image's pixels and camera.
pub struct Frame {
    pub id: ImageId,
    pub rgb: image::RgbImage,
    pub depth: DepthImage,
    pub k: Intrinsics,
}

impl Frame {
    pub fn read(ds: &Dataset, id: ImageId) -> anyhow::Result<Frame> {
        Ok(Frame {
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
pub struct Outcome {
    pub estimate: pose::PoseEstimate,
    pub perception_ms: f64,
    pub p_camera: glam::Vec3,
    pub mask_px: usize,
    /// The final rescoring's score of [`AnchorOptions::truth`], when given.
    pub truth_score: Option<pose::ScoreBreakdown>,
    /// `Some` when the rescoring mesh was decimated to its budget.
    pub rescoring_decimated: Option<pose::Decimation>,
    /// An articulated object's joint search (its `camera_from_object` supersedes the pose
    /// stage's), with the anchor link's index.
    pub joints: Option<(usize, JointEstimate)>,
    /// The keypoint matches posed, in the transfer's order (empty with the ground-truth
    /// mask); the estimate is the one of the highest [`pose::KeypointChoice::merit`].
    pub keypoints: Vec<KeypointTry>,
}

/// One keypoint match the pose stage was run from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KeypointTry {
    /// The match in the image (pixels) and its descriptor similarity.
    pub uv: [f32; 2],
    pub similarity: f32,
    /// The ROI position built from its mask (camera frame, mm).
    pub p_camera_mm: [f32; 3],
    /// The pose stage's final score from it, and its best coarse hypothesis's score.
    pub score: f32,
    pub coarse_score: Option<f32>,
    /// An articulated object's joint-search composite score from this match's estimate, when
    /// several matches were judged by it (the highest is the line's estimate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_score: Option<f32>,
}

/// An articulated object on one renderer: its model, reference state and, once the joint
/// search needed them, its uploaded links.
pub struct ArticulatedObject {
    pub model: Articulated,
    /// The state `models/obj_XXXXXX.ply` shows: every joint at 0, clamped into its limits.
    pub q_ref: Vec<f32>,
    links: Option<LinkMeshes>,
}

impl ArticulatedObject {
    pub fn load(path: &Path) -> anyhow::Result<ArticulatedObject> {
        let model = crate::articulated::urdf::load(path)?;
        let mut q_ref = vec![0.0; model.joints.len()];
        model.clamp(&mut q_ref);
        Ok(ArticulatedObject {
            model,
            q_ref,
            links: None,
        })
    }

    /// The anchor link for a ROI centred at `roi_centre` (object frame), alone, in the object
    /// frame at the reference state.
    pub fn anchor_mesh(
        &self,
        roi_centre: glam::Vec3,
        cfg: &crate::pose::joints::JointSearchConfig,
    ) -> anyhow::Result<crate::mesh::Mesh> {
        let anchor = anchor_link(&self.model, &self.q_ref, roi_centre, cfg)?;
        let pose = self.model.object_from_links(&self.q_ref)[anchor];
        Ok(self.model.links[anchor].mesh.transformed(&pose))
    }
}

/// How a full estimate finds its anchor.
#[derive(Debug, Clone, Copy, Default)]
pub struct AnchorOptions {
    pub method: Method,
    /// Ground-truth instance index for `--gt-rigid-mask`; `Some(None)` = asked for but absent.
    pub gt_rigid_mask: Option<Option<usize>>,
    pub reference_from: Option<u32>,
    /// The ground-truth pose, scored beside the estimate as a diagnostic: a failure whose
    /// truth scores higher than the estimate is a search miss, one whose truth scores lower is
    /// the score's (the ROI's) fault.
    pub truth: Option<Pose>,
}

/// The front end of one thread: the two model-backed stages and the references they have
/// described, by object.
pub struct Perceiver {
    features: Box<dyn FeatureExtractor>,
    segmenter: Box<dyn Segmenter>,
    references: BTreeMap<u32, Reference>,
}

impl Perceiver {
    pub fn new(stages: &Stages) -> anyhow::Result<Perceiver> {
        let (features, segmenter) = stages.build()?;
        Ok(Perceiver {
            features,
            segmenter,
            references: BTreeMap::new(),
        })
    }

    /// Keypoint transfer and segmentation of `obj_id` in one image, with the reference of
    /// `reference_from` (default: the object's own), held to the object's size.
    pub fn perceive(
        &mut self,
        ds: &Dataset,
        obs: Observation<'_>,
        obj_id: u32,
        reference_from: Option<u32>,
        cfg: &PerceptionConfig,
    ) -> anyhow::Result<perception::Perception> {
        let ref_obj = reference_from.unwrap_or(obj_id);
        if let Entry::Vacant(slot) = self.references.entry(ref_obj) {
            slot.insert(perception::load_reference(
                ds,
                ref_obj,
                self.features.as_mut(),
            )?);
        }
        Ok(perception::perceive(
            self.features.as_mut(),
            self.segmenter.as_mut(),
            &self.references[&ref_obj],
            obs,
            cfg,
            perception::object_size(ds, obj_id),
        )?)
    }

    /// Segmentation at another of `first`'s keypoint matches.
    pub fn perceive_at(
        &mut self,
        ds: &Dataset,
        obs: Observation<'_>,
        obj_id: u32,
        cfg: &PerceptionConfig,
        first: &perception::Perception,
        keypoint: crate::features::Match,
    ) -> anyhow::Result<perception::Perception> {
        Ok(perception::perceive_at(
            self.segmenter.as_mut(),
            obs,
            cfg,
            perception::object_size(ds, obj_id),
            first,
            keypoint,
        )?)
    }
}

/// What one thread owns: a renderer (wgpu resources are per renderer), the front end, and the
/// meshes uploaded per (object, ROI).
pub struct Worker {
    pub renderer: Renderer,
    pub perceiver: Perceiver,
    /// Uploaded models by object and the ROI their meshes were cropped to (f32 bits).
    models: BTreeMap<(u32, [u32; 4]), ObjectModel>,
    /// Meshes that could not be loaded, by object: the same reason for every later pair,
    /// without loading the file again.
    unloadable: BTreeMap<u32, String>,
    /// Articulated objects by id (`None`: the object has no URDF).
    articulated: BTreeMap<u32, Option<ArticulatedObject>>,
    /// Where the viewpoint models' visibility is cached between runs (`None`: worked out
    /// as each viewpoint is first met, and forgotten).
    pub view_cache: Option<std::path::PathBuf>,
    /// Warnings since the last [`Worker::take_warnings`] (a visibility cache that could not
    /// be written): the caller reports them in its own log format.
    warnings: Vec<String>,
}

/// Reads `vm`'s visibility from the cache folder `dir`, or works it out and writes it there.
/// A cache is only a cache: one that fails is a warning, and the model works out what it
/// needs without it.
fn use_view_cache(dir: Option<&std::path::Path>, vm: &ViewModel, warnings: &mut Vec<String>) {
    if let Some(dir) = dir {
        if let Err(e) = vm.use_cache(dir) {
            warnings.push(e.to_string());
        }
    }
}

fn model_key(obj_id: u32, roi: &RoiParams) -> (u32, [u32; 4]) {
    (obj_id, roi.key())
}

impl Worker {
    pub fn new(stages: &Stages, render: RenderConfig) -> anyhow::Result<Worker> {
        Ok(Worker {
            renderer: Renderer::new(render)?,
            perceiver: Perceiver::new(stages)?,
            models: BTreeMap::new(),
            unloadable: BTreeMap::new(),
            articulated: BTreeMap::new(),
            view_cache: None,
            warnings: Vec::new(),
        })
    }

    /// The warnings gathered since the last call.
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    /// The same worker caching viewpoint visibility in `dir` (see [`Worker::view_cache`]).
    pub fn with_view_cache(mut self, dir: Option<std::path::PathBuf>) -> Worker {
        self.view_cache = dir;
        self
    }

    pub fn feature_name(&self) -> String {
        self.perceiver.features.name()
    }

    pub fn segmenter_name(&self) -> String {
        self.perceiver.segmenter.name()
    }

    /// Uploads the object's meshes, cropped to the choice's ROI (to its rigid-part box when
    /// it has one), once per (object, ROI).
    pub fn ensure_model(
        &mut self,
        ds: &Dataset,
        obj_id: u32,
        choice: &RoiChoice,
        cfg: &EstimatorConfig,
    ) -> anyhow::Result<()> {
        let roi = &choice.roi;
        if let Some(reason) = self.unloadable.get(&obj_id) {
            anyhow::bail!("{reason}");
        }
        let key = model_key(obj_id, roi);
        if !self.models.contains_key(&key) {
            let mesh = ds.load_mesh(obj_id).inspect_err(|e| {
                self.unloadable.insert(obj_id, e.to_string());
            })?;
            let part = if cfg.joints.pose_anchor_only {
                match self.articulated(ds, obj_id) {
                    Ok(Some(object)) => {
                        Some(object.anchor_mesh(roi.centre(&mesh.bounds()), &cfg.joints)?)
                    }
                    Ok(None) => None,
                    Err(e) => {
                        self.unloadable.insert(obj_id, format!("{e:#}"));
                        return Err(e);
                    }
                }
            } else {
                None
            };
            // An articulated object's box is one link's; its links are posed by the joint
            // search, so its meshes stay the ROI sphere's.
            let part_box = choice.part_box.as_ref().filter(|_| {
                cfg.crop_to_part_box && !matches!(self.articulated(ds, obj_id), Ok(Some(_)))
            });
            let model = match &part {
                // An articulated object's free part is posed alone: the other parts are
                // elsewhere than the reference model has them.
                Some(part) => ObjectModel::for_part(
                    &mut self.renderer,
                    obj_id,
                    part,
                    mesh.bounds(),
                    Some(roi),
                    cfg,
                )?,
                None => ObjectModel::for_roi(
                    &mut self.renderer,
                    obj_id,
                    &mesh,
                    Some(roi),
                    part_box,
                    cfg,
                )?,
            };
            if let Some(points) = &model.points {
                use_view_cache(self.view_cache.as_deref(), points, &mut self.warnings);
            }
            self.models.insert(key, model);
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

    /// The anchor (p and its mask) of one perception, as the method takes it.
    #[allow(clippy::too_many_arguments)]
    fn anchor_of(
        &mut self,
        per: &perception::Perception,
        img: &Frame,
        obj_id: u32,
        choice: &RoiChoice,
        cfg: &EstimatorConfig,
        opts: AnchorOptions,
        pcfg: &PerceptionConfig,
    ) -> anyhow::Result<(glam::Vec3, Vec<bool>)> {
        if opts.method.whole_object {
            return Ok(pose::anchor_whole_object(&per.masks, &img.depth, &img.k)?);
        }
        let (_, model) = self.model(obj_id, &choice.roi)?;
        Ok(pose::anchor_from_mask(
            &per.chosen,
            per.keypoint_uv,
            &img.depth,
            &img.k,
            cfg.anchor_reach_m(&choice.roi, &model.bounds),
            &pcfg.position,
        )?)
    }

    /// Perception (or the ground-truth rigid mask) and the full estimate on one loaded image.
    pub fn estimate(
        &mut self,
        ds: &Dataset,
        img: &Frame,
        obj_id: u32,
        choice: &RoiChoice,
        cfg: &EstimatorConfig,
        opts: AnchorOptions,
    ) -> anyhow::Result<Outcome> {
        self.ensure_model(ds, obj_id, choice, cfg)?;
        // A URDF that cannot be read fails the pair in the joint search, with its error.
        let has_urdf = self.articulated(ds, obj_id).is_ok_and(|a| a.is_some());
        let articulated_cfg;
        let cfg = if has_urdf {
            articulated_cfg = cfg.articulated();
            &articulated_cfg
        } else {
            cfg
        };
        let id = img.id;
        let obs = img.obs();
        let t0 = Instant::now();
        let pcfg = PerceptionConfig {
            mask_choice: choice.mask,
            ..Default::default()
        };
        // The first anchor: the ground-truth mask's, or the first keypoint match's; the
        // other matches the pose stage may judge against it.
        let (first_anchor, first_match, alternatives) = if let Some(index) = opts.gt_rigid_mask {
            let index = index.context("--gt-rigid-mask: no ground truth for this object")?;
            let m = ds.load_mask(id, MaskKind::Rigid, index)?;
            let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
            let pos = crate::roi::position(&mask, &img.depth, &img.k, &Default::default())?;
            ((pos.p_camera, mask), None, Vec::new())
        } else {
            let first = self
                .perceiver
                .perceive(ds, obs, obj_id, opts.reference_from, &pcfg)?;
            let keypoints = &cfg.keypoints;
            let most = if has_urdf && cfg.joints.enabled {
                cfg.joints.keypoint_matches
            } else {
                keypoints.matches
            };
            let alternatives: Vec<_> = first
                .alternatives
                .iter()
                .filter(|m| m.similarity >= first.similarity - keypoints.similarity_window)
                .take(most.saturating_sub(1))
                .copied()
                .collect();
            let anchor = self.anchor_of(&first, img, obj_id, choice, cfg, opts, &pcfg)?;
            let m = crate::features::Match {
                uv: first.keypoint_uv,
                similarity: first.similarity,
            };
            (anchor, Some((m, first)), alternatives)
        };
        let mut perception_ms = t0.elapsed().as_secs_f64() * 1000.0;
        let mut best: Option<(f32, pose::PoseEstimate, glam::Vec3, Vec<bool>)> = None;
        // An articulated object's matches are judged by the joint search (below): the pose
        // stage compares the reference model, every part at the reference state.
        let by_joint_search = has_urdf && cfg.joints.enabled && cfg.joints.keypoint_matches > 1;
        let mut tried = Vec::new();
        let mut keypoints = Vec::new();
        // Every match posed costs pose time: the stage times are their sums.
        let mut times = pose::PoseTimes::default();
        let first = first_match.as_ref().map(|(_, per)| per);
        let mut next = Some((first_anchor, first_match.as_ref().map(|(m, _)| *m)));
        let mut alternatives = alternatives.into_iter();
        while let Some(((p, mask), m)) = next.take() {
            let anchor = Anchor {
                p_camera: p,
                mask: Some(&mask),
            };
            let (renderer, model) = self.model(obj_id, &choice.roi)?;
            let estimate = pose::estimate(renderer, model, obs, &anchor, &choice.roi, cfg)?;
            times += estimate.times;
            let mut merit = estimate.score;
            if let Some(m) = m {
                merit = cfg.keypoints.merit(estimate.score, m.similarity);
                // JSON has no NaN: a match whose score is not finite is left out of the line
                // (and loses to any finite one below).
                if estimate.score.is_finite() {
                    keypoints.push(KeypointTry {
                        uv: m.uv.to_array(),
                        similarity: m.similarity,
                        p_camera_mm: (p * 1000.0).to_array(),
                        score: estimate.score,
                        coarse_score: estimate.coarse.first().map(|c| c.1),
                        joint_score: None,
                    });
                    if by_joint_search {
                        tried.push((estimate.clone(), p, mask.clone()));
                    }
                }
            }
            let better =
                |b: &(f32, _, _, _)| merit.is_finite() && (merit > b.0 || !b.0.is_finite());
            if best.as_ref().is_none_or(better) {
                best = Some((merit, estimate, p, mask));
            }
            let accepted = best
                .as_ref()
                .is_some_and(|b| cfg.keypoints.accepts(b.1.score));
            // The next match: segmented and anchored when it is needed; one whose
            // segmentation or anchor fails is no candidate.
            if let (false, Some(first)) = (accepted, first) {
                let t1 = Instant::now();
                next = alternatives.by_ref().find_map(|m| {
                    let per = self.perceiver.perceive_at(ds, obs, obj_id, &pcfg, first, m);
                    let anchor = per.and_then(|per| {
                        self.anchor_of(&per, img, obj_id, choice, cfg, opts, &pcfg)
                    });
                    anchor.ok().map(|a| (a, Some(m)))
                });
                perception_ms += t1.elapsed().as_secs_f64() * 1000.0;
            }
        }
        let (_, mut estimate, mut p, mut mask) =
            best.context("no keypoint match gave an anchor")?;
        estimate.times = times;
        let (_, model) = self.model(obj_id, &choice.roi)?;
        let roi_centre = choice.roi.centre(&model.bounds);
        let joints = if tried.len() > 1 {
            // Each match's estimate searched; the best composite is kept, its time and
            // evaluations the sums of all.
            let mut chosen: Option<(usize, JointEstimate)> = None;
            let (mut time_ms, mut evaluations) = (0.0, 0);
            // `tried` and `keypoints` hold the same matches in the same order.
            for ((e, at, m), k) in tried.into_iter().zip(keypoints.iter_mut()) {
                let Some(found) =
                    self.estimate_joints(ds, obj_id, obs, &e.camera_from_object, roi_centre, cfg)?
                else {
                    continue;
                };
                k.joint_score = Some(found.1.score);
                time_ms += found.1.time_ms;
                evaluations += found.1.evaluations;
                if chosen.as_ref().is_none_or(|c| found.1.score > c.1.score) {
                    chosen = Some(found);
                    (estimate, p, mask) = (pose::PoseEstimate { times, ..e }, at, m);
                }
            }
            chosen.map(|(anchor, mut j)| {
                j.time_ms = time_ms;
                j.evaluations = evaluations;
                (anchor, j)
            })
        } else {
            self.estimate_joints(
                ds,
                obj_id,
                obs,
                &estimate.camera_from_object,
                roi_centre,
                cfg,
            )?
        };
        let anchor = Anchor {
            p_camera: p,
            mask: Some(&mask),
        };
        let (renderer, model) = self.model(obj_id, &choice.roi)?;
        let truth_score = match opts.truth {
            Some(t) => pose::score_poses(renderer, model, obs, &anchor, &choice.roi, cfg, &[t])?
                .first()
                .copied(),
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
            rescoring_decimated: model.rescoring_decimated,
            joints,
            keypoints,
        })
    }

    /// The articulated object `obj_id` (loaded once per worker), `None` when it has no URDF.
    pub fn articulated(
        &mut self,
        ds: &Dataset,
        obj_id: u32,
    ) -> anyhow::Result<Option<&mut ArticulatedObject>> {
        if let Entry::Vacant(slot) = self.articulated.entry(obj_id) {
            let loaded = match ds.urdf_path(obj_id) {
                Some(path) => Some(ArticulatedObject::load(&path)?),
                None => None,
            };
            slot.insert(loaded);
        }
        Ok(self.articulated.get_mut(&obj_id).and_then(Option::as_mut))
    }

    /// The joint search's composite score of the true pose and joint states, in the crop the
    /// search of `estimate` (the pose stage's, reference states) scored in; `None` for an
    /// object that is not articulated or whose links are not uploaded yet.
    pub fn joint_score_at_truth(
        &mut self,
        img: &Frame,
        obj_id: u32,
        cfg: &EstimatorConfig,
        estimate: &Pose,
        truth: &Pose,
        states: &crate::articulated::JointStates,
    ) -> anyhow::Result<Option<f32>> {
        let Some(Some(object)) = self.articulated.get(&obj_id) else {
            return Ok(None);
        };
        let Some(links) = &object.links else {
            return Ok(None);
        };
        let q = object.model.state_vector(states)?;
        Ok(Some(crate::pose::joints::score_at(
            &mut self.renderer,
            &object.model,
            links,
            img.obs(),
            estimate,
            truth,
            &q,
            &cfg.joint_score(),
            &cfg.joints,
        )?))
    }

    /// For an articulated object, the joint search after the pose stage (`camera_from_object`,
    /// made with the reference model): the anchor is the link the ROI's centre falls in.
    fn estimate_joints(
        &mut self,
        ds: &Dataset,
        obj_id: u32,
        obs: Observation<'_>,
        camera_from_object: &Pose,
        roi_centre: glam::Vec3,
        cfg: &EstimatorConfig,
    ) -> anyhow::Result<Option<(usize, JointEstimate)>> {
        if !cfg.joints.enabled || self.articulated(ds, obj_id)?.is_none() {
            return Ok(None);
        }
        let Some(Some(object)) = self.articulated.get_mut(&obj_id) else {
            return Ok(None);
        };
        let anchor = anchor_link(&object.model, &object.q_ref, roi_centre, &cfg.joints)?;
        if object.links.is_none() {
            let points = cfg
                .inner_loop
                .uses_points(self.renderer.is_cpu())
                .then_some(&cfg.view_model);
            let links = LinkMeshes::upload(
                &mut self.renderer,
                &object.model,
                &object.q_ref,
                &cfg.joints,
                points,
            )?;
            for vm in links.points.iter().flatten() {
                use_view_cache(self.view_cache.as_deref(), vm, &mut self.warnings);
            }
            object.links = Some(links);
        }
        let Some(links) = &object.links else {
            return Ok(None);
        };
        let est = estimate_joints(
            &mut self.renderer,
            &object.model,
            links,
            obs,
            camera_from_object,
            &object.q_ref,
            &cfg.joint_score(),
            &cfg.joints,
        )?;
        Ok(Some((anchor, est)))
    }
}

pub fn pose_is_finite(p: &Pose) -> bool {
    p.rotation.is_finite() && p.translation.is_finite()
}

/// Translation (m) and rotation (rad) error against the truth.
pub fn pose_errors(est: &Pose, gt: &Pose) -> (f32, f32) {
    (
        (est.translation - gt.translation).length(),
        rotation_error_rad(&est.rotation, &gt.rotation),
    )
}

/// The ground truth of `obj_id` in one image (strictly read): its instance index and pose.
pub fn gt_of(gt: Option<&SceneGt>, im_id: u32, obj_id: u32) -> Option<(usize, Pose)> {
    let list = gt?.get(&im_id)?;
    let index = list.iter().position(|g| g.obj_id == obj_id)?;
    Some((index, list[index].camera_from_object))
}

/// What the ground truth of a planned pair gives.
#[derive(Debug, Clone)]
pub enum Truth {
    /// No ground truth: the scene has no scene_gt.json.
    None,
    /// The object's instance index, pose and joint states (empty for a rigid object).
    Pose(usize, Pose, crate::articulated::JointStates),
    /// The ground truth exists but is unusable for this pair (the reason); the instance index
    /// when the object could still be found.
    Unusable(Option<usize>, String),
}

impl Truth {
    /// The joint states of an articulated object's truth (`None` without usable truth or
    /// when the instance has none).
    pub fn joint_states(&self) -> Option<&crate::articulated::JointStates> {
        match self {
            Truth::Pose(_, _, states) if !states.is_empty() => Some(states),
            _ => None,
        }
    }

    pub fn pose(&self) -> Option<Pose> {
        match self {
            Truth::Pose(_, p, _) => Some(*p),
            _ => None,
        }
    }

    pub fn index(&self) -> Option<usize> {
        match self {
            Truth::Pose(i, _, _) | Truth::Unusable(Some(i), _) => Some(*i),
            _ => None,
        }
    }

    /// Why the ground truth could not be used, when it could not.
    pub fn problem(&self) -> Option<&str> {
        match self {
            Truth::Unusable(_, why) => Some(why),
            _ => None,
        }
    }
}

/// One (image, object) pair of a batch, its ground truth, and why it cannot be estimated when
/// that is known before any work (its row fails with that reason).
#[derive(Debug, Clone)]
pub struct PlannedPair {
    /// The pair's number in its batch (set by the batch's plan, after `--stride`).
    pub pair: usize,
    pub id: ImageId,
    pub obj_id: u32,
    pub truth: Truth,
    pub fails: Option<String>,
}

/// The (image, object) pairs to process, in order: each image's objects in its scene_gt (every
/// object with a model where there is none), or of `only` when it is not empty.
pub fn pairs(
    ds: &Dataset,
    images: &[ImageId],
    only: &[u32],
) -> anyhow::Result<Vec<(ImageId, u32)>> {
    Ok(plan_pairs(ds, images, only)?
        .into_iter()
        .map(|p| (p.id, p.obj_id))
        .collect())
}

/// [`pairs`] with each pair's ground truth, reading scene_gt.json entry by entry: a bad entry
/// is that image's problem, not the batch's.
/// - An object named by a usable entry gets its pose; a bad pose is noted on its pair.
/// - With `only`, an image whose entry is unusable keeps the asked objects (they are
///   estimated; the ground truth is noted as unusable).
/// - Without `only`, such an image's objects are unknown: one failed pair per object with a
///   model, saying so.
/// - An object without a model in models_info.json fails its pair.
///
/// A scene_gt.json that cannot be parsed at all counts as an unusable entry for every image of
/// its scene.
pub fn plan_pairs(
    ds: &Dataset,
    images: &[ImageId],
    only: &[u32],
) -> anyhow::Result<Vec<PlannedPair>> {
    use crate::dataset::{GtLookup, SceneGtEntries};
    let mut out: Vec<PlannedPair> = Vec::new();
    let mut gt_cache: BTreeMap<(Split, u32), Result<Option<SceneGtEntries>, String>> =
        BTreeMap::new();
    let all_models: Vec<u32> = ds.models().keys().copied().collect();
    for id in images {
        let key = (id.split, id.scene_id);
        let gt = gt_cache.entry(key).or_insert_with(|| {
            ds.scene_gt_entries(id.split, id.scene_id)
                .map_err(|e| e.to_string())
        });
        let mut push = |obj_id: u32, truth: Truth, fails: Option<String>| {
            // An object named twice in one image is one pair (the estimate finds one instance).
            let mut this_image = out.iter().rev().take_while(|p| p.id == *id);
            if this_image.any(|p| p.obj_id == obj_id) {
                return;
            }
            let fails = fails.or_else(|| {
                (!ds.models().contains_key(&obj_id)).then(|| {
                    format!(
                        "object {obj_id} has no model in {}",
                        crate::dataset::models_info_path(&ds.root).display()
                    )
                })
            });
            out.push(PlannedPair {
                pair: out.len(),
                id: *id,
                obj_id,
                truth,
                fails,
            });
        };
        let lookup = |entries: &SceneGtEntries, obj: u32| match entries.lookup(id.im_id, obj) {
            GtLookup::Found(i, Ok((pose, states))) => Some(Truth::Pose(i, pose, states)),
            GtLookup::Found(i, Err(e)) => Some(Truth::Unusable(Some(i), e.to_string())),
            GtLookup::Absent => None,
            GtLookup::Unknown(e) => Some(Truth::Unusable(None, e.to_string())),
        };
        let asked: &[u32] = if only.is_empty() { &all_models } else { only };
        // Why this image's ground truth cannot say which objects it holds, when it cannot.
        let unusable = match &*gt {
            Err(why) => Some(why.clone()),
            Ok(Some(entries)) if only.is_empty() => {
                entries.objects(id.im_id).err().map(|e| e.to_string())
            }
            _ => None,
        };
        if let Some(why) = unusable {
            // With --obj-id the asked objects are estimated without ground truth; without it
            // every object with a model fails, since the image's objects are unknown.
            for &obj in asked {
                let fails = only.is_empty().then(|| unknown_objects(&why));
                push(obj, Truth::Unusable(None, why.clone()), fails);
            }
            continue;
        }
        match &*gt {
            // Those objects (of --obj-id, in the order given, else of the entry) the image's
            // ground truth names.
            Ok(Some(entries)) => {
                let objects = match only.is_empty() {
                    true => entries.objects(id.im_id).unwrap_or_default(),
                    false => only.to_vec(),
                };
                for obj in objects {
                    if let Some(truth) = lookup(entries, obj) {
                        push(obj, truth, None);
                    }
                }
            }
            _ => {
                for &obj in asked {
                    push(obj, Truth::None, None);
                }
            }
        }
    }
    Ok(out)
}

fn unknown_objects(why: &str) -> String {
    format!(
        "the image's objects are unknown, since its ground truth is unusable \
         (pass --obj-id to estimate without it): {why}"
    )
}
