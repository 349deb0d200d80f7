//! PartPose's front end on one image (III-A to III-C): keypoint transfer, point-prompted
//! segmentation, mask choice and the ROI's 3D position, with stage timings.
//!
//! Owns the order of the stages and their per-image failure reasons; the stages themselves
//! live in [`crate::features`], [`crate::segment`] and [`crate::roi`].

use crate::dataset::DepthImage;
use crate::features::{transfer, FeatureExtractor, FeatureInput, FeatureMap, FeaturesError, Match};
use crate::geometry::Intrinsics;
use crate::roi::{position, PositionConfig, RoiError, RoiPosition};
use crate::segment::{MaskChoice, Masks, SegmentError, SegmentInput, Segmenter};
use crate::stats::median;
use glam::Vec2;
use rayon::prelude::*;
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
    /// Whether the reference came with depth and a camera. Without them its features are
    /// taken at fixed pixel sizes, and so are the test image's (see [`perceive`]): the same
    /// descriptor on both sides, which assumes the object appears about as large in pixels.
    pub metric: bool,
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
    /// What the checks against the scene and the object's size did, one sentence each.
    pub notes: Vec<String>,
    /// The plausible keypoint matches after the one taken, best first: where
    /// [`perceive_at`] segments when the pose stage is to judge between matches.
    pub alternatives: Vec<Match>,
    /// The image's support plane as found for the keypoint's candidates (`None`: none
    /// found), which [`perceive_at`] hands the segmenter again.
    pub support: Option<crate::segment::region::Support>,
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
        metric: depth.is_some() && intrinsics.is_some(),
    })
}

/// One RGB-D image and its camera.
#[derive(Clone, Copy)]
pub struct Observation<'a> {
    pub rgb: &'a image::RgbImage,
    pub depth: &'a DepthImage,
    pub intrinsics: &'a Intrinsics,
}

/// What the front end knows of the object it looks for: its mesh's size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectSize {
    /// The mesh's diameter (metres): no two points of the object are farther apart.
    pub diameter_m: f32,
}

/// A mask smaller than a disc of this fraction of the object's diameter, seen at the
/// keypoint's depth, or than [`MIN_MASK_PX`], is no part of the object: a handful of pixels
/// around a sensor hole or an edge. Rigid parts are 5–20 % of the object across (a plug on a
/// long cable the least), seen partly: the bound sits below them.
const MIN_MASK_DIAMETER_FRACTION: f32 = 0.02;
/// Fewer pixels than a 4×4 patch give neither a position nor an extent.
const MIN_MASK_PX: f32 = 16.0;

/// Runs the front end on one RGB-D image. With the object's size, the keypoint's matches
/// are checked against the scene (a match with no depth, on a depth edge, or higher above the
/// support than the object is large is passed over for the next one), and masks are checked
/// against the object (one reaching farther than the object's diameter from the keypoint is
/// cut back to it; a first mask too small to be a part is replaced by the next). What was
/// done is listed in [`Perception::notes`].
pub fn perceive(
    features: &mut dyn FeatureExtractor,
    segmenter: &mut dyn Segmenter,
    reference: &Reference,
    obs: Observation<'_>,
    cfg: &PerceptionConfig,
    object: Option<ObjectSize>,
) -> Result<Perception, PerceptionError> {
    let Observation {
        rgb,
        depth,
        intrinsics: k,
    } = obs;
    let mut times = StageTimes::default();
    let mut notes = Vec::new();
    let started = Instant::now();
    // The keypoint lies on an object: pixels of the support surface are no candidates, and
    // the built-in descriptor leaves them out. Found once, used by both.
    let support = crate::segment::region::support(depth, k, &cfg.foreground);
    let foreground = support
        .as_ref()
        .map(|s| crate::segment::region::foreground_of(depth, k, &cfg.foreground, s));
    // The test image is described as the reference was: with depth and camera, or at fixed
    // pixel sizes from colour alone.
    // The segmenter's prompt-free work on the depth runs beside the extraction.
    let (test_map, ()) = rayon::join(
        || {
            features.extract(if reference.metric {
                FeatureInput {
                    rgb,
                    depth: Some(depth),
                    intrinsics: Some(k),
                    foreground: foreground.as_deref(),
                }
            } else {
                FeatureInput {
                    rgb,
                    depth: None,
                    intrinsics: None,
                    foreground: None,
                }
            })
        },
        || segmenter.prepare(depth, k),
    );
    let test_map = test_map?;
    times.features_ms = ms(started);
    let started = Instant::now();
    let t = transfer(
        &reference.features,
        reference.keypoint_uv,
        &test_map,
        foreground.as_deref(),
    )?;
    let step = test_map.step.x.max(test_map.step.y);
    let mut plausible = Vec::new();
    // Each match's check fits its own local support: they run at once, their notes in rank
    // order.
    let verdicts: Vec<Option<String>> = t
        .matches
        .par_iter()
        .map(|m| {
            implausible(
                m.uv,
                depth,
                k,
                support.as_ref(),
                object,
                step,
                &cfg.foreground,
            )
        })
        .collect();
    for (rank, (m, verdict)) in t.matches.iter().zip(verdicts).enumerate() {
        match verdict {
            None => plausible.push(*m),
            Some(why) => notes.push(format!(
                "keypoint match {rank} at ({:.0}, {:.0}) passed over: {why}",
                m.uv.x, m.uv.y
            )),
        }
    }
    if plausible.is_empty() {
        notes.push("no keypoint match is plausible: the best one is used".into());
        plausible.push(Match {
            uv: t.uv,
            similarity: t.similarity,
        });
    }
    times.transfer_ms = ms(started);
    let keypoint = plausible.remove(0);
    let mut per = segment_at(segmenter, obs, cfg, object, support, keypoint, notes)?;
    per.times.features_ms = times.features_ms;
    per.times.transfer_ms = times.transfer_ms;
    per.alternatives = plausible;
    Ok(per)
}

