//! The batched wgpu renderer on analytic shapes (a plane, a box) at known poses, on the
//! machine's adapter (Mesa lavapipe where there is no GPU): metric depth in mm at named
//! pixels, mask edges under OpenCV's pixel-centre convention, vertex and texture colour,
//! crop windows, batching, resource reuse, and agreement with the CPU ray caster.

use glam::{Mat3, Vec2, Vec3};
use partpose::geometry::{rotation_from_axis_angle, Intrinsics, Pose};
use partpose::mesh::{Mesh, Texture};
use partpose::render::raycast::RayCaster;
use partpose::render::{
    BackFaceCulling, DepthMethod, RenderConfig, RenderError, RenderOptions, Renderer, Renders, View,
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
            m.positions.push(c + (*n + *u * su + *v * sv) * half);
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

/// Depth-only and colour calls both drawn by `method`.
fn with_method(method: DepthMethod) -> RenderConfig {
    RenderConfig {
        depth_method: method,
        color_method: method,
        ..RenderConfig::default()
    }
}

#[test]
fn tilted_plane_depth_is_exact_in_mm_raster() {
    tilted_plane_depth_is_exact_in_mm_at_named_pixels_and_everywhere(DepthMethod::Raster);
}

#[test]
fn tilted_plane_depth_is_exact_in_mm_compute() {
    tilted_plane_depth_is_exact_in_mm_at_named_pixels_and_everywhere(DepthMethod::Compute);
}

#[test]
fn tilted_plane_depth_is_exact_in_mm_host() {
    tilted_plane_depth_is_exact_in_mm_at_named_pixels_and_everywhere(DepthMethod::Host);
}

fn tilted_plane_depth_is_exact_in_mm_at_named_pixels_and_everywhere(method: DepthMethod) {
    let mut r = renderer(with_method(method));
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

#[test]
fn box_mask_edges_follow_the_pixel_centre_convention_raster() {
    box_mask_edges_fall_on_the_pixels_the_pixel_centre_convention_says(DepthMethod::Raster);
}

#[test]
fn box_mask_edges_follow_the_pixel_centre_convention_compute() {
    box_mask_edges_fall_on_the_pixels_the_pixel_centre_convention_says(DepthMethod::Compute);
}

#[test]
fn box_mask_edges_follow_the_pixel_centre_convention_host() {
    box_mask_edges_fall_on_the_pixels_the_pixel_centre_convention_says(DepthMethod::Host);
}

fn box_mask_edges_fall_on_the_pixels_the_pixel_centre_convention_says(method: DepthMethod) {
    let mut r = renderer(with_method(method));
    let k = intrinsics();
    let z = 0.4;
    // Front face edges at u = 20.7 and 100.3, v = 30.6 and 90.2: the covered pixels are those
    // whose centres (integer u, v) lie inside, so columns 21..=100 and rows 31..=90.
    let x = |u: f32| (u - k.cx) / k.fx * z;
    let y = |v: f32| (v - k.cy) / k.fy * z;
    let lo = Vec3::new(x(20.7), y(30.6), z);
    let hi = Vec3::new(x(100.3), y(90.2), z + 0.05);
    let out = render_one(
        &mut r,
        &grey_box(lo, hi),
        &[View {
            camera_from_object: Pose::IDENTITY,
            intrinsics: k,
        }],
        RenderOptions::depth_only(),
    );
    let mask = out.mask(0);
    for v in 0..120u32 {
        for u in 0..160u32 {
            let inside = (21..=100).contains(&u) && (31..=90).contains(&v);
            assert_eq!(
                mask[(v * 160 + u) as usize],
                inside,
                "mask at pixel ({u},{v})"
            );
            if inside {
                let got_mm = out.depth_at(0, u, v) * 1000.0;
                assert!(
                    (got_mm - 400.0).abs() < DEPTH_TOL_MM,
                    "({u},{v}): {got_mm} mm"
                );
            } else {
                assert_eq!(out.depth_at(0, u, v), 0.0, "background at ({u},{v})");
            }
        }
    }
}

#[test]
fn vertex_colour_of_a_face_comes_back_as_its_srgb_bytes_raster() {
    vertex_colour_of_a_face_comes_back_as_its_srgb_bytes(DepthMethod::Raster);
}

#[test]
fn vertex_colour_of_a_face_comes_back_as_its_srgb_bytes_compute() {
    vertex_colour_of_a_face_comes_back_as_its_srgb_bytes(DepthMethod::Compute);
}

#[test]
fn vertex_colour_of_a_face_comes_back_as_its_srgb_bytes_host() {
    vertex_colour_of_a_face_comes_back_as_its_srgb_bytes(DepthMethod::Host);
}

fn vertex_colour_of_a_face_comes_back_as_its_srgb_bytes(method: DepthMethod) {
    let k = intrinsics();
    let front = Vec3::new(0.8, 0.2, 0.1);
    let mut colors = [Vec3::splat(0.5); 6];
    colors[5] = front; // the -z face looks at the camera
    let mesh = boxed(
        Vec3::new(-0.05, -0.05, 0.35),
        Vec3::new(0.05, 0.05, 0.45),
        colors,
    );
    let view = [View {
        camera_from_object: Pose::IDENTITY,
        intrinsics: k,
    }];
    // Unshaded (ambient 1, diffuse 0): the stored bytes themselves.
    let flat = RenderConfig {
        ambient: 1.0,
        diffuse: 0.0,
        ..with_method(method)
    };
    let out = render_one(&mut renderer(flat), &mesh, &view, RenderOptions::default());
    assert!(out.has_color());
    let px = out.color(0)[(58 * 160 + 77) as usize];
    let want = [204u8, 51, 26, 255];
    for c in 0..4 {
        assert!(
            px[c].abs_diff(want[c]) <= 1,
            "flat colour {px:?}, want {want:?}"
        );
    }
    assert_eq!(
        out.color(0)[0],
        [0, 0, 0, 0],
        "background is transparent black"
    );

    // Default shading: albedo · (ambient + diffuse · |n·l|) in linear light, l to the camera.
    let cfg = with_method(method);
    let out = render_one(
        &mut renderer(cfg.clone()),
        &mesh,
        &view,
        RenderOptions::default(),
    );
    let (u, v) = (95u32, 40u32);
    let p = k.unproject(Vec2::new(u as f32, v as f32), 0.35);
    let lambert = p.normalize().z; // n = -z, l = -p/|p|
    let to_lin = |c: f32| {
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let to_srgb = |l: f32| {
        if l <= 0.0031308 {
            l * 12.92
        } else {
            1.055 * l.powf(1.0 / 2.4) - 0.055
        }
    };
    let px = out.color(0)[(v * 160 + u) as usize];
    for (c, albedo) in [front.x, front.y, front.z].into_iter().enumerate() {
        let stored = (albedo * 255.0).round() / 255.0;
        let lit = to_lin(stored) * (cfg.ambient + cfg.diffuse * lambert);
        let want = (to_srgb(lit.min(1.0)) * 255.0).round() as u8;
        assert!(
            px[c].abs_diff(want) <= 1,
            "shaded channel {c}: {} vs {want}",
            px[c]
        );
    }
}

#[test]
fn base_colour_texture_is_sampled_at_the_uvs_raster() {
    base_colour_texture_is_sampled_at_the_uvs(DepthMethod::Raster);
}

#[test]
fn base_colour_texture_is_sampled_at_the_uvs_compute() {
    base_colour_texture_is_sampled_at_the_uvs(DepthMethod::Compute);
}

#[test]
fn base_colour_texture_is_sampled_at_the_uvs_host() {
    base_colour_texture_is_sampled_at_the_uvs(DepthMethod::Host);
}

fn base_colour_texture_is_sampled_at_the_uvs(method: DepthMethod) {
    // 8×1 texture: left four texels red, right four blue; a fronto-parallel square maps u to x.
    let red = [200u8, 10, 10, 255];
    let blue = [10u8, 10, 200, 255];
    let texture = Texture {
        width: 8,
        height: 1,
        rgba: [red; 4].into_iter().chain([blue; 4]).flatten().collect(),
    };
    let mut mesh = square(0.05, Vec3::ONE);
    mesh.texture = Some(texture);
    let pose = Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.0, 0.3));
    let k = intrinsics();
    let flat = RenderConfig {
        ambient: 1.0,
        diffuse: 0.0,
        ..with_method(method)
    };
    let out = render_one(
        &mut renderer(flat),
        &mesh,
        &[View {
            camera_from_object: pose,
            intrinsics: k,
        }],
        RenderOptions::default(),
    );
    // x = -0.02 is uv.u = 0.3 (between two red texels, so bilinear filtering keeps it red),
    // x = +0.02 is uv.u = 0.7 (blue).
    let uv_left = k.project(Vec3::new(-0.02, 0.0, 0.3)).unwrap_or_default();
    let uv_right = k.project(Vec3::new(0.02, 0.0, 0.3)).unwrap_or_default();
    let at = |uv: Vec2| out.color(0)[(uv.y.round() as u32 * 160 + uv.x.round() as u32) as usize];
    let (l, rt) = (at(uv_left), at(uv_right));
    assert!(l[0] >= 195 && l[2] <= 20, "left is red: {l:?}");
    assert!(rt[2] >= 195 && rt[0] <= 20, "right is blue: {rt:?}");
}

/// A box turned so that three faces show, for tests that need a nontrivial silhouette.
fn turned_box_views(k: Intrinsics, n: usize, seed: u64) -> Vec<View> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let axis = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let angle = rng.random_range(0.2f32..3.0);
            let t = Vec3::new(
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.03..0.03),
                rng.random_range(0.3..0.5),
            );
            View {
                camera_from_object: Pose::new(rotation_from_axis_angle(axis, angle), t),
                intrinsics: k,
            }
        })
        .collect()
}

