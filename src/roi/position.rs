//! The ROI's 3D position seen in an image (PartPose III-C): a chosen mask plus depth into the
//! point `p = Z · K⁻¹ [u, v, 1]`.

use super::RoiError;
use crate::dataset::DepthImage;
use crate::geometry::Intrinsics;
use crate::stats;
use glam::{Vec2, Vec3};
use image::{GrayImage, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};
use serde::{Deserialize, Serialize};

/// Settings for the position estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PositionConfig {
    /// Depth readings farther than this many robust standard deviations (1.4826·MAD) from
    /// the median are outliers (flying pixels at edges, the table seen through a hole).
    pub outlier_sigmas: f32,
    /// The outlier band is never narrower than this (metres), so sensor noise is kept.
    pub min_band_m: f32,
}

impl Default for PositionConfig {
    fn default() -> Self {
        Self {
            outlier_sigmas: 3.0,
            min_band_m: 0.004,
        }
    }
}

/// The ROI's observed position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoiPosition {
    /// Centroid of the largest connected region (pixels).
    pub centroid_uv: Vec2,
    /// Mean of the valid, non-outlier depth inside it (metres).
    pub depth_m: f32,
    /// `depth_m · K⁻¹ [u, v, 1]` in the camera frame (metres).
    pub p_camera: Vec3,
    /// Pixels of the largest region, valid depth readings used, readings rejected.
    pub region_px: usize,
    pub depth_used: usize,
    pub depth_rejected: usize,
}

/// The largest 4-connected region of a mask (pixel indices, ascending); of equal ones, the
/// first in raster order.
pub fn largest_component(mask: &[bool], width: u32, height: u32) -> Vec<usize> {
    if width * height == 1 {
        // imageproc's labelling panics on a one-pixel image.
        return if mask[0] { vec![0] } else { Vec::new() };
    }
    // Labelled inside the mask's bounding box only: no region reaches beyond it, and the box
    // keeps raster order (and so the tie rule and the ascending indices).
    let (w, h) = (width as usize, height as usize);
    let (mut x0, mut x1, mut y0, mut y1) = (w, 0, h, 0);
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        let (x, y) = (i % w, i / w);
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x + 1), y0.min(y), y1.max(y + 1));
    }
    if x0 >= x1 {
        return Vec::new();
    }
    let (bw, bh) = (x1 - x0, y1 - y0);
    if bw * bh == 1 {
        return vec![y0 * w + x0];
    }
    let image = GrayImage::from_fn(bw as u32, bh as u32, |x, y| {
        Luma([mask[(y0 + y as usize) * w + x0 + x as usize] as u8])
    });
    let labels = connected_components(&image, Connectivity::Four, Luma([0u8]));
    let mut size = vec![0usize; labels.iter().copied().max().unwrap_or(0) as usize + 1];
    for &l in labels.iter() {
        size[l as usize] += 1;
    }
    size[0] = 0;
    // imageproc numbers the regions by their first pixel in raster order: the first wins a tie.
    let best = (1..size.len()).fold(0, |b, l| if size[l] > size[b] { l } else { b });
    if best == 0 {
        return Vec::new();
    }
    (labels.iter().enumerate())
        .filter(|(_, &l)| l as usize == best)
        .map(|(i, _)| (y0 + i / bw) * w + x0 + i % bw)
        .collect()
}

/// The mask without the pixels farther than `radius_m` from the keypoint's 3D point (its
/// depth: the median valid reading of the mask within 2 px of it). Pixels without depth are
/// judged by their image distance at the keypoint's depth. A segmenter's mask can run from a
/// cap onto the pouch it sits on; a part of known size cannot reach beyond its own diameter,
/// so a centroid taken over the whole run would be off the part. Returns the mask unchanged
/// when the keypoint has no depth or is outside the image.
pub fn within_reach(
    mask: &[bool],
    depth: &DepthImage,
    k: &Intrinsics,
    keypoint_uv: Vec2,
    radius_m: f32,
) -> Vec<bool> {
    let (w, h) = (depth.width as i64, depth.height as i64);
    if mask.len() != depth.depth_m.len() || radius_m.is_nan() || radius_m <= 0.0 {
        return mask.to_vec();
    }
    let (ku, kv) = (keypoint_uv.x.round() as i64, keypoint_uv.y.round() as i64);
    let mut near: Vec<f32> = Vec::new();
    for y in (kv - 2).max(0)..=(kv + 2).min(h - 1) {
        for x in (ku - 2).max(0)..=(ku + 2).min(w - 1) {
            let i = (y * w + x) as usize;
            let z = depth.depth_m[i];
            if mask[i] && z > 0.0 {
                near.push(z);
            }
        }
    }
    let Some(zk) = stats::median(&mut near) else {
        return mask.to_vec();
    };
    let centre = k.unproject(keypoint_uv, zk);
    let r_px = radius_m * k.fx / zk;
    mask.iter()
        .enumerate()
        .map(|(i, &m)| {
            if !m {
                return false;
            }
            let uv = Vec2::new((i as i64 % w) as f32, (i as i64 / w) as f32);
            let z = depth.depth_m[i];
            if z > 0.0 {
                k.unproject(uv, z).distance(centre) <= radius_m
            } else {
                uv.distance(keypoint_uv) <= r_px
            }
        })
        .collect()
}

