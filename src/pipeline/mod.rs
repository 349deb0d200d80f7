//! The pipeline for one (image, object) and for a batch: perception → ROI → pose, composed
//! once for every command.
//!
//! Owns the [`Worker`] (one renderer, the stage models and the caches one thread needs), the
//! choice of each object's ROI by method ([`Method::roi`]), the (image, object) pairs of a
//! split ([`pairs`]) and the ordered parallel batch ([`batch`]). Owns no stage's internals:
//! those are [`crate::perception`], [`crate::roi`] and [`crate::pose`].

pub mod batch;
pub mod track;

use crate::dataset::{Dataset, DepthImage, GtInstance, ImageId, MaskKind, Split};
use crate::features::FeatureExtractor;
use crate::geometry::{rotation_error_rad, Intrinsics, Pose};
use crate::mesh::Mesh;
use crate::perception::{self, Observation, PerceptionConfig, Reference};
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
    pub truth_score: Option<f32>,
    /// `Some` when the rescoring mesh was decimated to its budget.
    pub rescoring_decimated: Option<pose::Decimation>,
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
}

/// What one thread owns: a renderer (wgpu resources are per renderer), the front end, and the
/// meshes uploaded per (object, ROI).
pub struct Worker {
    pub renderer: Renderer,
    pub perceiver: Perceiver,
    /// Uploaded models by object and the ROI their meshes were cropped to (f32 bits).
    models: BTreeMap<(u32, [u32; 4]), ObjectModel>,
}

fn model_key(obj_id: u32, roi: &RoiParams) -> (u32, [u32; 4]) {
    (obj_id, [roi.mx, roi.my, roi.mz, roi.md].map(f32::to_bits))
}

impl Worker {
    pub fn new(stages: &Stages, render: RenderConfig) -> anyhow::Result<Worker> {
        Ok(Worker {
            renderer: Renderer::new(render)?,
            perceiver: Perceiver::new(stages)?,
            models: BTreeMap::new(),
        })
    }

    pub fn feature_name(&self) -> String {
        self.perceiver.features.name()
    }

    pub fn segmenter_name(&self) -> String {
        self.perceiver.segmenter.name()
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
        img: &Frame,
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
            let pcfg = PerceptionConfig {
                mask_choice: choice.mask,
                ..Default::default()
            };
            let per = self
                .perceiver
                .perceive(ds, obs, obj_id, opts.reference_from, &pcfg)?;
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
            rescoring_decimated: model.rescoring_decimated,
        })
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

/// The ground truth of `obj_id` in one image: its instance index and pose.
pub fn gt_of(gt: Option<&SceneGt>, im_id: u32, obj_id: u32) -> Option<(usize, Pose)> {
    let list = gt?.get(&im_id)?;
    let index = list.iter().position(|g| g.obj_id == obj_id)?;
    Some((index, list[index].camera_from_object))
}

/// The (image, object) pairs to process, in order: each image's objects in its scene_gt (every
/// object with a model where there is none), or of `only` when it is not empty.
pub fn pairs(
    ds: &Dataset,
    images: &[ImageId],
    only: &[u32],
) -> anyhow::Result<Vec<(ImageId, u32)>> {
    let mut jobs = Vec::new();
    // Object ids per image of each scene; `None` for a scene without scene_gt.json.
    type SceneObjects = Option<BTreeMap<u32, Vec<u32>>>;
    let mut gt_cache: BTreeMap<(Split, u32), SceneObjects> = BTreeMap::new();
    for id in images {
        let key = (id.split, id.scene_id);
        if let std::collections::btree_map::Entry::Vacant(e) = gt_cache.entry(key) {
            let gt = ds.scene_gt(id.split, id.scene_id)?.map(|gt| {
                gt.into_iter()
                    .map(|(im, list)| (im, list.iter().map(|g| g.obj_id).collect()))
                    .collect()
            });
            e.insert(gt);
        }
        let named = |obj: &u32| match &gt_cache[&key] {
            Some(gt) => gt.get(&id.im_id).is_some_and(|l| l.contains(obj)),
            None => true,
        };
        let objects: Vec<u32> = match &gt_cache[&key] {
            // With --obj-id, those of its objects the image's ground truth names (all of
            // them, without gt), in the order given.
            _ if !only.is_empty() => only.iter().copied().filter(named).collect(),
            Some(gt) => gt.get(&id.im_id).cloned().unwrap_or_default(),
            None => ds.models().keys().copied().collect(),
        };
        jobs.extend(objects.into_iter().map(|o| (*id, o)));
    }
    Ok(jobs)
}
