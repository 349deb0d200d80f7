//! `roi.json`: one object's learned ROI, where it lives in a study folder, and how it was
//! learned.

use super::{MaskWeights, RoiError, RoiParams};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The learned ROI's file name inside a study folder.
pub const ROI_FILE: &str = "roi.json";

/// A study's name, and its folder's name under a trials folder: `obj_XXXXXX`.
pub fn study_name(obj_id: u32) -> String {
    format!("obj_{obj_id:06}")
}

/// `trials/obj_XXXXXX`.
pub fn study_dir(trials: &Path, obj_id: u32) -> PathBuf {
    trials.join(study_name(obj_id))
}

/// The content hash of a mesh file, `sha256:<hex>`: what ties a learned ROI to the mesh it was
/// learned on (a file at the same path with other bytes is another mesh).
pub fn mesh_hash(path: &Path) -> Result<String, RoiError> {
    let err = |e: std::io::Error| RoiError::File {
        reason: format!("cannot hash the mesh: {e}"),
        path: path.to_path_buf(),
    };
    let mut file = std::fs::File::open(path).map_err(err)?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(err)?;
    let hex: String = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    Ok(format!("sha256:{hex}"))
}

/// How a roi.json was learned: written by `partpose train`, absent from a hand-written file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The study folder, as given to `train`.
    pub study: String,
    /// The best trial's number and value (the two-view consistency objective).
    pub best_trial: usize,
    pub objective: f64,
    /// Completed trials when written, and the best trial's train views whose estimate failed.
    pub trials: usize,
    pub failed_views: Option<u64>,
    /// Of those failed views, the ones whose images or camera entry could not be read (`None`
    /// in files written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unreadable_views: Option<u64>,
    pub sampler: String,
    pub seed: u64,
    pub train_mask: bool,
    /// [`mesh_hash`] of the mesh the study was learned on; `None` in files written before it
    /// was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh_sha256: Option<String>,
    /// The resolved training configuration.
    pub config: serde_json::Value,
}

/// `trials/obj_XXXXXX/roi.json`: the learned parameters of one object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoiFile {
    pub obj_id: u32,
    pub roi: RoiParams,
    #[serde(default)]
    pub mask_weights: Option<MaskWeights>,
    #[serde(flatten)]
    pub provenance: Option<Provenance>,
}

impl RoiFile {
    /// `trials/obj_XXXXXX/roi.json`.
    pub fn path_for(trials: &Path, obj_id: u32) -> PathBuf {
        study_dir(trials, obj_id).join(ROI_FILE)
    }

    /// Reads and checks a roi.json: every ROI parameter and mask weight in [0, 1].
    pub fn read(path: &Path) -> Result<RoiFile, RoiError> {
        let err = |reason: String| RoiError::File {
            reason,
            path: path.to_path_buf(),
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let file: RoiFile = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        let weights = file.mask_weights.map(|w| w.named());
        let named = file
            .roi
            .named()
            .into_iter()
            .chain(weights.into_iter().flatten());
        for (field, value) in named {
            super::unit_value(field, value as f64).map_err(|_| RoiError::OutOfRange {
                field,
                value: value as f64,
                path: Some(path.to_path_buf()),
            })?;
        }
        Ok(file)
    }

    /// Writes the file crash-safely (temporary file, fsync, rename), creating its folder.
    pub fn write(&self, path: &Path) -> Result<(), RoiError> {
        let err = |reason: String| RoiError::Write {
            reason,
            path: path.to_path_buf(),
        };
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| err(e.to_string()))?;
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        crate::files::write_atomic(path, (text + "\n").as_bytes()).map_err(|e| err(e.to_string()))
    }

    /// The recorded mesh hash, if any.
    pub fn mesh_sha256(&self) -> Option<&str> {
        self.provenance.as_ref()?.mesh_sha256.as_deref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            provenance: None,
        };
        f.write(&path).unwrap();
        assert_eq!(RoiFile::read(&path).unwrap(), f);
        std::fs::write(
            &path,
            r#"{"obj_id":3,"roi":{"mx":0.5,"my":0.5,"mz":0.5,"md":1.2},"mask_weights":null}"#,
        )
        .unwrap();
        let e = RoiFile::read(&path).unwrap_err().to_string();
        assert!(e.contains("`md` = 1.2") && e.contains("roi.json"), "{e}");
        std::fs::write(
            &path,
            r#"{"obj_id":3,"roi":{"mx":0.5,"my":0.5,"mz":0.5,"md":0.2},"mask_weights":{"w1":0.1,"w2":2.0}}"#,
        )
        .unwrap();
        let e = RoiFile::read(&path).unwrap_err().to_string();
        assert!(e.contains("`w2` = 2"), "{e}");
    }

    #[test]
    fn a_shipped_roi_file_reads_with_its_provenance() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials/obj_000001/roi.json");
        let f = RoiFile::read(&path).unwrap();
        let p = f.provenance.expect("the shipped study's provenance");
        assert_eq!((f.obj_id, p.trials, p.sampler.as_str()), (1, 200, "tpe"));
        assert!(p.objective > 0.0 && p.config.get("train").is_some());
    }

    #[test]
    fn the_mesh_hash_follows_the_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.ply");
        std::fs::write(&a, b"abc").unwrap();
        assert_eq!(
            mesh_hash(&a).unwrap(),
            "sha256:ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        std::fs::write(&a, b"abd").unwrap();
        assert_ne!(
            mesh_hash(&a).unwrap(),
            "sha256:ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
