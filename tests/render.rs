//! The batched wgpu renderer on analytic shapes (a plane, a box) at known poses, on the
//! machine's adapter (Mesa lavapipe where there is no GPU): metric depth in mm at named
//! pixels, mask edges under OpenCV's pixel-centre convention, vertex and texture colour,
//! crop windows, batching, resource reuse, and agreement with the CPU ray caster.

use glam::{Mat3, Vec2, Vec3};
use partpose::geometry::{rotation_from_axis_angle, Intrinsics, Pose};
use partpose::mesh::{Mesh, Texture};
use partpose::render::raycast::RayCaster;
use partpose::render::{
    RenderConfig, RenderError, RenderOptions, Renderer, Renders, View,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Depth tolerance the issue asks for.
const DEPTH_TOL_MM: f32 = 0.05;

fn renderer(config: RenderConfig) -> Renderer {
    match Renderer::new(config) {
        Ok(r) => r,
        Err(e) => panic!("no renderer: {e}"),
    }
}

fn intrinsics() -> Intrinsics {
    // Non-square tile and fractional principal point, so axis mix-ups and half-pixel
    // offsets both show.
    Intrinsics::new(210.0, 190.0, 77.25, 58.5, 160, 120)
}

/// A square in the object's z = 0 plane, `half` metres either side, one colour.
fn square(half: f32, color: Vec3) -> Mesh {
    let p = [
        Vec3::new(-half, -half, 0.0),
        Vec3::new(half, -half, 0.0),
        Vec3::new(half, half, 0.0),
        Vec3::new(-half, half, 0.0),
    ];
    Mesh {
        positions: p.to_vec(),
        normals: vec![Vec3::Z; 4],
        colors: vec![color; 4],
        uvs: vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(0.0, 1.0),
        ],
        texture: None,
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    }
}

/// An axis-aligned box [lo, hi], 24 vertices (flat faces), each face its own colour, wound
/// counter-clockwise seen from outside.
fn boxed(lo: Vec3, hi: Vec3, face_colors: [Vec3; 6]) -> Mesh {
    let mut m = Mesh::default();
    // (normal, the two in-face axes u, v with u × v = normal)
    let faces = [
        (Vec3::X, Vec3::Y, Vec3::Z),
        (Vec3::NEG_X, Vec3::Z, Vec3::Y),
        (Vec3::Y, Vec3::Z, Vec3::X),
        (Vec3::NEG_Y, Vec3::X, Vec3::Z),
        (Vec3::Z, Vec3::X, Vec3::Y),
        (Vec3::NEG_Z, Vec3::Y, Vec3::X),
    ];
    let c = (lo + hi) * 0.5;
    let half = (hi - lo) * 0.5;
    for (f, (n, u, v)) in faces.iter().enumerate() {
        let base = m.positions.len() as u32;
        for (su, sv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            m.positions
                .push(c + (*n + *u * su + *v * sv) * half);
            m.normals.push(*n);
            m.colors.push(face_colors[f]);
        }
        m.triangles.push([base, base + 1, base + 2]);
        m.triangles.push([base, base + 2, base + 3]);
    }
    m
}

fn grey_box(lo: Vec3, hi: Vec3) -> Mesh {
    boxed(lo, hi, [Vec3::splat(0.7); 6])
}

fn render_one(r: &mut Renderer, mesh: &Mesh, views: &[View], opts: RenderOptions) -> Renders {
    let gpu = r.upload(mesh).unwrap_or_else(|e| panic!("upload: {e}"));
    r.render(&gpu, views, opts)
        .unwrap_or_else(|e| panic!("render: {e}"))
}

fn tilted_pose() -> Pose {
    let r = rotation_from_axis_angle(Vec3::Y, 0.35) * rotation_from_axis_angle(Vec3::X, -0.5);
    Pose::new(r, Vec3::new(0.012, -0.008, 0.45))
}

/// z at pixel (u, v) of the plane through `pose.translation` with normal `pose.rotation · z`:
/// the ray z·K⁻¹[u, v, 1] meets it where n · (z d − t) = 0.
fn plane_depth(k: &Intrinsics, pose: &Pose, u: u32, v: u32) -> f32 {
    let n = pose.rotation * Vec3::Z;
    let d = k.ray(Vec2::new(u as f32, v as f32));
    n.dot(pose.translation) / n.dot(d)
}

#[test]
fn tilted_plane_depth_is_exact_in_mm_at_named_pixels_and_everywhere() {
    let mut r = renderer(RenderConfig::default());
    let k = intrinsics();
    let pose = tilted_pose();
    let out = render_one(
        &mut r,
        &square(0.5, Vec3::ONE),
        &[View {
            camera_from_object: pose,
            intrinsics: k,
        }],
        RenderOptions::depth_only(),
    );
    assert_eq!((out.tile_width, out.tile_height, out.len()), (160, 120, 1));
    // Named pixels: the corners, the principal point's pixel, and an odd interior one.
    for (u, v) in [(0, 0), (159, 0), (0, 119), (159, 119), (77, 58), (131, 17)] {
        let want_mm = plane_depth(&k, &pose, u, v) * 1000.0;
        let got_mm = out.depth_at(0, u, v) * 1000.0;
        assert!(
            (got_mm - want_mm).abs() < DEPTH_TOL_MM,
            "pixel ({u},{v}): rendered {got_mm:.4} mm, analytic {want_mm:.4} mm"
        );
    }
    let worst_mm = (0..120)
        .flat_map(|v| (0..160).map(move |u| (u, v)))
        .map(|(u, v)| (out.depth_at(0, u, v) - plane_depth(&k, &pose, u, v)).abs() * 1000.0)
        .fold(0.0f32, f32::max);
    assert!(worst_mm < DEPTH_TOL_MM, "worst pixel off by {worst_mm} mm");
}
