//! Built-in segmentation: RGB-D region growing from the prompt, at three tolerances.
//!
//! A pixel joins the region when it touches it, its depth continues the neighbour's (a jump
//! bounded by a metric tolerance that grows with z², like the sensor's noise), its surface
//! normal turns by less than an angle, its colour stays near the region's seed colour, and it
//! stands above the dominant support plane (the table). The strictest level stops at colour
//! changes and creases — the rigid part; the loosest keeps only depth continuity and height
//! above the table — the whole object.

use super::{Masks, SegmentError, SegmentInput, Segmenter};
use crate::dataset::DepthImage;
use crate::geometry::Intrinsics;
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The tolerances of one growing level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GrowLevel {
    /// Largest depth step between neighbours at 0.3 m (metres); scaled by (z/0.3)².
    pub depth_step_m: f32,
    /// Largest angle between neighbouring normals (radians); `None` turns the test off.
    pub normal_angle_rad: Option<f32>,
    /// Largest chromaticity + intensity step between neighbours; `None` turns it off.
    pub color_step: Option<f32>,
    /// Largest chromaticity + intensity distance to the seed colour; `None` turns it off.
    pub color_distance: Option<f32>,
    /// Points closer than this to the support plane are background (metres).
    pub plane_margin_m: f32,
    /// Largest extent from the seed point (metres), a guard against leaking.
    pub max_extent_m: f32,
}

/// Settings of the built-in segmenter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RegionConfig {
    /// Part, larger part, whole object.
    pub levels: [GrowLevel; 3],
    /// RANSAC iterations and inlier distance for the support plane.
    pub plane_iterations: u32,
    pub plane_inlier_m: f32,
    /// Seed for RANSAC (deterministic output).
    pub seed: u64,
    /// How far to look for a valid seed pixel around the prompt (pixels).
    pub seed_search_px: u32,
    /// Morphological closing radius applied to each grown region (pixels): sensor holes and
    /// printed details inside the part do not make holes in its mask.
    pub close_radius_px: u32,
}

impl Default for RegionConfig {
    fn default() -> Self {
        Self {
            levels: [
                GrowLevel {
                    depth_step_m: 0.004,
                    normal_angle_rad: Some(0.5),
                    color_step: Some(0.05),
                    color_distance: Some(0.25),
                    plane_margin_m: 0.004,
                    max_extent_m: 0.07,
                },
                GrowLevel {
                    depth_step_m: 0.005,
                    normal_angle_rad: Some(0.8),
                    color_step: Some(0.10),
                    color_distance: None,
                    plane_margin_m: 0.003,
                    max_extent_m: 0.15,
                },
                GrowLevel {
                    depth_step_m: 0.006,
                    normal_angle_rad: None,
                    color_step: None,
                    color_distance: None,
                    plane_margin_m: 0.002,
                    max_extent_m: 0.5,
                },
            ],
            plane_iterations: 200,
            plane_inlier_m: 0.002,
            seed: 7,
            seed_search_px: 10,
            close_radius_px: 3,
        }
    }
}

/// RGB-D region growing.
#[derive(Debug, Clone, Default)]
pub struct RegionGrowing {
    pub config: RegionConfig,
}

/// A plane `n · x = d` with unit normal.
#[derive(Debug, Clone, Copy)]
struct Plane {
    normal: Vec3,
    offset: f32,
}

/// Every n-th valid pixel takes part in the plane fit (a prime, so rows do not alias).
const PLANE_SAMPLE_STRIDE: usize = 37;

