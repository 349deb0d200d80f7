//! The generalisation suite's data (`partpose synth --variants K --seed S`): K new instances
//! per category, each drawn from a parametric family with wide ranges ([`draw_variant`]), and
//! captures the demo lacks — several rest poses (every stable face, upside down, leaning on the
//! flexible part), same-category clutter, occluders, the flexible part across the rigid part,
//! several and coloured lights, dim and glossy scenes, three sensor models and three depth
//! scales in different scenes of one set, cameras 0.3–1.2 m away, and plain, tiled and
//! object-coloured tables.
//!
//! Protocol (docs/generalisation.md): seeds below 1000 are development data, seeds from 1000
//! up are for reporting only. Same seed, same bytes.
//!
//! Besides the BOP layout this writes `models/rigid_parts.json` (each instance's rigid-part
//! box in the mesh frame, mm), `models/variants.json` (every drawn parameter),
//! `models/formats/obj_XXXXXX.{ply,obj,glb}` (each mesh in all three formats; `models/` itself
//! holds one format per instance, in turn, so a run loads all three), per scene
//! `scene_variant.json` (sensor, depth scale, rest pose, lighting, table, clutter) and
//! `scene_gt_info.json` (BOP's visible fractions, plus the rigid part's).

use super::objects::{
    self, Bump, CarabinerSpec, Category, Deformation, DemoObject, Design, HousingSpec, LineSpec,
    PlateSpec, PouchSpec, Print, Prongs, Rest, RigidShape, PART_RIGID,
};
use super::scene::{self, ExtraMesh, Light, Material, Scene, SceneExtras, SrgbEncoder, TableStyle};
use super::{
    ensure_dir, for_each_view, look_at, render_view_with, stream_seed, write_json,
    write_reference_view, write_scene_files, write_view, CameraConfig, DepthNoiseConfig, Progress,
    RgbNoiseConfig, SynthConfig, SynthError, SynthSummary, ViewSpec,
};
use crate::dataset::bop;
use crate::dataset::{ModelInfo, Split};
use crate::geometry::Pose;
use crate::mesh::{diameter_of, write_glb, write_obj, write_ply, Mesh};
use glam::{Mat3, Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f32::consts::{FRAC_PI_2, TAU};
use std::path::Path;
use std::sync::atomic::AtomicUsize;
use std::sync::Mutex;

/// First seed of the reporting range: nothing may be tuned on seeds from here up.
pub const FIRST_REPORTING_SEED: u64 = 1000;

const PURPOSE_DESIGN: u64 = 11;
const PURPOSE_PATTERN: u64 = 12;
const PURPOSE_VIEW: u64 = 13;
const PURPOSE_CLUTTER: u64 = 14;

/// A camera and its sensor noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorModel {
    pub name: String,
    pub camera: CameraConfig,
    pub depth_noise: DepthNoiseConfig,
    pub rgb_noise: RgbNoiseConfig,
}

/// The variant sets' numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VariantConfig {
    /// Instances per category.
    pub per_category: u32,
    pub train_patterns: u32,
    pub train_views: u32,
    pub test_patterns: u32,
    pub test_views: u32,
    /// Each scene takes one of these sensors and one of the depth scales.
    pub sensors: Vec<SensorModel>,
    pub depth_scales: Vec<f32>,
    /// Camera distance range (log-uniform) …
    pub distance_m: [f32; 2],
    /// … shortened so that the rigid part's longest side still spans this many pixels.
    pub min_part_px: f32,
    pub elevation_deg: [f32; 2],
    /// The aim point moves up to this fraction of the half image width off the rigid part.
    pub aim_offset: f32,
    /// Probability of leaning the rigid part on its flexible part.
    pub lean_prob: f32,
    /// Probability that a cable or strap crosses over its rigid part.
    pub crossing_prob: f32,
    /// Probability of an occluder standing next to the rigid part.
    pub occluder_prob: f32,
    /// Inclusive range of other instances of the same category in a scene.
    pub same_category_distractors: [u32; 2],
}

fn realsense() -> SensorModel {
    SensorModel {
        name: "realsense_640x480".into(),
        camera: CameraConfig {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 320.5,
            cy: 240.2,
            depth_scale: 0.1,
        },
        // The sensor models of the variant sets predate the demo model's calibration against
        // real frames and keep their own numbers, so that the suite's documented figures
        // stay reproducible.
        depth_noise: DepthNoiseConfig::uncalibrated(),
        rgb_noise: RgbNoiseConfig {
            sigma_8bit: 2.0,
            ..RgbNoiseConfig::default()
        },
    }
}

fn hd720() -> SensorModel {
    SensorModel {
        name: "stereo_1280x720".into(),
        camera: CameraConfig {
            width: 1280,
            height: 720,
            fx: 900.0,
            fy: 900.0,
            cx: 639.5,
            cy: 359.5,
            depth_scale: 0.1,
        },
        // A wider-baseline stereo head: less axial noise, same hole mechanisms.
        depth_noise: DepthNoiseConfig {
            sigma_at_1m_m: 0.008,
            ..DepthNoiseConfig::uncalibrated()
        },
        rgb_noise: RgbNoiseConfig {
            sigma_8bit: 3.0,
            gain_jitter: 0.06,
            vignetting: 0.3,
        },
    }
}

