//! A small BOP-format capture of rigid, untextured objects, built from code so the repository
//! holds no binary fixture: two objects made of boxes (an L-bracket with a nub, a housing with
//! a boss and a tab; no rotational symmetry), each standing on a table with a distractor
//! beside it, seen by a camera moving around it (LINEMOD-like intrinsics, 640×480). Depth is
//! ray-cast and given a real sensor's faults: axial noise growing with z², holes at depth edges
//! and grazing angles, random dropouts, and 1 mm quantisation (depth_scale 1.0, as LINEMOD's).
//! Colour is Lambertian grey with sensor noise. Every file is written by partpose's own BOP
//! writers, so the reader sees exactly what a capture tool would give it.

use glam::{Mat3, Vec2, Vec3};
use partpose::dataset::{
    self, DepthImage, GtInstance, Keypoint, MaskKind, ModelInfo, SceneCamera, Split,
};
use partpose::geometry::{rotation_looking_along, Intrinsics, Pose};
use partpose::mesh::{diameter_of, write_ply, Mesh};
use partpose::render::raycast::RayCaster;
use partpose::synth::builder::{Frame, MeshBuilder};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

pub const OBJECTS: [u32; 2] = [1, 2];
/// `depth_mm = value · DEPTH_SCALE`: 1 mm steps.
pub const DEPTH_SCALE: f32 = 1.0;
const TABLE_LABEL: u32 = 0;
const OBJECT_LABEL: u32 = 1;
const DISTRACTOR_LABEL: u32 = 2;
const CAMERA_DISTANCE_M: f32 = 0.42;
const CAMERA_ELEVATION_DEG: f32 = 50.0;
/// Axial noise σ = this · z² (1 mm at 0.3 m) and the other sensor faults.
const SIGMA_AT_1M_M: f32 = 0.0111;
const EDGE_JUMP_REL: f32 = 0.02;
const EDGE_HOLE_PROB: f32 = 0.6;
const GRAZING_COS: f32 = 0.15;
const DROPOUT_PROB: f32 = 0.005;
const RGB_SIGMA_8BIT: f32 = 2.0;

pub fn intrinsics() -> Intrinsics {
    Intrinsics::new(572.4, 573.6, 325.3, 242.0, 640, 480)
}

fn grey(_: Vec3, _: Vec3) -> Vec3 {
    Vec3::splat(0.7)
}

fn boxes(parts: &[(Vec3, Vec3)]) -> Mesh {
    let mut b = MeshBuilder::new();
    for (centre, half) in parts {
        b.rounded_box(Frame::at(*centre), *half, 0.001, 0.004, grey);
    }
    let (mut mesh, _) = b.finish();
    // Untextured: no colours, no texture, as many CAD models are.
    mesh.colors.clear();
    mesh
}

/// The object's mesh (model frame, metres) and a model point on its surface for the
/// reference keypoint.
pub fn object(obj_id: u32) -> (Mesh, Vec3) {
    match obj_id {
        1 => (
            boxes(&[
                (Vec3::ZERO, Vec3::new(0.03, 0.01, 0.008)),
                (Vec3::new(0.02, 0.025, 0.0), Vec3::new(0.01, 0.015, 0.008)),
                (
                    Vec3::new(-0.018, 0.0, 0.012),
                    Vec3::new(0.006, 0.006, 0.005),
                ),
            ]),
            Vec3::new(0.0, 0.0, 0.008),
        ),
        _ => (
            boxes(&[
                (Vec3::ZERO, Vec3::new(0.025, 0.018, 0.012)),
                (
                    Vec3::new(0.012, 0.008, 0.017),
                    Vec3::new(0.006, 0.006, 0.006),
                ),
                (
                    Vec3::new(-0.029, -0.008, -0.006),
                    Vec3::new(0.006, 0.006, 0.004),
                ),
            ]),
            Vec3::new(-0.01, -0.005, 0.012),
        ),
    }
}

/// The object on the table (z = 0 is the table top, world frame).
pub fn world_from_object(obj_id: u32, mesh: &Mesh) -> Pose {
    let rotation = match obj_id {
        1 => Mat3::from_rotation_z(0.7),
        _ => Mat3::from_rotation_z(-0.4) * Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2),
    };
    let lowest = mesh
        .positions
        .iter()
        .map(|p| (rotation * *p).z)
        .fold(f32::MAX, f32::min);
    Pose::new(rotation, Vec3::new(0.0, 0.0, -lowest))
}

