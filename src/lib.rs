//! # partpose
//!
//! 6D pose estimation of multi-part deformable objects by render-and-compare on their rigid,
//! graspable part (PartPose). The pipeline for one RGB-D image and one object:
//!
//! ```text
//! reference rgb + keypoint ─► features ─► keypoint (u,v) in the test image
//! test rgb + depth ─────────► segment (point prompt) ─► 3 masks; mask 0 (or a learned blend)
//!                             roi::position ─► p = Z·K⁻¹[u,v,1] on the rigid part
//! mesh + ROI m ─────────────► pose: 252 hypotheses around p ─► render (batched atlas)
//!                             ─► score ─► refine ─► rescore ─► camera_from_object
//! ```
//!
//! Modules, by pipeline stage: [`geometry`] (poses, cameras, icosphere), [`mesh`] (loading,
//! bounds, level of detail), [`render`] (wgpu batched renderer, CPU ray caster),
//! [`dataset`] (BOP layout, results CSV, the synthetic demo data), [`cli`] (the binary's
//! subcommands).

pub mod cli;
pub mod dataset;
pub mod eval;
pub mod features;
pub mod geometry;
pub mod grasp;
pub mod mesh;
pub mod onnx;
pub mod optimize;
pub mod perception;
pub mod pose;
pub mod render;
pub mod roi;
pub mod segment;
pub mod stats;
pub mod train;
