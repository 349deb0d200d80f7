//! The ONNX stages on the tiny models in tests/data/onnx/ (built by
//! scripts/make_tiny_models.py with the real exports' signatures). They need ONNX Runtime:
//! `pip install onnxruntime==1.31.1` or ORT_DYLIB_PATH; without it these tests fail.

use std::path::{Path, PathBuf};

use glam::{UVec2, Vec2};
use image::{Rgb, RgbImage};
use partpose::features::dinov2::{Dinov2Config, Dinov2Onnx};
use partpose::features::{FeatureExtractor, FeatureInput, FeatureMap};
use partpose::onnx::{OnnxRuntime, INSTALL_HINT};
use partpose::segment::sam::{EncoderLayout, PixelType, SamConfig, SamOnnx};
use partpose::segment::{Masks, SegmentInput, Segmenter};

fn model(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/onnx")
        .join(name)
}

fn runtime() -> &'static OnnxRuntime {
    match OnnxRuntime::init(None) {
        Ok(rt) => rt,
        Err(e) => panic!("these tests need ONNX Runtime: {e}"),
    }
}

/// The cell whose feature has the highest cosine similarity to `query`, and that similarity.
fn argmax_cosine(map: &FeatureMap, query: &[f32]) -> (UVec2, f32) {
    let qn = query.iter().map(|v| v * v).sum::<f32>().sqrt();
    let mut best = (UVec2::ZERO, f32::NEG_INFINITY);
    for gy in 0..map.grid_height {
        for gx in 0..map.grid_width {
            let dot: f32 = map.cell(gx, gy).iter().zip(query).map(|(a, b)| a * b).sum();
            let sim = dot / qn;
            if sim > best.1 {
                best = (UVec2::new(gx, gy), sim);
            }
        }
    }
    best
}

fn second_best(map: &FeatureMap, query: &[f32], best: UVec2) -> f32 {
    let mut s = f32::NEG_INFINITY;
    for gy in 0..map.grid_height {
        for gx in 0..map.grid_width {
            if UVec2::new(gx, gy) != best {
                let dot: f32 = map.cell(gx, gy).iter().zip(query).map(|(a, b)| a * b).sum();
                s = s.max(dot);
            }
        }
    }
    s
}

const GREY: Rgb<u8> = Rgb([128, 128, 128]);
const RED: Rgb<u8> = Rgb([230, 20, 30]);

/// A grey 640×480 image with a red rectangle over pixels [u0, u1) × [v0, v1).
fn planted(u0: u32, u1: u32, v0: u32, v1: u32) -> RgbImage {
    RgbImage::from_fn(640, 480, |u, v| {
        if (u0..u1).contains(&u) && (v0..v1).contains(&v) {
            RED
        } else {
            GREY
        }
    })
}

fn features(ex: &mut dyn FeatureExtractor, rgb: &RgbImage) -> FeatureMap {
    ex.extract(FeatureInput {
        rgb,
        depth: None,
        intrinsics: None,
        foreground: None,
    })
    .unwrap()
}

#[test]
fn dinov2_static_with_registers_maps_tokens_to_pixels() {
    let mut ex = Dinov2Onnx::new(
        runtime(),
        &model("tiny_dinov2.onnx"),
        Dinov2Config::default(),
    )
    .unwrap();
    // Static [1,3,224,224]: a 16×16 grid whatever the image size.
    assert_eq!(ex.input_size(640, 480), (224, 224));
    let query_map = features(&mut ex, &RgbImage::from_pixel(640, 480, RED));
    let query = query_map.cell(0, 0).to_vec();

    // Patch (5, 9) covers resized pixels [70, 84) × [126, 140); its centre maps to
    // ((70 + 7)·640/224 − 0.5, (126 + 7)·480/224 − 0.5) = (219.5, 284.5), and one patch is
    // 40×30 original pixels. Plant exactly that patch.
    let map = features(&mut ex, &planted(200, 240, 270, 300));
    assert_eq!((map.grid_width, map.grid_height, map.dim), (16, 16, 8));
    assert_eq!((map.image_width, map.image_height), (640, 480));
    let centre = map.grid_to_image(Vec2::new(5.0, 9.0));
    assert!(
        (centre - Vec2::new(219.5, 284.5)).abs().max_element() < 1e-3,
        "{centre}"
    );
    assert!((map.step - Vec2::new(40.0, 30.0)).abs().max_element() < 1e-4);
    // Cells are unit vectors.
    let norm: f32 = map.cell(3, 4).iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);

    // With the 4 registers skipped, the planted patch is at (5, 9); reading registers as
    // patches would put it 4 cells to the right.
    let (cell, sim) = argmax_cosine(&map, &query);
    assert_eq!(cell, UVec2::new(5, 9));
    assert!(sim > 0.9999, "{sim}");
    assert!(second_best(&map, &query, cell) < sim - 0.01);
}