/// Segmentation, mask checks and the ROI's position for a keypoint already placed: one of
/// `first`'s [`Perception::alternatives`], which the pose stage may weigh against the first
/// match. The support plane is `first`'s.
pub fn perceive_at(
    segmenter: &mut dyn Segmenter,
    obs: Observation<'_>,
    cfg: &PerceptionConfig,
    object: Option<ObjectSize>,
    first: &Perception,
    keypoint: Match,
) -> Result<Perception, PerceptionError> {
    segment_at(
        segmenter,
        obs,
        cfg,
        object,
        first.support,
        keypoint,
        Vec::new(),
    )
}

fn segment_at(
    segmenter: &mut dyn Segmenter,
    obs: Observation<'_>,
    cfg: &PerceptionConfig,
    object: Option<ObjectSize>,
    support: Option<crate::segment::region::Support>,
    keypoint: Match,
    mut notes: Vec<String>,
) -> Result<Perception, PerceptionError> {
    let Observation {
        rgb,
        depth,
        intrinsics: k,
    } = obs;
    let mut times = StageTimes::default();
    let keypoint_uv = keypoint.uv;
    if !k.contains(keypoint_uv) {
        return Err(PerceptionError::KeypointOutside {
            u: keypoint_uv.x,
            v: keypoint_uv.y,
            width: k.width,
            height: k.height,
        });
    }
    let started = Instant::now();
    let mut masks = segmenter.segment(SegmentInput {
        rgb,
        depth: Some(depth),
        intrinsics: Some(k),
        prompt: keypoint_uv,
        object_diameter_m: object.map(|o| o.diameter_m),
        support: Some((&cfg.foreground, support)),
    })?;
    if let Some(o) = object {
        check_masks(&mut masks, keypoint_uv, depth, k, o, &mut notes);
    }
    times.segment_ms = ms(started);
    let started = Instant::now();
    let chosen = cfg.mask_choice.apply(&masks);
    let position = position(&chosen, depth, k, &cfg.position)?;
    times.position_ms = ms(started);
    Ok(Perception {
        keypoint_uv,
        similarity: keypoint.similarity,
        masks,
        chosen,
        position,
        times,
        notes,
        alternatives: Vec::new(),
        support,
    })
}

/// The median valid depth within `r` pixels of `uv`, and the sorted readings it came from.
fn depth_around(depth: &DepthImage, uv: Vec2, r: i64) -> Option<(f32, Vec<f32>)> {
    let mut z = depth.readings_near((uv.x.round() as i64, uv.y.round() as i64), r);
    Some((median(&mut z)?, z))
}

