//! Segment Anything through ONNX: an image encoder and the prompt decoder as SAM's official
//! exporter (`scripts/export_onnx_model.py`) writes it.
//!
//! Owns SAM's preprocessing (longest side resized to 1024, padded bottom/right, normalised with
//! SAM's pixel mean/std), the prompt transform into that frame, and bringing the decoder's
//! masks back to the image as probabilities. Owns no mask choice (that is `segment`'s).
//!
//! Encoders come in two layouts, read from the model: `[1,3,S,S]` float, normalised and padded
//! by us (plain `torch.onnx.export` of `image_encoder`), or raw pixels of the resized image,
//! `[H,W,3]`/`[1,H,W,3]` float or uint8, normalised and padded inside the model (samexporter's
//! `--use-preprocess`). The input may be called `input_image` (segment-anything's and
//! samexporter's name), `x`, `image`, `images`, `pixel_values` or `input`.
//!
//! Mask order: SAM's multimask outputs in the decoder's token order (not sorted by score),
//! which SAM is trained to make nested from small to large: part, larger part, whole. An export
//! with `return_single_mask=False` returns four masks, the first being the single-mask output
//! token; it is dropped and tokens 1–3 are used.

use std::path::Path;

use glam::Vec2;
use ort::value::TensorElementType;

use super::{Masks, SegmentError, SegmentInput, Segmenter};
use crate::onnx::{
    resize_rgb_bilinear, sample_plane_bilinear, InputTensor, OnnxModel, OnnxRuntime, OutputTensor,
    SessionConfig, TensorSpec,
};

/// Input names SAM encoder exports use, in the order they are tried when there are several.
pub const ENCODER_INPUT_NAMES: &[&str] = &[
    "input_image",
    "x",
    "image",
    "images",
    "pixel_values",
    "input",
];
pub const EMBEDDINGS: &str = "image_embeddings";
/// SAM's normalisation, on 0–255 RGB.
pub const SAM_PIXEL_MEAN: [f32; 3] = [123.675, 116.28, 103.53];
pub const SAM_PIXEL_STD: [f32; 3] = [58.395, 57.12, 57.375];
/// Side of the decoder's `mask_input` (SAM's low-resolution mask frame).
pub const LOW_RES_SIDE: usize = 256;

const F32: TensorElementType = TensorElementType::Float32;
const DECODER_INPUTS: [TensorSpec; 6] = [
    TensorSpec {
        name: EMBEDDINGS,
        elem: F32,
        dims: &[Some(1), Some(256), Some(64), Some(64)],
    },
    TensorSpec {
        name: "point_coords",
        elem: F32,
        dims: &[Some(1), None, Some(2)],
    },
    TensorSpec {
        name: "point_labels",
        elem: F32,
        dims: &[Some(1), None],
    },
    TensorSpec {
        name: "mask_input",
        elem: F32,
        dims: &[Some(1), Some(1), Some(256), Some(256)],
    },
    TensorSpec {
        name: "has_mask_input",
        elem: F32,
        dims: &[Some(1)],
    },
    TensorSpec {
        name: "orig_im_size",
        elem: F32,
        dims: &[Some(2)],
    },
];
const DECODER_OUTPUTS: [TensorSpec; 2] = [
    TensorSpec {
        name: "masks",
        elem: F32,
        dims: &[Some(1), None, None, None],
    },
    TensorSpec {
        name: "iou_predictions",
        elem: F32,
        dims: &[Some(1), None],
    },
];
const ENCODER_EXPECTED: &str = "one image input (input_image | x | image | images | \
pixel_values | input) as f32[1,3,S,S] normalised, or raw pixels f32/u8 [H,W,3] or [1,H,W,3] \
-> image_embeddings f32[1,256,64,64]";

/// Settings of the SAM segmenter.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SamConfig {
    /// The encoder's square input side; a static NCHW input size in the model wins.
    pub longest_side: u32,
    pub pixel_mean: [f32; 3],
    pub pixel_std: [f32; 3],
    pub session: SessionConfig,
}

impl Default for SamConfig {
    fn default() -> Self {
        Self {
            longest_side: 1024,
            pixel_mean: SAM_PIXEL_MEAN,
            pixel_std: SAM_PIXEL_STD,
            session: SessionConfig::default(),
        }
    }
}

