//! The one `--roi` grammar every command takes, and its resolution for one object.
//!
//! `--roi` is a roi.json file, a trials folder (`DIR/obj_XXXXXX/roi.json`), `rigid-box` (alias
//! `demo-rigid`: the rigid-part box a dataset records in `models/rigid_parts.json`) or
//! `mx,my,mz,md`. Without `--roi`, `estimate` looks in `trials/`, and takes a study's ROI only
//! when the study recorded the same mesh the dataset has (its content hash): a study of
//! another dataset's object with the same id is not this object's. A roi.json named by
//! `--roi` for another object, or learned on another mesh, is an error unless `--force-roi`.

use super::{mesh_hash, RoiError, RoiFile, RoiParams};
use crate::dataset::Dataset;
use crate::segment::MaskChoice;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Where learned ROIs are looked for when no `--roi` is given.
pub const DEFAULT_TRIALS_DIR: &str = "trials";

/// Where an object's ROI comes from (`--roi`).
#[derive(Debug, Clone, PartialEq)]
pub enum RoiSpec {
    /// One roi.json, for the object it was learned for (for another object, geometric
    /// knowledge transfer, only with `--force-roi`).
    File(PathBuf),
    /// A trials folder: `DIR/obj_XXXXXX/roi.json`.
    Dir(PathBuf),
    /// The rigid-part box the dataset records (`models/rigid_parts.json`).
    RigidBox,
    /// `mx,my,mz,md` for every object.
    Params(RoiParams),
}

impl FromStr for RoiSpec {
    type Err = RoiError;
    fn from_str(text: &str) -> Result<RoiSpec, RoiError> {
        let path = Path::new(text);
        if path.is_dir() {
            Ok(RoiSpec::Dir(path.to_path_buf()))
        } else if path.is_file() {
            Ok(RoiSpec::File(path.to_path_buf()))
        } else if text == "demo-rigid" || text == "rigid-box" {
            Ok(RoiSpec::RigidBox)
        } else if text.ends_with(".json") {
            Err(RoiError::Text {
                text: text.into(),
                reason: "no such file".into(),
            })
        } else {
            RoiParams::parse(text).map(RoiSpec::Params)
        }
    }
}

/// The ROI an object is estimated with: parameters, the mask to position it from, and a line
/// saying where it came from (printed, and written into the results' config).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoiChoice {
    pub roi: RoiParams,
    pub mask: MaskChoice,
    pub source: String,
    /// With the rigid-part box as ROI: the box, which the meshes are cropped to instead of
    /// the ROI's sphere ([`crate::pose::ObjectModel::for_roi`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub part_box: Option<PartBox>,
}

/// An axis-aligned box in the model frame (metres): a rigid part's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PartBox {
    pub centre: glam::Vec3,
    pub half: glam::Vec3,
}

impl RoiChoice {
    /// The whole box, positioned from mask `index` (0: the keypoint's region; 2: the whole
    /// object).
    pub fn whole_box(index: usize, source: String) -> RoiChoice {
        RoiChoice {
            roi: RoiParams::WHOLE_BOX,
            mask: MaskChoice::Index { index },
            source,
            part_box: None,
        }
    }

    fn from_file(file: &RoiFile, source: String) -> RoiChoice {
        RoiChoice {
            roi: file.roi,
            mask: file
                .mask_weights
                .map(|w| MaskChoice::Blend { w1: w.w1, w2: w.w2 })
                .unwrap_or(MaskChoice::Index { index: 0 }),
            source,
            part_box: None,
        }
    }

    fn params(roi: RoiParams, source: String) -> RoiChoice {
        RoiChoice {
            roi,
            ..RoiChoice::whole_box(0, source)
        }
    }

    /// The rigid-part box recorded in the dataset, as ROI parameters.
    pub fn rigid_box(ds: &Dataset, obj_id: u32) -> Result<RoiChoice, RoiError> {
        let (centre, half) = crate::dataset::rigid_box(&ds.root, obj_id)
            .map_err(|reason| RoiError::NoRigidBox { reason })?;
        let bounds = ds.model(obj_id)?.bounds;
        Ok(RoiChoice {
            part_box: Some(PartBox { centre, half }),
            ..RoiChoice::params(
                RoiParams::from_centre_diameter(&bounds, centre, 2.0 * half.length()),
                "the rigid-part box of the generator's record".into(),
            )
        })
    }