/// Time-of-flight, wide field of view (Kinect v2 / Azure Kinect WFOV-like): lower axial noise
/// (the model keeps its σ ∝ z² form, with a third of the stereo coefficient), no stereo shadow,
/// flying pixels removed at edges, weak return on dark surfaces, 0.25 m minimum range.
fn kinect_wide() -> SensorModel {
    SensorModel {
        name: "tof_wide_512x424".into(),
        camera: CameraConfig {
            width: 512,
            height: 424,
            fx: 365.5,
            fy: 365.5,
            cx: 257.3,
            cy: 205.1,
            depth_scale: 0.1,
        },
        depth_noise: DepthNoiseConfig {
            sigma_at_1m_m: 0.0035,
            disparity_step_px: 0.0,
            edge_jump_rel: 0.015,
            edge_hole_prob: 0.9,
            stereo_shadow: false,
            dark_luminance: 0.03,
            dark_hole_prob: 0.7,
            specular_threshold: 0.4,
            specular_hole_prob: 0.5,
            grazing_cos: 0.2,
            dropout_prob: 0.006,
            min_range_m: 0.25,
            max_range_m: 4.5,
        },
        rgb_noise: RgbNoiseConfig {
            sigma_8bit: 2.5,
            gain_jitter: 0.08,
            vignetting: 0.35,
        },
    }
}

impl Default for VariantConfig {
    fn default() -> Self {
        VariantConfig {
            per_category: 10,
            train_patterns: 3,
            train_views: 6,
            test_patterns: 4,
            test_views: 6,
            sensors: vec![realsense(), hd720(), kinect_wide()],
            depth_scales: vec![0.1, 1.0, 0.05],
            distance_m: [0.3, 1.2],
            min_part_px: 28.0,
            elevation_deg: [25.0, 80.0],
            aim_offset: 0.3,
            lean_prob: 0.25,
            crossing_prob: 0.3,
            occluder_prob: 0.5,
            same_category_distractors: [1, 2],
        }
    }
}

impl VariantConfig {
    pub(super) fn validate(&self) -> Result<(), SynthError> {
        let bad = |field: &str, reason: &str| {
            Err(SynthError::Config {
                field: format!("variants.{field}"),
                reason: reason.to_string(),
            })
        };
        if self.per_category == 0 {
            return bad("per_category", "must be at least 1");
        }
        if self.sensors.is_empty() || self.depth_scales.is_empty() {
            return bad("sensors/depth_scales", "need at least one");
        }
        if self
            .depth_scales
            .iter()
            .any(|s| !(s.is_finite() && *s > 0.0))
        {
            return bad("depth_scales", "must be positive");
        }
        for (f, [lo, hi]) in [
            ("distance_m", self.distance_m),
            ("elevation_deg", self.elevation_deg),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
                return bad(f, "must be a range [low, high] with 0 < low < high");
            }
        }
        if self.train_views == 0 || self.test_views == 0 {
            return bad("train_views/test_views", "must be at least 1");
        }
        Ok(())
    }

    fn patterns(&self, split: Split) -> (u32, u32) {
        match split {
            Split::Train => (self.train_patterns, self.train_views),
            Split::Test => (self.test_patterns, self.test_views),
        }
    }
}

/// One drawn instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub obj_id: u32,
    pub category: Category,
    /// housing, pouch, buckle, clip, tag or carabiner.
    pub family: String,
    pub design: Design,
    /// Cable or strap: the largest initial turn (rad) and curvature (1/m) of its random
    /// shapes; a stiff strap has small ones.
    pub line_limits: Option<[f32; 2]>,
    /// The format of `models/obj_XXXXXX.*`: ply, obj or glb.
    pub format: String,
}

/// Categories in id order: instance ids are `category_index · K + k + 1`.
pub const CATEGORIES: [Category; 3] = [
    Category::CableAttached,
    Category::PouchDrink,
    Category::StringLike,
];

const FORMATS: [&str; 3] = ["ply", "obj", "glb"];

// ---------------------------------------------------------------------------------------------
// Colours

fn hsv(h: f32, s: f32, v: f32) -> Vec3 {
    let h = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    Vec3::new(r, g, b) + Vec3::splat(v - c)
}

/// A product colour: white, black, grey or a random hue (saturated or pastel).
fn product_colour(rng: &mut impl Rng) -> Vec3 {
    match rng.random_range(0..6u32) {
        0 => Vec3::splat(rng.random_range(0.88..0.96)),
        1 => Vec3::splat(rng.random_range(0.05..0.14)),
        2 => Vec3::splat(rng.random_range(0.35..0.7)),
        _ => hsv(
            rng.random(),
            rng.random_range(0.3..0.95),
            rng.random_range(0.35..0.95),
        ),
    }
}

/// A print colour that contrasts with `base` (luminance at least 0.25 apart, or another hue).
fn print_colour(base: Vec3, rng: &mut impl Rng) -> Vec3 {
    let luma = |c: Vec3| c.dot(Vec3::new(0.2126, 0.7152, 0.0722));
    for _ in 0..16 {
        let c = product_colour(rng);
        if (luma(c) - luma(base)).abs() > 0.25 || c.distance(base) > 0.5 {
            return c;
        }
    }
    if luma(base) > 0.5 {
        Vec3::splat(0.1)
    } else {
        Vec3::splat(0.92)
    }
}

