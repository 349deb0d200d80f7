//! Cables and straps: the centre line's path on the table (and over the rigid part when it
//! crosses), the collision checks a random shape must pass, the swept mesh with its stripe and
//! end piece, and the strain relief where a cable leaves a housing.

use super::super::builder::{Frame, MeshBuilder};
use super::{
    in_rect, smoothstep, Deformation, RigidInfo, DROP_LENGTH_M, PATH_CLEARANCE_M, PATH_STEP_M,
    SELF_CROSSING_ARC_M, TABLE_CLEARANCE_M, TURN_AT_M,
};
use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};

/// A cable (round) or strap (flat) and what hangs on its free end. Lengths in m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineSpec {
    pub length: f32,
    /// Half width (strap) or radius (cable).
    pub half_width: f32,
    /// Half thickness (strap) or radius (cable).
    pub half_height: f32,
    pub round: bool,
    pub colour: Vec3,
    pub stripe: Vec3,
    pub end_colour: Vec3,
}

/// The rigid part's footprint and top, over which a crossing cable or strap is draped.
#[derive(Debug, Clone, Copy)]
pub(super) struct Drape {
    pub(super) min: Vec2,
    pub(super) max: Vec2,
    pub(super) top_z: f32,
}

impl Drape {
    /// Height of the drape's underside at table point `p`: on top of the part inside its
    /// footprint, falling off with slope 1 outside it.
    fn height(&self, p: Vec2) -> f32 {
        let outside = (self.min - p).max(p - self.max).max(Vec2::ZERO).length();
        self.top_z + PATH_CLEARANCE_M - outside
    }
}
/// The centre line of a cable or strap: leaves the rigid part along its exit direction,
/// drops to the table and then curves on it as the deformation says.
pub(super) fn flex_path(
    spec: &LineSpec,
    rigid: &RigidInfo,
    table_z: f32,
    d: &Deformation,
    drape: Option<Drape>,
) -> Vec<Vec3> {
    let n = (spec.length / PATH_STEP_M).ceil() as usize + 1;
    let rest_z = table_z + spec.half_height + TABLE_CLEARANCE_M;
    let mut heading = rigid.exit_dir.y.atan2(rigid.exit_dir.x);
    let mut p = Vec2::new(rigid.exit.x, rigid.exit.y);
    let mut out = Vec::with_capacity(n);
    // The initial turn is spread over the first few centimetres (a Gaussian in arc length).
    let turn_sigma = 0.012f32;
    let turn_norm = 1.0 / (turn_sigma * (2.0 * PI).sqrt());
    for k in 0..n {
        let s = k as f32 * PATH_STEP_M;
        let drop = smoothstep(0.0, DROP_LENGTH_M, s);
        let mut z = rigid.exit.z + (rest_z - rigid.exit.z) * drop;
        if let Some(dr) = &drape {
            if s > DROP_LENGTH_M {
                z = z.max(dr.height(p) + spec.half_height);
            }
        }
        out.push(Vec3::new(p.x, p.y, z));
        let turn =
            d.heading_rad * turn_norm * (-0.5 * ((s - TURN_AT_M) / turn_sigma).powi(2)).exp();
        let mut kappa = turn;
        for h in 0..3 {
            let f = (h + 1) as f32 * TAU / spec.length;
            kappa += d.curvature_per_m[h] * (f * s + d.phase_rad[h]).sin();
        }
        heading += kappa * PATH_STEP_M;
        p += Vec2::new(heading.cos(), heading.sin()) * PATH_STEP_M;
    }
    out
}

pub(super) fn path_is_clear(path: &[Vec3], radius: f32, rigid: &RigidInfo) -> bool {
    let margin = radius + PATH_CLEARANCE_M;
    let skip = (DROP_LENGTH_M / PATH_STEP_M) as usize;
    let lo = rigid.footprint_min - Vec2::splat(margin);
    let hi = rigid.footprint_max + Vec2::splat(margin);
    for p in &path[skip.min(path.len())..] {
        if in_rect(Vec2::new(p.x, p.y), lo, hi) {
            return false;
        }
    }
    path_is_clear_of_itself(path, radius)
}

/// Whether the path, after its drop, passes over the rigid part's footprint.
pub(super) fn path_crosses(path: &[Vec3], rigid: &RigidInfo) -> bool {
    let skip = (DROP_LENGTH_M / PATH_STEP_M) as usize;
    path[skip.min(path.len())..].iter().any(|p| {
        in_rect(
            Vec2::new(p.x, p.y),
            rigid.footprint_min,
            rigid.footprint_max,
        )
    })
}

