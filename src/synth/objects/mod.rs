//! The six procedural demo objects: two instances of each of PartPose's three categories of
//! multi-part deformable objects (pouch drink, cable-attached appliance, string-like). Each is
//! a rigid part (the one whose pose is estimated) plus a flexible part whose shape is set by a
//! [`Deformation`]. The mesh frame is fixed to the rigid part: its origin is the centre of the
//! rigid part's bounding box, z is the table normal when the object rests, so a pattern's
//! placement on the table is a yaw and a position.
//!
//! Every rigid part carries asymmetric features (printed labels, coloured bands, moulded tabs,
//! polarised prongs) so that its pose is unique. Sizes are those of real products.
//!
//! This module owns the model every object shares (categories, deformations, designs, rest
//! poses, [`DemoObject`] and [`build_design`]) and the painting helpers; the part builders
//! live in `pouch` (pouch drinks), `line` (cables and straps), `families` (the variant
//! families' parametric rigid parts) and `demo` (the six scanned demo objects).

mod demo;
mod families;
mod line;
mod pouch;

pub use demo::{build, category, random_deformation, scanned, DEMO_OBJECT_IDS};
pub use families::{Bump, CarabinerSpec, HousingSpec, PlateSpec, Print, Prongs};
pub use line::LineSpec;
pub use pouch::PouchSpec;

use super::builder::MeshBuilder;
use crate::mesh::Mesh;
use demo::{adapter_rigid, buckle_rigid, power_strip_rigid, tag_rigid};
use families::{carabiner_rigid, housing_rigid, plate_rigid};
use glam::{Mat3, Vec2, Vec3};
use line::{flex_line, flex_path, path_crosses, path_is_clear, path_is_clear_of_itself, Drape};
use pouch::{pouch_body, pouch_rigid};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f32::consts::TAU;

/// Triangle label of the rigid part.
pub const PART_RIGID: u32 = 1;
/// Triangle label of the flexible part.
pub const PART_FLEX: u32 = 2;

/// Vertex spacing on painted rigid surfaces: fine enough for 2 mm print details.
const RIGID_CELL_M: f32 = 0.0025;
/// Flexible parts lie this far above the table so their depth never z-fights with it.
const TABLE_CLEARANCE_M: f32 = 0.0003;
/// Arc-length step of cable and strap paths.
const PATH_STEP_M: f32 = 0.002;
/// Distance over which a cable or strap drops from its exit point to the table.
const DROP_LENGTH_M: f32 = 0.035;
/// A path may not come closer than this to the rigid part's footprint, nor to itself.
const PATH_CLEARANCE_M: f32 = 0.003;
/// Path samples closer than this in arc length are neighbours, not a self-crossing.
const SELF_CROSSING_ARC_M: f32 = 0.03;
/// Mean distance a pattern's cable or strap must keep from its scanned shape.
const MIN_PATTERN_SHIFT_M: f32 = 0.06;
/// At this arc length from the rigid part a pattern's path must be at least
/// `MIN_NEAR_SHIFT_M` from the scanned one.
const NEAR_ARC_M: f32 = 0.1;
const MIN_NEAR_SHIFT_M: f32 = 0.03;
/// Arc length at which a cable or strap makes its initial turn.
const TURN_AT_M: f32 = 0.014;
/// Tries at drawing a non-colliding random cable/strap shape before a straight-ish fallback.
const PATH_TRIES: usize = 64;

/// PartPose's three categories of multi-part deformable objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Category {
    PouchDrink,
    CableAttached,
    StringLike,
}

impl Category {
    pub fn name(&self) -> &'static str {
        match self {
            Category::PouchDrink => "pouch_drink",
            Category::CableAttached => "cable_attached",
            Category::StringLike => "string_like",
        }
    }
}

/// The shape of an object's flexible part. Pouch bodies use the bend/twist/squash fields;
/// cables and straps use the heading and curvature harmonics of their path on the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Deformation {
    /// Pouch: how far the far end of the body curls up off the table (radians).
    pub bend_rad: f32,
    /// Pouch: twist of the body about its long axis, tip relative to the seal (radians).
    pub twist_rad: f32,
    /// Pouch: sideways fold of the body (radians).
    pub yaw_bend_rad: f32,
    /// Pouch: thickness factor (1 = as scanned; the width grows as it is squashed).
    pub squash: f32,
    /// Pouch: depth of a squeeze dent in the body, 0..1.
    pub dent: f32,
    /// Cable/strap: turn of the path right after it leaves the rigid part (radians).
    pub heading_rad: f32,
    /// Cable/strap: curvature harmonics (1/m) along the path.
    pub curvature_per_m: [f32; 3],
    /// Cable/strap: the harmonics' phases (radians).
    pub phase_rad: [f32; 3],
}

