//! Pouch drinks: the rigid part (cap, spout and the fitment welded into the top seal) and the
//! film body, bent, twisted, squashed and dented as a [`super::Deformation`] says.

use super::super::builder::{Frame, MeshBuilder};
use super::{smoothstep, text_lines, Deformation, RigidInfo, RIGID_CELL_M, TABLE_CLEARANCE_M};
use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// A pouch drink: its cap, spout and fitment (the rigid part) and its film body. Lengths in m,
/// colours sRGB.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PouchSpec {
    pub body_length: f32,
    pub body_width: f32,
    pub body_thickness: f32,
    pub cap_radius: f32,
    pub cap_length: f32,
    /// Ridges round the cap's side; 0 = smooth.
    pub cap_ridges: usize,
    pub spout_radius: f32,
    /// 0 = no visible spout (the cap sits on the fitment).
    pub spout_length: f32,
    /// A collar (flange) round the spout.
    pub flange: bool,
    /// A moulded tamper tab on the cap's rim.
    pub tab: bool,
    /// Half extents of the fitment welded into the top seal.
    pub fitment_half: Vec3,
    pub cap_colour: Vec3,
    pub cap_band: Vec3,
    pub cap_dot: Vec3,
    pub spout_colour: Vec3,
    pub body_base: Vec3,
    pub body_band: Vec3,
    pub body_logo: Vec3,
    pub body_back: Vec3,
    /// A flat on one side of the cap (D-shaped).
    pub cap_flat: bool,
}

pub(super) fn pouch_rigid(b: &mut MeshBuilder, s: &PouchSpec) -> RigidInfo {
    // Along +y: fitment at the origin, spout, cap. Lathe local z maps to +y.
    let along_y = Mat3::from_rotation_x(-PI / 2.0);
    let fitment = s.fitment_half;
    b.rounded_box(
        Frame::at(Vec3::ZERO),
        fitment,
        0.003,
        RIGID_CELL_M,
        |p, _| {
            // A moulded rib marks one side of the fitment.
            if p.x > fitment.x * 0.5 && p.z > 0.0 {
                s.spout_colour * 0.8
            } else {
                s.spout_colour
            }
        },
    );
    let spout_y0 = fitment.y - 0.001;
    let r_sp = s.spout_radius;
    let flange_r = r_sp + 0.004;
    let spout_prof: Vec<(f32, f32)> = if s.flange {
        vec![
            (0.0, 0.0),
            (r_sp, 0.0),
            (r_sp, 0.0),
            (r_sp, 0.004),
            (flange_r, 0.004),
            (flange_r, 0.004),
            (flange_r, 0.0055),
            (flange_r, 0.0055),
            (r_sp, 0.0055),
            (r_sp, s.spout_length + 0.002),
            (r_sp, s.spout_length + 0.002),
            (0.0, s.spout_length + 0.002),
        ]
    } else {
        vec![
            (0.0, 0.0),
            (r_sp, 0.0),
            (r_sp, 0.0),
            (r_sp, s.spout_length + 0.002),
            (r_sp, s.spout_length + 0.002),
            (0.0, s.spout_length + 0.002),
        ]
    };
    if s.spout_length > 0.0 {
        b.lathe(
            Frame::new(along_y, Vec3::new(0.0, spout_y0, 0.0)),
            spout_prof.len(),
            48,
            |i, _| (spout_prof[i].0, spout_prof[i].1, s.spout_colour),
        );
    }
    // The cap: ridged side, rounded top edge, a printed band over part of its circumference
    // and an off-centre dot and arrow on top.
    let cap_y0 = spout_y0 + s.spout_length;
    let (r, l) = (s.cap_radius, s.cap_length);
    let mut prof: Vec<(f32, f32)> = vec![(0.0, 0.0), (r, 0.0), (r, 0.0)];
    let side_rows = 16;
    for k in 0..=side_rows {
        prof.push((r, 0.001 + (l - 0.004) * k as f32 / side_rows as f32));
    }
    for k in 0..=4 {
        let a = k as f32 / 4.0 * PI / 2.0;
        prof.push((r - 0.003 + 0.003 * a.cos(), l - 0.003 + 0.003 * a.sin()));
    }
    let top_rows = 8;
    for k in 1..=top_rows {
        prof.push(((r - 0.003) * (1.0 - k as f32 / top_rows as f32), l));
    }
    let flat_angle = 0.0f32;
    let cap_prof = |i: usize, a: f32| -> (f32, f32, Vec3) {
        let (mut rr, z) = prof[i];
        let on_side = z > 0.0005 && z < l - 0.0025;
        if on_side && s.cap_ridges > 0 {
            let ridge = 0.5 + 0.5 * (s.cap_ridges as f32 * a).cos();
            rr *= 1.0 - 0.03 * ridge;
        }
        if s.cap_flat {
            // D-shaped cap: clip the radius against a chord at angle 0.
            let chord = 0.8 * r;
            let c = (a - flat_angle).cos();
            if c > 0.0 && rr * c > chord {
                rr = chord / c;
            }
        }
        let mut colour = s.cap_colour;
        let band_z = z > 0.35 * l && z < 0.65 * l;
        if on_side && band_z && (0.4..2.2).contains(&a) {
            colour = s.cap_band;
        }
        if z >= l - 1e-6 {
            // Top face: local (x, y) of the top.
            let p = Vec2::new(rr * a.cos(), rr * a.sin());
            if p.distance(Vec2::new(0.55 * r, 0.25 * r)) < 0.22 * r {
                colour = s.cap_dot;
            }
            // An arrow-like wedge pointing along the band.
            let q = p - Vec2::new(-0.35 * r, -0.2 * r);
            if q.y.abs() < 0.3 * r - 0.6 * q.x.abs() && q.x > -0.3 * r && q.x < 0.3 * r {
                colour = s.cap_band;
            }
        }
        (rr, z, colour)
    };
    b.lathe(
        Frame::new(along_y, Vec3::new(0.0, cap_y0, 0.0)),
        prof.len(),
        96,
        cap_prof,
    );
    if s.tab {
        // A moulded tamper tab sticking out sideways (along -x, on the cap's rim).
        b.rounded_box(
            Frame::at(Vec3::new(-r - 0.002, cap_y0 + 0.004, 0.0)),
            Vec3::new(0.003, 0.0035, 0.0018),
            0.001,
            0.0015,
            |_, _| s.cap_colour * 0.92,
        );
    }
    RigidInfo {
        exit: Vec3::new(0.0, fitment.y * 0.3, 0.0),
        exit_dir: Vec3::NEG_Y,
        footprint_min: Vec2::new(-r, -fitment.y),
        footprint_max: Vec2::new(r, cap_y0 + l),
    }
}

