//! Headless batched rendering with wgpu: many poses, each with its own intrinsics (a crop
//! window), drawn as tiles of one atlas in one submission and read back once.
//!
//! Owns GPU context, shaders (`shaders/*.wgsl`) and the CPU reference ray caster used by the
//! synthesiser and as the independent check in tests.

pub mod gpu;
pub mod raycast;

pub use gpu::{
    clip_from_camera, AdapterPreference, BackFaceCulling, DepthMethod, GpuMesh, ProfileStage,
    RenderConfig, RenderError, RenderOptions, RenderTimings, Renderer, Renders, View,
};
