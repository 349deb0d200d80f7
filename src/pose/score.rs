//! The classical render-and-compare score of one hypothesis on a crop: depth agreement and
//! colour agreement inside the ROI sphere, minus free-space violations (the render sits in
//! front of what the sensor sees) and missed silhouette (observed object pixels around the
//! anchor that the render leaves empty).
//!
//! Colour is compared as chromaticity (rgb / sum) after a per-hypothesis white balance (a gain
//! per channel fitted over the depth inliers): raw rgb lets shading decide, and the capture's
//! light colour differs from the renderer's white light.

use super::crop::ObservedCrop;
use crate::render::Renders;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Every weight and threshold of the score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScoreWeights {
    /// A rendered pixel agrees in depth when |observed − rendered| is below this (metres).
    pub depth_inlier_m: f32,
    /// A rendered pixel violates free space when the sensor sees this far behind it (metres).
    pub free_space_margin_m: f32,
    pub depth: f32,
    pub colour: f32,
    pub free_space: f32,
    pub silhouette: f32,
    /// Chromaticity L1 difference at which colour agreement reaches zero.
    pub colour_tolerance: f32,
    /// Pixels darker than this (r + g + b, each in [0, 1]) have no reliable chromaticity.
    pub dark_sum: f32,
    /// Brightness agreement: after one gain for the whole hypothesis (the light's strength,
    /// bounded to [0.5, 2]), a relative brightness difference of this much takes a pixel's
    /// colour agreement to zero (0 = chromaticity only). Chromaticity alone cannot tell a dark
    /// grey part from a light grey table, and drops dark pixels altogether.
    pub luminance_tolerance: f32,
    /// The compared region is the sphere of this many ROI diameters around the ROI centre.
    pub roi_radius_scale: f32,
    /// Anchor prior: the ROI centre should project near the anchor p (hypotheses are built
    /// that way, and p is the centre of the observed part). Free up to `anchor_tolerance` ROI
    /// diameters of offset across the ray; beyond, `anchor` × 100 × excess² is subtracted.
    /// Without it a flat or box-like part slides along itself (depth cannot see that) to
    /// wherever a wrong rotation agrees best.
    pub anchor: f32,
    pub anchor_tolerance: f32,
}

impl Default for ScoreWeights {
    fn default() -> Self {
        Self {
            depth_inlier_m: 0.008,
            free_space_margin_m: 0.01,
            depth: 1.0,
            colour: 1.5,
            free_space: 1.0,
            silhouette: 2.0,
            colour_tolerance: 0.12,
            dark_sum: 0.08,
            luminance_tolerance: 1.0,
            roi_radius_scale: 0.6,
            anchor: 3.0,
            anchor_tolerance: 0.15,
        }
    }
}

/// The terms of one hypothesis's score.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ScoreBreakdown {
    pub score: f32,
    /// Rendered pixels inside the ROI sphere.
    pub rendered: u32,
    /// Sum of depth-inlier weights.
    pub depth: f32,
    /// Sum of colour agreement over inliers.
    pub colour: f32,
    pub free_space: u32,
    pub missed: u32,
    /// The anchor prior's penalty (score units).
    pub anchor_penalty: f32,
}

/// The ROI sphere in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    pub centre: Vec3,
    pub radius: f32,
}

impl Sphere {
    pub fn contains(&self, p: Vec3) -> bool {
        p.distance_squared(self.centre) <= self.radius * self.radius
    }
}

