//! Learning the ROI (PartPose III-D; docs/design.md, "Learning the ROI"): the two-view consistency
//! objective, the perception cache that makes a trial cheap, and the trial function a
//! [`crate::optimize::Study`] calls.
//!
//! Owns which views are paired, what a pair costs, what is computed once per image (keypoint,
//! the three masks, p) and how a trial turns parameters into a value. Owns no sampler and no
//! journal (see [`crate::optimize`]) and no estimator internals (see [`crate::pose`]).
//!
//! An articulated object's trials also run the joint search after each view's pose, anchored
//! on the link the trial's ROI centre falls in (so the ROI's offset chooses the anchor part),
//! and its pairs also cost their joint states' disagreement (see [`evaluate`]).
//!
//! Not cached: the observation's crop (points, normals, colour). [`pose::estimate`] builds it
//! from a window whose size follows the ROI diameter `md`, so it depends on m; it costs well
//! under a millisecond per view, against tens for rendering.

mod anchor;
mod cache;
mod keypoint;
mod objective;
mod study;
mod trainset;

pub use anchor::AnchorProposals;
use cache::{compute_entry, error_chain, view_perception};
pub use cache::{CacheEvent, PerceptionCache};
pub use keypoint::{keypoint_on_model, KeypointOnModel};
pub use objective::{
    articulated_pair_cost, consistency, consistency_with_joints, evaluate, make_pairs, pair_cost,
    param_names, ArticulatedModel, Consistency, PairCost, TrialEvaluation, TrialParams, ViewJoints,
    ViewResult,
};
pub use study::*;
pub use trainset::{choose_mask, train_images, TrainSet, TrainView, ViewPerception};

use crate::dataset::DatasetError;
use crate::perception::{self, PerceptionConfig};
use crate::pose::{self, CropConfig, EstimatorConfig, RefineConfig, ScoreWeights};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Bumped whenever the cache's file layout or meaning changes; part of every cache key.
pub(crate) const CACHE_VERSION: u32 = 2;
/// The cache's folder inside a study directory.
pub const CACHE_DIR: &str = "cache";
/// Trial user attributes written by [`TrialEvaluation::user_attrs`].
pub const ATTR_FAILED_VIEWS: &str = "failed_views";
/// Trial user attribute: paired views that could not be read ([`TrialEvaluation::unreadable_views`]).
pub const ATTR_UNREADABLE_VIEWS: &str = "unreadable_views";
/// User attribute with a trial's [`TrialEvaluation::anchor_in_box`] (`[mx, my, mz]`).
pub const ATTR_ANCHOR_IN_BOX: &str = "anchor_in_box";
/// Trial user attributes of an articulated object: [`Consistency::mean_joint_rad`] and
/// [`Consistency::mean_joint_m`] (absent when it has no joint of that kind), and the anchor
/// link's name ([`TrialEvaluation::anchor_link`]).
pub const ATTR_MEAN_JOINT_RAD: &str = "mean_joint_rad";
pub const ATTR_MEAN_JOINT_M: &str = "mean_joint_m";
pub const ATTR_ANCHOR_LINK: &str = "anchor_link";
/// Trial attribute: every paired view's world-from-object estimate or why it has none, so a
/// study can be checked against ground truth after the fact (which trials posed which views
/// right, turned, or not at all).
pub const ATTR_VIEW_POSES: &str = "view_poses";

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("reference of object {obj_id}")]
    Reference {
        obj_id: u32,
        #[source]
        source: perception::ReferenceError,
    },
    #[error("the train split has no images of object {obj_id} ({})", root.display())]
    NoTrainViews { obj_id: u32, root: PathBuf },
    #[error("train scene {scene_id} image {im_id} has no camera pose (cam_R_w2c/cam_t_w2c): {}", path.display())]
    NoCameraPose {
        scene_id: u32,
        im_id: u32,
        path: PathBuf,
    },
    #[error("train scene {scene_id} image {im_id}: the rgb image is {}×{} but the depth image {}×{}", rgb.0, rgb.1, depth.0, depth.1)]
    ViewSize {
        scene_id: u32,
        im_id: u32,
        rgb: (u32, u32),
        depth: (u32, u32),
    },
    #[error("none of the {views} train views of object {obj_id} can be read; the first: {first}")]
    NoReadableViews {
        obj_id: u32,
        views: usize,
        first: String,
    },
    #[error("--jobs must be at least 1")]
    NoJobs,
    #[error("no view pairs: every train scene of object {obj_id} has fewer than 2 views")]
    NoPairs { obj_id: u32 },
    #[error("cannot {action} the perception cache: {reason}: {}", path.display())]
    Cache {
        action: &'static str,
        reason: String,
        path: PathBuf,
    },
    #[error(transparent)]
    Pose(#[from] pose::PoseError),
    #[error(transparent)]
    Roi(#[from] crate::roi::RoiError),
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    #[error(transparent)]
    Optimize(#[from] crate::optimize::OptimizeError),
    #[error("cannot build the model-backed stages: {0}")]
    Stages(String),
    #[error("study settings: {0}")]
    Settings(String),
    #[error("study {} was created with other settings ({old}); now {now}. Use another --study, or the same settings", dir.display())]
    OtherSettings {
        dir: PathBuf,
        old: String,
        now: String,
    },
    #[error("no trial of study {} completed", dir.display())]
    NoTrial { dir: PathBuf },
    #[error("cannot write {}: {reason}", path.display())]
    Write { reason: String, path: PathBuf },
    #[error("articulated object {obj_id}: {reason}")]
    Articulated { obj_id: u32, reason: String },
}

/// Everything a training run is configured by (written into roi.json as resolved).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    pub objective: ObjectiveConfig,
    /// The cheaper estimator a trial runs (see [`train_estimator_config`]).
    pub estimator: EstimatorConfig,
    /// The front end whose results are cached. With `--train-mask` its `mask_choice` is
    /// replaced per trial by the learned blend.
    pub perception: PerceptionConfig,
    /// Every this many trials after the sampler's 10 start-up trials, propose an anchored
    /// trial ([`AnchoredSampler`]); 0 turns anchored proposals off.
    pub anchor_every: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            objective: ObjectiveConfig::default(),
            estimator: train_estimator_config(),
            perception: PerceptionConfig::default(),
            anchor_every: 5,
        }
    }
}

