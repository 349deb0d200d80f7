//! URDF reading and writing on a hand-written ROS-style model (`tests/data/urdf/hinged_box`:
//! a base box as an OBJ in metres, a lid as a PLY in millimetres with `scale`, a knob as a
//! `<box>`, a revolute hinge with a rolled origin and a fixed knob mount): joints and link
//! poses against hand-computed values, the GPU renderer against the CPU ray caster at two
//! lid angles, the named errors for broken files, and a write → load round trip.

use glam::{Mat3, Vec2, Vec3};
use partpose::articulated::urdf;
use partpose::articulated::{Articulated, ArticulatedError, Joint, JointKind, Link};
use partpose::geometry::{rotation_looking_along, Intrinsics, Pose};
use partpose::mesh::Mesh;
use partpose::render::raycast::RayCaster;
use partpose::render::{RenderConfig, RenderOptions, Renderer, View};
use std::path::{Path, PathBuf};

/// Positions within this of the hand-computed ones (float error only; the model is exact).
const POSITION_TOL_M: f32 = 1e-5;
/// GPU and CPU depth agree within this on the pixels both cover...
const DEPTH_TOL_M: f32 = 1e-3;
/// ...on at least this share of them; and the masks' IoU is at least this. Both leave room
/// for silhouette pixels whose centre lies on an edge.
const AGREEING_SHARE: f64 = 0.98;

const LID_OPEN_RAD: f32 = 60.0 * std::f32::consts::PI / 180.0;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/urdf/hinged_box/hinged_box.urdf")
}

fn hinged_box() -> Articulated {
    urdf::load(&fixture()).unwrap_or_else(|e| panic!("{e}"))
}

fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).abs().max_element() < tol
}

fn mat_close(a: &Mat3, b: &Mat3, tol: f32) -> bool {
    (0..3).all(|c| close(a.col(c), b.col(c), tol))
}

#[test]
fn the_hinged_box_loads_with_its_joints_limits_and_axes() {
    let m = hinged_box();
    assert_eq!(m.name, "hinged_box");
    let names: Vec<&str> = m.links.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["base", "lid", "knob"]);
    assert_eq!(m.root, 0);

    let hinge = &m.joints[m.joint_index("hinge").expect("hinge")];
    assert_eq!(hinge.kind, JointKind::Revolute);
    assert_eq!((hinge.parent, hinge.child), (0, 1));
    assert_eq!((hinge.lower, hinge.upper), (0.0, 2.0));
    assert!(close(hinge.axis, Vec3::Z, 1e-7), "{}", hinge.axis);
    assert!(close(
        hinge.origin.translation,
        Vec3::new(-0.05, 0.0, 0.04),
        1e-7
    ));
    // Rolled 90°: the joint's z (the hinge axis) is the base's -y.
    assert!(close(
        hinge.origin.transform_vector(hinge.axis),
        Vec3::NEG_Y,
        1e-6
    ));

    let mount = &m.joints[m.joint_index("knob_mount").expect("knob_mount")];
    assert_eq!(mount.kind, JointKind::Fixed);
    assert_eq!((mount.parent, mount.child), (1, 2));
    assert_eq!(
        m.movable_joints(),
        [m.joint_index("hinge").unwrap_or(usize::MAX)]
    );

    // The OBJ (metres, no scale) centred on its origin, lifted by the visual origin.
    let base = m.links[0].mesh.bounds();
    assert!(
        close(base.min, Vec3::new(-0.05, -0.03, 0.0), 1e-6),
        "{base:?}"
    );
    assert!(
        close(base.size, Vec3::new(0.1, 0.06, 0.04), 1e-6),
        "{base:?}"
    );
    // The PLY (millimetres, scale 0.001) in the lid's frame, coloured by the named material.
    let lid = m.links[1].mesh.bounds();
    assert!(close(lid.min, Vec3::new(0.0, 0.0, -0.03), 1e-6), "{lid:?}");
    assert!(close(lid.size, Vec3::new(0.1, 0.01, 0.06), 1e-6), "{lid:?}");
    assert!(m.links[1]
        .mesh
        .colors
        .iter()
        .all(|c| close(*c, Vec3::new(0.8, 0.1, 0.1), 1e-6)));
    let knob = m.links[2].mesh.bounds();
    assert!(
        close(knob.min, Vec3::new(-0.005, 0.0, -0.005), 1e-6),
        "{knob:?}"
    );
}

