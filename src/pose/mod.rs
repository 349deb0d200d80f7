//! PartPose's back end (III-D, III-E): ROI parameters, pose hypotheses around the observed ROI
//! position, crop windows, a classical render-and-compare scorer and refiner, and the
//! estimator that chains them.
//!
//! Owns everything between "the ROI is at p in the camera" and `camera_from_object`. Owns no
//! perception (see [`crate::perception`]) and no rendering (see [`crate::render`]); it only
//! asks the renderer for batches of views that share one tile size.

pub mod crop;
pub mod estimator;
pub mod hypotheses;
pub mod refine;
pub mod score;
pub mod track;

pub use crop::{CropConfig, CropWindow, ObservedCrop};
pub use estimator::{
    anchor_from_mask, anchor_whole_object, estimate, estimate_with, fine_crop, score_poses, Anchor,
    EstimatorConfig, ObjectModel, PoseEstimate, PoseTimes,
};
pub use hypotheses::{hypotheses, viewpoint_rotations, IN_PLANE_ROTATIONS, VIEWPOINTS};
pub use refine::RefineConfig;
pub use score::{ScoreBreakdown, ScoreWeights, OMITTED_WHEN_ZERO};
pub use track::{predict_camera_motion, quality, track_score, track_step, TrackConfig, TrackStep};

use crate::mesh::Bounds;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    #[error("ROI parameter `{field}` = {value} is outside [0, 1]: {}", path.display())]
    RoiOutOfRange {
        field: &'static str,
        value: f32,
        path: PathBuf,
    },
    #[error("cannot read ROI parameters: {reason}: {}", path.display())]
    RoiFile { reason: String, path: PathBuf },
    #[error("ROI parameters {text:?}: {reason}")]
    RoiText { text: String, reason: String },
    #[error("the ROI position {p_mm:?} mm is behind or on the camera")]
    BehindCamera { p_mm: [f32; 3] },
    #[error("the crop window has no valid depth ({pixels} px)")]
    NoObservedDepth { pixels: usize },
    #[error("the whole-object mask is empty or has no depth")]
    EmptyObjectMask,
    #[error("observation is {got_w}×{got_h} but the camera says {want_w}×{want_h}")]
    SizeMismatch {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("the object model's meshes were cropped to ROI {model:?} but the estimate asks for ROI {asked:?}")]
    ModelRoiMismatch { model: RoiParams, asked: RoiParams },
    #[error("no hypothesis survived scoring")]
    NoHypothesis,
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
}

/// The ROI parameters m = (mx, my, mz, md) ∈ [0, 1]⁴, normalised to the mesh's bounding box
/// (PartPose III-D): ROI centre `o = bbox_min + (mx, my, mz) ⊙ bbox_size` (model frame) and
/// ROI diameter `d = md · bbox_diagonal`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoiParams {
    pub mx: f32,
    pub my: f32,
    pub mz: f32,
    pub md: f32,
}

impl Default for RoiParams {
    /// Training-free: the whole box.
    fn default() -> Self {
        Self::WHOLE_BOX
    }
}

impl RoiParams {
    pub const WHOLE_BOX: RoiParams = RoiParams {
        mx: 0.5,
        my: 0.5,
        mz: 0.5,
        md: 1.0,
    };

    /// The first parameter outside [0, 1] (or not finite), by name.
    pub fn out_of_range(&self) -> Option<(&'static str, f32)> {
        [
            ("mx", self.mx),
            ("my", self.my),
            ("mz", self.mz),
            ("md", self.md),
        ]
        .into_iter()
        .find(|(_, v)| !(0.0..=1.0).contains(v))
    }

    /// ROI centre in the model frame (metres).
    pub fn centre(&self, bounds: &Bounds) -> Vec3 {
        bounds.min + Vec3::new(self.mx, self.my, self.mz) * bounds.size
    }

    /// ROI diameter (metres).
    pub fn diameter(&self, bounds: &Bounds) -> f32 {
        self.md * bounds.diagonal()
    }

    /// The parameters of the ROI with this centre and diameter (model frame, metres), clamped
    /// into [0, 1]; a flat box axis maps to 0.5.
    pub fn from_centre_diameter(bounds: &Bounds, centre: Vec3, diameter: f32) -> RoiParams {
        let rel = |c: f32, min: f32, size: f32| {
            if size > 0.0 {
                ((c - min) / size).clamp(0.0, 1.0)
            } else {
                0.5
            }
        };
        let diag = bounds.diagonal();
        RoiParams {
            mx: rel(centre.x, bounds.min.x, bounds.size.x),
            my: rel(centre.y, bounds.min.y, bounds.size.y),
            mz: rel(centre.z, bounds.min.z, bounds.size.z),
            md: if diag > 0.0 {
                (diameter / diag).clamp(0.0, 1.0)
            } else {
                1.0
            },
        }
    }