fn range(rng: &mut impl Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

fn sign(rng: &mut impl Rng) -> f32 {
    if rng.random_bool(0.5) {
        1.0
    } else {
        -1.0
    }
}

/// Prints on a box of half size `half`: plain, near-symmetric (centred labels and one small
/// off-centre mark) or random (bands, labels, text, logos at random places and colours).
fn draw_prints(half: Vec3, base: Vec3, top_faces: &[usize], rng: &mut impl Rng) -> Vec<Print> {
    let mut prints = Vec::new();
    let face_half = |face: usize| {
        let a = face / 2;
        Vec2::new(half[(a + 1) % 3], half[(a + 2) % 3])
    };
    match rng.random_range(0..10u32) {
        // Plain single colour.
        0 | 1 => {}
        // Near-symmetric: a centred label and text, and one small mark off-centre.
        2 | 3 => {
            let face = top_faces[0];
            let fh = face_half(face);
            let c = print_colour(base, rng);
            prints.push(Print::Label {
                face,
                centre: Vec2::ZERO,
                half: fh * range(rng, 0.4, 0.75),
                colour: c,
                text: rng.random_bool(0.5),
            });
            prints.push(Print::Disc {
                face,
                centre: fh
                    * Vec2::new(
                        range(rng, 0.55, 0.8) * sign(rng),
                        range(rng, 0.5, 0.8) * sign(rng),
                    ),
                radius: fh.min_element() * range(rng, 0.08, 0.16),
                colour: print_colour(base, rng),
            });
        }
        _ => {
            let n = rng.random_range(1..=4u32);
            for _ in 0..n {
                let colour = print_colour(base, rng);
                let face = if rng.random_bool(0.7) {
                    top_faces[rng.random_range(0..top_faces.len())]
                } else {
                    rng.random_range(0..6usize)
                };
                let fh = face_half(face);
                let centre = fh * Vec2::new(range(rng, -0.6, 0.6), range(rng, -0.6, 0.6));
                prints.push(match rng.random_range(0..5u32) {
                    0 => {
                        let axis = rng.random_range(0..2usize);
                        Print::Band {
                            axis,
                            at: half[axis] * range(rng, -0.7, 0.7),
                            half_width: half[axis] * range(rng, 0.08, 0.25),
                            colour,
                        }
                    }
                    1 | 2 => Print::Label {
                        face,
                        centre,
                        half: fh * Vec2::new(range(rng, 0.15, 0.4), range(rng, 0.12, 0.35)),
                        colour,
                        text: rng.random_bool(0.5),
                    },
                    3 => Print::Disc {
                        face,
                        centre,
                        radius: fh.min_element() * range(rng, 0.1, 0.3),
                        colour,
                    },
                    _ => Print::Wedge {
                        face,
                        centre,
                        size: fh.min_element() * range(rng, 0.15, 0.35),
                        colour,
                    },
                });
            }
        }
    }
    prints
}

// ---------------------------------------------------------------------------------------------
// Families

fn draw_housing(rng: &mut impl Rng) -> (RigidShape, LineSpec, [f32; 2]) {
    let l = range(rng, 0.025, 0.12);
    let w = range(rng, 0.02, l);
    let h = range(rng, 0.02, w.min(0.07));
    let half = Vec3::new(l, w, h) * 0.5;
    let colour = product_colour(rng);
    let gauge = range(rng, 0.0015, 0.004);
    let housing = HousingSpec {
        half,
        edge_radius: if rng.random_bool(0.35) {
            0.0008
        } else {
            range(rng, 0.002, 0.35 * half.z.max(0.003))
        },
        colour,
        prints: draw_prints(half, colour, &[5, 3, 1], rng),
        prongs: match rng.random_range(0..3u32) {
            0 => Prongs::None,
            1 => Prongs::Blades {
                polarised: rng.random_bool(0.5),
            },
            _ => Prongs::Pins,
        },
        exit_yz: if rng.random_bool(0.5) {
            Vec2::new(range(rng, -0.5, 0.5), range(rng, -0.4, 0.4))
        } else {
            Vec2::ZERO
        },
        relief: Vec3::new(
            gauge * range(rng, 1.5, 2.2),
            gauge * 1.15,
            range(rng, 0.008, 0.02),
        ),
        relief_colour: if rng.random_bool(0.6) {
            colour
        } else {
            product_colour(rng)
        },
    };
    let cable = product_colour(rng);
    let line = LineSpec {
        length: range(rng, 0.25, 0.6),
        half_width: gauge,
        half_height: gauge,
        round: true,
        colour: cable,
        stripe: cable,
        end_colour: product_colour(rng),
    };
    (
        RigidShape::Housing(housing),
        line,
        [1.3, range(rng, 10.0, 25.0)],
    )
}

fn draw_pouch(rng: &mut impl Rng) -> PouchSpec {
    let cap_radius = range(rng, 0.0075, 0.02);
    let spout_radius = (cap_radius * range(rng, 0.5, 0.7)).max(0.005);
    let has_spout = rng.random_bool(0.75);
    let white_on_white = rng.random_bool(0.2);
    let white = |rng: &mut dyn rand::RngCore| {
        let g = rng.random_range(0.9..0.97f32);
        Vec3::new(g, g, g * rng.random_range(0.97..1.0f32))
    };
    let cap_colour = if white_on_white {
        white(rng)
    } else {
        product_colour(rng)
    };
    let body_base = if white_on_white {
        white(rng)
    } else {
        product_colour(rng)
    };
    PouchSpec {
        body_length: range(rng, 0.09, 0.2),
        body_width: range(rng, 0.065, 0.14),
        body_thickness: range(rng, 0.014, 0.035),
        cap_radius,
        cap_length: range(rng, 0.012, 0.03),
        cap_ridges: if rng.random_bool(0.4) {
            0
        } else {
            rng.random_range(12..=40)
        },
        spout_radius,
        spout_length: if has_spout {
            range(rng, 0.006, 0.016)
        } else {
            0.0
        },
        flange: has_spout && rng.random_bool(0.6),
        tab: rng.random_bool(0.5),
        fitment_half: Vec3::new(
            (spout_radius + 0.003).max(range(rng, 0.01, 0.016)),
            range(rng, 0.005, 0.008),
            range(rng, 0.0035, 0.006),
        ),
        cap_colour,
        cap_band: if white_on_white {
            white(rng)
        } else {
            print_colour(cap_colour, rng)
        },
        cap_dot: print_colour(cap_colour, rng),
        spout_colour: if rng.random_bool(0.5) {
            white(rng)
        } else {
            product_colour(rng)
        },
        body_base,
        body_band: if white_on_white {
            white(rng)
        } else {
            print_colour(body_base, rng)
        },
        body_logo: print_colour(body_base, rng),
        body_back: white(rng),
        cap_flat: rng.random_bool(0.25),
    }
}

fn draw_string_like(rng: &mut impl Rng) -> (String, RigidShape, LineSpec, [f32; 2]) {
    let kind = ["buckle", "clip", "tag", "carabiner"][rng.random_range(0..4usize)];
    let colour = product_colour(rng);
    let accent = print_colour(colour, rng);
    let rigid = match kind {
        "carabiner" => {
            let length = range(rng, 0.045, 0.1);
            let a = range(rng, 0.1, 0.7);
            RigidShape::Carabiner(CarabinerSpec {
                length,
                width: length * range(rng, 0.45, 0.62),
                rod_radius: range(rng, 0.0022, 0.005),
                colour,
                gate_colour: Vec3::splat(range(rng, 0.6, 0.8)),
                sleeve: Vec2::new(a, a + range(rng, 0.08, 0.2)),
                sleeve_colour: accent,
            })
        }
        _ => {
            let half = match kind {
                "buckle" => Vec3::new(
                    range(rng, 0.012, 0.03),
                    range(rng, 0.01, 0.028),
                    range(rng, 0.003, 0.008),
                ),
                "clip" => Vec3::new(
                    range(rng, 0.015, 0.035),
                    range(rng, 0.006, 0.013),
                    range(rng, 0.002, 0.0045),
                ),
                _ => Vec3::new(
                    range(rng, 0.02, 0.045),
                    range(rng, 0.014, 0.03),
                    range(rng, 0.0012, 0.0025),
                ),
            };
            let mut prints = draw_prints(half, colour, &[5], rng);
            let mut bumps = Vec::new();
            match kind {
                "buckle" => {
                    // The mouth the male part enters, and a release tab on one side.
                    prints.push(Print::Label {
                        face: 1,
                        centre: Vec2::ZERO,
                        half: Vec2::new(0.7 * half.y, 0.5 * half.z),
                        colour: Vec3::splat(0.04),
                        text: false,
                    });
                    let side = sign(rng);
                    bumps.push(Bump {
                        centre: Vec3::new(
                            half.x * range(rng, -0.3, 0.5),
                            side * (half.y + 0.002),
                            0.0,
                        ),
                        half: Vec3::new(0.005, 0.003, 0.7 * half.z),
                        colour: accent,
                    });
                }
                "clip" => {
                    // A spring lever on top towards one end.
                    bumps.push(Bump {
                        centre: Vec3::new(half.x * 0.45, 0.0, half.z + 0.0012),
                        half: Vec3::new(0.35 * half.x, 0.6 * half.y, 0.0012),
                        colour: if rng.random_bool(0.5) {
                            accent
                        } else {
                            colour * 0.8
                        },
                    });
                }
                _ => {
                    // A punched slot near the bar and a header band.
                    prints.push(Print::Band {
                        axis: 0,
                        at: half.x * range(rng, 0.6, 0.85),
                        half_width: half.x * range(rng, 0.08, 0.2),
                        colour: accent,
                    });
                }
            }
            RigidShape::Plate(PlateSpec {
                kind: kind.to_string(),
                half,
                edge_radius: range(rng, 0.0008, 0.9 * half.z),
                colour,
                bottom_colour: if rng.random_bool(0.5) {
                    colour
                } else {
                    product_colour(rng)
                },
                prints,
                bumps,
                bar_colour: if rng.random_bool(0.5) {
                    colour
                } else {
                    Vec3::splat(range(rng, 0.55, 0.8))
                },
            })
        }
    };
    let strap = product_colour(rng);
    let half_width = range(rng, 0.004, 0.015);
    let stiffness = range(rng, 0.0, 1.0);
    let line = LineSpec {
        length: range(rng, 0.25, 0.5),
        half_width,
        half_height: range(rng, 0.0005, 0.0015),
        round: false,
        colour: strap,
        stripe: if rng.random_bool(0.5) {
            strap
        } else {
            print_colour(strap, rng)
        },
        end_colour: strap * 0.8,
    };
    (
        kind.to_string(),
        rigid,
        line,
        [1.2 - 0.7 * stiffness, 14.0 - 10.0 * stiffness],
    )
}

/// Instance `index` of `category` in the set of seed `seed`.
pub fn draw_variant(seed: u64, category: Category, index: u32, obj_id: u32) -> Variant {
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(
        seed,
        &[PURPOSE_DESIGN, category as u64, index as u64],
    ));
    let (family, design, line_limits) = match category {
        Category::PouchDrink => (
            "pouch".to_string(),
            Design::Pouch(draw_pouch(&mut rng)),
            None,
        ),
        Category::CableAttached => {
            let (rigid, line, limits) = draw_housing(&mut rng);
            (
                "housing".to_string(),
                Design::Line { rigid, line },
                Some(limits),
            )
        }
        Category::StringLike => {
            let (family, rigid, line, limits) = draw_string_like(&mut rng);
            (family, Design::Line { rigid, line }, Some(limits))
        }
    };
    Variant {
        obj_id,
        category,
        family,
        design,
        line_limits,
        format: FORMATS[(obj_id as usize - 1) % 3].to_string(),
    }
}