#[test]
fn link_poses_with_the_lid_opened_60_degrees_are_as_computed_by_hand() {
    let m = hinged_box();
    let q = [LID_OPEN_RAD, 0.0];
    let poses = m.object_from_links(&q);
    let (s, c) = LID_OPEN_RAD.sin_cos();

    // The lid's free top corner, (100, 10, 30) mm in the lid's PLY, turns about the hinge
    // line (x = -0.05, z = 0.04) by 60°, lifting from z = 0.05 (10 mm above the hinge) by its
    // 100 mm reach.
    let corner_lid = Vec3::new(0.1, 0.01, 0.03);
    assert!(
        m.links[1]
            .mesh
            .positions
            .iter()
            .any(|p| close(*p, corner_lid, 1e-6)),
        "the PLY's corner in metres"
    );
    let expected = Vec3::new(-0.05 + 0.1 * c - 0.01 * s, -0.03, 0.04 + 0.1 * s + 0.01 * c);
    let got = poses[1].transform_point(corner_lid);
    assert!(close(got, expected, POSITION_TOL_M), "{got} vs {expected}");
    // Closed, the same corner lies on the box's top.
    let closed = m.object_from_links(&[0.0, 0.0])[1].transform_point(corner_lid);
    assert!(
        close(closed, Vec3::new(0.05, -0.03, 0.05), POSITION_TOL_M),
        "{closed}"
    );

    // The knob's top centre, 90 mm along the lid and 20 mm above its hinge plane.
    let knob_top = poses[2].transform_point(Vec3::new(0.0, 0.01, 0.0));
    let expected = Vec3::new(-0.05 + 0.09 * c - 0.02 * s, 0.0, 0.04 + 0.09 * s + 0.02 * c);
    assert!(
        close(knob_top, expected, POSITION_TOL_M),
        "{knob_top} vs {expected}"
    );

    // The merged mesh carries the same corner, labelled as the lid's.
    let (mesh, labels) = m.mesh_at(&q);
    let lid_corner = mesh.triangles.iter().zip(&labels).any(|(t, &l)| {
        l == 1
            && t.iter()
                .any(|&i| close(mesh.positions[i as usize], got, POSITION_TOL_M))
    });
    assert!(lid_corner);
}

/// A camera 0.45 m from the box, in front of it, to its right and above, image y down.
fn camera() -> (Intrinsics, Pose) {
    let k = Intrinsics::new(280.0, 280.0, 99.5, 79.5, 200, 160);
    let target = Vec3::new(0.0, 0.0, 0.05);
    let eye = target + Vec3::new(0.35, -1.0, 0.9).normalize() * 0.45;
    let object_from_camera = Pose::new(rotation_looking_along(target - eye, Vec3::NEG_Z), eye);
    (k, object_from_camera.inverse())
}

struct Frame {
    gpu_depth: Vec<f32>,
    /// Link label per pixel from the ray caster (`None` = background).
    labels: Vec<Option<u32>>,
}

