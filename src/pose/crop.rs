//! Crop windows (PartPose III-E): a square window around the projection of the ROI position p
//! that encloses a sphere of `scale · d` at p's depth, resampled to a fixed size with its own
//! intrinsics, and the observation (colour, depth, points, normals, object mask) in it.
//!
//! Renders for scoring and refinement use the window's intrinsics, so a render pixel and an
//! observation pixel of the same index look along the same ray.

use super::likelihood::CropStats;
use super::PoseError;
use crate::dataset::DepthImage;
use crate::geometry::Intrinsics;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Window sizes and the observation's normal estimation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CropConfig {
    /// The window encloses a sphere of this many ROI diameters (PartPose: 1.2).
    pub scale: f32,
    /// Side of the window (pixels) for the coarse scoring of all hypotheses.
    pub coarse_px: u32,
    /// Side of the window (pixels) for refinement and rescoring.
    pub fine_px: u32,
    /// Neighbours farther apart in depth than this do not make a normal (depth edges).
    pub normal_max_jump_m: f32,
}

impl Default for CropConfig {
    fn default() -> Self {
        Self {
            scale: 1.2,
            coarse_px: 64,
            fine_px: 96,
            normal_max_jump_m: 0.01,
        }
    }
}

impl CropConfig {
    /// The side a crop needs to hold every sensor pixel of a window `side_px` sensor pixels
    /// wide (at least `MIN_NATIVE_PX`, so that small far windows still have neighbours for
    /// normals and shifts).
    pub fn native_px(&self, side_px: f32) -> u32 {
        (side_px.ceil() as u32).max(MIN_NATIVE_PX)
    }
}

/// The smallest crop the native-resolution rule gives: 32 px (a 3 × 3 normal window and the
/// shift steps keep room).
const MIN_NATIVE_PX: u32 = 32;

/// A square crop window of the full image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CropWindow {
    /// The window's own intrinsics (`size × size`).
    pub intrinsics: Intrinsics,
    /// Projection of p in the full image (pixels).
    pub centre_uv: Vec2,
    /// Side of the window in full-image pixels.
    pub side_px: f32,
}

impl CropWindow {
    /// The window around p (camera frame) enclosing a sphere of diameter `scale · diameter_m`.
    pub fn around(
        k: &Intrinsics,
        p_camera: Vec3,
        diameter_m: f32,
        scale: f32,
        size: u32,
    ) -> Result<CropWindow, PoseError> {
        let behind = || PoseError::BehindCamera {
            p_mm: (p_camera * 1000.0).to_array(),
        };
        if p_camera.z.is_nan() || p_camera.z <= 1e-4 {
            return Err(behind());
        }
        let centre_uv = k.project(p_camera).ok_or_else(behind)?;
        let side_px = (scale * diameter_m * k.fx.max(k.fy) / p_camera.z).max(1.0);
        Ok(CropWindow {
            intrinsics: k.square_window(centre_uv, side_px, size),
            centre_uv,
            side_px,
        })
    }

    /// The same window at another resolution.
    pub fn resized(&self, k_full: &Intrinsics, size: u32) -> CropWindow {
        CropWindow {
            intrinsics: k_full.square_window(self.centre_uv, self.side_px, size),
            ..*self
        }
    }

    pub fn size(&self) -> u32 {
        self.intrinsics.width
    }
}

