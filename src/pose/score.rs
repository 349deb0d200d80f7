//! The classical render-and-compare score of one hypothesis on a crop: depth agreement and
//! colour agreement inside the ROI sphere, minus free-space violations (the render sits in
//! front of what the sensor sees) and missed silhouette (observed object pixels around the
//! anchor that the render leaves empty).
//!
//! Colour is compared in linear light as chroma: the colour minus its grey component
//! (rgb − mean(rgb)), after a per-hypothesis white balance (a gain per channel fitted over the
//! depth inliers). Raw rgb lets shading decide, the capture's light colour differs from the
//! renderer's white light, and a glossy part adds white highlight to its colour: adding white
//! leaves linear chroma unchanged, where it drags chromaticity (rgb / sum) towards grey and
//! makes a shiny red part disagree with its own red render.

use super::crop::{colour_contrast, ObservedCrop};
use super::likelihood::{self, LikelihoodParams, Sample};
use super::viewmodel::ViewModel;
use crate::geometry::Pose;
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
    /// Relative chroma residual at which colour agreement reaches zero: the observed chroma
    /// minus the best-scaled rendered chroma (scale within [1/3, 3], for shading), over the
    /// larger of the two chromas (or `chroma_floor`). 1 = as different as a colour from grey.
    pub colour_tolerance: f32,
    /// Chroma magnitude (linear light, [0, 1]) below which a pixel counts as grey: residuals
    /// are measured against at least this, so grey meets grey through sensor noise. The
    /// training estimator raises it to 0.1, as its studies were learned (see
    /// `train::train_estimator_config`).
    pub chroma_floor: f32,
    /// Pixels darker than this (r + g + b, each in [0, 1]) do not enter the white balance.
    pub dark_sum: f32,
    /// Brightness agreement: after one gain for the whole hypothesis (the light's strength,
    /// bounded to [0.5, 2]), a relative brightness difference of this much takes a pixel's
    /// colour agreement to zero (0 = chromaticity only). Chromaticity alone cannot tell a dark
    /// grey part from a light grey table, and drops dark pixels altogether.
    pub luminance_tolerance: f32,
    /// The rendered colour compared with a pixel is the mean over this many pixels around it
    /// (0 = the pixel alone).
    pub render_blur_px: u32,
    /// Depth credit of a rendered pixel where the sensor has no reading but the observed
    /// object mask says object (its colour is compared with this weight too).
    pub hole_credit: f32,
    /// The compared region is the sphere of this many ROI diameters around the ROI centre.
    pub roi_radius_scale: f32,
    /// Anchor prior: the ROI centre should project near the anchor p (hypotheses are built
    /// that way, and p is the centre of the observed part). Free up to `anchor_tolerance` ROI
    /// diameters of offset across the ray; beyond, `anchor` × 100 × excess² is subtracted.
    /// Without it a flat or box-like part slides along itself (depth cannot see that) to
    /// wherever a wrong rotation agrees best.
    pub anchor: f32,
    pub anchor_tolerance: f32,
    /// Weight of colour disagreement: each depth inlier loses this × (1 − its colour
    /// agreement). Without it a pixel that agrees in depth but not in colour still adds its
    /// depth credit, so a wrong pose that puts more of the mesh inside the ROI sphere (a box
    /// turned end to end, seen from a side that shows more of it) can outscore the true one.
    pub colour_disagreement: f32,
    /// Weight of the colour edges: each depth inlier on an albedo edge of the model (a print's
    /// border, contrast at least `edge_min_contrast`) adds this × (2a − 1) × its weight, a in
    /// [0, 1] how much of that contrast the capture shows within a pixel of it, above the
    /// crop's noise floor (full at half the model's). A turn that moves the print's borders
    /// onto plain surface loses what the truth gains, however much of the part's surface both
    /// cover. 0 = off.
    pub colour_edges: f32,
    /// Albedo contrast ([`super::crop::colour_contrast`]) from which a model point or rendered
    /// pixel counts as an edge: 0.2 is about red against orange, well above a face's shading
    /// across two pixels.
    pub edge_min_contrast: f32,
    /// The white balance's per-channel gain (the median observed / rendered ratio over the
    /// lit inliers, normalised to geometric mean 1) is bounded to [1 / this, this]; 1 (or
    /// less) = no white balance. 2 is hand-set; the joint search uses its own bound
    /// (`JointSearchConfig::white_balance_max_gain`).
    pub white_balance_max_gain: f32,
    /// Which score: the weighted sum of the terms above, or the log-likelihood ratio of
    /// [`super::likelihood`] (which uses only `roi_radius_scale`, the anchor prior and the
    /// white balance's gate `depth_inlier_m` of the fields above).
    pub model: ScoreModel,
    pub likelihood: LikelihoodParams,
}