#[test]
fn the_renderer_agrees_with_the_ray_caster_and_the_lid_moves_as_it_opens() {
    let m = hinged_box();
    let (k, camera_from_object) = camera();
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let mut frames = Vec::new();
    for q in [0.0, LID_OPEN_RAD] {
        let (mesh, labels) = m.mesh_at(&[q, 0.0]);
        let caster = RayCaster::with_labels(&mesh, labels).unwrap_or_else(|e| panic!("{e}"));
        let ray = caster.cast(&k, &camera_from_object);
        let gpu = renderer.upload(&mesh).unwrap_or_else(|e| panic!("{e}"));
        let out = renderer
            .render(
                &gpu,
                &[View {
                    camera_from_object,
                    intrinsics: k,
                }],
                RenderOptions::depth_only(),
            )
            .unwrap_or_else(|e| panic!("{e}"));
        let gpu_depth = out.depth_m(0).to_vec();

        let (mut both, mut either, mut agreeing) = (0usize, 0usize, 0usize);
        for (a, b) in gpu_depth.iter().zip(&ray.depth_m) {
            let (ha, hb) = (*a > 0.0, *b > 0.0);
            both += (ha && hb) as usize;
            either += (ha || hb) as usize;
            agreeing += (ha && hb && (a - b).abs() < DEPTH_TOL_M) as usize;
        }
        let iou = both as f64 / either.max(1) as f64;
        let share = agreeing as f64 / both.max(1) as f64;
        assert!(both > 2000, "q {q}: the box shows ({both} px)");
        assert!(iou >= AGREEING_SHARE, "q {q}: mask IoU {iou}");
        assert!(
            share >= AGREEING_SHARE,
            "q {q}: {share} of the shared pixels within {DEPTH_TOL_M} m"
        );
        // The whole object is in the picture, so the comparison below sees all of it.
        let (w, h) = (k.width as usize, k.height as usize);
        for v in 0..h {
            for u in 0..w {
                if u == 0 || v == 0 || u == w - 1 || v == h - 1 {
                    assert_eq!(gpu_depth[v * w + u], 0.0, "q {q}: object at the border");
                }
            }
        }
        let labels = ray
            .triangle
            .iter()
            .zip(&ray.label)
            .map(|(&t, &l)| (t != partpose::render::raycast::NO_TRIANGLE).then_some(l))
            .collect();
        frames.push(Frame { gpu_depth, labels });
    }

    let w = k.width as usize;
    let top_row = |depth: &[f32]| depth.iter().position(|&z| z > 0.0).map(|i| i / w);
    let (closed, open) = (&frames[0], &frames[1]);
    let (top_closed, top_open) = (
        top_row(&closed.gpu_depth).unwrap_or(0),
        top_row(&open.gpu_depth).unwrap_or(0),
    );
    assert!(
        top_open + 10 < top_closed,
        "the raised lid tops the silhouette: row {top_open} open, {top_closed} closed"
    );
    let area = |d: &[f32]| d.iter().filter(|&&z| z > 0.0).count();
    assert!(area(&open.gpu_depth) > area(&closed.gpu_depth));

    // The lid's pixels (ray caster's labels) move up the image as it opens.
    let centroid = |f: &Frame| {
        let (mut sum, mut n) = (Vec2::ZERO, 0.0);
        for (i, l) in f.labels.iter().enumerate() {
            if *l == Some(1) {
                sum += Vec2::new((i % w) as f32, (i / w) as f32);
                n += 1.0;
            }
        }
        sum / n
    };
    let (c0, c1) = (centroid(closed), centroid(open));
    assert!(c1.y + 5.0 < c0.y, "lid centroid {c0} closed, {c1} open");

    // What the GPU shows changing is the lid and its knob (in either state), not the base.
    let moving = |l: Option<u32>| matches!(l, Some(1) | Some(2));
    let (mut changed, mut on_moving_parts) = (0usize, 0usize);
    for i in 0..closed.gpu_depth.len() {
        if (closed.gpu_depth[i] - open.gpu_depth[i]).abs() > DEPTH_TOL_M {
            changed += 1;
            on_moving_parts += (moving(closed.labels[i]) || moving(open.labels[i])) as usize;
        }
    }
    assert!(changed > 500, "{changed} pixels change");
    let share = on_moving_parts as f64 / changed as f64;
    assert!(
        share >= AGREEING_SHARE,
        "{share} of the changed pixels are the lid's"
    );
}

/// A tetrahedron OBJ in metres (any mesh does for the error cases).
const PART_OBJ: &str =
    "v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";

/// Writes `part.obj` and a URDF `robot.urdf` made of `body` into a fresh folder.
fn urdf_with(body: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("temporary folder");
    std::fs::write(dir.path().join("part.obj"), PART_OBJ).expect("mesh");
    let path = dir.path().join("robot.urdf");
    std::fs::write(&path, format!("<?xml version=\"1.0\"?>\n{body}\n")).expect("urdf");
    (dir, path)
}

