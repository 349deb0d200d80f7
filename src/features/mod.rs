//! Dense image features and keypoint transfer (PartPose III-A).
//!
//! Owns the `FeatureExtractor` trait, its two implementations (DINOv2 through ONNX, and a
//! built-in colour/gradient descriptor that needs no weights) and the transfer of a reference
//! keypoint into a test image by cosine similarity. Owns no segmentation.

use glam::Vec2;

/// A grid of L2-normalised feature vectors and where each cell sits in the source image.
///
/// Cell (gx, gy) is centred at image pixel `origin + (gx, gy) ⊙ step` (OpenCV pixel centres).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    pub grid_width: u32,
    pub grid_height: u32,
    pub dim: usize,
    /// Row-major cells, `dim` floats each.
    pub data: Vec<f32>,
    pub origin: Vec2,
    pub step: Vec2,
    /// Size of the image the map was computed from.
    pub image_width: u32,
    pub image_height: u32,
}

impl FeatureMap {
    pub fn cell(&self, gx: u32, gy: u32) -> &[f32] {
        let i = (gy * self.grid_width + gx) as usize * self.dim;
        &self.data[i..i + self.dim]
    }

    /// Image pixel at the centre of a grid cell.
    pub fn grid_to_image(&self, g: Vec2) -> Vec2 {
        self.origin + g * self.step
    }

    /// Grid coordinates of an image pixel (fractional).
    pub fn image_to_grid(&self, uv: Vec2) -> Vec2 {
        (uv - self.origin) / self.step
    }
}

/// What a feature extractor sees: the RGB image and, where there is one, depth and the camera
/// (the built-in descriptor uses them to fix the patch's metric size).
#[derive(Clone, Copy)]
pub struct FeatureInput<'a> {
    pub rgb: &'a image::RgbImage,
    pub depth: Option<&'a crate::dataset::DepthImage>,
    pub intrinsics: Option<&'a crate::geometry::Intrinsics>,
    /// Pixels off the support surface, when the caller already knows them (one flag per
    /// pixel); extractors that use them compute them from depth otherwise.
    pub foreground: Option<&'a [bool]>,
}

/// Dense features of an image.
pub trait FeatureExtractor: Send {
    /// A short name for logs and cache keys, including settings that change the output.
    fn name(&self) -> String;
    fn extract(&mut self, input: FeatureInput<'_>) -> Result<FeatureMap, FeaturesError>;
}

#[derive(Debug, thiserror::Error)]
pub enum FeaturesError {
    #[error("{reason}")]
    Input { reason: String },
    #[error(transparent)]
    Onnx(#[from] crate::onnx::OnnxError),
}

pub mod builtin;
pub mod dinov2;
pub mod transfer;

pub use builtin::{BuiltinConfig, BuiltinFeatures};
pub use transfer::{transfer, Match, Transfer};