/// Robust depth offset (observed − rendered, metres) of view `i`: the median over rendered
/// pixels in the sphere with a reading within `gate_m`. A coarse hypothesis puts the ROI centre
/// on the observed surface, not inside the part; this undoes that along the rays. 0 when
/// nothing overlaps.
pub fn depth_offset(
    obs: &ObservedCrop,
    renders: &Renders,
    i: usize,
    sphere: &Sphere,
    gate_m: f32,
) -> f32 {
    let k = &obs.window.intrinsics;
    let n = k.width as usize;
    let rd = renders.depth_m(i);
    let mut diffs: Vec<f32> = Vec::new();
    for (j, &z) in rd.iter().enumerate() {
        let zo = obs.depth_m[j];
        if z <= 0.0 || zo <= 0.0 {
            continue;
        }
        let q = k.unproject(Vec2::new((j % n) as f32, (j / n) as f32), z);
        if !sphere.contains(q) {
            continue;
        }
        let d = zo - z;
        if d.abs() < gate_m {
            diffs.push(d);
        }
    }
    if diffs.is_empty() {
        return 0.0;
    }
    let mid = diffs.len() / 2;
    let (_, m, _) = diffs.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

fn chroma(c: [f32; 3]) -> [f32; 3] {
    let s = c[0] + c[1] + c[2];
    [c[0] / s, c[1] / s, c[2] / s]
}

/// Scores view `i` of `renders` (tiles the size of the crop, rendered with the crop's
/// intrinsics) against the observation, with the render's depth shifted by `offset_m`.
pub fn score_view(
    obs: &ObservedCrop,
    renders: &Renders,
    i: usize,
    sphere: &Sphere,
    offset_m: f32,
    w: &ScoreWeights,
) -> ScoreBreakdown {
    score_view_shifted(obs, renders, i, sphere, offset_m, [0, 0], w)
}

/// As [`score_view`] with the render moved by `shift_px` pixels in the crop: a lateral
/// translation of the hypothesis without a new render (exact for small shifts far from the
/// camera). `sphere` must be the moved ROI sphere.
pub fn score_view_shifted(
    obs: &ObservedCrop,
    renders: &Renders,
    i: usize,
    sphere: &Sphere,
    offset_m: f32,
    shift_px: [i32; 2],
    w: &ScoreWeights,
) -> ScoreBreakdown {
    score_view_sampled(obs, renders, i, sphere, offset_m, shift_px, 1, w)
}

/// As [`score_view_shifted`] on every `stride`-th pixel in x and y (the score stays on the
/// same scale): for searches over many shifts, where the ranking needs far fewer pixels than
/// the final score.
#[allow(clippy::too_many_arguments)]
pub fn score_view_sampled(
    obs: &ObservedCrop,
    renders: &Renders,
    i: usize,
    sphere: &Sphere,
    offset_m: f32,
    shift_px: [i32; 2],
    stride: usize,
    w: &ScoreWeights,
) -> ScoreBreakdown {
    let stride = stride.max(1);
    let k = &obs.window.intrinsics;
    let n = k.width as usize;
    let rd = renders.depth_m(i);
    let colours = if renders.has_color() {
        Some(renders.color(i))
    } else {
        None
    };
    let mut out = ScoreBreakdown::default();
    // Inlier pixels with usable colour: (weight, observed, rendered).
    let mut pairs: Vec<(f32, [f32; 3], [f32; 3])> = Vec::new();
    let (mut sum_o, mut sum_r) = ([0.0f32; 3], [0.0f32; 3]);
    let (sx, sy) = (shift_px[0] as i64, shift_px[1] as i64);
    let side = n as i64;
    let sampled = (0..n)
        .step_by(stride)
        .flat_map(|y| (0..n).step_by(stride).map(move |x| y * n + x));
    let mut counted = 0usize;
    for j in sampled {
        counted += 1;
        // Observation pixel j meets render pixel j − shift.
        let (rx, ry) = ((j % n) as i64 - sx, (j / n) as i64 - sy);
        let z = if rx >= 0 && ry >= 0 && rx < side && ry < side {
            rd[(ry * side + rx) as usize]
        } else {
            0.0
        };
        let zo = obs.depth_m[j];
        if z <= 0.0 {
            if obs.anchored[j] {
                out.missed += 1;
            }
            continue;
        }
        let z = z + offset_m;
        let q = k.unproject(Vec2::new((j % n) as f32, (j / n) as f32), z);
        if !sphere.contains(q) {
            continue;
        }
        out.rendered += 1;
        if zo <= 0.0 {
            continue;
        }
        let e = zo - z;
        if e.abs() <= w.depth_inlier_m {
            let r = e / w.depth_inlier_m;
            let weight = 1.0 - r * r;
            out.depth += weight;
            if let Some(cs) = colours {
                let o = obs.rgb[j];
                let c = cs[(ry * side + rx) as usize];
                let r = [
                    c[0] as f32 / 255.0,
                    c[1] as f32 / 255.0,
                    c[2] as f32 / 255.0,
                ];
                let lit = o[0] + o[1] + o[2] > w.dark_sum && r[0] + r[1] + r[2] > w.dark_sum;
                if lit {
                    for ch in 0..3 {
                        sum_o[ch] += o[ch];
                        sum_r[ch] += r[ch];
                    }
                }
                if lit || w.luminance_tolerance > 0.0 {
                    pairs.push((weight, o, r));
                }
            }
        } else if e > w.free_space_margin_m {
            out.free_space += 1;
        }
    }
    if !pairs.is_empty() {
        // White balance: per-channel gain, normalised to mean 1 and bounded, so a wrong pose
        // cannot buy agreement with an extreme tint.
        let mut gain = [1.0f32; 3];
        for ch in 0..3 {
            gain[ch] = if sum_r[ch] > 0.0 {
                sum_o[ch] / sum_r[ch]
            } else {
                1.0
            };
        }
        let mean = (gain[0] + gain[1] + gain[2]) / 3.0;
        if mean > 0.0 {
            for g in &mut gain {
                *g = (*g / mean).clamp(0.5, 2.0);
            }
        }
        // One brightness gain for the hypothesis: the ratio of the summed brightness.
        let (lum_o, lum_r) = pairs.iter().fold((0.0f32, 0.0f32), |(a, b), (_, o, r)| {
            (a + o[0] + o[1] + o[2], b + r[0] + r[1] + r[2])
        });
        let lum_gain = if lum_r > 0.0 {
            (lum_o / lum_r).clamp(0.5, 2.0)
        } else {
            1.0
        };
        for (weight, o, r) in pairs {
            let (so, sr) = (o[0] + o[1] + o[2], r[0] + r[1] + r[2]);
            let lit = so > w.dark_sum && sr > w.dark_sum;
            let hue = if lit {
                let co = chroma(o);
                let cr = chroma([r[0] * gain[0], r[1] * gain[1], r[2] * gain[2]]);
                let l1 = (co[0] - cr[0]).abs() + (co[1] - cr[1]).abs() + (co[2] - cr[2]).abs();
                (1.0 - l1 / w.colour_tolerance).max(0.0)
            } else {
                1.0
            };
            let brightness = if w.luminance_tolerance > 0.0 {
                let sr = sr * lum_gain;
                let rel = (so - sr).abs() / so.max(sr).max(w.dark_sum);
                (1.0 - rel / w.luminance_tolerance).max(0.0)
            } else {
                1.0
            };
            out.colour += weight * hue * brightness;
        }
    }
    if let Some(p) = obs.anchor {
        let ray = p.normalize_or_zero();
        let off = sphere.centre - ray * sphere.centre.dot(ray);
        let d = sphere.radius / w.roi_radius_scale.max(1e-6);
        let excess = (off.length() / d.max(1e-6) - w.anchor_tolerance).max(0.0);
        out.anchor_penalty = w.anchor * 100.0 * excess * excess;
    }
    let norm = counted.max(1) as f32;
    out.score = (w.depth * out.depth + w.colour * out.colour
        - w.free_space * out.free_space as f32
        - w.silhouette * out.missed as f32)
        / norm
        * 100.0
        - out.anchor_penalty;
    out
}
