//! The support surface the objects stand on (RANSAC plane, least-squares refit), the depth
//! noise measured on it, the height margins made of that noise, and the foreground above it.

use super::cloud::SMOOTH_RADIUS;
use super::morph::fill_depth_holes;
use super::RegionConfig;
use crate::dataset::DepthImage;
use crate::geometry::Intrinsics;
use crate::stats::median_value;
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};

/// A plane `n · x = d` with unit normal.
#[derive(Debug, Clone, Copy)]
struct Plane {
    normal: Vec3,
    offset: f32,
}

/// The surface the objects stand on, and the depth noise measured on it.
#[derive(Debug, Clone, Copy)]
pub struct Support {
    plane: Plane,
    /// Standard deviation of one depth reading at 1 m (metres); σ(z) = this · z², the growth
    /// of structured-light and stereo noise. Measured per image as the robust spread
    /// (1.4826·MAD) of the plane's residuals divided by z².
    pub sigma_at_1m_m: f32,
    /// The same for the mean of the readings within [`SMOOTH_RADIUS`]: the part of the noise
    /// that is correlated over patches. Noise independent per pixel averages away here; that
    /// of structured light does not, and it is what makes a noisy table stand "above" itself
    /// in connected patches the growth runs over.
    pub correlated_sigma_at_1m_m: f32,
}

impl Support {
    /// Signed distance of a camera-frame point above the surface (metres; the camera's side
    /// is positive).
    pub fn height(&self, p: Vec3) -> f32 {
        self.plane.normal.dot(p) - self.plane.offset
    }

    /// The noise of one reading at depth `z` (metres).
    pub fn sigma(&self, z: f32) -> f32 {
        self.sigma_at_1m_m * z * z
    }

    /// The correlated noise at depth `z` (metres): what the height margins are made of.
    pub fn correlated_sigma(&self, z: f32) -> f32 {
        self.correlated_sigma_at_1m_m * z * z
    }
}

/// Every n-th valid pixel takes part in the plane fit (a prime, so rows do not alias).
const PLANE_SAMPLE_STRIDE: usize = 37;
/// RANSAC scores each hypothesis on this many of the sampled points (spread evenly); the
/// winner is then refitted to its inliers among all of them. A plane that holds most of the
/// image is found as surely on a few hundred points, at a fraction of the cost.
const PLANE_SCORE_POINTS: usize = 400;
/// Points sampled from a window around an object for its local support.
const LOCAL_SAMPLE_POINTS: usize = 3000;

/// The valid depth pixels in the window [x0, x1) × [y0, y1), about `target` of them, as
/// camera-frame points: each reading, and the mean of the readings within
/// [`SMOOTH_RADIUS`] at the same pixel.
fn plane_sample(
    depth: &DepthImage,
    k: &Intrinsics,
    (x0, y0, x1, y1): (usize, usize, usize, usize),
    target: usize,
) -> Vec<(Vec3, Vec3)> {
    let w = depth.width as usize;
    let area = (x1.saturating_sub(x0)) * (y1.saturating_sub(y0));
    let stride = (area / target.max(1)).max(1);
    // A prime-like stride over the window's pixels in raster order, so rows do not alias.
    let stride = if stride > 1 && stride.is_multiple_of(2) {
        stride + 1
    } else {
        stride
    };
    (0..area)
        .step_by(stride)
        .map(|j| (x0 + j % (x1 - x0), y0 + j / (x1 - x0)))
        .filter_map(|(x, y)| {
            let z = depth.depth_m[y * w + x];
            if !(z > 0.0 && z.is_finite()) {
                return None;
            }
            let h = depth.height as usize;
            let (mut sum, mut n) = (0.0f32, 0u32);
            for yy in y.saturating_sub(SMOOTH_RADIUS)..(y + SMOOTH_RADIUS + 1).min(h) {
                for xx in x.saturating_sub(SMOOTH_RADIUS)..(x + SMOOTH_RADIUS + 1).min(w) {
                    let v = depth.depth_m[yy * w + xx];
                    if v > 0.0 && v.is_finite() {
                        sum += v;
                        n += 1;
                    }
                }
            }
            let uv = Vec2::new(x as f32, y as f32);
            Some((k.unproject(uv, z), k.unproject(uv, sum / n as f32)))
        })
        .collect()
}