/// Element type of a raw-pixel encoder input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelType {
    F32,
    U8,
}

/// How the encoder wants its image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncoderLayout {
    /// `[1,3,S,S]` float: normalised and zero-padded here.
    Nchw,
    /// Raw 0–255 pixels of the resized image, `[H,W,3]` (or `[1,H,W,3]` with `batch`);
    /// the model normalises and pads. A static H×W is filled to with the mean colour.
    Hwc {
        batch: bool,
        pixel: PixelType,
        static_size: Option<(usize, usize)>,
    },
}

/// SAM's `ResizeLongestSide`: the image is scaled so its longest side is `longest_side`
/// (each side rounded as `floor(len·scale + 0.5)`) and sits at the top left of the square
/// frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PromptTransform {
    pub image_width: u32,
    pub image_height: u32,
    pub resized_width: u32,
    pub resized_height: u32,
    pub longest_side: u32,
}

impl PromptTransform {
    pub fn new(image_width: u32, image_height: u32, longest_side: u32) -> Self {
        let scale = longest_side as f64 / image_width.max(image_height).max(1) as f64;
        let fit = |len: u32| ((len as f64 * scale + 0.5).floor() as u32).clamp(1, longest_side);
        Self {
            image_width,
            image_height,
            resized_width: fit(image_width),
            resized_height: fit(image_height),
            longest_side,
        }
    }

    /// An image pixel (u, v) in the encoder's frame, as `SamPredictor` maps point prompts:
    /// each axis times resized/original. (The decoder adds the half pixel itself.)
    pub fn to_model(&self, uv: Vec2) -> Vec2 {
        Vec2::new(
            uv.x * self.resized_width as f32 / self.image_width as f32,
            uv.y * self.resized_height as f32 / self.image_height as f32,
        )
    }
}

/// The encoder's output for one image.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageEmbeddings {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
    pub transform: PromptTransform,
}

/// SAM (encoder + decoder ONNX) as a [`Segmenter`].
#[derive(Debug)]
pub struct SamOnnx {
    encoder: OnnxModel,
    decoder: OnnxModel,
    encoder_input: String,
    encoder_output: String,
    layout: EncoderLayout,
    side: u32,
    config: SamConfig,
    name: String,
}

