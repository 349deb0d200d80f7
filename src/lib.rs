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
//! Modules in dependency order (each uses only modules before it; docs/design.md has what
//! each owns): [`geometry`] (poses, cameras, icosphere), [`stats`] (the median), [`files`] (crash-safe writes),
//! [`config`] (partial JSON configs), [`mesh`] (loading, bounds, level of detail), [`render`]
//! (wgpu batched renderer, CPU ray caster), [`dataset`] (BOP layout, results CSV), [`onnx`],
//! [`segment`] and [`features`] (the model-backed stages, built-in or ONNX), [`stages`]
//! (their choice), [`roi`] (the ROI: parameters, roi.json, `--roi`, its 3D position),
//! [`perception`] (keypoint → masks), [`pose`] (hypotheses, score, refinement), [`grasp`] and
//! [`eval`] (reports), [`record`] (Rerun recordings), [`synth`] (the demo and variant data generator), [`pipeline`] (one (image, object), a batch, a track), [`optimize`]
//! (samplers, studies, journal), [`train`] (learning the ROI), and [`cli`] (one file per
//! command: arguments → options → one library call).

pub mod articulated;
pub mod cli;
pub mod config;
pub mod dataset;
pub mod eval;
pub mod features;
pub mod files;
pub mod geometry;
pub mod grasp;
pub mod mesh;
pub mod onnx;
pub mod optimize;
pub mod perception;
pub mod pipeline;
pub mod pose;
pub mod record;
pub mod render;
pub mod roi;
pub mod segment;
pub mod stages;
pub mod stats;
pub mod synth;
pub mod train;