/// Why a keypoint match cannot be on the object, or `None` when it may be: no depth around
/// it; on a depth edge (the readings within one grid step spread over more than half the
/// object's diameter: the match straddles two surfaces and its depth belongs to neither);
/// below the support, or higher above it than the object's diameter.
fn implausible(
    uv: Vec2,
    depth: &DepthImage,
    k: &Intrinsics,
    support: Option<&crate::segment::region::Support>,
    object: Option<ObjectSize>,
    step: f32,
    region: &crate::segment::RegionConfig,
) -> Option<String> {
    let r = step.ceil().max(1.0) as i64;
    let Some((z, window)) = depth_around(depth, uv, r) else {
        return Some(format!("no depth within {r} px"));
    };
    let d = object?.diameter_m;
    let (lo, hi) = (window[window.len() / 10], window[window.len() * 9 / 10]);
    if hi - lo > 0.5 * d {
        return Some(format!(
            "on a depth edge ({:.0} to {:.0} mm within {r} px)",
            lo * 1000.0,
            hi * 1000.0
        ));
    }
    // The surface around the match, which may not be the image's dominant one (a cushion,
    // a shelf); the image's where the window has too few readings.
    let at = (
        uv.x.round().max(0.0) as usize,
        uv.y.round().max(0.0) as usize,
    );
    // As for segmentation, a window that is all one surface (the point on it) says nothing.
    let p = k.unproject(uv, z);
    let local = crate::segment::region::support_near(depth, k, region, at, z, d)
        .filter(|s| s.height(p) > region.noise_margin_sigmas * s.sigma(z));
    let s = local.as_ref().or(support)?;
    let height = s.height(p);
    let noise = 3.0 * s.sigma(z) + 0.002;
    if height < -noise {
        return Some(format!("{:.0} mm below the support", -height * 1000.0));
    }
    if height > d + noise {
        return Some(format!(
            "{:.0} mm above the support, more than the object's {:.0} mm",
            height * 1000.0,
            d * 1000.0
        ));
    }
    None
}

/// Holds the masks to the object's size (see [`perceive`]).
fn check_masks(
    masks: &mut Masks,
    keypoint_uv: Vec2,
    depth: &DepthImage,
    k: &Intrinsics,
    object: ObjectSize,
    notes: &mut Vec<String>,
) {
    let Some((z, _)) = depth_around(depth, keypoint_uv, 3) else {
        return;
    };
    let centre = k.unproject(keypoint_uv, z);
    let d = object.diameter_m;
    let w = masks.width as usize;
    // Farther than the diameter from the keypoint's point is not the object. Pixels without
    // depth are judged by their distance in the image from the keypoint, at its depth.
    let reach_px = d * 0.5 * (k.fx + k.fy) / z;
    for (index, mask) in masks.masks.iter_mut().enumerate() {
        let mut cut = 0usize;
        for (i, v) in mask.iter_mut().enumerate() {
            if *v <= 0.5 {
                continue;
            }
            let uv = Vec2::new((i % w) as f32, (i / w) as f32);
            let zi = depth.depth_m[i];
            let far = if zi > 0.0 && zi.is_finite() {
                k.unproject(uv, zi).distance(centre) > d
            } else {
                uv.distance(keypoint_uv) > reach_px
            };
            if far {
                *v = 0.0;
                cut += 1;
            }
        }
        if cut > 0 {
            notes.push(format!(
                "mask {index}: {cut} px farther than the object's diameter ({:.0} mm) cut",
                d * 1000.0
            ));
        }
    }
    let area = |m: &[f32]| m.iter().filter(|v| **v > 0.5).count();
    let disc_px = MIN_MASK_DIAMETER_FRACTION * d * 0.5 * (k.fx + k.fy) / z;
    let min_area = (std::f32::consts::FRAC_PI_4 * disc_px * disc_px).max(MIN_MASK_PX) as usize;
    for next in 1..3 {
        let a0 = area(&masks.masks[0]);
        if a0 >= min_area {
            break;
        }
        if area(&masks.masks[next]) >= min_area {
            notes.push(format!(
                "mask 0 has {a0} px, fewer than a part of this object ({min_area} px): mask \
                 {next} taken for it"
            ));
            masks.masks[0] = masks.masks[next].clone();
            masks.scores[0] = masks.scores[next];
        }
    }
}

