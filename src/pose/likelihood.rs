//! The score as a likelihood: every compared pixel (a rendered pixel, or a model point's patch,
//! inside the ROI sphere) adds the log-likelihood ratio of its observation under "the model is
//! here" against "the model is not here" (what the crop shows anyway). The model is written
//! out in `docs/design.md`, "The likelihood score"; each parameter below says what it means
//! and where its value comes from.
//!
//! Per pixel, in nats:
//! - depth, residual e = observed − model depth, σ² = σ_sensor(z)² + σ_pose²:
//!   ln(π_visible · N(e; σ) · R + c), c = 1 − π_visible when the sensor sees something in front
//!   (e < 0, an occluder: the null explains it as well), c = `see_through` when it sees behind
//!   the model (free space), R the crop's depth range (the null's density is 1 / R);
//! - colour, weighted by the depth's posterior that the pixel shows the model:
//!   ln(1 − π_colour + π_colour · N₂(chromaticity residual; σ_c) / p_crop(observed
//!   chromaticity)), p_crop the crop's own chromaticity histogram, so a colour the crop is full
//!   of says little and a rare one (a printed band, a cap) says much;
//! - mask (when the observation has one): −ln((1 − ε) / ε) for each anchored mask pixel (the
//!   mask within the anchor sphere, fixed by the observation) that the model leaves uncovered.
//!
//! The score is 100 × the summed log-ratios over the compared area, per crop pixel, minus the
//! anchor prior (as in the weighted score).

use super::crop::ObservedCrop;
use serde::{Deserialize, Serialize};

/// The likelihood model's parameters. Every default is a property of the sensor, of the
/// segmentation or of the search, never a value fitted to images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LikelihoodParams {
    /// Prior probability that a model pixel is seen unoccluded (0.5: no preference).
    pub visible_prior: f32,
    /// Probability that the observation shows a surface behind one the model has (free
    /// space): the sensor seeing through (mixed pixels at edges, multipath) or the model's
    /// surface not being where the object's is (a scan's error, the part's own deformation, a
    /// deformable neighbour inside the ROI). 0.1, chosen on the development seeds from
    /// 0.02, 0.1 and 0.3 (docs/design.md).
    pub see_through: f32,
    /// The pose error of the hypotheses being compared, as an angle about the ROI centre
    /// (radians); its depth effect, this × the ROI sphere's radius / √2 (the RMS over the
    /// sphere), adds to the sensor's noise. 0 = the stage's own, from the hypotheses' spacing
    /// or the search's last step (`EstimatorConfig::resolved`).
    pub pose_sigma_rad: f32,
    /// Probability that a model pixel's colour follows its albedo (0.5: no preference; the
    /// rest are highlights, print misregistration, shadows).
    pub colour_prior: f32,
    /// Standard deviation of the scan's albedo chromaticity against the object's, with the
    /// light's colour removed by the white balance (chromaticity r/(r+g+b), linear light).
    pub albedo_sigma: f32,
    /// Standard deviation of the observed brightness against the model's shaded albedo after
    /// one gain for the hypothesis (natural log of the ratio of r + g + b): the renderer's
    /// shading (ambient + Lambert towards the camera) against the real light and the scan's
    /// albedo. 0 = chromaticity only.
    pub brightness_sigma: f32,
    /// The segmentation's error rate per pixel (misses and false alarms alike): 0.1, chosen
    /// on the development seeds from 0.1, 0.25 and 0.3.
    pub mask_error: f32,
    /// EM rounds fitting the model's own misfit σ per hypothesis (0 = none), and where they
    /// start (metres).
    pub fit_rounds: usize,
    pub fit_start_m: f32,
    /// Which pixels are compared.
    pub region: Region,
}

/// The pixels a likelihood score compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Region {
    /// The hypothesis's own ROI sphere (as the weighted score). Chosen on the development
    /// seeds: 80 of 96 against 74 with `anchor` (docs/design.md).
    #[default]
    Hypothesis,
    /// The sphere of the same radius around the anchor (perception's p): every hypothesis is
    /// judged on the same observed pixels, as a comparison of likelihoods asks (a turn that
    /// brings more of the part into its own sphere gains evidence for that alone). Better on
    /// the demo's power strip and charger, worse on the development seeds.
    Anchor,
}

