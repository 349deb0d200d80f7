//! One capture: a demo pattern (the object's shape and placement, the scene around it and its
//! train or test views), one view rendered through a camera and sensor model into
//! [`ViewImages`], and an object's reference capture with its keypoint.

use super::config::{
    CameraConfig, DepthNoiseConfig, LightingConfig, RgbNoiseConfig, SceneConfig, SynthConfig,
};
use super::objects::{self, PART_FLEX, PART_RIGID};
use super::scene::{self, Light, Scene, SrgbEncoder};
use super::{stream_seed, SynthError};
use crate::dataset::{Keypoint, Split};
use crate::geometry::{rotation_looking_along, Pose};
use glam::{Mat3, Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PURPOSE_PATTERN: u64 = 1;
const PURPOSE_VIEW: u64 = 2;
const PURPOSE_RGB: u64 = 3;
const PURPOSE_DEPTH: u64 = 4;
const PURPOSE_REFERENCE: u64 = 5;
/// Yaw of the object on the table in its reference image.
const REFERENCE_YAW: f32 = 0.4;

/// The camera at `distance` from `target`, seen from elevation/azimuth, looking at it with
/// the world's up appearing up in the image, then rolled.
pub(super) fn look_at(
    target: Vec3,
    distance: f32,
    elev_rad: f32,
    azim_rad: f32,
    roll_rad: f32,
) -> Pose {
    let offset = Vec3::new(
        elev_rad.cos() * azim_rad.cos(),
        elev_rad.cos() * azim_rad.sin(),
        elev_rad.sin(),
    ) * distance;
    let eye = target + offset;
    let rotation =
        rotation_looking_along(target - eye, Vec3::NEG_Z) * Mat3::from_rotation_z(roll_rad);
    Pose::new(rotation, eye)
}

/// One view of a pattern: its camera and light.
pub(super) struct ViewSpec {
    pub(super) im_id: u32,
    pub(super) world_from_camera: Pose,
    pub(super) light: Light,
    pub(super) seed: u64,
}

/// A pattern: the object's shape and placement, and the scene around it.
pub(super) struct Pattern {
    pub(super) world_from_object: Pose,
    pub(super) scene: Scene,
    pub(super) views: Vec<ViewSpec>,
}

fn jitter_light(light: &Light, cfg: &LightingConfig, rng: &mut ChaCha8Rng) -> Light {
    let j = cfg.view_direction_jitter_deg.to_radians();
    let axis = Vec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        0.0,
    )
    .normalize_or(Vec3::X);
    let mut towards = Mat3::from_axis_angle(axis, rng.random_range(-j..=j)) * light.towards;
    towards.z = towards.z.max(0.2);
    let gain = 1.0 + rng.random_range(-cfg.view_intensity_jitter..=cfg.view_intensity_jitter);
    Light {
        towards: towards.normalize(),
        key: light.key * gain,
        ambient: light.ambient * gain,
        fill: light.fill.map(|(t, c)| (t, c * gain)),
    }
}

/// A split's number in the random streams.
fn split_code(split: Split) -> u64 {
    match split {
        Split::Train => 0,
        Split::Test => 1,
    }
}

pub(super) fn make_pattern(
    cfg: &SynthConfig,
    obj_id: u32,
    split: Split,
    pattern: u32,
) -> Result<Pattern, SynthError> {
    let split_code = split_code(split);
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(
        cfg.seed,
        &[PURPOSE_PATTERN, obj_id as u64, split_code, pattern as u64],
    ));
    let deformation = objects::random_deformation(obj_id, &mut rng)
        .ok_or(SynthError::UnknownObject { obj_id })?;
    let object =
        objects::build(obj_id, &deformation).ok_or(SynthError::UnknownObject { obj_id })?;
    Ok(place(cfg, &object, split, pattern, &mut rng))
}

/// A pattern of an object already in its capture shape (an articulated object at a drawn
/// joint state): placement, scene and views from the pattern's own stream.
pub(super) fn make_pattern_of(
    cfg: &SynthConfig,
    object: &objects::DemoObject,
    split: Split,
    pattern: u32,
) -> Result<Pattern, SynthError> {
    let split_code = split_code(split);
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(
        cfg.seed,
        &[
            PURPOSE_PATTERN,
            object.obj_id as u64,
            split_code,
            pattern as u64,
        ],
    ));
    Ok(place(cfg, object, split, pattern, &mut rng))
}