/// The dominant plane of the point cloud by RANSAC on a subsample (deterministic).
fn support_plane(points: &[Vec3], valid: &[bool], cfg: &RegionConfig) -> Option<Plane> {
    let sample: Vec<Vec3> = points
        .iter()
        .zip(valid)
        .enumerate()
        .filter(|(i, (_, &ok))| ok && i % PLANE_SAMPLE_STRIDE == 0)
        .map(|(_, (p, _))| *p)
        .collect();
    if sample.len() < 50 {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..cfg.plane_iterations {
        let a = sample[rng.random_range(0..sample.len())];
        let b = sample[rng.random_range(0..sample.len())];
        let c = sample[rng.random_range(0..sample.len())];
        let n = (b - a).cross(c - a);
        if n.length_squared() < 1e-12 {
            continue;
        }
        let n = n.normalize();
        let plane = Plane {
            normal: n,
            offset: n.dot(a),
        };
        let inliers = sample
            .iter()
            .filter(|p| (plane.normal.dot(**p) - plane.offset).abs() < cfg.plane_inlier_m)
            .count();
        if best.map(|(k, _)| inliers > k).unwrap_or(true) {
            best = Some((inliers, plane));
        }
    }
    // Orient the normal towards the camera so that "above the table" is positive.
    best.map(|(_, mut p)| {
        if p.offset > 0.0 {
            p.normal = -p.normal;
            p.offset = -p.offset;
        }
        p
    })
}

/// Half-size of the window that smooths depth before normals are taken (pixels).
const SMOOTH_RADIUS: usize = 3;

/// The mean of the valid depth readings in a square window around each valid pixel (0 where
/// the pixel has no reading), by summed-area tables.
fn smoothed_depth(depth: &DepthImage, r: usize) -> Vec<f32> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let mut sum = vec![0.0f64; (w + 1) * (h + 1)];
    let mut count = vec![0u32; (w + 1) * (h + 1)];
    for y in 0..h {
        let (mut row_sum, mut row_count) = (0.0f64, 0u32);
        for x in 0..w {
            let z = depth.depth_m[y * w + x];
            if z > 0.0 && z.is_finite() {
                row_sum += z as f64;
                row_count += 1;
            }
            let at = (y + 1) * (w + 1) + x + 1;
            sum[at] = sum[at - (w + 1)] + row_sum;
            count[at] = count[at - (w + 1)] + row_count;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            if depth.depth_m[y * w + x] <= 0.0 {
                continue;
            }
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let s = |xx: usize, yy: usize| (sum[yy * (w + 1) + xx], count[yy * (w + 1) + xx]);
            let (a, b, c, d) = (s(x1, y1), s(x0, y1), s(x1, y0), s(x0, y0));
            let n = a.1 + d.1 - b.1 - c.1;
            if n > 0 {
                out[y * w + x] = ((a.0 + d.0 - b.0 - c.0) / n as f64) as f32;
            }
        }
    }
    out
}

/// Per-pixel camera-frame points and validity from depth.
fn points_of(depth: &DepthImage, k: &Intrinsics) -> (Vec<Vec3>, Vec<bool>) {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let mut points = vec![Vec3::ZERO; w * h];
    let mut valid = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let z = depth.depth_m[y * w + x];
            if z > 0.0 && z.is_finite() {
                points[y * w + x] = k.unproject(Vec2::new(x as f32, y as f32), z);
                valid[y * w + x] = true;
            }
        }
    }
    (points, valid)
}

/// Per-pixel camera-frame points, validity and normals from depth.
fn cloud(depth: &DepthImage, k: &Intrinsics) -> (Vec<Vec3>, Vec<bool>, Vec<Vec3>) {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let (points, valid) = points_of(depth, k);
    // Normals from depth smoothed over a small window and differences a few pixels apart:
    // per-pixel differences of raw depth are dominated by sensor noise.
    let smooth = smoothed_depth(depth, SMOOTH_RADIUS);
    let smooth_point = |i: usize| k.unproject(Vec2::new((i % w) as f32, (i / w) as f32), smooth[i]);
    const SPAN: usize = 4;
    let mut normals = vec![Vec3::ZERO; w * h];
    for y in SPAN..h.saturating_sub(SPAN) {
        for x in SPAN..w.saturating_sub(SPAN) {
            let i = y * w + x;
            let (l, r, u, d) = (i - SPAN, i + SPAN, i - SPAN * w, i + SPAN * w);
            if valid[i] && [l, r, u, d].iter().all(|&j| smooth[j] > 0.0) {
                let n =
                    (smooth_point(r) - smooth_point(l)).cross(smooth_point(d) - smooth_point(u));
                if n.length_squared() > 0.0 {
                    normals[i] = -n.normalize();
                }
            }
        }
    }
    (points, valid, normals)
}

