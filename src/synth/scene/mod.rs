//! One synthetic capture scene: the object of interest placed on a textured table among
//! distractors under one key light, and the RGB-D camera model that images it (Lambert plus a
//! little specular, hard shadows, vignetting and sensor noise; a depth sensor with z²-growing
//! noise, stereo occlusion shadows, holes at edges and on dark, specular and grazing
//! surfaces, and random dropouts).
//!
//! World frame = table frame: the table is the plane z = 0, z up.

use super::builder::{Frame, MeshBuilder};
use super::objects::{DemoObject, PART_FLEX, PART_RIGID};
use super::{DepthNoiseConfig, LightingConfig, RgbNoiseConfig, SceneConfig};
use crate::geometry::{Intrinsics, Pose};
use crate::mesh::Mesh;
use crate::render::raycast::{RayCaster, RayHit};
use glam::{Mat3, Vec2, Vec3};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f32::consts::{PI, TAU};

/// First label of distractor instances (object parts use 1 and 2).
pub const DISTRACTOR_LABEL: u32 = 10;
/// Shadow rays start this far off the surface so they do not hit it again.
const SHADOW_OFFSET_M: f32 = 2e-4;
/// Screen tiles (pixels a side) of the per-view coverage masks that skip an instance's BVH.
const TILE_PX: usize = 8;
/// Table cells of the per-view shadow grids.
const SHADOW_CELL_M: f32 = 0.004;
/// Larger shadow grids (4 m at 4 mm) are not built; every table point then asks the BVH.
const MAX_SHADOW_CELLS: usize = 1024;
/// Distractor placement tries before a distractor is dropped.
const PLACEMENT_TRIES: usize = 40;
/// Stereo baseline of a RealSense D4xx (its IR pair), for occlusion shadows.
const STEREO_BASELINE_M: f32 = 0.05;

#[derive(Debug, Clone, Copy)]
pub struct Material {
    pub specular: f32,
    pub shininess: f32,
}

/// One mesh of the scene in world coordinates, colours already linear.
struct Instance {
    caster: RayCaster,
    /// AABB for shadow-ray early outs.
    lo: Vec3,
    hi: Vec3,
}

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

/// The light of a scene: a directional key light (with shadows), ambient sky, and up to two
/// fill lights without shadows (unit direction towards the light, linear RGB; zero = off).
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// Unit vector from the surface towards the light (world).
    pub towards: Vec3,
    /// Linear RGB radiance scale of the key light.
    pub key: Vec3,
    pub ambient: Vec3,
    pub fill: [(Vec3, Vec3); 2],
}

pub struct Scene {
    instances: Vec<Instance>,
    table: TableStyle,
    table_seed: u32,
    pub light: Light,
    materials: LabelMaterials,
}

#[derive(Debug, Clone, Copy)]
struct LabelMaterials {
    rigid: Material,
    flex: Material,
    distractor: Material,
    table: Material,
}

impl LabelMaterials {
    fn of(&self, label: u32) -> Material {
        match label {
            PART_RIGID => self.rigid,
            PART_FLEX => self.flex,
            _ => self.distractor,
        }
    }
}

/// What one view produced before noise: linear colour, true depth and labels, plus what the
/// depth sensor model needs to know about each pixel.
pub struct CleanView {
    pub width: usize,
    pub height: usize,
    pub colour: Vec<Vec3>,
    /// Camera-space z (m); every pixel sees the table at least.
    pub depth_m: Vec<f32>,
    /// 0 = table, [`PART_RIGID`], [`PART_FLEX`], distractors from [`DISTRACTOR_LABEL`].
    pub label: Vec<u32>,
    albedo_luma: Vec<f32>,
    specular: Vec<f32>,
    cos_view: Vec<f32>,
}

fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Linear → 8-bit sRGB through a table: the per-pixel `powf` would dominate the shading.
pub struct SrgbEncoder {
    lut: Vec<u8>,
}

const SRGB_LUT_SIZE: usize = 4096;