fn look_at(target: Vec3, elevation_deg: f32, azimuth_deg: f32) -> Pose {
    let (e, a) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
    let eye = target + Vec3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin()) * CAMERA_DISTANCE_M;
    Pose::new(rotation_looking_along(target - eye, Vec3::NEG_Z), eye)
}

/// The table quad and a distractor box, in the world frame, with labels per triangle.
fn scene_mesh(object_in_world: &Mesh) -> (Mesh, Vec<u32>) {
    let mut mesh = object_in_world.clone();
    let mut labels = vec![OBJECT_LABEL; mesh.triangles.len()];
    let s = 0.4;
    let table = Mesh {
        positions: vec![
            Vec3::new(-s, -s, 0.0),
            Vec3::new(s, -s, 0.0),
            Vec3::new(s, s, 0.0),
            Vec3::new(-s, s, 0.0),
        ],
        normals: vec![Vec3::Z; 4],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        ..Mesh::default()
    };
    mesh.merge(&table);
    labels.extend([TABLE_LABEL; 2]);
    let distractor = boxes(&[(Vec3::new(0.1, -0.07, 0.02), Vec3::new(0.02, 0.015, 0.02))]);
    mesh.merge(&distractor);
    labels.extend(vec![DISTRACTOR_LABEL; distractor.triangles.len()]);
    (mesh, labels)
}

struct Capture {
    rgb: image::RgbImage,
    depth: DepthImage,
    object_mask: image::GrayImage,
}

fn albedo(label: u32, world_point: Vec3) -> Vec3 {
    match label {
        OBJECT_LABEL => Vec3::new(0.78, 0.75, 0.7),
        DISTRACTOR_LABEL => Vec3::new(0.2, 0.3, 0.6),
        // A tiled table: something for a descriptor to see around the object.
        _ => {
            let tile = ((world_point.x / 0.03).floor() + (world_point.y / 0.03).floor()) as i32;
            if tile.rem_euclid(2) == 0 {
                Vec3::new(0.45, 0.36, 0.28)
            } else {
                Vec3::new(0.38, 0.3, 0.24)
            }
        }
    }
}

fn capture(caster: &RayCaster, world_from_camera: &Pose, seed: u64) -> Capture {
    let k = intrinsics();
    let camera_from_world = world_from_camera.inverse();
    let img = caster.cast(&k, &camera_from_world);
    let (w, h) = (k.width as usize, k.height as usize);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let light_world = Vec3::new(0.3, -0.4, 1.0).normalize();
    let light = camera_from_world.transform_vector(light_world);
    let mut rgb = image::RgbImage::new(k.width, k.height);
    let mut depth = vec![0.0f32; w * h];
    let mut mask = image::GrayImage::new(k.width, k.height);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let z = img.depth_m[i];
            if z <= 0.0 {
                continue;
            }
            let label = img.label[i];
            let n = img.normal_camera[i];
            let p_cam = k.unproject(Vec2::new(u as f32, v as f32), z);
            let world = world_from_camera.transform_point(p_cam);
            let shade = 0.35 + 0.65 * n.dot(light).max(0.0);
            let c = albedo(label, world) * shade;
            let noisy = |x: f32, rng: &mut ChaCha8Rng| {
                let g: f32 = rng.random_range(-1.0..1.0) + rng.random_range(-1.0..1.0);
                (x * 255.0 + g * RGB_SIGMA_8BIT).round().clamp(0.0, 255.0) as u8
            };
            rgb.put_pixel(
                u as u32,
                v as u32,
                image::Rgb([
                    noisy(c.x, &mut rng),
                    noisy(c.y, &mut rng),
                    noisy(c.z, &mut rng),
                ]),
            );
            if label == OBJECT_LABEL {
                mask.put_pixel(u as u32, v as u32, image::Luma([255]));
            }
            // The sensor: holes at depth edges and grazing angles, dropouts, axial noise.
            let mut jump = 0.0f32;
            for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (uu, vv) = (u as i64 + du, v as i64 + dv);
                if uu >= 0 && vv >= 0 && (uu as usize) < w && (vv as usize) < h {
                    let zn = img.depth_m[vv as usize * w + uu as usize];
                    jump = jump.max(if zn > 0.0 { (zn - z).abs() } else { z });
                }
            }
            let ray = p_cam.normalize();
            let r: f32 = rng.random();
            if (jump > EDGE_JUMP_REL * z || n.dot(-ray).abs() < GRAZING_COS) && r < EDGE_HOLE_PROB {
                continue;
            }
            if rng.random::<f32>() < DROPOUT_PROB {
                continue;
            }
            let g: f32 = (0..4).map(|_| rng.random_range(-1.0f32..1.0)).sum::<f32>() * 0.866;
            depth[i] = (z + g * SIGMA_AT_1M_M * z * z).max(0.0);
        }
    }
    Capture {
        rgb,
        depth: DepthImage {
            width: k.width,
            height: k.height,
            depth_m: depth,
        },
        object_mask: mask,
    }
}

