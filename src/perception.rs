//! PartPose's front end on one image (III-A to III-C): keypoint transfer, point-prompted
//! segmentation, mask choice and the ROI's 3D position, with stage timings.
//!
//! Owns the order of the stages and their per-image failure reasons; the stages themselves
//! live in [`crate::features`], [`crate::segment`] and [`crate::roi`].

use crate::dataset::DepthImage;
use crate::features::{transfer, FeatureExtractor, FeatureInput, FeatureMap, FeaturesError};
use crate::geometry::Intrinsics;
use crate::roi::{position, PositionConfig, RoiError, RoiPosition};
use crate::segment::{MaskChoice, Masks, SegmentError, SegmentInput, Segmenter};
use glam::Vec2;
use serde::{Deserialize, Serialize};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    #[error("features")]
    Features(#[from] FeaturesError),
    #[error("segmentation")]
    Segment(#[from] SegmentError),
    #[error("ROI position")]
    Roi(#[from] RoiError),
    #[error("transferred keypoint ({u:.1}, {v:.1}) is outside the {width}×{height} image")]
    KeypointOutside {
        u: f32,
        v: f32,
        width: u32,
        height: u32,
    },
}

/// Settings of the front end.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PerceptionConfig {
    pub mask_choice: MaskChoice,
    /// Which pixels may receive the keypoint (those above the support plane).
    pub foreground: crate::segment::RegionConfig,
    pub position: PositionConfig,
}

/// A reference image's features and its annotated keypoint.
#[derive(Debug, Clone)]
pub struct Reference {
    pub obj_id: u32,
    pub features: FeatureMap,
    pub keypoint_uv: Vec2,
}

/// Milliseconds per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    pub features_ms: f64,
    pub transfer_ms: f64,
    pub segment_ms: f64,
    pub position_ms: f64,
}

impl StageTimes {
    pub fn total_ms(&self) -> f64 {
        self.features_ms + self.transfer_ms + self.segment_ms + self.position_ms
    }
}

/// Everything the front end found in one image.
#[derive(Debug, Clone)]
pub struct Perception {
    pub keypoint_uv: Vec2,
    pub similarity: f32,
    pub masks: Masks,
    /// The mask chosen by [`PerceptionConfig::mask_choice`].
    pub chosen: Vec<bool>,
    pub position: RoiPosition,
    pub times: StageTimes,
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// Computes a reference's features once, to be reused for every test image.
pub fn reference(
    features: &mut dyn FeatureExtractor,
    obj_id: u32,
    rgb: &image::RgbImage,
    depth: Option<&DepthImage>,
    intrinsics: Option<&Intrinsics>,
    keypoint_uv: Vec2,
) -> Result<Reference, FeaturesError> {
    let map = features.extract(FeatureInput {
        rgb,
        depth,
        intrinsics,
        foreground: None,
    })?;
    Ok(Reference {
        obj_id,
        features: map,
        keypoint_uv,
    })
}

/// One RGB-D image and its camera.
#[derive(Clone, Copy)]
pub struct Observation<'a> {
    pub rgb: &'a image::RgbImage,
    pub depth: &'a DepthImage,
    pub intrinsics: &'a Intrinsics,
}

/// Runs the front end on one RGB-D image. The test image's features may be passed in when they
/// were already computed for another object of the same image.
pub fn perceive(
    features: &mut dyn FeatureExtractor,
    segmenter: &mut dyn Segmenter,
    reference: &Reference,
    obs: Observation<'_>,
    cfg: &PerceptionConfig,
    test_features: Option<&FeatureMap>,
) -> Result<Perception, PerceptionError> {
    let Observation {
        rgb,
        depth,
        intrinsics: k,
    } = obs;
    let mut times = StageTimes::default();
    let started = Instant::now();
    // The keypoint lies on an object: pixels of the support surface are no candidates, and
    // the built-in descriptor leaves them out. Found once, used by both.
    let foreground = crate::segment::region::foreground(depth, k, &cfg.foreground);
    let computed;
    let test_map = match test_features {
        Some(map) => map,
        None => {
            computed = features.extract(FeatureInput {
                rgb,
                depth: Some(depth),
                intrinsics: Some(k),
                foreground: foreground.as_deref(),
            })?;
            &computed
        }
    };
    times.features_ms = ms(started);
    let started = Instant::now();
    let t = transfer(
        &reference.features,
        reference.keypoint_uv,
        test_map,
        foreground.as_deref(),
    )?;
    times.transfer_ms = ms(started);
    if !k.contains(t.uv) {
        return Err(PerceptionError::KeypointOutside {
            u: t.uv.x,
            v: t.uv.y,
            width: k.width,
            height: k.height,
        });
    }
    let started = Instant::now();
    let masks = segmenter.segment(SegmentInput {
        rgb,
        depth: Some(depth),
        intrinsics: Some(k),
        prompt: t.uv,
    })?;
    times.segment_ms = ms(started);
    let started = Instant::now();
    let chosen = cfg.mask_choice.apply(&masks);
    let position = position(&chosen, depth, k, &cfg.position)?;
    times.position_ms = ms(started);
    Ok(Perception {
        keypoint_uv: t.uv,
        similarity: t.similarity,
        masks,
        chosen,
        position,
        times,
    })
}

/// Loads an object's reference image and keypoint from a dataset and computes its features.
/// Where the reference folder also holds `depth.png` and `camera.json` (`cam_K`,
/// `depth_scale`), the extractor gets them too (the built-in descriptor then knows the scale).
pub fn load_reference(
    ds: &crate::dataset::Dataset,
    obj_id: u32,
    features: &mut dyn FeatureExtractor,
) -> Result<Reference, ReferenceError> {
    let (rgb, keypoint) = ds.reference(obj_id)?;
    let dir = crate::dataset::reference_dir(&ds.root, obj_id);
    let camera_path = dir.join("camera.json");
    let (depth, k) = if camera_path.exists() {
        let text = std::fs::read_to_string(&camera_path).map_err(|e| ReferenceError::Camera {
            reason: e.to_string(),
            path: camera_path.clone(),
        })?;
        let cam: ReferenceCamera =
            serde_json::from_str(&text).map_err(|e| ReferenceError::Camera {
                reason: e.to_string(),
                path: camera_path.clone(),
            })?;
        let k = Intrinsics::from_cam_k(&cam.cam_k, rgb.width(), rgb.height());
        let depth_path = dir.join("depth.png");
        let depth = if depth_path.exists() {
            Some(crate::dataset::read_depth_png(
                &depth_path,
                cam.depth_scale,
            )?)
        } else {
            None
        };
        (depth, Some(k))
    } else {
        (None, None)
    };
    let uv = Vec2::new(keypoint.uv[0], keypoint.uv[1]);
    Ok(reference(
        features,
        obj_id,
        &rgb,
        depth.as_ref(),
        k.as_ref(),
        uv,
    )?)
}

/// `reference/obj_XXXXXX/camera.json`, an optional partpose addition to the layout.
#[derive(Debug, Clone, Deserialize)]
struct ReferenceCamera {
    #[serde(rename = "cam_K")]
    cam_k: [f64; 9],
    #[serde(default = "one")]
    depth_scale: f32,
}

fn one() -> f32 {
    1.0
}

#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Features(#[from] FeaturesError),
    #[error("cannot read the reference camera: {reason} ({path})")]
    Camera {
        reason: String,
        path: std::path::PathBuf,
    },
}