impl SrgbEncoder {
    pub fn new() -> Self {
        let lut = (0..SRGB_LUT_SIZE)
            .map(|i| {
                let c = i as f32 / (SRGB_LUT_SIZE - 1) as f32;
                (linear_to_srgb(c) * 255.0).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        SrgbEncoder { lut }
    }
    /// 8-bit sRGB of a linear value, plus `noise` in 8-bit units.
    pub fn encode(&self, linear: f32, noise: f32) -> u8 {
        let i = (linear.clamp(0.0, 1.0) * (SRGB_LUT_SIZE - 1) as f32) as usize;
        (self.lut[i] as f32 + noise).round().clamp(0.0, 255.0) as u8
    }
}

impl Default for SrgbEncoder {
    fn default() -> Self {
        Self::new()
    }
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

/// sRGB-encoded colour to linear.
pub fn lin(c: Vec3) -> Vec3 {
    Vec3::new(
        srgb_to_linear(c.x),
        srgb_to_linear(c.y),
        srgb_to_linear(c.z),
    )
}

impl TableStyle {
    fn random(rng: &mut ChaCha8Rng) -> Self {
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
    fn albedo(&self, p: Vec2, seed: u32) -> Vec3 {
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
fn distractor_mesh(rng: &mut ChaCha8Rng, cfg: &SceneConfig, at: Vec2) -> (Mesh, f32) {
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
        let prof = [
            (0.0, 0.0),
            (r, 0.0),
            (r, 0.0),
            (r, height),
            (r, height),
            (0.0, height),
        ];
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

/// A mesh to place on the table (centred on the z axis, resting on z = 0, sRGB colours):
/// turned by a random yaw and put at a random point `ring` metres from the object's centre,
/// clear of the object and of what is already placed.
pub struct ExtraMesh {
    pub mesh: Mesh,
    /// Radius of its footprint.
    pub radius: f32,
    pub ring: [f32; 2],
}

/// What a variant scene adds to or replaces in the demo's: more meshes (same-category
/// distractors, occluders; world coordinates, sRGB colours), the table, the light and the
/// rigid part's material.
#[derive(Default)]
pub struct SceneExtras {
    pub meshes: Vec<ExtraMesh>,
    pub table: Option<TableStyle>,
    pub light: Option<Light>,
    pub rigid_material: Option<Material>,
}

impl Scene {
    /// Builds a pattern's scene: the object (in its pattern shape) at `world_from_object`,
    /// distractors around it, a table style and a key light.
    pub fn build(
        object: &DemoObject,
        world_from_object: &Pose,
        rng: &mut ChaCha8Rng,
        scene_cfg: &SceneConfig,
        light_cfg: &LightingConfig,
    ) -> Scene {
        Self::build_with(
            object,
            world_from_object,
            rng,
            scene_cfg,
            light_cfg,
            SceneExtras::default(),
        )
    }

    /// [`Scene::build`] plus `extras`.
    pub fn build_with(
        object: &DemoObject,
        world_from_object: &Pose,
        rng: &mut ChaCha8Rng,
        scene_cfg: &SceneConfig,
        light_cfg: &LightingConfig,
        extras: SceneExtras,
    ) -> Scene {
        let mut instances = Vec::new();
        let mut obj_mesh = object.mesh.clone();
        for p in &mut obj_mesh.positions {
            *p = world_from_object.transform_point(*p);
        }
        for n in &mut obj_mesh.normals {
            *n = world_from_object.transform_vector(*n);
        }
        for c in &mut obj_mesh.colors {
            *c = lin(*c);
        }
        // Footprint samples of the object for distractor clearance.
        let footprint: Vec<Vec2> = obj_mesh
            .positions
            .iter()
            .step_by(7)
            .map(|p| Vec2::new(p.x, p.y))
            .collect();
        if let Some(inst) = instance(&obj_mesh, object.part_labels.clone()) {
            instances.push(inst);
        }
        let centre = world_from_object.translation;
        let centre = Vec2::new(centre.x, centre.y);
        let n_distractors = rng.random_range(
            scene_cfg.distractors[0]..=scene_cfg.distractors[1].max(scene_cfg.distractors[0]),
        );
        let mut placed: Vec<(Vec2, f32)> = Vec::new();
        for k in 0..n_distractors {
            for _ in 0..PLACEMENT_TRIES {
                let ang = rng.random_range(0.0..TAU);
                let dist = rng
                    .random_range(scene_cfg.distractor_ring_m[0]..scene_cfg.distractor_ring_m[1]);
                let at = centre + Vec2::new(ang.cos(), ang.sin()) * dist;
                let (mut mesh, radius) = distractor_mesh(rng, scene_cfg, at);
                let clear = radius + scene_cfg.clearance_m;
                if footprint.iter().any(|p| p.distance(at) < clear)
                    || placed.iter().any(|(q, r)| q.distance(at) < r + clear)
                {
                    continue;
                }
                for c in &mut mesh.colors {
                    *c = lin(*c);
                }
                let labels = vec![DISTRACTOR_LABEL + k; mesh.triangles.len()];
                if let Some(inst) = instance(&mesh, labels) {
                    instances.push(inst);
                }
                placed.push((at, radius));
                break;
            }
        }
        for (k, extra) in extras.meshes.into_iter().enumerate() {
            for _ in 0..PLACEMENT_TRIES {
                let ang = rng.random_range(0.0..TAU);
                let dist = rng.random_range(extra.ring[0]..extra.ring[1]);
                let at = centre + Vec2::new(ang.cos(), ang.sin()) * dist;
                let clear = extra.radius + scene_cfg.clearance_m;
                if footprint.iter().any(|p| p.distance(at) < clear)
                    || placed.iter().any(|(q, r)| q.distance(at) < r + clear)
                {
                    continue;
                }
                let pose = Pose::new(
                    Mat3::from_rotation_z(rng.random_range(0.0..TAU)),
                    Vec3::new(at.x, at.y, 0.0),
                );
                let mut mesh = extra.mesh.transformed(&pose);
                for c in &mut mesh.colors {
                    *c = lin(*c);
                }
                let labels = vec![DISTRACTOR_LABEL + 100 + k as u32; mesh.triangles.len()];
                if let Some(inst) = instance(&mesh, labels) {
                    instances.push(inst);
                }
                placed.push((at, extra.radius));
                break;
            }
        }
        let table = TableStyle::random(rng);
        let table_seed = rng.random::<u32>();
        let elev = rng
            .random_range(light_cfg.key_elevation_deg[0]..=light_cfg.key_elevation_deg[1])
            .to_radians();
        let azim = rng.random_range(0.0..TAU);
        let towards = Vec3::new(elev.cos() * azim.cos(), elev.cos() * azim.sin(), elev.sin());
        let temp = rng.random_range(light_cfg.temperature_k[0]..=light_cfg.temperature_k[1]);
        let w = ((temp - 3000.0) / 3500.0).clamp(0.0, 1.0);
        let tint = Vec3::new(1.0, 0.78, 0.55).lerp(Vec3::new(0.97, 0.98, 1.0), w);
        let intensity = rng.random_range(light_cfg.key_intensity[0]..=light_cfg.key_intensity[1]);
        let ambient = rng.random_range(light_cfg.ambient[0]..=light_cfg.ambient[1]);
        Scene {
            instances,
            table: extras.table.unwrap_or(table),
            table_seed,
            light: extras.light.unwrap_or(Light {
                towards,
                key: tint * intensity,
                ambient: Vec3::new(0.92, 0.96, 1.05) * ambient,
                fill: [(Vec3::Z, Vec3::ZERO); 2],
            }),
            materials: LabelMaterials {
                rigid: extras.rigid_material.unwrap_or(Material {
                    specular: light_cfg.specular,
                    shininess: light_cfg.shininess,
                }),
                flex: Material {
                    specular: light_cfg.specular * 0.5,
                    shininess: light_cfg.shininess * 0.4,
                },
                distractor: Material {
                    specular: light_cfg.specular * 0.8,
                    shininess: light_cfg.shininess,
                },
                table: Material {
                    specular: light_cfg.table_specular,
                    shininess: 12.0,
                },
            },
        }
    }

    /// Whether a point on the table is in shadow: only instances whose shadow grid marks its
    /// cell are asked.
    fn table_shadowed(&self, p: Vec3, dir: Vec3, grids: &[ShadowGrid]) -> bool {
        self.instances
            .iter()
            .zip(grids)
            .any(|(inst, g)| g.may_shadow(p) && inst.caster.occluded(p, dir, f32::INFINITY))
    }

    fn shadowed(&self, p: Vec3, dir: Vec3) -> bool {
        let inv = dir.recip();
        self.instances.iter().any(|inst| {
            // Slab test against the instance box before walking its tree.
            let t0 = (inst.lo - p) * inv;
            let t1 = (inst.hi - p) * inv;
            let near = t0.min(t1).max_element().max(0.0);
            let far = t0.max(t1).min_element();
            near <= far && inst.caster.occluded(p, dir, f32::INFINITY)
        })
    }

    /// Ray-casts one view under `light` (the scene's light, varied per view).
    pub fn render(&self, k: &Intrinsics, world_from_camera: &Pose, light: &Light) -> CleanView {
        let (w, h) = (k.width as usize, k.height as usize);
        let camera_from_world = world_from_camera.inverse();
        let boxes: Vec<Option<(u32, u32, u32, u32)>> = self
            .instances
            .iter()
            .map(|i| i.caster.screen_box(k, &camera_from_world))
            .collect();
        let coverage: Vec<Option<Vec<bool>>> = self
            .instances
            .iter()
            .map(|i| screen_coverage(&i.caster, k, &camera_from_world))
            .collect();
        let tiles_x = w.div_ceil(TILE_PX);
        let grids: Vec<ShadowGrid> = self
            .instances
            .iter()
            .map(|i| ShadowGrid::new(&i.caster, light.towards))
            .collect();
        let origin = world_from_camera.translation;
        let n = w * h;
        let mut out = CleanView {
            width: w,
            height: h,
            colour: vec![Vec3::ZERO; n],
            depth_m: vec![0.0; n],
            label: vec![0; n],
            albedo_luma: vec![0.0; n],
            specular: vec![0.0; n],
            cos_view: vec![1.0; n],
        };
        let light = *light;
        for v in 0..h {
            for u in 0..w {
                let d_cam = k.ray(Vec2::new(u as f32, v as f32));
                let dir = world_from_camera.transform_vector(d_cam);
                let mut t_best = if dir.z < 0.0 {
                    -origin.z / dir.z
                } else {
                    f32::INFINITY
                };
                let mut best: Option<(usize, RayHit)> = None;
                for (ii, inst) in self.instances.iter().enumerate() {
                    let Some((u0, v0, u1, v1)) = boxes[ii] else {
                        continue;
                    };
                    if (u as u32) < u0 || (u as u32) > u1 || (v as u32) < v0 || (v as u32) > v1 {
                        continue;
                    }
                    if let Some(tiles) = &coverage[ii] {
                        if !tiles[(v / TILE_PX) * tiles_x + u / TILE_PX] {
                            continue;
                        }
                    }
                    if let Some(hit) = inst.caster.intersect(origin, dir, t_best) {
                        t_best = hit.t;
                        best = Some((ii, hit));
                    }
                }
                if !t_best.is_finite() {
                    continue;
                }
                let p = origin + dir * t_best;
                let view = -dir.normalize();
                let (albedo, mut normal, label, mat) = match &best {
                    Some((ii, hit)) => {
                        let c = &self.instances[*ii].caster;
                        let label = c.label(hit.triangle);
                        (
                            c.color_at(hit),
                            c.normal_at(hit),
                            label,
                            self.materials.of(label),
                        )
                    }
                    None => (
                        self.table.albedo(Vec2::new(p.x, p.y), self.table_seed),
                        Vec3::Z,
                        0,
                        self.materials.table,
                    ),
                };
                if normal.dot(view) < 0.0 {
                    normal = -normal;
                }
                let ndl = normal.dot(light.towards).max(0.0);
                // Surfaces turned away from the light need no shadow ray.
                let shadow_origin = p + normal * SHADOW_OFFSET_M;
                let lit = ndl > 0.0
                    && if best.is_none() {
                        !self.table_shadowed(shadow_origin, light.towards, &grids)
                    } else {
                        !self.shadowed(shadow_origin, light.towards)
                    };
                let half = (light.towards + view).normalize_or(normal);
                let spec = if lit && ndl > 0.0 {
                    mat.specular * normal.dot(half).max(0.0).powi(mat.shininess as i32)
                } else {
                    0.0
                };
                let mut diffuse = light.ambient + light.key * (ndl * if lit { 1.0 } else { 0.0 });
                let mut spec_light = light.key * spec;
                for (towards, radiance) in light.fill {
                    if radiance == Vec3::ZERO {
                        continue;
                    }
                    let nf = normal.dot(towards).max(0.0);
                    diffuse += radiance * nf;
                    let hf = (towards + view).normalize_or(normal);
                    if nf > 0.0 {
                        spec_light += radiance
                            * (mat.specular * normal.dot(hf).max(0.0).powi(mat.shininess as i32));
                    }
                }
                let colour = albedo * diffuse + spec_light;
                let i = v * w + u;
                out.colour[i] = colour;
                out.depth_m[i] = t_best;
                out.label[i] = label;
                out.albedo_luma[i] = albedo.dot(Vec3::new(0.2126, 0.7152, 0.0722));
                out.specular[i] = spec;
                out.cos_view[i] = normal.dot(view).abs();
            }
        }
        out
    }
}

impl Scene {
    /// Labels of the object alone (no clutter, no table): 0 or its part label per pixel.
    /// Gives the object's full silhouette for visible fractions.
    pub fn object_labels(&self, k: &Intrinsics, world_from_camera: &Pose) -> Vec<u32> {
        let (w, h) = (k.width as usize, k.height as usize);
        let mut out = vec![0u32; w * h];
        let Some(inst) = self.instances.first() else {
            return out;
        };
        let camera_from_world = world_from_camera.inverse();
        let Some((u0, v0, u1, v1)) = inst.caster.screen_box(k, &camera_from_world) else {
            return out;
        };
        let origin = world_from_camera.translation;
        for v in v0 as usize..=(v1 as usize).min(h - 1) {
            for u in u0 as usize..=(u1 as usize).min(w - 1) {
                let dir = world_from_camera.transform_vector(k.ray(Vec2::new(u as f32, v as f32)));
                if let Some(hit) = inst.caster.intersect(origin, dir, f32::INFINITY) {
                    out[v * w + u] = inst.caster.label(hit.triangle);
                }
            }
        }
        out
    }
}

/// Screen tiles of `TILE_PX`² pixels that can see an instance: the union of its triangles'
/// projected bounding boxes. `None` when a vertex is behind the camera (test every pixel).
fn screen_coverage(
    caster: &RayCaster,
    k: &Intrinsics,
    camera_from_world: &Pose,
) -> Option<Vec<bool>> {
    let (w, h) = (k.width as usize, k.height as usize);
    let (tx, ty) = (w.div_ceil(TILE_PX), h.div_ceil(TILE_PX));
    let mut uv = Vec::with_capacity(caster.positions().len());
    for p in caster.positions() {
        let q = camera_from_world.transform_point(*p);
        if q.z <= 1e-4 {
            return None;
        }
        uv.push(Vec2::new(k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy));
    }
    let mut tiles = vec![false; tx * ty];
    for t in caster.triangles() {
        let (a, b, c) = (uv[t[0] as usize], uv[t[1] as usize], uv[t[2] as usize]);
        let lo = a.min(b).min(c) - Vec2::ONE;
        let hi = a.max(b).max(c) + Vec2::ONE;
        if hi.x < 0.0 || hi.y < 0.0 || lo.x > w as f32 || lo.y > h as f32 {
            continue;
        }
        let x0 = (lo.x.max(0.0) as usize / TILE_PX).min(tx - 1);
        let x1 = (hi.x.min(w as f32 - 1.0).max(0.0) as usize / TILE_PX).min(tx - 1);
        let y0 = (lo.y.max(0.0) as usize / TILE_PX).min(ty - 1);
        let y1 = (hi.y.min(h as f32 - 1.0).max(0.0) as usize / TILE_PX).min(ty - 1);
        for y in y0..=y1 {
            tiles[y * tx + x0..=y * tx + x1].fill(true);
        }
    }
    Some(tiles)
}

/// Table cells an instance can shadow under one light: its triangles projected along the
/// light onto z = 0, rasterised as bounding boxes into `SHADOW_CELL_M` cells.
struct ShadowGrid {
    min: Vec2,
    nx: usize,
    ny: usize,
    cells: Vec<bool>,
}

impl ShadowGrid {
    fn new(caster: &RayCaster, towards: Vec3) -> ShadowGrid {
        let all = ShadowGrid {
            min: Vec2::ZERO,
            nx: 0,
            ny: 0,
            cells: Vec::new(),
        };
        if towards.z < 0.05 {
            return all;
        }
        let slope = Vec2::new(towards.x, towards.y) / towards.z;
        let q: Vec<Vec2> = caster
            .positions()
            .iter()
            .map(|p| Vec2::new(p.x, p.y) - slope * p.z)
            .collect();
        let Some(first) = q.first() else {
            return all;
        };
        let (lo, hi) = q
            .iter()
            .fold((*first, *first), |(l, h), p| (l.min(*p), h.max(*p)));
        let min = lo - Vec2::splat(2.0 * SHADOW_CELL_M);
        let nx = ((hi.x - min.x) / SHADOW_CELL_M) as usize + 3;
        let ny = ((hi.y - min.y) / SHADOW_CELL_M) as usize + 3;
        if nx > MAX_SHADOW_CELLS || ny > MAX_SHADOW_CELLS {
            return all;
        }
        let mut cells = vec![false; nx * ny];
        let cell = |p: Vec2| -> (usize, usize) {
            let c = (p - min) / SHADOW_CELL_M;
            (
                (c.x.max(0.0) as usize).min(nx - 1),
                (c.y.max(0.0) as usize).min(ny - 1),
            )
        };
        for t in caster.triangles() {
            let (a, b, c) = (q[t[0] as usize], q[t[1] as usize], q[t[2] as usize]);
            // One cell of padding covers the shadow ray's offset off the table.
            let (x0, y0) = cell(a.min(b).min(c) - Vec2::splat(SHADOW_CELL_M));
            let (x1, y1) = cell(a.max(b).max(c) + Vec2::splat(SHADOW_CELL_M));
            for y in y0..=y1 {
                cells[y * nx + x0..=y * nx + x1].fill(true);
            }
        }
        ShadowGrid { min, nx, ny, cells }
    }

    /// False only where the instance certainly casts no shadow (an empty grid means "ask").
    fn may_shadow(&self, p: Vec3) -> bool {
        if self.cells.is_empty() {
            return true;
        }
        let c = (Vec2::new(p.x, p.y) - self.min) / SHADOW_CELL_M;
        if c.x < 0.0 || c.y < 0.0 {
            return false;
        }
        let (x, y) = (c.x as usize, c.y as usize);
        x < self.nx && y < self.ny && self.cells[y * self.nx + x]
    }
}

fn instance(mesh: &Mesh, labels: Vec<u32>) -> Option<Instance> {
    let caster = RayCaster::with_labels(mesh, labels).ok()?;
    let (lo, hi) = caster.bounds()?;
    Some(Instance { caster, lo, hi })
}

/// Final 8-bit RGB: vignetting, per-channel gain jitter and Gaussian sensor noise.
pub fn finish_rgb(
    view: &CleanView,
    encoder: &SrgbEncoder,
    cfg: &RgbNoiseConfig,
    noise: bool,
    seed: u64,
) -> Vec<u8> {
    let (w, h) = (view.width, view.height);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let gain = if noise {
        Vec3::new(
            1.0 + rng.random_range(-cfg.gain_jitter..=cfg.gain_jitter),
            1.0 + rng.random_range(-cfg.gain_jitter..=cfg.gain_jitter),
            1.0 + rng.random_range(-cfg.gain_jitter..=cfg.gain_jitter),
        )
    } else {
        Vec3::ONE
    };
    let mut out = vec![0u8; w * h * 3];
    let (cx, cy) = (w as f32 * 0.5, h as f32 * 0.5);
    let r2max = cx * cx + cy * cy;
    for v in 0..h {
        rng.set_stream(v as u64 + 1);
        for u in 0..w {
            let i = v * w + u;
            let r2 = ((u as f32 - cx).powi(2) + (v as f32 - cy).powi(2)) / r2max;
            let c = view.colour[i] * gain * (1.0 - cfg.vignetting * r2);
            for ch in 0..3 {
                let nz = if noise {
                    gaussian_from_bits(rng.next_u64()) * cfg.sigma_8bit
                } else {
                    0.0
                };
                out[3 * i + ch] = encoder.encode(c[ch], nz);
            }
        }
    }
    out
}

/// An approximately standard normal sample from 64 random bits: the sum of four 16-bit
/// uniforms (Irwin–Hall), rescaled. Sensor noise needs the bell shape, not exact tails, and
/// this is ~10× cheaper than Box–Muller's log and cos per pixel.
fn gaussian_from_bits(bits: u64) -> f32 {
    let sum = (bits & 0xffff) + ((bits >> 16) & 0xffff) + ((bits >> 32) & 0xffff) + (bits >> 48);
    // Mean 2, variance 4/12 for four U(0,1).
    (sum as f32 / 65536.0 - 2.0) * 3.0f32.sqrt()
}

/// A uniform in [0, 1) from 16 bits.
fn unit16(bits: u64) -> f32 {
    (bits & 0xffff) as f32 / 65536.0
}

/// The depth a RealSense-like sensor reports (metres, 0 = no reading).
pub fn sensor_depth(
    view: &CleanView,
    k: &Intrinsics,
    cfg: &DepthNoiseConfig,
    noise: bool,
    seed: u64,
) -> Vec<f32> {
    let (w, h) = (view.width, view.height);
    let z = &view.depth_m;
    if !noise {
        return z.clone();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = vec![0.0f32; w * h];
    let fb = k.fx * STEREO_BASELINE_M;
    let mut disparity = vec![0.0f32; w];
    let mut occluder = vec![f32::NEG_INFINITY; w];
    for v in 0..h {
        rng.set_stream(v as u64 + 1);
        let row = &z[v * w..(v + 1) * w];
        // Stereo occlusion: the second camera (to the right) cannot see pixel u when some
        // pixel u + s has a disparity larger by more than s. Sweep right to left keeping
        // max_s (d[u + s] − s), so the test is O(1) per pixel.
        for u in 0..w {
            disparity[u] = if row[u] > 0.0 { fb / row[u] } else { 0.0 };
        }
        let mut best = f32::NEG_INFINITY;
        for u in (0..w).rev() {
            occluder[u] = best;
            best = best.max(disparity[u]) - 1.0;
        }
        for u in 0..w {
            let i = v * w + u;
            let z0 = z[i];
            // Draw the same random bits for every pixel so streams never shift with content.
            let bits = rng.next_u64();
            let g = gaussian_from_bits(rng.next_u64());
            let (r_edge, r_dark, r_spec, r_drop) = (
                unit16(bits),
                unit16(bits >> 16),
                unit16(bits >> 32),
                unit16(bits >> 48),
            );
            if !(cfg.min_range_m..=cfg.max_range_m).contains(&z0) {
                continue;
            }
            let mut jump = 0.0f32;
            for (du, dv) in [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)] {
                let (uu, vv) = (u as i32 + du, v as i32 + dv);
                if uu >= 0 && vv >= 0 && (uu as usize) < w && (vv as usize) < h {
                    jump = jump.max((z[vv as usize * w + uu as usize] - z0).abs());
                }
            }
            if jump > cfg.edge_jump_rel * z0 && r_edge < cfg.edge_hole_prob {
                continue;
            }
            if cfg.stereo_shadow && occluder[u] > disparity[u] {
                continue;
            }
            if view.albedo_luma[i] < cfg.dark_luminance && r_dark < cfg.dark_hole_prob {
                continue;
            }
            if view.specular[i] > cfg.specular_threshold && r_spec < cfg.specular_hole_prob {
                continue;
            }
            if view.cos_view[i] < cfg.grazing_cos && r_edge < cfg.edge_hole_prob {
                continue;
            }
            if r_drop < cfg.dropout_prob {
                continue;
            }
            let sigma = cfg.sigma_at_1m_m * z0 * z0;
            let noisy = (z0 + g * sigma).max(0.0);
            out[i] = if cfg.disparity_step_px > 0.0 && noisy > 0.0 {
                let d = (fb / noisy / cfg.disparity_step_px).round() * cfg.disparity_step_px;
                if d > 0.0 {
                    fb / d
                } else {
                    0.0
                }
            } else {
                noisy
            };
        }
    }
    out
}
