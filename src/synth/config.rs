//! Every number of the synthesiser ([`SynthConfig`]): camera, views, scene, lighting and the
//! depth and colour sensor models, with their defaults and validation. The resolved config is
//! what a run writes to `synth_config.json`.

use super::objects;
use super::variants;
use super::SynthError;
use crate::geometry::Intrinsics;
use serde::{Deserialize, Serialize};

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
    /// The articulated objects (`synth --articulated`, ids 7 to 9) instead of the demo objects.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub articulated: bool,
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
            articulated: false,
        }
    }
}

impl SynthConfig {
    pub(super) fn validate(&self) -> Result<(), SynthError> {
        let bad = |field: &str, reason: &str| {
            Err(SynthError::Config {
                field: field.to_string(),
                reason: reason.to_string(),
            })
        };
        for &id in &self.objects {
            let known = if self.articulated {
                super::articulated::ARTICULATED_OBJECT_IDS.contains(&id)
            } else {
                objects::category(id).is_some()
            };
            if !known {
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

    pub(super) fn views_per_object(&self) -> usize {
        let test = self.views.test_elevations_deg.len() * self.views.test_azimuths as usize;
        (self.views.train_patterns * self.views.train_views) as usize
            + self.views.test_patterns as usize * test
    }
}