impl Default for LikelihoodParams {
    fn default() -> Self {
        Self {
            visible_prior: 0.5,
            see_through: 0.1,
            pose_sigma_rad: 0.0,
            colour_prior: 0.5,
            albedo_sigma: 0.03,
            mask_error: 0.1,
            brightness_sigma: 0.25,
            fit_rounds: 3,
            fit_start_m: 0.005,
            region: Region::default(),
        }
    }
}

/// What the likelihood needs from the observation, measured once per crop.
#[derive(Debug, Clone, PartialEq)]
pub struct CropStats {
    /// Depth noise σ at depth `noise_depth_m` (metres); it grows as z² (triangulation).
    pub noise_m: f32,
    pub noise_depth_m: f32,
    /// The depth range the null hypothesis spreads its readings over (metres).
    pub range_m: f32,
    /// Colour noise σ per channel (linear light).
    pub colour_noise: f32,
    /// The crop's chromaticity histogram as a density over (r, g) chromaticity, `BINS`².
    hist: Vec<f32>,
    /// The crop's brightness histogram as a density over ln(r + g + b), `BRIGHT_BINS` bins
    /// from ln(`dark_sum`) to ln 3.
    bright: Vec<f32>,
}

const BINS: usize = 32;
const BRIGHT_BINS: usize = 32;

/// Chromaticity (r, g) of a linear colour, `None` when too dark to have one.
pub fn chromaticity(c: [f32; 3], min_sum: f32) -> Option<[f32; 2]> {
    let s = c[0] + c[1] + c[2];
    (s > min_sum).then(|| [c[0] / s, c[1] / s])
}

/// Robust σ of a zero-mean sample of second differences (each of variance 6σ²).
fn sigma_from_second_differences(mut d2: Vec<f32>) -> Option<f32> {
    if d2.len() < 8 {
        return None;
    }
    let mid = d2.len() / 2;
    let (_, m, _) = d2.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    Some(1.4826 * *m / 6f32.sqrt())
}

impl CropStats {
    /// Measures the crop: depth and colour noise from second differences along rows at the
    /// source pixels' spacing `step` (a plane's second difference is zero, so what remains is
    /// noise; the median ignores edges), the depth range as the 2nd–98th percentile span, and
    /// the chromaticity histogram of every pixel bright enough to have one.
    pub fn measure(depth_m: &[f32], rgb_linear: &[[f32; 3]], n: usize, step: usize) -> CropStats {
        let step = step.max(1);
        let (mut dd, mut dc) = (Vec::new(), Vec::new());
        // The depth's quantum: the smallest non-zero difference of neighbouring readings.
        let mut quantum = f32::INFINITY;
        for y in (0..n).step_by(step) {
            for x in (0..n.saturating_sub(2 * step)).step_by(step) {
                let i = y * n + x;
                let (a, b, c) = (depth_m[i], depth_m[i + step], depth_m[i + 2 * step]);
                if a > 0.0 && b > 0.0 && c > 0.0 {
                    dd.push((a - 2.0 * b + c).abs());
                    let d = (a - b).abs();
                    if d > 1e-7 {
                        quantum = quantum.min(d);
                    }
                }
                let (p, q, r) = (
                    rgb_linear[i],
                    rgb_linear[i + step],
                    rgb_linear[i + 2 * step],
                );
                for ch in 0..3 {
                    dc.push((p[ch] - 2.0 * q[ch] + r[ch]).abs());
                }
            }
        }
        // Quantisation alone leaves a reading uniform over one step: σ ≥ quantum / √12.
        let floor = if quantum.is_finite() {
            quantum.min(0.005) / 12f32.sqrt()
        } else {
            1e-4
        };
        let noise_m = sigma_from_second_differences(dd)
            .unwrap_or(floor)
            .max(floor);
        // sRGB 8 bits: half a code value near black is about 1.5e-4 in linear light.
        let colour_noise = sigma_from_second_differences(dc).unwrap_or(0.0).max(2e-3);
        let mut zs: Vec<f32> = depth_m.iter().copied().filter(|z| *z > 0.0).collect();
        zs.sort_by(|a, b| a.total_cmp(b));
        let (noise_depth_m, range_m) = if zs.is_empty() {
            (1.0, 1.0)
        } else {
            let at = |q: f32| zs[((zs.len() - 1) as f32 * q).round() as usize];
            (at(0.5), at(0.98) - at(0.02))
        };
        let min_sum = 10.0 * colour_noise;
        let mut hist = vec![0.0f32; BINS * BINS];
        let mut total = 0.0f32;
        for c in rgb_linear {
            if let Some(ch) = chromaticity(*c, min_sum) {
                hist[bin(ch)] += 1.0;
                total += 1.0;
            }
        }
        // Counts to a density (per unit chromaticity area), one pseudo-count per bin so that a
        // colour the crop never shows keeps a finite density.
        let area = 1.0 / (BINS * BINS) as f32;
        let norm = 1.0 / ((total + (BINS * BINS) as f32) * area);
        for h in &mut hist {
            *h = (*h + 1.0) * norm;
        }
        let mut bright = vec![0.0f32; BRIGHT_BINS];
        let (lo, hi) = (min_sum.ln(), 3f32.ln());
        let width = (hi - lo) / BRIGHT_BINS as f32;
        for c in rgb_linear {
            let sum = c[0] + c[1] + c[2];
            if sum > min_sum {
                bright[bright_bin(sum.ln(), lo, width)] += 1.0;
            }
        }
        let norm = 1.0 / ((total + BRIGHT_BINS as f32) * width);
        for b in &mut bright {
            *b = (*b + 1.0) * norm;
        }
        CropStats {
            bright,
            noise_m,
            noise_depth_m,
            range_m: range_m.max(10.0 * noise_m).max(1e-3),
            colour_noise,
            hist,
        }
    }

