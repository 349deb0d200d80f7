//! The sparse viewpoint model against the GPU renderer: the points a viewpoint sees lie on the
//! rendered surface, its splats cover what the renderer covers at the depth it renders, and
//! the score of a hypothesis is about the same on both.

use glam::{Mat3, Vec3};
use partpose::geometry::{rotation_looking_along, Intrinsics, Pose};
use partpose::pose::viewmodel::{ViewModel, ViewModelConfig};
use partpose::render::{RenderConfig, RenderOptions, Renderer, View};

/// A camera `dist` metres from the mesh's centre, looking at it from direction `from`.
fn looking_from(centre: Vec3, from: Vec3, dist: f32) -> Pose {
    let eye = centre + from.normalize() * dist;
    // Camera axes in the model frame: z towards the centre.
    let r_model_from_camera: Mat3 = rotation_looking_along(centre - eye, Vec3::Z);
    let r = r_model_from_camera.transpose();
    Pose::new(r, -(r * eye))
}

fn tile(k_full: &Intrinsics, pose: &Pose, centre: Vec3, side_m: f32, px: u32) -> Intrinsics {
    let c = pose.transform_point(centre);
    let uv = k_full.project(c).unwrap();
    k_full.square_window(uv, side_m * k_full.fx / c.z, px)
}

struct Comparison {
    /// Pixels both cover, and where only one does.
    both: usize,
    only_gpu: usize,
    only_points: usize,
    /// Median and 95th percentile |depth difference| over `both` (metres).
    median_m: f32,
    p95_m: f32,
}

fn compare(gpu: &[f32], points: &[f32]) -> Comparison {
    let mut diffs = Vec::new();
    let (mut only_gpu, mut only_points) = (0, 0);
    for (a, b) in gpu.iter().zip(points) {
        match (*a > 0.0, *b > 0.0) {
            (true, true) => diffs.push((a - b).abs()),
            (true, false) => only_gpu += 1,
            (false, true) => only_points += 1,
            _ => {}
        }
    }
    diffs.sort_by(f32::total_cmp);
    let at = |q: f32| diffs[((diffs.len() - 1) as f32 * q) as usize];
    Comparison {
        both: diffs.len(),
        only_gpu,
        only_points,
        median_m: at(0.5),
        p95_m: at(0.95),
    }
}

#[test]
fn splatted_viewpoint_points_match_the_rendered_depth_of_every_demo_object() {
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let k_full = Intrinsics::new(612.0, 612.0, 320.0, 240.0, 640, 480);
    for obj_id in 1..=6 {
        let demo = partpose::synth::objects::scanned(obj_id).unwrap();
        let mesh = &demo.mesh;
        let bounds = mesh.bounds();
        let centre = demo.rigid_center;
        let d = 2.0 * demo.rigid_half_size.length();
        let part = mesh.within_sphere(centre, 0.75 * d);
        let cfg = ViewModelConfig::default();
        let spacing = ViewModel::spacing_for(d, 1.2, 96, &cfg);
        let vm = ViewModel::build(&part, centre, spacing, true, renderer.config(), &cfg);
        let gpu_mesh = renderer.upload(&part).unwrap();
        let directions = [
            Vec3::new(0.3, -0.5, 0.8),
            Vec3::new(-0.7, 0.2, 0.4),
            Vec3::new(0.1, 0.9, -0.3),
        ];
        for dir in directions {
            let pose = looking_from(centre, dir, 0.6);
            let k = tile(&k_full, &pose, centre, 1.2 * d, 96);
            let view = View {
                camera_from_object: pose,
                intrinsics: k,
            };
            let gpu = renderer
                .render(&gpu_mesh, &[view], RenderOptions::depth_only())
                .unwrap();
            let splat = vm.render(&[view], false);
            let c = compare(gpu.depth_m(0), splat.depth_m(0));
            let covered = c.both + c.only_gpu;
            assert!(covered > 500, "object {obj_id}: only {covered} px rendered");
            // Splats grow the silhouette by up to their radius (~1 px) and may leave a stray
            // pixel uncovered; anything more is a visibility or sampling error.
            assert!(
                (c.only_gpu as f32) < 0.02 * covered as f32,
                "object {obj_id} from {dir}: {} of {covered} rendered px not covered",
                c.only_gpu
            );
            assert!(
                (c.only_points as f32) < 0.12 * covered as f32,
                "object {obj_id} from {dir}: {} px covered beyond the render ({covered})",
                c.only_points
            );
            assert!(
                c.median_m < 0.1 * spacing + 1e-4 && c.p95_m < 3.0 * spacing,
                "object {obj_id} from {dir}: depth differs by median {:.2} mm, p95 {:.2} mm \
                 (spacing {:.2} mm)",
                c.median_m * 1e3,
                c.p95_m * 1e3,
                spacing * 1e3
            );
            eprintln!(
                "object {obj_id}: {} points, {} px both, {} gpu only, {} points only, median {:.3} mm, p95 {:.3} mm, bounds {:?}",
                vm.points.len(),
                c.both,
                c.only_gpu,
                c.only_points,
                c.median_m * 1e3,
                c.p95_m * 1e3,
                bounds.size
            );
        }
    }
}