fn link(name: &str, mesh: &str) -> String {
    format!(
        "<link name=\"{name}\"><visual><geometry><mesh filename=\"{mesh}\"/></geometry></visual></link>"
    )
}

fn two_link_robot(version: &str, joint: &str) -> String {
    format!(
        "<robot name=\"r\" {version}>{}{}{joint}</robot>",
        link("base", "part.obj"),
        link("lid", "part.obj")
    )
}

fn load_err(path: &Path) -> ArticulatedError {
    match urdf::load(path) {
        Ok(m) => panic!("{} loaded as '{}'", path.display(), m.name),
        Err(e) => e,
    }
}

fn assert_names(err: &ArticulatedError, words: &[&str]) {
    let msg = err.to_string();
    for w in words {
        assert!(msg.contains(w), "'{msg}' names {w}");
    }
}

#[test]
fn an_unknown_joint_type_is_named_with_its_joint_and_file() {
    for kind in ["helical", "floating", "planar"] {
        let (_dir, path) = urdf_with(&two_link_robot(
            "",
            &format!(
                "<joint name=\"screw\" type=\"{kind}\"><parent link=\"base\"/><child link=\"lid\"/></joint>"
            ),
        ));
        let err = load_err(&path);
        match &err {
            ArticulatedError::UnknownJointType {
                joint,
                kind: k,
                path: p,
            } => {
                assert_eq!((joint.as_str(), k.as_str()), ("screw", kind));
                assert_eq!(p, &path);
            }
            other => panic!("{kind}: {other:?}"),
        }
        assert_names(&err, &["'screw'", kind, "robot.urdf"]);
    }
}

#[test]
fn a_missing_mesh_file_names_the_link_the_mesh_and_the_urdf() {
    let (_dir, path) = urdf_with(&format!(
        "<robot name=\"r\">{}</robot>",
        link("lid", "package://r/meshes/nope.obj")
    ));
    let err = load_err(&path);
    match &err {
        ArticulatedError::MissingMesh {
            link,
            mesh,
            path: p,
        } => {
            assert_eq!(link, "lid");
            assert!(mesh.ends_with("meshes/nope.obj"), "{}", mesh.display());
            assert_eq!(p, &path);
        }
        other => panic!("{other:?}"),
    }
    assert_names(&err, &["'lid'", "nope.obj", "robot.urdf"]);
}

#[test]
fn reversed_limits_are_named_in_every_urdf_version() {
    // URDF 1.2 makes urdf-rs check limits itself; the named error still comes first.
    for version in ["", "version=\"1.0\"", "version=\"1.2\""] {
        let (_dir, path) = urdf_with(&two_link_robot(
            version,
            "<joint name=\"hinge\" type=\"revolute\"><parent link=\"base\"/><child link=\"lid\"/>\
             <limit lower=\"1.5\" upper=\"-0.5\" effort=\"1\" velocity=\"1\"/></joint>",
        ));
        let err = load_err(&path);
        match &err {
            ArticulatedError::LimitsReversed {
                joint,
                lower,
                upper,
                path: p,
            } => {
                assert_eq!((joint.as_str(), *lower, *upper), ("hinge", 1.5, -0.5));
                assert_eq!(p, &path);
            }
            other => panic!("{version}: {other:?}"),
        }
        assert_names(&err, &["'hinge'", "1.5", "-0.5", "robot.urdf"]);
    }
}

#[test]
fn a_link_without_a_visual_mesh_is_named() {
    let (_dir, path) = urdf_with(
        "<robot name=\"r\"><link name=\"base\"><visual><geometry><mesh filename=\"part.obj\"/>\
         </geometry></visual></link><link name=\"handle\"><collision><geometry>\
         <mesh filename=\"part.obj\"/></geometry></collision></link>\
         <joint name=\"j\" type=\"fixed\"><parent link=\"base\"/><child link=\"handle\"/></joint></robot>",
    );
    let err = load_err(&path);
    match &err {
        ArticulatedError::NoMesh { link, path: p } => {
            assert_eq!(link, "handle");
            assert_eq!(p, &path);
        }
        other => panic!("{other:?}"),
    }
    assert_names(&err, &["'handle'", "robot.urdf"]);
}

