//! Evaluation against `scene_gt` (Section IV of the PartPose paper): per-instance errors and
//! success, aggregates per object / category / method ([`summary`]), the Markdown + HTML
//! report in Table II layout ([`report`]), PNG plots ([`plots`]) and contour overlays
//! ([`overlays`]).
//!
//! Owns metrics and their presentation; owns no pose estimation (it reads BOP results CSVs)
//! and no grasp planning (see [`crate::grasp`], whose picking proxy it reports).
//!
//! Definitions every number in the report follows:
//! - n is the number of ground-truth instances of the objects a method was run on; an instance
//!   with no estimate is a failure for every rate; error means are over estimated instances.
//! - Several estimates for one (image, object): the highest score is evaluated.
//! - Rotation error = angle of R_estᵀ R_gt; translation error = |t_est − t_gt| (docs/dataset.md).

pub mod articulated;
pub mod iou;
pub mod lookalike;
pub mod metrics;
pub mod overlays;
pub mod plots;
pub mod report;
pub mod summary;

pub use metrics::{InstanceEval, Metrics, ObjectGeometry};
pub use summary::{evaluate, MethodInput, MethodSummary, Summary};

use crate::grasp::{GraspConfig, PickingConfig};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    #[error(transparent)]
    Grasp(#[from] crate::grasp::GraspError),
    #[error("bad {what}: {reason}: {}", path.display())]
    Input {
        what: String,
        reason: String,
        path: PathBuf,
    },
    #[error("the {split} split has no scene_gt.json in any scene: {}", path.display())]
    NoGroundTruth { split: String, path: PathBuf },
    #[error("cannot write {what}: {reason}: {}", path.display())]
    Write {
        what: String,
        reason: String,
        path: PathBuf,
    },
    #[error("plot {what}: {reason}")]
    Plot { what: String, reason: String },
}

impl EvalError {
    pub(crate) fn write(what: &str, reason: impl ToString, path: &std::path::Path) -> EvalError {
        EvalError::Write {
            what: what.to_string(),
            reason: reason.to_string(),
            path: path.to_path_buf(),
        }
    }
}

/// One NOCS-style threshold pair: rotation ≤ `rot_deg` degrees and translation ≤ `t_cm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NocsThreshold {
    pub rot_deg: f32,
    pub t_cm: f32,
}

impl NocsThreshold {
    /// The key in summary.json, e.g. `5deg2cm`.
    pub fn name(&self) -> String {
        format!("{}deg{}cm", self.rot_deg, self.t_cm)
    }
}

/// The PartPose paper's success: translation error at most 30 mm and rotation error at most
/// 0.3 rad.
pub const SUCCESS_T_M: f32 = 0.030;
pub const SUCCESS_R_RAD: f32 = 0.3;

/// Every tunable of the evaluation; written into summary.json and the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EvalConfig {
    /// The paper's success thresholds (30 mm, 0.3 rad).
    pub success_t_m: f32,
    pub success_r_rad: f32,
    /// NOCS thresholds: 5°2cm, 5°5cm, 10°2cm, 10°5cm.
    pub nocs: Vec<NocsThreshold>,
    /// ADD / ADD-S success below this fraction of the model diameter (the usual 0.1).
    pub add_fraction_of_diameter: f32,
    /// Model vertices used by ADD, ADD-S and MSSD (every k-th vertex).
    pub model_points: usize,
    /// Rotations a continuous symmetry is discretised into for MSSD (1° steps).
    pub continuous_symmetry_steps: usize,
    pub grasp: GraspConfig,
    pub picking: PickingConfig,
    pub overlay: overlays::OverlayConfig,
    /// Right end of the error CDF plots.
    pub cdf_max_t_mm: f32,
    pub cdf_max_r_rad: f32,
    /// Edges (score points, ascending) of the bands of the runner-up's margin in which the
    /// report counts successes ([`summary::MarginBand`]): how far an estimate's score stood
    /// above the best pose in another basin. Report bins, not thresholds the estimate uses.
    pub margin_band_edges: Vec<f32>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        let nocs = [(5.0, 2.0), (5.0, 5.0), (10.0, 2.0), (10.0, 5.0)]
            .into_iter()
            .map(|(rot_deg, t_cm)| NocsThreshold { rot_deg, t_cm })
            .collect();
        Self {
            success_t_m: SUCCESS_T_M,
            success_r_rad: SUCCESS_R_RAD,
            nocs,
            add_fraction_of_diameter: 0.1,
            model_points: 500,
            continuous_symmetry_steps: 360,
            grasp: GraspConfig::default(),
            picking: PickingConfig::default(),
            overlay: overlays::OverlayConfig::default(),
            cdf_max_t_mm: 100.0,
            cdf_max_r_rad: 1.0,
            margin_band_edges: vec![1.0, 2.0],
        }
    }
}

/// The eval job as a library call: evaluate, then write summary.json, instances.csv, plots,
/// overlays, report.md and report.html into `out`. Returns the summary and report.html's path.
pub fn run(
    ds: &crate::dataset::Dataset,
    request: &summary::EvalRequest,
    cfg: &EvalConfig,
    inputs: &report::ReportInputs,
    out: &std::path::Path,
) -> Result<(Summary, PathBuf), EvalError> {
    let s = evaluate(ds, request, cfg)?;
    let html = report::write_all(ds, &s, inputs, out)?;
    Ok((s, html))
}
