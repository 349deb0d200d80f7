//! Point-prompted segmentation (PartPose III-B).
//!
//! Owns the `Segmenter` trait, its two implementations (SAM through ONNX, and built-in RGB-D
//! region growing) and PartPose's mask choice (mask 0, or the Train-Mask blend). Owns no
//! features and no 3D position.

use serde::{Deserialize, Serialize};

/// SAM's multimask output for one prompt: masks ordered part, larger part, whole, each a
/// per-pixel foreground probability in [0, 1] at the image's size, with a quality score.
#[derive(Debug, Clone, PartialEq)]
pub struct Masks {
    pub width: u32,
    pub height: u32,
    pub masks: [Vec<f32>; 3],
    pub scores: [f32; 3],
}

/// What a segmenter sees: the image, depth where there is one, and the point prompt.
#[derive(Clone, Copy)]
pub struct SegmentInput<'a> {
    pub rgb: &'a image::RgbImage,
    pub depth: Option<&'a crate::dataset::DepthImage>,
    pub intrinsics: Option<&'a crate::geometry::Intrinsics>,
    /// Prompt pixel (u, v), OpenCV convention.
    pub prompt: glam::Vec2,
    /// The object's diameter (metres, from its mesh) where it is known: no two of its points
    /// are farther apart, which bounds how far a mask may reach and where its support is.
    pub object_diameter_m: Option<f32>,
    /// The image's dominant support surface as the caller already found it with these
    /// settings (`None` inside: it found none), so a segmenter with the same settings need not
    /// fit it again. `None`: not given.
    pub support: Option<(&'a RegionConfig, Option<region::Support>)>,
}

/// Three masks from one point prompt.
pub trait Segmenter: Send {
    fn name(&self) -> String;
    fn segment(&mut self, input: SegmentInput<'_>) -> Result<Masks, SegmentError>;
    /// Work on `depth` that does not depend on the prompt, done ahead (beside the feature
    /// extraction) and kept for the prompts on the same image that follow. Nothing by default.
    fn prepare(&mut self, depth: &crate::dataset::DepthImage, k: &crate::geometry::Intrinsics) {
        let _ = (depth, k);
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    #[error("{reason}")]
    Input { reason: String },
    #[error(transparent)]
    Onnx(#[from] crate::onnx::OnnxError),
}

pub mod region;
pub mod sam;

pub use region::{RegionConfig, RegionGrowing};

/// Which of the three masks PartPose uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MaskChoice {
    /// One of the three masks (PartPose uses 0; the whole-object baseline uses 2).
    Index { index: usize },
    /// PartPose-Train-Mask: weights (1 − w1 − w2, w1, w2), renormalised when w1 + w2 > 1.
    Blend { w1: f32, w2: f32 },
}

/// Intersection over union of two binary masks of the same size (0 when both are empty).
pub fn mask_iou(a: &[bool], b: &[bool]) -> f32 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (x, y) in a.iter().zip(b) {
        inter += (*x && *y) as usize;
        union += (*x || *y) as usize;
    }
    if union == 0 {
        0.0
    } else {
        inter as f32 / union as f32
    }
}

impl std::fmt::Display for MaskChoice {
    /// `mask 0`, or `blend w1 = 0.20, w2 = 0.10`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MaskChoice::Index { index } => write!(f, "mask {index}"),
            MaskChoice::Blend { w1, w2 } => write!(f, "blend w1 = {w1:.2}, w2 = {w2:.2}"),
        }
    }
}

impl Default for MaskChoice {
    fn default() -> Self {
        MaskChoice::Index { index: 0 }
    }
}

impl MaskChoice {
    /// The weights applied to the three masks.
    pub fn weights(&self) -> [f32; 3] {
        match *self {
            MaskChoice::Index { index } => {
                let mut w = [0.0; 3];
                w[index.min(2)] = 1.0;
                w
            }
            MaskChoice::Blend { w1, w2 } => {
                let (w1, w2) = (w1.max(0.0), w2.max(0.0));
                let sum = w1 + w2;
                if sum > 1.0 {
                    [0.0, w1 / sum, w2 / sum]
                } else {
                    [1.0 - sum, w1, w2]
                }
            }
        }
    }

    /// The chosen binary mask: weighted mean of the mask probabilities above one half.
    pub fn apply(&self, masks: &Masks) -> Vec<bool> {
        let w = self.weights();
        (0..masks.masks[0].len())
            .map(|i| {
                let p: f32 = (0..3).map(|k| w[k] * masks.masks[k][i]).sum();
                p > 0.5
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_weights_renormalise_above_one() {
        assert_eq!(
            MaskChoice::Blend { w1: 0.2, w2: 0.3 }.weights(),
            [0.5, 0.2, 0.3]
        );
        let w = MaskChoice::Blend { w1: 0.9, w2: 0.6 }.weights();
        assert!((w[0]).abs() < 1e-6 && (w[1] - 0.6).abs() < 1e-6 && (w[2] - 0.4).abs() < 1e-6);
        assert_eq!(MaskChoice::default().weights(), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn blend_picks_pixels_by_weighted_vote() {
        let masks = Masks {
            width: 3,
            height: 1,
            masks: [
                vec![1.0, 0.0, 0.0],
                vec![1.0, 1.0, 0.0],
                vec![1.0, 1.0, 1.0],
            ],
            scores: [1.0; 3],
        };
        assert_eq!(
            MaskChoice::default().apply(&masks),
            vec![true, false, false]
        );
        let blend = MaskChoice::Blend { w1: 0.5, w2: 0.3 };
        // Weights (0.2, 0.5, 0.3): pixel 1 gets 0.8, pixel 2 gets 0.3.
        assert_eq!(blend.apply(&masks), vec![true, true, false]);
    }
}