pub(super) fn pouch_body(
    b: &mut MeshBuilder,
    s: &PouchSpec,
    rigid: &RigidInfo,
    table_z: f32,
    d: &Deformation,
    upside_down: bool,
) {
    let na = 64usize;
    let nb = 33usize;
    let len = s.body_length;
    let squash = d.squash.clamp(0.2, 2.0);
    let width_factor = 1.0 + (1.0 - squash) * 0.35;
    let half_t = 0.5 * s.body_thickness * squash;
    let z_rest = table_z + half_t + TABLE_CLEARANCE_M;
    // Centreline frames along the body, integrated from its tangent.
    let mut centre = Vec::with_capacity(na);
    let mut side = Vec::with_capacity(na);
    let mut up = Vec::with_capacity(na);
    let mut c = rigid.exit + Vec3::new(0.0, 0.004, 0.0);
    let ds = len / (na - 1) as f32;
    for i in 0..na {
        let a = i as f32 / (na - 1) as f32;
        let pitch = d.bend_rad * smoothstep(0.3, 1.0, a);
        let yaw = d.yaw_bend_rad * a;
        let rot = Mat3::from_rotation_z(yaw) * Mat3::from_rotation_x(pitch);
        let t = rot * Vec3::NEG_Y;
        let x = rot * Vec3::X;
        if i > 0 {
            c += t * ds;
        }
        let droop = (z_rest - rigid.exit.z) * smoothstep(0.0, 0.35, a);
        centre.push(c + Vec3::Z * droop);
        side.push(x);
        up.push(t.cross(x));
    }
    let top_ratio = (s.fitment_half.x * 2.2 / s.body_width).min(1.0);
    // A pouch turned over shows its back.
    let face = if upside_down { -1.0 } else { 1.0 };
    let shape = |i: usize, j: usize, sign: f32| -> (Vec3, Option<Vec3>, Vec3) {
        let a = i as f32 / (na - 1) as f32;
        let bb = -1.0 + 2.0 * j as f32 / (nb - 1) as f32;
        let half_w = 0.5
            * s.body_width
            * width_factor
            * (top_ratio + (1.0 - top_ratio) * smoothstep(0.0, 0.22, a));
        let x = bb * half_w;
        // Pillow: full thickness in the middle, welded flat seals along the edges.
        let across = (bb.abs() / 0.92).min(1.0);
        let along = smoothstep(0.0, 0.18, a) * (1.0 - smoothstep(0.92, 0.985, a));
        let mut h = half_t * (1.0 - across.powf(2.5)).max(0.0).powf(0.6) * along;
        let dent_pos = Vec2::new(0.15 * s.body_width, 0.55 * len);
        let dent_r = 0.25 * s.body_width;
        let dist2 = Vec2::new(x, a * len).distance_squared(dent_pos) / (dent_r * dent_r);
        h *= 1.0 - d.dent.clamp(0.0, 0.9) * (-dist2).exp();
        let zr = sign * h;
        let twist = d.twist_rad * a;
        let (sx, cx) = twist.sin_cos();
        let (xt, zt) = (x * cx - zr * sx, x * sx + zr * cx);
        let mut p = centre[i] + side[i] * xt + up[i] * zt;
        p.z = p.z.max(table_z + TABLE_CLEARANCE_M);
        (p, None, pouch_colour(s, a, bb, sign * face))
    };
    // Top surface faces +z: (∂j × ∂i) = (+x) × (−y) = −z, so flip it.
    b.grid(na, nb, false, true, |i, j| shape(i, j, 1.0));
    b.grid(na, nb, false, false, |i, j| shape(i, j, -1.0));
}

fn pouch_colour(s: &PouchSpec, a: f32, bb: f32, sign: f32) -> Vec3 {
    if bb.abs() > 0.92 || !(0.04..=0.95).contains(&a) {
        // Welded seals: bare film.
        return s.body_back * 0.95;
    }
    if sign < 0.0 {
        // Back: a white panel with fine print on one half.
        let p = Vec2::new(bb, a);
        if text_lines(p, Vec2::new(-0.7, 0.3), Vec2::new(0.1, 0.8), 0.035) {
            return s.body_back * 0.35;
        }
        return s.body_back;
    }
    let p = Vec2::new(bb, a);
    if p.distance(Vec2::new(0.35, 0.42)) < 0.22 {
        return s.body_logo;
    }
    if (0.3..0.56).contains(&a) {
        return s.body_band;
    }
    if text_lines(p, Vec2::new(-0.75, 0.65), Vec2::new(0.2, 0.85), 0.04) {
        return s.body_base * 0.3;
    }
    s.body_base
}