/// Pixels standing above the dominant support plane by the loosest level's margin; `None` when
/// no plane is found (then nothing is excluded).
pub fn foreground(depth: &DepthImage, k: &Intrinsics, cfg: &RegionConfig) -> Option<Vec<bool>> {
    let (points, valid) = points_of(depth, k);
    let plane = support_plane(&points, &valid, cfg)?;
    let margin = cfg
        .levels
        .iter()
        .map(|l| l.plane_margin_m)
        .fold(f32::INFINITY, f32::min);
    Some(
        points
            .iter()
            .zip(&valid)
            .map(|(p, &ok)| ok && plane.normal.dot(*p) - plane.offset > margin)
            .collect(),
    )
}

fn color_of(rgb: &image::RgbImage, x: u32, y: u32) -> Vec3 {
    let p = rgb.get_pixel(x, y);
    let (r, g, b) = (p[0] as f32, p[1] as f32, p[2] as f32);
    let sum = r + g + b + 3.0;
    // Chromaticity (lighting-tolerant) and a down-weighted intensity.
    Vec3::new((r + 1.0) / sum, (g + 1.0) / sum, 0.35 * sum / (3.0 * 255.0))
}

impl Segmenter for RegionGrowing {
    fn name(&self) -> String {
        "builtin-region".into()
    }

    fn segment(&mut self, input: SegmentInput<'_>) -> Result<Masks, SegmentError> {
        let cfg = &self.config;
        let depth = input.depth.ok_or_else(|| SegmentError::Input {
            reason: "the built-in segmenter needs a depth image".into(),
        })?;
        let k = input.intrinsics.ok_or_else(|| SegmentError::Input {
            reason: "the built-in segmenter needs the camera intrinsics".into(),
        })?;
        let (w, h) = (input.rgb.width(), input.rgb.height());
        if depth.width != w || depth.height != h {
            return Err(SegmentError::Input {
                reason: format!(
                    "depth is {}×{} but rgb is {w}×{h}",
                    depth.width, depth.height
                ),
            });
        }
        let px = input.prompt.x.round();
        let py = input.prompt.y.round();
        if !(px >= 0.0 && py >= 0.0 && px < w as f32 && py < h as f32) {
            return Err(SegmentError::Input {
                reason: format!(
                    "prompt ({:.1}, {:.1}) is outside the {w}×{h} image",
                    input.prompt.x, input.prompt.y
                ),
            });
        }
        let (points, valid, normals) = cloud(depth, k);
        let plane = support_plane(&points, &valid, cfg);
        let height = |i: usize| match plane {
            Some(p) => p.normal.dot(points[i]) - p.offset,
            None => f32::INFINITY,
        };
        // Seed: the pixel nearest the prompt that stands clearly above the support plane (by
        // the strictest level's margin, so that a noisy table reading is never the seed).
        let seed_margin = cfg
            .levels
            .iter()
            .map(|l| l.plane_margin_m)
            .fold(0.0f32, f32::max);
        let (wi, hi) = (w as i64, h as i64);
        let mut seed = None;
        let r = cfg.seed_search_px as i64;
        let mut best_d = i64::MAX;
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (px as i64 + dx, py as i64 + dy);
                if x < 0 || y < 0 || x >= wi || y >= hi {
                    continue;
                }
                let i = (y * wi + x) as usize;
                let d = dx * dx + dy * dy;
                if valid[i] && height(i) > seed_margin && d < best_d {
                    best_d = d;
                    seed = Some(i);
                }
            }
        }
        let seed = seed.ok_or_else(|| SegmentError::Input {
            reason: format!(
                "no valid depth above the support plane within {} px of the prompt ({px}, {py})",
                cfg.seed_search_px
            ),
        })?;
        let seed_color = color_of(
            input.rgb,
            (seed % w as usize) as u32,
            (seed / w as usize) as u32,
        );
        let seed_point = points[seed];
        let mut masks: [Vec<f32>; 3] = Default::default();
        let mut scores = [0.0f32; 3];
        for (level_index, level) in cfg.levels.iter().enumerate() {
            let mut inside = vec![false; (w * h) as usize];
            let mut queue = VecDeque::from([seed]);
            inside[seed] = true;
            let mut count = 0usize;
            let (mut x_min, mut x_max, mut y_min, mut y_max) =
                (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
            while let Some(i) = queue.pop_front() {
                count += 1;
                let (x, y) = ((i % w as usize) as i64, (i / w as usize) as i64);
                (x_min, x_max, y_min, y_max) =
                    (x_min.min(x), x_max.max(x), y_min.min(y), y_max.max(y));
                for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= wi || ny >= hi {
                        continue;
                    }
                    let j = (ny * wi + nx) as usize;
                    if inside[j] || !valid[j] || height(j) <= level.plane_margin_m {
                        continue;
                    }
                    let z = points[i].z;
                    let step = level.depth_step_m * (z / 0.3).powi(2).max(1.0);
                    if (points[j].z - z).abs() > step {
                        continue;
                    }
                    if points[j].distance(seed_point) > level.max_extent_m {
                        continue;
                    }
                    if let Some(max_angle) = level.normal_angle_rad {
                        let (a, b) = (normals[i], normals[j]);
                        if a != Vec3::ZERO && b != Vec3::ZERO && a.dot(b) < max_angle.cos() {
                            continue;
                        }
                    }
                    let c = color_of(input.rgb, nx as u32, ny as u32);
                    if let Some(max_step) = level.color_step {
                        let here = color_of(input.rgb, x as u32, y as u32);
                        if c.distance(here) > max_step {
                            continue;
                        }
                    }
                    if let Some(max_dist) = level.color_distance {
                        if c.distance(seed_color) > max_dist {
                            continue;
                        }
                    }
                    inside[j] = true;
                    queue.push_back(j);
                }
            }
            close_and_fill(
                &mut inside,
                w as usize,
                h as usize,
                cfg.close_radius_px as usize,
            );
            masks[level_index] = inside.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
            // A compact region scores higher: the share of its bounding box it fills.
            let box_area = ((x_max - x_min + 1) * (y_max - y_min + 1)).max(1) as f32;
            scores[level_index] = count as f32 / box_area;
        }
        Ok(Masks {
            width: w,
            height: h,
            masks,
            scores,
        })
    }
}

