//! The six procedural demo objects: two instances of each of PartPose's three categories of
//! multi-part deformable objects (pouch drink, cable-attached appliance, string-like). Each is
//! a rigid part (the one whose pose is estimated) plus a flexible part whose shape is set by a
//! [`Deformation`]. The mesh frame is fixed to the rigid part: its origin is the centre of the
//! rigid part's bounding box, z is the table normal when the object rests, so a pattern's
//! placement on the table is a yaw and a position.
//!
//! Every rigid part carries asymmetric features (printed labels, coloured bands, moulded tabs,
//! polarised prongs) so that its pose is unique. Sizes are those of real products.

use super::builder::{Frame, MeshBuilder};
use crate::mesh::Mesh;
use glam::{Mat3, Vec2, Vec3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};

/// Triangle label of the rigid part.
pub const PART_RIGID: u32 = 1;
/// Triangle label of the flexible part.
pub const PART_FLEX: u32 = 2;
/// The demo object ids.
pub const DEMO_OBJECT_IDS: [u32; 6] = [1, 2, 3, 4, 5, 6];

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

/// The category of a demo object id, or `None` for an id that is not a demo object.
pub fn category(obj_id: u32) -> Option<Category> {
    match obj_id {
        1 | 2 => Some(Category::PouchDrink),
        3 | 4 => Some(Category::CableAttached),
        5 | 6 => Some(Category::StringLike),
        _ => None,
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
    /// The demo object's design; `None` for an id that is not a demo object.
    pub fn demo(obj_id: u32) -> Option<Design> {
        let line = |rigid, k: usize| Design::Line {
            rigid,
            line: LINES[k].clone(),
        };
        Some(match obj_id {
            1 => Design::Pouch(POUCHES[0].clone()),
            2 => Design::Pouch(POUCHES[1].clone()),
            3 => line(RigidShape::DemoAdapter, 0),
            4 => line(RigidShape::DemoPowerStrip, 1),
            5 => line(RigidShape::DemoBuckle, 2),
            6 => line(RigidShape::DemoTag, 3),
            _ => return None,
        })
    }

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

/// Builds demo object `obj_id` in shape `deformation`; `None` for an id that is not a demo
/// object.
pub fn build(obj_id: u32, deformation: &Deformation) -> Option<DemoObject> {
    Some(build_design(
        obj_id,
        &Design::demo(obj_id)?,
        deformation,
        &Rest::SCANNED,
    ))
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

/// The object in its scanned shape (the committed mesh).
pub fn scanned(obj_id: u32) -> Option<DemoObject> {
    build(obj_id, &Deformation::scanned(category(obj_id)?))
}

/// A random pattern shape whose flexible part does not cross the rigid part or itself.
pub fn random_deformation(obj_id: u32, rng: &mut impl Rng) -> Option<Deformation> {
    let design = Design::demo(obj_id)?;
    Some(random_deformation_design(
        &design,
        &Rest::SCANNED,
        None,
        rng,
    ))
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

// ---------------------------------------------------------------------------------------------
// Pouch drinks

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

const POUCHES: [PouchSpec; 2] = [
    PouchSpec {
        body_length: 0.14,
        body_width: 0.095,
        body_thickness: 0.024,
        cap_radius: 0.015,
        cap_length: 0.022,
        cap_ridges: 24,
        spout_radius: 0.0085,
        spout_length: 0.012,
        flange: true,
        tab: true,
        fitment_half: FITMENT_HALF,
        cap_colour: Vec3::new(0.95, 0.95, 0.93),
        cap_band: Vec3::new(0.1, 0.35, 0.85),
        cap_dot: Vec3::new(0.9, 0.15, 0.1),
        spout_colour: Vec3::new(0.82, 0.84, 0.86),
        body_base: Vec3::new(0.95, 0.55, 0.1),
        body_band: Vec3::new(0.98, 0.97, 0.92),
        body_logo: Vec3::new(0.2, 0.6, 0.2),
        body_back: Vec3::new(0.92, 0.9, 0.85),
        cap_flat: false,
    },
    PouchSpec {
        body_length: 0.112,
        body_width: 0.08,
        body_thickness: 0.019,
        cap_radius: 0.0135,
        cap_length: 0.019,
        cap_ridges: 18,
        spout_radius: 0.0075,
        spout_length: 0.01,
        flange: true,
        tab: false,
        fitment_half: FITMENT_HALF,
        cap_colour: Vec3::new(0.15, 0.6, 0.3),
        cap_band: Vec3::new(0.98, 0.98, 0.98),
        cap_dot: Vec3::new(0.98, 0.85, 0.1),
        spout_colour: Vec3::new(0.9, 0.9, 0.88),
        body_base: Vec3::new(0.72, 0.74, 0.78),
        body_band: Vec3::new(0.85, 0.25, 0.5),
        body_logo: Vec3::new(0.15, 0.2, 0.55),
        body_back: Vec3::new(0.8, 0.82, 0.85),
        cap_flat: true,
    },
];

/// Fitment (the plastic boat welded into the pouch's top seal): half extents.
const FITMENT_HALF: Vec3 = Vec3::new(0.012, 0.006, 0.0045);

fn pouch_rigid(b: &mut MeshBuilder, s: &PouchSpec) -> RigidInfo {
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

fn pouch_body(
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

// ---------------------------------------------------------------------------------------------
// Cable-attached appliances

fn adapter_rigid(b: &mut MeshBuilder) -> RigidInfo {
    let half = Vec3::new(0.026, 0.020, 0.013);
    let white = rgb(0.93, 0.93, 0.91);
    let blue = rgb(0.1, 0.3, 0.75);
    b.rounded_box(Frame::at(Vec3::ZERO), half, 0.004, RIGID_CELL_M, |p, n| {
        // A coloured band round the cable end, but not on the bottom face.
        if p.x > half.x - 0.009 && n.z > -0.5 {
            return blue;
        }
        if n.z > 0.7 {
            let q = Vec2::new(p.x, p.y);
            if q.distance(Vec2::new(0.015, 0.014)) < 0.0016 {
                return rgb(0.1, 0.85, 0.2);
            }
            if text_lines(
                q,
                Vec2::new(-0.022, -0.015),
                Vec2::new(0.008, 0.004),
                0.0035,
            ) {
                return rgb(0.3, 0.3, 0.32);
            }
            if in_rect(q, Vec2::new(-0.024, -0.017), Vec2::new(0.01, 0.006)) {
                return rgb(0.82, 0.82, 0.8);
            }
        }
        white
    });
    // Polarised plug blades on the −x face: one wider than the other.
    let metal = rgb(0.78, 0.77, 0.72);
    for (y, half_w) in [(0.00635f32, 0.00315f32), (-0.00635, 0.00395)] {
        b.rounded_box(
            Frame::at(Vec3::new(-half.x - 0.008, y, 0.0)),
            Vec3::new(0.0085, 0.0008, half_w),
            0.0003,
            0.002,
            |_, _| metal,
        );
    }
    strain_relief(
        b,
        Vec3::new(half.x - 0.001, 0.0, 0.0),
        0.004,
        0.0026,
        0.014,
        white,
        1.0,
        half,
    )
}

fn power_strip_rigid(b: &mut MeshBuilder) -> RigidInfo {
    let half = Vec3::new(0.045, 0.026, 0.017);
    let graphite = rgb(0.22, 0.23, 0.26);
    b.rounded_box(Frame::at(Vec3::ZERO), half, 0.005, RIGID_CELL_M, |p, n| {
        if n.z > 0.7 {
            let q = Vec2::new(p.x, p.y);
            for cx in [-0.022f32, 0.006] {
                let c = Vec2::new(cx, -0.002);
                let r = q - c;
                if r.length() < 0.0095 {
                    let slot = r.x.abs() > 0.0025 && r.x.abs() < 0.0042 && r.y.abs() < 0.0035;
                    let ground = Vec2::new(r.x, r.y + 0.0065).length() < 0.0016;
                    return if slot || ground {
                        rgb(0.03, 0.03, 0.03)
                    } else {
                        rgb(0.12, 0.12, 0.13)
                    };
                }
            }
        }
        // A printed white brand stripe on the +y side only.
        if n.y > 0.7 && p.x > -0.03 && p.x < 0.01 && p.z.abs() < 0.004 {
            return rgb(0.9, 0.9, 0.88);
        }
        graphite
    });
    // Red rocker switch at the +x end, tilted.
    b.rounded_box(
        Frame::new(
            Mat3::from_rotation_y(0.2),
            Vec3::new(0.033, -0.002, half.z + 0.0012),
        ),
        Vec3::new(0.006, 0.008, 0.003),
        0.0015,
        0.0015,
        |p, _| {
            if p.x > 0.003 {
                rgb(0.95, 0.85, 0.85)
            } else {
                rgb(0.85, 0.1, 0.08)
            }
        },
    );
    // A hanging tab on the −y side, flush with the bottom.
    b.rounded_box(
        Frame::at(Vec3::new(-0.03, -half.y - 0.004, -half.z + 0.0025)),
        Vec3::new(0.007, 0.005, 0.0025),
        0.0015,
        0.0015,
        |_, _| graphite,
    );
    strain_relief(
        b,
        Vec3::new(-half.x + 0.001, 0.0, -0.003),
        0.0055,
        0.0034,
        0.016,
        rgb(0.08, 0.08, 0.08),
        -1.0,
        half,
    )
}

/// A ribbed, tapered sleeve from `start` along `sign`·x where the cable leaves the housing
/// (`half`); returns the cable's exit and the housing's footprint.
#[allow(clippy::too_many_arguments)]
fn strain_relief(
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

// ---------------------------------------------------------------------------------------------
// String-like objects

fn buckle_rigid(b: &mut MeshBuilder) -> RigidInfo {
    let half = Vec3::new(0.021, 0.019, 0.0065);
    let body = rgb(0.3, 0.3, 0.32);
    let orange = rgb(0.95, 0.45, 0.08);
    b.rounded_box(Frame::at(Vec3::ZERO), half, 0.003, RIGID_CELL_M, |p, n| {
        if n.x > 0.7 && p.y.abs() < 0.014 && p.z.abs() < 0.0035 {
            return rgb(0.04, 0.04, 0.05); // the mouth the male part enters
        }
        if n.z > 0.7 {
            let q = Vec2::new(p.x, p.y);
            // A white triangle logo, off-centre.
            let t = q - Vec2::new(-0.008, 0.008);
            if t.x > -0.005 && t.y.abs() < (t.x + 0.005) * 0.7 && t.x < 0.004 {
                return rgb(0.95, 0.95, 0.95);
            }
            if in_rect(q, Vec2::new(-0.017, -0.016), Vec2::new(-0.004, -0.012)) {
                return orange;
            }
        }
        body
    });
    // Release tab on the +y side only, and a grip ridge on top, offset towards −y.
    b.rounded_box(
        Frame::at(Vec3::new(0.006, half.y + 0.002, 0.0)),
        Vec3::new(0.005, 0.003, 0.0045),
        0.0012,
        0.0015,
        |_, _| orange,
    );
    b.rounded_box(
        Frame::at(Vec3::new(0.012, -0.006, half.z + 0.0008)),
        Vec3::new(0.0015, 0.008, 0.0012),
        0.0006,
        0.0012,
        |_, _| body * 0.8,
    );
    // The bar the strap loops round.
    b.rounded_box(
        Frame::at(Vec3::new(-half.x - 0.002, 0.0, -0.001)),
        Vec3::new(0.0025, 0.015, 0.002),
        0.001,
        0.0015,
        |_, _| body,
    );
    RigidInfo {
        exit: Vec3::new(-half.x - 0.004, 0.0, -0.001),
        exit_dir: Vec3::NEG_X,
        footprint_min: Vec2::new(-half.x - 0.005, -half.y),
        footprint_max: Vec2::new(half.x, half.y + 0.005),
    }
}

fn tag_rigid(b: &mut MeshBuilder) -> RigidInfo {
    let half = Vec3::new(0.036, 0.024, 0.0035);
    b.rounded_box(Frame::at(Vec3::ZERO), half, 0.003, RIGID_CELL_M, |p, n| {
        if n.z > 0.7 {
            let q = Vec2::new(p.x, p.y);
            if q.x > 0.021 {
                return rgb(0.8, 0.1, 0.12); // header band at one end
            }
            if in_rect(q, Vec2::new(-0.03, -0.008), Vec2::new(-0.016, 0.012)) {
                // A photo: a face-like blob on a blue ground.
                let c = q - Vec2::new(-0.023, 0.004);
                return if c.length() < 0.0045 {
                    rgb(0.85, 0.65, 0.5)
                } else {
                    rgb(0.35, 0.5, 0.75)
                };
            }
            if text_lines(q, Vec2::new(-0.012, -0.015), Vec2::new(0.018, 0.012), 0.004) {
                return rgb(0.2, 0.2, 0.25);
            }
            if q.x < -0.032 && q.y.abs() < 0.007 {
                return rgb(0.1, 0.1, 0.1); // slot punched through the card
            }
        }
        if n.z < -0.7 {
            return rgb(0.75, 0.78, 0.8);
        }
        rgb(0.94, 0.94, 0.92)
    });
    // A metal clip at the −x end where the lanyard attaches.
    b.rounded_box(
        Frame::at(Vec3::new(-half.x - 0.004, 0.003, 0.0)),
        Vec3::new(0.0055, 0.005, 0.0025),
        0.001,
        0.0015,
        |p, _| {
            if p.y > 0.002 {
                rgb(0.55, 0.55, 0.52)
            } else {
                rgb(0.75, 0.74, 0.7)
            }
        },
    );
    RigidInfo {
        exit: Vec3::new(-half.x - 0.008, 0.003, 0.0),
        exit_dir: Vec3::NEG_X,
        footprint_min: Vec2::new(-half.x - 0.01, -half.y),
        footprint_max: Vec2::new(half.x, half.y),
    }
}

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

const LINES: [LineSpec; 4] = [
    // 3: adapter's white cable with a USB-C plug.
    LineSpec {
        length: 0.36,
        half_width: 0.002,
        half_height: 0.002,
        round: true,
        colour: Vec3::new(0.92, 0.92, 0.9),
        stripe: Vec3::new(0.92, 0.92, 0.9),
        end_colour: Vec3::new(0.85, 0.85, 0.83),
    },
    // 4: power strip's black mains cable with a plug.
    LineSpec {
        length: 0.38,
        half_width: 0.0026,
        half_height: 0.0026,
        round: true,
        colour: Vec3::new(0.07, 0.07, 0.07),
        stripe: Vec3::new(0.07, 0.07, 0.07),
        end_colour: Vec3::new(0.1, 0.1, 0.1),
    },
    // 5: buckle's navy webbing with one grey edge stripe.
    LineSpec {
        length: 0.34,
        half_width: 0.0125,
        half_height: 0.0008,
        round: false,
        colour: Vec3::new(0.1, 0.13, 0.3),
        stripe: Vec3::new(0.65, 0.65, 0.65),
        end_colour: Vec3::new(0.2, 0.2, 0.35),
    },
    // 6: tag's red lanyard with white printed dashes.
    LineSpec {
        length: 0.40,
        half_width: 0.0075,
        half_height: 0.0006,
        round: false,
        colour: Vec3::new(0.8, 0.1, 0.15),
        stripe: Vec3::new(0.97, 0.97, 0.97),
        end_colour: Vec3::new(0.6, 0.6, 0.58),
    },
];

/// The centre line of a cable or strap: leaves the rigid part along its exit direction,
/// drops to the table and then curves on it as the deformation says.
/// The rigid part's footprint and top, over which a crossing cable or strap is draped.
#[derive(Debug, Clone, Copy)]
struct Drape {
    min: Vec2,
    max: Vec2,
    top_z: f32,
}

impl Drape {
    /// Height of the drape's underside at table point `p`: on top of the part inside its
    /// footprint, falling off with slope 1 outside it.
    fn height(&self, p: Vec2) -> f32 {
        let outside = (self.min - p).max(p - self.max).max(Vec2::ZERO).length();
        self.top_z + PATH_CLEARANCE_M - outside
    }
}

fn flex_path(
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

fn path_is_clear(path: &[Vec3], radius: f32, rigid: &RigidInfo) -> bool {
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
fn path_crosses(path: &[Vec3], rigid: &RigidInfo) -> bool {
    let skip = (DROP_LENGTH_M / PATH_STEP_M) as usize;
    path[skip.min(path.len())..].iter().any(|p| {
        in_rect(
            Vec2::new(p.x, p.y),
            rigid.footprint_min,
            rigid.footprint_max,
        )
    })
}

fn path_is_clear_of_itself(path: &[Vec3], radius: f32) -> bool {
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

fn flex_line(b: &mut MeshBuilder, spec: &LineSpec, path: &[Vec3]) {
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

// ---------------------------------------------------------------------------------------------
// Parametric rigid parts of the variant families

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

fn housing_rigid(b: &mut MeshBuilder, h: &HousingSpec) -> RigidInfo {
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

fn plate_rigid(b: &mut MeshBuilder, s: &PlateSpec) -> RigidInfo {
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

fn carabiner_rigid(b: &mut MeshBuilder, c: &CarabinerSpec) -> RigidInfo {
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

#[cfg(test)]
mod tests {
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
