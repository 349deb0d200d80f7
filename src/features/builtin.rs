//! The built-in dense descriptor: works with no weights.
//!
//! Each grid cell describes the image around it at several metric scales, in a square and in
//! the ring around it: mean chromaticity, intensity and gradient energy (appearance), and,
//! from depth, the mean height above the support plane and the share of the box the object
//! occupies (shape). Squares and rings change little under in-plane rotation, and their size
//! in pixels comes from the depth at the cell (`radius_px = f · radius_m / z`), so the same
//! physical patch is described at any distance. The shape channels do not change with
//! lighting, the table or the object's print, which is what tells a raised rigid part (a cap,
//! a housing, a buckle) from a flat printed or dark flexible part of the same colour. Box sums
//! come from integral images of the binned image, so the cost per cell is constant.

use super::{FeatureExtractor, FeatureInput, FeatureMap, FeaturesError};
use glam::Vec2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Settings of the built-in descriptor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BuiltinConfig {
    /// Grid stride in pixels.
    pub step_px: u32,
    /// The channels are averaged over bins of this many pixels per side before boxes are
    /// summed (speed; keep it below the smallest box's half-size in pixels).
    pub bin_px: u32,
    /// Half-sizes of the described squares, metres on the object.
    pub radii_m: Vec<f32>,
    /// Depth assumed where the image has none (metres).
    pub fallback_depth_m: f32,
    /// Focal length assumed where the camera is unknown (pixels).
    pub fallback_focal_px: f32,
    /// Smallest and largest half-size in pixels.
    pub min_radius_px: f32,
    pub max_radius_px: f32,
    /// Relative weights of the channel groups: chromaticity, intensity, gradient energy.
    pub chroma_weight: f32,
    pub intensity_weight: f32,
    pub gradient_weight: f32,
    /// Weight of the shape channels: mean height above the support plane and the share of
    /// the box the object occupies. Both come from depth, so they do not change with
    /// lighting, the object's colours or the table's texture.
    pub height_weight: f32,
    pub occupancy_weight: f32,
    /// Heights are clamped to this (metres): above it the box is simply "tall".
    pub max_height_m: f32,
    /// Leave pixels of the support plane (found in depth) out of the described boxes.
    pub ignore_support: bool,
}

impl Default for BuiltinConfig {
    fn default() -> Self {
        Self {
            step_px: 4,
            bin_px: 2,
            radii_m: vec![0.004, 0.009, 0.018],
            fallback_depth_m: 0.3,
            fallback_focal_px: 600.0,
            min_radius_px: 1.5,
            max_radius_px: 80.0,
            chroma_weight: 3.0,
            intensity_weight: 1.0,
            gradient_weight: 1.0,
            height_weight: 3.0,
            occupancy_weight: 3.0,
            max_height_m: 0.05,
            ignore_support: true,
        }
    }
}

/// The built-in extractor.
#[derive(Debug, Clone, Default)]
pub struct BuiltinFeatures {
    pub config: BuiltinConfig,
}

/// Channels described: r and g chromaticity, intensity, gradient magnitude.
const CHANNELS: usize = 4;
/// Grey counts added to every channel before chromaticity is taken, so that the hue of dark,
/// noisy pixels counts for little.
const CHROMA_PRIOR: f32 = 12.0;

/// Summed channels: the described colour channels over all pixels, then over foreground
/// pixels, then the foreground count, the height above the support plane over pixels with
/// depth, and the count of pixels with depth.
const SUMS: usize = 2 * CHANNELS + 3;
const FG_COUNT: usize = 2 * CHANNELS;
const HEIGHT_SUM: usize = 2 * CHANNELS + 1;
const DEPTH_COUNT: usize = 2 * CHANNELS + 2;

/// Summed-area tables of the channels, `(w+1)·(h+1)` entries each.
struct Integrals {
    /// Size of the binned image.
    width: usize,
    height: usize,
    bin: usize,
    sums: Vec<[f64; SUMS]>,
}

/// What one box holds: colour-channel means (over its foreground pixels where it has any),
/// the share of its pixels that are foreground, and the mean height of its pixels with depth.
struct BoxStats {
    colour: [f64; CHANNELS],
    occupancy: f64,
    height_m: Option<f64>,
    /// The sums behind the means, so that a ring is a difference of two boxes.
    colour_sum: [f64; CHANNELS],
    colour_count: f64,
    fg_count: f64,
    area: f64,
    height_sum: f64,
    depth_count: f64,
}

