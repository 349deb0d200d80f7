//! The variant sets' three sensor models: a RealSense-like active stereo camera (the model
//! before its calibration against real frames), a 720p stereo camera and a wide-angle
//! time-of-flight camera, each a camera with its depth and colour noise.

use super::super::config::{CameraConfig, DepthNoiseConfig, RgbNoiseConfig};
use serde::{Deserialize, Serialize};

/// A camera and its sensor noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorModel {
    pub name: String,
    pub camera: CameraConfig,
    pub depth_noise: DepthNoiseConfig,
    pub rgb_noise: RgbNoiseConfig,
}

pub(super) fn realsense() -> SensorModel {
    SensorModel {
        name: "realsense_640x480".into(),
        camera: CameraConfig {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 320.5,
            cy: 240.2,
            depth_scale: 0.1,
        },
        // The sensor models of the variant sets predate the demo model's calibration against
        // real frames and keep their own numbers, so that the suite's documented figures
        // stay reproducible.
        depth_noise: DepthNoiseConfig::uncalibrated(),
        rgb_noise: RgbNoiseConfig {
            sigma_8bit: 2.0,
            ..RgbNoiseConfig::default()
        },
    }
}

pub(super) fn hd720() -> SensorModel {
    SensorModel {
        name: "stereo_1280x720".into(),
        camera: CameraConfig {
            width: 1280,
            height: 720,
            fx: 900.0,
            fy: 900.0,
            cx: 639.5,
            cy: 359.5,
            depth_scale: 0.1,
        },
        // A wider-baseline stereo head: less axial noise, same hole mechanisms.
        depth_noise: DepthNoiseConfig {
            sigma_at_1m_m: 0.008,
            ..DepthNoiseConfig::uncalibrated()
        },
        rgb_noise: RgbNoiseConfig {
            sigma_8bit: 3.0,
            gain_jitter: 0.06,
            vignetting: 0.3,
        },
    }
}

/// Time-of-flight, wide field of view (Kinect v2 / Azure Kinect WFOV-like): lower axial noise
/// (the model keeps its σ ∝ z² form, with a third of the stereo coefficient), no stereo shadow,
/// flying pixels removed at edges, weak return on dark surfaces, 0.25 m minimum range.
pub(super) fn kinect_wide() -> SensorModel {
    SensorModel {
        name: "tof_wide_512x424".into(),
        camera: CameraConfig {
            width: 512,
            height: 424,
            fx: 365.5,
            fy: 365.5,
            cx: 257.3,
            cy: 205.1,
            depth_scale: 0.1,
        },
        depth_noise: DepthNoiseConfig {
            sigma_at_1m_m: 0.0035,
            disparity_step_px: 0.0,
            edge_jump_rel: 0.015,
            edge_hole_prob: 0.9,
            stereo_shadow: false,
            dark_luminance: 0.03,
            dark_hole_prob: 0.7,
            specular_threshold: 0.4,
            specular_hole_prob: 0.5,
            grazing_cos: 0.2,
            dropout_prob: 0.006,
            min_range_m: 0.25,
            max_range_m: 4.5,
        },
        rgb_noise: RgbNoiseConfig {
            sigma_8bit: 2.5,
            gain_jitter: 0.08,
            vignetting: 0.35,
        },
    }
}