    /// The sensor's depth σ at depth `z`.
    pub fn depth_sigma(&self, z: f32) -> f32 {
        let r = z / self.noise_depth_m.max(1e-3);
        self.noise_m * r * r
    }

    /// The crop's density at chromaticity `c`.
    pub fn crop_density(&self, c: [f32; 2]) -> f32 {
        self.hist[bin(c)]
    }

    /// The crop's density at brightness `sum` (r + g + b, linear), per unit of its log.
    pub fn brightness_density(&self, sum: f32) -> f32 {
        let (lo, hi) = (self.dark_sum().ln(), 3f32.ln());
        let width = (hi - lo) / BRIGHT_BINS as f32;
        self.bright[bright_bin(sum.max(1e-6).ln(), lo, width)]
    }

    /// Pixels darker than this (r + g + b, linear) carry no chromaticity: its noise there
    /// would exceed a tenth.
    pub fn dark_sum(&self) -> f32 {
        10.0 * self.colour_noise
    }
}

fn bright_bin(log_sum: f32, lo: f32, width: f32) -> usize {
    (((log_sum - lo) / width.max(1e-6)).max(0.0) as usize).min(BRIGHT_BINS - 1)
}

fn bin(c: [f32; 2]) -> usize {
    let b = |v: f32| ((v * BINS as f32) as usize).min(BINS - 1);
    b(c[1]) * BINS + b(c[0])
}

/// One compared pixel: its area (crop pixels), the depth residual (`None`: no reading), the
/// model's depth, whether the mask claims it, and the observed and model colours (linear).
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub area: f32,
    pub residual_m: Option<f32>,
    pub z: f32,
    pub mask: bool,
    pub observed: [f32; 3],
    pub model: Option<[f32; 3]>,
}

/// The model's own misfit σ (metres) for these samples, by EM on the depth mixture: what the
/// sensor and pose terms leave unexplained (a scan's error, a part's own deformation), from
/// `p.fit_rounds` rounds starting at `p.fit_start_m`.
fn fitted_sigma(
    stats: &CropStats,
    samples: &[Sample],
    pose_sigma: f32,
    p: &LikelihoodParams,
) -> f32 {
    let inv_sqrt_2pi = 1.0 / (2.0 * std::f32::consts::PI).sqrt();
    let mut fit = p.fit_start_m;
    for _ in 0..p.fit_rounds {
        let (mut num, mut den) = (0.0f32, 0.0f32);
        for s in samples {
            let Some(e) = s.residual_m else { continue };
            let base = stats.depth_sigma(s.z).powi(2) + pose_sigma * pose_sigma;
            let sigma2 = base + fit * fit;
            let density = inv_sqrt_2pi / sigma2.sqrt() * (-0.5 * e * e / sigma2).exp();
            let model = p.visible_prior * density * stats.range_m;
            let rest = if e < 0.0 {
                1.0 - p.visible_prior
            } else {
                p.see_through
            };
            let g = s.area * model / (model + rest);
            num += g * (e * e - base).max(0.0);
            den += g;
        }
        if den <= 0.0 {
            return fit;
        }
        fit = (num / den).sqrt();
    }
    fit
}