impl Integrals {
    /// Tables over the image binned by `bin`×`bin` pixels (mean colour, majority foreground,
    /// mean height of the pixels with depth): the smallest described box spans several
    /// pixels, so binning loses nothing the descriptor sees and cuts the cost by `bin²`.
    fn new(
        rgb: &image::RgbImage,
        foreground: Option<&[bool]>,
        heights: Option<&[f32]>,
        bin: usize,
    ) -> Self {
        let (fw, fh) = (rgb.width() as usize, rgb.height() as usize);
        let (w, h) = (fw.div_ceil(bin), fh.div_ceil(bin));
        let raw = rgb.as_raw();
        // Binned channels: r, g, b, foreground share, height sum, depth count.
        let mut binned = vec![[0.0f32; 6]; w * h];
        for y in 0..fh {
            let row = &mut binned[(y / bin) * w..][..w];
            for x in 0..fw {
                let i = y * fw + x;
                let b = &mut row[x / bin];
                b[0] += raw[3 * i] as f32;
                b[1] += raw[3 * i + 1] as f32;
                b[2] += raw[3 * i + 2] as f32;
                b[3] += foreground.map(|f| f[i] as u8 as f32).unwrap_or(1.0);
                if let Some(z) = heights.map(|hs| hs[i]).filter(|z| z.is_finite()) {
                    b[4] += z;
                    b[5] += 1.0;
                }
            }
        }
        let mut intensity = vec![0.0f32; w * h];
        for (y, row) in binned.chunks_exact_mut(w).enumerate() {
            let ny = (fh - y * bin).min(bin);
            for (x, b) in row.iter_mut().enumerate() {
                let n = (ny * (fw - x * bin).min(bin)) as f32;
                for v in &mut b[..4] {
                    *v /= n;
                }
                intensity[y * w + x] = (b[0] + b[1] + b[2]) / (3.0 * 255.0);
            }
        }
        let mut sums = vec![[0.0f64; SUMS]; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = [0.0f64; SUMS];
            for x in 0..w {
                let p = &binned[y * w + x];
                let total = p[0] + p[1] + p[2] + 3.0 * CHROMA_PRIOR;
                let at = |xx: usize, yy: usize| intensity[yy * w + xx];
                let gx = at((x + 1).min(w - 1), y) - at(x.saturating_sub(1), y);
                let gy = at(x, (y + 1).min(h - 1)) - at(x, y.saturating_sub(1));
                let v = [
                    ((p[0] + CHROMA_PRIOR) / total) as f64,
                    ((p[1] + CHROMA_PRIOR) / total) as f64,
                    intensity[y * w + x] as f64,
                    // Per full-resolution pixel, so that the scale does not depend on `bin`.
                    ((gx * gx + gy * gy).sqrt() / bin as f32) as f64,
                ];
                // A bin is foreground when most of its pixels are.
                let fg = p[3] >= 0.5;
                for c in 0..CHANNELS {
                    row[c] += v[c];
                    if fg {
                        row[CHANNELS + c] += v[c];
                    }
                }
                if fg {
                    row[FG_COUNT] += 1.0;
                }
                row[HEIGHT_SUM] += p[4] as f64;
                row[DEPTH_COUNT] += p[5] as f64;
                let (above, here) = (y * (w + 1) + x + 1, (y + 1) * (w + 1) + x + 1);
                for c in 0..SUMS {
                    sums[here][c] = sums[above][c] + row[c];
                }
            }
        }
        Self {
            width: w,
            height: h,
            bin,
            sums,
        }
    }

