//! The variant families' parametric rigid parts: printed housings with prongs and a strain
//! relief (chargers, adapters, junction boxes), flat plates with moulded bumps (buckles, clips,
//! tags) and carabiners, and the prints painted on box-like parts.

use super::super::builder::{Frame, MeshBuilder};
use super::line::strain_relief;
use super::{bounds_of, in_rect, rgb, text_lines, RigidInfo, RIGID_CELL_M};
use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};

/// A print on a box-like part: `face` is `2·axis + (1 if the face looks along +axis)`, and a
/// face's 2-D coordinates are the part's coordinates along axes `axis+1` and `axis+2` (mod 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Print {
    /// A band round the part across `axis` at coordinate `at` (m), on every face it meets but
    /// the two that look along `axis`.
    Band {
        axis: usize,
        at: f32,
        half_width: f32,
        colour: Vec3,
    },
    /// A label (a filled rectangle, or text-like lines when `text`).
    Label {
        face: usize,
        centre: Vec2,
        half: Vec2,
        colour: Vec3,
        text: bool,
    },
    /// A round logo or LED.
    Disc {
        face: usize,
        centre: Vec2,
        radius: f32,
        colour: Vec3,
    },
    /// An arrow-like wedge pointing along the face's first axis.
    Wedge {
        face: usize,
        centre: Vec2,
        size: f32,
        colour: Vec3,
    },
}

fn face_coords(face: usize, p: Vec3, n: Vec3) -> Option<Vec2> {
    let axis = face / 2;
    let sign = if face % 2 == 1 { 1.0 } else { -1.0 };
    (n[axis] * sign > 0.7).then(|| Vec2::new(p[(axis + 1) % 3], p[(axis + 2) % 3]))
}

/// The colour of a box-like part at local point `p` with normal `n`: the last print that
/// covers it, else `base`.
fn paint(prints: &[Print], base: Vec3, p: Vec3, n: Vec3) -> Vec3 {
    let mut colour = base;
    for print in prints {
        let hit = match print {
            Print::Band {
                axis,
                at,
                half_width,
                ..
            } => n[*axis].abs() < 0.7 && (p[*axis] - at).abs() < *half_width,
            Print::Label {
                face,
                centre,
                half,
                text,
                ..
            } => face_coords(*face, p, n).is_some_and(|q| {
                if *text {
                    text_lines(
                        q,
                        *centre - *half,
                        *centre + *half,
                        (half.y / 3.0).max(0.003),
                    )
                } else {
                    in_rect(q, *centre - *half, *centre + *half)
                }
            }),
            Print::Disc {
                face,
                centre,
                radius,
                ..
            } => face_coords(*face, p, n).is_some_and(|q| q.distance(*centre) < *radius),
            Print::Wedge {
                face, centre, size, ..
            } => face_coords(*face, p, n).is_some_and(|q| {
                let r = q - *centre;
                r.x > -size && r.x < *size && r.y.abs() < 0.6 * (size - r.x) * 0.5
            }),
        };
        if hit {
            colour = match print {
                Print::Band { colour, .. }
                | Print::Label { colour, .. }
                | Print::Disc { colour, .. }
                | Print::Wedge { colour, .. } => *colour,
            };
        }
    }
    colour
}

/// What sticks out of a housing's face opposite the cable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prongs {
    None,
    /// Two flat blades, one wider when polarised.
    Blades {
        polarised: bool,
    },
    /// Two round pins.
    Pins,
}

/// A charger, adapter or junction box on a cable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HousingSpec {
    pub half: Vec3,
    /// Edge radius (sharp boxes have ~1 mm).
    pub edge_radius: f32,
    pub colour: Vec3,
    pub prints: Vec<Print>,
    pub prongs: Prongs,
    /// Where the cable leaves the +x face, as fractions of the half size in y and z.
    pub exit_yz: Vec2,
    /// Strain relief: start radius, end radius, length (m); colour.
    pub relief: Vec3,
    pub relief_colour: Vec3,
}

/// Vertex spacing for a part of this size: fine for small parts, capped at ~45 cells along
/// the longest side of large ones.
fn cell_for(half: Vec3) -> f32 {
    (2.0 * half.max_element() / 45.0).clamp(RIGID_CELL_M, 0.004)
}

fn footprint_from(b: &MeshBuilder, exit: Vec3, exit_dir: Vec3) -> RigidInfo {
    let (lo, hi) = bounds_of(&b.mesh.positions);
    RigidInfo {
        exit,
        exit_dir,
        footprint_min: Vec2::new(lo.x, lo.y),
        footprint_max: Vec2::new(hi.x, hi.y),
    }
}