#[test]
fn dinov2_dynamic_without_registers_on_a_non_square_image() {
    let mut ex = Dinov2Onnx::new(
        runtime(),
        &model("tiny_dinov2_dynamic.onnx"),
        Dinov2Config::default(),
    )
    .unwrap();
    // Short side 480 → 224; 640·224/480 = 298.7 → 21 patches → 294.
    assert_eq!(ex.input_size(640, 480), (294, 224));
    let query = features(&mut ex, &RgbImage::from_pixel(640, 480, RED))
        .cell(0, 0)
        .to_vec();
    // Cell (12, 3): centre ((12·14 + 7)·640/294 − 0.5, (3·14 + 7)·480/224 − 0.5).
    let expect = Vec2::new(175.0 * 640.0 / 294.0 - 0.5, 49.0 * 480.0 / 224.0 - 0.5);
    // A 31×31 red square centred on it (380.4, 104.5).
    let map = features(&mut ex, &planted(365, 396, 89, 120));
    assert_eq!((map.grid_width, map.grid_height), (21, 16));
    let got = map.grid_to_image(Vec2::new(12.0, 3.0));
    assert!(
        (got - expect).abs().max_element() < 1e-3,
        "{got} vs {expect}"
    );
    let (cell, sim) = argmax_cosine(&map, &query);
    assert_eq!(cell, UVec2::new(12, 3));
    assert!(sim > 0.999, "{sim}");
    // The found cell's centre is within half a cell of the planted square's centre.
    let found = map.grid_to_image(cell.as_vec2());
    let d = (found - Vec2::new(380.0, 104.0)).abs();
    assert!(
        d.x <= map.step.x / 2.0 && d.y <= map.step.y / 2.0,
        "{found}"
    );
    assert!(ex.name().contains("tiny_dinov2_dynamic.onnx"));
}

fn mask_stats(m: &Masks, k: usize) -> (Vec2, usize) {
    let mut sum = Vec2::ZERO;
    let mut n = 0;
    for v in 0..m.height {
        for u in 0..m.width {
            if m.masks[k][(v * m.width + u) as usize] > 0.5 {
                sum += Vec2::new(u as f32, v as f32);
                n += 1;
            }
        }
    }
    (sum / n.max(1) as f32, n)
}

fn segment(sam: &mut SamOnnx, rgb: &RgbImage, prompt: Vec2) -> Masks {
    sam.segment(SegmentInput {
        rgb,
        depth: None,
        intrinsics: None,
        prompt,
        object_diameter_m: None,
        support: None,
    })
    .unwrap()
}

/// The tiny decoder's masks are disks of radius 8, 16, 32 low-res pixels = 20, 40, 80 image
/// pixels (640×480: 1024/640 = 1.6 frame pixels per image pixel, 4 per low-res pixel) around
/// the prompt, with iou [0.9, 0.8, 0.7] only if the (0,0)/−1 padding point was sent.
fn check_disks(m: &Masks, prompt: Vec2) {
    assert_eq!((m.width, m.height), (640, 480));
    assert_eq!(
        m.masks.iter().map(|x| x.len()).collect::<Vec<_>>(),
        vec![640 * 480; 3]
    );
    for (k, want) in [0.9f32, 0.8, 0.7].iter().enumerate() {
        assert!((m.scores[k] - want).abs() < 1e-6, "scores {:?}", m.scores);
    }
    for (k, radius) in [20.0f32, 40.0, 80.0].iter().enumerate() {
        let (centroid, area) = mask_stats(m, k);
        assert!(
            (centroid - prompt).length() < 1.0,
            "mask {k}: centroid {centroid} vs prompt {prompt}"
        );
        let want = std::f32::consts::PI * radius * radius;
        assert!(
            (area as f32 - want).abs() < 0.03 * want,
            "mask {k}: area {area} vs {want}"
        );
    }
}

#[test]
fn sam_prompt_and_masks_land_on_the_prompt_pixel() {
    let mut sam = SamOnnx::new(
        runtime(),
        &model("tiny_sam_encoder.onnx"),
        &model("tiny_sam_decoder.onnx"),
        SamConfig::default(),
    )
    .unwrap();
    assert_eq!(sam.layout(), EncoderLayout::Nchw);
    assert_eq!(sam.encoder_input_name(), "input_image");
    let rgb = planted(300, 500, 100, 200);
    for prompt in [Vec2::new(400.0, 150.0), Vec2::new(123.0, 377.0)] {
        let m = segment(&mut sam, &rgb, prompt);
        check_disks(&m, prompt);
    }
}

#[test]
fn sam_low_res_four_mask_decoder_is_resized_back_and_token0_dropped() {
    let mut sam = SamOnnx::new(
        runtime(),
        &model("tiny_sam_encoder.onnx"),
        &model("tiny_sam_decoder_lowres.onnx"),
        SamConfig::default(),
    )
    .unwrap();
    let rgb = planted(300, 500, 100, 200);
    let prompt = Vec2::new(400.0, 150.0);
    check_disks(&segment(&mut sam, &rgb, prompt), prompt);
}

