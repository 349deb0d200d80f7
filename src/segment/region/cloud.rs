//! Depth as a point cloud for the growing: points, smoothed depth and normals on demand, and
//! the hole-filled copy of the depth that regions grow over.

use crate::dataset::DepthImage;
use crate::geometry::Intrinsics;
use glam::{Vec2, Vec3};

/// A copy of `depth` whose holes take the mean valid reading within `r` pixels, where at least
/// a tenth of the window has one (see [`super::RegionConfig::grow_fill_radius_px`]); `None`
/// when `r` is 0 or there are no holes.
pub(super) fn fill_holes_for_growing(cloud: &Cloud<'_>, r: usize) -> Option<DepthImage> {
    let depth = cloud.depth;
    let Tables { sum, count } = cloud.tables;
    let valid = |z: f32| z > 0.0 && z.is_finite();
    if r == 0 || depth.depth_m.iter().all(|&z| valid(z)) {
        return None;
    }
    let (w, h) = (cloud.width, cloud.height);
    let mut out = depth.clone();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if valid(depth.depth_m[i]) {
                continue;
            }
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let at = |xx: usize, yy: usize| yy * (w + 1) + xx;
            let n = count[at(x1, y1)] + count[at(x0, y0)] - count[at(x0, y1)] - count[at(x1, y0)];
            let area = ((x1 - x0) * (y1 - y0)) as u32;
            if n > 0 && 10 * n >= area {
                let s = sum[at(x1, y1)] + sum[at(x0, y0)] - sum[at(x0, y1)] - sum[at(x1, y0)];
                out.depth_m[i] = (s / n as f64) as f32;
            }
        }
    }
    Some(out)
}

/// Half-size of the window that smooths depth before normals are taken (pixels).
pub(super) const SMOOTH_RADIUS: usize = 3;
/// Normals come from smoothed points this many pixels apart on each side.
const NORMAL_SPAN: usize = 4;

/// Summed-area tables of a depth image's valid readings and of their count, `(w+1)·(h+1)`.
pub(super) struct Tables {
    sum: Vec<f64>,
    count: Vec<u32>,
}

impl Tables {
    pub(super) fn new(depth: &DepthImage) -> Tables {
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
        Tables { sum, count }
    }
}

/// Depth as a point cloud, with points, smoothed depth and normals computed where they are
/// asked for: region growing visits a small part of the image. Read-only, so that the levels
/// grow at once; each keeps its own memo of normals ([`Cloud::normal`]).
pub(super) struct Cloud<'a> {
    pub(super) depth: &'a DepthImage,
    k: &'a Intrinsics,
    pub(super) width: usize,
    pub(super) height: usize,
    tables: &'a Tables,
}

impl<'a> Cloud<'a> {
    /// `tables` must be those of `depth`.
    pub(super) fn new(depth: &'a DepthImage, k: &'a Intrinsics, tables: &'a Tables) -> Self {
        Self {
            depth,
            k,
            width: depth.width as usize,
            height: depth.height as usize,
            tables,
        }
    }

    /// A memo for [`Cloud::normal`]: NaN until computed.
    pub(super) fn normal_memo(&self) -> Vec<Vec3> {
        vec![Vec3::NAN; self.width * self.height]
    }

    pub(super) fn valid(&self, i: usize) -> bool {
        let z = self.depth.depth_m[i];
        z > 0.0 && z.is_finite()
    }

    pub(super) fn point(&self, i: usize) -> Vec3 {
        let (x, y) = (i % self.width, i / self.width);
        self.k
            .unproject(Vec2::new(x as f32, y as f32), self.depth.depth_m[i])
    }

    /// Mean valid depth in the window of radius `SMOOTH_RADIUS` around a valid pixel.
    fn smoothed(&self, i: usize) -> f32 {
        if !self.valid(i) {
            return 0.0;
        }
        let (w, r) = (self.width, SMOOTH_RADIUS);
        let (x, y) = (i % w, i / w);
        let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(self.height));
        let at = |xx: usize, yy: usize| yy * (w + 1) + xx;
        let Tables { sum, count } = self.tables;
        let n = count[at(x1, y1)] + count[at(x0, y0)] - count[at(x0, y1)] - count[at(x1, y0)];
        let s = sum[at(x1, y1)] + sum[at(x0, y0)] - sum[at(x0, y1)] - sum[at(x1, y0)];
        if n > 0 {
            (s / n as f64) as f32
        } else {
            0.0
        }
    }

    /// The surface normal at a pixel (towards the camera), from depth smoothed over a small
    /// window and differences a few pixels apart: per-pixel differences of raw depth are
    /// dominated by sensor noise. Zero where it cannot be had. `memo` (from
    /// [`Cloud::normal_memo`]) keeps what was computed.
    pub(super) fn normal(&self, i: usize, memo: &mut [Vec3]) -> Vec3 {
        let cached = memo[i];
        if !cached.x.is_nan() {
            return cached;
        }
        let (w, s) = (self.width, NORMAL_SPAN);
        let (x, y) = (i % w, i / w);
        let mut n = Vec3::ZERO;
        if self.valid(i) && x >= s && y >= s && x + s < w && y + s < self.height {
            let (l, r, u, d) = (i - s, i + s, i - s * w, i + s * w);
            let z = [l, r, u, d].map(|j| self.smoothed(j));
            if z.iter().all(|&v| v > 0.0) {
                let p = |j: usize, z: f32| {
                    self.k
                        .unproject(Vec2::new((j % w) as f32, (j / w) as f32), z)
                };
                let c = (p(r, z[1]) - p(l, z[0])).cross(p(d, z[3]) - p(u, z[2]));
                if c.length_squared() > 0.0 {
                    n = -c.normalize();
                }
            }
        }
        memo[i] = n;
        n
    }
}
