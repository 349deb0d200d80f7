//! Built-in segmentation: RGB-D region growing from the prompt, at three tolerances.
//!
//! A pixel joins the region when it touches it, its depth continues the neighbour's (a jump
//! bounded by a metric tolerance that grows with z², like the sensor's noise), its surface
//! normal turns by less than an angle, its colour stays near the region's seed colour, and it
//! stands above the dominant support plane (the table). The strictest level stops at colour
//! changes and creases — the rigid part; the loosest keeps only depth continuity and height
//! above the table — the whole object.
//!
//! Files: this one holds the settings and the segmenter (seed choice, the three levels);
//! `support` the support plane, its noise and the foreground above it; `cloud` the depth as
//! points and normals; `grow` the growing of one level; `morph` the masks' closing and hole
//! filling.

mod cloud;
mod grow;
mod morph;
mod support;

pub use support::{foreground, foreground_of, support, support_near, Support};

use super::{Masks, SegmentError, SegmentInput, Segmenter};
use crate::dataset::DepthImage;
use crate::geometry::Intrinsics;
use crate::stats::median_value;
use cloud::{fill_holes_for_growing, Cloud, Tables};
use grow::{color_of, ColourRule, Grower, State};
use morph::close_and_fill_within;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use support::margin;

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
    /// Whether segments beyond the region's colour and crease edges may join it; `None`
    /// grows one segment only.
    #[serde(default)]
    pub merge: Option<SegmentMerge>,
}

/// Merging of the segments next to the grown region. A rigid part is often several colours
/// and surfaces (a cap with a printed band on a neck of another colour, a buckle with knobs)
/// that a strict level stops at; each segment beyond such an edge is grown by the level's own
/// rules from its first pixel, and joins when it ends within the level's extent (a flexible
/// part runs on: a strap, a cable or a pouch body reaches the extent, the image border or
/// another rejected segment) and is not much larger than the seed's region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SegmentMerge {
    /// Largest segment that may join, as a multiple of the seed's region (pixels): a detail
    /// or a neck is smaller than the part the prompt is on, a body it is fixed to is not.
    pub max_area_ratio: f32,
    /// Largest chromaticity + intensity distance of a segment's pixels to its first pixel;
    /// `None` takes the level's. Tighter than the level's: shading changes gradually, so a
    /// neck of nearly the body's colour grown with the level's distance runs into the body
    /// and is rejected, while a segment held to one colour stops at the faint edge between.
    #[serde(default)]
    pub color_distance: Option<f32>,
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
    /// A pixel without depth counts as foreground when most of the pixels with depth within
    /// this radius (pixels) are: dark and shiny surfaces (a black buckle, a glossy housing)
    /// lose a third of their readings on real sensors, and without this the descriptor and
    /// the keypoint's candidates see a speckled part as half table. 0 turns it off.
    pub foreground_fill_radius_px: u32,
    /// Regions grow over a copy of the depth whose holes take the mean valid reading within
    /// this radius (pixels), where at least a tenth of that window has a reading: growth
    /// steps from pixel to pixel, and a glossy face that loses most of its readings would
    /// otherwise stop it at the first hole (a one-pixel mask). Masks keep the filled pixels;
    /// positions are still taken from real readings only. 0 turns it off.
    pub grow_fill_radius_px: u32,
    /// A point is above the support when its height exceeds this many standard deviations of
    /// the depth noise measured on the support (at the point's depth), and the level's
    /// `plane_margin_m`: on a noisy sensor a fixed margin lets the table's own noise through,
    /// and the table then joins the object's masks.
    pub noise_margin_sigmas: f32,
    /// With the object's size known, the support is fitted in a window this many object
    /// diameters across around the prompt, not over the whole image.
    pub support_window_diameters: f32,
    /// With the object's size known, the noise margin is at most this share of its diameter:
    /// where the support is curved (a cushion) its measured spread is large, and a margin
    /// above a tenth of the object would hide the object itself.
    pub max_margin_diameters: f32,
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
                    merge: Some(SegmentMerge {
                        max_area_ratio: 1.0,
                        color_distance: Some(0.04),
                    }),
                },
                GrowLevel {
                    depth_step_m: 0.005,
                    normal_angle_rad: Some(0.8),
                    color_step: Some(0.10),
                    color_distance: None,
                    plane_margin_m: 0.003,
                    max_extent_m: 0.15,
                    merge: None,
                },
                GrowLevel {
                    depth_step_m: 0.006,
                    normal_angle_rad: None,
                    color_step: None,
                    color_distance: None,
                    plane_margin_m: 0.002,
                    max_extent_m: 0.5,
                    merge: None,
                },
            ],
            plane_iterations: 200,
            plane_inlier_m: 0.002,
            seed: 7,
            seed_search_px: 10,
            close_radius_px: 3,
            foreground_fill_radius_px: 4,
            grow_fill_radius_px: 6,
            noise_margin_sigmas: 2.5,
            support_window_diameters: 2.0,
            max_margin_diameters: 0.1,
        }
    }
}

