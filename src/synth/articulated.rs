//! The articulated demo objects and their dataset (`synth --articulated`): a hinged-lid box
//! (revolute), a drawer unit (prismatic) and a pair of pliers whose two halves have the same
//! shape (revolute). Each is an [`Articulated`] model whose root link is the free part; every
//! capture pattern draws each joint's state uniformly over its limits, so parts occlude each
//! other differently from pattern to pattern.
//!
//! Written in the demo's BOP layout with train/test splits, plus per object
//! `models/obj_XXXXXX.urdf` and its link meshes `models/obj_XXXXXX_<link>.ply`, and each
//! instance's `joint_states` in `scene_gt.json` (docs/dataset.md). `models/obj_XXXXXX.ply` is
//! the whole object at its reference state (every joint at its lower limit: lid and drawer
//! closed, pliers shut), as a scan of it would be; `mask_rigid/` is the root link's mask.

use super::builder::{Frame, MeshBuilder};
use super::capture::{make_pattern_of, render_view};
use super::config::SynthConfig;
use super::objects::{Category, DemoObject, PART_FLEX, PART_RIGID};
use super::scene::SrgbEncoder;
use super::writer::{
    ensure_dir, ensure_scene_dirs, for_each_view, write_json, write_reference_view,
    write_scene_files_with, write_view, ModelRecords,
};
use super::{scene_id, stream_seed, Progress, SynthError, SynthSummary};
use crate::articulated::{urdf, Articulated, Joint, JointKind, Link};
use crate::dataset::bop;
use crate::dataset::Split;
use crate::geometry::Pose;
use crate::mesh::{write_ply, Mesh};
use glam::{Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::sync::atomic::AtomicUsize;

/// Object ids of the articulated demo objects (after the six deformable ones, so the two sets
/// can share a folder).
pub const ARTICULATED_OBJECT_IDS: [u32; 3] = [7, 8, 9];
/// Their category in `models/categories.json`.
pub const CATEGORY: &str = "articulated";

/// Vertex spacing of the parts' surfaces (as the deformable objects' rigid parts).
const CELL_M: f32 = 0.0025;
const PURPOSE_STATE: u64 = 11;

fn box_part(
    b: &mut MeshBuilder,
    centre: Vec3,
    half: Vec3,
    radius: f32,
    colour: impl Fn(Vec3, Vec3) -> Vec3,
) {
    b.rounded_box(Frame::at(centre), half, radius, CELL_M, colour);
}

fn mesh_of(f: impl FnOnce(&mut MeshBuilder)) -> Mesh {
    let mut b = MeshBuilder::new();
    f(&mut b);
    b.finish().0
}

fn in_rect(p: (f32, f32), lo: (f32, f32), hi: (f32, f32)) -> bool {
    p.0 >= lo.0 && p.0 <= hi.0 && p.1 >= lo.1 && p.1 <= hi.1
}

fn link(name: &str, mesh: Mesh) -> Link {
    Link {
        name: name.into(),
        mesh,
    }
}

fn joint(name: &str, kind: JointKind, origin: Vec3, axis: Vec3, limits: (f32, f32)) -> Joint {
    Joint {
        name: name.into(),
        kind,
        parent: 0,
        child: 1,
        origin: Pose::new(Mat3::IDENTITY, origin),
        axis,
        lower: limits.0,
        upper: limits.1,
    }
}

/// A jewellery-box-like case: a navy base with a white label on its front and a yellow band
/// on one end, and a red lid hinged along the base's back top edge, opening up to 110°.
fn hinged_box() -> (Vec<Link>, Vec<Joint>) {
    let half = Vec3::new(0.06, 0.04, 0.02);
    let base = mesh_of(|b| {
        box_part(b, Vec3::ZERO, half, 0.003, |p, n| {
            if n.y < -0.5 && in_rect((p.x, p.z), (-0.045, -0.012), (0.005, 0.008)) {
                Vec3::new(0.92, 0.92, 0.88)
            } else if p.x > 0.045 {
                Vec3::new(0.95, 0.78, 0.1)
            } else {
                Vec3::new(0.12, 0.16, 0.42)
            }
        })
    });
    // Lid frame on the hinge line; closed, the lid lies on the base's top face.
    let lid_half = Vec3::new(0.06, 0.04, 0.006);
    let lid = mesh_of(|b| {
        box_part(
            b,
            Vec3::new(0.0, -0.04, lid_half.z),
            lid_half,
            0.003,
            |p, n| {
                if n.z > 0.5 && in_rect((p.x, p.y), (0.01, -0.03), (0.04, -0.012)) {
                    Vec3::new(0.95, 0.85, 0.3)
                } else if n.z < -0.5 {
                    Vec3::new(0.55, 0.55, 0.52)
                } else {
                    Vec3::new(0.62, 0.12, 0.1)
                }
            },
        )
    });
    let hinge = joint(
        "lid_hinge",
        JointKind::Revolute,
        Vec3::new(0.0, half.y, half.z),
        Vec3::NEG_X,
        (0.0, 110f32.to_radians()),
    );
    (vec![link("base", base), link("lid", lid)], vec![hinge])
}

/// A small chest of one drawer: a beige cabinet with a green band along its top, and a drawer
/// with an orange front and a dark handle that slides out of the front by up to 70 mm.
fn drawer_unit() -> (Vec<Link>, Vec<Joint>) {
    let half = Vec3::new(0.07, 0.05, 0.045);
    let cabinet = mesh_of(|b| {
        box_part(b, Vec3::ZERO, half, 0.002, |p, _| {
            if p.z > 0.03 && p.x < 0.0 {
                Vec3::new(0.15, 0.55, 0.25)
            } else {
                Vec3::new(0.85, 0.78, 0.62)
            }
        })
    });
    // Drawer frame on the cabinet's front face; its body runs back inside the cabinet.
    let drawer = mesh_of(|b| {
        box_part(
            b,
            Vec3::new(0.0, 0.041, -0.004),
            Vec3::new(0.06, 0.04, 0.033),
            0.002,
            |_, _| Vec3::new(0.9, 0.9, 0.9),
        );
        box_part(
            b,
            Vec3::new(0.0, -0.004, 0.0),
            Vec3::new(0.066, 0.004, 0.04),
            0.0015,
            |p, _| {
                if p.x > 0.04 && p.z > 0.02 {
                    Vec3::new(0.2, 0.3, 0.8)
                } else {
                    Vec3::new(0.93, 0.5, 0.1)
                }
            },
        );
        box_part(
            b,
            Vec3::new(0.0, -0.013, 0.01),
            Vec3::new(0.022, 0.005, 0.005),
            0.002,
            |_, _| Vec3::new(0.12, 0.12, 0.12),
        );
    });
    let slide = joint(
        "drawer_slide",
        JointKind::Prismatic,
        Vec3::new(0.0, -half.y, 0.0),
        Vec3::NEG_Y,
        (0.0, 0.07),
    );
    (
        vec![link("cabinet", cabinet), link("drawer", drawer)],
        vec![slide],
    )
}

/// One half of the pliers in its pivot frame: a steel jaw along +x and a handle bent towards
/// `side` (±1) along −x, coloured `grip`. A 190 mm pair of slip-joint pliers: 10 mm jaws,
/// 14 mm insulated grips.
fn pliers_half(b: &mut MeshBuilder, side: f32, grip: Vec3) {
    let steel = Vec3::new(0.6, 0.62, 0.65);
    box_part(
        b,
        Vec3::new(0.04, 0.0, 0.0),
        Vec3::new(0.04, 0.008, 0.005),
        0.002,
        |_, _| steel,
    );
    let bend = Mat3::from_rotation_z(side * 0.2);
    b.rounded_box(
        Frame::new(bend, bend * Vec3::new(-0.055, 0.0, 0.0)),
        Vec3::new(0.055, 0.011, 0.007),
        0.005,
        CELL_M,
        |p, _| if p.x < -0.035 { steel } else { grip },
    );
}

/// Height of the upper half's pivot frame above the lower's: the halves' jaws stack.
const PLIERS_LAYER_M: f32 = 0.0105;

/// Pliers: two halves of the same shape (jaw and handle) crossing at a pivot, the upper one
/// with a blue grip and the lower one with a red grip, opening up to 35°. The upper half is
/// the root (the free part): seen from above it covers most of the lower one, whose own
/// colour then barely shows.
fn pliers() -> (Vec<Link>, Vec<Joint>) {
    let mut upper = mesh_of(|b| pliers_half(b, -1.0, Vec3::new(0.1, 0.25, 0.75)));
    // Root frame at the upper half's box centre.
    let centre = upper.bounds().center();
    for p in &mut upper.positions {
        *p -= centre;
    }
    let lower = mesh_of(|b| pliers_half(b, 1.0, Vec3::new(0.8, 0.12, 0.1)));
    let pivot = joint(
        "pivot",
        JointKind::Revolute,
        Vec3::new(-centre.x, -centre.y, -PLIERS_LAYER_M - centre.z),
        Vec3::NEG_Z,
        (0.0, 35f32.to_radians()),
    );
    (
        vec![link("upper", upper), link("lower", lower)],
        vec![pivot],
    )
}

/// The articulated demo object `obj_id` (7, 8 or 9).
pub fn model(obj_id: u32) -> Option<Articulated> {
    let (name, (links, joints)) = match obj_id {
        7 => ("hinged_box", hinged_box()),
        8 => ("drawer_unit", drawer_unit()),
        9 => ("pliers", pliers()),
        _ => return None,
    };
    Articulated::new(name.into(), links, joints, Path::new(name)).ok()
}

/// Every joint at its lower limit: the state the reference model and image show.
pub fn reference_state(model: &Articulated) -> Vec<f32> {
    model.joints.iter().map(|j| j.lower).collect()
}

/// A joint state drawn uniformly within every joint's limits.
pub fn random_state(model: &Articulated, rng: &mut impl Rng) -> Vec<f32> {
    model
        .joints
        .iter()
        .map(|j| {
            if j.upper > j.lower {
                rng.random_range(j.lower..=j.upper)
            } else {
                j.lower
            }
        })
        .collect()
}

/// The object at state `q` as the scene generator takes it: the root link is the rigid part
/// (its mask is `mask_rigid/`), every other link the "flexible" one.
pub fn demo_object(obj_id: u32, model: &Articulated, q: &[f32]) -> DemoObject {
    let (mesh, links) = model.mesh_at(q);
    let part_labels = links
        .iter()
        .map(|&l| {
            if l as usize == model.root {
                PART_RIGID
            } else {
                PART_FLEX
            }
        })
        .collect();
    let root = model.links[model.root].mesh.bounds();
    let lowest = mesh
        .positions
        .iter()
        .map(|p| p.z)
        .fold(f32::INFINITY, f32::min);
    DemoObject {
        obj_id,
        // Not used by the scene; categories.json records `CATEGORY`.
        category: Category::CableAttached,
        mesh,
        part_labels,
        rigid_center: root.center(),
        rigid_half_size: root.size * 0.5,
        rest_height_m: -lowest,
        rest_rotation: Mat3::IDENTITY,
        exit_dir: Vec3::X,
    }
}

/// Writes the articulated dataset into `out` (see the module docs).
pub fn synthesize_articulated(
    out: &Path,
    cfg: &SynthConfig,
    progress: Progress,
) -> Result<SynthSummary, SynthError> {
    let mut ids = cfg.objects.clone();
    ids.sort_unstable();
    ids.dedup();
    let models_dir = out.join("models");
    ensure_dir(&models_dir)?;
    write_json(&out.join("synth_config.json"), cfg)?;
    let mut records = ModelRecords::default();
    let mut models = Vec::new();
    for &id in &ids {
        let m = model(id).ok_or(SynthError::UnknownObject { obj_id: id })?;
        let scanned = demo_object(id, &m, &reference_state(&m));
        write_ply(&models_dir.join(format!("obj_{id:06}.ply")), &scanned.mesh)?;
        let mut files = Vec::new();
        for l in &m.links {
            let file = format!("obj_{id:06}_{}.ply", l.name);
            write_ply(&models_dir.join(&file), &l.mesh)?;
            files.push(file);
        }
        urdf::write(&models_dir.join(format!("obj_{id:06}.urdf")), &m, &files).map_err(|e| {
            SynthError::Config {
                field: format!("object {id}"),
                reason: e.to_string(),
            }
        })?;
        records.add_as(&scanned, CATEGORY);
        write_reference_view(out, cfg, &scanned, cfg.seed)?;
        models.push((id, m));
    }
    records.write(out)?;

    let total = ids.len() * cfg.views_per_object();
    let done = AtomicUsize::new(0);
    let encoder = SrgbEncoder::new();
    let mut scenes = 0;
    for split in [Split::Train, Split::Test] {
        let (patterns, code) = match split {
            Split::Train => (cfg.views.train_patterns, 0),
            Split::Test => (cfg.views.test_patterns, 1),
        };
        for (id, m) in &models {
            for pattern in 0..patterns {
                let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(
                    cfg.seed,
                    &[PURPOSE_STATE, *id as u64, code, pattern as u64],
                ));
                let q = random_state(m, &mut rng);
                let object = demo_object(*id, m, &q);
                let pat = make_pattern_of(cfg, &object, split, pattern)?;
                let dir = bop::scene_dir(out, split, scene_id(*id, patterns, pattern));
                ensure_scene_dirs(&dir)?;
                for_each_view(&pat.views, &done, total, progress, |view| {
                    let img = render_view(cfg, &pat.scene, view, &encoder);
                    write_view(&dir, view.im_id, &img, cfg.camera.depth_scale)
                })?;
                write_scene_files_with(
                    &dir,
                    &pat.views,
                    &cfg.camera,
                    *id,
                    &pat.world_from_object,
                    &m.named_states(&q),
                )?;
                scenes += 1;
            }
        }
    }
    Ok(SynthSummary {
        objects: ids.len(),
        scenes,
        images: done.into_inner(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_object_has_two_parts_of_realistic_size_and_a_movable_joint() {
        for id in ARTICULATED_OBJECT_IDS {
            let m = model(id).expect("articulated demo object");
            assert_eq!(m.links.len(), 2, "object {id}");
            assert_eq!(m.movable_joints().len(), 1, "object {id}");
            for l in &m.links {
                let size = l.mesh.bounds().size;
                assert!(
                    size.max_element() > 0.05 && size.max_element() < 0.2,
                    "object {id} link {}: {size}",
                    l.name
                );
            }
        }
    }

    #[test]
    fn the_lid_opens_upwards_and_the_drawer_slides_forwards() {
        let lid = model(7).unwrap();
        let (closed, open) = (lid.object_from_links(&[0.0]), lid.object_from_links(&[1.2]));
        let front = Vec3::new(0.0, -0.08, 0.006);
        assert!(open[1].transform_point(front).z > closed[1].transform_point(front).z + 0.05);
        let drawer = model(8).unwrap();
        let out = drawer.object_from_links(&[0.05]);
        assert!((out[1].translation.y - (-0.05 - 0.05)).abs() < 1e-6);
    }

    #[test]
    fn the_pliers_halves_have_the_same_shape() {
        let m = model(9).unwrap();
        let (a, b) = (m.links[0].mesh.bounds().size, m.links[1].mesh.bounds().size);
        assert!((a - b).abs().max_element() < 1e-4, "{a} vs {b}");
    }
}
