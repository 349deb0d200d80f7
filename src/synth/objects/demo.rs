//! The six scanned demo objects (ids 1–6, two per category): their ids and categories, their
//! designs (the two pouch specs, the four cables and straps) and the hand-modelled rigid parts
//! of objects 3–6 (travel adapter, power strip, buckle, luggage tag).

use super::super::builder::{Frame, MeshBuilder};
use super::line::{strain_relief, LineSpec};
use super::pouch::PouchSpec;
use super::{
    build_design, in_rect, random_deformation_design, rgb, text_lines, Category, Deformation,
    DemoObject, Design, Rest, RigidInfo, RigidShape, RIGID_CELL_M,
};
use glam::{Mat3, Vec2, Vec3};
use rand::Rng;

/// The demo object ids.
pub const DEMO_OBJECT_IDS: [u32; 6] = [1, 2, 3, 4, 5, 6];

/// The category of a demo object id, or `None` for an id that is not a demo object.
pub fn category(obj_id: u32) -> Option<Category> {
    match obj_id {
        1 | 2 => Some(Category::PouchDrink),
        3 | 4 => Some(Category::CableAttached),
        5 | 6 => Some(Category::StringLike),
        _ => None,
    }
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

// ---------------------------------------------------------------------------------------------
// Cable-attached appliances

pub(super) fn adapter_rigid(b: &mut MeshBuilder) -> RigidInfo {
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

pub(super) fn power_strip_rigid(b: &mut MeshBuilder) -> RigidInfo {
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
// ---------------------------------------------------------------------------------------------
// String-like objects

pub(super) fn buckle_rigid(b: &mut MeshBuilder) -> RigidInfo {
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

pub(super) fn tag_rigid(b: &mut MeshBuilder) -> RigidInfo {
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

pub(super) const LINES: [LineSpec; 4] = [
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
