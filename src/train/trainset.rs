//! An object's train set: its train views with their cached perception, and the view pairs.

use super::{
    compute_entry, make_pairs, view_perception, CacheEvent, PerceptionCache, TrainConfig,
    TrainError,
};
use crate::dataset::{Dataset, DepthImage, ImageId, Split};
use crate::features::FeatureExtractor;
use crate::geometry::{Intrinsics, Pose};
use crate::perception::{self, Observation, Reference};
use crate::segment::{MaskChoice, Segmenter};
use glam::{Vec2, Vec3};
use std::path::Path;
use std::time::Instant;

/// The front end's result for one view, as the trials use it.
#[derive(Debug, Clone)]
pub struct ViewPerception {
    pub keypoint_uv: Vec2,
    pub similarity: f32,
    /// The three masks quantised to 8 bits, interleaved per pixel (kept only with
    /// `--train-mask`, where the blend and hence the chosen mask and p change per trial).
    pub masks_u8: Option<Vec<[u8; 3]>>,
    /// The mask of the configured choice and its p (`Err`: no p from that mask).
    pub chosen: Vec<bool>,
    pub p_camera: Result<Vec3, String>,
}

/// How the perception of a view that could not be read begins.
const UNREADABLE: &str = "unreadable view: ";

/// One train view, loaded once per process.
pub struct TrainView {
    pub id: ImageId,
    /// Empty (0 × 0) when the view could not be read ([`TrainView::unreadable`]).
    pub rgb: image::RgbImage,
    pub depth: DepthImage,
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    /// `Err`: the front end failed on this view, or the view could not be read (its reason).
    /// Either way the view has no estimate in any trial and costs the objective's
    /// `missing_view_penalty`.
    pub perception: Result<ViewPerception, String>,
    /// Whether the view's images or camera could not be read (see [`TrainView::unreadable`]).
    pub unreadable: bool,
}

impl TrainView {
    /// A view whose rgb, depth or camera entry could not be read: kept in its pair, with no
    /// pixels and a failed perception, so that every trial counts it as a view without an
    /// estimate (the same penalty) instead of the study stopping.
    pub fn unreadable(id: ImageId, reason: String) -> TrainView {
        TrainView {
            id,
            rgb: image::RgbImage::new(0, 0),
            depth: DepthImage {
                width: 0,
                height: 0,
                depth_m: Vec::new(),
            },
            intrinsics: Intrinsics::from_cam_k(&[0.0; 9], 0, 0),
            world_from_camera: Pose::IDENTITY,
            perception: Err(format!("{UNREADABLE}{reason}")),
            unreadable: true,
        }
    }
}

/// An object's training data: views with cached perception, and the pairs.
pub struct TrainSet {
    pub obj_id: u32,
    pub views: Vec<TrainView>,
    pub pairs: Vec<(usize, usize)>,
    /// Whether views keep their three masks (`--train-mask`).
    pub train_mask: bool,
}

impl TrainSet {
    /// The views that could not be read, with their reasons.
    pub fn unreadable(&self) -> impl Iterator<Item = (&ImageId, &str)> {
        self.views.iter().filter(|v| v.unreadable).map(|v| {
            let reason = v.perception.as_ref().err().map_or("", |e| e.as_str());
            (&v.id, reason.strip_prefix(UNREADABLE).unwrap_or(reason))
        })
    }
}

/// A train view's pixels and camera, or why they cannot be read.
fn read_view(
    ds: &Dataset,
    id: ImageId,
) -> Result<(image::RgbImage, DepthImage, Intrinsics, Pose), TrainError> {
    let rgb = ds.load_rgb(id)?;
    let depth = ds.load_depth(id)?;
    let k = ds.intrinsics(id)?;
    if (depth.width, depth.height) != (rgb.width(), rgb.height()) {
        return Err(TrainError::ViewSize {
            scene_id: id.scene_id,
            im_id: id.im_id,
            rgb: (rgb.width(), rgb.height()),
            depth: (depth.width, depth.height),
        });
    }
    let world_from_camera =
        ds.camera(id)?
            .world_from_camera
            .ok_or_else(|| TrainError::NoCameraPose {
                scene_id: id.scene_id,
                im_id: id.im_id,
                path: ds
                    .scene_dir(id.split, id.scene_id)
                    .join("scene_camera.json"),
            })?;
    Ok((rgb, depth, k, world_from_camera))
}

/// The train images of an object: those of train scenes whose scene_gt names it, or every
/// image of a scene without scene_gt (train ground truth is optional).
pub fn train_images(ds: &Dataset, obj_id: u32) -> Result<Vec<ImageId>, TrainError> {
    let mut out = Vec::new();
    for scene_id in ds.scenes(Split::Train) {
        let images = ds.images(Split::Train, Some(scene_id))?;
        match ds.scene_gt(Split::Train, scene_id)? {
            None => out.extend(images),
            Some(gt) => out.extend(images.into_iter().filter(|id| {
                gt.get(&id.im_id)
                    .is_some_and(|l| l.iter().any(|g| g.obj_id == obj_id))
            })),
        }
    }
    if out.is_empty() {
        return Err(TrainError::NoTrainViews {
            obj_id,
            root: ds.root.clone(),
        });
    }
    Ok(out)
}

