//! Drawing a set's instances: colours and prints, and one parametric family per category
//! (housings; pouches; buckles, clips, tags and carabiners), each instance from its own
//! stream of the set's seed.

use super::super::objects::{
    Bump, CarabinerSpec, Category, Design, HousingSpec, LineSpec, PlateSpec, PouchSpec, Print,
    Prongs, RigidShape,
};
use super::super::stream_seed;
use super::{Variant, CATEGORIES, FORMATS};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PURPOSE_DESIGN: u64 = 11;

// ---------------------------------------------------------------------------------------------
// Colours

pub(super) fn hsv(h: f32, s: f32, v: f32) -> Vec3 {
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
pub(super) fn product_colour(rng: &mut impl Rng) -> Vec3 {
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

pub(super) fn range(rng: &mut impl Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

pub(super) fn sign(rng: &mut impl Rng) -> f32 {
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