    /// Statistics of the clamped box [x0, x1) × [y0, y1) (full-resolution pixels, widened to
    /// whole bins).
    fn box_stats(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> BoxStats {
        let b = self.bin as i64;
        let (x0, y0, x1, y1) = (
            x0.div_euclid(b),
            y0.div_euclid(b),
            (x1 + b - 1).div_euclid(b),
            (y1 + b - 1).div_euclid(b),
        );
        let cx = |x: i64| x.clamp(0, self.width as i64) as usize;
        let cy = |y: i64| y.clamp(0, self.height as i64) as usize;
        let (x0, x1, y0, y1) = (cx(x0), cx(x1), cy(y0), cy(y1));
        let mut raw = [0.0f64; SUMS];
        if x1 > x0 && y1 > y0 {
            let w = self.width + 1;
            let (a, b, c, d) = (
                &self.sums[y1 * w + x1],
                &self.sums[y0 * w + x1],
                &self.sums[y1 * w + x0],
                &self.sums[y0 * w + x0],
            );
            for (k, r) in raw.iter_mut().enumerate() {
                *r = a[k] - b[k] - c[k] + d[k];
            }
        }
        let area = ((x1.saturating_sub(x0)) * (y1.saturating_sub(y0))) as f64;
        Self::stats_of(&raw, area)
    }

    fn stats_of(raw: &[f64; SUMS], area: f64) -> BoxStats {
        let fg_count = raw[FG_COUNT];
        let offset = if fg_count > 0.5 { CHANNELS } else { 0 };
        let colour_count = if offset > 0 { fg_count } else { area };
        let mut colour_sum = [0.0; CHANNELS];
        colour_sum.copy_from_slice(&raw[offset..offset + CHANNELS]);
        BoxStats::new(
            colour_sum,
            colour_count,
            fg_count,
            area,
            raw[HEIGHT_SUM],
            raw[DEPTH_COUNT],
        )
    }
}

impl BoxStats {
    fn new(
        colour_sum: [f64; CHANNELS],
        colour_count: f64,
        fg_count: f64,
        area: f64,
        height_sum: f64,
        depth_count: f64,
    ) -> Self {
        let mut colour = [0.0; CHANNELS];
        if colour_count > 0.5 {
            for (m, s) in colour.iter_mut().zip(&colour_sum) {
                *m = s / colour_count;
            }
        }
        Self {
            colour,
            occupancy: if area > 0.5 { fg_count / area } else { 0.0 },
            height_m: (depth_count > 0.5).then(|| height_sum / depth_count),
            colour_sum,
            colour_count,
            fg_count,
            area,
            height_sum,
            depth_count,
        }
    }

    /// The ring between this box and an inner one; where the ring has no colour of its own
    /// (no foreground), it takes the inner box's.
    fn ring(&self, inner: &BoxStats) -> BoxStats {
        let mut sum = [0.0; CHANNELS];
        for (c, s) in sum.iter_mut().enumerate() {
            *s = self.colour_sum[c] - inner.colour_sum[c];
        }
        let mut ring = BoxStats::new(
            sum,
            self.colour_count - inner.colour_count,
            self.fg_count - inner.fg_count,
            self.area - inner.area,
            self.height_sum - inner.height_sum,
            self.depth_count - inner.depth_count,
        );
        if ring.colour_count < 0.5 {
            ring.colour = inner.colour;
        }
        if ring.height_m.is_none() {
            ring.height_m = inner.height_m;
        }
        ring
    }
}

/// Height of every pixel with depth above the support surface (metres; NaN without depth).
/// The surface is refitted by least squares to the pixels with depth that are not foreground:
/// those are the table, and a refit of all of them is steadier than the few points that
/// found it.
fn heights_above_support(
    depth: &crate::dataset::DepthImage,
    k: &crate::geometry::Intrinsics,
    foreground: &[bool],
) -> Option<Vec<f32>> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    // Fit Z = a·X + b·Y + c (camera frame); the table is never seen edge-on by a camera that
    // sees the object on it, so Z is a function of (X, Y) there.
    let mut ata = [[0.0f64; 3]; 3];
    let mut atb = [0.0f64; 3];
    let mut n = 0usize;
    for y in (0..h).step_by(HEIGHT_FIT_STRIDE) {
        for x in (0..w).step_by(HEIGHT_FIT_STRIDE) {
            let i = y * w + x;
            let z = depth.depth_m[i];
            if foreground[i] || !(z > 0.0 && z.is_finite()) {
                continue;
            }
            let p = k.unproject(Vec2::new(x as f32, y as f32), z);
            let row = [p.x as f64, p.y as f64, 1.0];
            for r in 0..3 {
                for c in 0..3 {
                    ata[r][c] += row[r] * row[c];
                }
                atb[r] += row[r] * p.z as f64;
            }
            n += 1;
        }
    }
    if n < 50 {
        return None;
    }
    let m = glam::DMat3::from_cols_array_2d(&ata);
    if m.determinant().abs() < 1e-12 {
        return None;
    }
    let sol = m.inverse() * glam::DVec3::from_array(atb);
    let (a, b, c) = (sol.x as f32, sol.y as f32, sol.z as f32);
    let norm = (a * a + b * b + 1.0).sqrt();
    Some(
        depth
            .depth_m
            .iter()
            .enumerate()
            .map(|(i, &z)| {
                if !(z > 0.0 && z.is_finite()) {
                    return f32::NAN;
                }
                let p = k.unproject(Vec2::new((i % w) as f32, (i / w) as f32), z);
                // The camera (origin) is above the table, where Z − aX − bY − c < 0.
                -(p.z - a * p.x - b * p.y - c) / norm
            })
            .collect(),
    )
}

