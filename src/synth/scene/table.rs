//! The table a scene stands on (wood, fabric, laminate, plain or tiled, textured with value
//! noise) and the random distractors placed on it.

use super::super::builder::{Frame, MeshBuilder};
use super::super::config::SceneConfig;
use super::lin;
use crate::mesh::Mesh;
use glam::{Mat3, Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f32::consts::{PI, TAU};

/// How the table looks.
#[derive(Debug, Clone, Copy)]
pub enum TableStyle {
    Wood {
        light: Vec3,
        dark: Vec3,
        angle: f32,
        plank_m: f32,
    },
    Fabric {
        base: Vec3,
        thread: Vec3,
    },
    Laminate {
        base: Vec3,
    },
    /// One flat colour with faint mottling (linear RGB).
    Plain {
        base: Vec3,
    },
    /// Square tiles of two colours (linear RGB) with grout lines.
    Tiles {
        a: Vec3,
        b: Vec3,
        size_m: f32,
    },
}

fn hash2(ix: i32, iy: i32, seed: u32) -> f32 {
    let mut h = (ix as u32).wrapping_mul(0x8da6_b343)
        ^ (iy as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0x00ff_ffff) as f32 / 16_777_216.0
}

/// Smooth value noise in [0, 1].
fn value_noise(p: Vec2, seed: u32) -> f32 {
    let f = p.floor();
    let t = p - f;
    let (ix, iy) = (f.x as i32, f.y as i32);
    let s = t * t * (Vec2::splat(3.0) - 2.0 * t);
    let a = hash2(ix, iy, seed);
    let b = hash2(ix + 1, iy, seed);
    let c = hash2(ix, iy + 1, seed);
    let d = hash2(ix + 1, iy + 1, seed);
    let top = a + (b - a) * s.x;
    let bottom = c + (d - c) * s.x;
    top + (bottom - top) * s.y
}

fn fbm(p: Vec2, seed: u32) -> f32 {
    0.5 * value_noise(p, seed)
        + 0.3 * value_noise(p * 2.03, seed ^ 0x55)
        + 0.2 * value_noise(p * 4.11, seed ^ 0xaa)
}
impl TableStyle {
    pub(super) fn random(rng: &mut ChaCha8Rng) -> Self {
        match rng.random_range(0..3u32) {
            0 => {
                let tone = rng.random_range(0.7..1.15f32);
                TableStyle::Wood {
                    light: lin(Vec3::new(0.72, 0.53, 0.34) * tone),
                    dark: lin(Vec3::new(0.5, 0.33, 0.19) * tone),
                    angle: rng.random_range(0.0..PI),
                    plank_m: rng.random_range(0.09..0.16),
                }
            }
            1 => {
                let hue = rng.random_range(0..3u32);
                let base = match hue {
                    0 => Vec3::new(0.35, 0.42, 0.38),
                    1 => Vec3::new(0.32, 0.36, 0.45),
                    _ => Vec3::new(0.5, 0.48, 0.45),
                };
                TableStyle::Fabric {
                    base: lin(base),
                    thread: lin(base * 1.25),
                }
            }
            _ => {
                let g = rng.random_range(0.6..0.85f32);
                TableStyle::Laminate {
                    base: lin(Vec3::new(g, g * 0.98, g * 0.95)),
                }
            }
        }
    }

    /// Linear albedo of the table at world (x, y).
    pub(super) fn albedo(&self, p: Vec2, seed: u32) -> Vec3 {
        match *self {
            TableStyle::Wood {
                light,
                dark,
                angle,
                plank_m,
            } => {
                let (s, c) = angle.sin_cos();
                let q = Vec2::new(c * p.x + s * p.y, -s * p.x + c * p.y);
                let plank = (q.y / plank_m).floor();
                let within = q.y / plank_m - plank;
                let pseed = seed ^ (plank as i32 as u32).wrapping_mul(0x9e37_79b9);
                // Grain: stretched noise along the plank, rings warped by it.
                let warp = fbm(Vec2::new(q.x * 6.0, q.y * 60.0), pseed);
                let rings = ((q.y * 180.0 + warp * 6.0 + q.x * 2.0).sin() * 0.5 + 0.5).powi(3);
                let fine = value_noise(Vec2::new(q.x * 40.0, q.y * 900.0), pseed ^ 7);
                let mut colour = light.lerp(dark, 0.6 * rings + 0.25 * fine);
                colour *= 0.85 + 0.3 * hash2(plank as i32, 0, seed);
                // Dark seam between planks.
                if !(0.008..=0.992).contains(&within) {
                    colour *= 0.35;
                }
                colour
            }
            TableStyle::Fabric { base, thread } => {
                let period = 0.003;
                let wx = ((p.x / period) * TAU).sin();
                let wy = ((p.y / period) * TAU).sin();
                let weave = 0.5 + 0.25 * (wx * wy);
                let mottle = fbm(p * 30.0, seed);
                base.lerp(thread, weave) * (0.8 + 0.4 * mottle)
            }
            TableStyle::Laminate { base } => {
                let speck = hash2((p.x * 1500.0) as i32, (p.y * 1500.0) as i32, seed);
                let cloud = fbm(p * 12.0, seed);
                base * (0.88 + 0.2 * cloud) * if speck > 0.97 { 0.6 } else { 1.0 }
            }
            TableStyle::Plain { base } => base * (0.94 + 0.1 * fbm(p * 8.0, seed)),
            TableStyle::Tiles { a, b, size_m } => {
                let q = p / size_m;
                let (fx, fy) = (q.x - q.x.floor(), q.y - q.y.floor());
                if fx < 0.03 || fy < 0.03 {
                    return Vec3::splat(0.35) * a.max(b);
                }
                let odd = (q.x.floor() as i64 + q.y.floor() as i64).rem_euclid(2) == 1;
                (if odd { b } else { a }) * (0.93 + 0.1 * fbm(p * 20.0, seed))
            }
        }
    }
}

/// A random distractor mesh (box, can or bottle-like cylinder) centred at `at` on the table.
pub(super) fn distractor_mesh(rng: &mut ChaCha8Rng, cfg: &SceneConfig, at: Vec2) -> (Mesh, f32) {
    let mut b = MeshBuilder::new();
    let palette = [
        Vec3::new(0.8, 0.15, 0.12),
        Vec3::new(0.15, 0.35, 0.75),
        Vec3::new(0.95, 0.8, 0.15),
        Vec3::new(0.2, 0.55, 0.25),
        Vec3::new(0.9, 0.9, 0.88),
        Vec3::new(0.55, 0.35, 0.6),
        Vec3::new(0.25, 0.25, 0.27),
        Vec3::new(0.85, 0.5, 0.2),
    ];
    let colour = palette[rng.random_range(0..palette.len())];
    let accent = palette[rng.random_range(0..palette.len())];
    let size = rng.random_range(cfg.distractor_size_m[0]..cfg.distractor_size_m[1]);
    let height = rng.random_range(cfg.distractor_height_m[0]..cfg.distractor_height_m[1]);
    let yaw = rng.random_range(0.0..TAU);
    let stripe_z = rng.random_range(-0.3..0.3f32);
    if rng.random_bool(0.5) {
        let half = Vec3::new(size * 0.5, size * rng.random_range(0.3..0.5), height * 0.5);
        b.rounded_box(
            Frame::new(Mat3::from_rotation_z(yaw), Vec3::new(at.x, at.y, half.z)),
            half,
            0.002,
            0.006,
            |p, _| {
                if (p.z / half.z - stripe_z).abs() < 0.15 {
                    accent
                } else {
                    colour
                }
            },
        );
        let (mesh, _) = b.finish();
        (mesh, Vec2::new(half.x, half.y).length())
    } else {
        let r = size * 0.35;
        let prof = MeshBuilder::cylinder_profile(r, height);
        b.lathe(
            Frame::new(Mat3::from_rotation_z(yaw), Vec3::new(at.x, at.y, 0.0)),
            prof.len(),
            40,
            |i, a| {
                let z = prof[i].1 / height;
                let c = if (z - 0.5 - stripe_z).abs() < 0.2 && a < 4.0 {
                    accent
                } else {
                    colour
                };
                (prof[i].0, prof[i].1, c)
            },
        );
        let (mesh, _) = b.finish();
        (mesh, r)
    }
}