/// The two-view consistency objective.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ObjectiveConfig {
    /// Weight of the rotation term (per radian) against the translation term (per metre).
    pub w_r: f64,
    /// Added to a pair's cost for each of its views that has no estimate (perception or pose
    /// failed). 0.5 is far above any consistent pair (a few millimetres and degrees cost
    /// ~0.01), so a ROI that loses views never wins by losing the hard ones.
    pub missing_view_penalty: f64,
    /// Seed of the shuffle that pairs each scene's views. Separate from the sampler's seed so
    /// that comparing samplers or seeds compares them on the same objective.
    pub pair_seed: u64,
}

impl Default for ObjectiveConfig {
    fn default() -> Self {
        Self {
            w_r: 0.1,
            missing_view_penalty: 0.5,
            pair_seed: 0,
        }
    }
}

/// The train estimator the studies in trials/ were learned with, and that a study recorded
/// without its estimator ran: renders in the inner loop, every coarse hypothesis shifted.
pub fn train_estimator_config_with_renders() -> EstimatorConfig {
    EstimatorConfig {
        inner_loop: crate::pose::InnerLoop::Render,
        coarse_shift_keep: 0,
        ..train_estimator_config()
    }
}

/// The "train estimator": what one trial runs on each of its ~40 views. The full estimator
/// takes about two seconds per view on a 2-core CPU; 200 trials × 40 views must fit in
/// minutes, so this one uses small crops, lighter meshes, two search rounds and no flips,
/// sweeps, polish, final turns or final half turns. It only has to rank ROIs as the full one
/// does, not to be as accurate. Measured on demo object 3 (`partpose bench train --obj-id 3 --rank-rois 6`, 5
/// pairs): the demo rigid-part ROI's value 0.0022 against 0.0037 with the full estimator, every
/// other ROI ≥ 0.33 with both (Spearman 0.77 over 6 ROIs, same best), at 74 ms per view
/// (9.9 minutes for 200 trials with one job). The final turns alone (the full estimator's
/// mirror-image checks) took it to 180 ms per view. A cheaper variant (keep 3, 400/1500
/// triangles) put the rigid ROI at 0.29, no better than a random one, in an earlier
/// measurement: the objective then cannot see the ROI.
pub fn train_estimator_config() -> EstimatorConfig {
    let full = EstimatorConfig::default();
    EstimatorConfig {
        crop: CropConfig {
            coarse_px: 32,
            fine_px: 64,
            ..full.crop.clone()
        },
        // Both colour-miss and colour edges off, and the chroma floor the full estimator had
        // until 2026-12-24 (0.1), as when the studies in trials/ were learned (their settings
        // must stay equal to resume). Whether the objective would rank ROIs otherwise is
        // unmeasured; the full estimator's final choice is where they matter (see
        // ScoreWeights).
        fine_score: ScoreWeights {
            colour_disagreement: 0.0,
            colour_edges: 0.0,
            chroma_floor: 0.1,
            model: crate::pose::ScoreModel::Weighted,
            ..full.fine_score.clone()
        },
        coarse_score: ScoreWeights {
            model: crate::pose::ScoreModel::Weighted,
            ..full.coarse_score.clone()
        },
        coarse_triangles: 1000,
        refine_triangles: 3000,
        // The viewpoint model on a CPU rasteriser, renders on a GPU, as the full estimator.
        // A study's trials must all come from one estimator: a study goes on with the one it
        // recorded (the studies in trials/ were learned with renders and every coarse
        // hypothesis shifted, `train_estimator_config_with_renders`).
        inner_loop: crate::pose::InnerLoop::Auto,
        keep: 6,
        coarse_shift_px: vec![4],
        // The full estimator's: the shift grid for the best 64 unshifted hypotheses.
        coarse_shift_keep: full.coarse_shift_keep,
        refine: RefineConfig {
            icp_iterations: 3,
            search_rounds: 2,
            search_hypotheses: 3,
            flip_hypotheses: 0,
            final_icp_iterations: 1,
            // The polish costs as much as the rest of a trial's estimate; the objective ranks
            // ROIs and needs no final millimetre.
            polish_keep: 0,
            // The final half turns are the full estimator's last check of a part turned in
            // place; the objective only ranks ROIs.
            final_half_turns: false,
            // The settle too: it decides between near-equal basins at full fidelity.
            settle_basins: 0,
            ..full.refine.clone()
        },
        ..full
    }
}
