//! The region of interest (ROI), and everything about it that travels between commands.
//!
//! Owns:
//! - the parameters m = (mx, my, mz, md) ∈ [0, 1]⁴ ([`RoiParams`]), the learned mask blend
//!   ([`MaskWeights`]), their names and their one range check ([`unit_value`]);
//! - `roi.json` ([`RoiFile`]): its path in a study folder, its typed provenance (study,
//!   trials, objective, the mesh's content hash) and its crash-safe write;
//! - the one `--roi` grammar every command takes ([`RoiSpec`]) and its resolution into the
//!   ROI an object is estimated with ([`RoiChoice`]), which refuses a roi.json learned for
//!   another object or on another mesh unless `--force-roi`;
//! - the ROI's 3D position observed in an image ([`position`], PartPose III-C).
//!
//! Owns no segmentation, no pose search and no training.

mod file;
mod position;
mod spec;

pub use file::{mesh_hash, study_dir, study_name, Provenance, RoiFile, ROI_FILE};
pub use position::{largest_component, position, within_reach, PositionConfig, RoiPosition};
pub use spec::{PartBox, RoiChoice, RoiSpec, DEFAULT_TRIALS_DIR};

use crate::mesh::Bounds;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Names of the ROI parameters, in the sampler's dimension order.
pub const ROI_PARAMS: [&str; 4] = ["mx", "my", "mz", "md"];
/// Names of the mask-blend weights (PartPose-Train-Mask).
pub const MASK_PARAMS: [&str; 2] = ["w1", "w2"];

#[derive(Debug, thiserror::Error)]
pub enum RoiError {
    #[error("the mask is empty")]
    EmptyMask,
    #[error("mask has {mask_pixels} pixels but the depth image is {width}×{height}")]
    SizeMismatch {
        mask_pixels: usize,
        width: u32,
        height: u32,
    },
    #[error("no valid depth inside the mask's largest region ({pixels} px)")]
    NoDepth { pixels: usize },
    #[error("ROI parameter `{field}` = {} is outside [0, 1]{}", shortest(*.value), in_what(.path))]
    OutOfRange {
        field: &'static str,
        value: f64,
        path: Option<PathBuf>,
    },
    #[error("ROI parameter `{field}` is missing")]
    Missing { field: &'static str },
    #[error("cannot read ROI parameters: {reason}: {}", path.display())]
    File { reason: String, path: PathBuf },
    #[error("cannot write {}: {reason}", path.display())]
    Write { reason: String, path: PathBuf },
    #[error("--roi {text:?}: {reason}")]
    Text { text: String, reason: String },
    #[error("{} was learned for object {learned_for}, not object {obj_id}; pass --force-roi to use it anyway", path.display())]
    OtherObject {
        path: PathBuf,
        learned_for: u32,
        obj_id: u32,
    },
    #[error("{} was learned on another mesh than object {obj_id}'s {} (the mesh_sha256 it records differs); pass --force-roi to use it anyway", path.display(), mesh.display())]
    OtherMesh {
        path: PathBuf,
        obj_id: u32,
        mesh: PathBuf,
    },
    #[error("--roi rigid-box: {reason}")]
    NoRigidBox { reason: String },
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
}

/// A value as typed: an f64 that holds an f32 exactly prints as that f32 (`1.3`, not
/// `1.2999999523162842`).
fn shortest(value: f64) -> String {
    if (value as f32) as f64 == value {
        (value as f32).to_string()
    } else {
        value.to_string()
    }
}

fn in_what(path: &Option<PathBuf>) -> String {
    path.as_ref()
        .map(|p| format!(": {}", p.display()))
        .unwrap_or_default()
}

/// The one range check of every ROI parameter and mask weight, wherever it comes from (a
/// sampler, a roi.json, the command line): finite and within [0, 1].
pub fn unit_value(field: &'static str, value: f64) -> Result<f32, RoiError> {
    if (0.0..=1.0).contains(&value) {
        Ok(value as f32)
    } else {
        Err(RoiError::OutOfRange {
            field,
            value,
            path: None,
        })
    }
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
    /// The four values' bits: a map key for "the same ROI" (meshes cropped to it, its grasp).
    pub fn key(&self) -> [u32; 4] {
        [self.mx, self.my, self.mz, self.md].map(f32::to_bits)
    }

    pub const WHOLE_BOX: RoiParams = RoiParams {
        mx: 0.5,
        my: 0.5,
        mz: 0.5,
        md: 1.0,
    };

    /// By name ([`ROI_PARAMS`]), each checked by [`unit_value`].
    pub fn from_named(get: impl Fn(&'static str) -> Option<f64>) -> Result<RoiParams, RoiError> {
        let value = |field| unit_value(field, get(field).ok_or(RoiError::Missing { field })?);
        Ok(RoiParams {
            mx: value("mx")?,
            my: value("my")?,
            mz: value("mz")?,
            md: value("md")?,
        })
    }

    /// `(name, value)` in [`ROI_PARAMS`] order.
    pub fn named(&self) -> [(&'static str, f32); 4] {
        [
            ("mx", self.mx),
            ("my", self.my),
            ("mz", self.mz),
            ("md", self.md),
        ]
    }

    /// Every parameter through [`unit_value`].
    pub fn check(&self) -> Result<(), RoiError> {
        self.named()
            .into_iter()
            .try_for_each(|(field, v)| unit_value(field, v as f64).map(|_| ()))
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
    pub fn parse(text: &str) -> Result<RoiParams, RoiError> {
        let bad = |reason: String| RoiError::Text {
            text: text.to_string(),
            reason,
        };
        let values: Vec<f32> = text
            .split(',')
            .map(|s| s.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(format!("not a number: {e}")))?;
        if values.len() != 4 {
            return Err(bad(format!(
                "expected 4 comma-separated numbers mx,my,mz,md, got {}",
                values.len()
            )));
        }
        RoiParams::from_named(|name| {
            ROI_PARAMS
                .iter()
                .position(|n| *n == name)
                .map(|i| values[i] as f64)
        })
        .map_err(|e| bad(e.to_string()))
    }
}

/// PartPose-Train-Mask's learned mask weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MaskWeights {
    pub w1: f32,
    pub w2: f32,
}

impl MaskWeights {
    /// By name ([`MASK_PARAMS`]), each checked by [`unit_value`].
    pub fn from_named(get: impl Fn(&'static str) -> Option<f64>) -> Result<MaskWeights, RoiError> {
        let value = |field| unit_value(field, get(field).ok_or(RoiError::Missing { field })?);
        Ok(MaskWeights {
            w1: value("w1")?,
            w2: value("w2")?,
        })
    }

    pub fn named(&self) -> [(&'static str, f32); 2] {
        [("w1", self.w1), ("w2", self.w2)]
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
        let e = RoiParams::parse("0.5,0.5,0.5").unwrap_err().to_string();
        assert!(e.contains("expected 4"), "{e}");
        let e = RoiParams::parse("0.5,0.5,NaN,0.2").unwrap_err().to_string();
        assert!(e.contains("`mz` = NaN"), "{e}");
    }

    #[test]
    fn named_values_are_checked_once_for_every_source() {
        let e = MaskWeights::from_named(|n| (n == "w1").then_some(0.2))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "ROI parameter `w2` is missing");
        let e = RoiParams::from_named(|_| Some(-0.1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`mx` = -0.1 is outside [0, 1]"), "{e}");
    }
}