/// The instances of a set: `K` per category, ids `1..=3K`.
pub fn variants(seed: u64, per_category: u32) -> Vec<Variant> {
    let mut out = Vec::new();
    for (c, cat) in CATEGORIES.iter().enumerate() {
        for k in 0..per_category {
            out.push(draw_variant(seed, *cat, k, c as u32 * per_category + k + 1));
        }
    }
    out
}

impl Variant {
    pub fn scanned(&self) -> DemoObject {
        objects::build_design(
            self.obj_id,
            &self.design,
            &Deformation::scanned(self.category),
            &Rest::SCANNED,
        )
    }
}

// ---------------------------------------------------------------------------------------------
// Rest poses

/// The rigid part's stable faces: rotations about the flexible part's exit axis by multiples
/// of 90° (180° is upside down) whose height stays within 1.5× the width it stands on. Pouches
/// lie on their front or back only.
pub fn stable_faces(obj: &DemoObject) -> Vec<(String, Mat3)> {
    let axis = obj.exit_dir.normalize_or(Vec3::X);
    let half = obj.rigid_half_size;
    let mut out = Vec::new();
    for k in 0..4 {
        let name = ["bottom", "side_a", "upside_down", "side_b"][k];
        let r = Mat3::from_axis_angle(axis, k as f32 * FRAC_PI_2);
        if obj.category == Category::PouchDrink && k % 2 == 1 {
            continue;
        }
        let abs = Mat3::from_cols(r.x_axis.abs(), r.y_axis.abs(), r.z_axis.abs());
        let h = abs * half;
        let across = if axis.x.abs() > axis.y.abs() {
            h.y
        } else {
            h.x
        };
        if k % 2 == 0 || h.z <= 1.5 * across {
            out.push((name.to_string(), r));
        }
    }
    out
}

