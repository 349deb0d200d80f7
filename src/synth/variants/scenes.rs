//! A variant scene: the rest poses an instance can take (stable faces, leans), and what each
//! scene draws — sensor and depth scale, rest pose, crossing, clutter and occluders, table,
//! lights and cameras — recorded in `scene_variant.json`.

use super::super::capture::{look_at, ViewSpec};
use super::super::config::SynthConfig;
use super::super::objects::{self, Category, DemoObject, Design, Rest, PART_RIGID};
use super::super::scene::{self, ExtraMesh, Light, Material, Scene, SceneExtras, TableStyle};
use super::super::{scene_id, stream_seed};
use super::instances::{hsv, product_colour, range, sign};
use super::{draw_variant, variants, SensorModel, Variant, VariantConfig};
use crate::dataset::Split;
use crate::geometry::Pose;
use crate::mesh::Mesh;
use glam::{Mat3, Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f32::consts::{FRAC_PI_2, TAU};

const PURPOSE_PATTERN: u64 = 12;
const PURPOSE_VIEW: u64 = 13;
const PURPOSE_CLUTTER: u64 = 14;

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

pub(super) struct VariantPattern {
    pub(super) world_from_object: Pose,
    pub(super) scene: Scene,
    pub(super) views: Vec<ViewSpec>,
    pub(super) sensor: SensorModel,
    pub(super) record: SceneVariant,
}

fn occluder_mesh(rng: &mut impl Rng, height: f32) -> (Mesh, f32) {
    use super::super::builder::{Frame, MeshBuilder};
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
        let prof = MeshBuilder::cylinder_profile(r, height);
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

pub(super) fn make_variant_pattern(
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
                out.push((split, scene_id(v.obj_id, patterns, pattern), pat.record));
            }
        }
    }
    out
}