/// Places `object` on the table, builds the scene around it and draws the split's views.
fn place(
    cfg: &SynthConfig,
    object: &objects::DemoObject,
    split: Split,
    pattern: u32,
    rng: &mut ChaCha8Rng,
) -> Pattern {
    let obj_id = object.obj_id;
    let split_code = split_code(split);
    let yaw = rng.random_range(0.0..std::f32::consts::TAU);
    let r = cfg.scene.placement_radius_m * rng.random::<f32>().sqrt();
    let a = rng.random_range(0.0..std::f32::consts::TAU);
    let world_from_object = Pose::new(
        Mat3::from_rotation_z(yaw),
        Vec3::new(r * a.cos(), r * a.sin(), object.rest_height_m),
    );
    let scene = Scene::build(object, &world_from_object, rng, &cfg.scene, &cfg.lighting);
    let target0 = world_from_object.transform_point(object.rigid_center);
    let v = &cfg.views;
    let mut views = Vec::new();
    let mut view_cam = |rng: &mut ChaCha8Rng, im_id: u32, elev: f32, azim: f32, dist: f32| {
        let jitter = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-0.5..0.5),
        ) * v.target_jitter_m;
        let roll = rng
            .random_range(-v.roll_jitter_deg..=v.roll_jitter_deg)
            .to_radians();
        let light = jitter_light(&scene.light, &cfg.lighting, rng);
        views.push(ViewSpec {
            im_id,
            world_from_camera: look_at(target0 + jitter, dist, elev, azim, roll),
            light,
            seed: stream_seed(
                cfg.seed,
                &[
                    PURPOSE_VIEW,
                    obj_id as u64,
                    split_code,
                    pattern as u64,
                    im_id as u64,
                ],
            ),
        });
    };
    match split {
        Split::Test => {
            let az0 = rng.random_range(0.0..std::f32::consts::TAU);
            let mut im_id = 0;
            for &e in &v.test_elevations_deg {
                for k in 0..v.test_azimuths {
                    let az = az0 + k as f32 / v.test_azimuths as f32 * std::f32::consts::TAU;
                    let d = rng.random_range(v.test_distance_m[0]..=v.test_distance_m[1]);
                    view_cam(rng, im_id, e.to_radians(), az, d);
                    im_id += 1;
                }
            }
        }
        Split::Train => {
            for im_id in 0..v.train_views {
                let e = rng.random_range(v.train_elevation_deg[0]..=v.train_elevation_deg[1]);
                let az = rng.random_range(0.0..std::f32::consts::TAU);
                let d = rng.random_range(v.train_distance_m[0]..=v.train_distance_m[1]);
                view_cam(rng, im_id, e.to_radians(), az, d);
            }
        }
    }
    Pattern {
        world_from_object,
        scene,
        views,
    }
}

/// The rendered, noisy images of one view.
pub struct ViewImages {
    pub width: u32,
    pub height: u32,
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// Sensor depth in metres, 0 = no reading.
    pub depth_m: Vec<f32>,
    /// Visible whole object / rigid part, 0 or 255.
    pub mask_visib: Vec<u8>,
    pub mask_rigid: Vec<u8>,
}

pub(super) fn render_view(
    cfg: &SynthConfig,
    scene: &Scene,
    view: &ViewSpec,
    encoder: &SrgbEncoder,
) -> ViewImages {
    render_view_with(
        cfg,
        &cfg.camera,
        &cfg.depth_noise,
        &cfg.rgb_noise,
        scene,
        view,
        encoder,
    )
}

