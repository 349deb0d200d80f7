//! The camera's sensor model: sRGB conversions, the final 8-bit colour (vignetting, white
//! balance, Gaussian noise) and the depth a RealSense-like active stereo sensor reports (z²
//! noise, disparity steps, stereo shadows, holes and dropouts).

use super::super::config::{DepthNoiseConfig, RgbNoiseConfig};
use super::CleanView;
use crate::geometry::Intrinsics;
use crate::mesh::{linear_to_srgb, srgb_to_linear};
use glam::Vec3;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Stereo baseline of a RealSense D4xx (its IR pair), for occlusion shadows.
const STEREO_BASELINE_M: f32 = 0.05;

/// Linear → 8-bit sRGB through a table: the per-pixel `powf` would dominate the shading.
pub struct SrgbEncoder {
    lut: Vec<u8>,
}

const SRGB_LUT_SIZE: usize = 4096;

impl SrgbEncoder {
    pub fn new() -> Self {
        let lut = (0..SRGB_LUT_SIZE)
            .map(|i| {
                let c = i as f32 / (SRGB_LUT_SIZE - 1) as f32;
                (linear_to_srgb(c) * 255.0).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        SrgbEncoder { lut }
    }
    /// 8-bit sRGB of a linear value, plus `noise` in 8-bit units.
    pub fn encode(&self, linear: f32, noise: f32) -> u8 {
        let i = (linear.clamp(0.0, 1.0) * (SRGB_LUT_SIZE - 1) as f32) as usize;
        (self.lut[i] as f32 + noise).round().clamp(0.0, 255.0) as u8
    }
}

impl Default for SrgbEncoder {
    fn default() -> Self {
        Self::new()
    }
}

/// sRGB-encoded colour to linear.
pub fn lin(c: Vec3) -> Vec3 {
    Vec3::new(
        srgb_to_linear(c.x),
        srgb_to_linear(c.y),
        srgb_to_linear(c.z),
    )
}
/// Final 8-bit RGB: vignetting, per-channel gain jitter and Gaussian sensor noise.
pub fn finish_rgb(
    view: &CleanView,
    encoder: &SrgbEncoder,
    cfg: &RgbNoiseConfig,
    noise: bool,
    seed: u64,
) -> Vec<u8> {
    let (w, h) = (view.width, view.height);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let gain = if noise {
        Vec3::new(
            1.0 + rng.random_range(-cfg.gain_jitter..=cfg.gain_jitter),
            1.0 + rng.random_range(-cfg.gain_jitter..=cfg.gain_jitter),
            1.0 + rng.random_range(-cfg.gain_jitter..=cfg.gain_jitter),
        )
    } else {
        Vec3::ONE
    };
    let mut out = vec![0u8; w * h * 3];
    let (cx, cy) = (w as f32 * 0.5, h as f32 * 0.5);
    let r2max = cx * cx + cy * cy;
    for v in 0..h {
        rng.set_stream(v as u64 + 1);
        for u in 0..w {
            let i = v * w + u;
            let r2 = ((u as f32 - cx).powi(2) + (v as f32 - cy).powi(2)) / r2max;
            let c = view.colour[i] * gain * (1.0 - cfg.vignetting * r2);
            for ch in 0..3 {
                let nz = if noise {
                    gaussian_from_bits(rng.next_u64()) * cfg.sigma_8bit
                } else {
                    0.0
                };
                out[3 * i + ch] = encoder.encode(c[ch], nz);
            }
        }
    }
    out
}

/// An approximately standard normal sample from 64 random bits: the sum of four 16-bit
/// uniforms (Irwin–Hall), rescaled. Sensor noise needs the bell shape, not exact tails, and
/// this is ~10× cheaper than Box–Muller's log and cos per pixel.
fn gaussian_from_bits(bits: u64) -> f32 {
    let sum = (bits & 0xffff) + ((bits >> 16) & 0xffff) + ((bits >> 32) & 0xffff) + (bits >> 48);
    // Mean 2, variance 4/12 for four U(0,1).
    (sum as f32 / 65536.0 - 2.0) * 3.0f32.sqrt()
}

/// A uniform in [0, 1) from 16 bits.
fn unit16(bits: u64) -> f32 {
    (bits & 0xffff) as f32 / 65536.0
}

/// The depth a RealSense-like sensor reports (metres, 0 = no reading).
pub fn sensor_depth(
    view: &CleanView,
    k: &Intrinsics,
    cfg: &DepthNoiseConfig,
    noise: bool,
    seed: u64,
) -> Vec<f32> {
    let (w, h) = (view.width, view.height);
    let z = &view.depth_m;
    if !noise {
        return z.clone();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = vec![0.0f32; w * h];
    let fb = k.fx * STEREO_BASELINE_M;
    let mut disparity = vec![0.0f32; w];
    let mut occluder = vec![f32::NEG_INFINITY; w];
    for v in 0..h {
        rng.set_stream(v as u64 + 1);
        let row = &z[v * w..(v + 1) * w];
        // Stereo occlusion: the second camera (to the right) cannot see pixel u when some
        // pixel u + s has a disparity larger by more than s. Sweep right to left keeping
        // max_s (d[u + s] − s), so the test is O(1) per pixel.
        for u in 0..w {
            disparity[u] = if row[u] > 0.0 { fb / row[u] } else { 0.0 };
        }
        let mut best = f32::NEG_INFINITY;
        for u in (0..w).rev() {
            occluder[u] = best;
            best = best.max(disparity[u]) - 1.0;
        }
        for u in 0..w {
            let i = v * w + u;
            let z0 = z[i];
            // Draw the same random bits for every pixel so streams never shift with content.
            let bits = rng.next_u64();
            let g = gaussian_from_bits(rng.next_u64());
            let (r_edge, r_dark, r_spec, r_drop) = (
                unit16(bits),
                unit16(bits >> 16),
                unit16(bits >> 32),
                unit16(bits >> 48),
            );
            if !(cfg.min_range_m..=cfg.max_range_m).contains(&z0) {
                continue;
            }
            let mut jump = 0.0f32;
            for (du, dv) in [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)] {
                let (uu, vv) = (u as i32 + du, v as i32 + dv);
                if uu >= 0 && vv >= 0 && (uu as usize) < w && (vv as usize) < h {
                    jump = jump.max((z[vv as usize * w + uu as usize] - z0).abs());
                }
            }
            if jump > cfg.edge_jump_rel * z0 && r_edge < cfg.edge_hole_prob {
                continue;
            }
            if cfg.stereo_shadow && occluder[u] > disparity[u] {
                continue;
            }
            if view.albedo_luma[i] < cfg.dark_luminance && r_dark < cfg.dark_hole_prob {
                continue;
            }
            if view.specular[i] > cfg.specular_threshold && r_spec < cfg.specular_hole_prob {
                continue;
            }
            if view.cos_view[i] < cfg.grazing_cos && r_edge < cfg.edge_hole_prob {
                continue;
            }
            if r_drop < cfg.dropout_prob {
                continue;
            }
            let sigma = cfg.sigma_at_1m_m * z0 * z0;
            let noisy = (z0 + g * sigma).max(0.0);
            out[i] = if cfg.disparity_step_px > 0.0 && noisy > 0.0 {
                let d = (fb / noisy / cfg.disparity_step_px).round() * cfg.disparity_step_px;
                if d > 0.0 {
                    fb / d
                } else {
                    0.0
                }
            } else {
                noisy
            };
        }
    }
    out
}
