//! DINOv2 patch features through ONNX (`pixel_values` → `last_hidden_state`).
//!
//! Owns the DINOv2 preprocessing (bilinear resize to multiples of the patch size, ImageNet
//! normalisation) and the decoding of its tokens into a [`FeatureMap`]. Owns no similarity
//! search (that is the keypoint transfer's).
//!
//! Token layout, as Hugging Face exports write it: `[1, 1 + R + N, C]`: the CLS token, R
//! register tokens (0 for plain DINOv2, 4 for the `-reg` models; R is whatever is left
//! over), then the N = (H/p)·(W/p) patch tokens in row-major order.

use std::path::{Path, PathBuf};

use glam::Vec2;
use ort::value::TensorElementType;

use super::{FeatureExtractor, FeatureInput, FeatureMap, FeaturesError};
use crate::onnx::{
    resize_rgb_bilinear, InputTensor, OnnxModel, OnnxRuntime, SessionConfig, TensorSpec,
};

pub const INPUT: &str = "pixel_values";
pub const OUTPUT: &str = "last_hidden_state";

const INPUT_SPEC: TensorSpec = TensorSpec {
    name: INPUT,
    elem: TensorElementType::Float32,
    dims: &[Some(1), Some(3), None, None],
};
const OUTPUT_SPEC: TensorSpec = TensorSpec {
    name: OUTPUT,
    elem: TensorElementType::Float32,
    dims: &[Some(1), None, None],
};

/// ImageNet statistics DINOv2 was trained with (on 0–1 RGB).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Settings of the DINOv2 extractor. Where the model's input height/width are static they
/// win over `short_side`/`max_long_side`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Dinov2Config {
    /// Patch size of the ViT (14 for every DINOv2 release).
    pub patch_size: u32,
    /// For models with dynamic input size: the image's short side is resized to this
    /// (rounded to a multiple of the patch size). 224 is DINOv2's training size; 448 gives a
    /// finer grid at 4× the cost.
    pub short_side: u32,
    /// Caps the long side (rounded down to a multiple of the patch size) so a panorama does
    /// not produce thousands of tokens.
    pub max_long_side: u32,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub session: SessionConfig,
}

impl Default for Dinov2Config {
    fn default() -> Self {
        Self {
            patch_size: 14,
            short_side: 224,
            max_long_side: 896,
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
            session: SessionConfig::default(),
        }
    }
}

/// DINOv2 (with or without registers) as a [`FeatureExtractor`].
#[derive(Debug)]
pub struct Dinov2Onnx {
    model: OnnxModel,
    config: Dinov2Config,
    /// The model's static input (width, height) per axis, if declared.
    static_width: Option<u32>,
    static_height: Option<u32>,
    path: PathBuf,
}

impl Dinov2Onnx {
    /// Loads the model and checks its signature (`pixel_values` f32 [1,3,H,W] in,
    /// `last_hidden_state` f32 [1,T,C] out; other outputs such as `pooler_output` ignored).
    pub fn new(
        runtime: &OnnxRuntime,
        model_path: &Path,
        config: Dinov2Config,
    ) -> Result<Self, FeaturesError> {
        if config.patch_size == 0 || config.short_side < config.patch_size {
            return Err(FeaturesError::Input {
                reason: format!(
                    "Dinov2Config: patch_size {} must be > 0 and short_side {} at least one patch",
                    config.patch_size, config.short_side
                ),
            });
        }
        let model = runtime.load_model(model_path, "DINOv2", &config.session)?;
        model.check(&[INPUT_SPEC], &[OUTPUT_SPEC])?;
        let input = model
            .signature()
            .input(INPUT)
            .cloned()
            .ok_or_else(|| model.signature_error("no input".into(), INPUT_SPEC.to_string()))?;
        let static_height = input.static_dim(2).map(|d| d as u32);
        let static_width = input.static_dim(3).map(|d| d as u32);
        for (axis, dim) in [("height", static_height), ("width", static_width)] {
            if let Some(d) = dim {
                if d % config.patch_size != 0 {
                    return Err(model
                        .signature_error(
                            format!(
                                "static input {axis} {d} is not a multiple of the patch size {}",
                                config.patch_size
                            ),
                            INPUT_SPEC.to_string(),
                        )
                        .into());
                }
            }
        }
        Ok(Self {
            model,
            config,
            static_width,
            static_height,
            path: model_path.to_path_buf(),
        })
    }

    pub fn config(&self) -> &Dinov2Config {
        &self.config
    }

    /// The (width, height) an image of this size is resized to before the model: the model's
    /// static size where declared, otherwise short side → `short_side`, each side a multiple
    /// of the patch size.
    pub fn input_size(&self, width: u32, height: u32) -> (u32, u32) {
        let p = self.config.patch_size;
        let short = width.min(height).max(1) as f32;
        let scale = self.config.short_side as f32 / short;
        let cap = (self.config.max_long_side / p).max(1) * p;
        let fit = |len: u32| {
            let cells = ((len as f32 * scale) / p as f32).round().max(1.0) as u32;
            (cells * p).min(cap)
        };
        (
            self.static_width.unwrap_or_else(|| fit(width)),
            self.static_height.unwrap_or_else(|| fit(height)),
        )
    }