#[test]
fn other_broken_files_get_the_error_that_says_what_is_wrong() {
    let joint = |extra: &str, parent: &str| {
        format!(
            "<joint name=\"j\" type=\"revolute\"><parent link=\"{parent}\"/><child link=\"lid\"/>\
             {extra}<limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>"
        )
    };
    let (_dir, path) = urdf_with(&two_link_robot("", &joint("<axis xyz=\"0 0 0\"/>", "base")));
    let err = load_err(&path);
    assert!(
        matches!(&err, ArticulatedError::ZeroAxis { joint, .. } if joint == "j"),
        "{err:?}"
    );

    let (_dir, path) = urdf_with(&two_link_robot("", &joint("", "bottom")));
    let err = load_err(&path);
    assert!(
        matches!(&err, ArticulatedError::UnknownLink { joint, role: "parent", link, .. } if joint == "j" && link == "bottom"),
        "{err:?}"
    );

    let (_dir, path) = urdf_with("<robot name=\"r\"><link name=\"base\">");
    let err = load_err(&path);
    assert!(matches!(err, ArticulatedError::Xml { .. }), "{err:?}");
    assert_names(&err, &["robot.urdf"]);

    let err = load_err(Path::new("/no/such/robot.urdf"));
    assert!(matches!(err, ArticulatedError::Io { .. }), "{err:?}");

    // A mesh that exists but does not load names its link.
    let (dir, path) = urdf_with(&format!(
        "<robot name=\"r\">{}</robot>",
        link("base", "bad.obj")
    ));
    std::fs::write(dir.path().join("bad.obj"), "v 0 0 0\nf 1 2 3\n").expect("mesh");
    let err = load_err(&path);
    assert!(
        matches!(&err, ArticulatedError::Mesh { link, .. } if link == "base"),
        "{err:?}"
    );
}

#[test]
fn a_continuous_joint_is_a_revolute_one_limited_to_a_half_turn_either_way() {
    let (_dir, path) = urdf_with(&two_link_robot(
        "",
        "<joint name=\"wheel\" type=\"continuous\"><parent link=\"base\"/><child link=\"lid\"/>\
         <axis xyz=\"0 2 0\"/></joint>",
    ));
    let m = urdf::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let j = &m.joints[0];
    assert_eq!(j.kind, JointKind::Revolute);
    assert_eq!(
        (j.lower, j.upper),
        (-std::f32::consts::PI, std::f32::consts::PI)
    );
    assert_eq!(j.axis, Vec3::Y, "normalised");
}