/// PartPose III-C: the largest region's centroid, its robust mean depth, and `p`.
pub fn position(
    mask: &[bool],
    depth: &DepthImage,
    k: &Intrinsics,
    cfg: &PositionConfig,
) -> Result<RoiPosition, RoiError> {
    if mask.len() != (depth.width * depth.height) as usize {
        return Err(RoiError::SizeMismatch {
            mask_pixels: mask.len(),
            width: depth.width,
            height: depth.height,
        });
    }
    let region = largest_component(mask, depth.width, depth.height);
    if region.is_empty() {
        return Err(RoiError::EmptyMask);
    }
    let w = depth.width as usize;
    let mut sum = Vec2::ZERO;
    for &i in &region {
        sum += Vec2::new((i % w) as f32, (i / w) as f32);
    }
    let centroid_uv = sum / region.len() as f32;
    let mut values: Vec<f32> = region
        .iter()
        .map(|&i| depth.depth_m[i])
        .filter(|z| *z > 0.0 && z.is_finite())
        .collect();
    let Some(median) = stats::median(&mut values) else {
        return Err(RoiError::NoDepth {
            pixels: region.len(),
        });
    };
    let mut deviations: Vec<f32> = values.iter().map(|z| (z - median).abs()).collect();
    let mad = stats::median(&mut deviations).unwrap_or(0.0);
    let band = (cfg.outlier_sigmas * 1.4826 * mad).max(cfg.min_band_m);
    let kept: Vec<f32> = values
        .iter()
        .copied()
        .filter(|z| (z - median).abs() <= band)
        .collect();
    let depth_m = kept.iter().sum::<f32>() / kept.len() as f32;
    Ok(RoiPosition {
        centroid_uv,
        depth_m,
        p_camera: k.unproject(centroid_uv, depth_m),
        region_px: region.len(),
        depth_used: kept.len(),
        depth_rejected: values.len() - kept.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn within_reach_cuts_a_mask_that_runs_past_the_part() {
        // A strip 40 px long at 0.5 m (f = 100 px: 5 mm per px); keypoint at its left end.
        let (w, h) = (60u32, 10u32);
        let k = Intrinsics::new(100.0, 100.0, 30.0, 5.0, w, h);
        let mut mask = vec![false; (w * h) as usize];
        let mut depth = vec![0.0f32; (w * h) as usize];
        for x in 10..50 {
            mask[5 * 60 + x] = true;
            depth[5 * 60 + x] = 0.5;
        }
        // One reading missing inside the strip, 4 px from the keypoint.
        depth[5 * 60 + 14] = 0.0;
        let d = DepthImage {
            width: w,
            height: h,
            depth_m: depth,
        };
        let near = within_reach(&mask, &d, &k, Vec2::new(10.0, 5.0), 0.05);
        // 50 mm at 5 mm per px: x 10..=20 stay, the rest is cut.
        let kept: Vec<usize> = (0..60).filter(|&x| near[5 * 60 + x]).collect();
        assert_eq!(kept, (10..=20).collect::<Vec<_>>());
        // No depth at the keypoint: unchanged.
        let far = within_reach(&mask, &d, &k, Vec2::new(55.0, 5.0), 0.05);
        assert_eq!(far, mask);
    }

    fn setup() -> (Vec<bool>, DepthImage, Intrinsics) {
        let (w, h) = (40u32, 30u32);
        let k = Intrinsics::new(100.0, 100.0, 20.0, 15.0, w, h);
        let mut mask = vec![false; (w * h) as usize];
        let mut depth = vec![0.0f32; (w * h) as usize];
        // A 10×10 region at x 5..15, y 5..15 at 0.3 m, and a 2×2 fragment elsewhere.
        for y in 5..15 {
            for x in 5..15 {
                mask[y * 40 + x] = true;
                depth[y * 40 + x] = 0.3;
            }
        }
        for y in 25..27 {
            for x in 30..32 {
                mask[y * 40 + x] = true;
                depth[y * 40 + x] = 0.1;
            }
        }
        (
            mask,
            DepthImage {
                width: w,
                height: h,
                depth_m: depth,
            },
            k,
        )
    }

    #[test]
    fn centroid_of_largest_region_and_its_depth() {
        let (mask, depth, k) = setup();
        let p = position(&mask, &depth, &k, &PositionConfig::default()).unwrap();
        assert_eq!(p.region_px, 100);
        assert!((p.centroid_uv - Vec2::new(9.5, 9.5)).length() < 1e-5);
        assert!((p.depth_m - 0.3).abs() < 1e-6);
        // p = 0.3 · ((9.5 − 20)/100, (9.5 − 15)/100, 1) = (−31.5 mm, −16.5 mm, 300 mm).
        assert!((p.p_camera - Vec3::new(-0.0315, -0.0165, 0.3)).length() < 1e-6);
    }

    #[test]
    fn holes_are_skipped_and_outliers_rejected() {
        let (mask, mut depth, k) = setup();
        depth.depth_m[6 * 40 + 6] = 0.0; // a hole
        depth.depth_m[7 * 40 + 7] = 0.9; // the table seen through a gap
        depth.depth_m[8 * 40 + 8] = 0.302; // noise within the band stays
        let p = position(&mask, &depth, &k, &PositionConfig::default()).unwrap();
        assert_eq!((p.depth_used, p.depth_rejected), (98, 1));
        assert!((p.depth_m - (0.3 * 97.0 + 0.302) / 98.0).abs() < 1e-6);
    }

    #[test]
    fn empty_mask_and_missing_depth_are_failures() {
        let (mask, mut depth, k) = setup();
        let none = vec![false; mask.len()];
        assert!(matches!(
            position(&none, &depth, &k, &PositionConfig::default()),
            Err(RoiError::EmptyMask)
        ));
        depth.depth_m.iter_mut().for_each(|z| *z = 0.0);
        let err = position(&mask, &depth, &k, &PositionConfig::default()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "no valid depth inside the mask's largest region (100 px)"
        );
    }

    /// The hand-written labelling that imageproc replaced (breadth-first, raster-order starts).
    fn largest_component_reference(mask: &[bool], width: u32, height: u32) -> Vec<usize> {
        let (w, h) = (width as usize, height as usize);
        let mut label = vec![0u32; w * h];
        let mut best: Vec<usize> = Vec::new();
        let mut next = 0u32;
        for start in 0..w * h {
            if !mask[start] || label[start] != 0 {
                continue;
            }
            next += 1;
            let mut region = vec![start];
            label[start] = next;
            let mut k = 0;
            while k < region.len() {
                let i = region[k];
                k += 1;
                let (x, y) = (i % w, i / w);
                let mut visit = |j: usize| {
                    if mask[j] && label[j] == 0 {
                        label[j] = next;
                        region.push(j);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < w {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - w);
                }
                if y + 1 < h {
                    visit(i + w);
                }
            }
            if region.len() > best.len() {
                best = region;
            }
        }
        best
    }

    #[test]
    fn largest_component_equals_the_hand_written_labelling() {
        use rand::{Rng, SeedableRng};
        for (w, h) in [(1, 1), (1, 2), (2, 1), (2, 2), (3, 3)] {
            for bits in 0..1u32 << (w * h) {
                let mask: Vec<bool> = (0..w * h).map(|i| bits >> i & 1 == 1).collect();
                let mut want = largest_component_reference(&mask, w, h);
                want.sort_unstable();
                assert_eq!(largest_component(&mask, w, h), want, "{w}×{h} {mask:?}");
            }
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..500 {
            let (w, h) = (rng.random_range(1..40u32), rng.random_range(1..40u32));
            // Sparse masks have many regions of one pixel: ties.
            let density = rng.random_range(0.0..0.8f32);
            let mask: Vec<bool> = (0..w * h).map(|_| rng.random::<f32>() < density).collect();
            let mut want = largest_component_reference(&mask, w, h);
            want.sort_unstable();
            assert_eq!(largest_component(&mask, w, h), want, "{w}×{h}");
        }
    }
}