/// A lean: a tilt about the horizontal axis across the exit direction.
fn lean(obj: &DemoObject, face: Mat3, angle: f32) -> Mat3 {
    let exit = face * obj.exit_dir;
    let across = Vec3::Z.cross(exit).normalize_or(Vec3::Y);
    Mat3::from_axis_angle(across, angle) * face
}

// ---------------------------------------------------------------------------------------------
// Scenes

/// What one variant scene is, recorded in `scene_variant.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneVariant {
    pub obj_id: u32,
    pub sensor: String,
    pub depth_scale: f32,
    pub rest: String,
    pub lean_rad: f32,
    pub crossing: bool,
    pub occluder: bool,
    pub same_category_distractors: u32,
    pub lighting: Vec<String>,
    pub table: String,
}

struct VariantPattern {
    world_from_object: Pose,
    scene: Scene,
    views: Vec<ViewSpec>,
    sensor: SensorModel,
    record: SceneVariant,
}

fn occluder_mesh(rng: &mut impl Rng, height: f32) -> (Mesh, f32) {
    use super::builder::{Frame, MeshBuilder};
    let mut b = MeshBuilder::new();
    let colour = product_colour(rng);
    let size = range(rng, 0.03, 0.07);
    if rng.random_bool(0.5) {
        let half = Vec3::new(size * 0.5, size * range(rng, 0.2, 0.5), height * 0.5);
        b.rounded_box(
            Frame::at(Vec3::new(0.0, 0.0, half.z)),
            half,
            0.002,
            0.006,
            |_, _| colour,
        );
        let (m, _) = b.finish();
        (m, Vec2::new(half.x, half.y).length())
    } else {
        let r = size * 0.4;
        let prof = [
            (0.0, 0.0),
            (r, 0.0),
            (r, 0.0),
            (r, height),
            (r, height),
            (0.0, height),
        ];
        b.lathe(Frame::at(Vec3::ZERO), prof.len(), 32, |i, _| {
            (prof[i].0, prof[i].1, colour)
        });
        let (m, _) = b.finish();
        (m, r)
    }
}