/// The observation resampled into a window (nearest neighbour, so depth never blends across
/// an edge). Pixels are row-major, `size²` of them.
#[derive(Debug, Clone)]
pub struct ObservedCrop {
    pub window: CropWindow,
    /// Metres, 0 = no reading (or outside the image).
    pub depth_m: Vec<f32>,
    /// Camera-frame points of the source pixels (exact, not re-projected); zero where no depth.
    pub points: Vec<Vec3>,
    /// Unit normals facing the camera; zero where none could be estimated.
    pub normals: Vec<Vec3>,
    /// Linear-in-file colour in [0, 1].
    pub rgb: Vec<[f32; 3]>,
    /// The same colour decoded to linear light (sRGB transfer undone), for the colour score.
    pub rgb_linear: Vec<[f32; 3]>,
    /// The observed object mask (whatever the caller passed), false when none.
    pub mask: Vec<bool>,
    pub valid: usize,
    /// Observed object pixels (mask and depth) within the anchor sphere: the silhouette term
    /// asks every hypothesis to cover these. The region is fixed by the observation, not by the
    /// hypothesis, so a hypothesis cannot escape the term by sliding its ROI elsewhere.
    pub anchored: Vec<bool>,
    /// How many pixels `anchored` marks.
    pub anchored_count: usize,
    /// The anchor (perception's p, camera frame); `None` until [`ObservedCrop::anchor_at`].
    pub anchor: Option<Vec3>,
    /// Source pixels between neighbouring crop pixels (at least 1): the baseline of the normals
    /// and of the likelihood's noise measurement.
    pub source_step: usize,
    /// Noise, depth range and colour statistics for the likelihood score, measured on first use
    /// ([`ObservedCrop::stats`]): the weighted score never needs them.
    stats: std::sync::OnceLock<CropStats>,
    /// The observed colour edges ([`ObservedCrop::colour_edges`]), worked out on first use.
    edges: std::sync::OnceLock<ColourEdges>,
}

/// How different two linear colours are, independent of a common brightness factor (a face's
/// shading): |a − b| / (|a| + |b| + 0.02), in [0, 1). The same colour under shading s is
/// |1 − s| / (1 + s) apart (0.11 at s = 0.8); white against red 0.52, white against black 0.9.
/// The 0.02 keeps dark pixels' noise from reading as contrast.
pub fn colour_contrast(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let len = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    len(d) / (len(a) + len(b) + 0.02)
}

/// A crop's colour edges: per pixel the strongest contrast within a pixel, and the contrast the
/// crop's noise alone shows.
#[derive(Debug, Clone, PartialEq)]
pub struct ColourEdges {
    pub strength: Vec<f32>,
    pub floor: f32,
}

impl ColourEdges {
    /// How much of a model edge of contrast `model` the capture shows at pixel `j`, in [0, 1]:
    /// the observed contrast above the noise floor, full at half the model's contrast (a print
    /// border is blurred and lit differently). `None` when half the model's contrast does not
    /// rise above the floor: the capture cannot show that edge either way.
    pub fn seen(&self, j: usize, model: f32) -> Option<f32> {
        let full = 0.5 * model - self.floor;
        (full > 0.0).then(|| ((self.strength[j] - self.floor) / full).clamp(0.0, 1.0))
    }
}