/// The score's form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScoreModel {
    /// Weighted depth, colour, free-space and silhouette terms (the default: the likelihood
    /// does not yet match it on the development seeds, see docs/design.md).
    #[default]
    Weighted,
    /// Per-pixel log-likelihood ratio (sensor noise, free space, colour, mask).
    Likelihood,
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
            colour_tolerance: 0.6,
            chroma_floor: 0.05,
            dark_sum: 0.08,
            luminance_tolerance: 1.0,
            hole_credit: 0.5,
            render_blur_px: 0,
            roi_radius_scale: 0.6,
            anchor: 3.0,
            anchor_tolerance: 0.15,
            colour_disagreement: 0.0,
            colour_edges: 0.0,
            edge_min_contrast: 0.2,
            white_balance_max_gain: 2.0,
            model: ScoreModel::default(),
            likelihood: LikelihoodParams::default(),
        }
    }
}

/// The terms of one hypothesis's score.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ScoreBreakdown {
    pub score: f32,
    /// Rendered pixels inside the ROI sphere.
    pub rendered: f32,
    /// Sum of depth-inlier weights.
    pub depth: f32,
    /// Sum of colour agreement over inliers.
    pub colour: f32,
    /// Sum of colour disagreement (weight × (1 − agreement)) over inliers.
    #[serde(default)]
    pub colour_miss: f32,
    /// Over the depth inliers on the model's albedo edges: the weight times how much of the
    /// edge the capture shows, and times how much it does not.
    #[serde(default)]
    pub edges: f32,
    #[serde(default)]
    pub edge_miss: f32,
    /// Its two factors summed alone (diagnostics): chroma and brightness agreement.
    pub chroma: f32,
    pub brightness: f32,
    /// Pixels (or their point-sampled estimate) in front of what the sensor sees, and
    /// anchored object pixels left uncovered.
    pub free_space: f32,
    pub missed: f32,
    /// The anchor prior's penalty (score units).
    pub anchor_penalty: f32,
    /// The likelihood score's summed log-likelihood ratio (nats × crop pixels); 0 under the
    /// weighted score.
    #[serde(default)]
    pub log_ratio: f32,
    /// Its depth, colour and mask parts.
    #[serde(default)]
    pub log_ratio_depth: f32,
    #[serde(default)]
    pub log_ratio_colour: f32,
    #[serde(default)]
    pub log_ratio_mask: f32,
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
    crate::stats::median_value(&mut diffs).unwrap_or(0.0)
}

/// Colour agreement of one observed pixel (sRGB in [0, 1]) with one rendered pixel (sRGB,
/// 8 bits), without white balance: for diagnostics.
pub fn pixel_colour_agreement(observed: [f32; 3], rendered: [u8; 3], w: &ScoreWeights) -> f32 {
    let lin = crate::mesh::srgb_byte_to_linear();
    let o = observed.map(|v| lin[(v * 255.0).round().clamp(0.0, 255.0) as usize]);
    let r = rendered.map(|v| lin[v as usize]);
    chroma_agreement(o, r, w.chroma_floor, w.colour_tolerance)
}

/// Chroma: the colour minus its grey component.
fn chroma(c: [f32; 3]) -> [f32; 3] {
    let m = (c[0] + c[1] + c[2]) / 3.0;
    [c[0] - m, c[1] - m, c[2] - m]
}

fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Colour agreement in [0, 1] of observed and rendered linear colours (render already white
/// balanced): 1 − relative chroma residual / `tolerance`.
fn chroma_agreement(o: [f32; 3], r: [f32; 3], floor: f32, tolerance: f32) -> f32 {
    let (co, cr) = (chroma(o), chroma(r));
    let rr = dot3(cr, cr);
    // The shading scale that best maps the rendered chroma onto the observed one.
    let a = if rr > 1e-12 {
        (dot3(co, cr) / rr).clamp(1.0 / 3.0, 3.0)
    } else {
        1.0
    };
    let d = [co[0] - a * cr[0], co[1] - a * cr[1], co[2] - a * cr[2]];
    let scale = dot3(co, co).sqrt().max(a * rr.sqrt()).max(floor);
    (1.0 - dot3(d, d).sqrt() / (scale * tolerance)).max(0.0)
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
    let mut acc = Accum::default();
    let region = compared_region(obs, sphere, w);
    let observed_edges = (w.colour_edges > 0.0).then(|| obs.colour_edges());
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
                acc.out.missed += 1.0;
            }
            continue;
        }
        let z = z + offset_m;
        let q = k.unproject(Vec2::new((j % n) as f32, (j / n) as f32), z);
        if !region.contains(q) {
            continue;
        }
        acc.out.rendered += 1.0;
        let e = zo - z;
        if w.model == ScoreModel::Likelihood {
            acc.samples.push(Sample {
                area: 1.0,
                residual_m: (zo > 0.0).then_some(e),
                z,
                mask: obs.mask[j],
                observed: obs.rgb_linear[j],
                model: colours.map(|cs| render_linear(cs, rd, rx, ry, side, w.render_blur_px)),
            });
        }
        // A sensor hole inside the observed object mask (a glossy or dark face) counts as a
        // partial inlier, so that covering the part's holes is worth something: otherwise a
        // hypothesis gains by sliding off a part with holes onto the table, whose every pixel
        // has depth to agree with.
        let hole = zo <= 0.0 && obs.mask[j];
        if zo <= 0.0 && !hole {
            continue;
        }
        if hole || e.abs() <= w.depth_inlier_m {
            let r = e / w.depth_inlier_m;
            let weight = if hole { w.hole_credit } else { 1.0 - r * r };
            acc.out.depth += weight;
            if let Some(cs) = colours {
                let o = obs.rgb[j];
                let c = cs[(ry * side + rx) as usize];
                let r = [
                    c[0] as f32 / 255.0,
                    c[1] as f32 / 255.0,
                    c[2] as f32 / 255.0,
                ];
                let rl = render_linear(cs, rd, rx, ry, side, w.render_blur_px);
                acc.inlier(weight, o, r, obs.rgb_linear[j], rl, w);
                if let Some(edges) = observed_edges {
                    let m = render_edge(cs, rd, rx, ry, side, z / k.fx);
                    if m >= w.edge_min_contrast {
                        acc.edge(weight, edges.seen(j, m));
                    }
                }
            }
        } else if e > w.free_space_margin_m {
            acc.out.free_space += 1.0;
        }
    }
    acc.finish(obs, sphere, w, counted.max(1) as f32)
}

/// Where a score compares: the hypothesis's ROI sphere, or under the likelihood with
/// [`likelihood::Region::Anchor`] the sphere of the same radius around the anchor
/// (perception's p) when the crop has one.
fn compared_region(obs: &ObservedCrop, sphere: &Sphere, w: &ScoreWeights) -> Sphere {
    match (w.model, w.likelihood.region, obs.anchor) {
        (ScoreModel::Likelihood, likelihood::Region::Anchor, Some(p)) => Sphere {
            centre: p,
            radius: sphere.radius,
        },
        _ => *sphere,
    }
}

/// The render's linear colour at (rx, ry): the pixel's, or with `blur_px` > 0 the mean over
/// its covered neighbours (a capture's print is blurred by optics and resampling where the
/// render is sharp).
fn render_linear(
    cs: &[[u8; 4]],
    rd: &[f32],
    rx: i64,
    ry: i64,
    side: i64,
    blur_px: u32,
) -> [f32; 3] {
    let lin = crate::mesh::srgb_byte_to_linear();
    if blur_px == 0 {
        let c = cs[(ry * side + rx) as usize];
        return [lin[c[0] as usize], lin[c[1] as usize], lin[c[2] as usize]];
    }
    let b = blur_px as i64;
    let (mut acc, mut m) = ([0.0f32; 3], 0.0f32);
    for yy in (ry - b).max(0)..=(ry + b).min(side - 1) {
        for xx in (rx - b).max(0)..=(rx + b).min(side - 1) {
            let q = (yy * side + xx) as usize;
            if rd[q] > 0.0 {
                let cq = cs[q];
                for ch in 0..3 {
                    acc[ch] += lin[cq[ch] as usize];
                }
                m += 1.0;
            }
        }
    }
    acc.map(|v| v / m.max(1.0))
}

/// Cosine of the largest angle between the surface either side of a rendered pixel for
/// [`render_edge`] to compare their colours (27°): across a sharper crease the render's shading
/// changes as much as a print does.
const SAME_FACE_COS: f32 = 0.89;