/// Another instance of the category as clutter: drawn fresh (not in the set), with a short
/// flexible part, centred on the z axis and resting on z = 0.
fn clutter_instance(seed: u64, category: Category, k: u64, rng: &mut impl Rng) -> (Mesh, f32) {
    let mut v = draw_variant(seed ^ 0x5eed_c1a5, category, 10_000 + k as u32, 1);
    if let Design::Line { line, .. } = &mut v.design {
        line.length = line.length.min(0.1);
    }
    let d = objects::random_deformation_design(
        &v.design,
        &Rest::SCANNED,
        v.line_limits.map(|l| (l[0], l[1])),
        rng,
    );
    let obj = objects::build_design(1, &v.design, &d, &Rest::SCANNED);
    let b = obj.mesh.bounds();
    let c = b.center();
    let mut mesh = obj.mesh;
    for p in &mut mesh.positions {
        *p -= Vec3::new(c.x, c.y, -obj.rest_height_m);
    }
    (mesh, 0.5 * Vec2::new(b.size.x, b.size.y).length())
}

fn draw_table(obj: &DemoObject, rng: &mut impl Rng) -> (Option<TableStyle>, String) {
    let rigid_colour = {
        let mut sum = Vec3::ZERO;
        let mut n = 0.0f32;
        for (t, tri) in obj.mesh.triangles.iter().enumerate() {
            if obj.part_labels[t] == PART_RIGID {
                sum += obj.mesh.colors[tri[0] as usize];
                n += 1.0;
            }
        }
        sum / n.max(1.0)
    };
    match rng.random_range(0..6u32) {
        0 | 1 => (None, "textured".into()),
        2 => (
            Some(TableStyle::Plain {
                base: scene::lin(product_colour(rng)),
            }),
            "plain".into(),
        ),
        3 => (
            Some(TableStyle::Plain {
                base: scene::lin((rigid_colour * range(rng, 0.9, 1.1)).min(Vec3::ONE)),
            }),
            "plain_like_object".into(),
        ),
        4 => (
            Some(TableStyle::Tiles {
                a: scene::lin(product_colour(rng)),
                b: scene::lin(product_colour(rng)),
                size_m: range(rng, 0.02, 0.1),
            }),
            "tiles".into(),
        ),
        _ => (
            Some(TableStyle::Plain {
                base: scene::lin(Vec3::splat(range(rng, 0.04, 0.12))),
            }),
            "dark".into(),
        ),
    }
}

fn draw_light(rng: &mut impl Rng) -> (Light, Option<Material>, Vec<String>) {
    let dir = |rng: &mut dyn rand::RngCore, lo: f32| {
        let e = rng.random_range(lo..80.0f32).to_radians();
        let a = rng.random_range(0.0..TAU);
        Vec3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
    };
    let mut tags = Vec::new();
    let mut key = Vec3::splat(range(rng, 0.6, 1.0));
    let mut ambient = Vec3::new(0.92, 0.96, 1.05) * range(rng, 0.2, 0.4);
    if rng.random_bool(0.3) {
        key *= hsv(rng.random(), range(rng, 0.25, 0.6), 1.0);
        tags.push("coloured".to_string());
    }
    let mut fill = [(Vec3::Z, Vec3::ZERO); 2];
    if rng.random_bool(0.4) {
        let n = rng.random_range(1..=2usize);
        for f in fill.iter_mut().take(n) {
            *f = (
                dir(rng, 15.0),
                hsv(rng.random(), range(rng, 0.0, 0.5), 1.0) * range(rng, 0.15, 0.45),
            );
        }
        tags.push("several_lights".to_string());
    }
    if rng.random_bool(0.2) {
        let dim = range(rng, 0.2, 0.45);
        key *= dim;
        ambient *= dim;
        for f in &mut fill {
            f.1 *= dim;
        }
        tags.push("dim".to_string());
    }
    let material = rng.random_bool(0.3).then(|| {
        tags.push("glossy".to_string());
        Material {
            specular: range(rng, 0.5, 0.9),
            shininess: range(rng, 40.0, 200.0),
        }
    });
    if tags.is_empty() {
        tags.push("plain".to_string());
    }
    (
        Light {
            towards: dir(rng, 25.0),
            key,
            ambient,
            fill,
        },
        material,
        tags,
    )
}