/// Morphological closing with a square of radius `r`, then filling of enclosed holes.
fn close_and_fill(mask: &mut [bool], w: usize, h: usize, r: usize) {
    if r > 0 {
        let dilated = box_filter(mask, w, h, r, true);
        let closed = box_filter(&dilated, w, h, r, false);
        mask.copy_from_slice(&closed);
    }
    // Background reachable from the border stays background; the rest is a hole.
    let mut outside = vec![false; w * h];
    let mut stack: Vec<usize> = Vec::new();
    for x in 0..w {
        stack.push(x);
        stack.push((h - 1) * w + x);
    }
    for y in 0..h {
        stack.push(y * w);
        stack.push(y * w + w - 1);
    }
    while let Some(i) = stack.pop() {
        if mask[i] || outside[i] {
            continue;
        }
        outside[i] = true;
        let (x, y) = (i % w, i / w);
        if x > 0 {
            stack.push(i - 1);
        }
        if x + 1 < w {
            stack.push(i + 1);
        }
        if y > 0 {
            stack.push(i - w);
        }
        if y + 1 < h {
            stack.push(i + w);
        }
    }
    for (m, o) in mask.iter_mut().zip(&outside) {
        *m = !o;
    }
}

/// Separable square dilation (`grow`) or erosion of radius `r`.
fn box_filter(mask: &[bool], w: usize, h: usize, r: usize, grow: bool) -> Vec<bool> {
    let pass = |src: &[bool], horizontal: bool| -> Vec<bool> {
        let mut out = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let (lo, hi, pos) = if horizontal { (0, w, x) } else { (0, h, y) };
                let a = pos.saturating_sub(r).max(lo);
                let b = (pos + r + 1).min(hi);
                let mut any = !grow;
                for q in a..b {
                    let v = if horizontal {
                        src[y * w + q]
                    } else {
                        src[q * w + x]
                    };
                    if grow && v {
                        any = true;
                        break;
                    }
                    if !grow && !v {
                        any = false;
                        break;
                    }
                }
                out[y * w + x] = any;
            }
        }
        out
    };
    let first = pass(mask, true);
    pass(&first, false)
}
