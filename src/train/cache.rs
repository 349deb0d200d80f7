//! The perception cache of a study: what the front end found on each train view, computed
//! once and kept beside the journal so trials and resumed runs skip it.

use super::{choose_mask, TrainConfig, TrainError, ViewPerception, CACHE_VERSION};
use crate::dataset::{Dataset, ImageId};
use crate::features::FeatureExtractor;
use crate::perception::{self, Observation, PerceptionConfig, Reference};
use crate::segment::{MaskChoice, Masks, Segmenter};
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// 64-bit FNV-1a: a stable hash (std's `DefaultHasher` may change between Rust releases,
/// which would silently invalidate every cache).
#[derive(Debug, Clone, Copy)]
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, data: &[u8]) -> &mut Self {
        for b in data {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
        // A separator, so ("ab", "c") and ("a", "bc") differ.
        self.0 ^= 0xff;
        self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        self
    }
    /// A file's identity: its path, length and modification time (a missing file hashes as
    /// such, so creating it later changes the key).
    fn file(&mut self, path: &Path) -> &mut Self {
        self.bytes(path.to_string_lossy().as_bytes());
        match std::fs::metadata(path) {
            Ok(meta) => {
                let mtime = meta
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map(|d| d.as_nanos())
                    .unwrap_or(0);
                self.bytes(&meta.len().to_le_bytes())
                    .bytes(&mtime.to_le_bytes())
            }
            Err(_) => self.bytes(b"missing"),
        }
    }
}

/// What the cache stores for one image (the JSON half; the masks are a PNG beside it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct CacheEntry {
    pub(super) version: u32,
    pub(super) key: String,
    pub(super) image: ImageId,
    pub(super) outcome: CachedOutcome,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub(super) enum CachedOutcome {
    /// The front end found the ROI: keypoint, mask scores (masks in the PNG) and p from the
    /// configured mask choice.
    Found {
        keypoint_uv: [f32; 2],
        similarity: f32,
        mask_scores: [f32; 3],
        p_camera_m: Option<[f32; 3]>,
        p_failure: Option<String>,
    },
    /// The front end failed; the view has no estimate in any trial.
    Failed { reason: String },
}

/// What happened to one image's cache entry, for the caller to show.
#[derive(Debug, Clone, PartialEq)]
pub enum CacheEvent {
    Hit {
        image: ImageId,
    },
    Computed {
        image: ImageId,
        ms: f64,
    },
    /// The view's images or camera entry could not be read: no entry was looked up, and the
    /// view is kept as one without an estimate.
    Skipped {
        image: ImageId,
        reason: String,
    },
    /// The entry was unreadable and has been recomputed.
    Recomputed {
        image: ImageId,
        reason: String,
        path: PathBuf,
    },
}

/// The perception cache of one study: `DIR/SSSSSS_IIIIII_<key>.json` and `.masks.png` per
/// image, the key hashing the cache version, the front end's names and settings, the
/// object's reference files and the image's own files (path, size, mtime). Changing any of
/// them makes new entries; old ones are left alone (delete the folder to reclaim them).
pub struct PerceptionCache {
    pub dir: PathBuf,
    settings_hash: Fnv,
}

impl PerceptionCache {
    pub fn new(
        dir: &Path,
        ds: &Dataset,
        obj_id: u32,
        features: &dyn FeatureExtractor,
        segmenter: &dyn Segmenter,
        cfg: &PerceptionConfig,
    ) -> PerceptionCache {
        let mut h = Fnv::new();
        h.bytes(&CACHE_VERSION.to_le_bytes())
            .bytes(&obj_id.to_le_bytes())
            .bytes(features.name().as_bytes())
            .bytes(segmenter.name().as_bytes())
            .bytes(serde_json::to_string(cfg).unwrap_or_default().as_bytes());
        // The object's size (models_info.json) bounds the masks.
        h.file(&crate::dataset::models_info_path(&ds.root));
        let reference = crate::dataset::reference_dir(&ds.root, obj_id);
        for name in ["rgb.png", "keypoint.json", "camera.json", "depth.png"] {
            h.file(&reference.join(name));
        }
        PerceptionCache {
            dir: dir.to_path_buf(),
            settings_hash: h,
        }
    }

    pub(super) fn key(&self, ds: &Dataset, id: ImageId) -> String {
        let mut h = self.settings_hash;
        h.file(&ds.rgb_path(id))
            .file(&ds.depth_path(id))
            .file(
                &ds.scene_dir(id.split, id.scene_id)
                    .join("scene_camera.json"),
            )
            .bytes(&id.scene_id.to_le_bytes())
            .bytes(&id.im_id.to_le_bytes());
        format!("{:016x}", h.0)
    }

    pub(super) fn paths(&self, id: ImageId, key: &str) -> (PathBuf, PathBuf) {
        let stem = format!("{:06}_{:06}_{key}", id.scene_id, id.im_id);
        (
            self.dir.join(format!("{stem}.json")),
            self.dir.join(format!("{stem}.masks.png")),
        )
    }