#[test]
fn the_hinged_box_written_and_read_back_is_the_same_model() {
    let m = hinged_box();
    let dir = tempfile::tempdir().expect("temporary folder");
    let models = dir.path().join("models");
    std::fs::create_dir(&models).expect("models folder");
    let path = models.join("obj_000001.urdf");
    let written = urdf::write_with_meshes(&path, &m).unwrap_or_else(|e| panic!("{e}"));
    let names: Vec<String> = written
        .iter()
        .map(|p| {
            p.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(
        names,
        [
            "obj_000001_base.ply",
            "obj_000001_lid.ply",
            "obj_000001_knob.ply"
        ]
    );
    let text = std::fs::read_to_string(&path).expect("written URDF");
    assert!(text.contains("filename=\"obj_000001_lid.ply\" scale=\"0.001 0.001 0.001\""));

    let back = urdf::load(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_same_model(&m, &back);
    for l in 0..m.links.len() {
        let (a, b) = (&m.links[l].mesh, &back.links[l].mesh);
        assert_eq!(a.triangles, b.triangles);
        for (p, q) in a.positions.iter().zip(&b.positions) {
            assert!(close(*p, *q, 1e-6), "{p} {q}");
        }
    }
}

/// A tetrahedron in metres, `size` along each axis.
fn tetra(size: f32) -> Mesh {
    let mut m = Mesh {
        positions: vec![Vec3::ZERO, Vec3::X * size, Vec3::Y * size, Vec3::Z * size],
        triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        ..Mesh::default()
    };
    m.compute_normals();
    m
}

#[test]
fn a_chain_with_turned_origins_and_a_prismatic_joint_round_trips() {
    let part = |name: &str| Link {
        name: name.into(),
        mesh: tetra(0.02),
    };
    let rpy = |r, p, y| urdf::rotation_from_rpy([r, p, y]);
    let joints = vec![
        Joint {
            name: "turn".into(),
            kind: JointKind::Revolute,
            parent: 0,
            child: 1,
            origin: Pose::new(rpy(0.3, -1.1, 2.9), Vec3::new(0.01, -0.02, 0.123)),
            axis: Vec3::new(1.0, 2.0, -0.5).normalize(),
            lower: -0.7,
            upper: 1.3,
        },
        Joint {
            name: "slide".into(),
            kind: JointKind::Prismatic,
            parent: 1,
            child: 2,
            // At pitch π/2, where only yaw − roll is defined.
            origin: Pose::new(
                rpy(0.4, std::f64::consts::FRAC_PI_2, -0.2),
                Vec3::new(0.0, 0.05, 0.0),
            ),
            axis: Vec3::Z,
            lower: 0.0,
            upper: 0.04,
        },
        Joint {
            name: "glued".into(),
            kind: JointKind::Fixed,
            parent: 0,
            child: 3,
            origin: Pose::new(rpy(-2.0, 0.5, 0.1), Vec3::new(-0.03, 0.0, 0.0)),
            axis: Vec3::X,
            lower: 0.0,
            upper: 0.0,
        },
    ];
    let links = vec![part("root"), part("arm"), part("slider"), part("cap & lid")];
    let m = Articulated::new("chain <1>".into(), links, joints, Path::new("chain.urdf"))
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().expect("temporary folder");
    let path = dir.path().join("chain.urdf");
    let written = urdf::write_with_meshes(&path, &m).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        written[3].ends_with("chain_cap___lid.ply"),
        "{}",
        written[3].display()
    );
    let back = urdf::load(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back.name, "chain <1>");
    assert_eq!(back.links[3].name, "cap & lid");
    assert_same_model(&m, &back);

    // Fewer files than links is refused, naming the URDF.
    let err = urdf::write(&path, &m, &["a.ply".to_string()]).unwrap_err();
    assert!(matches!(err, ArticulatedError::Write { .. }), "{err:?}");
    assert_names(&err, &["chain.urdf", "1 mesh files", "4 links"]);
}

fn assert_same_model(a: &Articulated, b: &Articulated) {
    assert_eq!(a.name, b.name);
    assert_eq!(a.root, b.root);
    let names = |m: &Articulated| m.links.iter().map(|l| l.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(a), names(b));
    assert_eq!(a.joints.len(), b.joints.len());
    for (x, y) in a.joints.iter().zip(&b.joints) {
        assert_eq!(
            (&x.name, x.kind, x.parent, x.child, x.lower, x.upper),
            (&y.name, y.kind, y.parent, y.child, y.lower, y.upper)
        );
        assert!(
            close(x.axis, y.axis, 2e-7),
            "{}: axis {} vs {}",
            x.name,
            x.axis,
            y.axis
        );
        assert!(close(x.origin.translation, y.origin.translation, 1e-7));
        assert!(
            mat_close(&x.origin.rotation, &y.origin.rotation, 1e-6),
            "{}: {} vs {}",
            x.name,
            x.origin.rotation,
            y.origin.rotation
        );
    }
    for t in [0.0f32, 0.25, 0.5, 0.75, 1.0] {
        let q: Vec<f32> = a
            .joints
            .iter()
            .map(|j| j.lower + t * (j.upper - j.lower))
            .collect();
        for (pa, pb) in a.object_from_links(&q).iter().zip(&b.object_from_links(&q)) {
            assert!(close(pa.translation, pb.translation, 1e-6));
            assert!(mat_close(&pa.rotation, &pb.rotation, 1e-6));
        }
    }
}
