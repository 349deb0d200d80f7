//! PartPose's back end (III-D, III-E): pose hypotheses around the observed ROI
//! position, crop windows, a classical render-and-compare scorer and refiner, and the
//! estimator that chains them.
//!
//! Owns everything between "the ROI is at p in the camera" and `camera_from_object`. Owns no
//! perception (see [`crate::perception`]) and no rendering (see [`crate::render`]); it only
//! asks the renderer for batches of views that share one tile size.

pub mod crop;
pub mod estimator;
pub mod hypotheses;
pub mod joints;
pub mod likelihood;
pub mod refine;
pub mod score;
pub mod track;
pub mod viewmodel;

pub use crop::{CropConfig, CropWindow, ObservedCrop};
pub use estimator::{
    anchor_from_mask, anchor_whole_object, estimate, estimate_with, fine_crop, score_poses, Anchor,
    Decimation, EstimatorConfig, InnerLoop, KeypointChoice, ObjectModel, PoseEstimate, PoseTimes,
    PART_BOX_MARGIN_M,
};
pub use hypotheses::{hypotheses, viewpoint_rotations, IN_PLANE_ROTATIONS, VIEWPOINTS};
pub use likelihood::LikelihoodParams;
pub use refine::RefineConfig;
pub use refine::Surface;
pub use score::{ScoreBreakdown, ScoreModel, ScoreWeights};
pub use track::{predict_camera_motion, quality, track_score, track_step, TrackConfig, TrackStep};
pub use viewmodel::{ViewModel, ViewModelConfig};

use crate::roi::RoiParams;

#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    #[error("the polish's solver failed: {0}")]
    Solver(String),
    #[error("the ROI position {p_mm:?} mm is behind or on the camera")]
    BehindCamera { p_mm: [f32; 3] },
    #[error("the crop window has no valid depth ({pixels} px)")]
    NoObservedDepth { pixels: usize },
    #[error("the whole-object mask is empty or has no depth")]
    EmptyObjectMask,
    #[error("observation is {got_w}×{got_h} but the camera says {want_w}×{want_h}")]
    SizeMismatch {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("the object model's meshes were cropped to ROI {model:?} but the estimate asks for ROI {asked:?}")]
    ModelRoiMismatch { model: RoiParams, asked: RoiParams },
    #[error("no hypothesis survived scoring")]
    NoHypothesis,
    /// The ROI showed the best pose's model on fewer crop pixels than ICP needs to move a
    /// pose: a ROI too small (or too far off the mesh) to measure a pose with.
    #[error(
        "the ROI compares only {pixels:.0} crop pixels of the model at the best pose (at least {needed} needed): too small or off the mesh to measure a pose"
    )]
    NothingCompared { pixels: f32, needed: usize },
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
}