    /// `mx,my,mz,md` as typed on the command line.
    pub fn parse(text: &str) -> Result<RoiParams, PoseError> {
        let bad = |reason: String| PoseError::RoiText {
            text: text.to_string(),
            reason,
        };
        let values: Vec<f32> = text
            .split(',')
            .map(|s| s.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(format!("not a number: {e}")))?;
        let [mx, my, mz, md] = values[..] else {
            return Err(bad(format!(
                "expected 4 comma-separated numbers mx,my,mz,md, got {}",
                values.len()
            )));
        };
        let m = RoiParams { mx, my, mz, md };
        if let Some((field, value)) = m.out_of_range() {
            return Err(bad(format!("`{field}` = {value} is outside [0, 1]")));
        }
        Ok(m)
    }
}

/// PartPose-Train-Mask's learned mask weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MaskWeights {
    pub w1: f32,
    pub w2: f32,
}

/// `trials/obj_XXXXXX/roi.json`: the learned parameters of one object. Fields added later
/// (objective, trials) are kept when read and written back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoiFile {
    pub obj_id: u32,
    pub roi: RoiParams,
    #[serde(default)]
    pub mask_weights: Option<MaskWeights>,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl RoiFile {
    /// `root/trials/obj_XXXXXX/roi.json`.
    pub fn path_for(trials_dir: &Path, obj_id: u32) -> PathBuf {
        trials_dir.join(format!("obj_{obj_id:06}")).join("roi.json")
    }

    /// Reads and checks a roi.json: every ROI parameter and mask weight in [0, 1].
    pub fn read(path: &Path) -> Result<RoiFile, PoseError> {
        let text = std::fs::read_to_string(path).map_err(|e| PoseError::RoiFile {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })?;
        let file: RoiFile = serde_json::from_str(&text).map_err(|e| PoseError::RoiFile {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })?;
        if let Some((field, value)) = file.roi.out_of_range() {
            return Err(PoseError::RoiOutOfRange {
                field,
                value,
                path: path.to_path_buf(),
            });
        }
        if let Some(w) = file.mask_weights {
            for (field, value) in [("w1", w.w1), ("w2", w.w2)] {
                if !(0.0..=1.0).contains(&value) {
                    return Err(PoseError::RoiOutOfRange {
                        field,
                        value,
                        path: path.to_path_buf(),
                    });
                }
            }
        }
        Ok(file)
    }

    pub fn write(&self, path: &Path) -> Result<(), PoseError> {
        let err = |reason: String| PoseError::RoiFile {
            reason,
            path: path.to_path_buf(),
        };
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| err(e.to_string()))?;
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        std::fs::write(path, text + "\n").map_err(|e| err(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> Bounds {
        Bounds {
            min: Vec3::new(-0.04, -0.15, -0.01),
            size: Vec3::new(0.08, 0.2, 0.02),
        }
    }

    #[test]
    fn roi_centre_and_diameter_follow_the_box() {
        let b = bounds();
        let m = RoiParams {
            mx: 0.5,
            my: 0.75,
            mz: 0.0,
            md: 0.5,
        };
        let o = m.centre(&b);
        assert!((o - Vec3::new(0.0, 0.0, -0.01)).length() < 1e-6);
        let diag = (0.08f32 * 0.08 + 0.2 * 0.2 + 0.02 * 0.02).sqrt();
        assert!((m.diameter(&b) - 0.5 * diag).abs() < 1e-6);
        let back = RoiParams::from_centre_diameter(&b, o, 0.5 * diag);
        assert!((back.my - 0.75).abs() < 1e-6 && (back.md - 0.5).abs() < 1e-6);
        assert_eq!(RoiParams::default(), RoiParams::WHOLE_BOX);
    }

    #[test]
    fn parse_accepts_four_numbers_and_names_a_bad_field() {
        let m = RoiParams::parse("0.5, 0.9,0.5,0.2").unwrap();
        assert_eq!((m.my, m.md), (0.9, 0.2));
        let e = RoiParams::parse("0.5,1.5,0.5,0.2").unwrap_err().to_string();
        assert!(e.contains("`my` = 1.5 is outside [0, 1]"), "{e}");
        assert!(RoiParams::parse("0.5,0.5,0.5").is_err());
    }

    #[test]
    fn roi_file_round_trips_and_refuses_out_of_range() {
        let dir = tempfile::tempdir().unwrap();
        let path = RoiFile::path_for(dir.path(), 3);
        assert!(path.ends_with("obj_000003/roi.json"));
        let f = RoiFile {
            obj_id: 3,
            roi: RoiParams {
                mx: 0.1,
                my: 0.2,
                mz: 0.3,
                md: 0.4,
            },
            mask_weights: Some(MaskWeights { w1: 0.2, w2: 0.1 }),
            extra: Default::default(),
        };
        f.write(&path).unwrap();
        assert_eq!(RoiFile::read(&path).unwrap(), f);
        std::fs::write(
            &path,
            r#"{"obj_id":3,"roi":{"mx":0.5,"my":0.5,"mz":0.5,"md":1.2},"mask_weights":null,"objective":0.1}"#,
        )
        .unwrap();
        let e = RoiFile::read(&path).unwrap_err().to_string();
        assert!(e.contains("`md` = 1.2") && e.contains("roi.json"), "{e}");
    }
}