/// The object's size from the dataset's `models_info.json`, `None` where it has no entry.
pub fn object_size(ds: &crate::dataset::Dataset, obj_id: u32) -> Option<ObjectSize> {
    ds.model(obj_id)
        .ok()
        .filter(|m| m.diameter_m > 0.0)
        .map(|m| ObjectSize {
            diameter_m: m.diameter_m,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A 200×150 view 0.8 m above a table, with a 60 mm tall, 100×100 mm box under the
    /// centre and a hole (no readings) at pixel (30, 30).
    fn table_with_box() -> (DepthImage, Intrinsics) {
        let (w, h) = (200u32, 150u32);
        let k = Intrinsics::new(250.0, 250.0, 100.0, 75.0, w, h);
        let mut depth_m = vec![0.8f32; (w * h) as usize];
        let half_px = (0.05 * 250.0 / 0.74) as i64;
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                if (x - 100).abs() <= half_px && (y - 75).abs() <= half_px {
                    depth_m[(y * w as i64 + x) as usize] = 0.74;
                }
                if (x - 30).abs() <= 6 && (y - 30).abs() <= 6 {
                    depth_m[(y * w as i64 + x) as usize] = 0.0;
                }
            }
        }
        (
            DepthImage {
                width: w,
                height: h,
                depth_m,
            },
            k,
        )
    }

    #[test]
    fn implausible_matches_say_why() {
        let (depth, k) = table_with_box();
        let region = crate::segment::RegionConfig::default();
        let support = crate::segment::region::support(&depth, &k, &region);
        let object = Some(ObjectSize { diameter_m: 0.15 });
        let check = |uv: Vec2, object: Option<ObjectSize>| {
            implausible(uv, &depth, &k, support.as_ref(), object, 4.0, &region)
        };
        assert_eq!(check(Vec2::new(100.0, 75.0), object), None, "on the box");
        let hole = check(Vec2::new(30.0, 30.0), object).unwrap();
        assert!(hole.contains("no depth"), "{hole}");
        // The box's rim: half its window on the box, half on the table 60 mm below, which is
        // more than half of a 100 mm object.
        let edge = check(
            Vec2::new(100.0 + 16.9, 75.0),
            Some(ObjectSize { diameter_m: 0.1 }),
        );
        assert!(
            edge.as_ref().is_some_and(|e| e.contains("depth edge")),
            "{edge:?}"
        );
        // A 40 mm object cannot have a point 60 mm above the table.
        let high = check(
            Vec2::new(100.0, 75.0),
            Some(ObjectSize { diameter_m: 0.04 }),
        )
        .unwrap();
        assert!(high.contains("above the support"), "{high}");
    }

    #[test]
    fn masks_are_held_to_the_object_size() {
        let (depth, k) = table_with_box();
        let n = (depth.width * depth.height) as usize;
        let box_mask: Vec<f32> = depth
            .depth_m
            .iter()
            .map(|z| if (*z - 0.74).abs() < 1e-4 { 1.0 } else { 0.0 })
            .collect();
        let mut tiny = vec![0.0; n];
        tiny[75 * 200 + 100] = 1.0;
        let mut masks = Masks {
            width: 200,
            height: 150,
            // A one-pixel part, the box, and everything (the table included).
            masks: [tiny, box_mask.clone(), vec![1.0; n]],
            scores: [1.0; 3],
        };
        let mut notes = Vec::new();
        let object = ObjectSize { diameter_m: 0.15 };
        check_masks(
            &mut masks,
            Vec2::new(100.0, 75.0),
            &depth,
            &k,
            object,
            &mut notes,
        );
        let area = |m: &[f32]| m.iter().filter(|v| **v > 0.5).count();
        assert_eq!(
            masks.masks[0], box_mask,
            "mask 0 was a pixel: mask 1 replaces it"
        );
        // What is left of "everything" lies within the diameter of the keypoint's point.
        let centre = k.unproject(Vec2::new(100.0, 75.0), 0.74);
        for (i, v) in masks.masks[2].iter().enumerate() {
            let z = depth.depth_m[i];
            if *v > 0.5 && z > 0.0 {
                let p = k.unproject(Vec2::new((i % 200) as f32, (i / 200) as f32), z);
                assert!(p.distance(centre) <= 0.15 + 1e-4);
            }
        }
        assert!(area(&masks.masks[2]) < n / 2, "{}", area(&masks.masks[2]));
        assert!(
            notes.iter().any(|s| s.contains("mask 1 taken")),
            "{notes:?}"
        );
        assert!(notes.iter().any(|s| s.starts_with("mask 2:")), "{notes:?}");
    }
}