impl SamOnnx {
    /// Loads both models and checks them: the encoder's single image input (name and layout
    /// read from it) and `image_embeddings` output; the decoder's official signature.
    pub fn new(
        runtime: &OnnxRuntime,
        encoder_path: &Path,
        decoder_path: &Path,
        config: SamConfig,
    ) -> Result<Self, SegmentError> {
        let encoder = runtime.load_model(encoder_path, "SAM encoder", &config.session)?;
        let decoder = runtime.load_model(decoder_path, "SAM decoder", &config.session)?;
        decoder.check(&DECODER_INPUTS, &DECODER_OUTPUTS)?;
        let (encoder_input, layout, static_side) = encoder_input(&encoder)?;
        let encoder_output = encoder_output(&encoder)?;
        let side = static_side.unwrap_or(config.longest_side);
        let file = |p: &Path| -> String {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let name = format!(
            "sam-onnx({},{},{side})",
            file(encoder_path),
            file(decoder_path)
        );
        Ok(Self {
            encoder,
            decoder,
            encoder_input,
            encoder_output,
            layout,
            side,
            config,
            name,
        })
    }

    pub fn layout(&self) -> EncoderLayout {
        self.layout
    }

    pub fn encoder_input_name(&self) -> &str {
        &self.encoder_input
    }

    pub fn prompt_transform(&self, width: u32, height: u32) -> PromptTransform {
        PromptTransform::new(width, height, self.side)
    }

    /// Runs the encoder on an image.
    pub fn encode(&mut self, rgb: &image::RgbImage) -> Result<ImageEmbeddings, SegmentError> {
        let (width, height) = rgb.dimensions();
        if width == 0 || height == 0 {
            return Err(SegmentError::Input {
                reason: "empty image".to_string(),
            });
        }
        let t = self.prompt_transform(width, height);
        let (rw, rh) = (t.resized_width as usize, t.resized_height as usize);
        let resized = resize_rgb_bilinear(rgb, t.resized_width, t.resized_height);
        let (mean, std) = (self.config.pixel_mean, self.config.pixel_std);
        let input = match self.layout {
            EncoderLayout::Nchw => {
                let s = self.side as usize;
                let plane = s * s;
                // Zero after normalisation in the padding, as SAM's preprocess pads.
                let mut chw = vec![0.0f32; 3 * plane];
                for y in 0..rh {
                    for x in 0..rw {
                        let px = &resized[(y * rw + x) * 3..][..3];
                        for c in 0..3 {
                            chw[c * plane + y * s + x] = (px[c] - mean[c]) / std[c];
                        }
                    }
                }
                InputTensor::F32 {
                    shape: vec![1, 3, s, s],
                    data: chw,
                }
            }
            EncoderLayout::Hwc {
                batch,
                pixel,
                static_size,
            } => {
                let (h, w) = static_size.unwrap_or((rh, rw));
                if h < rh || w < rw {
                    return Err(self
                        .encoder
                        .signature_error(
                            format!(
                                "static input {h}x{w} is smaller than the resized image {rh}x{rw}"
                            ),
                            ENCODER_EXPECTED.to_string(),
                        )
                        .into());
                }
                // The mean colour normalises to zero inside the model, like SAM's padding.
                let mut hwc: Vec<f32> = mean.iter().copied().cycle().take(h * w * 3).collect();
                for y in 0..rh {
                    hwc[y * w * 3..][..rw * 3].copy_from_slice(&resized[y * rw * 3..][..rw * 3]);
                }
                let shape = if batch {
                    vec![1, h, w, 3]
                } else {
                    vec![h, w, 3]
                };
                match pixel {
                    PixelType::F32 => InputTensor::F32 { shape, data: hwc },
                    PixelType::U8 => InputTensor::U8 {
                        shape,
                        data: hwc
                            .iter()
                            .map(|v| v.round().clamp(0.0, 255.0) as u8)
                            .collect(),
                    },
                }
            }
        };
        let out_name = self.encoder_output.clone();
        let mut out = self
            .encoder
            .run(vec![(self.encoder_input.as_str(), input)], &[&out_name])?;
        let OutputTensor { shape, data } = out.pop().ok_or_else(|| {
            self.encoder
                .output_error(&out_name, "not produced by the model".into())
        })?;
        if shape.len() != 4 || shape[0] != 1 {
            return Err(self
                .encoder
                .output_error(&out_name, format!("expected [1,256,64,64], got {shape:?}"))
                .into());
        }
        Ok(ImageEmbeddings {
            shape,
            data,
            transform: t,
        })
    }

    /// Runs the decoder for one point prompt (image pixel, OpenCV convention) and returns
    /// the three multimask outputs as probabilities at the image's size.
    pub fn decode(
        &mut self,
        embeddings: &ImageEmbeddings,
        prompt: Vec2,
    ) -> Result<Masks, SegmentError> {
        let t = embeddings.transform;
        let (width, height) = (t.image_width, t.image_height);
        let inside = prompt.x >= -0.5
            && prompt.y >= -0.5
            && prompt.x < width as f32 - 0.5
            && prompt.y < height as f32 - 0.5;
        if !prompt.is_finite() || !inside {
            return Err(SegmentError::Input {
                reason: format!(
                    "prompt ({}, {}) is outside the {width}x{height} image",
                    prompt.x, prompt.y
                ),
            });
        }
        let p = t.to_model(prompt);
        // The exporter's convention without a box: one padding point (0, 0) labelled −1.
        let inputs = vec![
            (
                EMBEDDINGS,
                InputTensor::F32 {
                    shape: embeddings.shape.clone(),
                    data: embeddings.data.clone(),
                },
            ),
            (
                "point_coords",
                InputTensor::F32 {
                    shape: vec![1, 2, 2],
                    data: vec![p.x, p.y, 0.0, 0.0],
                },
            ),
            (
                "point_labels",
                InputTensor::F32 {
                    shape: vec![1, 2],
                    data: vec![1.0, -1.0],
                },
            ),
            (
                "mask_input",
                InputTensor::F32 {
                    shape: vec![1, 1, LOW_RES_SIDE, LOW_RES_SIDE],
                    data: vec![0.0; LOW_RES_SIDE * LOW_RES_SIDE],
                },
            ),
            (
                "has_mask_input",
                InputTensor::F32 {
                    shape: vec![1],
                    data: vec![0.0],
                },
            ),
            (
                "orig_im_size",
                InputTensor::F32 {
                    shape: vec![2],
                    data: vec![height as f32, width as f32],
                },
            ),
        ];
        let out = self.decoder.run(inputs, &["masks", "iou_predictions"])?;
        let [masks, iou] = <[OutputTensor; 2]>::try_from(out).map_err(|_| {
            self.decoder
                .output_error("masks", "missing outputs".to_string())
        })?;
        let &[1, count, mh, mw] = masks.shape.as_slice() else {
            return Err(self
                .decoder
                .output_error(
                    "masks",
                    format!("expected [1,3,H,W], got {:?}", masks.shape),
                )
                .into());
        };
        let first = match count {
            3 => 0,
            4 => 1,
            _ => {
                return Err(self
                    .decoder
                    .output_error(
                        "masks",
                        format!(
                            "{count} masks; PartPose needs SAM's three multimask outputs \
                             (export with return_single_mask=False)"
                        ),
                    )
                    .into())
            }
        };
        if iou.data.len() != count || masks.data.len() != count * mh * mw || mh == 0 || mw == 0 {
            return Err(self
                .decoder
                .output_error(
                    "iou_predictions",
                    format!(
                        "shape {:?} does not match masks {:?}",
                        iou.shape, masks.shape
                    ),
                )
                .into());
        }
        let plane = mh * mw;
        let to_image = |k: usize| logits_to_image(&masks.data[k * plane..][..plane], mw, mh, &t);
        Ok(Masks {
            width,
            height,
            masks: [to_image(first), to_image(first + 1), to_image(first + 2)],
            scores: [iou.data[first], iou.data[first + 1], iou.data[first + 2]],
        })
    }
}

impl Segmenter for SamOnnx {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn segment(&mut self, input: SegmentInput<'_>) -> Result<Masks, SegmentError> {
        let embeddings = self.encode(input.rgb)?;
        self.decode(&embeddings, input.prompt)
    }
}

/// The encoder's image input: its name, layout and static square side (NCHW only).
fn encoder_input(model: &OnnxModel) -> Result<(String, EncoderLayout, Option<u32>), SegmentError> {
    let inputs = &model.signature().inputs;
    let chosen = if inputs.len() == 1 {
        inputs.first()
    } else {
        ENCODER_INPUT_NAMES
            .iter()
            .find_map(|n| inputs.iter().find(|t| t.name == *n))
    };
    let mismatch = |problem: String| -> SegmentError {
        model
            .signature_error(problem, ENCODER_EXPECTED.to_string())
            .into()
    };
    let Some(info) = chosen.filter(|_| inputs.len() == 1) else {
        return Err(mismatch(format!(
            "expected exactly one image input, found {}",
            inputs.len()
        )));
    };
    let pixel = if info.is_f32() {
        PixelType::F32
    } else if info.is_u8() {
        PixelType::U8
    } else {
        return Err(mismatch(format!(
            "input `{}` is {}, not f32 or u8",
            info.name, info.elem
        )));
    };
    let dim = |i: usize| info.static_dim(i);
    let layout = match info.shape.len() {
        4 if dim(1) == Some(3) && dim(3) != Some(3) => {
            if pixel != PixelType::F32 {
                return Err(mismatch(format!(
                    "NCHW input `{}` must be f32, is {}",
                    info.name, info.elem
                )));
            }
            let side = match (dim(2), dim(3)) {
                (Some(h), Some(w)) if h == w => Some(h as u32),
                (None, None) => None,
                (h, w) => {
                    return Err(mismatch(format!(
                        "NCHW input `{}` must be square, is {h:?}x{w:?}",
                        info.name
                    )))
                }
            };
            return Ok((info.name.clone(), EncoderLayout::Nchw, side));
        }
        4 if dim(3) == Some(3) && dim(0).unwrap_or(1) == 1 => EncoderLayout::Hwc {
            batch: true,
            pixel,
            static_size: dim(1).zip(dim(2)),
        },
        3 if dim(2) == Some(3) => EncoderLayout::Hwc {
            batch: false,
            pixel,
            static_size: dim(0).zip(dim(1)),
        },
        _ => {
            return Err(mismatch(format!(
                "cannot tell the layout of input `{}`",
                info.name
            )))
        }
    };
    Ok((info.name.clone(), layout, None))
}

fn encoder_output(model: &OnnxModel) -> Result<String, SegmentError> {
    let outputs = &model.signature().outputs;
    let info = outputs
        .iter()
        .find(|t| t.name == EMBEDDINGS)
        .or_else(|| (outputs.len() == 1).then(|| &outputs[0]));
    match info {
        Some(t) if t.is_f32() && t.shape.len() == 4 => Ok(t.name.clone()),
        _ => Err(model
            .signature_error(
                "no f32 rank-4 `image_embeddings` output".to_string(),
                ENCODER_EXPECTED.to_string(),
            )
            .into()),
    }
}

/// A decoder mask (logits) at the image's size, as probabilities (sigmoid).
///
/// A mask at the image's size is used as is. A square mask of a non-square image is SAM's
/// padded frame (the 256×256 low-res masks, or 1024×1024): the image covers its top-left
/// resized_w×resized_h part. Any other size is taken to cover the image exactly. Sampling is
/// bilinear on logits with pixel centres aligned, as the exporter's own post-processing does.
pub fn logits_to_image(logits: &[f32], mw: usize, mh: usize, t: &PromptTransform) -> Vec<f32> {
    let (w, h) = (t.image_width as usize, t.image_height as usize);
    let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
    if (mw, mh) == (w, h) {
        return logits.iter().map(|&x| sigmoid(x)).collect();
    }
    // Mask pixels per image pixel along each axis.
    let (kx, ky) = if mw == mh && w != h {
        let frame = t.longest_side as f32;
        (
            t.resized_width as f32 / w as f32 * mw as f32 / frame,
            t.resized_height as f32 / h as f32 * mh as f32 / frame,
        )
    } else {
        (mw as f32 / w as f32, mh as f32 / h as f32)
    };
    let xs: Vec<f32> = (0..w).map(|u| (u as f32 + 0.5) * kx - 0.5).collect();
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        let y = (v as f32 + 0.5) * ky - 0.5;
        out.extend(
            xs.iter()
                .map(|&x| sigmoid(sample_plane_bilinear(logits, mw, mh, x, y))),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prompt_transform_matches_resize_longest_side() {
        let t = PromptTransform::new(640, 480, 1024);
        assert_eq!((t.resized_width, t.resized_height), (1024, 768));
        assert_eq!(t.to_model(Vec2::new(400.0, 150.0)), Vec2::new(640.0, 240.0));
        // 500×333 → 1024 × floor(333·2.048 + 0.5) = 682.
        let t = PromptTransform::new(500, 333, 1024);
        assert_eq!((t.resized_width, t.resized_height), (1024, 682));
        let p = t.to_model(Vec2::new(250.0, 100.0));
        assert!((p.x - 512.0).abs() < 1e-4 && (p.y - 100.0 * 682.0 / 333.0).abs() < 1e-4);
    }

    #[test]
    fn low_res_mask_maps_through_the_padded_frame() {
        // 640×480 image: in the 256×256 low-res frame the image covers the top 192 rows
        // (0.4 low-res pixels per image pixel). Logits step from −10 to 10 between low-res
        // rows 95 and 96, crossing 0 at 95.5, i.e. image row (95.5 + 0.5) / 0.4 − 0.5 = 239.5.
        let t = PromptTransform::new(640, 480, 1024);
        let logits: Vec<f32> = (0..256 * 256)
            .map(|i| if i / 256 < 96 { -10.0 } else { 10.0 })
            .collect();
        let probs = logits_to_image(&logits, 256, 256, &t);
        assert_eq!(probs.len(), 640 * 480);
        let col: Vec<f32> = (0..480).map(|v| probs[v * 640 + 100]).collect();
        let first_on = col.iter().position(|&p| p > 0.5).unwrap();
        assert_eq!(first_on, 240);
        assert!(col[479] > 0.99);
    }
}