    /// Without `--roi`: the study in `trials` when it was learned on this dataset's mesh,
    /// else the whole box, saying why. With `force_roi` a study learned on another mesh, or
    /// one that records no mesh, is used, and its source says so.
    pub fn learned_or_whole_box(
        trials: &Path,
        ds: &Dataset,
        obj_id: u32,
        force_roi: bool,
    ) -> Result<RoiChoice, RoiError> {
        let path = RoiFile::path_for(trials, obj_id);
        if !path.is_file() {
            return Ok(RoiChoice::whole_box(
                0,
                format!("default whole box (no {})", path.display()),
            ));
        }
        let file = RoiFile::read(&path)?;
        let source = path.display().to_string();
        match learned_on_this_mesh(&file, ds, obj_id)? {
            Some(true) => Ok(RoiChoice::from_file(&file, source)),
            Some(false) if force_roi => Ok(RoiChoice::from_file(
                &file,
                source + " (learned on another mesh; --force-roi)",
            )),
            None if force_roi => Ok(RoiChoice::from_file(
                &file,
                source + " (records no mesh hash; --force-roi)",
            )),
            Some(false) => Ok(RoiChoice::whole_box(
                0,
                format!(
                    "default whole box ({} was learned on another mesh than {}; pass --roi {} --force-roi to use it anyway)",
                    path.display(),
                    ds.model_path(obj_id)?.display(),
                    path.display()
                ),
            )),
            None => Ok(RoiChoice::whole_box(
                0,
                format!(
                    "default whole box ({} records no mesh hash; pass --roi {} to use it anyway, or resume its study with `partpose train` to record it)",
                    path.display(),
                    path.display()
                ),
            )),
        }
    }
}

/// Whether a learned ROI records this dataset's mesh for `obj_id`; `None` when it records no
/// mesh.
fn learned_on_this_mesh(
    file: &RoiFile,
    ds: &Dataset,
    obj_id: u32,
) -> Result<Option<bool>, RoiError> {
    let Some(recorded) = file.mesh_sha256() else {
        return Ok(None);
    };
    Ok(Some(recorded == mesh_hash(&ds.model_path(obj_id)?)?))
}

/// A roi.json named by `--roi` (itself or through its trials folder), checked against the
/// object and the mesh it is asked for: learned for another object, or on another mesh, it is
/// an error unless `force_roi`, and then used with a source that says so. A file that records
/// no mesh hash (hand-written, or written before the hash was recorded) cannot be checked
/// against the mesh: it is used, and its source says it was not checked.
fn learned(path: &Path, ds: &Dataset, obj_id: u32, force_roi: bool) -> Result<RoiChoice, RoiError> {
    let file = RoiFile::read(path)?;
    let mut source = path.display().to_string();
    if file.obj_id != obj_id {
        if !force_roi {
            return Err(RoiError::OtherObject {
                path: path.to_path_buf(),
                learned_for: file.obj_id,
                obj_id,
            });
        }
        source += &format!(" (learned for object {}; --force-roi)", file.obj_id);
        return Ok(RoiChoice::from_file(&file, source));
    }
    match learned_on_this_mesh(&file, ds, obj_id)? {
        Some(true) => {}
        Some(false) if force_roi => source += " (learned on another mesh; --force-roi)",
        Some(false) => {
            return Err(RoiError::OtherMesh {
                path: path.to_path_buf(),
                obj_id,
                mesh: ds.model_path(obj_id)?,
            })
        }
        None => source += " (records no mesh hash: not checked against the mesh)",
    }
    Ok(RoiChoice::from_file(&file, source))
}

impl RoiSpec {
    /// The ROI this spec gives `obj_id`; `None` when it has none for it (a trials folder
    /// without the object's study). A roi.json learned for another object or on another mesh
    /// is an error unless `force_roi` (see [`learned`]).
    pub fn resolve(
        &self,
        ds: &Dataset,
        obj_id: u32,
        force_roi: bool,
    ) -> Result<Option<RoiChoice>, RoiError> {
        Ok(Some(match self {
            RoiSpec::File(path) => learned(path, ds, obj_id, force_roi)?,
            RoiSpec::Dir(dir) => {
                let path = RoiFile::path_for(dir, obj_id);
                if !path.is_file() {
                    return Ok(None);
                }
                learned(&path, ds, obj_id, force_roi)?
            }
            RoiSpec::RigidBox => RoiChoice::rigid_box(ds, obj_id)?,
            RoiSpec::Params(m) => RoiChoice::params(*m, "--roi".into()),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grammar_names_what_it_expected() {
        assert_eq!("rigid-box".parse::<RoiSpec>().unwrap(), RoiSpec::RigidBox);
        assert_eq!("demo-rigid".parse::<RoiSpec>().unwrap(), RoiSpec::RigidBox);
        assert!(matches!(
            "0.5,0.5,0.5,0.3".parse::<RoiSpec>().unwrap(),
            RoiSpec::Params(_)
        ));
        let e = "nope/roi.json".parse::<RoiSpec>().unwrap_err().to_string();
        assert_eq!(e, "--roi \"nope/roi.json\": no such file");
        let e = "0.5,0.5,0.5,1.3"
            .parse::<RoiSpec>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("`md` = 1.3 is outside [0, 1]"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let spec: RoiSpec = dir.path().to_str().unwrap().parse().unwrap();
        assert_eq!(spec, RoiSpec::Dir(dir.path().to_path_buf()));
    }
}