/// Every n-th pixel per axis takes part in the support refit.
const HEIGHT_FIT_STRIDE: usize = 3;

/// The depth at a pixel, or the median of valid readings nearby, or `None`.
fn depth_near(depth: &crate::dataset::DepthImage, x: u32, y: u32, radius: u32) -> Option<f32> {
    let i = (y * depth.width + x) as usize;
    if depth.depth_m.get(i).copied().unwrap_or(0.0) > 0.0 {
        return Some(depth.depth_m[i]);
    }
    let mut found = Vec::new();
    let (x0, x1) = (x.saturating_sub(radius), (x + radius).min(depth.width - 1));
    let (y0, y1) = (y.saturating_sub(radius), (y + radius).min(depth.height - 1));
    for yy in (y0..=y1).step_by(2) {
        for xx in (x0..=x1).step_by(2) {
            let d = depth.depth_m[(yy * depth.width + xx) as usize];
            if d > 0.0 {
                found.push(d);
            }
        }
    }
    crate::stats::median_value(&mut found)
}

impl FeatureExtractor for BuiltinFeatures {
    fn name(&self) -> String {
        let c = &self.config;
        format!(
            "builtin(step={},bin={},radii={:?},w=[{},{},{},{},{}])",
            c.step_px,
            c.bin_px,
            c.radii_m,
            c.chroma_weight,
            c.intensity_weight,
            c.gradient_weight,
            c.height_weight,
            c.occupancy_weight
        )
    }