#[test]
fn sam_encoder_layouts_agree_and_pad_bottom_right() {
    let rgb = RgbImage::from_pixel(640, 480, Rgb([200, 100, 50]));
    let mut nchw = SamOnnx::new(
        runtime(),
        &model("tiny_sam_encoder.onnx"),
        &model("tiny_sam_decoder.onnx"),
        SamConfig::default(),
    )
    .unwrap();
    let mut hwc = SamOnnx::new(
        runtime(),
        &model("tiny_sam_encoder_hwc.onnx"),
        &model("tiny_sam_decoder.onnx"),
        SamConfig::default(),
    )
    .unwrap();
    assert_eq!(
        hwc.layout(),
        EncoderLayout::Hwc {
            batch: false,
            pixel: PixelType::F32,
            static_size: None
        }
    );
    let a = nchw.encode(&rgb).unwrap();
    let b = hwc.encode(&rgb).unwrap();
    assert_eq!(a.shape, vec![1, 256, 64, 64]);
    assert_eq!(a.shape, b.shape);
    let max_diff = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(max_diff < 1e-4, "{max_diff}");
    // 480 rows → 768 of 1024 → embedding rows 0..48 see the image, 48..64 the padding.
    let at = |c: usize, y: usize, x: usize| a.data[(c * 64 + y) * 64 + x];
    for c in [0, 17, 255] {
        assert!((at(c, 0, 0) - at(c, 47, 63)).abs() < 1e-4);
        assert!((at(c, 48, 0) - at(c, 63, 63)).abs() < 1e-4);
    }
    assert!((0..256).any(|c| (at(c, 47, 10) - at(c, 48, 10)).abs() > 0.1));
}

#[test]
fn mismatched_models_list_what_they_have_and_what_was_expected() {
    // The encoder given as the decoder.
    let err = SamOnnx::new(
        runtime(),
        &model("tiny_sam_encoder.onnx"),
        &model("tiny_sam_encoder.onnx"),
        SamConfig::default(),
    )
    .unwrap_err()
    .to_string();
    for needle in [
        "SAM decoder model does not match",
        "input `point_coords` is missing",
        "unexpected input `input_image`",
        "output `masks` is missing",
        "model has: inputs (input_image f32[1,3,1024,1024]) -> outputs (image_embeddings f32[1,256,64,64])",
        "expected: inputs (image_embeddings f32[1,256,64,64], point_coords f32[1,?,2], point_labels f32[1,?], mask_input f32[1,1,256,256], has_mask_input f32[1], orig_im_size f32[2])",
        "tiny_sam_encoder.onnx",
    ] {
        assert!(err.contains(needle), "missing {needle:?} in:\n{err}");
    }
    // The decoder given as the encoder: six inputs, none an image.
    let err = SamOnnx::new(
        runtime(),
        &model("tiny_sam_decoder.onnx"),
        &model("tiny_sam_decoder.onnx"),
        SamConfig::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("SAM encoder model does not match"), "{err}");
    assert!(
        err.contains("expected exactly one image input, found 6"),
        "{err}"
    );
    // A SAM model given as DINOv2.
    let err = Dinov2Onnx::new(
        runtime(),
        &model("tiny_sam_encoder.onnx"),
        Dinov2Config::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("input `pixel_values` is missing"), "{err}");
    assert!(
        err.contains("output `last_hidden_state` is missing"),
        "{err}"
    );
    assert!(err.contains("input_image f32[1,3,1024,1024]"), "{err}");
}

#[test]
fn a_missing_runtime_says_how_to_install_it() {
    let bad = Path::new("/nonexistent/libonnxruntime.so.1.31.1");
    let err = OnnxRuntime::init(Some(bad)).unwrap_err().to_string();
    assert!(
        err.contains("/nonexistent/libonnxruntime.so.1.31.1"),
        "{err}"
    );
    assert!(err.contains("pip install onnxruntime==1.31.1"), "{err}");
    assert!(err.contains("ORT_DYLIB_PATH"), "{err}");
    assert!(err.ends_with(INSTALL_HINT), "{err}");
    // A missing model file names the file.
    let err = Dinov2Onnx::new(runtime(), &model("nope.onnx"), Dinov2Config::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("ONNX model not found") && err.contains("nope.onnx"),
        "{err}"
    );
}

#[test]
fn prompts_outside_the_image_are_rejected() {
    let mut sam = SamOnnx::new(
        runtime(),
        &model("tiny_sam_encoder.onnx"),
        &model("tiny_sam_decoder.onnx"),
        SamConfig::default(),
    )
    .unwrap();
    let rgb = RgbImage::from_pixel(64, 48, GREY);
    let err = sam
        .segment(SegmentInput {
            rgb: &rgb,
            depth: None,
            intrinsics: None,
            object_diameter_m: None,
            prompt: Vec2::new(70.0, 10.0),
            support: None,
        })
        .unwrap_err()
        .to_string();
    assert!(err.contains("outside the 64x48 image"), "{err}");
}