fn test_box() -> Mesh {
    boxed(
        Vec3::new(-0.04, -0.03, -0.02),
        Vec3::new(0.04, 0.03, 0.02),
        [
            Vec3::new(0.9, 0.1, 0.1),
            Vec3::new(0.1, 0.9, 0.1),
            Vec3::new(0.1, 0.1, 0.9),
            Vec3::new(0.9, 0.9, 0.1),
            Vec3::new(0.1, 0.9, 0.9),
            Vec3::new(0.9, 0.1, 0.9),
        ],
    )
}

#[test]
fn a_crop_window_tile_equals_that_sub_rectangle_of_the_full_render() {
    let mut r = renderer(RenderConfig::default());
    let gpu = r.upload(&test_box()).unwrap_or_else(|e| panic!("{e}"));
    let k = intrinsics();
    let full_views = turned_box_views(k, 3, 11);
    let (x0, y0, w, h) = (37u32, 25u32, 64u32, 48u32);
    let crop_views: Vec<View> = full_views
        .iter()
        .map(|v| View {
            camera_from_object: v.camera_from_object,
            intrinsics: k.crop(x0 as f32, y0 as f32, w, h),
        })
        .collect();
    let full = r
        .render(&gpu, &full_views, RenderOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let crop = r
        .render(&gpu, &crop_views, RenderOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((crop.tile_width, crop.tile_height), (w, h));
    for i in 0..full_views.len() {
        let mut covered = 0;
        for v in 0..h {
            for u in 0..w {
                let a = full.depth_at(i, u + x0, v + y0);
                let b = crop.depth_at(i, u, v);
                assert_eq!(a > 0.0, b > 0.0, "view {i} mask at crop pixel ({u},{v})");
                assert!(
                    (a - b).abs() * 1000.0 < DEPTH_TOL_MM,
                    "view {i} ({u},{v}): {a} vs {b}"
                );
                let ca = full.color(i)[((v + y0) * 160 + u + x0) as usize];
                let cb = crop.color(i)[(v * w + u) as usize];
                assert!(
                    ca.iter().zip(cb).all(|(p, q)| p.abs_diff(q) <= 1),
                    "colour {ca:?} vs {cb:?}"
                );
                covered += (b > 0.0) as u32;
            }
        }
        assert!(
            covered > 200,
            "view {i}: the box shows in the window ({covered} px)"
        );
    }
}

#[test]
fn many_views_in_one_call_equal_single_view_calls() {
    let mut r = renderer(RenderConfig::default());
    let gpu = r.upload(&test_box()).unwrap_or_else(|e| panic!("{e}"));
    let views = turned_box_views(intrinsics(), 40, 5);
    let batch = r
        .render(&gpu, &views, RenderOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(batch.len(), 40);
    for (i, view) in views.iter().enumerate() {
        let single = r
            .render(&gpu, std::slice::from_ref(view), RenderOptions::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let (a, b) = (batch.depth_m(i), single.depth_m(0));
        // The tile's place in the atlas shifts framebuffer coordinates by whole pixels only.
        let mask_diff = a
            .iter()
            .zip(b)
            .filter(|(p, q)| (**p > 0.0) != (**q > 0.0))
            .count();
        assert_eq!(mask_diff, 0, "view {i}: masks differ at {mask_diff} px");
        let worst = a
            .iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst * 1000.0 < DEPTH_TOL_MM,
            "view {i}: depth differs by {} mm",
            worst * 1000.0
        );
        let colour_diff = batch
            .color(i)
            .iter()
            .zip(single.color(0))
            .filter(|(p, q)| p.iter().zip(*q).any(|(x, y)| x.abs_diff(*y) > 1))
            .count();
        assert_eq!(
            colour_diff, 0,
            "view {i}: colour differs by > 1 at {colour_diff} px"
        );
    }
}

#[test]
fn resources_are_reused_across_calls_and_results_repeat() {
    // The device's resources: a device path (the host path allocates none).
    let mut r = renderer(with_method(DepthMethod::Compute));
    let gpu = r.upload(&test_box()).unwrap_or_else(|e| panic!("{e}"));
    let views = turned_box_views(intrinsics(), 30, 9);
    let first = r
        .render(&gpu, &views, RenderOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let first_depth = r
        .render(&gpu, &views, RenderOptions::depth_only())
        .unwrap_or_else(|e| panic!("{e}"));
    // Warm now for both kinds of call (colour; depth only, which may take another path).
    let warm = r.allocation_count();
    assert!(warm > 0);
    let second = r
        .render(&gpu, &views, RenderOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    // A smaller batch and a depth-only batch fit in what is there.
    let _ = r
        .render(&gpu, &views[..7], RenderOptions::depth_only())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut reused = Renders::default();
    r.render_into(&gpu, &views, RenderOptions::default(), &mut reused)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        r.allocation_count(),
        warm,
        "no new GPU textures or buffers once warm"
    );
    assert_eq!(first.all_depth_m(), second.all_depth_m());
    let again = r
        .render(&gpu, &views, RenderOptions::depth_only())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(first_depth.all_depth_m(), again.all_depth_m());
    assert_eq!(r.allocation_count(), warm);
    assert_eq!(first.all_depth_m(), reused.all_depth_m());
    for i in 0..views.len() {
        assert_eq!(first.color(i), second.color(i));
    }
    // Twice the views need a bigger atlas: that, and only that, allocates.
    let more = turned_box_views(intrinsics(), 60, 10);
    let big = r
        .render(&gpu, &more, RenderOptions::default())
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(r.allocation_count() > warm);
    assert_eq!(big.len(), 60);
}

#[test]
fn back_face_culling_matches_unculled_on_a_closed_box() {
    // Only holds if "counter-clockwise from outside" is what the pipeline calls front.
    let views = turned_box_views(intrinsics(), 12, 21);
    let plain = render_one(
        &mut renderer(RenderConfig::default()),
        &test_box(),
        &views,
        RenderOptions::default(),
    );
    let culled_cfg = RenderConfig {
        cull_back_faces: BackFaceCulling::Always,
        ..RenderConfig::default()
    };
    let culled = render_one(
        &mut renderer(culled_cfg),
        &test_box(),
        &views,
        RenderOptions::default(),
    );
    assert_eq!(plain.all_depth_m(), culled.all_depth_m());
}

#[test]
fn a_view_that_cannot_see_the_mesh_is_background_and_leaves_the_others_alone() {
    let mut r = renderer(RenderConfig::default());
    let gpu = r.upload(&test_box()).unwrap_or_else(|e| panic!("{e}"));
    let mut views = turned_box_views(intrinsics(), 3, 2);
    let behind = View {
        camera_from_object: Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.0, -0.5)),
        intrinsics: intrinsics(),
    };
    let alone = r
        .render(&gpu, &views, RenderOptions::depth_only())
        .unwrap_or_else(|e| panic!("{e}"));
    views.insert(1, behind);
    let out = r
        .render(&gpu, &views, RenderOptions::depth_only())
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(out.depth_m(1).iter().all(|&z| z == 0.0));
    for (i, j) in [(0, 0), (2, 1)] {
        let hits = |d: &[f32]| d.iter().filter(|&&z| z > 0.0).count();
        let (a, b) = (out.depth_m(i), alone.depth_m(j));
        assert!(hits(b) > 100, "view {j} shows the box");
        assert_eq!(hits(a), hits(b), "view {i}");
        assert!(a
            .iter()
            .zip(b)
            .all(|(p, q)| (p - q).abs() * 1000.0 < DEPTH_TOL_MM));
    }
}

#[test]
fn bad_input_is_an_error_that_says_what_is_wrong() {
    let mut r = renderer(RenderConfig::default());
    let mut bad = square(0.1, Vec3::ONE);
    bad.triangles.push([0, 1, 9]);
    match r.upload(&bad) {
        Err(
            e @ RenderError::IndexOutOfRange {
                triangle: 2,
                index: 9,
                count: 4,
            },
        ) => {
            assert!(
                e.to_string().contains("triangle 2 refers to vertex 9"),
                "{e}"
            );
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("accepted an out-of-range index"),
    }
    assert!(matches!(
        r.upload(&Mesh::default()),
        Err(RenderError::EmptyMesh)
    ));
    let mut short = square(0.1, Vec3::ONE);
    short.colors.pop();
    assert!(matches!(
        r.upload(&short),
        Err(RenderError::AttributeCount {
            field: "colors",
            got: 3,
            expected: 4
        })
    ));
    let gpu = r
        .upload(&square(0.1, Vec3::ONE))
        .unwrap_or_else(|e| panic!("{e}"));
    let k = intrinsics();
    let views = [
        View {
            camera_from_object: tilted_pose(),
            intrinsics: k,
        },
        View {
            camera_from_object: tilted_pose(),
            intrinsics: k.crop(0.0, 0.0, 64, 64),
        },
    ];
    match r.render(&gpu, &views, RenderOptions::default()) {
        Err(e @ RenderError::MixedTileSize { index: 1, .. }) => {
            assert!(
                e.to_string().contains("view 1 is 64x64, view 0 is 160x120"),
                "{e}"
            );
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("accepted mixed tile sizes"),
    }
    assert!(r
        .render(&gpu, &[], RenderOptions::default())
        .map(|o| o.is_empty())
        .unwrap_or(false));
}

/// A bumpy closed surface of a few thousand triangles with smooth normals and colours,
/// wound counter-clockwise seen from outside, with one vertex at each pole.
fn bumpy_sphere(rings: usize, segments: usize) -> Mesh {
    let mut m = Mesh::default();
    let mut push = |theta: f32, phi: f32| {
        let dir = Vec3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        );
        let r = 0.04 * (1.0 + 0.12 * (5.0 * theta).sin() * (4.0 * phi).cos());
        m.positions.push(dir * r);
        m.colors.push(dir * 0.5 + Vec3::splat(0.5));
    };
    push(0.0, 0.0);
    for i in 1..rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segments {
            push(theta, std::f32::consts::TAU * j as f32 / segments as f32);
        }
    }
    push(std::f32::consts::PI, 0.0);
    let south = (m.positions.len() - 1) as u32;
    let at = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
    for j in 0..segments {
        m.triangles.push([0, at(1, j), at(1, j + 1)]);
        m.triangles
            .push([south, at(rings - 1, j + 1), at(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
            m.triangles.push([a, c, b]);
            m.triangles.push([b, c, d]);
        }
    }
    m.compute_normals();
    m
}

#[test]
fn agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh_raster() {
    agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh(DepthMethod::Raster);
}

#[test]
fn agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh_compute() {
    agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh(DepthMethod::Compute);
}

#[test]
fn agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh_host() {
    agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh(DepthMethod::Host);
}

fn agrees_with_the_cpu_ray_caster_on_a_bumpy_mesh(method: DepthMethod) {
    let mesh = bumpy_sphere(40, 48);
    let caster = RayCaster::new(&mesh).unwrap_or_else(|e| panic!("{e}"));
    let mut r = renderer(with_method(method));
    let gpu = r.upload(&mesh).unwrap_or_else(|e| panic!("{e}"));
    let k = Intrinsics::new(280.0, 280.0, 63.5, 63.5, 128, 128);
    let views = turned_box_views(k, 8, 33);
    let out = r
        .render(&gpu, &views, RenderOptions::depth_only())
        .unwrap_or_else(|e| panic!("{e}"));
    for (i, view) in views.iter().enumerate() {
        let ray = caster.cast(&k, &view.camera_from_object);
        let gpu_depth = out.depth_m(i);
        let (mut both, mut either) = (0usize, 0usize);
        let mut diffs_mm = Vec::new();
        for (a, b) in gpu_depth.iter().zip(&ray.depth_m) {
            let (ha, hb) = (*a > 0.0, *b > 0.0);
            both += (ha && hb) as usize;
            either += (ha || hb) as usize;
            if ha && hb {
                diffs_mm.push((a - b).abs() * 1000.0);
            }
        }
        let iou = both as f64 / either.max(1) as f64;
        diffs_mm.sort_by(f32::total_cmp);
        let median = diffs_mm[diffs_mm.len() / 2];
        let p99 = diffs_mm[diffs_mm.len() * 99 / 100];
        assert!(both > 1000, "view {i}: the mesh shows ({both} px)");
        assert!(iou > 0.99, "view {i}: mask IoU {iou}");
        assert!(
            median < 0.01,
            "view {i}: median depth difference {median} mm"
        );
        assert!(p99 < DEPTH_TOL_MM, "view {i}: 99th percentile {p99} mm");
    }
}

#[test]
fn compute_host_and_raster_depth_agree_and_culling_changes_nothing_on_closed_meshes() {
    let k = Intrinsics::new(280.0, 280.0, 63.5, 63.5, 128, 128);
    let views = turned_box_views(k, 16, 44);
    for mesh in [test_box(), bumpy_sphere(40, 48)] {
        let reference = {
            let cfg = RenderConfig {
                depth_method: DepthMethod::Raster,
                cull_back_faces: BackFaceCulling::Never,
                ..RenderConfig::default()
            };
            render_one(
                &mut renderer(cfg),
                &mesh,
                &views,
                RenderOptions::depth_only(),
            )
        };
        for (method, culling) in [
            (DepthMethod::Compute, BackFaceCulling::Never),
            (DepthMethod::Compute, BackFaceCulling::Auto),
            (DepthMethod::Raster, BackFaceCulling::Auto),
            (DepthMethod::Host, BackFaceCulling::Never),
            (DepthMethod::Host, BackFaceCulling::Auto),
        ] {
            let cfg = RenderConfig {
                depth_method: method,
                cull_back_faces: culling,
                ..RenderConfig::default()
            };
            let mut r = renderer(cfg);
            let gpu = r.upload(&mesh).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                gpu.is_closed_outward(),
                "test meshes are closed and wound outwards"
            );
            let out = r
                .render(&gpu, &views, RenderOptions::depth_only())
                .unwrap_or_else(|e| panic!("{e}"));
            let (a, b) = (reference.all_depth_m(), out.all_depth_m());
            // Silhouette pixels whose centre is within the raster pipeline's sub-pixel
            // snapping (1/256 px) of an edge may differ; nothing else may.
            let mask_diff = a
                .iter()
                .zip(b)
                .filter(|(p, q)| (**p > 0.0) != (**q > 0.0))
                .count();
            let covered = a.iter().filter(|&&z| z > 0.0).count();
            assert!(covered > 5000, "the mesh shows ({covered} px)");
            assert!(
                mask_diff * 2000 < covered,
                "{method:?}/{culling:?}: masks differ at {mask_diff} of {covered} px"
            );
            let mut diffs: Vec<f32> = a
                .iter()
                .zip(b)
                .filter(|(p, q)| **p > 0.0 && **q > 0.0)
                .map(|(p, q)| (p - q).abs() * 1000.0)
                .collect();
            diffs.sort_by(f32::total_cmp);
            // Where an edge between two faces crosses a pixel centre the two rasterisers may
            // take different sides (raster snaps vertices to 1/256 px), so the tail may be
            // a little larger on creases.
            let p999 = diffs[diffs.len() * 999 / 1000];
            let worst = diffs[diffs.len() - 1];
            assert!(
                p999 < DEPTH_TOL_MM && worst < 1.0,
                "{method:?}/{culling:?}: depth differs by {p999} mm (99.9 %), {worst} mm (max)"
            );
        }
    }
}

#[test]
fn closedness_is_detected_for_culling() {
    let mut r = renderer(RenderConfig::default());
    let up = |r: &mut Renderer, m: &Mesh| r.upload(m).unwrap_or_else(|e| panic!("{e}"));
    assert!(up(&mut r, &test_box()).is_closed_outward());
    assert!(
        !up(&mut r, &square(0.1, Vec3::ONE)).is_closed_outward(),
        "open"
    );
    let mut inside_out = test_box();
    for t in &mut inside_out.triangles {
        t.swap(1, 2);
    }
    assert!(
        !up(&mut r, &inside_out).is_closed_outward(),
        "wound inwards"
    );
}

/// A pixel whose 3×3 neighbourhood holds both mask values: where a pixel centre may lie on
/// (or within rounding of) a silhouette edge.
fn on_silhouette(mask: &[bool], w: usize, h: usize, x: usize, y: usize) -> bool {
    let here = mask[y * w + x];
    (y.saturating_sub(1)..(y + 2).min(h))
        .any(|yy| (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| mask[yy * w + xx] != here))
}

/// A smooth two-colour gradient texture, so that bilinear sampling has something to show.
fn gradient_texture(side: u32) -> Texture {
    let rgba = (0..side * side)
        .flat_map(|i| {
            let (x, y) = (i % side, i / side);
            let s = |v: u32| (40 + v * 180 / (side - 1)) as u8;
            [s(x), s(y), s(side - 1 - x), 255]
        })
        .collect();
    Texture {
        width: side,
        height: side,
        rgba,
    }
}

#[test]
fn compute_colour_agrees_with_the_graphics_pipeline() {
    colour_agrees(DepthMethod::Raster, DepthMethod::Compute, 2, 0.98, 500);
}

/// The host rasteriser runs the compute shader's arithmetic: its masks agree with the compute
/// path's to the pixel centres that lie on an edge, and its colours within a level.
#[test]
fn host_colour_agrees_with_the_compute_rasteriser() {
    colour_agrees(DepthMethod::Compute, DepthMethod::Host, 1, 0.995, 5000);
}

/// Colour calls of `method` against `reference` on four meshes (vertex colours with and
/// without normals, flat faces, a texture): at least `min_fraction` of the pixels both cover
/// within `levels`, and masks that differ only on the silhouette, at under 1 / `mask_ratio`
/// of the covered pixels.
fn colour_agrees(
    reference: DepthMethod,
    method: DepthMethod,
    levels: u8,
    min_fraction: f64,
    mask_ratio: usize,
) {
    let k = Intrinsics::new(280.0, 280.0, 63.5, 63.5, 128, 128);
    let views = turned_box_views(k, 12, 55);
    let mut no_normals = bumpy_sphere(30, 36);
    no_normals.normals.clear();
    let mut textured = square(0.05, Vec3::new(0.9, 0.8, 1.0));
    textured.texture = Some(gradient_texture(16));
    let meshes = [
        ("bumpy sphere", bumpy_sphere(40, 48)),
        ("no normals (face normal)", no_normals),
        ("box (flat faces)", test_box()),
        ("textured square", textured),
    ];
    for (name, mesh) in &meshes {
        let compute_renderer = renderer(with_method(DepthMethod::Compute));
        if !compute_renderer.color_on_compute() {
            // Lavapipe has 64-bit atomics; a GPU without them draws colour with raster only.
            assert!(!compute_renderer.is_cpu(), "lavapipe offers 64-bit atomics");
            eprintln!(
                "skipped: {} has no 64-bit atomics",
                compute_renderer.adapter_info()
            );
            return;
        }
        let a = render_one(
            &mut renderer(with_method(reference)),
            mesh,
            &views,
            RenderOptions::default(),
        );
        let b = render_one(
            &mut renderer(with_method(method)),
            mesh,
            &views,
            RenderOptions::default(),
        );
        assert!(a.has_color() && b.has_color());
        let (w, h) = (k.width as usize, k.height as usize);
        let (mut covered, mut close, mut mask_diff) = (0usize, 0usize, 0usize);
        for i in 0..views.len() {
            let ref_mask = a.mask(i);
            let (ca, cb) = (a.color(i), b.color(i));
            for (p, (&z, c)) in b.depth_m(i).iter().zip(cb).enumerate() {
                // The colour covers exactly the depth's mask.
                assert_eq!(
                    z > 0.0,
                    c[3] == 255,
                    "{name}: view {i} px {p}: depth {z} but colour {c:?}"
                );
                if (z > 0.0) != ref_mask[p] {
                    mask_diff += 1;
                    assert!(
                        on_silhouette(&ref_mask, w, h, p % w, p / w),
                        "{name}: view {i}: masks differ inside at px {p}"
                    );
                } else if z > 0.0 {
                    covered += 1;
                    let worst = (0..3).map(|ch| ca[p][ch].abs_diff(c[ch])).max();
                    close += (worst <= Some(levels)) as usize;
                }
            }
        }
        assert!(covered > 5000, "{name}: the mesh shows ({covered} px)");
        let fraction = close as f64 / covered as f64;
        assert!(
            fraction >= min_fraction,
            "{method:?} against {reference:?}, {name}: only {:.2} % of pixels within {levels} levels",
            fraction * 100.0
        );
        assert!(
            mask_diff * mask_ratio < covered,
            "{method:?} against {reference:?}, {name}: masks differ at {mask_diff} of {covered} px"
        );
    }
}

#[test]
fn a_bigger_batch_of_smaller_tiles_draws_every_view() {
    // 60 views of 128² size every buffer but the view list; 100 views of 32² then need a
    // longer view list while the pixel buffers still fit.
    let k = Intrinsics::new(280.0, 280.0, 63.5, 63.5, 128, 128);
    let small = k.crop(48.0, 48.0, 32, 32);
    for opts in [RenderOptions::default(), RenderOptions::depth_only()] {
        let mut r = renderer(RenderConfig::default());
        let gpu = r.upload(&test_box()).unwrap_or_else(|e| panic!("{e}"));
        let _ = r
            .render(&gpu, &turned_box_views(k, 60, 3), opts)
            .unwrap_or_else(|e| panic!("{e}"));
        let views = turned_box_views(small, 100, 4);
        let batch = r
            .render(&gpu, &views, opts)
            .unwrap_or_else(|e| panic!("{e}"));
        let fresh = render_one(
            &mut renderer(RenderConfig::default()),
            &test_box(),
            &views,
            opts,
        );
        for i in [0, 63, 64, 99] {
            assert_eq!(
                batch.depth_m(i),
                fresh.depth_m(i),
                "view {i} of the second call"
            );
            assert_eq!(batch.color(i), fresh.color(i), "view {i} colour");
        }
        assert!(batch.depth_m(99).iter().any(|&z| z > 0.0), "view 99 shows");
    }
}

/// The host and compute rasterisers do not clip: a call whose mesh reaches a view's near
/// plane goes to the graphics pipeline, so a large square through the near plane comes back
/// whole, the same as on the raster path.
#[test]
fn a_mesh_through_the_near_plane_is_drawn_whole_on_every_path() {
    let k = intrinsics();
    // Tilted 60° about x through z = 0.3 m: the square's near half reaches behind the camera.
    let pose = Pose::new(
        rotation_from_axis_angle(Vec3::X, 1.05),
        Vec3::new(0.0, 0.0, 0.3),
    );
    let views = [View {
        camera_from_object: pose,
        intrinsics: k,
    }];
    let mesh = square(0.5, Vec3::splat(0.6));
    let raster = render_one(
        &mut renderer(with_method(DepthMethod::Raster)),
        &mesh,
        &views,
        RenderOptions::default(),
    );
    let covered = raster.depth_m(0).iter().filter(|&&z| z > 0.0).count();
    assert!(
        covered * 2 > (k.width * k.height) as usize,
        "the square fills most of the view ({covered} px)"
    );
    for method in [DepthMethod::Host, DepthMethod::Compute] {
        let out = render_one(
            &mut renderer(with_method(method)),
            &mesh,
            &views,
            RenderOptions::default(),
        );
        assert_eq!(out.depth_m(0), raster.depth_m(0), "{method:?}");
        assert_eq!(out.color(0), raster.color(0), "{method:?}");
    }
}

/// A mesh whose bounding sphere reaches the near plane is drawn by the host rasteriser, not sent
/// to the graphics pipeline, when every vertex lies beyond the plane, or when the triangles
/// that reach it lie outside the view (a cable's far end behind the camera), and the same as
/// there; a triangle through the near plane inside the view still goes to the pipeline.
#[test]
fn a_wide_mesh_stays_on_the_host_path_unless_the_near_plane_cuts_what_shows() {
    let k = intrinsics();
    // Two 4 cm squares 2 m apart (a cable's far end and its plug).
    let mut mesh = square(0.02, Vec3::new(0.7, 0.3, 0.2));
    for p in mesh.positions.iter_mut() {
        *p += Vec3::new(-1.0, 0.0, 0.0);
    }
    let right = square(0.02, Vec3::new(0.7, 0.3, 0.2));
    let base = mesh.positions.len() as u32;
    mesh.positions.extend(
        right
            .positions
            .iter()
            .map(|p| *p + Vec3::new(1.0, 0.0, 0.0)),
    );
    mesh.normals.extend(right.normals);
    mesh.colors.extend(right.colors);
    mesh.uvs.extend(right.uvs);
    mesh.triangles
        .extend(right.triangles.iter().map(|t| t.map(|i| i + base)));
    let view = |pose| {
        [View {
            camera_from_object: pose,
            intrinsics: k,
        }]
    };
    // The right square 0.5 m ahead; the sphere (radius ~1 m) reaches behind the camera.
    let ahead = view(Pose::new(Mat3::IDENTITY, Vec3::new(-1.0, 0.0, 0.5)));
    // Turned 30° about y: the left square 0.5 m behind the camera, far to the left.
    let behind = view(Pose::new(
        rotation_from_axis_angle(Vec3::Y, -30f32.to_radians()),
        Vec3::new(-0.866, 0.0, 0.0),
    ));
    let mut host = renderer(with_method(DepthMethod::Host));
    let gpu = host.upload(&mesh).unwrap_or_else(|e| panic!("upload: {e}"));
    for (name, views) in [("ahead", ahead), ("behind", behind)] {
        assert_eq!(host.path_of(&gpu, &views, true), "host", "{name}");
        let out = host
            .render(&gpu, &views, RenderOptions::default())
            .unwrap_or_else(|e| panic!("render: {e}"));
        let raster = render_one(
            &mut renderer(with_method(DepthMethod::Raster)),
            &mesh,
            &views,
            RenderOptions::default(),
        );
        let covered = out.depth_m(0).iter().filter(|&&z| z > 0.0).count();
        assert!(covered > 200, "{name}: the plug shows ({covered} px)");
        let agree = out
            .depth_m(0)
            .iter()
            .zip(raster.depth_m(0))
            .filter(|(a, b)| (*a - *b).abs() < 1e-5)
            .count();
        assert!(
            agree + 40 >= out.depth_m(0).len(),
            "{name}: host and raster depth agree but on the silhouette ({agree} of {})",
            out.depth_m(0).len()
        );
    }
    // A square tilted through the near plane in the middle of the view.
    let through = square(0.5, Vec3::splat(0.6));
    let gpu = host
        .upload(&through)
        .unwrap_or_else(|e| panic!("upload: {e}"));
    let tilted = view(Pose::new(
        rotation_from_axis_angle(Vec3::X, 1.05),
        Vec3::new(0.0, 0.0, 0.3),
    ));
    assert_eq!(host.path_of(&gpu, &tilted, true), "raster");
}
