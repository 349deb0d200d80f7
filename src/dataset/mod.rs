//! The BOP-compatible dataset layout (`docs/dataset.md`): reading, validating and writing
//! models, scene cameras, ground truth, RGB-D images, reference keypoints and results CSV. The
//! synthetic data generator that writes this layout is [`crate::synth`].

pub mod bop;
pub mod reader;
pub mod results;

pub use bop::{
    image_size, mask_path, models_info_path, read_depth_png, read_keypoint, read_mask,
    read_models_info, read_rgb, read_scene_camera, read_scene_camera_entries, read_scene_gt,
    read_scene_gt_entries, reference_dir, scene_dir, write_depth_png, write_keypoint,
    write_models_info, write_scene_camera, write_scene_gt, DatasetError, Entries, GtRecord,
    MaskKind, ROTATION_TOLERANCE,
};
pub use reader::{
    CheckDepth, Dataset, DatasetOptions, GtLookup, MeshUnit, Problem, SceneGtEntries,
    BOUNDS_TOLERANCE, MODEL_EXTENSIONS, PLAUSIBLE_EXTENT_M,
};
pub use results::{read_results_csv, results_csv_rows, write_results_csv, RESULTS_HEADER};

use crate::geometry::Pose;
use serde::{Deserialize, Serialize};

/// `train` (pattern subsets for ROI learning) or `test` (evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

impl Split {
    pub fn dir_name(&self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    /// `train` or `test`, as `--split` takes it.
    fn from_str(s: &str) -> Result<Split, String> {
        match s {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            other => Err(format!("unknown split {other:?}: expected train or test")),
        }
    }
}

/// One entry of `models/models_info.json` (stored in mm on disk, metres here).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    pub obj_id: u32,
    pub diameter_m: f32,
    pub bounds: crate::mesh::Bounds,
}

/// The rigid part's box in the mesh frame (`models/rigid_parts.json`, written by `synth`):
/// the generator's record of which part is rigid, for the rigid-box ROI baseline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidBox {
    pub centre_mm: [f32; 3],
    pub half_size_mm: [f32; 3],
}

impl RigidBox {
    /// The record of a box given in metres: `x · 1000` in f32, which [`RigidBox::metres`]
    /// reads back bit for bit for the demo objects (`tests/synth.rs` checks it).
    pub fn from_metres(centre: glam::Vec3, half_size: glam::Vec3) -> Self {
        RigidBox {
            centre_mm: (centre * 1000.0).to_array(),
            half_size_mm: (half_size * 1000.0).to_array(),
        }
    }

    /// Centre and half size in metres (`mm / 1000` in f32).
    pub fn metres(&self) -> (glam::Vec3, glam::Vec3) {
        (
            glam::Vec3::from(self.centre_mm) / 1000.0,
            glam::Vec3::from(self.half_size_mm) / 1000.0,
        )
    }
}

/// `models/rigid_parts.json`: object id → [`RigidBox`].
pub fn rigid_parts_path(root: &std::path::Path) -> std::path::PathBuf {
    root.join("models").join("rigid_parts.json")
}

/// The rigid-part box of `obj_id` in metres (centre, half size), from the dataset's
/// `models/rigid_parts.json`; an error naming the file and the object when it has none.
pub fn rigid_box(root: &std::path::Path, obj_id: u32) -> Result<(glam::Vec3, glam::Vec3), String> {
    let path = rigid_parts_path(root);
    let rerun = "a dataset written by `partpose synth` has one; re-run it to write the file";
    if !path.is_file() {
        return Err(format!(
            "{} does not exist, so object {obj_id} has no rigid-part box ({rerun})",
            path.display()
        ));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let map: std::collections::BTreeMap<String, RigidBox> =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let b = map
        .get(&obj_id.to_string())
        .ok_or_else(|| format!("{}: no entry for object {obj_id} ({rerun})", path.display()))?;
    Ok(b.metres())
}

/// One entry of `scene_camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneCamera {
    /// Row-major 3×3 `cam_K`.
    pub cam_k: [f64; 9],
    /// `depth_mm = png_value · depth_scale`.
    pub depth_scale: f32,
    /// BOP's `cam_R_w2c`/`cam_t_w2c` inverted; `None` when the file gives no camera pose.
    pub world_from_camera: Option<Pose>,
}

/// One instance of `scene_gt.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtInstance {
    pub obj_id: u32,
    pub camera_from_object: Pose,
    /// An articulated object's joint states by joint name (radians or metres), from the
    /// instance's `joint_states` key; empty for a rigid object.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub joint_states: std::collections::BTreeMap<String, f32>,
}

/// One image of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ImageId {
    pub split: Split,
    pub scene_id: u32,
    pub im_id: u32,
}

/// A depth image in metres; 0 means no reading.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    /// The valid readings (metres) within `r` pixels (Chebyshev) of pixel `(x, y)`, sorted.
    pub fn readings_near(&self, (x, y): (i64, i64), r: i64) -> Vec<f32> {
        let (w, h) = (self.width as i64, self.height as i64);
        let mut z: Vec<f32> = ((y - r).max(0)..(y + r + 1).min(h))
            .flat_map(|yy| ((x - r).max(0)..(x + r + 1).min(w)).map(move |xx| (xx, yy)))
            .map(|(xx, yy)| self.depth_m[(yy * w + xx) as usize])
            .filter(|z| *z > 0.0 && z.is_finite())
            .collect();
        z.sort_by(|a, b| a.total_cmp(b));
        z
    }
}

/// The reference image's annotated keypoint (`reference/obj_XXXXXX/keypoint.json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    pub obj_id: u32,
    pub uv: [f32; 2],
}

/// One row of a BOP results CSV (`scene_id,im_id,obj_id,score,R,t,time`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    pub score: f32,
    pub camera_from_object: Pose,
    pub time_s: f32,
}