/// The binary mask of a choice applied to 8-bit masks (as [`MaskChoice::apply`] does on
/// probabilities).
pub fn choose_mask(masks_u8: &[[u8; 3]], choice: &MaskChoice) -> Vec<bool> {
    let w = choice.weights();
    masks_u8
        .iter()
        .map(|m| (0..3).map(|k| w[k] * m[k] as f32 / 255.0).sum::<f32>() > 0.5)
        .collect()
}

impl TrainSet {
    /// Loads an object's train views and their perception, from the cache where it has them
    /// and by running the front end (and filling the cache) where not.
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        ds: &Dataset,
        obj_id: u32,
        cfg: &TrainConfig,
        train_mask: bool,
        features: &mut dyn FeatureExtractor,
        segmenter: &mut dyn Segmenter,
        cache_dir: &Path,
        on_event: &mut dyn FnMut(&CacheEvent, usize, usize),
    ) -> Result<TrainSet, TrainError> {
        let ids = train_images(ds, obj_id)?;
        let pairs = make_pairs(&ids, cfg.objective.pair_seed);
        if pairs.is_empty() {
            return Err(TrainError::NoPairs { obj_id });
        }
        let cache =
            PerceptionCache::new(cache_dir, ds, obj_id, features, segmenter, &cfg.perception);
        let mut reference: Option<Reference> = None;
        let object = perception::object_size(ds, obj_id);
        let mut views = Vec::with_capacity(ids.len());
        for (n, &id) in ids.iter().enumerate() {
            let (rgb, depth, k, world_from_camera) = match read_view(ds, id) {
                Ok(view) => view,
                Err(e) => {
                    let reason = super::error_chain(&e);
                    on_event(
                        &CacheEvent::Skipped {
                            image: id,
                            reason: reason.clone(),
                        },
                        n,
                        ids.len(),
                    );
                    views.push(TrainView::unreadable(id, reason));
                    continue;
                }
            };
            let key = cache.key(ds, id);
            let cached = cache.read(id, &key, (rgb.width(), rgb.height()));
            let (entry, masks_img) = match cached {
                Ok(Some(hit)) => {
                    on_event(&CacheEvent::Hit { image: id }, n, ids.len());
                    hit
                }
                other => {
                    let started = Instant::now();
                    // Loaded on the first miss only: a warm cache needs no features at all.
                    let loaded = match reference.take() {
                        Some(r) => r,
                        None => perception::load_reference(ds, obj_id, features)
                            .map_err(|source| TrainError::Reference { obj_id, source })?,
                    };
                    let obs = Observation {
                        rgb: &rgb,
                        depth: &depth,
                        intrinsics: &k,
                    };
                    let (entry, masks_img) =
                        compute_entry(features, segmenter, &loaded, obs, cfg, id, &key, object);
                    reference = Some(loaded);
                    cache.write(&entry, masks_img.as_ref())?;
                    let event = match other {
                        Err(reason) => CacheEvent::Recomputed {
                            image: id,
                            reason,
                            path: cache.paths(id, &key).0,
                        },
                        _ => CacheEvent::Computed {
                            image: id,
                            ms: started.elapsed().as_secs_f64() * 1000.0,
                        },
                    };
                    on_event(&event, n, ids.len());
                    (entry, masks_img)
                }
            };
            let perception = view_perception(
                &entry.outcome,
                masks_img,
                train_mask,
                &cfg.perception.mask_choice,
            );
            views.push(TrainView {
                id,
                rgb,
                depth,
                intrinsics: k,
                world_from_camera,
                perception,
                unreadable: false,
            });
        }
        if views.iter().all(|v| v.unreadable) {
            let set = TrainSet {
                obj_id,
                views,
                pairs,
                train_mask,
            };
            let first = set.unreadable().next().map(|(_, r)| r.to_string());
            return Err(TrainError::NoReadableViews {
                obj_id,
                views: set.views.len(),
                first: first.unwrap_or_default(),
            });
        }
        Ok(TrainSet {
            obj_id,
            views,
            pairs,
            train_mask,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blended_u8_masks_vote_like_probabilities() {
        let masks = [[255, 255, 255], [0, 255, 255], [0, 0, 255]];
        assert_eq!(
            choose_mask(&masks, &MaskChoice::default()),
            vec![true, false, false]
        );
        let blend = MaskChoice::Blend { w1: 0.5, w2: 0.3 };
        assert_eq!(choose_mask(&masks, &blend), vec![true, true, false]);
    }
}