impl Deformation {
    /// The shape the committed ("scanned") mesh was captured in.
    pub fn scanned(category: Category) -> Self {
        let base = Deformation {
            bend_rad: 0.0,
            twist_rad: 0.0,
            yaw_bend_rad: 0.0,
            squash: 1.0,
            dent: 0.0,
            heading_rad: 0.0,
            curvature_per_m: [0.0; 3],
            phase_rad: [0.0; 3],
        };
        match category {
            Category::PouchDrink => base,
            Category::CableAttached => Deformation {
                heading_rad: 0.35,
                curvature_per_m: [9.0, -6.0, 4.0],
                phase_rad: [0.3, 1.1, 2.0],
                ..base
            },
            Category::StringLike => Deformation {
                heading_rad: -0.25,
                curvature_per_m: [5.0, -3.0, 2.0],
                phase_rad: [0.5, 2.1, 0.7],
                ..base
            },
        }
    }

    /// A random shape for a capture pattern, clearly different from the scanned one.
    pub fn random(category: Category, rng: &mut impl Rng) -> Self {
        let mut d = Self::scanned(category);
        match category {
            Category::PouchDrink => {
                d.bend_rad = rng.random_range(0.15..0.6);
                d.twist_rad = rng.random_range(-0.45..0.45);
                d.yaw_bend_rad = rng.random_range(-0.35..0.35);
                d.squash = rng.random_range(0.55..1.0);
                d.dent = rng.random_range(0.0..0.6);
            }
            Category::CableAttached | Category::StringLike => {
                // Straps resist bending within their plane; cables curl freely.
                let (heading, curvature) = if category == Category::CableAttached {
                    (1.3, 20.0)
                } else {
                    (0.9, 10.0)
                };
                d.random_line(heading, curvature, rng);
            }
        }
        d
    }

    /// A random cable or strap path: initial turn up to `heading` rad, curvature harmonics up
    /// to `curvature` 1/m (a stiff strap has a small one).
    fn random_line(&mut self, heading: f32, curvature: f32, rng: &mut impl Rng) {
        self.heading_rad = rng.random_range(-heading..heading);
        for k in 0..3 {
            self.curvature_per_m[k] = rng.random_range(-curvature..curvature);
            self.phase_rad[k] = rng.random_range(0.0..TAU);
        }
    }
}

/// What an object is made of: a pouch (cap and fitment on a film body) or a rigid part on a
/// cable or strap. The demo's six objects and every drawn variant are one of these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Design {
    Pouch(PouchSpec),
    Line { rigid: RigidShape, line: LineSpec },
}

/// The rigid part of a cable or strap object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RigidShape {
    /// The demo's hand-modelled parts (objects 3–6).
    DemoAdapter,
    DemoPowerStrip,
    DemoBuckle,
    DemoTag,
    /// A charger, adapter or junction box: a printed box with prongs and a strain relief.
    Housing(HousingSpec),
    /// A buckle, clip or tag: a flat printed plate with moulded bumps and a strap bar.
    Plate(PlateSpec),
    /// A D-shaped ring with a gate.
    Carabiner(CarabinerSpec),
}

impl Design {
    pub fn category(&self) -> Category {
        match self {
            Design::Pouch(_) => Category::PouchDrink,
            Design::Line { rigid, .. } => match rigid {
                RigidShape::DemoAdapter | RigidShape::DemoPowerStrip | RigidShape::Housing(_) => {
                    Category::CableAttached
                }
                _ => Category::StringLike,
            },
        }
    }
}

/// How the rigid part lies in one capture: its rotation from the mesh frame (a rotation about
/// the cable's exit axis puts another face down; a small tilt leans it on its flexible part),
/// and whether the cable or strap is drawn across the top of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rest {
    pub rotation: Mat3,
    pub crossing: bool,
}

impl Rest {
    /// The pose the mesh was scanned in: resting on its bottom face.
    pub const SCANNED: Rest = Rest {
        rotation: Mat3::IDENTITY,
        crossing: false,
    };
}

