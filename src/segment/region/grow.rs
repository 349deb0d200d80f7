//! Region growing at one level: the joining test between neighbouring pixels, the growth of
//! one segment from its first pixel, and the bookkeeping of the pixels a level has taken.

use super::cloud::Cloud;
use super::support::{margin, Support};
use super::{GrowLevel, RegionConfig};
use glam::Vec3;

pub(super) fn color_of(rgb: &image::RgbImage, x: u32, y: u32) -> Vec3 {
    let p = rgb.get_pixel(x, y);
    let (r, g, b) = (p[0] as f32, p[1] as f32, p[2] as f32);
    let sum = r + g + b + 3.0;
    // Chromaticity (lighting-tolerant) and a down-weighted intensity.
    Vec3::new((r + 1.0) / sum, (g + 1.0) / sum, 0.35 * sum / (3.0 * 255.0))
}

/// Where a pixel stands while one level grows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum State {
    Unknown,
    Inside,
    /// In a segment that was tried and not merged.
    Rejected,
}

/// Why a neighbour did not join.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    Joins,
    /// No depth, on the support plane, or a depth jump: another surface.
    Geometry,
    /// Beyond the level's extent from the prompt.
    Extent,
    /// A colour or crease edge on a continuous surface: where another segment may start.
    Appearance,
}

/// The colour tests of one growth: the step between neighbours and the distance to the
/// segment's first pixel.
#[derive(Debug, Clone, Copy)]
pub(super) struct ColourRule {
    pub(super) step: Option<f32>,
    pub(super) distance: Option<f32>,
}

/// One grown segment.
pub(super) struct Segment {
    pub(super) pixels: Vec<usize>,
    /// It ended at edges within the level's extent, below the size limit, and met no
    /// rejected segment.
    pub(super) closed: bool,
}

/// Region growing at one level over the pixels not yet taken.
pub(super) struct Grower<'c, 'a> {
    pub(super) cloud: &'c Cloud<'a>,
    /// This level's memo of the cloud's normals.
    pub(super) normals: Vec<Vec3>,
    pub(super) rgb: &'a image::RgbImage,
    pub(super) support: Option<Support>,
    /// Settings shared by the levels (the noise margin).
    pub(super) config: &'a RegionConfig,
    pub(super) level: &'a GrowLevel,
    /// The level's extent, capped by the object's diameter where it is known.
    pub(super) max_extent_m: f32,
    /// The noise margin is never more than this (a share of the object's size).
    pub(super) margin_cap_m: f32,
    pub(super) seed_point: Vec3,
    pub(super) state: Vec<State>,
    /// Which growth last reached each pixel (so a segment does not revisit its own pixels).
    pub(super) visited: Vec<u32>,
    pub(super) visit_id: u32,
    /// Inclusive bounding box of the claimed pixels: x_min, x_max, y_min, y_max.
    pub(super) bounds: (i64, i64, i64, i64),
}

impl Grower<'_, '_> {
    /// Whether pixel `i` stands above the support by the level's margin.
    fn above_support(&self, i: usize) -> bool {
        match &self.support {
            Some(s) => {
                let p = self.cloud.point(i);
                s.height(p)
                    > margin(
                        self.level.plane_margin_m,
                        s,
                        p.z,
                        self.config,
                        self.margin_cap_m,
                    )
            }
            None => true,
        }
    }

    /// Whether neighbour `j` of region pixel `i` joins a segment seeded with `seed_color`.
    fn step(&mut self, i: usize, j: usize, seed_color: Vec3, colour: ColourRule) -> Step {
        let level = self.level;
        let depth = self.cloud.depth;
        if !self.cloud.valid(j) || !self.above_support(j) {
            return Step::Geometry;
        }
        let z = depth.depth_m[i];
        let step = level.depth_step_m * (z / 0.3).powi(2).max(1.0);
        if (depth.depth_m[j] - z).abs() > step {
            return Step::Geometry;
        }
        if self.cloud.point(j).distance(self.seed_point) > self.max_extent_m {
            return Step::Extent;
        }
        if let Some(max_angle) = level.normal_angle_rad {
            let (a, b) = (
                self.cloud.normal(i, &mut self.normals),
                self.cloud.normal(j, &mut self.normals),
            );
            if a != Vec3::ZERO && b != Vec3::ZERO && a.dot(b) < max_angle.cos() {
                return Step::Appearance;
            }
        }
        let w = self.cloud.width;
        let c = color_of(self.rgb, (j % w) as u32, (j / w) as u32);
        if let Some(max_step) = colour.step {
            let here = color_of(self.rgb, (i % w) as u32, (i / w) as u32);
            if c.distance(here) > max_step {
                return Step::Appearance;
            }
        }
        if let Some(max_dist) = colour.distance {
            if c.distance(seed_color) > max_dist {
                return Step::Appearance;
            }
        }
        Step::Joins
    }

    /// Grows a segment from `seed` over unknown pixels, up to `limit` pixels; returns it and
    /// the unknown neighbours it stopped at on an appearance edge.
    pub(super) fn grow(
        &mut self,
        seed: usize,
        seed_color: Vec3,
        colour: ColourRule,
        limit: Option<usize>,
    ) -> (Segment, Vec<usize>) {
        let (w, h) = (self.cloud.width as i64, self.cloud.height as i64);
        let mut pixels = vec![seed];
        self.visit_id += 1;
        let id = self.visit_id;
        self.visited[seed] = id;
        let mut frontier = Vec::new();
        let mut closed = true;
        let mut k = 0;
        while k < pixels.len() {
            let i = pixels[k];
            k += 1;
            if limit.is_some_and(|l| pixels.len() > l) {
                closed = false;
                break;
            }
            let (x, y) = ((i as i64) % w, (i as i64) / w);
            for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w || ny >= h {
                    // A segment that runs out of the image may go on: not closed.
                    closed = false;
                    continue;
                }
                let j = (ny * w + nx) as usize;
                if self.state[j] == State::Inside || self.visited[j] == id {
                    continue;
                }
                match self.step(i, j, seed_color, colour) {
                    Step::Joins if self.state[j] == State::Rejected => closed = false,
                    Step::Joins => {
                        self.visited[j] = id;
                        pixels.push(j);
                    }
                    Step::Extent => closed = false,
                    Step::Appearance => frontier.push(j),
                    Step::Geometry => {}
                }
            }
        }
        (Segment { pixels, closed }, frontier)
    }

    pub(super) fn claim(&mut self, pixels: &[usize]) {
        let w = self.cloud.width;
        for &i in pixels {
            self.state[i] = State::Inside;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let b = &mut self.bounds;
            *b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    }
}
