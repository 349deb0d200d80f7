//! The synthetic demo dataset: six procedural multi-part deformable objects
//! ([`objects`]), each captured in five train and five test patterns (a different shape of its
//! flexible part and a different placement on the table per pattern) by a simulated
//! RealSense-like RGB-D camera ([`scene`]), written in the BOP layout of `docs/dataset.md` plus
//! `mask_rigid/`, `models/categories.json` and the resolved `synth_config.json`.
//!
//! Owns the generator and its configuration; the BOP file formats belong to
//! [`crate::dataset::bop`], mesh files to [`crate::mesh`]. Same seed, same bytes: every random
//! choice comes from a ChaCha8 stream derived from (seed, object, split, pattern, view), and
//! nothing depends on thread order or hash-map order.

pub mod builder;
pub mod objects;
pub mod scene;
pub mod variants;

use crate::dataset::bop::{self, MaskKind};
use crate::dataset::{
    DatasetError, DepthImage, GtInstance, Keypoint, ModelInfo, SceneCamera, Split,
};
use crate::geometry::{rotation_looking_along, Intrinsics, Pose};
use crate::mesh::{diameter_of, write_ply, MeshError};
use glam::{Mat3, Vec2, Vec3};
use objects::{PART_FLEX, PART_RIGID};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use scene::{Light, Scene, SrgbEncoder};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("object {obj_id} is not a demo object (ids are 1 to 6)")]
    UnknownObject { obj_id: u32 },
    #[error("synth config field `{field}`: {reason}")]
    Config { field: String, reason: String },
    #[error("cannot {op} {}: {reason}", path.display())]
    Io {
        op: &'static str,
        reason: String,
        path: PathBuf,
    },
    #[error("cannot write image: {reason}: {}", path.display())]
    Image { reason: String, path: PathBuf },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

fn io_err(op: &'static str, e: &std::io::Error, path: &Path) -> SynthError {
    SynthError::Io {
        op,
        reason: e.to_string(),
        path: path.to_path_buf(),
    }
}

/// The simulated camera (a RealSense D435-like colour stream at 640×480).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// BOP `depth_scale`: millimetres per depth PNG unit.
    pub depth_scale: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 640,
            height: 480,
            fx: 612.4,
            fy: 611.9,
            cx: 321.3,
            cy: 238.7,
            depth_scale: 0.1,
        }
    }
}

impl CameraConfig {
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::new(self.fx, self.fy, self.cx, self.cy, self.width, self.height)
    }
}

/// How many patterns and views, and where the cameras are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewConfig {
    pub train_patterns: u32,
    pub train_views: u32,
    pub test_patterns: u32,
    /// Test views: every elevation × `test_azimuths` evenly spaced azimuths (a robot-arm
    /// capture); 3 × 9 = 27 views.
    pub test_elevations_deg: Vec<f32>,
    pub test_azimuths: u32,
    pub test_distance_m: [f32; 2],
    /// Train views: random elevation and distance in these ranges, random azimuth.
    pub train_elevation_deg: [f32; 2],
    pub train_distance_m: [f32; 2],
    /// The camera aims at the rigid part's centre plus a random offset of up to this.
    pub target_jitter_m: f32,
    pub roll_jitter_deg: f32,
}

impl Default for ViewConfig {
    fn default() -> Self {
        ViewConfig {
            train_patterns: 5,
            train_views: 8,
            test_patterns: 5,
            test_elevations_deg: vec![45.0, 57.5, 70.0],
            test_azimuths: 9,
            test_distance_m: [0.27, 0.36],
            train_elevation_deg: [40.0, 75.0],
            train_distance_m: [0.25, 0.40],
            target_jitter_m: 0.012,
            roll_jitter_deg: 4.0,
        }
    }
}

/// Placement of the object and the distractors on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// The rigid part's centre lies within this radius of the world origin.
    pub placement_radius_m: f32,
    /// Inclusive range of the number of distractors.
    pub distractors: [u32; 2],
    pub distractor_size_m: [f32; 2],
    pub distractor_height_m: [f32; 2],
    /// Distractors stand this far from the rigid part's centre.
    pub distractor_ring_m: [f32; 2],
    /// Gap kept between a distractor and the object or another distractor.
    pub clearance_m: f32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            placement_radius_m: 0.05,
            distractors: [2, 4],
            distractor_size_m: [0.04, 0.09],
            distractor_height_m: [0.025, 0.09],
            distractor_ring_m: [0.1, 0.3],
            clearance_m: 0.012,
        }
    }
}