    /// The cached entry, `Ok(None)` when there is none, `Err(reason)` when it is unreadable.
    pub(super) fn read(
        &self,
        id: ImageId,
        key: &str,
        size: (u32, u32),
    ) -> Result<Option<(CacheEntry, Option<image::RgbImage>)>, String> {
        let (json, png) = self.paths(id, key);
        let text = match std::fs::read_to_string(&json) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e.to_string()),
        };
        let entry: CacheEntry = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        if entry.version != CACHE_VERSION || entry.key != key || entry.image != id {
            return Err("entry names another version, key or image".into());
        }
        let masks = match entry.outcome {
            CachedOutcome::Found { .. } => {
                let img = image::open(&png)
                    .map_err(|e| format!("{}: {e}", png.display()))?
                    .to_rgb8();
                if img.dimensions() != size {
                    return Err(format!(
                        "masks are {}×{}, the image {}×{}",
                        img.width(),
                        img.height(),
                        size.0,
                        size.1
                    ));
                }
                Some(img)
            }
            CachedOutcome::Failed { .. } => None,
        };
        Ok(Some((entry, masks)))
    }

    /// Writes the masks, then the JSON (each crash-safely, [`crate::files::write_atomic`]): a run
    /// killed in between leaves no JSON, so the entry is simply computed again.
    pub(super) fn write(
        &self,
        entry: &CacheEntry,
        masks: Option<&image::RgbImage>,
    ) -> Result<(), TrainError> {
        let (json, png) = self.paths(entry.image, &entry.key);
        let err = |action: &'static str, reason: String, path: &Path| TrainError::Cache {
            action,
            reason,
            path: path.to_path_buf(),
        };
        std::fs::create_dir_all(&self.dir).map_err(|e| err("create", e.to_string(), &self.dir))?;
        if let Some(m) = masks {
            let mut bytes = std::io::Cursor::new(Vec::new());
            m.write_to(&mut bytes, image::ImageFormat::Png)
                .map_err(|e| err("write", e.to_string(), &png))?;
            crate::files::write_atomic(&png, bytes.get_ref())
                .map_err(|e| err("write", e.to_string(), &png))?;
        }
        let text = serde_json::to_string(entry).map_err(|e| err("write", e.to_string(), &json))?;
        crate::files::write_atomic(&json, text.as_bytes())
            .map_err(|e| err("write", e.to_string(), &json))
    }
}

fn quantise(masks: &Masks) -> image::RgbImage {
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    let mut img = image::RgbImage::new(masks.width, masks.height);
    for (i, px) in img.pixels_mut().enumerate() {
        px.0 = [
            q(masks.masks[0][i]),
            q(masks.masks[1][i]),
            q(masks.masks[2][i]),
        ];
    }
    img
}

/// Runs the front end on one view. The chosen mask and p are computed from the 8-bit masks
/// that the cache stores, so a first run and a cached run see exactly the same anchor.
#[allow(clippy::too_many_arguments)]
pub(super) fn compute_entry(
    features: &mut dyn FeatureExtractor,
    segmenter: &mut dyn Segmenter,
    reference: &Reference,
    obs: Observation<'_>,
    cfg: &TrainConfig,
    id: ImageId,
    key: &str,
    object: Option<perception::ObjectSize>,
) -> (CacheEntry, Option<image::RgbImage>) {
    let (outcome, masks) =
        match perception::perceive(features, segmenter, reference, obs, &cfg.perception, object) {
            Err(e) => (
                CachedOutcome::Failed {
                    reason: error_chain(&e),
                },
                None,
            ),
            Ok(per) => {
                let img = quantise(&per.masks);
                let masks_u8: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
                let chosen = choose_mask(&masks_u8, &cfg.perception.mask_choice);
                let p = crate::roi::position(
                    &chosen,
                    obs.depth,
                    obs.intrinsics,
                    &cfg.perception.position,
                );
                (
                    CachedOutcome::Found {
                        keypoint_uv: per.keypoint_uv.to_array(),
                        similarity: per.similarity,
                        mask_scores: per.masks.scores,
                        p_camera_m: p.as_ref().ok().map(|p| p.p_camera.to_array()),
                        p_failure: p.err().map(|e| error_chain(&e)),
                    },
                    Some(img),
                )
            }
        };
    (
        CacheEntry {
            version: CACHE_VERSION,
            key: key.to_string(),
            image: id,
            outcome,
        },
        masks,
    )
}

pub(super) fn view_perception(
    outcome: &CachedOutcome,
    masks_img: Option<image::RgbImage>,
    train_mask: bool,
    choice: &MaskChoice,
) -> Result<ViewPerception, String> {
    match outcome {
        CachedOutcome::Failed { reason } => Err(reason.clone()),
        CachedOutcome::Found {
            keypoint_uv,
            similarity,
            p_camera_m,
            p_failure,
            ..
        } => {
            let masks_u8: Vec<[u8; 3]> = masks_img
                .map(|img| img.pixels().map(|p| p.0).collect())
                .unwrap_or_default();
            let chosen = choose_mask(&masks_u8, choice);
            Ok(ViewPerception {
                keypoint_uv: Vec2::from_array(*keypoint_uv),
                similarity: *similarity,
                masks_u8: train_mask.then_some(masks_u8),
                chosen,
                p_camera: match (p_camera_m, p_failure) {
                    (Some(p), _) => Ok(Vec3::from_array(*p)),
                    (None, reason) => {
                        Err(reason.clone().unwrap_or_else(|| "no ROI position".into()))
                    }
                },
            })
        }
    }
}

pub(super) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