/// The render's albedo edge at (rx, ry): the largest [`colour_contrast`] of the rendered
/// colours either side (left and right, above and below), where both neighbours are rendered
/// and lie on one face with the pixel (the two slopes' directions within [`SAME_FACE_COS`], so
/// that a crease's change of shading is not taken for a print).
/// `pixel_m` is the pixel's footprint at its depth.
fn render_edge(cs: &[[u8; 4]], rd: &[f32], rx: i64, ry: i64, side: i64, pixel_m: f32) -> f32 {
    let lin = crate::mesh::srgb_byte_to_linear();
    let colour = |q: usize| {
        let c = cs[q];
        [lin[c[0] as usize], lin[c[1] as usize], lin[c[2] as usize]]
    };
    let at = |x: i64, y: i64| {
        (x >= 0 && y >= 0 && x < side && y < side).then(|| (y * side + x) as usize)
    };
    let centre = (ry * side + rx) as usize;
    let z0 = rd[centre];
    let mut e = 0.0f32;
    for (dx, dy) in [(1, 0), (0, 1)] {
        let (Some(a), Some(b)) = (at(rx - dx, ry - dy), at(rx + dx, ry + dy)) else {
            continue;
        };
        if rd[a] <= 0.0 || rd[b] <= 0.0 {
            continue;
        }
        let (s1, s2) = ((z0 - rd[a]) / pixel_m, (rd[b] - z0) / pixel_m);
        let cos = (1.0 + s1 * s2) / ((1.0 + s1 * s1) * (1.0 + s2 * s2)).sqrt();
        if cos >= SAME_FACE_COS {
            e = e.max(colour_contrast(colour(a), colour(b)));
        }
    }
    e
}

/// Where a model point of the viewpoint model lands in the crop: camera point, camera normal,
/// pixel index, and the pixels its surface patch covers there.
#[derive(Clone, Copy)]
struct Landed {
    i: usize,
    q: Vec3,
    n: Vec3,
    j: usize,
    area_px: f32,
    /// |cos| of the angle between the normal and the line of sight.
    cos: f32,
}

/// The points of `vm` that `pose` sees and that face the camera, thinned to one per
/// `spacing_px` crop pixels and to at most about `budget`, with where each lands: the point-based scores' one iteration.
fn landed<'a>(
    obs: &'a ObservedCrop,
    vm: &'a ViewModel,
    pose: &'a Pose,
    spacing_px: f32,
    budget: usize,
) -> impl Iterator<Item = Landed> + 'a {
    let k = obs.window.intrinsics;
    let n = k.width as i64;
    let f = k.fx.max(k.fy);
    let (seen, keep) = vm.seen_from(pose, f, spacing_px);
    let keep = keep.max(seen.len().div_ceil(budget.max(1)));
    // Each kept point stands for `keep` samples of the surface at density 1 / spacing².
    let patch_m2 = vm.spacing_m * vm.spacing_m * keep as f32;
    seen.iter().step_by(keep).filter_map(move |&i| {
        let q = pose.transform_point(vm.points[i as usize]);
        let nq = pose.rotation * vm.normals[i as usize];
        let facing = nq.dot(q);
        if q.z <= 1e-3 || (!vm.two_sided && facing >= 0.0) {
            return None;
        }
        let inv_z = q.z.recip();
        let j = crop_pixel(&k, n, q, inv_z)?;
        let cos = (facing.abs() / q.length().max(1e-6)).min(1.0);
        let scale = f * inv_z;
        Some(Landed {
            i: i as usize,
            q,
            n: nq,
            j,
            area_px: patch_m2 * scale * scale * cos,
            cos,
        })
    })
}

/// The camera points and crop pixels of [`landed`] at one point per crop pixel with no budget
/// that lie in `sphere`, and nothing else: the same points by the same arithmetic, for the
/// depth offset, which looks at every visible point of 252 hypotheses and needs neither
/// normals nor areas.
fn landed_depths<'a>(
    obs: &'a ObservedCrop,
    vm: &'a ViewModel,
    pose: &'a Pose,
    sphere: &'a Sphere,
) -> impl Iterator<Item = (Vec3, usize)> + 'a {
    let k = obs.window.intrinsics;
    let n = k.width as i64;
    let f = k.fx.max(k.fy);
    let (seen, keep) = vm.seen_from(pose, f, 1.0);
    seen.iter().step_by(keep).filter_map(move |&i| {
        let q = pose.transform_point(vm.points[i as usize]);
        if !sphere.contains(q)
            || q.z <= 1e-3
            || (!vm.two_sided && (pose.rotation * vm.normals[i as usize]).dot(q) >= 0.0)
        {
            return None;
        }
        crop_pixel(&k, n, q, q.z.recip()).map(|j| (q, j))
    })
}

