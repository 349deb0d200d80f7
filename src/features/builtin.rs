//! The built-in dense descriptor: works with no weights.
//!
//! Each grid cell describes the image around it at several metric scales: mean chromaticity,
//! intensity and gradient energy inside a square and in the ring around it. Squares and rings
//! change little under in-plane rotation, and their size in pixels comes from the depth at the
//! cell (`radius_px = f · radius_m / z`), so the same physical patch is described at any distance.
//! Box sums come from integral images, so the cost per cell is constant.

use super::{FeatureExtractor, FeatureInput, FeatureMap, FeaturesError};
use glam::Vec2;
use serde::{Deserialize, Serialize};

/// Settings of the built-in descriptor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BuiltinConfig {
    /// Grid stride in pixels.
    pub step_px: u32,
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
    /// Leave pixels of the support plane (found in depth) out of the described boxes.
    pub ignore_support: bool,
}

impl Default for BuiltinConfig {
    fn default() -> Self {
        Self {
            step_px: 4,
            radii_m: vec![0.004, 0.009, 0.018],
            fallback_depth_m: 0.3,
            fallback_focal_px: 600.0,
            min_radius_px: 1.5,
            max_radius_px: 80.0,
            chroma_weight: 3.0,
            intensity_weight: 1.0,
            gradient_weight: 1.0,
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

/// Summed channels: the described ones over all pixels, then over foreground pixels, then the
/// foreground count.
const SUMS: usize = 2 * CHANNELS + 1;

/// Summed-area tables of the channels, `(w+1)·(h+1)` entries each.
struct Integrals {
    width: usize,
    height: usize,
    sums: Vec<[f64; SUMS]>,
}

impl Integrals {
    fn new(rgb: &image::RgbImage, foreground: Option<&[bool]>) -> Self {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let intensity: Vec<f32> = rgb
            .pixels()
            .map(|p| (p[0] as f32 + p[1] as f32 + p[2] as f32) / (3.0 * 255.0))
            .collect();
        let mut sums = vec![[0.0f64; SUMS]; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = [0.0f64; SUMS];
            for x in 0..w {
                let p = rgb.get_pixel(x as u32, y as u32);
                let total = p[0] as f32 + p[1] as f32 + p[2] as f32 + 3.0 * CHROMA_PRIOR;
                let at = |xx: usize, yy: usize| intensity[yy * w + xx];
                let gx = at((x + 1).min(w - 1), y) - at(x.saturating_sub(1), y);
                let gy = at(x, (y + 1).min(h - 1)) - at(x, y.saturating_sub(1));
                let v = [
                    ((p[0] as f32 + CHROMA_PRIOR) / total) as f64,
                    ((p[1] as f32 + CHROMA_PRIOR) / total) as f64,
                    intensity[y * w + x] as f64,
                    (gx * gx + gy * gy).sqrt() as f64,
                ];
                let fg = foreground.map(|f| f[y * w + x]).unwrap_or(true);
                for c in 0..CHANNELS {
                    row[c] += v[c];
                    if fg {
                        row[CHANNELS + c] += v[c];
                    }
                }
                if fg {
                    row[2 * CHANNELS] += 1.0;
                }
                for c in 0..SUMS {
                    sums[(y + 1) * (w + 1) + x + 1][c] = sums[y * (w + 1) + x + 1][c] + row[c];
                }
            }
        }
        Self {
            width: w,
            height: h,
            sums,
        }
    }

    /// Sum and pixel count over the clamped box [x0, x1) × [y0, y1): over its foreground
    /// pixels where it has any, else over all of them.
    fn box_sum(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> ([f64; CHANNELS], f64) {
        let cx = |x: i64| x.clamp(0, self.width as i64) as usize;
        let cy = |y: i64| y.clamp(0, self.height as i64) as usize;
        let (x0, x1, y0, y1) = (cx(x0), cx(x1), cy(y0), cy(y1));
        let mut out = [0.0; CHANNELS];
        if x1 <= x0 || y1 <= y0 {
            return (out, 0.0);
        }
        let w = self.width + 1;
        let at = |c: usize| {
            self.sums[y1 * w + x1][c] - self.sums[y0 * w + x1][c] - self.sums[y1 * w + x0][c]
                + self.sums[y0 * w + x0][c]
        };
        let fg_count = at(2 * CHANNELS);
        let offset = if fg_count > 0.5 { CHANNELS } else { 0 };
        for (c, o) in out.iter_mut().enumerate() {
            *o = at(offset + c);
        }
        let count = if offset > 0 {
            fg_count
        } else {
            ((x1 - x0) * (y1 - y0)) as f64
        };
        (out, count)
    }
}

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
    if found.is_empty() {
        return None;
    }
    found.sort_by(|a, b| a.total_cmp(b));
    Some(found[found.len() / 2])
}

impl FeatureExtractor for BuiltinFeatures {
    fn name(&self) -> String {
        let c = &self.config;
        format!("builtin(step={},radii={:?})", c.step_px, c.radii_m)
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
        let integrals = Integrals::new(input.rgb, foreground);
        let focal = input
            .intrinsics
            .map(|k| 0.5 * (k.fx + k.fy))
            .unwrap_or(c.fallback_focal_px);
        // Two values (square, ring) per channel per scale.
        let dim = c.radii_m.len() * CHANNELS * 2;
        // Fixed centring so that the cosine compares deviations, not overall brightness.
        let centre = [1.0 / 3.0, 1.0 / 3.0, 0.45, 0.03];
        let scale = [
            c.chroma_weight / 0.08,
            c.chroma_weight / 0.08,
            c.intensity_weight / 0.25,
            c.gradient_weight / 0.05,
        ];
        let mut data = vec![0.0f32; (gw * gh) as usize * dim];
        for gy in 0..gh {
            for gx in 0..gw {
                let x = (gx * step).min(w - 1);
                let y = (gy * step).min(h - 1);
                let z = input
                    .depth
                    .and_then(|d| depth_near(d, x, y, 3 * step))
                    .unwrap_or(c.fallback_depth_m);
                let cell = &mut data[((gy * gw + gx) as usize) * dim..][..dim];
                let mut k = 0;
                for &radius_m in &c.radii_m {
                    let r = (focal * radius_m / z).clamp(c.min_radius_px, c.max_radius_px);
                    let (xi, yi) = (x as i64, y as i64);
                    let ri = r.round().max(1.0) as i64;
                    let (inner, n_in) =
                        integrals.box_sum(xi - ri, yi - ri, xi + ri + 1, yi + ri + 1);
                    let (outer, n_out) = integrals.box_sum(
                        xi - 2 * ri,
                        yi - 2 * ri,
                        xi + 2 * ri + 1,
                        yi + 2 * ri + 1,
                    );
                    for ch in 0..CHANNELS {
                        let mean_in = if n_in > 0.0 { inner[ch] / n_in } else { 0.0 };
                        let n_ring = n_out - n_in;
                        let mean_ring = if n_ring > 0.0 {
                            (outer[ch] - inner[ch]) / n_ring
                        } else {
                            mean_in
                        };
                        cell[k] = ((mean_in as f32) - centre[ch]) * scale[ch];
                        cell[k + 1] = ((mean_ring as f32) - centre[ch]) * scale[ch];
                        k += 2;
                    }
                }
                let norm = cell.iter().map(|v| v * v).sum::<f32>().sqrt();
                if norm > 0.0 {
                    cell.iter_mut().for_each(|v| *v /= norm);
                }
            }
        }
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