impl ObservedCrop {
    /// Resamples `rgb`, `depth` and an optional full-image `mask` into `window`.
    pub fn new(
        window: &CropWindow,
        k_full: &Intrinsics,
        rgb: &image::RgbImage,
        depth: &DepthImage,
        mask: Option<&[bool]>,
        cfg: &CropConfig,
    ) -> Result<ObservedCrop, PoseError> {
        if depth.width != k_full.width
            || depth.height != k_full.height
            || rgb.width() != k_full.width
            || rgb.height() != k_full.height
        {
            return Err(PoseError::SizeMismatch {
                got_w: depth.width,
                got_h: depth.height,
                want_w: k_full.width,
                want_h: k_full.height,
            });
        }
        let kw = &window.intrinsics;
        let n = kw.width as usize;
        let (fw, fh) = (k_full.width as i64, k_full.height as i64);
        let mut depth_m = vec![0.0f32; n * n];
        let mut points = vec![Vec3::ZERO; n * n];
        let mut colours = vec![[0.0f32; 3]; n * n];
        let mut linear = vec![[0.0f32; 3]; n * n];
        let lut = crate::mesh::srgb_byte_to_linear();
        let mut mask_out = vec![false; n * n];
        let mut valid = 0;
        let mask = mask.filter(|m| m.len() == (fw * fh) as usize);
        for y in 0..n {
            for x in 0..n {
                let ray = kw.ray(Vec2::new(x as f32, y as f32));
                let uv = Vec2::new(k_full.fx * ray.x + k_full.cx, k_full.fy * ray.y + k_full.cy);
                let (u, v) = (uv.x.round() as i64, uv.y.round() as i64);
                if u < 0 || v < 0 || u >= fw || v >= fh {
                    continue;
                }
                let src = (v * fw + u) as usize;
                let i = y * n + x;
                let px = rgb.get_pixel(u as u32, v as u32).0;
                colours[i] = [
                    px[0] as f32 / 255.0,
                    px[1] as f32 / 255.0,
                    px[2] as f32 / 255.0,
                ];
                linear[i] = [
                    lut[px[0] as usize],
                    lut[px[1] as usize],
                    lut[px[2] as usize],
                ];
                if let Some(m) = mask {
                    mask_out[i] = m[src];
                }
                let z = depth.depth_m[src];
                if z > 0.0 && z.is_finite() {
                    depth_m[i] = z;
                    points[i] = k_full.unproject(Vec2::new(u as f32, v as f32), z);
                    valid += 1;
                }
            }
        }
        if valid == 0 {
            return Err(PoseError::NoObservedDepth { pixels: n * n });
        }
        // Neighbours one source pixel apart at least, so an upsampled window still has a baseline.
        let step = ((kw.width as f32 / window.side_px).round() as usize).max(1);
        let normals = normals_of(&points, &depth_m, n, step, cfg.normal_max_jump_m);
        Ok(ObservedCrop {
            source_step: step,
            stats: std::sync::OnceLock::new(),
            edges: std::sync::OnceLock::new(),
            window: *window,
            depth_m,
            points,
            normals,
            rgb: colours,
            rgb_linear: linear,
            anchored: vec![false; n * n],
            anchored_count: 0,
            anchor: None,
            mask: mask_out,
            valid,
        })
    }
}

impl ObservedCrop {
    /// The crop's noise, depth range and colour statistics (measured once).
    pub fn stats(&self) -> &CropStats {
        self.stats.get_or_init(|| {
            let n = self.window.intrinsics.width as usize;
            CropStats::measure(&self.depth_m, &self.rgb_linear, n, self.source_step)
        })
    }

    /// Per crop pixel, the strongest colour edge within one pixel of it: the largest
    /// [`colour_contrast`] between the two neighbours either side of a pixel (left and right, or
    /// above and below, two pixels apart), taken over the pixel's 3 × 3 neighbourhood, since a
    /// capture's print edge is blurred over a pixel or two and a pose is off by about one.
    /// Pixels without a colour (outside the image) have none. Worked out once per crop, with
    /// the crop's noise floor: the median over the crop (most pixels lie on no edge, so the
    /// median is what the sensor's colour noise alone reads as contrast).
    pub fn colour_edges(&self) -> &ColourEdges {
        self.edges.get_or_init(|| {
            let n = self.window.intrinsics.width as usize;
            let c = &self.rgb_linear;
            let mut raw = vec![0.0f32; n * n];
            for y in 0..n {
                for x in 0..n {
                    let mut e = 0.0f32;
                    if x > 0 && x + 1 < n {
                        e = e.max(colour_contrast(c[y * n + x - 1], c[y * n + x + 1]));
                    }
                    if y > 0 && y + 1 < n {
                        e = e.max(colour_contrast(c[(y - 1) * n + x], c[(y + 1) * n + x]));
                    }
                    raw[y * n + x] = e;
                }
            }
            let mut out = vec![0.0f32; n * n];
            for y in 0..n {
                for x in 0..n {
                    let mut e = 0.0f32;
                    for yy in y.saturating_sub(1)..(y + 2).min(n) {
                        for xx in x.saturating_sub(1)..(x + 2).min(n) {
                            e = e.max(raw[yy * n + xx]);
                        }
                    }
                    out[y * n + x] = e;
                }
            }
            let mut sorted = out.clone();
            let floor = crate::stats::median_value(&mut sorted).unwrap_or(0.0);
            ColourEdges {
                strength: out,
                floor,
            }
        })
    }