/// The inlier band of a point at depth `z` for a noise of `sigma_1m` at 1 m: `sigmas`
/// standard deviations, never narrower than `floor_m` scaled like the noise from 0.3 m.
fn band(z: f32, sigma_1m: Option<f32>, sigmas: f32, floor_m: f32) -> f32 {
    let floor = floor_m * (z / 0.3).powi(2).max(1.0);
    match sigma_1m {
        Some(s) => (sigmas * s * z * z).max(floor_m),
        None => floor,
    }
}

/// Robust noise at 1 m of the points within the band of a plane: 1.4826·MAD of residual/z²,
/// re-estimated with the band it implies until it settles.
fn residual_noise(points: &[Vec3], plane: Plane, cfg: &RegionConfig) -> Option<f32> {
    let mut sigma: Option<f32> = None;
    for _ in 0..4 {
        let mut e: Vec<f32> = points
            .iter()
            .filter_map(|p| {
                let r = plane.normal.dot(*p) - plane.offset;
                (r.abs() < band(p.z, sigma, 3.0, cfg.plane_inlier_m)).then(|| r / (p.z * p.z))
            })
            .collect();
        if e.len() < 30 {
            return sigma;
        }
        let Some(med) = median_value(&mut e) else {
            return sigma;
        };
        let mut dev: Vec<f32> = e.iter().map(|v| (v - med).abs()).collect();
        // A band of 3σ holds 99.7 % of a normal distribution: the MAD of the truncated
        // residuals is 0.6745σ within 1 %.
        sigma = median_value(&mut dev).map(|mad| 1.4826 * mad);
    }
    sigma
}

/// The support surface among `sample` by RANSAC (deterministic), refitted by least squares to
/// its inliers, with the noise measured on it. A hypothesis is scored by its inliers less the
/// points clearly below it: nothing is seen through a surface that objects stand on, so a box
/// lid or a shelf among the points is not taken for the table.
fn fit_support(pairs: &[(Vec3, Vec3)], cfg: &RegionConfig) -> Option<Support> {
    if pairs.len() < 50 {
        return None;
    }
    let sample: Vec<Vec3> = pairs.iter().map(|p| p.0).collect();
    let smoothed: Vec<Vec3> = pairs.iter().map(|p| p.1).collect();
    let sample = &sample[..];
    let score_stride = sample.len().div_ceil(PLANE_SCORE_POINTS).max(1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut best: Option<(i64, Plane)> = None;
    for _ in 0..cfg.plane_iterations {
        let a = sample[rng.random_range(0..sample.len())];
        let b = sample[rng.random_range(0..sample.len())];
        let c = sample[rng.random_range(0..sample.len())];
        let n = (b - a).cross(c - a);
        if n.length_squared() < 1e-12 {
            continue;
        }
        let mut n = n.normalize();
        if n.dot(a) > 0.0 {
            // Towards the camera (the origin), so that "below" is the far side.
            n = -n;
        }
        let plane = Plane {
            normal: n,
            offset: n.dot(a),
        };
        let mut score = 0i64;
        for p in sample.iter().step_by(score_stride) {
            let r = plane.normal.dot(*p) - plane.offset;
            let inlier = band(p.z, None, 1.0, cfg.plane_inlier_m);
            if r.abs() < inlier {
                score += 1;
            } else if r < -3.0 * inlier {
                score -= 1;
            }
        }
        if best.map(|(k, _)| score > k).unwrap_or(true) {
            best = Some((score, plane));
        }
    }
    let (_, mut plane) = best?;
    let mut sigma = None;
    // Refit to the inliers, measure the noise, and refit to the band the noise implies.
    for _ in 0..2 {
        let inliers: Vec<Vec3> = sample
            .iter()
            .copied()
            .filter(|p| {
                (plane.normal.dot(*p) - plane.offset).abs()
                    < band(p.z, sigma, 2.5, cfg.plane_inlier_m)
            })
            .collect();
        plane = refit(&inliers, plane.normal).unwrap_or(plane);
        sigma = residual_noise(sample, plane, cfg).or(sigma);
    }
    // Orient the normal towards the camera so that "above the table" is positive.
    if plane.offset > 0.0 {
        plane.normal = -plane.normal;
        plane.offset = -plane.offset;
    }
    let correlated = residual_noise(&smoothed, plane, cfg);
    Some(Support {
        plane,
        sigma_at_1m_m: sigma.unwrap_or(0.0),
        correlated_sigma_at_1m_m: correlated.or(sigma).unwrap_or(0.0),
    })
}

/// The dominant support surface of the whole image.
pub fn support(depth: &DepthImage, k: &Intrinsics, cfg: &RegionConfig) -> Option<Support> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let sample = plane_sample(depth, k, (0, 0, w, h), (w * h) / PLANE_SAMPLE_STRIDE);
    fit_support(&sample, cfg)
}