    fn extract(&mut self, input: FeatureInput<'_>) -> Result<FeatureMap, FeaturesError> {
        let c = &self.config;
        let (w, h) = (input.rgb.width(), input.rgb.height());
        if w == 0 || h == 0 {
            return Err(FeaturesError::Input {
                reason: "the image is empty".into(),
            });
        }
        if let Some(d) = input.depth {
            if d.width != w || d.height != h {
                return Err(FeaturesError::Input {
                    reason: format!("depth is {}×{} but rgb is {w}×{h}", d.width, d.height),
                });
            }
        }
        let step = c.step_px.max(1);
        let (gw, gh) = (w.div_ceil(step), h.div_ceil(step));
        // Describe objects by themselves: where depth shows the support surface, its pixels
        // are left out of every box (a pattern's table is not the reference's table).
        let computed;
        let foreground = match (input.foreground, input.depth, input.intrinsics) {
            _ if !c.ignore_support => None,
            (Some(f), _, _) if f.len() == (w * h) as usize => Some(f),
            (_, Some(d), Some(k)) => {
                computed = crate::segment::region::foreground(d, k, &Default::default());
                computed.as_deref()
            }
            _ => None,
        };
        let heights = match (foreground, input.depth, input.intrinsics) {
            (Some(f), Some(d), Some(k)) => heights_above_support(d, k, f),
            _ => None,
        };
        let integrals = Integrals::new(
            input.rgb,
            foreground,
            heights.as_deref(),
            c.bin_px.max(1) as usize,
        );
        let focal = input
            .intrinsics
            .map(|k| 0.5 * (k.fx + k.fy))
            .unwrap_or(c.fallback_focal_px);
        // Two boxes (square, ring) per scale, each described by its colour channels, height
        // and occupancy.
        let per_box = CHANNELS + 2;
        let dim = c.radii_m.len() * per_box * 2;
        // Fixed centring so that the cosine compares deviations, not overall brightness.
        let centre = [1.0 / 3.0, 1.0 / 3.0, 0.45, 0.03];
        let scale = [
            c.chroma_weight / 0.08,
            c.chroma_weight / 0.08,
            c.intensity_weight / 0.25,
            c.gradient_weight / 0.05,
        ];
        // Heights centred on a typical small part's height; a box without depth says nothing.
        let height_centre = 0.5 * c.max_height_m;
        let height_scale = c.height_weight / (0.5 * c.max_height_m).max(1e-6);
        let occupancy_scale = c.occupancy_weight / 0.5;
        let mut data = vec![0.0f32; (gw * gh) as usize * dim];
        // Rows in parallel: each cell reads the integral images only.
        data.par_chunks_mut(gw as usize * dim)
            .enumerate()
            .for_each(|(gy, row)| {
                let gy = gy as u32;
                for gx in 0..gw {
                    let x = (gx * step).min(w - 1);
                    let y = (gy * step).min(h - 1);
                    let z = input
                        .depth
                        .and_then(|d| depth_near(d, x, y, 3 * step))
                        .unwrap_or(c.fallback_depth_m);
                    let cell = &mut row[(gx as usize) * dim..][..dim];
                    let mut k = 0;
                    for &radius_m in &c.radii_m {
                        let r = (focal * radius_m / z).clamp(c.min_radius_px, c.max_radius_px);
                        let (xi, yi) = (x as i64, y as i64);
                        let ri = r.round().max(1.0) as i64;
                        let inner = integrals.box_stats(xi - ri, yi - ri, xi + ri + 1, yi + ri + 1);
                        let outer = integrals.box_stats(
                            xi - 2 * ri,
                            yi - 2 * ri,
                            xi + 2 * ri + 1,
                            yi + 2 * ri + 1,
                        );
                        let ring = outer.ring(&inner);
                        for b in [&inner, &ring] {
                            for ch in 0..CHANNELS {
                                cell[k + ch] = ((b.colour[ch] as f32) - centre[ch]) * scale[ch];
                            }
                            cell[k + CHANNELS] = b
                                .height_m
                                .filter(|_| heights.is_some())
                                .map(|hm| {
                                    ((hm as f32).clamp(0.0, c.max_height_m) - height_centre)
                                        * height_scale
                                })
                                .unwrap_or(0.0);
                            cell[k + CHANNELS + 1] = if foreground.is_some() {
                                ((b.occupancy as f32) - 0.5) * occupancy_scale
                            } else {
                                0.0
                            };
                            k += per_box;
                        }
                    }
                    let norm = cell.iter().map(|v| v * v).sum::<f32>().sqrt();
                    if norm > 0.0 {
                        cell.iter_mut().for_each(|v| *v /= norm);
                    }
                }
            });
        Ok(FeatureMap {
            grid_width: gw,
            grid_height: gh,
            dim,
            data,
            origin: Vec2::ZERO,
            step: Vec2::splat(step as f32),
            image_width: w,
            image_height: h,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::DepthImage;
    use crate::geometry::Intrinsics;

    /// A 160×120 view straight down onto a table 0.3 m away with two grey blocks of the same
    /// colour, 20 mm and 6 mm tall, 40 px square.
    fn scene(
        tall_at: (u32, u32),
        flat_at: (u32, u32),
    ) -> (image::RgbImage, DepthImage, Intrinsics) {
        let (w, h) = (160u32, 120u32);
        let k = Intrinsics::new(300.0, 300.0, 80.0, 60.0, w, h);
        let mut rgb = image::RgbImage::from_pixel(w, h, image::Rgb([150, 110, 70]));
        let mut depth = vec![0.3f32; (w * h) as usize];
        for ((cx, cy), top) in [(tall_at, 0.02f32), (flat_at, 0.006)] {
            for y in cy - 20..cy + 20 {
                for x in cx - 20..cx + 20 {
                    rgb.put_pixel(x, y, image::Rgb([90, 90, 95]));
                    depth[(y * w + x) as usize] = 0.3 - top;
                }
            }
        }
        let depth = DepthImage {
            width: w,
            height: h,
            depth_m: depth,
        };
        (rgb, depth, k)
    }

    #[test]
    fn heights_are_metric_above_the_table() {
        let (_, depth, k) = scene((40, 60), (120, 60));
        let fg = crate::segment::region::foreground(&depth, &k, &Default::default()).unwrap();
        let heights = heights_above_support(&depth, &k, &fg).unwrap();
        // The tall block's top is 20 mm above the table, the flat one's 6 mm, the table 0.
        assert!((heights[(60 * 160 + 40) as usize] - 0.020).abs() < 2e-4);
        assert!((heights[(60 * 160 + 120) as usize] - 0.006).abs() < 2e-4);
        assert!(heights[(5 * 160 + 5) as usize].abs() < 2e-4);
    }

    #[test]
    fn same_coloured_parts_are_told_apart_by_their_height() {
        let mut f = BuiltinFeatures::default();
        let reference = scene((40, 60), (120, 60));
        // In the test image the blocks have swapped places.
        let test = scene((120, 60), (40, 60));
        let extract = |f: &mut BuiltinFeatures, s: &(image::RgbImage, DepthImage, Intrinsics)| {
            f.extract(FeatureInput {
                rgb: &s.0,
                depth: Some(&s.1),
                intrinsics: Some(&s.2),
                foreground: None,
            })
            .unwrap()
        };
        let (rm, tm) = (extract(&mut f, &reference), extract(&mut f, &test));
        let t = crate::features::transfer(&rm, Vec2::new(40.0, 60.0), &tm, None).unwrap();
        assert!(
            (t.uv - Vec2::new(120.0, 60.0)).length() < 12.0,
            "the tall block moved to (120, 60), the keypoint went to {:?}",
            t.uv
        );
    }
}
