//! [`Dataset`]: an opened BOP dataset root — its models, scenes and images, the cross-file
//! checks (an obj_id without a model, a depth image whose size differs from its rgb), and the
//! full audit behind `partpose info` ([`Dataset::problems`]).
//!
//! Owns paths and cross-file consistency; single-file parsing is in [`super::bop`].

use super::bop::{
    image_size, mask_path, models_info_path, read_depth_png, read_keypoint, read_mask,
    read_models_info, read_rgb, read_scene_camera, read_scene_gt, reference_dir, scene_dir,
    DatasetError, MaskKind,
};
use super::{DepthImage, GtInstance, ImageId, Keypoint, ModelInfo, SceneCamera, Split};
use crate::geometry::Intrinsics;
use glam::Vec2;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Mesh file extensions tried for `models/obj_XXXXXX.*`, in this order.
pub const MODEL_EXTENSIONS: [&str; 4] = ["ply", "obj", "glb", "gltf"];

/// Image extensions tried for `rgb/XXXXXX.*`, in this order.
const RGB_EXTENSIONS: [&str; 2] = ["png", "jpg"];

const SPLITS: [Split; 2] = [Split::Train, Split::Test];

type CameraCache = Mutex<BTreeMap<(Split, u32), Arc<BTreeMap<u32, SceneCamera>>>>;

/// An opened dataset. Opening reads `models/models_info.json` and lists the scene folders;
/// everything else is read on demand (scene cameras are cached, since every image load needs
/// its depth_scale and intrinsics).
#[derive(Debug)]
pub struct Dataset {
    pub root: PathBuf,
    models: BTreeMap<u32, ModelInfo>,
    scenes: BTreeMap<Split, Vec<u32>>,
    cameras: CameraCache,
}