/// RGB-D region growing.
#[derive(Debug, Clone, Default)]
pub struct RegionGrowing {
    pub config: RegionConfig,
    /// The last image's prompt-free work ([`Segmenter::prepare`]).
    prepared: Option<Arc<Prepared>>,
}

impl RegionGrowing {
    pub fn new(config: RegionConfig) -> RegionGrowing {
        RegionGrowing {
            config,
            prepared: None,
        }
    }
}

/// What the growing needs of one depth image before any prompt: its hole-filled copy and that
/// copy's summed-area tables, with the image they were made from (compared bit for bit before
/// they are used again).
struct Prepared {
    depth_bits: Vec<u32>,
    k: Intrinsics,
    fill_radius_px: u32,
    /// `None`: nothing was filled, the growing runs on the depth as it is.
    filled: Option<DepthImage>,
    tables: Tables,
}

impl std::fmt::Debug for Prepared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Prepared({} readings)", self.depth_bits.len())
    }
}

impl Prepared {
    fn new(depth: &DepthImage, k: &Intrinsics, fill_radius_px: u32) -> Prepared {
        let raw = Tables::new(depth);
        let filled = fill_holes_for_growing(&Cloud::new(depth, k, &raw), fill_radius_px as usize);
        let tables = match &filled {
            Some(f) => Tables::new(f),
            None => raw,
        };
        Prepared {
            depth_bits: depth.depth_m.iter().map(|z| z.to_bits()).collect(),
            k: *k,
            fill_radius_px,
            filled,
            tables,
        }
    }

    fn is_for(&self, depth: &DepthImage, k: &Intrinsics, fill_radius_px: u32) -> bool {
        self.fill_radius_px == fill_radius_px
            && self.k == *k
            && self.depth_bits.len() == depth.depth_m.len()
            && self
                .depth_bits
                .iter()
                .zip(&depth.depth_m)
                .all(|(a, z)| *a == z.to_bits())
    }
}

impl Segmenter for RegionGrowing {
    fn name(&self) -> String {
        "builtin-region".into()
    }

    fn prepare(&mut self, depth: &DepthImage, k: &Intrinsics) {
        let r = self.config.grow_fill_radius_px;
        if !self
            .prepared
            .as_ref()
            .is_some_and(|p| p.is_for(depth, k, r))
        {
            self.prepared = Some(Arc::new(Prepared::new(depth, k, r)));
        }
    }