/// The summed log-likelihood ratio of `samples` and of the `missed_px` anchored mask pixels
/// the model leaves uncovered, as its depth, colour and mask parts (white-balance `gain` applied to the model's
/// colours), with the sphere's radius `radius_m` setting the pose term.
pub fn log_ratio(
    obs: &ObservedCrop,
    samples: &[Sample],
    gain: [f32; 3],
    radius_m: f32,
    missed_px: f32,
    p: &LikelihoodParams,
) -> [f32; 3] {
    let stats = obs.stats();
    let pose_sigma = p.pose_sigma_rad * radius_m / std::f32::consts::SQRT_2;
    let fit = if p.fit_rounds > 0 {
        fitted_sigma(stats, samples, pose_sigma, p)
    } else {
        0.0
    };
    let pose_sigma = (pose_sigma * pose_sigma + fit * fit).sqrt();
    // The depth residual's variance at model depth z.
    let variance = |z: f32| stats.depth_sigma(z).powi(2) + pose_sigma * pose_sigma;
    let use_mask = obs.anchored_count > 0;
    let mask_llr = ((1.0 - p.mask_error) / p.mask_error).ln();
    let dark = stats.dark_sum();
    let inv_sqrt_2pi = 1.0 / (2.0 * std::f32::consts::PI).sqrt();
    // One brightness gain for the hypothesis (the light's strength): the median log ratio of
    // observed to model brightness over the pixels within 2σ in depth.
    let sum3 = |c: [f32; 3]| c[0] + c[1] + c[2];
    let mut logs: Vec<f32> = samples
        .iter()
        .filter(|s| s.residual_m.is_some_and(|e| e * e < 4.0 * variance(s.z)))
        .filter_map(|s| {
            let m = s.model?;
            let (so, sm) = (sum3(s.observed), sum3(m));
            (so > dark && sm > dark).then(|| (so / sm).ln())
        })
        .collect();
    let log_gain = if logs.is_empty() {
        0.0
    } else {
        let mid = logs.len() / 2;
        *logs.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
    };
    let mut total = [0.0f32; 3];
    // The mask's evidence, over the region the observation fixes (the anchored mask pixels,
    // the same for every hypothesis): each one the model leaves uncovered is explained by
    // the background, against the mask's word. Counted in each hypothesis's own sphere
    // instead, a turn that brings more of the part into that sphere would gain for that alone.
    if use_mask {
        total[2] = -mask_llr * missed_px;
    }
    for s in samples {
        // The depth's posterior that this pixel shows the model (1/2 for a hole on the mask:
        // no reading says neither way).
        let mut shows = if s.mask { 0.5 } else { 0.0 };
        if let Some(e) = s.residual_m {
            let sigma2 = variance(s.z);
            let sigma = sigma2.sqrt();
            let density = inv_sqrt_2pi / sigma * (-0.5 * e * e / sigma2).exp();
            let model = p.visible_prior * density * stats.range_m;
            let rest = if e < 0.0 {
                1.0 - p.visible_prior
            } else {
                p.see_through
            };
            total[0] += s.area * (model + rest).ln();
            shows = model / (model + rest);
        }
        if let (true, Some(m)) = (shows > 0.0, s.model) {
            let m = [m[0] * gain[0], m[1] * gain[1], m[2] * gain[2]];
            if let (Some(co), Some(cm)) = (chromaticity(s.observed, dark), chromaticity(m, dark)) {
                let sum = s.observed[0] + s.observed[1] + s.observed[2];
                let noise = stats.colour_noise / sum;
                let sc2 = p.albedo_sigma * p.albedo_sigma + noise * noise;
                let d2 = (co[0] - cm[0]).powi(2) + (co[1] - cm[1]).powi(2);
                let n2 = (-0.5 * d2 / sc2).exp() / (2.0 * std::f32::consts::PI * sc2);
                let mut ratio = n2 / stats.crop_density(co);
                if p.brightness_sigma > 0.0 {
                    let sb2 = p.brightness_sigma.powi(2) + noise * noise;
                    let r = (sum / sum3(m)).ln() - log_gain;
                    let n1 = inv_sqrt_2pi / sb2.sqrt() * (-0.5 * r * r / sb2).exp();
                    ratio *= n1 / stats.brightness_density(sum);
                }
                total[1] += s.area * shows * (1.0 - p.colour_prior + p.colour_prior * ratio).ln();
            }
        }
    }
    total
}