fn save_png<P: image::PixelWithColorType>(
    img: &image::ImageBuffer<P, Vec<P::Subpixel>>,
    path: &Path,
) where
    [P::Subpixel]: image::EncodableLayout,
{
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    img.save(path).unwrap();
}

/// Writes the capture under `root`: models, references and one test scene per object
/// (scene id = obj id) of `views` images, the camera stepping `azimuth_step_deg` around it.
pub fn write(root: &Path, views: u32, azimuth_step_deg: f32) {
    let k = intrinsics();
    let mut infos = Vec::new();
    std::fs::create_dir_all(root.join("models")).unwrap();
    for obj_id in OBJECTS {
        let (mesh, key_point) = object(obj_id);
        write_ply(&root.join(format!("models/obj_{obj_id:06}.ply")), &mesh).unwrap();
        infos.push(ModelInfo {
            obj_id,
            diameter_m: diameter_of(&mesh.positions),
            bounds: mesh.bounds(),
        });
        let world_from_object = world_from_object(obj_id, &mesh);
        let in_world = mesh.transformed(&world_from_object);
        let (all, labels) = scene_mesh(&in_world);
        let caster = RayCaster::with_labels(&all, labels).unwrap();
        let target = world_from_object.translation;

        // The reference: another view, with its depth and camera so the descriptor knows scale.
        let ref_dir = dataset::reference_dir(root, obj_id);
        let ref_cam = look_at(target, 60.0, 200.0);
        let c = capture(&caster, &ref_cam, 1000 + obj_id as u64);
        save_png(&c.rgb, &ref_dir.join("rgb.png"));
        dataset::write_depth_png(&ref_dir.join("depth.png"), &c.depth, DEPTH_SCALE).unwrap();
        std::fs::write(
            ref_dir.join("camera.json"),
            format!(
                "{{\"cam_K\": {:?}, \"depth_scale\": {DEPTH_SCALE}}}\n",
                k.to_cam_k()
            ),
        )
        .unwrap();
        let uv = k
            .project(
                ref_cam
                    .inverse()
                    .transform_point(world_from_object.transform_point(key_point)),
            )
            .unwrap();
        dataset::write_keypoint(
            &ref_dir.join("keypoint.json"),
            &Keypoint {
                obj_id,
                uv: uv.to_array(),
            },
        )
        .unwrap();

        let scene = dataset::scene_dir(root, Split::Test, obj_id);
        let mut cams = BTreeMap::new();
        let mut gt = BTreeMap::new();
        for im_id in 0..views {
            let world_from_camera = look_at(
                target,
                CAMERA_ELEVATION_DEG,
                20.0 + azimuth_step_deg * im_id as f32,
            );
            let c = capture(
                &caster,
                &world_from_camera,
                obj_id as u64 * 100 + im_id as u64,
            );
            save_png(&c.rgb, &scene.join(format!("rgb/{im_id:06}.png")));
            dataset::write_depth_png(
                &scene.join(format!("depth/{im_id:06}.png")),
                &c.depth,
                DEPTH_SCALE,
            )
            .unwrap();
            for kind in [MaskKind::Visib, MaskKind::Rigid] {
                save_png(&c.object_mask, &dataset::mask_path(&scene, kind, im_id, 0));
            }
            cams.insert(
                im_id,
                SceneCamera {
                    cam_k: k.to_cam_k(),
                    depth_scale: DEPTH_SCALE,
                    world_from_camera: Some(world_from_camera),
                },
            );
            gt.insert(
                im_id,
                vec![GtInstance {
                    obj_id,
                    camera_from_object: world_from_camera.inverse().compose(&world_from_object),
                    joint_states: Default::default(),
                }],
            );
        }
        dataset::write_scene_camera(&scene.join("scene_camera.json"), &cams).unwrap();
        dataset::write_scene_gt(&scene.join("scene_gt.json"), &gt).unwrap();
    }
    dataset::write_models_info(&dataset::models_info_path(root), &infos).unwrap();
}

/// The fixture in a fresh temporary folder.
pub fn build(views: u32, azimuth_step_deg: f32) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), views, azimuth_step_deg);
    dir
}