/// The support surface around an object of diameter `diameter_m` whose point is seen at
/// pixel `at` and depth `z`: fitted in a window of [`RegionConfig::support_window_diameters`]
/// diameters, where the object covers a small share; a curved cushion or a desk of two
/// levels is planar there. `None` when the window has too few readings.
pub fn support_near(
    depth: &DepthImage,
    k: &Intrinsics,
    cfg: &RegionConfig,
    at: (usize, usize),
    z: f32,
    diameter_m: f32,
) -> Option<Support> {
    let r =
        (0.5 * cfg.support_window_diameters * diameter_m * 0.5 * (k.fx + k.fy) / z).ceil() as usize;
    let (w, h) = (depth.width as usize, depth.height as usize);
    let window = (
        at.0.saturating_sub(r),
        at.1.saturating_sub(r),
        (at.0 + r + 1).min(w),
        (at.1 + r + 1).min(h),
    );
    fit_support(&plane_sample(depth, k, window, LOCAL_SAMPLE_POINTS), cfg)
}

/// Least-squares plane through points: the normal is the direction of least spread of their
/// covariance, found by inverse iteration (the power method on the inverse covariance)
/// started from the hypothesis's normal, which is already close.
fn refit(points: &[Vec3], initial: Vec3) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(glam::DVec3::ZERO, |acc, p| acc + p.as_dvec3())
        / n;
    let mut cov = glam::DMat3::ZERO;
    for p in points {
        let d = p.as_dvec3() - mean;
        cov += glam::DMat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    // Shift by a small multiple of the trace so the inverse exists for an exact plane.
    let shift = 1e-9 * (cov.x_axis.x + cov.y_axis.y + cov.z_axis.z + 1e-12);
    let m = cov + glam::DMat3::from_diagonal(glam::DVec3::splat(shift));
    if m.determinant().abs() < 1e-300 {
        return None;
    }
    let inv = m.inverse();
    let mut v = initial.as_dvec3();
    for _ in 0..8 {
        v = (inv * v).normalize();
    }
    if !v.is_finite() {
        return None;
    }
    let normal = v.as_vec3();
    Some(Plane {
        normal,
        offset: normal.dot(mean.as_vec3()),
    })
}

/// The height margin at depth `z`: the level's fixed margin, or the measured noise's where
/// that is larger, held to `cap_m` (see [`RegionConfig::max_margin_diameters`]).
pub(super) fn margin(
    level_margin_m: f32,
    support: &Support,
    z: f32,
    cfg: &RegionConfig,
    cap_m: f32,
) -> f32 {
    level_margin_m.max((cfg.noise_margin_sigmas * support.correlated_sigma(z)).min(cap_m))
}