/// One demo object in one shape: its mesh (mesh frame = rigid-part frame, metres) and which
/// triangles are rigid.
#[derive(Debug, Clone)]
pub struct DemoObject {
    pub obj_id: u32,
    pub category: Category,
    pub mesh: Mesh,
    /// [`PART_RIGID`] or [`PART_FLEX`] per triangle.
    pub part_labels: Vec<u32>,
    /// Centre of the rigid part's bounding box in the mesh frame (the origin, by construction).
    pub rigid_center: Vec3,
    /// Half size of the rigid part's bounding box.
    pub rigid_half_size: Vec3,
    /// Height of the mesh origin above the table when the object rests on it.
    pub rest_height_m: f32,
    /// Rotation of the mesh frame in the rest pose it was built in (identity when scanned).
    pub rest_rotation: Mat3,
    /// Direction in which the flexible part leaves the rigid part (mesh frame).
    pub exit_dir: Vec3,
}

impl DemoObject {
    pub fn triangle_count(&self) -> usize {
        self.mesh.triangles.len()
    }
}

fn rigid_part(b: &mut MeshBuilder, design: &Design) -> RigidInfo {
    match design {
        Design::Pouch(s) => pouch_rigid(b, s),
        Design::Line { rigid, .. } => match rigid {
            RigidShape::DemoAdapter => adapter_rigid(b),
            RigidShape::DemoPowerStrip => power_strip_rigid(b),
            RigidShape::DemoBuckle => buckle_rigid(b),
            RigidShape::DemoTag => tag_rigid(b),
            RigidShape::Housing(h) => housing_rigid(b, h),
            RigidShape::Plate(p) => plate_rigid(b, p),
            RigidShape::Carabiner(c) => carabiner_rigid(b, c),
        },
    }
}