/// The index of the crop pixel (`n` × `n`, intrinsics `k`) whose centre is nearest camera
/// point `q` (`inv_z` = 1 / q.z; OpenCV: centres at integer coordinates), if inside.
#[inline]
fn crop_pixel(k: &crate::geometry::Intrinsics, n: i64, q: Vec3, inv_z: f32) -> Option<usize> {
    // floor(x + 0.5) of [`crate::geometry::nearest_pixel`], tested against the crop in floats
    // first: for y ≥ 0, floor(y) = trunc(y), and floor(y) < n exactly when y < n.
    let side = n as f32;
    let u = k.fx * q.x * inv_z + k.cx + 0.5;
    let v = k.fy * q.y * inv_z + k.cy + 0.5;
    (u >= 0.0 && v >= 0.0 && u < side && v < side).then(|| v as usize * n as usize + u as usize)
}

/// As [`score_view_sampled`] for `pose` drawn from the sparse viewpoint model instead of a
/// render: every term is summed over the visible points, each weighted by the crop pixels its
/// surface patch covers, so the sums estimate the rendered pixels' sums and the score stays on
/// the same scale. At most `budget` points are used (a random subset: the sums' relative
/// sampling error is about 1/√budget, and neighbouring poses share the subset, so their
/// difference is steadier still). The silhouette term counts the anchored pixels less the
/// anchored area the points cover.
pub fn score_points(
    obs: &ObservedCrop,
    vm: &ViewModel,
    pose: &Pose,
    sphere: &Sphere,
    budget: usize,
    w: &ScoreWeights,
) -> ScoreBreakdown {
    score_points_composite(obs, &[(vm, *pose)], sphere, budget, w)
}