pub(super) fn housing_rigid(b: &mut MeshBuilder, h: &HousingSpec) -> RigidInfo {
    let half = h.half;
    b.rounded_box(
        Frame::at(Vec3::ZERO),
        half,
        h.edge_radius,
        cell_for(half),
        |p, n| paint(&h.prints, h.colour, p, n),
    );
    let metal = rgb(0.78, 0.77, 0.72);
    let spread = (0.35 * half.y).min(0.0095);
    match h.prongs {
        Prongs::None => {}
        Prongs::Blades { polarised } => {
            let wide = if polarised { 0.00395 } else { 0.00315 };
            for (y, half_w) in [(spread, 0.00315f32), (-spread, wide)] {
                b.rounded_box(
                    Frame::at(Vec3::new(-half.x - 0.008, y, 0.0)),
                    Vec3::new(0.0085, 0.0008, half_w.min(0.8 * half.z)),
                    0.0003,
                    0.002,
                    |_, _| metal,
                );
            }
        }
        Prongs::Pins => {
            let along = Mat3::from_rotation_y(-PI / 2.0);
            let r = (0.0024f32).min(0.4 * half.z);
            for y in [spread, -spread] {
                b.lathe(
                    Frame::new(along, Vec3::new(-half.x + 0.001, y, 0.0)),
                    6,
                    16,
                    |i, _| {
                        let (rr, z) = [
                            (0.0, 0.0),
                            (r, 0.0),
                            (r, 0.0),
                            (r, 0.018),
                            (r, 0.018),
                            (0.0, 0.019),
                        ][i];
                        (rr, z, metal)
                    },
                );
            }
        }
    }
    let start = Vec3::new(half.x - 0.001, h.exit_yz.x * half.y, h.exit_yz.y * half.z);
    let r0 = h.relief.x.min(0.8 * half.z);
    let r1 = h.relief.y.min(r0);
    let info = strain_relief(b, start, r0, r1, h.relief.z, h.relief_colour, 1.0, half);
    footprint_from(b, info.exit, info.exit_dir)
}

/// A moulded bump on a plate (a release tab, a grip ridge, a spring lever).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bump {
    pub centre: Vec3,
    pub half: Vec3,
    pub colour: Vec3,
}

/// A buckle, clip or tag: a flat printed plate, bumps, and a bar at the −x end the strap
/// loops round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlateSpec {
    /// "buckle", "clip" or "tag".
    pub kind: String,
    pub half: Vec3,
    pub edge_radius: f32,
    pub colour: Vec3,
    pub bottom_colour: Vec3,
    pub prints: Vec<Print>,
    pub bumps: Vec<Bump>,
    pub bar_colour: Vec3,
}

pub(super) fn plate_rigid(b: &mut MeshBuilder, s: &PlateSpec) -> RigidInfo {
    let half = s.half;
    b.rounded_box(
        Frame::at(Vec3::ZERO),
        half,
        s.edge_radius,
        cell_for(half),
        |p, n| {
            if n.z < -0.7 {
                s.bottom_colour
            } else {
                paint(&s.prints, s.colour, p, n)
            }
        },
    );
    for bump in &s.bumps {
        b.rounded_box(
            Frame::at(bump.centre),
            bump.half,
            0.4 * bump.half.min_element(),
            0.0015,
            |_, _| bump.colour,
        );
    }
    let bar_half = Vec3::new(0.0025, 0.7 * half.y, half.z.clamp(0.0012, 0.003));
    b.rounded_box(
        Frame::at(Vec3::new(-half.x - 0.002, 0.0, 0.0)),
        bar_half,
        0.001,
        0.0015,
        |_, _| s.bar_colour,
    );
    footprint_from(b, Vec3::new(-half.x - 0.004, 0.0, 0.0), Vec3::NEG_X)
}

/// A D-shaped carabiner lying flat: a round rod (spine straight along +y, belly curved) with a
/// gate across a gap in the belly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CarabinerSpec {
    pub length: f32,
    pub width: f32,
    pub rod_radius: f32,
    pub colour: Vec3,
    pub gate_colour: Vec3,
    /// A coloured sleeve on the spine (an asymmetric mark), as a fraction range of the loop.
    pub sleeve: Vec2,
    pub sleeve_colour: Vec3,
}

fn carabiner_point(c: &CarabinerSpec, t: f32) -> Vec3 {
    let (sn, cs) = t.sin_cos();
    let x = 0.5 * c.length * cs;
    // The spine (sin > 0) is flattened into a near-straight side.
    let y = if sn > 0.0 {
        0.5 * c.width * (1.8 * sn).min(1.0)
    } else {
        0.5 * c.width * sn
    };
    Vec3::new(x, y, 0.0)
}

pub(super) fn carabiner_rigid(b: &mut MeshBuilder, c: &CarabinerSpec) -> RigidInfo {
    let section = |r: f32| -> Vec<Vec2> {
        (0..10)
            .map(|j| {
                let a = j as f32 / 10.0 * TAU;
                Vec2::new(a.cos(), a.sin()) * r
            })
            .collect()
    };
    // The gate's gap in the belly, towards +x.
    let (g0, g1) = (1.55 * PI, 1.85 * PI);
    let n = 90;
    let path: Vec<Vec3> = (0..=n)
        .map(|k| {
            let t = g1 + (TAU - (g1 - g0)) * k as f32 / n as f32;
            carabiner_point(c, t)
        })
        .collect();
    let up = vec![Vec3::Z; path.len()];
    let ring = section(c.rod_radius);
    b.sweep(&path, &up, &ring, |i, _| {
        let f = i as f32 / n as f32;
        if f > c.sleeve.x && f < c.sleeve.y {
            c.sleeve_colour
        } else {
            c.colour
        }
    });
    let a = carabiner_point(c, g0);
    let z = carabiner_point(c, g1);
    let gate: Vec<Vec3> = (0..=8).map(|k| a.lerp(z, k as f32 / 8.0)).collect();
    let up = vec![Vec3::Z; gate.len()];
    b.sweep(&gate, &up, &section(0.7 * c.rod_radius), |_, _| {
        c.gate_colour
    });
    footprint_from(
        b,
        Vec3::new(-0.5 * c.length - c.rod_radius - 0.002, 0.0, 0.0),
        Vec3::NEG_X,
    )
}