fn bounds_of(points: &[Vec3]) -> (Vec3, Vec3) {
    points.iter().fold(
        (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
        |(l, h), p| (l.min(*p), h.max(*p)),
    )
}

/// The rigid part in its rest pose, before the flexible part is added: what the flexible
/// part's path must know (pre-centring coordinates).
struct Posed {
    rigid: RigidInfo,
    /// Centre of the rigid part's bounding box in the mesh frame, before centring.
    centre: Vec3,
    /// Half size of that box and the exit direction, as scanned (before the rest rotation).
    half: Vec3,
    exit_dir: Vec3,
    table_z: f32,
    top_z: f32,
}

fn posed_rigid(b: &mut MeshBuilder, design: &Design, rest: &Rest) -> Posed {
    let mut rigid = rigid_part(b, design);
    let (lo, hi) = bounds_of(&b.mesh.positions);
    let centre = (lo + hi) * 0.5;
    let (half, exit_dir) = ((hi - lo) * 0.5, rigid.exit_dir);
    if rest.rotation == Mat3::IDENTITY {
        return Posed {
            rigid,
            centre,
            half,
            exit_dir,
            table_z: lo.z,
            top_z: hi.z,
        };
    }
    let r = rest.rotation;
    b.rotate_about(centre, r);
    rigid.exit = r * (rigid.exit - centre) + centre;
    rigid.exit_dir = r * rigid.exit_dir;
    let (lo, hi) = bounds_of(&b.mesh.positions);
    rigid.footprint_min = Vec2::new(lo.x, lo.y);
    rigid.footprint_max = Vec2::new(hi.x, hi.y);
    Posed {
        rigid,
        centre,
        half,
        exit_dir,
        table_z: lo.z,
        top_z: hi.z,
    }
}

/// Builds `design` in shape `deformation` and rest pose `rest`. The returned mesh is in the
/// mesh frame (origin at the rigid part's box centre, the rigid part as scanned); the rest
/// pose is in `rest_rotation` and `rest_height_m`.
pub fn build_design(
    obj_id: u32,
    design: &Design,
    deformation: &Deformation,
    rest: &Rest,
) -> DemoObject {
    let category = design.category();
    let mut b = MeshBuilder::new();
    b.set_label(PART_RIGID);
    let posed = posed_rigid(&mut b, design, rest);
    b.set_label(PART_FLEX);
    match design {
        Design::Pouch(spec) => {
            let upside_down = (rest.rotation * Vec3::Z).z < 0.0;
            pouch_body(
                &mut b,
                spec,
                &posed.rigid,
                posed.table_z,
                deformation,
                upside_down,
            )
        }
        Design::Line { line, .. } => {
            let drape = rest.crossing.then_some(Drape {
                min: posed.rigid.footprint_min,
                max: posed.rigid.footprint_max,
                top_z: posed.top_z,
            });
            let path = flex_path(line, &posed.rigid, posed.table_z, deformation, drape);
            flex_line(&mut b, line, &path);
        }
    }
    let (mut mesh, part_labels) = b.finish();
    // Put the mesh origin at the rigid part's centre and undo the rest rotation: the
    // ground-truth frame.
    let centre = posed.centre;
    if rest.rotation == Mat3::IDENTITY {
        for p in &mut mesh.positions {
            *p -= centre;
        }
    } else {
        let back = rest.rotation.transpose();
        for p in &mut mesh.positions {
            *p = back * (*p - centre);
        }
        for n in &mut mesh.normals {
            *n = back * *n;
        }
    }
    DemoObject {
        obj_id,
        category,
        mesh,
        part_labels,
        rigid_center: Vec3::ZERO,
        rigid_half_size: posed.half,
        rest_height_m: centre.z - posed.table_z,
        rest_rotation: rest.rotation,
        exit_dir: posed.exit_dir,
    }
}
/// A random shape of `design`'s flexible part in rest pose `rest`: clear of itself, clear of
/// the rigid part (or, when `rest.crossing`, passing over it), and visibly different from
/// the scanned shape. `line_limits` (initial turn in rad, curvature in 1/m) overrides the
/// category's; a stiff strap has small ones.
pub fn random_deformation_design(
    design: &Design,
    rest: &Rest,
    line_limits: Option<(f32, f32)>,
    rng: &mut impl Rng,
) -> Deformation {
    let category = design.category();
    let spec = match design {
        Design::Pouch(_) => return Deformation::random(category, rng),
        Design::Line { line, .. } => line,
    };
    let mut probe = MeshBuilder::new();
    let posed = posed_rigid(&mut probe, design, rest);
    let (rigid, table_z) = (&posed.rigid, posed.table_z);
    let scanned_path = {
        let mut p2 = MeshBuilder::new();
        let unposed = posed_rigid(&mut p2, design, &Rest::SCANNED);
        flex_path(
            spec,
            &unposed.rigid,
            unposed.table_z,
            &Deformation::scanned(category),
            None,
        )
    };
    let drape = rest.crossing.then_some(Drape {
        min: rigid.footprint_min,
        max: rigid.footprint_max,
        top_z: posed.top_z,
    });
    let tries = if rest.crossing {
        4 * PATH_TRIES
    } else {
        PATH_TRIES
    };
    for _ in 0..tries {
        let d = match line_limits {
            Some((heading, curvature)) => {
                let mut d = Deformation::scanned(category);
                d.random_line(heading, curvature, rng);
                if rest.crossing {
                    // Turn back over the part more often than a random draw would.
                    d.heading_rad += if d.heading_rad > 0.0 { 2.2 } else { -2.2 };
                }
                d
            }
            None => Deformation::random(category, rng),
        };
        let path = flex_path(spec, rigid, table_z, &d, drape);
        // A pattern must visibly differ from the scanned shape, or whole-object matching
        // would work on it by chance.
        let shift = path
            .iter()
            .zip(&scanned_path)
            .map(|(a, b)| a.distance(*b))
            .sum::<f32>()
            / path.len().max(1) as f32;
        // … and near the rigid part too, where the camera sees it.
        let near = ((NEAR_ARC_M / PATH_STEP_M) as usize).min(path.len() - 1);
        let near_shift = path[near].distance(scanned_path[near]);
        let radius = spec.half_width.max(spec.half_height);
        let clear = if rest.crossing {
            path_crosses(&path, rigid) && path_is_clear_of_itself(&path, radius)
        } else {
            path_is_clear(&path, radius, rigid)
        };
        if shift > MIN_PATTERN_SHIFT_M && near_shift > MIN_NEAR_SHIFT_M && clear {
            return d;
        }
    }
    // A gently curving path turned away from the scanned one always clears the rigid part.
    let mut d = Deformation::scanned(category);
    let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    d.heading_rad = side * rng.random_range(0.6..1.0);
    d.curvature_per_m = [side * rng.random_range(0.0..3.0), 0.0, 0.0];
    d
}

// ---------------------------------------------------------------------------------------------
// Shared colours and helpers

fn rgb(r: f32, g: f32, b: f32) -> Vec3 {
    Vec3::new(r, g, b)
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Axis-aligned rectangle test in a face's 2-D coordinates.
fn in_rect(p: Vec2, min: Vec2, max: Vec2) -> bool {
    p.x >= min.x && p.y >= min.y && p.x <= max.x && p.y <= max.y
}

/// Text-like print: thin dark lines in a rectangle, with gaps between "words".
fn text_lines(p: Vec2, min: Vec2, max: Vec2, line_pitch: f32) -> bool {
    if !in_rect(p, min, max) {
        return false;
    }
    let row = ((p.y - min.y) / line_pitch).fract();
    let word = ((p.x - min.x) / (line_pitch * 2.7) + (p.y / line_pitch).floor() * 0.37).fract();
    row < 0.45 && word < 0.78
}

/// What the flexible part attaches to: the exit point and direction on the rigid part, and
/// the rigid part's footprint for collision checks (pre-centring coordinates).
struct RigidInfo {
    exit: Vec3,
    exit_dir: Vec3,
    footprint_min: Vec2,
    footprint_max: Vec2,
}

#[cfg(test)]
mod tests {
    use super::demo::LINES;
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_object_has_a_rigid_and_a_flexible_part_of_realistic_size() {
        for id in DEMO_OBJECT_IDS {
            let o = scanned(id).unwrap();
            let tris = o.triangle_count();
            assert!(
                (5_000..=20_000).contains(&tris),
                "obj {id}: {tris} triangles"
            );
            let rigid = o.part_labels.iter().filter(|&&l| l == PART_RIGID).count();
            assert!(rigid > 500 && rigid < tris, "obj {id}: {rigid} rigid");
            let size = o.rigid_half_size * 2.0;
            assert!(
                size.max_element() > 0.025 && size.max_element() < 0.12,
                "obj {id}: {size}"
            );
            let b = o.mesh.bounds();
            assert!(
                b.size.max_element() > 0.1,
                "obj {id}: whole object {}",
                b.size
            );
            // The object rests on the table: nothing below it.
            assert!(b.min.z >= -o.rest_height_m - 1e-6, "obj {id}");
            assert_eq!(o.mesh.normals.len(), o.mesh.positions.len());
        }
    }

    #[test]
    fn patterns_move_the_flexible_part_but_not_the_rigid_part() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for id in DEMO_OBJECT_IDS {
            let a = scanned(id).unwrap();
            let d = random_deformation(id, &mut rng).unwrap();
            let b = build(id, &d).unwrap();
            assert_eq!(a.part_labels, b.part_labels);
            let mut rigid_moved = 0.0f32;
            let mut flex_moved = 0.0f32;
            for (t, tri) in a.mesh.triangles.iter().enumerate() {
                let v = tri[0] as usize;
                let dist = a.mesh.positions[v].distance(b.mesh.positions[v]);
                if a.part_labels[t] == PART_RIGID {
                    rigid_moved = rigid_moved.max(dist);
                } else {
                    flex_moved = flex_moved.max(dist);
                }
            }
            assert!(
                rigid_moved < 1e-6,
                "obj {id}: rigid part moved {rigid_moved}"
            );
            if id >= 3 {
                // Random shapes are drawn, not the fallback: the checks can be met.
                let spec = &LINES[(id - 3) as usize];
                let mut probe = MeshBuilder::new();
                let rigid = match id {
                    3 => adapter_rigid(&mut probe),
                    4 => power_strip_rigid(&mut probe),
                    5 => buckle_rigid(&mut probe),
                    _ => tag_rigid(&mut probe),
                };
                let z = probe
                    .mesh
                    .positions
                    .iter()
                    .fold(f32::MAX, |z, p| z.min(p.z));
                let cat = category(id).unwrap();
                let clear = (0..64)
                    .filter(|_| {
                        let d = Deformation::random(cat, &mut rng);
                        let path = flex_path(spec, &rigid, z, &d, None);
                        path_is_clear(&path, spec.half_width.max(spec.half_height), &rigid)
                    })
                    .count();
                assert!(
                    clear > 8,
                    "obj {id}: only {clear} of 64 random shapes are clear"
                );
            }
            assert!(
                flex_moved > 0.01,
                "obj {id}: flexible part moved only {flex_moved}"
            );
        }
    }
}