    /// Marks the observed object pixels within `radius_m` of `centre` (camera frame). A mask
    /// pixel without a depth reading (a sensor hole on a shiny or dark part) is placed at the
    /// centre's depth: holes are part of the object the hypotheses must cover, or a hypothesis
    /// slides off a part with holes onto the table, where every pixel has depth to agree with.
    pub fn anchor_at(&mut self, centre: Vec3, radius_m: f32) {
        self.anchor = Some(centre);
        let r2 = radius_m * radius_m;
        let k = self.window.intrinsics;
        let n = k.width as usize;
        for (j, a) in self.anchored.iter_mut().enumerate() {
            let q = if self.depth_m[j] > 0.0 {
                self.points[j]
            } else {
                k.unproject(Vec2::new((j % n) as f32, (j / n) as f32), centre.z)
            };
            *a = self.mask[j] && q.distance_squared(centre) <= r2;
        }
        self.anchored_count = self.anchored.iter().filter(|a| **a).count();
    }
}

/// Normals of a row-major `n × n` point image by central differences `step` pixels apart,
/// facing the camera; zero where a neighbour is missing or across a depth jump.
pub fn normals_of(
    points: &[Vec3],
    depth_m: &[f32],
    n: usize,
    step: usize,
    max_jump_m: f32,
) -> Vec<Vec3> {
    let mut out = vec![Vec3::ZERO; n * n];
    for y in step..n.saturating_sub(step) {
        for x in step..n.saturating_sub(step) {
            let i = y * n + x;
            let z = depth_m[i];
            if z <= 0.0 {
                continue;
            }
            let l = i - step;
            let r = i + step;
            let u = i - step * n;
            let d = i + step * n;
            let near = |j: usize| depth_m[j] > 0.0 && (depth_m[j] - z).abs() < max_jump_m;
            if !(near(l) && near(r) && near(u) && near(d)) {
                continue;
            }
            let nrm = (points[r] - points[l]).cross(points[d] - points[u]);
            let len = nrm.length();
            if len < 1e-12 {
                continue;
            }
            let nrm = nrm / len;
            out[i] = if nrm.dot(points[i]) > 0.0 { -nrm } else { nrm };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_encloses_the_sphere_and_resamples_a_plane() {
        let k = Intrinsics::new(600.0, 600.0, 319.5, 239.5, 640, 480);
        let p = Vec3::new(0.0, 0.0, 0.3);
        // A 50 mm ROI at 0.3 m: 1.2 · 0.05 · 600 / 0.3 = 120 px.
        let w = CropWindow::around(&k, p, 0.05, 1.2, 60).unwrap();
        assert!((w.side_px - 120.0).abs() < 1e-3);
        assert!((w.intrinsics.fx - 300.0).abs() < 1e-3);
        // p projects onto the window's centre.
        let c = w.intrinsics.project(p).unwrap();
        assert!((c - Vec2::splat(29.5)).length() < 1e-3, "{c}");
        // A fronto-parallel plane at 0.3 m: every pixel valid, normals (0, 0, −1).
        let depth = DepthImage {
            width: 640,
            height: 480,
            depth_m: vec![0.3; 640 * 480],
        };
        let rgb = image::RgbImage::from_pixel(640, 480, image::Rgb([255, 0, 51]));
        let obs = ObservedCrop::new(&w, &k, &rgb, &depth, None, &CropConfig::default()).unwrap();
        assert_eq!(obs.valid, 3600);
        assert!((obs.normals[30 * 60 + 30] - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-4);
        assert_eq!(obs.rgb[0], [1.0, 0.0, 0.2]);
        assert!((obs.points[30 * 60 + 30].z - 0.3).abs() < 1e-6);
        let behind = CropWindow::around(&k, Vec3::new(0.0, 0.0, -0.1), 0.05, 1.2, 60);
        assert!(matches!(behind, Err(PoseError::BehindCamera { .. })));
    }

    #[test]
    fn anchored_pixels_include_the_masks_sensor_holes() {
        let k = Intrinsics::new(600.0, 600.0, 319.5, 239.5, 640, 480);
        let p = Vec3::new(0.0, 0.0, 0.3);
        let w = CropWindow::around(&k, p, 0.05, 1.2, 60).unwrap();
        let mut depth = DepthImage {
            width: 640,
            height: 480,
            depth_m: vec![0.3; 640 * 480],
        };
        // The object mask: a 40 px square around p, its left half without readings.
        let mut mask = vec![false; 640 * 480];
        for v in 220..260 {
            for u in 300..340 {
                mask[v * 640 + u] = true;
                if u < 320 {
                    depth.depth_m[v * 640 + u] = 0.0;
                }
            }
        }
        let rgb = image::RgbImage::new(640, 480);
        let cfg = CropConfig::default();
        let mut obs = ObservedCrop::new(&w, &k, &rgb, &depth, Some(&mask), &cfg).unwrap();
        obs.anchor_at(p, 0.06);
        let anchored = obs.anchored.iter().filter(|a| **a).count();
        let masked = obs.mask.iter().filter(|m| **m).count();
        // The window is 120 source px at 60 px: the 40 px square is 20 × 20 crop pixels.
        assert_eq!(masked, 400);
        assert_eq!(anchored, 400);
        // A hole far outside the sphere is not anchored.
        obs.anchor_at(p + Vec3::new(0.05, 0.0, 0.0), 0.01);
        assert_eq!(obs.anchored.iter().filter(|a| **a).count(), 0);
    }

    #[test]
    fn colour_contrast_ignores_shading_and_sees_a_print() {
        let white = [0.8, 0.8, 0.8];
        // The same white 20 % darker (shading): 0.2 / 1.8.
        assert!((colour_contrast(white, [0.64, 0.64, 0.64]) - 0.111).abs() < 0.01);
        // White against red, and against black (0.02 floor in the denominator).
        assert!((colour_contrast([1.0, 1.0, 1.0], [1.0, 0.0, 0.0]) - 0.518).abs() < 0.01);
        assert!(colour_contrast(white, [0.02, 0.02, 0.02]) > 0.85);
        assert_eq!(colour_contrast(white, white), 0.0);
    }

    #[test]
    fn observed_colour_edges_lie_along_a_print_border_and_nowhere_else() {
        let k = Intrinsics::new(600.0, 600.0, 319.5, 239.5, 640, 480);
        let p = Vec3::new(0.0, 0.0, 0.3);
        // 60 px of crop over 120 source px: two source pixels per crop pixel.
        let w = CropWindow::around(&k, p, 0.05, 1.2, 60).unwrap();
        let depth = DepthImage {
            width: 640,
            height: 480,
            depth_m: vec![0.3; 640 * 480],
        };
        // White left of source column 320, red from it on: crop column 30 is the first red.
        let rgb = image::RgbImage::from_fn(640, 480, |u, _| {
            if u < 320 {
                image::Rgb([230, 230, 230])
            } else {
                image::Rgb([200, 20, 20])
            }
        });
        let obs = ObservedCrop::new(&w, &k, &rgb, &depth, None, &CropConfig::default()).unwrap();
        let first_red = (0..60).find(|&x| obs.rgb[30 * 60 + x][1] < 0.5).unwrap();
        let edges = obs.colour_edges();
        assert!(edges.floor < 0.01, "noise-free crop: floor {}", edges.floor);
        for x in 0..60 {
            let e = edges.strength[30 * 60 + x];
            // The raw contrast is at the two columns either side of the border; the 3 × 3
            // maximum widens that by one column each way.
            if x + 2 >= first_red && x <= first_red + 1 {
                assert!(e > 0.4, "column {x} (first red {first_red}): {e}");
            } else {
                assert!(e < 0.01, "column {x} (first red {first_red}): {e}");
            }
        }
    }
}