pub(super) fn path_is_clear_of_itself(path: &[Vec3], radius: f32) -> bool {
    let min_d = 2.0 * radius + PATH_CLEARANCE_M;
    // Points this far apart along the path are neighbours, not a crossing, even for a wide
    // strap (whose neighbours are closer than its width).
    let gap = (SELF_CROSSING_ARC_M.max(3.0 * min_d) / PATH_STEP_M) as usize;
    let min_d2 = min_d * min_d;
    for i in 0..path.len() {
        for j in (i + gap)..path.len() {
            let a = Vec2::new(path[i].x, path[i].y);
            let b = Vec2::new(path[j].x, path[j].y);
            if a.distance_squared(b) < min_d2 {
                return false;
            }
        }
    }
    true
}

pub(super) fn flex_line(b: &mut MeshBuilder, spec: &LineSpec, path: &[Vec3]) {
    let up = vec![Vec3::Z; path.len()];
    let section: Vec<Vec2> = if spec.round {
        (0..12)
            .map(|j| {
                let a = j as f32 / 12.0 * TAU;
                Vec2::new(a.cos(), a.sin()) * spec.half_width
            })
            .collect()
    } else {
        // Flat strap: a rectangle with creased corners and a subdivided top for prints.
        let (w, t) = (spec.half_width, spec.half_height);
        let mut s = vec![Vec2::new(w, -t), Vec2::new(w, t), Vec2::new(w, t)];
        for k in 1..8 {
            s.push(Vec2::new(w - 2.0 * w * k as f32 / 8.0, t));
        }
        s.extend([
            Vec2::new(-w, t),
            Vec2::new(-w, t),
            Vec2::new(-w, -t),
            Vec2::new(-w, -t),
            Vec2::new(w, -t),
        ]);
        s
    };
    let n_sec = section.len();
    let round = spec.round;
    b.sweep(path, &up, &section, |i, j| {
        if round {
            return spec.colour;
        }
        let s = i as f32 * PATH_STEP_M;
        let x = section[j % n_sec].x / spec.half_width;
        if s > spec.length - 0.012 {
            return spec.end_colour;
        }
        // Stripes: one edge stripe (webbing) or dashes along the middle (lanyard print).
        if spec.half_width > 0.01 {
            if x > 0.55 && x < 0.8 {
                return spec.stripe;
            }
        } else if x.abs() < 0.45 && (s / 0.025).fract() < 0.45 {
            return spec.stripe;
        }
        spec.colour
    });
    // What hangs on the free end: a plug for cables, nothing extra for straps.
    if spec.round {
        let k = path.len() - 1;
        let dir = (path[k] - path[k - 1]).normalize_or(Vec3::X);
        let yaw = dir.y.atan2(dir.x);
        let rot = Mat3::from_rotation_z(yaw);
        let plug_half = if spec.half_width < 0.0022 {
            Vec3::new(0.011, 0.0045, 0.0024)
        } else {
            Vec3::new(0.016, 0.011, 0.007)
        };
        let centre = path[k] + dir * plug_half.x * 0.9 + Vec3::Z * (plug_half.z - spec.half_height);
        let end_colour = spec.end_colour;
        b.rounded_box(
            Frame::new(rot, centre),
            plug_half,
            0.0015,
            0.002,
            move |p, _| {
                if p.x > plug_half.x * 0.6 {
                    end_colour * 0.7
                } else {
                    end_colour
                }
            },
        );
    }
}

/// A ribbed, tapered sleeve from `start` along `sign`·x where the cable leaves the housing
/// (`half`); returns the cable's exit and the housing's footprint.
#[allow(clippy::too_many_arguments)]
pub(super) fn strain_relief(
    b: &mut MeshBuilder,
    start: Vec3,
    r0: f32,
    r1: f32,
    length: f32,
    colour: Vec3,
    sign: f32,
    half: Vec3,
) -> RigidInfo {
    let along = Mat3::from_rotation_y(sign * PI / 2.0);
    let n = 10;
    b.lathe(Frame::new(along, start), n + 4, 32, |i, _| {
        let (r, z) = match i {
            0 => (0.0, 0.0),
            1 => (r0, 0.0),
            k if k <= n + 1 => {
                let t = (k - 1) as f32 / n as f32;
                // Ribbed taper, as moulded sleeves are.
                let rib = if k % 2 == 0 { 0.0004 } else { 0.0 };
                (r0 + (r1 - r0) * t + rib, length * t)
            }
            k if k == n + 2 => (r1, length),
            _ => (0.0, length),
        };
        (r, z, colour)
    });
    let dir = Vec3::X * sign;
    // The footprint includes prongs, tabs and the sleeve itself.
    RigidInfo {
        exit: start + dir * (length - 0.002),
        exit_dir: dir,
        footprint_min: Vec2::new(-half.x - 0.017, -half.y - 0.009),
        footprint_max: Vec2::new(half.x + 0.017, half.y),
    }
}
