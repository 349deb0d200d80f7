//! The synthetic data generator: the demo dataset of six procedural multi-part deformable
//! objects ([`objects`]), each captured in five train and five test patterns (a different shape
//! of its flexible part and a different placement on the table per pattern) by a simulated
//! RealSense-like RGB-D camera ([`scene`]), and the generalisation suite's variant sets
//! ([`variants`]). Both are written in the BOP layout of `docs/dataset.md` plus `mask_rigid/`,
//! `models/categories.json`, `models/rigid_parts.json` and the resolved `synth_config.json`.
//!
//! Owns the generator and its configuration ([`config`]), the captures ([`capture`]) and the
//! writing of a run ([`writer`]); the BOP file formats belong to [`crate::dataset::bop`], mesh
//! files to [`crate::mesh`]. Same seed, same bytes: every random choice comes from a ChaCha8
//! stream derived from (seed, object, split, pattern, view), and nothing depends on thread order
//! or hash-map order. This module holds what they share: the error, scene ids, progress and
//! the stream seeds.

pub mod articulated;
pub mod builder;
pub mod capture;
pub mod config;
pub mod objects;
pub mod scene;
pub mod variants;
pub mod writer;

pub use capture::{render_reference, render_reference_of, ViewImages};
pub use config::{
    CameraConfig, DepthNoiseConfig, LightingConfig, RgbNoiseConfig, SceneConfig, SynthConfig,
    ViewConfig,
};
pub use writer::{synthesize, write_assets};

use crate::dataset::DatasetError;
use crate::mesh::MeshError;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("object {obj_id} is not a demo object (ids are 1 to 6; 7 to 9 with --articulated)")]
    UnknownObject { obj_id: u32 },
    #[error("synth config field `{field}`: {reason}")]
    Config { field: String, reason: String },
    #[error("cannot {op} {}: {reason}", path.display())]
    Io {
        op: &'static str,
        reason: String,
        path: PathBuf,
    },
    #[error("cannot write image: {reason}: {}", path.display())]
    Image { reason: String, path: PathBuf },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

fn io_err(op: &'static str, e: &std::io::Error, path: &Path) -> SynthError {
    SynthError::Io {
        op,
        reason: e.to_string(),
        path: path.to_path_buf(),
    }
}

/// Scene id of pattern `pattern` (0-based) of object `obj_id`: (obj − 1) · patterns + pattern + 1.
pub fn scene_id(obj_id: u32, patterns: u32, pattern: u32) -> u32 {
    (obj_id - 1) * patterns + pattern + 1
}

/// What a run wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSummary {
    pub objects: usize,
    pub scenes: usize,
    pub images: usize,
}

/// Progress: images done and images in total.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// A stream id mixing the run seed with what a random choice is for (SplitMix64 finaliser).
pub(crate) fn stream_seed(seed: u64, parts: &[u64]) -> u64 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for &p in parts {
        h = h.wrapping_add(p.wrapping_mul(0xbf58_476d_1ce4_e5b9));
        h ^= h >> 30;
        h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 27;
        h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
        h ^= h >> 31;
    }
    h
}