    fn segment(&mut self, input: SegmentInput<'_>) -> Result<Masks, SegmentError> {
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
        self.prepare(depth, k);
        let cfg = &self.config;
        let prepared = self.prepared.as_deref().expect("prepared above");
        let cloud = Cloud::new(
            prepared.filled.as_ref().unwrap_or(depth),
            k,
            &prepared.tables,
        );
        let raw_valid = |i: usize| {
            let z = depth.depth_m[i];
            z > 0.0 && z.is_finite()
        };
        let global = match input.support {
            Some((given, found)) if given == cfg => found,
            _ => support(depth, k, cfg),
        };
        // With the object's size known, the support is the surface around it (a cushion, one
        // level of a desk), provided the prompt stands above it; else the image's dominant one.
        let mut readings = depth.readings_near((px as i64, py as i64), cfg.seed_search_px as i64);
        let prompt_z = median_value(&mut readings);
        let diameter = input.object_diameter_m.filter(|d| *d > 0.0);
        let margin_cap = diameter.map_or(f32::INFINITY, |d| cfg.max_margin_diameters * d);
        let support = match (diameter, prompt_z) {
            (Some(d), Some(z)) => support_near(depth, k, cfg, (px as usize, py as usize), z, d)
                .filter(|s| {
                    let p = k.unproject(input.prompt, z);
                    s.height(p) > margin(0.0, s, z, cfg, f32::INFINITY)
                })
                .or(global),
            _ => global,
        };
        let height = |cloud: &Cloud, i: usize| match &support {
            Some(s) => s.height(cloud.point(i)),
            None => f32::INFINITY,
        };
        // Seed: the pixel nearest the prompt that stands clearly above the support plane (by
        // the strictest level's margin, or the noise's, so that a noisy table reading is
        // never the seed).
        let seed_margin = |z: f32| {
            let level = cfg
                .levels
                .iter()
                .map(|l| l.plane_margin_m)
                .fold(0.0f32, f32::max);
            match &support {
                Some(s) => margin(level, s, z, cfg, margin_cap),
                None => level,
            }
        };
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
                // A real reading: a filled hole is no seed.
                if d < best_d && raw_valid(i) && height(&cloud, i) > seed_margin(depth.depth_m[i]) {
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
        let seed_point = cloud.point(seed);
        let n = (w * h) as usize;
        // The levels grow independently of one another, each from the same seed.
        let grow_level = |level: &GrowLevel| {
            let mut grower = Grower {
                cloud: &cloud,
                normals: cloud.normal_memo(),
                rgb: input.rgb,
                support,
                config: cfg,
                level,
                max_extent_m: diameter.map_or(level.max_extent_m, |d| level.max_extent_m.min(d)),
                margin_cap_m: margin_cap,
                seed_point,
                state: vec![State::Unknown; n],
                visited: vec![0; n],
                visit_id: 0,
                bounds: (i64::MAX, i64::MIN, i64::MAX, i64::MIN),
            };
            let own = ColourRule {
                step: level.color_step,
                distance: level.color_distance,
            };
            let (region, mut frontier) = grower.grow(seed, seed_color, own, None);
            let mut count = region.pixels.len();
            grower.claim(&region.pixels);
            if let Some(merge) = level.merge {
                // Segments across the part's colour or crease edges that close within the
                // level's extent and are not larger than the seed's segment times the ratio
                // are details of the same rigid part (a neck of another colour, a printed
                // band, a knob); one that runs on (a strap, a cable, a pouch body) is not.
                let limit = (merge.max_area_ratio * count as f32).max(0.0) as usize;
                while let Some(j) = frontier.pop() {
                    if grower.state[j] != State::Unknown {
                        continue;
                    }
                    let colour =
                        color_of(input.rgb, (j % w as usize) as u32, (j / w as usize) as u32);
                    let rule = ColourRule {
                        step: level.color_step,
                        distance: merge.color_distance.or(level.color_distance),
                    };
                    let (segment, more) = grower.grow(j, colour, rule, Some(limit));
                    if segment.closed {
                        count += segment.pixels.len();
                        grower.claim(&segment.pixels);
                        frontier.extend(more);
                    } else {
                        for &i in &segment.pixels {
                            grower.state[i] = State::Rejected;
                        }
                    }
                }
            }
            let (x_min, x_max, y_min, y_max) = grower.bounds;
            let mut inside: Vec<bool> = grower.state.iter().map(|s| *s == State::Inside).collect();
            close_and_fill_within(
                &mut inside,
                (w as usize, h as usize),
                (x_min, y_min, x_max, y_max),
                cfg.close_radius_px as usize,
            );
            let mask: Vec<f32> = inside.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
            // A compact region scores higher: the share of its bounding box it fills.
            let box_area = ((x_max - x_min + 1) * (y_max - y_min + 1)).max(1) as f32;
            (mask, count as f32 / box_area)
        };
        let grown: Vec<(Vec<f32>, f32)> = cfg.levels.par_iter().map(grow_level).collect();
        let mut masks: [Vec<f32>; 3] = Default::default();
        let mut scores = [0.0f32; 3];
        for (i, (mask, score)) in grown.into_iter().enumerate() {
            (masks[i], scores[i]) = (mask, score);
        }
        Ok(Masks {
            width: w,
            height: h,
            masks,
            scores,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::DepthImage;
    use crate::geometry::Intrinsics;
    use glam::Vec2;
    use rand::{Rng, SeedableRng};

    /// A tilted table (z = 0.3 + 0.2·x in metres, seen by a 160×120 camera) with a 15 mm
    /// block on it.
    pub(super) fn tilted_table() -> (DepthImage, Intrinsics) {
        let (w, h) = (160u32, 120u32);
        let k = Intrinsics::new(300.0, 300.0, 80.0, 60.0, w, h);
        let mut depth_m = Vec::new();
        for y in 0..h {
            for x in 0..w {
                // Intersect the pixel's ray with the plane z = 0.3 + 0.2·X.
                let ray = k.unproject(Vec2::new(x as f32, y as f32), 1.0);
                let z = 0.3 / (1.0 - 0.2 * ray.x);
                let block = (60..100).contains(&x) && (40..80).contains(&y);
                depth_m.push(if block { z - 0.015 } else { z });
            }
        }
        (
            DepthImage {
                width: w,
                height: h,
                depth_m,
            },
            k,
        )
    }

    /// A 320×240 camera 0.8–1.3 m above a tilted table with a 40 mm box on it, depth with
    /// noise σ = `sigma_1m`·z² that is spatially correlated (constant over `block`² pixels, as
    /// structured light's window matching makes it) and quantised like a Kinect's
    /// disparity (steps of 2.85 mm · z²).
    pub(super) fn far_noisy_table(
        sigma_1m: f32,
        block: u32,
        seed: u64,
    ) -> (DepthImage, Intrinsics, Vec<bool>) {
        let (w, h) = (320u32, 240u32);
        let k = Intrinsics::new(290.0, 290.0, 160.0, 120.0, w, h);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let blocks: Vec<f32> = (0..(w / block + 1) * (h / block + 1))
            .map(|_| {
                // Irwin–Hall: a bell from four uniforms, unit variance.
                let u: f32 = (0..4).map(|_| rng.random::<f32>()).sum();
                (u - 2.0) * 3.0f32.sqrt()
            })
            .collect();
        let mut depth_m = Vec::new();
        let mut truth = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let ray = k.unproject(Vec2::new(x as f32, y as f32), 1.0);
                let z_table = 1.0 / (1.0 + 0.6 * ray.y);
                let on_box = (140..180).contains(&x) && (100..140).contains(&y);
                let z = if on_box { z_table - 0.04 } else { z_table };
                let g = blocks[((y / block) * (w / block + 1) + x / block) as usize];
                let noisy = z + g * sigma_1m * z * z;
                let step = 0.00285 * z * z;
                depth_m.push((noisy / step).round() * step);
                truth.push(on_box);
            }
        }
        let depth = DepthImage {
            width: w,
            height: h,
            depth_m,
        };
        (depth, k, truth)
    }

    #[test]
    fn the_whole_object_mask_does_not_run_over_a_noisy_table() {
        // 6 mm at 1 m in blobs of 5×5 px: with the fixed 2 mm margins 40 % of the table
        // stands "above" itself, in patches that touch, and the loosest level grows over them.
        let (depth, k, truth) = far_noisy_table(0.006, 5, 5);
        let rgb = image::RgbImage::from_pixel(320, 240, image::Rgb([120, 120, 120]));
        let run = |cfg: RegionConfig| {
            RegionGrowing::new(cfg)
                .segment(SegmentInput {
                    rgb: &rgb,
                    depth: Some(&depth),
                    intrinsics: Some(&k),
                    prompt: Vec2::new(160.0, 120.0),
                    object_diameter_m: None,
                    support: None,
                })
                .unwrap()
        };
        let area = |m: &[f32]| m.iter().filter(|v| **v > 0.5).count();
        let box_px = truth.iter().filter(|t| **t).count();
        let masks = run(RegionConfig::default());
        for (level, m) in masks.masks.iter().enumerate() {
            let inside = m
                .iter()
                .zip(&truth)
                .filter(|(v, t)| **v > 0.5 && **t)
                .count();
            // The strict level stops at creases, which noise draws on the box's top too.
            let floor = if level == 0 {
                box_px / 2
            } else {
                box_px * 9 / 10
            };
            assert!(
                area(m) < box_px * 3 / 2 && inside > floor,
                "level {level}: {} px, {inside} of the box's {box_px}",
                area(m)
            );
        }
        // The same growth with the noise left out of the margins is what the test guards.
        let fixed = run(RegionConfig {
            noise_margin_sigmas: 0.0,
            ..Default::default()
        });
        assert!(
            area(&fixed.masks[2]) > box_px * 3 / 2,
            "{}",
            area(&fixed.masks[2])
        );
    }

    #[test]
    fn a_closed_segment_of_another_colour_joins_the_part() {
        let (depth, k) = tilted_table();
        // The block's right half is another colour (a cap on a neck); the table is grey.
        let mut rgb = image::RgbImage::from_pixel(160, 120, image::Rgb([120, 120, 120]));
        for y in 40..80 {
            for x in 60..100 {
                let c = if x < 80 { [200, 40, 40] } else { [40, 40, 200] };
                rgb.put_pixel(x, y, image::Rgb(c));
            }
        }
        let segment = |cfg: RegionConfig| {
            let masks = RegionGrowing::new(cfg)
                .segment(SegmentInput {
                    rgb: &rgb,
                    depth: Some(&depth),
                    intrinsics: Some(&k),
                    object_diameter_m: None,
                    prompt: Vec2::new(70.0, 60.0),
                    support: None,
                })
                .unwrap();
            masks.masks[0].iter().filter(|&&m| m > 0.5).count()
        };
        assert_eq!(segment(RegionConfig::default()), 40 * 40);
        let mut single = RegionConfig::default();
        single.levels[0].merge = None;
        assert_eq!(
            segment(single),
            20 * 40,
            "without merging it stops at the colour edge"
        );
    }

    #[test]
    fn a_glossy_part_that_lost_most_of_its_readings_still_grows_whole() {
        let (mut depth, k) = tilted_table();
        // A highlight patch around the prompt keeps one reading in seven, as a glossy face
        // does under a structured-light sensor; the prompt pixel itself has none.
        for y in 46..74 {
            for x in 66..94 {
                if (x * 3 + y * 5) % 7 != 0 {
                    depth.depth_m[y * 160 + x] = 0.0;
                }
            }
        }
        depth.depth_m[60 * 160 + 80] = 0.0;
        let rgb = image::RgbImage::from_pixel(160, 120, image::Rgb([120, 120, 120]));
        let input = SegmentInput {
            rgb: &rgb,
            depth: Some(&depth),
            intrinsics: Some(&k),
            object_diameter_m: None,
            prompt: Vec2::new(80.0, 60.0),
            support: None,
        };
        let masks = RegionGrowing::default().segment(input).unwrap();
        let area = masks.masks[0].iter().filter(|&&m| m > 0.5).count();
        assert_eq!(area, 40 * 40);
        // Without the fill the region stops at the first hole.
        let mut seg = RegionGrowing::default();
        seg.config.grow_fill_radius_px = 0;
        let masks = seg.segment(input).unwrap();
        let area = masks.masks[0].iter().filter(|&&m| m > 0.5).count();
        assert!(area < 40 * 40 / 2, "{area}");
    }

    #[test]
    fn prepared_depth_is_not_reused_for_another_image() {
        // The glossy block above with its holes, then the same scene with its readings back:
        // one segmenter prepares the first and segments the second; its masks are those of a
        // fresh segmenter, and preparing the second image again changes nothing.
        let (full, k) = tilted_table();
        let mut holed = full.clone();
        for y in 46..74 {
            for x in 66..94 {
                if (x * 3 + y * 5) % 7 != 0 {
                    holed.depth_m[y * 160 + x] = 0.0;
                }
            }
        }
        let rgb = image::RgbImage::from_pixel(160, 120, image::Rgb([120, 120, 120]));
        let input = |depth| SegmentInput {
            rgb: &rgb,
            depth: Some(depth),
            intrinsics: Some(&k),
            object_diameter_m: None,
            prompt: Vec2::new(80.0, 60.0),
            support: None,
        };
        let fresh = |depth| RegionGrowing::default().segment(input(depth)).unwrap();
        let mut seg = RegionGrowing::new(RegionConfig {
            grow_fill_radius_px: 0,
            ..RegionConfig::default()
        });
        seg.prepare(&holed, &k);
        let stale = seg.segment(input(&holed)).unwrap();
        let area = |m: &Masks| m.masks[0].iter().filter(|&&v| v > 0.5).count();
        assert!(area(&stale) < 40 * 40 / 2, "no fill: {}", area(&stale));
        // The fill radius is part of what was prepared.
        seg.config.grow_fill_radius_px = RegionConfig::default().grow_fill_radius_px;
        assert_eq!(
            seg.segment(input(&holed)).unwrap().masks,
            fresh(&holed).masks
        );
        seg.prepare(&holed, &k);
        let on_full = seg.segment(input(&full)).unwrap();
        assert_eq!(on_full.masks, fresh(&full).masks);
        assert_eq!(area(&on_full), 40 * 40);
    }

    #[test]
    fn part_level_stops_at_the_block_edge() {
        let (depth, k) = tilted_table();
        let rgb = image::RgbImage::from_pixel(160, 120, image::Rgb([120, 120, 120]));
        let masks = RegionGrowing::default()
            .segment(SegmentInput {
                rgb: &rgb,
                depth: Some(&depth),
                intrinsics: Some(&k),
                object_diameter_m: None,
                prompt: Vec2::new(80.0, 60.0),
                support: None,
            })
            .unwrap();
        let area = masks.masks[0].iter().filter(|&&m| m > 0.5).count();
        assert_eq!(area, 40 * 40);
    }
}