fn make_variant_pattern(
    cfg: &SynthConfig,
    vc: &VariantConfig,
    v: &Variant,
    split: Split,
    pattern: u32,
) -> VariantPattern {
    let split_code = match split {
        Split::Train => 0,
        Split::Test => 1,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(
        cfg.seed,
        &[PURPOSE_PATTERN, v.obj_id as u64, split_code, pattern as u64],
    ));
    let sensor = vc.sensors[rng.random_range(0..vc.sensors.len())].clone();
    let depth_scale = vc.depth_scales[rng.random_range(0..vc.depth_scales.len())];
    let scanned = v.scanned();
    let faces = stable_faces(&scanned);
    let (rest_name, face) = faces[rng.random_range(0..faces.len())].clone();
    let lean_rad = if rng.random_bool(vc.lean_prob as f64) {
        sign(&mut rng) * range(&mut rng, 0.12, 0.35)
    } else {
        0.0
    };
    let rotation = if lean_rad != 0.0 {
        lean(&scanned, face, lean_rad)
    } else {
        face
    };
    let crossing = v.category != Category::PouchDrink && rng.random_bool(vc.crossing_prob as f64);
    let rest = Rest { rotation, crossing };
    let d = objects::random_deformation_design(
        &v.design,
        &rest,
        v.line_limits.map(|l| (l[0], l[1])),
        &mut rng,
    );
    let object = objects::build_design(v.obj_id, &v.design, &d, &rest);
    let yaw = rng.random_range(0.0..TAU);
    let r = cfg.scene.placement_radius_m * rng.random::<f32>().sqrt();
    let a = rng.random_range(0.0..TAU);
    let world_from_object = Pose::new(
        Mat3::from_rotation_z(yaw) * object.rest_rotation,
        Vec3::new(r * a.cos(), r * a.sin(), object.rest_height_m),
    );
    // Clutter: same-category instances, and an occluder next to the rigid part.
    let mut clutter_rng = ChaCha8Rng::seed_from_u64(stream_seed(
        cfg.seed,
        &[PURPOSE_CLUTTER, v.obj_id as u64, split_code, pattern as u64],
    ));
    let mut extras = SceneExtras::default();
    let [lo, hi] = vc.same_category_distractors;
    let n_same = clutter_rng.random_range(lo..=hi.max(lo));
    let rigid_radius = object.rigid_half_size.truncate().length();
    for k in 0..n_same {
        let (mesh, radius) = clutter_instance(
            cfg.seed,
            v.category,
            ((v.obj_id as u64) << 16) ^ ((split_code << 12) | ((pattern as u64) << 4) | k as u64),
            &mut clutter_rng,
        );
        extras.meshes.push(ExtraMesh {
            mesh,
            radius,
            ring: [radius + rigid_radius + 0.02, radius + rigid_radius + 0.25],
        });
    }
    let occluder = clutter_rng.random_bool(vc.occluder_prob as f64);
    if occluder {
        let top = object.rest_height_m + object.rigid_half_size.max_element();
        let height = top + range(&mut clutter_rng, 0.01, 0.06);
        let (mesh, radius) = occluder_mesh(&mut clutter_rng, height);
        extras.meshes.insert(
            0,
            ExtraMesh {
                mesh,
                radius,
                ring: [radius + rigid_radius + 0.004, radius + rigid_radius + 0.03],
            },
        );
    }
    let (table, table_name) = draw_table(&object, &mut clutter_rng);
    let (light, material, lighting) = draw_light(&mut clutter_rng);
    extras.table = table;
    extras.light = Some(light);
    extras.rigid_material = material;
    let scene = Scene::build_with(
        &object,
        &world_from_object,
        &mut rng,
        &cfg.scene,
        &cfg.lighting,
        extras,
    );
    // Views: random elevation and azimuth, distance log-uniform, the aim point off-centre.
    let (_, n_views) = vc.patterns(split);
    let target = world_from_object.transform_point(object.rigid_center);
    let k = sensor.camera.intrinsics();
    let part = 2.0 * object.rigid_half_size.max_element();
    let far = vc.distance_m[1]
        .min(k.fx * part / vc.min_part_px)
        .max(vc.distance_m[0]);
    let near = vc.distance_m[0].min(far);
    let mut views = Vec::new();
    for im_id in 0..n_views {
        let e = range(&mut rng, vc.elevation_deg[0], vc.elevation_deg[1]).to_radians();
        let az = rng.random_range(0.0..TAU);
        let dist = (near.ln() + rng.random::<f32>() * (far.ln() - near.ln())).exp();
        let reach = vc.aim_offset * dist * 0.5 * k.width.min(k.height) as f32 / k.fx;
        let off = Vec3::new(range(&mut rng, -1.0, 1.0), range(&mut rng, -1.0, 1.0), 0.0) * reach;
        let roll = range(&mut rng, -4.0, 4.0).to_radians();
        let mut light = scene.light;
        let g = 1.0 + range(&mut rng, -0.1, 0.1);
        light.key *= g;
        light.ambient *= g;
        views.push(ViewSpec {
            im_id,
            world_from_camera: look_at(target + off, dist, e, az, roll),
            light,
            seed: stream_seed(
                cfg.seed,
                &[
                    PURPOSE_VIEW,
                    v.obj_id as u64,
                    split_code,
                    pattern as u64,
                    im_id as u64,
                ],
            ),
        });
    }
    let record = SceneVariant {
        obj_id: v.obj_id,
        sensor: sensor.name.clone(),
        depth_scale,
        rest: rest_name,
        lean_rad,
        crossing,
        occluder,
        same_category_distractors: n_same,
        lighting,
        table: table_name,
    };
    let mut sensor = sensor;
    sensor.camera.depth_scale = depth_scale;
    VariantPattern {
        world_from_object,
        scene,
        views,
        sensor,
        record,
    }
}

/// What every scene of a set would be, without rendering it: (split, scene id, record).
pub fn plan(cfg: &SynthConfig, vc: &VariantConfig) -> Vec<(Split, u32, SceneVariant)> {
    let set = variants(cfg.seed, vc.per_category);
    let mut out = Vec::new();
    for split in [Split::Train, Split::Test] {
        let (patterns, _) = vc.patterns(split);
        for v in &set {
            for pattern in 0..patterns {
                let pat = make_variant_pattern(cfg, vc, v, split, pattern);
                out.push((
                    split,
                    super::scene_id(v.obj_id, patterns, pattern),
                    pat.record,
                ));
            }
        }
    }
    out
}

/// `px_count_all`, `px_count_visib`, `visib_fract` of the whole object (BOP), and the same
/// for the rigid part.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Visibility {
    pub px_count_all: usize,
    pub px_count_visib: usize,
    pub visib_fract: f32,
    pub rigid_px_count_all: usize,
    pub rigid_px_count_visib: usize,
    pub rigid_visib_fract: f32,
}