/// As [`score_points`] for several rigid parts at once, each drawn from its own viewpoint
/// model at its own pose (an articulated object's links), with at most `budget` points each:
/// only the nearest surface in each pixel counts, whichever part it belongs to, so one part
/// occludes another as a composite of their renders would.
pub fn score_points_composite(
    obs: &ObservedCrop,
    parts: &[(&ViewModel, Pose)],
    sphere: &Sphere,
    budget: usize,
    w: &ScoreWeights,
) -> ScoreBreakdown {
    let k = obs.window.intrinsics;
    let n = k.width as usize;
    let f = k.fx.max(k.fy);
    let mut acc = Accum::with_capacity(budget.saturating_mul(parts.len()).min(4096));
    // Per-thread buffers: a score is called hundreds of times per image, each with a fresh
    // point list and per-pixel nearest depth (only the touched pixels are reset after).
    thread_local! {
        static SCRATCH: std::cell::RefCell<(Vec<Landed>, Vec<f32>, Vec<usize>)> =
            const { std::cell::RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
    }
    SCRATCH.with_borrow_mut(|(points, nearest, ends)| {
        points.clear();
        ends.clear();
        for (vm, pose) in parts {
            points.extend(landed(obs, vm, pose, 1.0, budget));
            ends.push(points.len());
        }
        if nearest.len() < n * n {
            nearest.resize(n * n, f32::INFINITY);
        }
        // Only the nearest surface in each pixel counts: a viewpoint's list keeps, on a mesh
        // that is not consistently wound, inner and back faces close behind the front one (a
        // pouch's two sheets), which would otherwise add their area twice.
        for p in points.iter() {
            nearest[p.j] = nearest[p.j].min(p.q.z);
        }
        let mut anchored_covered = 0.0;
        let mut start = 0;
        for ((vm, _), &end) in parts.iter().zip(ends.iter()) {
            anchored_covered += accumulate_points(
                obs,
                vm,
                &points[start..end],
                nearest,
                f,
                sphere,
                w,
                &mut acc,
            );
            start = end;
        }
        for p in points.iter() {
            nearest[p.j] = f32::INFINITY;
        }
        acc.out.missed = (obs.anchored_count as f32 - anchored_covered).max(0.0);
    });
    acc.finish(obs, sphere, w, (n * n) as f32)
}

/// The per-point sums of [`score_points`]; returns the anchored area the points cover.
#[allow(clippy::too_many_arguments)]
fn accumulate_points(
    obs: &ObservedCrop,
    vm: &ViewModel,
    points: &[Landed],
    nearest: &[f32],
    f: f32,
    sphere: &Sphere,
    w: &ScoreWeights,
    acc: &mut Accum,
) -> f32 {
    let mut anchored_covered = 0.0f32;
    let region = compared_region(obs, sphere, w);
    let observed_edges = (w.colour_edges > 0.0).then(|| obs.colour_edges());
    let inv_f = f.recip();
    let to_byte = super::viewmodel::linear_to_srgb_table();
    for &p in points {
        // Points of one surface in one pixel differ in depth by its slope across the pixel
        // (the tolerance is only needed behind the pixel's nearest point).
        let near = nearest[p.j];
        if p.q.z > near {
            let cos = p.cos.max(0.25);
            let slope = (1.0 - cos * cos).sqrt() / cos;
            let tolerance = 0.5 * vm.spacing_m + slope * p.q.z * inv_f;
            if p.q.z > near + tolerance {
                continue;
            }
        }
        if obs.anchored[p.j] {
            anchored_covered += p.area_px;
        }
        if !region.contains(p.q) {
            continue;
        }
        acc.out.rendered += p.area_px;
        let zo = obs.depth_m[p.j];
        let e = zo - p.q.z;
        // The renderer's shading: albedo · (ambient + diffuse · |n · l|), l to the camera.
        let model_colour = || {
            // Lambert's |n · l| with l the unit vector to the camera: the point's cos.
            let shade = vm.ambient + vm.diffuse * p.cos;
            vm.albedo[p.i].map(|a| (a * shade).min(1.0))
        };
        if w.model == ScoreModel::Likelihood {
            acc.samples.push(Sample {
                area: p.area_px,
                residual_m: (zo > 0.0).then_some(e),
                z: p.q.z,
                mask: obs.mask[p.j],
                observed: obs.rgb_linear[p.j],
                model: Some(model_colour()),
            });
        }
        let hole = zo <= 0.0 && obs.mask[p.j];
        if zo <= 0.0 && !hole {
            continue;
        }
        if hole || e.abs() <= w.depth_inlier_m {
            let r = e / w.depth_inlier_m;
            let weight = p.area_px * if hole { w.hole_credit } else { 1.0 - r * r };
            acc.out.depth += weight;
            let rl = model_colour();
            let r = rl.map(|c| super::viewmodel::srgb_byte_of(to_byte, c) as f32 / 255.0);
            acc.inlier(weight, obs.rgb[p.j], r, obs.rgb_linear[p.j], rl, w);
            if let Some(edges) = observed_edges {
                let m = vm.edge[p.i];
                if m >= w.edge_min_contrast {
                    acc.edge(weight, edges.seen(p.j, m));
                }
            }
        } else if e > w.free_space_margin_m {
            acc.out.free_space += p.area_px;
        }
    }
    anchored_covered
}

/// As [`depth_offset`] for `pose` drawn from the viewpoint model.
pub fn depth_offset_points(
    obs: &ObservedCrop,
    vm: &ViewModel,
    pose: &Pose,
    sphere: &Sphere,
    gate_m: f32,
) -> f32 {
    let mut diffs: Vec<f32> = landed_depths(obs, vm, pose, sphere)
        .filter(|&(_, j)| obs.depth_m[j] > 0.0)
        .map(|(q, j)| obs.depth_m[j] - q.z)
        .filter(|d| d.abs() < gate_m)
        .collect();
    crate::stats::median_value(&mut diffs).unwrap_or(0.0)
}

/// The model points and normals (model frame) `pose` sees inside `sphere`, at most one per crop
/// pixel and about `budget` in all: ICP's source, as the rendered depth's visible surface is
/// for renders.
pub fn visible_points(
    obs: &ObservedCrop,
    vm: &ViewModel,
    pose: &Pose,
    sphere: &Sphere,
    budget: usize,
) -> Vec<(Vec3, Vec3)> {
    let inv = pose.inverse();
    landed(obs, vm, pose, 1.0, budget)
        .filter(|p| sphere.contains(p.q))
        .map(|p| (inv.transform_point(p.q), inv.transform_vector(p.n)))
        .collect()
}

/// Inlier pixels: (weight, observed, rendered) in sRGB, then both in linear light.
type Pair = (f32, [f32; 3], [f32; 3], [f32; 3], [f32; 3]);

/// What a score gathers over its pixels (or model points) before the colour terms, the anchor
/// prior and the total: shared by the rendered and the point-based scores.
#[derive(Default)]
pub(crate) struct Accum {
    pub out: ScoreBreakdown,
    pairs: Vec<Pair>,
    /// Per-channel ratios observed / rendered of the lit inliers, for the white balance (the
    /// median of the ratios is the median of their logs: one logarithm per channel, not per
    /// pixel).
    ratios: [Vec<f32>; 3],
    /// Every compared pixel, for the likelihood score.
    pub samples: Vec<Sample>,
}

impl Accum {
    /// An empty accumulator with room for `n` inliers.
    pub fn with_capacity(n: usize) -> Accum {
        Accum {
            pairs: Vec::with_capacity(n),
            ratios: std::array::from_fn(|_| Vec::with_capacity(n)),
            ..Accum::default()
        }
    }

    /// One depth inlier of `weight` with its observed and rendered colours (sRGB in [0, 1],
    /// and linear light).
    pub fn inlier(
        &mut self,
        weight: f32,
        o: [f32; 3],
        r: [f32; 3],
        ol: [f32; 3],
        rl: [f32; 3],
        w: &ScoreWeights,
    ) {
        if o[0] + o[1] + o[2] > w.dark_sum && r[0] + r[1] + r[2] > w.dark_sum {
            for ch in 0..3 {
                self.ratios[ch].push((ol[ch] + 0.005) / (rl[ch] + 0.005));
            }
        }
        self.pairs.push((weight, o, r, ol, rl));
    }

    /// One depth inlier of `weight` on a model edge that the capture shows to the degree
    /// `seen` ([`super::crop::ColourEdges::seen`]; `None`: below the capture's noise).
    pub fn edge(&mut self, weight: f32, seen: Option<f32>) {
        let Some(a) = seen else {
            return;
        };
        self.out.edges += weight * a;
        self.out.edge_miss += weight * (1.0 - a);
    }

    /// The colour terms, the anchor prior and the score, per `norm` compared pixels.
    pub fn finish(
        self,
        obs: &ObservedCrop,
        sphere: &Sphere,
        w: &ScoreWeights,
        norm: f32,
    ) -> ScoreBreakdown {
        let mut out = self.out;
        let (pairs, mut ratios, samples) = (self.pairs, self.ratios, self.samples);
        // White balance (linear light): per-channel gain, the median ratio over the lit
        // inliers (every pixel one vote: a sum would let a small bright print outvote a dark
        // body), normalised to geometric mean 1 and bounded, so that a wrong pose cannot buy
        // agreement with an extreme tint.
        // A bound of 1 (the joint search's) leaves every gain at 1: no medians to take.
        let bound = w.white_balance_max_gain.max(1.0);
        let mut log_gain = [0.0f32; 3];
        if bound > 1.0 {
            for ch in 0..3 {
                if let Some(m) = crate::stats::median_value(&mut ratios[ch]) {
                    log_gain[ch] = m.ln();
                }
            }
        }
        let mean = (log_gain[0] + log_gain[1] + log_gain[2]) / 3.0;
        let gain = log_gain.map(|g| (g - mean).exp().clamp(1.0 / bound, bound));
        if !pairs.is_empty() {
            // One brightness gain for the hypothesis: the ratio of the summed brightness.
            let (lum_o, lum_r) = pairs
                .iter()
                .fold((0.0f32, 0.0f32), |(a, b), (_, o, r, _, _)| {
                    (a + o[0] + o[1] + o[2], b + r[0] + r[1] + r[2])
                });
            let lum_gain = if lum_r > 0.0 {
                (lum_o / lum_r).clamp(0.5, 2.0)
            } else {
                1.0
            };
            for (weight, o, r, ol, rl) in pairs {
                let (so, sr) = (o[0] + o[1] + o[2], r[0] + r[1] + r[2]);
                let hue = chroma_agreement(
                    ol,
                    [rl[0] * gain[0], rl[1] * gain[1], rl[2] * gain[2]],
                    w.chroma_floor,
                    w.colour_tolerance,
                );
                let brightness = if w.luminance_tolerance > 0.0 {
                    let sr = sr * lum_gain;
                    let rel =
                        (so - sr).abs() / (so.max(sr).max(w.dark_sum) * w.luminance_tolerance);
                    (1.0 - rel).max(0.0)
                } else {
                    1.0
                };
                out.colour += weight * hue * brightness;
                out.colour_miss += weight * (1.0 - hue * brightness);
                out.chroma += weight * hue;
                out.brightness += weight * brightness;
            }
        }
        if let Some(p) = obs.anchor {
            let ray = p.normalize_or_zero();
            let off = sphere.centre - ray * sphere.centre.dot(ray);
            let d = sphere.radius / w.roi_radius_scale.max(1e-6);
            let excess = (off.length() / d.max(1e-6) - w.anchor_tolerance).max(0.0);
            out.anchor_penalty = w.anchor * 100.0 * excess * excess;
        }
        let sum = match w.model {
            ScoreModel::Weighted => {
                w.depth * out.depth + w.colour * out.colour
                    - w.colour_disagreement * out.colour_miss
                    + w.colour_edges * (out.edges - out.edge_miss)
                    - w.free_space * out.free_space
                    - w.silhouette * out.missed
            }
            ScoreModel::Likelihood => {
                let [d, c, m] = likelihood::log_ratio(
                    obs,
                    &samples,
                    gain,
                    sphere.radius,
                    out.missed,
                    &w.likelihood,
                );
                (
                    out.log_ratio_depth,
                    out.log_ratio_colour,
                    out.log_ratio_mask,
                ) = (d, c, m);
                out.log_ratio = d + c + m;
                out.log_ratio
            }
        };
        out.score = sum / norm * 100.0 - out.anchor_penalty;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agree(o: [u8; 3], r: [u8; 3]) -> f32 {
        let o = o.map(|v| v as f32 / 255.0);
        pixel_colour_agreement(o, r, &ScoreWeights::default())
    }

    #[test]
    fn a_glossy_colour_agrees_with_its_render_and_grey_does_not() {
        // A red print under a white highlight (observed) against its matte render: the
        // highlight adds white in linear light, which leaves chroma unchanged.
        assert!(agree([218, 95, 92], [188, 23, 28]) > 0.8);
        // The same render against a plain white back, and a white render against red.
        assert!(agree([219, 221, 222], [188, 23, 28]) < 0.05);
        assert!(agree([218, 95, 92], [200, 200, 205]) < 0.05);
        // Near-greys of other brightness and tint (within the chroma floor) agree partly, far
        // more than grey with a colour; blue meets a darker blue.
        assert!(agree([133, 137, 131], [71, 71, 81]) > 0.3);
        assert!(agree([147, 165, 199], [91, 123, 174]) > 0.7);
        // Red against blue.
        assert_eq!(agree([200, 30, 30], [30, 30, 200]), 0.0);
    }

    /// The chroma agreement summed over the inliers of `parts` (albedo, pixels; observed as
    /// 60 % of the albedo plus 0.15 of additive white light, in linear light), with the white
    /// balance bounded by `max_gain`.
    fn chroma_sum(parts: &[([f32; 3], usize)], max_gain: f32) -> f32 {
        use crate::dataset::DepthImage;
        use crate::geometry::Intrinsics;
        let k = Intrinsics::new(600.0, 600.0, 319.5, 239.5, 640, 480);
        let centre = Vec3::new(0.0, 0.0, 0.3);
        let window = super::super::CropWindow::around(&k, centre, 0.05, 1.2, 60).unwrap();
        let depth = DepthImage {
            width: 640,
            height: 480,
            depth_m: vec![0.3; 640 * 480],
        };
        let rgb = image::RgbImage::new(640, 480);
        let cfg = super::super::CropConfig::default();
        let obs = ObservedCrop::new(&window, &k, &rgb, &depth, None, &cfg).unwrap();
        let w = ScoreWeights {
            white_balance_max_gain: max_gain,
            ..ScoreWeights::default()
        };
        let srgb = |c: [f32; 3]| c.map(|v| v.powf(1.0 / 2.2));
        let mut acc = Accum::with_capacity(1000);
        for &(albedo, n) in parts {
            let seen = albedo.map(|v| 0.6 * v + 0.15);
            for _ in 0..n {
                acc.inlier(1.0, srgb(seen), srgb(albedo), seen, albedo, &w);
            }
        }
        let sphere = Sphere {
            centre,
            radius: 0.05,
        };
        acc.finish(&obs, &sphere, &w, 1.0).chroma
    }

    #[test]
    fn a_saturated_part_lit_with_white_bends_the_white_balance_against_another_colour() {
        // A red lid over a yellow end (the hinged box's colours), 400 and 100 pixels. The
        // additive white raises the red's small channels most, so the ratio white balance
        // tints every render towards cyan, up to its bound: the yellow then disagrees.
        let (red, yellow) = ([0.62, 0.12, 0.10], [0.95, 0.78, 0.10]);
        let yellow_share = |max_gain: f32| {
            (chroma_sum(&[(red, 400), (yellow, 100)], max_gain)
                - chroma_sum(&[(red, 400)], max_gain))
                / 100.0
        };
        let (bounded, none) = (yellow_share(2.0), yellow_share(1.0));
        assert!(
            none > 0.8,
            "yellow's agreement without a white balance: {none:.2}"
        );
        assert!(
            bounded < 0.5 * none,
            "with the gain bounded at 2: {bounded:.2}, none {none:.2}"
        );
    }
}