/// Scene ids of `root/<split>/`: the folders named by a decimal id, sorted. Other entries are
/// reported by [`Dataset::problems`], not here.
fn list_scenes(dir: &Path) -> Result<(Vec<u32>, Vec<String>), DatasetError> {
    let mut ids = Vec::new();
    let mut strays = Vec::new();
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((ids, strays)),
        Err(e) => return Err(DatasetError::io("list", &e, dir)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| DatasetError::io("list", &e, dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !entry.path().is_dir() {
            continue;
        }
        match name.parse::<u32>() {
            Ok(id) if name.len() == 6 => ids.push(id),
            _ => strays.push(name),
        }
    }
    ids.sort_unstable();
    strays.sort();
    Ok((ids, strays))
}

impl Dataset {
    /// Opens a dataset root: reads `models/models_info.json` (required) and lists the scenes of
    /// `train/` and `test/` (either may be absent).
    pub fn open(root: &Path) -> Result<Dataset, DatasetError> {
        if !root.is_dir() {
            return Err(DatasetError::Missing {
                what: "dataset folder".into(),
                path: root.to_path_buf(),
            });
        }
        let models = read_models_info(&models_info_path(root))?;
        let mut scenes = BTreeMap::new();
        for split in SPLITS {
            let (ids, _) = list_scenes(&root.join(split.dir_name()))?;
            scenes.insert(split, ids);
        }
        Ok(Dataset {
            root: root.to_path_buf(),
            models,
            scenes,
            cameras: Mutex::new(BTreeMap::new()),
        })
    }

    pub fn models(&self) -> &BTreeMap<u32, ModelInfo> {
        &self.models
    }

    /// The model's entry in `models_info.json`.
    pub fn model(&self, obj_id: u32) -> Result<&ModelInfo, DatasetError> {
        self.models.get(&obj_id).ok_or_else(|| {
            DatasetError::field(
                obj_id.to_string(),
                "no such object",
                &models_info_path(&self.root),
            )
        })
    }

    /// `models/obj_XXXXXX.{ply,obj,glb,gltf}`, the first that exists.
    pub fn model_path(&self, obj_id: u32) -> Result<PathBuf, DatasetError> {
        let stem = self.root.join("models").join(format!("obj_{obj_id:06}"));
        MODEL_EXTENSIONS
            .iter()
            .map(|ext| stem.with_extension(ext))
            .find(|p| p.is_file())
            .ok_or_else(|| DatasetError::Missing {
                what: format!("mesh of object {obj_id} (.ply, .obj, .glb or .gltf)"),
                path: stem.with_extension("ply"),
            })
    }

    /// Scene ids of a split, sorted.
    pub fn scenes(&self, split: Split) -> Vec<u32> {
        self.scenes.get(&split).cloned().unwrap_or_default()
    }

    pub fn scene_dir(&self, split: Split, scene_id: u32) -> PathBuf {
        scene_dir(&self.root, split, scene_id)
    }

    /// The images of one scene, or of every scene of the split, sorted. Images are the keys of
    /// `scene_camera.json`, as in BOP.
    pub fn images(&self, split: Split, scene: Option<u32>) -> Result<Vec<ImageId>, DatasetError> {
        let scene_ids = match scene {
            Some(s) => vec![s],
            None => self.scenes(split),
        };
        let mut out = Vec::new();
        for scene_id in scene_ids {
            let cams = self.cameras_cached(split, scene_id)?;
            out.extend(cams.keys().map(|&im_id| ImageId {
                split,
                scene_id,
                im_id,
            }));
        }
        out.sort_unstable();
        Ok(out)
    }

    fn cameras_cached(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<Arc<BTreeMap<u32, SceneCamera>>, DatasetError> {
        if let Ok(cache) = self.cameras.lock() {
            if let Some(c) = cache.get(&(split, scene_id)) {
                return Ok(Arc::clone(c));
            }
        }
        let path = self.scene_dir(split, scene_id).join("scene_camera.json");
        let cams = Arc::new(read_scene_camera(&path)?);
        if let Ok(mut cache) = self.cameras.lock() {
            cache.insert((split, scene_id), Arc::clone(&cams));
        }
        Ok(cams)
    }

    /// The scene's `scene_camera.json`.
    pub fn scene_camera(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<BTreeMap<u32, SceneCamera>, DatasetError> {
        Ok((*self.cameras_cached(split, scene_id)?).clone())
    }

    /// One image's camera.
    pub fn camera(&self, id: ImageId) -> Result<SceneCamera, DatasetError> {
        let cams = self.cameras_cached(id.split, id.scene_id)?;
        cams.get(&id.im_id).cloned().ok_or_else(|| {
            DatasetError::field(
                id.im_id.to_string(),
                "no such image",
                &self
                    .scene_dir(id.split, id.scene_id)
                    .join("scene_camera.json"),
            )
        })
    }

    /// The scene's `scene_gt.json`, or `None` when the scene has none. Every obj_id must have
    /// a model in `models_info.json`.
    pub fn scene_gt(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<Option<BTreeMap<u32, Vec<GtInstance>>>, DatasetError> {
        let path = self.scene_dir(split, scene_id).join("scene_gt.json");
        if !path.exists() {
            return Ok(None);
        }
        let gt = read_scene_gt(&path)?;
        for (im_id, instances) in &gt {
            for (i, inst) in instances.iter().enumerate() {
                if !self.models.contains_key(&inst.obj_id) {
                    return Err(DatasetError::field(
                        format!("{im_id}[{i}].obj_id"),
                        format!("object {} has no model in models_info.json", inst.obj_id),
                        &path,
                    ));
                }
            }
        }
        Ok(Some(gt))
    }

    /// `rgb/XXXXXX.png`, or `.jpg` when there is no PNG.
    pub fn rgb_path(&self, id: ImageId) -> PathBuf {
        let stem = self
            .scene_dir(id.split, id.scene_id)
            .join("rgb")
            .join(format!("{:06}", id.im_id));
        RGB_EXTENSIONS
            .iter()
            .map(|ext| stem.with_extension(ext))
            .find(|p| p.is_file())
            .unwrap_or_else(|| stem.with_extension("png"))
    }

    pub fn depth_path(&self, id: ImageId) -> PathBuf {
        self.scene_dir(id.split, id.scene_id)
            .join("depth")
            .join(format!("{:06}.png", id.im_id))
    }

    pub fn mask_path(&self, id: ImageId, kind: MaskKind, gt_index: usize) -> PathBuf {
        mask_path(
            &self.scene_dir(id.split, id.scene_id),
            kind,
            id.im_id,
            gt_index,
        )
    }

    pub fn load_rgb(&self, id: ImageId) -> Result<image::RgbImage, DatasetError> {
        read_rgb(&self.rgb_path(id))
    }

    /// The depth image in metres (`value · depth_scale` mm). Refused when its size differs
    /// from the rgb image's.
    pub fn load_depth(&self, id: ImageId) -> Result<DepthImage, DatasetError> {
        let cam = self.camera(id)?;
        let path = self.depth_path(id);
        let depth = read_depth_png(&path, cam.depth_scale)?;
        self.check_size_matches_rgb(id, (depth.width, depth.height), &path)?;
        Ok(depth)
    }

    fn check_size_matches_rgb(
        &self,
        id: ImageId,
        size: (u32, u32),
        path: &Path,
    ) -> Result<(), DatasetError> {
        let rgb_size = image_size(&self.rgb_path(id))?;
        if size != rgb_size {
            return Err(DatasetError::Image {
                reason: format!(
                    "size {}x{} differs from the rgb image's {}x{}",
                    size.0, size.1, rgb_size.0, rgb_size.1
                ),
                path: path.to_path_buf(),
            });
        }
        Ok(())
    }

    /// The image's pinhole intrinsics: `cam_K` and the rgb image's size.
    pub fn intrinsics(&self, id: ImageId) -> Result<Intrinsics, DatasetError> {
        let cam = self.camera(id)?;
        let (w, h) = image_size(&self.rgb_path(id))?;
        Ok(Intrinsics::from_cam_k(&cam.cam_k, w, h))
    }

    /// The 8-bit mask of ground-truth instance `gt_index` (`kind/XXXXXX_YYYYYY.png`); refused
    /// when its size differs from the rgb image's.
    pub fn load_mask(
        &self,
        id: ImageId,
        kind: MaskKind,
        gt_index: usize,
    ) -> Result<image::GrayImage, DatasetError> {
        let path = self.mask_path(id, kind, gt_index);
        let mask = read_mask(&path)?;
        self.check_size_matches_rgb(id, mask.dimensions(), &path)?;
        Ok(mask)
    }

    /// The object's reference image and keypoint (`reference/obj_XXXXXX/{rgb.png,
    /// keypoint.json}`). The keypoint must name this object and lie inside the image.
    pub fn reference(&self, obj_id: u32) -> Result<(image::RgbImage, Keypoint), DatasetError> {
        let dir = reference_dir(&self.root, obj_id);
        let kp_path = dir.join("keypoint.json");
        let kp = read_keypoint(&kp_path)?;
        if kp.obj_id != obj_id {
            return Err(DatasetError::field(
                "obj_id",
                format!("is {} in the folder of object {obj_id}", kp.obj_id),
                &kp_path,
            ));
        }
        let rgb = read_rgb(&dir.join("rgb.png"))?;
        let k = Intrinsics::new(1.0, 1.0, 0.0, 0.0, rgb.width(), rgb.height());
        if !k.contains(Vec2::new(kp.uv[0], kp.uv[1])) {
            return Err(DatasetError::field(
                "uv",
                format!(
                    "({}, {}) lies outside the {}x{} reference image",
                    kp.uv[0],
                    kp.uv[1],
                    rgb.width(),
                    rgb.height()
                ),
                &kp_path,
            ));
        }
        Ok((rgb, kp))
    }

    /// Every problem found by a full check, one sentence each, in a fixed order: models
    /// (mesh file present, reference image and keypoint valid), then per split and scene the
    /// JSON files (parse, rotations, cam_K, depth_scale, obj_ids with a model), and per image
    /// rgb present, depth present, 16-bit and of the rgb size, ground-truth masks present and
    /// of the rgb size where the scene has mask folders. Empty for a valid dataset.
    ///
    /// Only image headers are read (no pixel decoding) except for the reference images, so
    /// checking the full demo dataset stays fast.
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        for &obj_id in self.models.keys() {
            if let Err(e) = self.model_path(obj_id) {
                problems.push(e.to_string());
            }
            if let Err(e) = self.reference(obj_id) {
                problems.push(e.to_string());
            }
        }
        for split in SPLITS {
            let dir = self.root.join(split.dir_name());
            match list_scenes(&dir) {
                Ok((_, strays)) => {
                    for s in strays {
                        problems.push(format!(
                            "folder `{s}` is not a 6-digit scene id: {}",
                            dir.join(&s).display()
                        ));
                    }
                }
                Err(e) => problems.push(e.to_string()),
            }
            for scene_id in self.scenes(split) {
                self.scene_problems(split, scene_id, &mut problems);
            }
        }
        problems
    }

    fn scene_problems(&self, split: Split, scene_id: u32, problems: &mut Vec<String>) {
        let dir = self.scene_dir(split, scene_id);
        let cams = match self.cameras_cached(split, scene_id) {
            Ok(c) => c,
            Err(e) => {
                problems.push(e.to_string());
                return;
            }
        };
        let gt = match self.scene_gt(split, scene_id) {
            Ok(Some(gt)) => Some(gt),
            Ok(None) => {
                // `eval` needs ground truth on every test scene; train scenes may lack it.
                if split == Split::Test {
                    problems.push(format!(
                        "missing scene_gt.json (required in test scenes): {}",
                        dir.join("scene_gt.json").display()
                    ));
                }
                None
            }
            Err(e) => {
                problems.push(e.to_string());
                None
            }
        };
        if let Some(gt) = &gt {
            let cam_path = dir.join("scene_camera.json");
            for im_id in gt.keys().filter(|k| !cams.contains_key(k)) {
                problems.push(format!(
                    "image {im_id} of scene_gt.json has no camera in {}",
                    cam_path.display()
                ));
            }
        }
        let mask_kinds: Vec<MaskKind> = [MaskKind::Visib, MaskKind::Rigid]
            .into_iter()
            .filter(|k| dir.join(k.dir_name()).is_dir())
            .collect();
        for &im_id in cams.keys() {
            let id = ImageId {
                split,
                scene_id,
                im_id,
            };
            let rgb_path = self.rgb_path(id);
            let rgb_size = match image_size(&rgb_path) {
                Ok(s) => s,
                Err(e) => {
                    problems.push(e.to_string());
                    continue;
                }
            };
            let depth_path = self.depth_path(id);
            match header(&depth_path) {
                Ok((size, color)) => {
                    if color != image::ColorType::L16 {
                        problems.push(format!(
                            "image: expected a 16-bit grayscale depth PNG, found {color:?}: {}",
                            depth_path.display()
                        ));
                    }
                    if size != rgb_size {
                        problems.push(size_problem(size, rgb_size, &depth_path));
                    }
                }
                Err(e) => problems.push(e.to_string()),
            }
            let n_instances = gt
                .as_ref()
                .and_then(|g| g.get(&im_id))
                .map_or(0, |v| v.len());
            for &kind in &mask_kinds {
                for gt_index in 0..n_instances {
                    let path = self.mask_path(id, kind, gt_index);
                    match header(&path) {
                        Ok((size, color)) => {
                            if color != image::ColorType::L8 {
                                problems.push(format!(
                                    "image: expected an 8-bit grayscale mask, found {color:?}: {}",
                                    path.display()
                                ));
                            }
                            if size != rgb_size {
                                problems.push(size_problem(size, rgb_size, &path));
                            }
                        }
                        Err(e) => problems.push(e.to_string()),
                    }
                }
            }
        }
    }
}

fn size_problem(size: (u32, u32), rgb_size: (u32, u32), path: &Path) -> String {
    DatasetError::Image {
        reason: format!(
            "size {}x{} differs from the rgb image's {}x{}",
            size.0, size.1, rgb_size.0, rgb_size.1
        ),
        path: path.to_path_buf(),
    }
    .to_string()
}

/// Size and colour type from an image file's header, without decoding its pixels.
fn header(path: &Path) -> Result<((u32, u32), image::ColorType), DatasetError> {
    use image::ImageDecoder;
    let err = |e: image::ImageError| DatasetError::Image {
        reason: e.to_string(),
        path: path.to_path_buf(),
    };
    if !path.is_file() {
        return Err(DatasetError::Missing {
            what: "image".into(),
            path: path.to_path_buf(),
        });
    }
    let decoder = image::ImageReader::open(path)
        .map_err(|e| DatasetError::io("read", &e, path))?
        .with_guessed_format()
        .map_err(|e| DatasetError::io("read", &e, path))?
        .into_decoder()
        .map_err(err)?;
    Ok((decoder.dimensions(), decoder.color_type()))
}