fn write_mesh_as(dir: &Path, obj_id: u32, format: &str, mesh: &Mesh) -> Result<(), SynthError> {
    let path = dir.join(format!("obj_{obj_id:06}.{format}"));
    match format {
        "obj" => write_obj(&path, mesh)?,
        "glb" => write_glb(&path, mesh)?,
        _ => write_ply(&path, mesh)?,
    }
    Ok(())
}

/// Writes a variant set into `out` (BOP layout plus the records above).
pub fn synthesize_variants(
    out: &Path,
    cfg: &SynthConfig,
    vc: &VariantConfig,
    progress: Progress,
) -> Result<SynthSummary, SynthError> {
    vc.validate()?;
    let set = variants(cfg.seed, vc.per_category);
    let models = out.join("models");
    let formats = models.join("formats");
    ensure_dir(&formats)?;
    write_json(&out.join("synth_config.json"), cfg)?;
    let mut infos = Vec::new();
    let mut categories = BTreeMap::new();
    let mut rigid_parts = BTreeMap::new();
    for v in &set {
        let obj = v.scanned();
        for f in FORMATS {
            write_mesh_as(&formats, v.obj_id, f, &obj.mesh)?;
        }
        write_mesh_as(&models, v.obj_id, &v.format, &obj.mesh)?;
        infos.push(ModelInfo {
            obj_id: v.obj_id,
            diameter_m: diameter_of(&obj.mesh.positions),
            bounds: obj.mesh.bounds(),
        });
        categories.insert(v.obj_id.to_string(), v.category.name());
        rigid_parts.insert(
            v.obj_id.to_string(),
            crate::dataset::RigidBox {
                centre_mm: (obj.rigid_center * 1000.0).to_array(),
                half_size_mm: (obj.rigid_half_size * 1000.0).to_array(),
            },
        );
        let reference_cfg = SynthConfig {
            camera: realsense().camera,
            ..cfg.clone()
        };
        write_reference_view(out, &reference_cfg, &obj, cfg.seed)?;
    }
    bop::write_models_info(&bop::models_info_path(out), &infos)?;
    write_json(&models.join("categories.json"), &categories)?;
    write_json(&crate::dataset::rigid_parts_path(out), &rigid_parts)?;
    write_json(&models.join("variants.json"), &set)?;

    let per_object =
        (vc.train_patterns * vc.train_views + vc.test_patterns * vc.test_views) as usize;
    let total = set.len() * per_object;
    let done = AtomicUsize::new(0);
    let encoder = SrgbEncoder::new();
    let mut scenes = 0;
    for split in [Split::Train, Split::Test] {
        let (patterns, _) = vc.patterns(split);
        for v in &set {
            for pattern in 0..patterns {
                let pat = make_variant_pattern(cfg, vc, v, split, pattern);
                let dir = bop::scene_dir(out, split, super::scene_id(v.obj_id, patterns, pattern));
                for sub in ["rgb", "depth", "mask_visib", "mask_rigid"] {
                    ensure_dir(&dir.join(sub))?;
                }
                let visibility = Mutex::new(BTreeMap::new());
                for_each_view(&pat.views, &done, total, progress, |view| {
                    let mut img = render_view_with(
                        cfg,
                        &pat.sensor.camera,
                        &pat.sensor.depth_noise,
                        &pat.sensor.rgb_noise,
                        &pat.scene,
                        view,
                        &encoder,
                    );
                    // A 16-bit depth PNG at this scale cannot hold farther readings: the
                    // sensor reports none there.
                    let max_m = 65535.0 * pat.sensor.camera.depth_scale / 1000.0;
                    for d in &mut img.depth_m {
                        if *d > max_m {
                            *d = 0.0;
                        }
                    }
                    let alone = pat
                        .scene
                        .object_labels(&pat.sensor.camera.intrinsics(), &view.world_from_camera);
                    let all = alone.iter().filter(|&&l| l != 0).count();
                    let rigid_all = alone.iter().filter(|&&l| l == PART_RIGID).count();
                    let vis = img.mask_visib.iter().filter(|&&m| m > 0).count();
                    let rigid_vis = img.mask_rigid.iter().filter(|&&m| m > 0).count();
                    let frac = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f32 / b as f32 };
                    if let Ok(mut m) = visibility.lock() {
                        m.insert(
                            view.im_id,
                            vec![Visibility {
                                px_count_all: all,
                                px_count_visib: vis,
                                visib_fract: frac(vis, all),
                                rigid_px_count_all: rigid_all,
                                rigid_px_count_visib: rigid_vis,
                                rigid_visib_fract: frac(rigid_vis, rigid_all),
                            }],
                        );
                    }
                    write_view(&dir, view.im_id, &img, pat.sensor.camera.depth_scale)
                })?;
                write_scene_files(
                    &dir,
                    &pat.views,
                    &pat.sensor.camera,
                    v.obj_id,
                    &pat.world_from_object,
                )?;
                let vis = visibility.into_inner().unwrap_or_default();
                write_json(&dir.join("scene_gt_info.json"), &vis)?;
                write_json(&dir.join("scene_variant.json"), &pat.record)?;
                scenes += 1;
            }
        }
    }
    Ok(SynthSummary {
        objects: set.len(),
        scenes,
        images: done.into_inner(),
    })
}