/// Pixels standing above the dominant support plane by the loosest level's margin (or the
/// measured noise's, see [`RegionConfig::noise_margin_sigmas`]), with pixels that have no
/// depth taking the majority vote of the readings around them (see
/// [`RegionConfig::foreground_fill_radius_px`]); `None` when no plane is found (then nothing
/// is excluded).
pub fn foreground(depth: &DepthImage, k: &Intrinsics, cfg: &RegionConfig) -> Option<Vec<bool>> {
    let support = support(depth, k, cfg)?;
    Some(foreground_of(depth, k, cfg, &support))
}

/// [`foreground`] above a given support.
pub fn foreground_of(
    depth: &DepthImage,
    k: &Intrinsics,
    cfg: &RegionConfig,
    support: &Support,
) -> Vec<bool> {
    let level_margin = cfg
        .levels
        .iter()
        .map(|l| l.plane_margin_m)
        .fold(f32::INFINITY, f32::min);
    let (w, h) = (depth.width as usize, depth.height as usize);
    let valid: Vec<bool> = depth
        .depth_m
        .iter()
        .map(|&z| z > 0.0 && z.is_finite())
        .collect();
    let mut fg: Vec<bool> = depth
        .depth_m
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            valid[i]
                && support.height(k.unproject(Vec2::new((i % w) as f32, (i / w) as f32), z))
                    > margin(level_margin, support, z, cfg, f32::INFINITY)
        })
        .collect();
    fill_depth_holes(
        &mut fg,
        &valid,
        (w, h),
        cfg.foreground_fill_radius_px as usize,
    );
    fg
}

#[cfg(test)]
mod tests {
    use super::super::tests::{far_noisy_table, tilted_table};
    use super::*;

    #[test]
    fn support_plane_is_the_table_exactly() {
        let (depth, k) = tilted_table();
        let support = support(&depth, &k, &RegionConfig::default()).unwrap();
        assert!(support.sigma_at_1m_m < 1e-4, "exact depth has no noise");
        let plane = support.plane;
        // z − 0.2·x = 0.3 ⇒ normal ∝ (0.2, 0, −1) towards the camera, offset −0.3/|n|.
        let n = Vec3::new(0.2, 0.0, -1.0).normalize();
        assert!(plane.normal.distance(n) < 1e-4, "{:?}", plane.normal);
        assert!(
            (plane.offset - (-0.3 * n.z.abs())).abs() < 1e-5,
            "{}",
            plane.offset
        );
        let fg = foreground(&depth, &k, &RegionConfig::default()).unwrap();
        assert_eq!(fg.iter().filter(|&&f| f).count(), 40 * 40);
    }

    #[test]
    fn depth_noise_is_measured_on_the_support() {
        for sigma in [0.002f32, 0.004, 0.008] {
            let (depth, k, _) = far_noisy_table(sigma, 3, 3);
            let s = support(&depth, &k, &RegionConfig::default()).unwrap();
            // Quantisation adds (step²/12), about 0.8 mm at 1 m.
            let expected = (sigma * sigma + 0.00285f32.powi(2) / 12.0).sqrt();
            assert!(
                (s.sigma_at_1m_m - expected).abs() < 0.2 * expected,
                "injected {sigma} (with quantisation {expected}), measured {}",
                s.sigma_at_1m_m
            );
        }
    }

    #[test]
    fn depth_holes_on_the_part_are_foreground() {
        let (mut depth, k) = tilted_table();
        // Every third pixel of the block has no reading, as on a dark surface.
        for y in 40..80 {
            for x in (60 + y % 3..100).step_by(3) {
                depth.depth_m[y * 160 + x] = 0.0;
            }
        }
        let fg = foreground(&depth, &k, &RegionConfig::default()).unwrap();
        // Inside the block every pixel is foreground; at its rim a missing reading takes the
        // majority of a window that is half table, and the table stays background.
        let inner = (44..76)
            .flat_map(|y| (64..96).map(move |x| y * 160 + x))
            .filter(|&i| fg[i])
            .count();
        assert_eq!(inner, 32 * 32);
        let outside = (0..160 * 120)
            .filter(|&i| {
                fg[i] && !((60..100).contains(&(i % 160)) && (40..80).contains(&(i / 160)))
            })
            .count();
        assert_eq!(outside, 0);
    }
}
