//! One synthetic capture scene: the object of interest placed on a textured table among
//! distractors under one key light, and the RGB-D camera model that images it (Lambert plus a
//! little specular, hard shadows, vignetting and sensor noise; a depth sensor with z²-growing
//! noise, stereo occlusion shadows, holes at edges and on dark, specular and grazing
//! surfaces, and random dropouts).
//!
//! World frame = table frame: the table is the plane z = 0, z up.
//!
//! This module owns the scene (instances, lights, materials) and its rendering into a
//! [`CleanView`]; `table` holds the table styles and the distractors, `sensor` the sRGB
//! encoding and the colour and depth sensor models that turn a clean view into a capture.

mod sensor;
mod table;

pub use sensor::{finish_rgb, lin, sensor_depth, SrgbEncoder};
pub use table::TableStyle;

use super::config::{LightingConfig, SceneConfig};
use super::objects::{DemoObject, PART_FLEX, PART_RIGID};
use crate::geometry::{Intrinsics, Pose};
use crate::mesh::Mesh;
use crate::render::raycast::{RayCaster, RayHit};
use glam::{Mat3, Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f32::consts::TAU;
use table::distractor_mesh;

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