/// Key light (directional, with shadows) and ambient light, per pattern; jittered per view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightingConfig {
    pub key_elevation_deg: [f32; 2],
    pub key_intensity: [f32; 2],
    pub ambient: [f32; 2],
    pub temperature_k: [f32; 2],
    /// Per-view relative change of the key light (auto exposure, flicker).
    pub view_intensity_jitter: f32,
    /// Per-view change of the key light's direction.
    pub view_direction_jitter_deg: f32,
    /// Blinn–Phong specular weight and exponent of the rigid parts (flexible parts and
    /// distractors use fixed fractions of them).
    pub specular: f32,
    pub shininess: f32,
    pub table_specular: f32,
}

impl Default for LightingConfig {
    fn default() -> Self {
        LightingConfig {
            key_elevation_deg: [35.0, 75.0],
            key_intensity: [0.65, 1.0],
            ambient: [0.22, 0.4],
            temperature_k: [3200.0, 6500.0],
            view_intensity_jitter: 0.12,
            view_direction_jitter_deg: 8.0,
            specular: 0.35,
            shininess: 60.0,
            table_specular: 0.05,
        }
    }
}

/// The depth sensor model (active stereo, RealSense D4xx-like). The defaults are calibrated
/// against real frames with `bench noise` (docs/real_data.md): depth noise on the support,
/// holes at depth edges and on dark surfaces, and colour noise as an active-stereo frame
/// (HOPE, D415-class) shows them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthNoiseConfig {
    /// Axial noise σ = `sigma_at_1m_m` · z² (z in m).
    pub sigma_at_1m_m: f32,
    /// Disparity is matched to this fraction of a pixel, so depth comes in steps of
    /// z² · step / (f · baseline): 1/32 px, a D4xx's five subpixel bits. 0 turns it off.
    pub disparity_step_px: f32,
    /// A neighbour further than this fraction of z away marks a depth edge …
    pub edge_jump_rel: f32,
    /// … where a reading is lost with this probability (also at grazing angles).
    pub edge_hole_prob: f32,
    /// Points the second stereo camera cannot see read 0.
    pub stereo_shadow: bool,
    /// Surfaces with linear albedo luminance below this return too little light …
    pub dark_luminance: f32,
    pub dark_hole_prob: f32,
    /// Highlights brighter than this (specular term) saturate the IR image …
    pub specular_threshold: f32,
    pub specular_hole_prob: f32,
    /// |cos| between the normal and the view ray below which the surface is grazing.
    pub grazing_cos: f32,
    /// Random single-pixel dropouts.
    pub dropout_prob: f32,
    pub min_range_m: f32,
    pub max_range_m: f32,
}

impl DepthNoiseConfig {
    /// The model before it was calibrated against real frames, which the variant sets'
    /// RealSense-like sensor keeps so that their documented figures stay reproducible.
    pub fn uncalibrated() -> Self {
        DepthNoiseConfig {
            sigma_at_1m_m: 0.0111,
            disparity_step_px: 0.0,
            edge_hole_prob: 0.7,
            dark_hole_prob: 0.5,
            ..DepthNoiseConfig::default()
        }
    }
}

impl Default for DepthNoiseConfig {
    fn default() -> Self {
        DepthNoiseConfig {
            sigma_at_1m_m: 0.0042,
            disparity_step_px: 1.0 / 32.0,
            edge_jump_rel: 0.02,
            edge_hole_prob: 0.32,
            stereo_shadow: true,
            dark_luminance: 0.012,
            dark_hole_prob: 0.12,
            specular_threshold: 0.25,
            specular_hole_prob: 0.8,
            grazing_cos: 0.15,
            dropout_prob: 0.003,
            min_range_m: 0.11,
            max_range_m: 3.0,
        }
    }
}

/// The colour sensor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RgbNoiseConfig {
    /// Gaussian noise σ in 8-bit units.
    pub sigma_8bit: f32,
    /// Per-view, per-channel white-balance error (relative).
    pub gain_jitter: f32,
    /// Brightness loss at the image corners (relative).
    pub vignetting: f32,
}