    /// Runs the model on an image and decodes the patch tokens.
    pub fn features(&mut self, rgb: &image::RgbImage) -> Result<FeatureMap, FeaturesError> {
        let (width, height) = rgb.dimensions();
        if width == 0 || height == 0 {
            return Err(FeaturesError::Input {
                reason: "empty image".to_string(),
            });
        }
        let (rw, rh) = self.input_size(width, height);
        let resized = resize_rgb_bilinear(rgb, rw, rh);
        let plane = rw as usize * rh as usize;
        let mut chw = vec![0.0f32; 3 * plane];
        for (i, px) in resized.chunks_exact(3).enumerate() {
            for c in 0..3 {
                chw[c * plane + i] = (px[c] / 255.0 - self.config.mean[c]) / self.config.std[c];
            }
        }
        let input = InputTensor::F32 {
            shape: vec![1, 3, rh as usize, rw as usize],
            data: chw,
        };
        let mut out = self.model.run(vec![(INPUT, input)], &[OUTPUT])?;
        let tokens = out.pop().ok_or_else(|| {
            self.model
                .output_error(OUTPUT, "not produced by the model".into())
        })?;
        let p = self.config.patch_size;
        let layout = TokenLayout {
            grid_width: rw / p,
            grid_height: rh / p,
        };
        let cells = layout
            .decode(&tokens.shape, &tokens.data)
            .map_err(|reason| self.model.output_error(OUTPUT, reason))?;
        // Patch (gx, gy) covers resized pixels [p·gx, p·gx + p); its centre in continuous
        // coordinates is p·gx + p/2, which maps to original continuous (p·gx + p/2)·s and to
        // OpenCV pixel-centre coordinates by subtracting 0.5.
        let sx = width as f32 / rw as f32;
        let sy = height as f32 / rh as f32;
        let half = p as f32 / 2.0;
        Ok(FeatureMap {
            grid_width: layout.grid_width,
            grid_height: layout.grid_height,
            dim: cells.dim,
            data: cells.data,
            origin: Vec2::new(half * sx - 0.5, half * sy - 0.5),
            step: Vec2::new(p as f32 * sx, p as f32 * sy),
            image_width: width,
            image_height: height,
        })
    }
}

impl FeatureExtractor for Dinov2Onnx {
    fn name(&self) -> String {
        let file = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        match (self.static_width, self.static_height) {
            (Some(w), Some(h)) => {
                format!("dinov2-onnx({file},p{},{w}x{h})", self.config.patch_size)
            }
            _ => format!(
                "dinov2-onnx({file},p{},short{})",
                self.config.patch_size, self.config.short_side
            ),
        }
    }

    fn extract(&mut self, input: FeatureInput<'_>) -> Result<FeatureMap, FeaturesError> {
        self.features(input.rgb)
    }
}

/// The patch grid a token sequence is decoded into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TokenLayout {
    pub grid_width: u32,
    pub grid_height: u32,
}

/// L2-normalised patch tokens, row-major, and how many register tokens preceded them.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedTokens {
    pub dim: usize,
    pub registers: usize,
    pub data: Vec<f32>,
}

impl TokenLayout {
    /// Splits `[1, 1 + R + N, C]` into CLS, R registers and N patch tokens (R inferred), and
    /// L2-normalises each patch token (a zero token stays zero).
    pub fn decode(&self, shape: &[usize], data: &[f32]) -> Result<DecodedTokens, String> {
        let &[batch, tokens, dim] = shape else {
            return Err(format!("expected shape [1, tokens, C], got {shape:?}"));
        };
        if batch != 1 || dim == 0 || data.len() != tokens * dim {
            return Err(format!(
                "expected shape [1, tokens, C] with C > 0, got {shape:?} ({} values)",
                data.len()
            ));
        }
        let n = self.grid_width as usize * self.grid_height as usize;
        if tokens < 1 + n {
            return Err(format!(
                "{tokens} tokens cannot hold CLS + {n} patch tokens of a {}x{} grid \
                 (is the patch size right?)",
                self.grid_width, self.grid_height
            ));
        }
        let registers = tokens - 1 - n;
        let mut out = data[(1 + registers) * dim..].to_vec();
        for cell in out.chunks_exact_mut(dim) {
            let norm = cell.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > f32::MIN_POSITIVE {
                cell.iter_mut().for_each(|v| *v /= norm);
            }
        }
        Ok(DecodedTokens {
            dim,
            registers,
            data: out,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registers_are_skipped_and_patches_read_row_major() {
        // 2×2 grid, C = 2, one CLS and two registers; patch i = 5·(cos iθ, sin iθ).
        let layout = TokenLayout {
            grid_width: 2,
            grid_height: 2,
        };
        let theta = 0.3f32;
        let mut data = vec![9.0, 9.0, 7.0, 7.0, 8.0, 8.0];
        for i in 0..4 {
            let a = i as f32 * theta;
            data.extend([5.0 * a.cos(), 5.0 * a.sin()]);
        }
        let d = layout.decode(&[1, 7, 2], &data).unwrap();
        assert_eq!(d.registers, 2);
        assert_eq!(d.data.len(), 8);
        for (i, cell) in d.data.chunks(2).enumerate() {
            let a = i as f32 * theta;
            assert!((cell[0] - a.cos()).abs() < 1e-6 && (cell[1] - a.sin()).abs() < 1e-6);
        }
        let err = layout.decode(&[1, 4, 2], &data[..8]).unwrap_err();
        assert!(err.contains("cannot hold CLS + 4 patch tokens"), "{err}");
    }
}