/// One view through a given camera and sensor noise (`cfg.noise` still switches noise off).
pub(super) fn render_view_with(
    cfg: &SynthConfig,
    camera: &CameraConfig,
    depth_noise: &DepthNoiseConfig,
    rgb_noise: &RgbNoiseConfig,
    scene: &Scene,
    view: &ViewSpec,
    encoder: &SrgbEncoder,
) -> ViewImages {
    let k = camera.intrinsics();
    let clean = scene.render(&k, &view.world_from_camera, &view.light);
    let rgb = scene::finish_rgb(
        &clean,
        encoder,
        rgb_noise,
        cfg.noise,
        stream_seed(view.seed, &[PURPOSE_RGB]),
    );
    let depth_m = scene::sensor_depth(
        &clean,
        &k,
        depth_noise,
        cfg.noise,
        stream_seed(view.seed, &[PURPOSE_DEPTH]),
    );
    let mask = |f: &dyn Fn(u32) -> bool| -> Vec<u8> {
        clean
            .label
            .iter()
            .map(|&l| if f(l) { 255 } else { 0 })
            .collect()
    };
    ViewImages {
        width: k.width,
        height: k.height,
        rgb,
        depth_m,
        mask_visib: mask(&|l| l == PART_RIGID || l == PART_FLEX),
        mask_rigid: mask(&|l| l == PART_RIGID),
    }
}

/// The reference capture of an object: the scanned shape on a plain table, seen from 60°
/// elevation, and the keypoint at the projection of the rigid part's centre.
pub fn render_reference(
    cfg: &SynthConfig,
    obj_id: u32,
) -> Result<(ViewImages, Keypoint), SynthError> {
    let object = objects::scanned(obj_id).ok_or(SynthError::UnknownObject { obj_id })?;
    Ok(render_reference_of(cfg, &object, 0))
}

/// The reference capture of any object (in its scanned shape); `seed` 0 for the demo.
pub fn render_reference_of(
    cfg: &SynthConfig,
    object: &objects::DemoObject,
    seed: u64,
) -> (ViewImages, Keypoint) {
    let obj_id = object.obj_id;
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, &[PURPOSE_REFERENCE, obj_id as u64]));
    let world_from_object = Pose::new(
        Mat3::from_rotation_z(0.4),
        Vec3::new(0.0, 0.0, object.rest_height_m),
    );
    let scene_cfg = SceneConfig {
        distractors: [0, 0],
        ..cfg.scene.clone()
    };
    let scene = Scene::build(
        object,
        &world_from_object,
        &mut rng,
        &scene_cfg,
        &cfg.lighting,
    );
    let target = world_from_object.transform_point(object.rigid_center);
    // Seen from where the rigid part's features show: a pouch's cap three-quarters from its
    // top end (the body would otherwise fill the view), the others from their long side.
    let azimuth = match object.category {
        objects::Category::PouchDrink => REFERENCE_YAW + std::f32::consts::FRAC_PI_2 - 0.7,
        _ => -1.2,
    };
    let view = ViewSpec {
        im_id: 0,
        world_from_camera: look_at(target, 0.3, 60f32.to_radians(), azimuth, 0.0),
        light: scene.light,
        seed: stream_seed(seed, &[PURPOSE_REFERENCE, obj_id as u64, 1]),
    };
    let ref_cfg = SynthConfig {
        noise: true,
        ..cfg.clone()
    };
    let img = render_view(&ref_cfg, &scene, &view, &SrgbEncoder::new());
    let k = cfg.camera.intrinsics();
    let camera_from_world = view.world_from_camera.inverse();
    let centre = camera_from_world.transform_point(target);
    let mut uv = k.project(centre).unwrap_or(Vec2::new(k.cx, k.cy));
    // The keypoint must lie on the rigid part: move it to the nearest rigid pixel if the
    // centre's projection falls off it (a part seen edge-on).
    let w = img.width as usize;
    let at = |p: Vec2| {
        (p.y.round() as usize).min(img.height as usize - 1) * w + (p.x.round() as usize).min(w - 1)
    };
    if img.mask_rigid[at(uv)] == 0 {
        let mut best = (f32::INFINITY, uv);
        for (i, &m) in img.mask_rigid.iter().enumerate() {
            if m > 0 {
                let p = Vec2::new((i % w) as f32, (i / w) as f32);
                let d = p.distance_squared(uv);
                if d < best.0 {
                    best = (d, p);
                }
            }
        }
        uv = best.1;
    }
    (
        img,
        Keypoint {
            obj_id,
            uv: [uv.x, uv.y],
        },
    )
}