impl Default for RgbNoiseConfig {
    fn default() -> Self {
        RgbNoiseConfig {
            sigma_8bit: 1.4,
            gain_jitter: 0.04,
            vignetting: 0.25,
        }
    }
}

/// Every number of the synthesiser. The resolved config is written to `synth_config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    pub seed: u64,
    /// Demo object ids to write (1–6).
    pub objects: Vec<u32>,
    /// Sensor noise, holes and dropouts in depth and RGB; off gives exact depth (quantised to
    /// `depth_scale`) and noise-free colour.
    pub noise: bool,
    pub camera: CameraConfig,
    pub views: ViewConfig,
    pub scene: SceneConfig,
    pub lighting: LightingConfig,
    pub depth_noise: DepthNoiseConfig,
    pub rgb_noise: RgbNoiseConfig,
    /// A variant set (`synth --variants K`) instead of the demo objects.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub variants: Option<variants::VariantConfig>,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 0,
            objects: objects::DEMO_OBJECT_IDS.to_vec(),
            noise: true,
            camera: CameraConfig::default(),
            views: ViewConfig::default(),
            scene: SceneConfig::default(),
            lighting: LightingConfig::default(),
            depth_noise: DepthNoiseConfig::default(),
            rgb_noise: RgbNoiseConfig::default(),
            variants: None,
        }
    }
}

impl SynthConfig {
    fn validate(&self) -> Result<(), SynthError> {
        let bad = |field: &str, reason: &str| {
            Err(SynthError::Config {
                field: field.to_string(),
                reason: reason.to_string(),
            })
        };
        for &id in &self.objects {
            if objects::category(id).is_none() {
                return Err(SynthError::UnknownObject { obj_id: id });
            }
        }
        if self.camera.width == 0 || self.camera.height == 0 {
            return bad("camera.width/height", "must be positive");
        }
        if !self.camera.depth_scale.is_finite() || self.camera.depth_scale <= 0.0 {
            return bad("camera.depth_scale", "must be positive");
        }
        if !(self.camera.fx > 0.0 && self.camera.fy > 0.0) {
            return bad("camera.fx/fy", "must be positive");
        }
        let ranges = [
            ("views.test_distance_m", self.views.test_distance_m),
            ("views.train_distance_m", self.views.train_distance_m),
            ("views.train_elevation_deg", self.views.train_elevation_deg),
            ("scene.distractor_size_m", self.scene.distractor_size_m),
            ("scene.distractor_height_m", self.scene.distractor_height_m),
            ("scene.distractor_ring_m", self.scene.distractor_ring_m),
            (
                "lighting.key_elevation_deg",
                self.lighting.key_elevation_deg,
            ),
            ("lighting.key_intensity", self.lighting.key_intensity),
            ("lighting.ambient", self.lighting.ambient),
            ("lighting.temperature_k", self.lighting.temperature_k),
        ];
        for (field, [lo, hi]) in ranges {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return bad(field, "must be a range [low, high] with low < high");
            }
        }
        if self.scene.distractors[0] > self.scene.distractors[1] {
            return bad("scene.distractors", "low must not exceed high");
        }
        if self.views.test_patterns > 0
            && (self.views.test_elevations_deg.is_empty() || self.views.test_azimuths == 0)
        {
            return bad(
                "views.test_elevations_deg",
                "test views need elevations and azimuths",
            );
        }
        Ok(())
    }

    fn views_per_object(&self) -> usize {
        let test = self.views.test_elevations_deg.len() * self.views.test_azimuths as usize;
        (self.views.train_patterns * self.views.train_views) as usize
            + self.views.test_patterns as usize * test
    }
}

/// Scene id of pattern `pattern` (0-based) of object `obj_id`: (obj − 1) · patterns + pattern + 1.
pub fn scene_id(obj_id: u32, patterns: u32, pattern: u32) -> u32 {
    (obj_id - 1) * patterns + pattern + 1
}

/// What a run wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSummary {
    pub objects: usize,
    pub scenes: usize,
    pub images: usize,
}

/// Progress: images done and images in total.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// A stream id mixing the run seed with what a random choice is for (SplitMix64 finaliser).
pub(crate) fn stream_seed(seed: u64, parts: &[u64]) -> u64 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for &p in parts {
        h = h.wrapping_add(p.wrapping_mul(0xbf58_476d_1ce4_e5b9));
        h ^= h >> 30;
        h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 27;
        h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
        h ^= h >> 31;
    }
    h
}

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
struct Pattern {
    world_from_object: Pose,
    scene: Scene,
    views: Vec<ViewSpec>,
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

fn make_pattern(
    cfg: &SynthConfig,
    obj_id: u32,
    split: Split,
    pattern: u32,
) -> Result<Pattern, SynthError> {
    let split_code = match split {
        Split::Train => 0,
        Split::Test => 1,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(
        cfg.seed,
        &[PURPOSE_PATTERN, obj_id as u64, split_code, pattern as u64],
    ));
    let deformation = objects::random_deformation(obj_id, &mut rng)
        .ok_or(SynthError::UnknownObject { obj_id })?;
    let object =
        objects::build(obj_id, &deformation).ok_or(SynthError::UnknownObject { obj_id })?;
    let yaw = rng.random_range(0.0..std::f32::consts::TAU);
    let r = cfg.scene.placement_radius_m * rng.random::<f32>().sqrt();
    let a = rng.random_range(0.0..std::f32::consts::TAU);
    let world_from_object = Pose::new(
        Mat3::from_rotation_z(yaw),
        Vec3::new(r * a.cos(), r * a.sin(), object.rest_height_m),
    );
    let scene = Scene::build(
        &object,
        &world_from_object,
        &mut rng,
        &cfg.scene,
        &cfg.lighting,
    );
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
                    view_cam(&mut rng, im_id, e.to_radians(), az, d);
                    im_id += 1;
                }
            }
        }
        Split::Train => {
            for im_id in 0..v.train_views {
                let e = rng.random_range(v.train_elevation_deg[0]..=v.train_elevation_deg[1]);
                let az = rng.random_range(0.0..std::f32::consts::TAU);
                let d = rng.random_range(v.train_distance_m[0]..=v.train_distance_m[1]);
                view_cam(&mut rng, im_id, e.to_radians(), az, d);
            }
        }
    }
    Ok(Pattern {
        world_from_object,
        scene,
        views,
    })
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

fn render_view(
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

pub(super) fn ensure_dir(dir: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(dir).map_err(|e| io_err("create", &e, dir))
}

/// PNG with fast compression: noisy 8-bit images barely compress, and the default level
/// would cost more time than the rendering.
fn write_png(
    path: &Path,
    bytes: &[u8],
    w: u32,
    h: u32,
    colour: image::ExtendedColorType,
) -> Result<(), SynthError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let file = std::fs::File::create(path).map_err(|e| io_err("create", &e, path))?;
    let writer = std::io::BufWriter::new(file);
    PngEncoder::new_with_quality(writer, CompressionType::Fast, FilterType::Adaptive)
        .write_image(bytes, w, h, colour)
        .map_err(|e| SynthError::Image {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
}

pub(super) fn write_view(
    scene_dir: &Path,
    im_id: u32,
    img: &ViewImages,
    depth_scale: f32,
) -> Result<(), SynthError> {
    let name = format!("{im_id:06}.png");
    write_png(
        &scene_dir.join("rgb").join(&name),
        &img.rgb,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )?;
    bop::write_depth_png(
        &scene_dir.join("depth").join(&name),
        &DepthImage {
            width: img.width,
            height: img.height,
            depth_m: img.depth_m.clone(),
        },
        depth_scale,
    )?;
    for (kind, mask) in [
        (MaskKind::Visib, &img.mask_visib),
        (MaskKind::Rigid, &img.mask_rigid),
    ] {
        write_png(
            &bop::mask_path(scene_dir, kind, im_id, 0),
            mask,
            img.width,
            img.height,
            image::ExtendedColorType::L8,
        )?;
    }
    Ok(())
}

pub(super) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SynthError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| SynthError::Io {
        op: "serialise",
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    std::fs::write(path, text + "\n").map_err(|e| io_err("write", &e, path))
}

/// Writes the demo dataset into `out` (BOP layout), calling `progress(done, total)` as
/// images are finished.
pub fn synthesize(
    out: &Path,
    cfg: &SynthConfig,
    progress: Progress,
) -> Result<SynthSummary, SynthError> {
    cfg.validate()?;
    if let Some(vc) = &cfg.variants {
        return variants::synthesize_variants(out, cfg, vc, progress);
    }
    let mut ids = cfg.objects.clone();
    ids.sort_unstable();
    ids.dedup();
    let models = out.join("models");
    ensure_dir(&models)?;
    write_json(&out.join("synth_config.json"), cfg)?;
    let mut infos = Vec::new();
    let mut categories = BTreeMap::new();
    for &id in &ids {
        let obj = objects::scanned(id).ok_or(SynthError::UnknownObject { obj_id: id })?;
        write_ply(&models.join(format!("obj_{id:06}.ply")), &obj.mesh)?;
        infos.push(ModelInfo {
            obj_id: id,
            diameter_m: diameter_of(&obj.mesh.positions),
            bounds: obj.mesh.bounds(),
        });
        categories.insert(id.to_string(), obj.category.name());
        write_reference(out, cfg, id)?;
    }
    bop::write_models_info(&bop::models_info_path(out), &infos)?;
    write_json(&models.join("categories.json"), &categories)?;

    let total = ids.len() * cfg.views_per_object();
    let done = AtomicUsize::new(0);
    let encoder = SrgbEncoder::new();
    let mut scenes = 0;
    for split in [Split::Train, Split::Test] {
        let patterns = match split {
            Split::Train => cfg.views.train_patterns,
            Split::Test => cfg.views.test_patterns,
        };
        for &id in &ids {
            for pattern in 0..patterns {
                let pat = make_pattern(cfg, id, split, pattern)?;
                let dir = bop::scene_dir(out, split, scene_id(id, patterns, pattern));
                for sub in [
                    "rgb",
                    "depth",
                    MaskKind::Visib.dir_name(),
                    MaskKind::Rigid.dir_name(),
                ] {
                    ensure_dir(&dir.join(sub))?;
                }
                for_each_view(&pat.views, &done, total, progress, |view| {
                    let img = render_view(cfg, &pat.scene, view, &encoder);
                    write_view(&dir, view.im_id, &img, cfg.camera.depth_scale)
                })?;
                write_scene_files(&dir, &pat.views, &cfg.camera, id, &pat.world_from_object)?;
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

/// Runs `job` on every view in parallel and reports progress as each finishes; the first
/// error is returned once all are done.
pub(super) fn for_each_view(
    views: &[ViewSpec],
    done: &AtomicUsize,
    total: usize,
    progress: Progress,
    job: impl Fn(&ViewSpec) -> Result<(), SynthError> + Sync,
) -> Result<(), SynthError> {
    let first_error = Mutex::new(None);
    views.par_iter().for_each(|view| {
        if let Err(e) = job(view) {
            if let Ok(mut slot) = first_error.lock() {
                slot.get_or_insert(e);
            }
        }
        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(n, total);
    });
    match first_error.into_inner().ok().flatten() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// A scene's `scene_camera.json` (every view through `camera`) and `scene_gt.json` (object
/// `obj_id` at `world_from_object`).
pub(super) fn write_scene_files(
    dir: &Path,
    views: &[ViewSpec],
    camera: &CameraConfig,
    obj_id: u32,
    world_from_object: &Pose,
) -> Result<(), SynthError> {
    let mut cams = BTreeMap::new();
    let mut gts = BTreeMap::new();
    for view in views {
        cams.insert(
            view.im_id,
            SceneCamera {
                cam_k: camera.intrinsics().to_cam_k(),
                depth_scale: camera.depth_scale,
                world_from_camera: Some(view.world_from_camera),
            },
        );
        gts.insert(
            view.im_id,
            vec![GtInstance {
                obj_id,
                camera_from_object: view.world_from_camera.inverse().compose(world_from_object),
            }],
        );
    }
    bop::write_scene_camera(&dir.join("scene_camera.json"), &cams)?;
    bop::write_scene_gt(&dir.join("scene_gt.json"), &gts)?;
    Ok(())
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

fn write_reference(out: &Path, cfg: &SynthConfig, obj_id: u32) -> Result<(), SynthError> {
    let dir = bop::reference_dir(out, obj_id);
    ensure_dir(&dir)?;
    if let Some(files) = assets::reference(obj_id) {
        for (name, bytes) in REFERENCE_FILES.iter().zip(files) {
            let path = dir.join(name);
            std::fs::write(&path, bytes).map_err(|e| io_err("write", &e, &path))?;
        }
        return Ok(());
    }
    write_reference_files(&dir, cfg, obj_id)
}

/// The files of a reference folder: the image and keypoint (docs/dataset.md), and partpose's
/// optional depth and camera, which let the built-in descriptor fix the metric scale and
/// leave the table out.
const REFERENCE_FILES: [&str; 4] = ["rgb.png", "keypoint.json", "depth.png", "camera.json"];

/// Depth scale of the reference depth (mm per unit), as in the captures.
const REFERENCE_DEPTH_SCALE: f32 = 0.1;

fn write_reference_files(dir: &Path, cfg: &SynthConfig, obj_id: u32) -> Result<(), SynthError> {
    let (img, kp) = render_reference(cfg, obj_id)?;
    write_reference_images(dir, cfg, &img, &kp)
}

/// The reference folder of a variant instance, rendered with `cfg.camera`.
pub(super) fn write_reference_view(
    out: &Path,
    cfg: &SynthConfig,
    object: &objects::DemoObject,
    seed: u64,
) -> Result<(), SynthError> {
    let dir = bop::reference_dir(out, object.obj_id);
    ensure_dir(&dir)?;
    let (img, kp) = render_reference_of(cfg, object, seed);
    write_reference_images(&dir, cfg, &img, &kp)
}

fn write_reference_images(
    dir: &Path,
    cfg: &SynthConfig,
    img: &ViewImages,
    kp: &Keypoint,
) -> Result<(), SynthError> {
    write_png(
        &dir.join("rgb.png"),
        &img.rgb,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )?;
    bop::write_keypoint(&dir.join("keypoint.json"), kp)?;
    let depth = crate::dataset::DepthImage {
        width: img.width,
        height: img.height,
        depth_m: img.depth_m.clone(),
    };
    bop::write_depth_png(&dir.join("depth.png"), &depth, REFERENCE_DEPTH_SCALE)?;
    let k = cfg.camera.intrinsics().to_cam_k();
    let camera = format!(
        "{{\"cam_K\": [{}], \"depth_scale\": {REFERENCE_DEPTH_SCALE}}}\n",
        k.iter()
            .map(|v| format!("{}", *v as f32))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let path = dir.join("camera.json");
    std::fs::write(&path, camera).map_err(|e| io_err("write", &e, &path))?;
    Ok(())
}

/// Regenerates the committed assets in a repository checkout: `objects/obj_XXXXXX.ply` (the
/// scanned meshes) and `reference_images/obj_XXXXXX/{rgb.png,keypoint.json}`.
pub fn write_assets(repo: &Path) -> Result<(), SynthError> {
    let cfg = SynthConfig::default();
    let objects_dir = repo.join("objects");
    ensure_dir(&objects_dir)?;
    for id in objects::DEMO_OBJECT_IDS {
        let obj = objects::scanned(id).ok_or(SynthError::UnknownObject { obj_id: id })?;
        write_ply(&objects_dir.join(format!("obj_{id:06}.ply")), &obj.mesh)?;
        let dir = repo.join("reference_images").join(format!("obj_{id:06}"));
        ensure_dir(&dir)?;
        write_reference_files(&dir, &cfg, id)?;
    }
    let mut categories = BTreeMap::new();
    for id in objects::DEMO_OBJECT_IDS {
        if let Some(c) = objects::category(id) {
            categories.insert(id.to_string(), c.name());
        }
    }
    write_json(&objects_dir.join("categories.json"), &categories)
}

mod assets {
    macro_rules! reference {
        ($id:literal) => {
            [
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/rgb.png"
                ))
                .as_slice(),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/keypoint.json"
                ))
                .as_slice(),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/depth.png"
                ))
                .as_slice(),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/camera.json"
                ))
                .as_slice(),
            ]
        };
    }

    /// The committed reference files of a demo object (in the order of `REFERENCE_FILES`),
    /// embedded in the binary so `synth` works from any directory.
    pub fn reference(obj_id: u32) -> Option<[&'static [u8]; 4]> {
        Some(match obj_id {
            1 => reference!("1"),
            2 => reference!("2"),
            3 => reference!("3"),
            4 => reference!("4"),
            5 => reference!("5"),
            6 => reference!("6"),
            _ => return None,
        })
    }
}
