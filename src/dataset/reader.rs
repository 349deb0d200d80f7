//! [`Dataset`]: an opened BOP dataset root — its models, scenes and images, the cross-file
//! checks (an obj_id without a model, a depth image whose size differs from its rgb), and the
//! full audit behind `partpose info` ([`Dataset::problems`]).
//!
//! Owns paths and cross-file consistency; single-file parsing is in [`super::bop`].

use super::bop::{
    image_size, mask_path, models_info_path, read_depth_png, read_keypoint, read_mask,
    read_models_info, read_rgb, read_scene_camera_entries, read_scene_gt_entries, reference_dir,
    scene_dir, DatasetError, Entries, GtRecord, MaskKind,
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

type CameraCache = Mutex<BTreeMap<(Split, u32), Arc<Entries<SceneCamera>>>>;

/// An opened dataset. Opening reads `models/models_info.json` and lists the scene folders;
/// everything else is read on demand (scene cameras are cached, since every image load needs
/// its depth_scale and intrinsics).
#[derive(Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub options: DatasetOptions,
    models: BTreeMap<u32, ModelInfo>,
    scenes: BTreeMap<Split, Vec<u32>>,
    cameras: CameraCache,
}

/// What a user states about a dataset whose files leave it unsaid (`--depth-scale`,
/// `--mesh-unit`). The defaults say nothing: every value comes from the files.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DatasetOptions {
    /// `depth_scale` for the scene_camera entries that have none; without it such an entry is
    /// an error.
    pub depth_scale: Option<f32>,
    /// The unit the mesh files are written in; without it, the format's convention (PLY and
    /// OBJ in millimetres as BOP writes them, glTF in metres as its specification says).
    pub mesh_unit: Option<MeshUnit>,
}

/// A length unit of mesh files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MeshUnit {
    Mm,
    M,
}

impl MeshUnit {
    /// The unit a mesh format is read in by [`Mesh::load`].
    pub fn of_file(path: &Path) -> MeshUnit {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        match ext.to_ascii_lowercase().as_str() {
            "gltf" | "glb" => MeshUnit::M,
            _ => MeshUnit::Mm,
        }
    }

    fn metres(&self) -> f32 {
        match self {
            MeshUnit::Mm => 1e-3,
            MeshUnit::M => 1.0,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            MeshUnit::Mm => "mm",
            MeshUnit::M => "m",
        }
    }
}

impl std::str::FromStr for MeshUnit {
    type Err = String;
    fn from_str(s: &str) -> Result<MeshUnit, String> {
        match s {
            "mm" => Ok(MeshUnit::Mm),
            "m" => Ok(MeshUnit::M),
            other => Err(format!("unknown mesh unit {other:?}: expected mm or m")),
        }
    }
}

/// The smallest and largest object extent (bounding-box diagonal, metres) taken as plausible
/// for the objects a robot picks: under 5 mm or over 5 m means a unit is wrong (a factor of
/// 1000 moves a 5 cm object to 50 µm or 50 m).
pub const PLAUSIBLE_EXTENT_M: (f32, f32) = (0.005, 5.0);

/// How far (relative) a mesh's bounding-box size may be from its models_info.json entry: BOP
/// writes models_info from the same mesh with a few digits of mm, so anything beyond 5 % is
/// another mesh or another unit.
pub const BOUNDS_TOLERANCE: f32 = 0.05;

/// What a [`Dataset::problems`] check reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckDepth {
    /// Image headers only (size and colour type).
    Quick,
    /// Every image decoded in full, every mesh loaded.
    Full,
}

/// One problem a check found: its kind (for the counts `info` prints) and the sentence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub kind: &'static str,
    pub text: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl Problem {
    fn new(kind: &'static str, text: impl Into<String>) -> Problem {
        Problem {
            kind,
            text: text.into(),
        }
    }

    /// The kind of a file error: missing, unreadable, bad JSON, bad field, bad image.
    fn of(e: &DatasetError) -> Problem {
        let kind = match e {
            DatasetError::Io { .. } => "unreadable file",
            DatasetError::Missing { .. } => "missing file",
            DatasetError::Json { .. } => "bad JSON",
            DatasetError::Field { .. } | DatasetError::Csv { .. } => "bad field",
            DatasetError::Image { .. } => "bad image",
            DatasetError::Mesh { .. } => "bad mesh",
        };
        Problem::new(kind, e.to_string())
    }
}

/// One scene's `scene_gt.json` read entry by entry ([`Dataset::scene_gt_entries`]).
#[derive(Debug, Clone)]
pub struct SceneGtEntries {
    pub path: PathBuf,
    pub images: Entries<Vec<GtRecord>>,
}

/// What one image's ground truth says about one object.
#[derive(Debug, Clone)]
pub enum GtLookup {
    /// The image's entry names the object: its instance index, and its pose with its joint
    /// states (empty for a rigid object), or why they are unusable.
    Found(
        usize,
        Result<(crate::geometry::Pose, BTreeMap<String, f32>), DatasetError>,
    ),
    /// The image's entry is readable and does not name the object.
    Absent,
    /// The image's entry is unusable (or missing), so whether the object is there is unknown.
    Unknown(DatasetError),
}

impl SceneGtEntries {
    /// The objects an image's entry names, in instance order; an error when the entry is
    /// unusable or missing.
    pub fn objects(&self, im_id: u32) -> Result<Vec<u32>, DatasetError> {
        Ok(self.entry(im_id)?.iter().map(|r| r.obj_id).collect())
    }

    fn entry(&self, im_id: u32) -> Result<&[GtRecord], DatasetError> {
        match self.images.get(&im_id) {
            Some(Ok(records)) => Ok(records),
            Some(Err(e)) => Err(e.clone()),
            None => Err(DatasetError::field(
                im_id.to_string(),
                "missing (the image has no ground-truth entry)",
                &self.path,
            )),
        }
    }

    /// The first instance of `obj_id` in an image.
    pub fn lookup(&self, im_id: u32, obj_id: u32) -> GtLookup {
        match self.entry(im_id) {
            Err(e) => GtLookup::Unknown(e),
            Ok(records) => match records.iter().position(|r| r.obj_id == obj_id) {
                Some(i) => {
                    let r = &records[i];
                    let truth = r
                        .camera_from_object
                        .clone()
                        .and_then(|pose| r.joint_states.clone().map(|states| (pose, states)));
                    GtLookup::Found(i, truth)
                }
                None => GtLookup::Absent,
            },
        }
    }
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
        Dataset::open_with(root, DatasetOptions::default())
    }

    /// [`Dataset::open`] with what the user states about the files.
    pub fn open_with(root: &Path, options: DatasetOptions) -> Result<Dataset, DatasetError> {
        if let Some(scale) = options.depth_scale {
            if !(scale.is_finite() && scale > 0.0) {
                return Err(DatasetError::field(
                    "--depth-scale",
                    format!("must be a positive number, got {scale}"),
                    root,
                ));
            }
        }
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
            options,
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

    /// `models/obj_XXXXXX.urdf` when the object is articulated (the file exists).
    pub fn urdf_path(&self, obj_id: u32) -> Option<PathBuf> {
        let path = self
            .root
            .join("models")
            .join(format!("obj_{obj_id:06}.urdf"));
        path.is_file().then_some(path)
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

    /// The object's mesh in metres, read in the stated unit (else the format's), and checked
    /// against its models_info.json entry and [`PLAUSIBLE_EXTENT_M`]: a mesh in another unit
    /// than assumed is refused with the unit it looks like, rather than estimated 1000× off.
    pub fn load_mesh(&self, obj_id: u32) -> Result<crate::mesh::Mesh, DatasetError> {
        let path = self.model_path(obj_id)?;
        // MeshError's text names the file already.
        let mut mesh = crate::mesh::Mesh::load(&path).map_err(|e| DatasetError::Mesh {
            reason: e.to_string(),
            path: path.clone(),
        })?;
        let native = MeshUnit::of_file(&path);
        if let Some(unit) = self.options.mesh_unit.filter(|u| *u != native) {
            let factor = unit.metres() / native.metres();
            for p in &mut mesh.positions {
                *p *= factor;
            }
        }
        self.check_mesh_unit(obj_id, &mesh.bounds(), &path)?;
        Ok(mesh)
    }

    /// Whether a mesh's bounds (metres, as read) agree with models_info.json and are of a
    /// plausible size; the error names the files and the unit the numbers suggest.
    pub fn check_mesh_unit(
        &self,
        obj_id: u32,
        mesh: &crate::mesh::Bounds,
        path: &Path,
    ) -> Result<(), DatasetError> {
        let info = self.model(obj_id)?;
        let read_as = self
            .options
            .mesh_unit
            .unwrap_or_else(|| MeshUnit::of_file(path));
        let (mesh_m, info_m) = (mesh.size.length(), info.bounds.size.length());
        let info_path = models_info_path(&self.root);
        let mm = |m: f32| format!("{:.4} mm", m * 1000.0);
        let off =
            (mesh.size - info.bounds.size).abs().max_element() / info_m.max(f32::MIN_POSITIVE);
        if off.is_nan() || off > BOUNDS_TOLERANCE {
            let ratio = mesh_m / info_m;
            let (lo, hi) = PLAUSIBLE_EXTENT_M;
            let plausible = |m: f32| (lo..=hi).contains(&m);
            // Which file is off: the one whose size is implausible for a graspable object.
            let blame_info = plausible(mesh_m) && !plausible(info_m);
            let hint = if (ratio / 1000.0 - 1.0).abs() < 0.1 || (ratio * 1000.0 - 1.0).abs() < 0.1 {
                let larger = ratio > 1.0;
                if blame_info {
                    format!(
                        "1000× {} than the mesh: models_info.json looks like it is in {}, not mm \
                         (BOP writes mm); fix it",
                        if larger { "smaller" } else { "larger" },
                        if larger { "m" } else { "µm" }
                    )
                } else {
                    let other = match (read_as, larger) {
                        (MeshUnit::M, true) => "mm",
                        (MeshUnit::Mm, true) => "µm",
                        (MeshUnit::Mm, false) => "m",
                        (MeshUnit::M, false) => "km",
                    };
                    format!(
                        "1000× {} than models_info.json: the mesh looks like it is in {other}, \
                         not {} (state its unit with --mesh-unit)",
                        if larger { "larger" } else { "smaller" },
                        read_as.name()
                    )
                }
            } else {
                format!(
                    "box sizes differ by {:.0} %: models_info.json describes another mesh",
                    off * 100.0
                )
            };
            return Err(DatasetError::Mesh {
                reason: format!(
                    "object {obj_id}: read in {} it is {} across, {} says {}: {hint}",
                    read_as.name(),
                    mm(mesh_m),
                    info_path.display(),
                    mm(info_m),
                ),
                path: path.to_path_buf(),
            });
        }
        let (lo, hi) = PLAUSIBLE_EXTENT_M;
        if !(lo..=hi).contains(&info_m) {
            let looks = if info_m < lo {
                "both look like metres read as millimetres (BOP files are in mm)"
            } else {
                "both look like micrometres read as millimetres (BOP files are in mm)"
            };
            return Err(DatasetError::Mesh {
                reason: format!(
                    "object {obj_id} is {} across by its mesh and {}, outside the plausible \
                     {lo}–{hi} m: {looks}; fix models_info.json and state the mesh's unit with \
                     --mesh-unit",
                    mm(info_m),
                    info_path.display(),
                ),
                path: path.to_path_buf(),
            });
        }
        Ok(())
    }

    /// Scene ids of a split, sorted.
    pub fn scenes(&self, split: Split) -> Vec<u32> {
        self.scenes.get(&split).cloned().unwrap_or_default()
    }

    pub fn scene_dir(&self, split: Split, scene_id: u32) -> PathBuf {
        scene_dir(&self.root, split, scene_id)
    }

    /// The images of one scene, or of every scene of the split, sorted: the keys of
    /// `scene_camera.json` (as in BOP) and every `rgb/XXXXXX.{png,jpg}`, so that an image whose
    /// camera entry is missing or bad is still an image (whose rows fail with the reason)
    /// rather than silently dropped.
    pub fn images(&self, split: Split, scene: Option<u32>) -> Result<Vec<ImageId>, DatasetError> {
        let scene_ids = match scene {
            Some(s) => vec![s],
            None => self.scenes(split),
        };
        let mut out = std::collections::BTreeSet::new();
        for scene_id in scene_ids {
            let cams = self.cameras_cached(split, scene_id)?;
            let rgb_ids = rgb_stems(&self.scene_dir(split, scene_id).join("rgb"));
            out.extend(cams.keys().chain(&rgb_ids).map(|&im_id| ImageId {
                split,
                scene_id,
                im_id,
            }));
        }
        Ok(out.into_iter().collect())
    }

    fn cameras_cached(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<Arc<Entries<SceneCamera>>, DatasetError> {
        if let Ok(cache) = self.cameras.lock() {
            if let Some(c) = cache.get(&(split, scene_id)) {
                return Ok(Arc::clone(c));
            }
        }
        let path = self.scene_dir(split, scene_id).join("scene_camera.json");
        let cams = Arc::new(read_scene_camera_entries(&path, self.options.depth_scale)?);
        if let Ok(mut cache) = self.cameras.lock() {
            cache.insert((split, scene_id), Arc::clone(&cams));
        }
        Ok(cams)
    }

    /// The scene's `scene_camera.json`, every entry: the first bad entry is the error (for
    /// jobs that need the whole sequence, such as `track`).
    pub fn scene_camera(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<BTreeMap<u32, SceneCamera>, DatasetError> {
        self.cameras_cached(split, scene_id)?
            .iter()
            .map(|(k, v)| Ok((*k, v.clone()?)))
            .collect()
    }

    /// One image's camera; an error naming the file, image and field when its entry is bad or
    /// missing (the scene's other images are unaffected).
    pub fn camera(&self, id: ImageId) -> Result<SceneCamera, DatasetError> {
        let cams = self.cameras_cached(id.split, id.scene_id)?;
        match cams.get(&id.im_id) {
            Some(entry) => entry.clone(),
            None => Err(DatasetError::field(
                id.im_id.to_string(),
                "missing (the image has no camera entry)",
                &self
                    .scene_dir(id.split, id.scene_id)
                    .join("scene_camera.json"),
            )),
        }
    }

    /// The scene's `scene_gt.json`, or `None` when the scene has none, strictly: the first bad
    /// entry is the error, and every obj_id must have a model in `models_info.json` (for jobs
    /// that need every pose: `eval`, `track`, `train`).
    pub fn scene_gt(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<Option<BTreeMap<u32, Vec<GtInstance>>>, DatasetError> {
        let Some(entries) = self.scene_gt_entries(split, scene_id)? else {
            return Ok(None);
        };
        let mut out = BTreeMap::new();
        for (im_id, records) in entries.images {
            let mut instances = Vec::new();
            for (i, r) in records?.into_iter().enumerate() {
                self.check_gt_object(im_id, i, r.obj_id, &entries.path)?;
                instances.push(GtInstance {
                    obj_id: r.obj_id,
                    camera_from_object: r.camera_from_object?,
                    joint_states: r.joint_states?,
                });
            }
            out.insert(im_id, instances);
        }
        Ok(Some(out))
    }

    fn check_gt_object(
        &self,
        im_id: u32,
        index: usize,
        obj_id: u32,
        path: &Path,
    ) -> Result<(), DatasetError> {
        if self.models.contains_key(&obj_id) {
            Ok(())
        } else {
            Err(DatasetError::field(
                format!("{im_id}[{index}].obj_id"),
                format!("object {obj_id} has no model in models_info.json"),
                path,
            ))
        }
    }

    /// The scene's `scene_gt.json` entry by entry, or `None` when the scene has none: a bad
    /// entry is that image's problem (for jobs that can do without the ground truth, such as
    /// `estimate`). The error is for a file that cannot be read or parsed at all.
    pub fn scene_gt_entries(
        &self,
        split: Split,
        scene_id: u32,
    ) -> Result<Option<SceneGtEntries>, DatasetError> {
        let path = self.scene_dir(split, scene_id).join("scene_gt.json");
        if !path.exists() {
            return Ok(None);
        }
        let images = read_scene_gt_entries(&path)?;
        Ok(Some(SceneGtEntries { path, images }))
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

    /// Every problem a check finds, one sentence each with its kind, in a fixed order: models
    /// (mesh file present and of a plausible unit, reference image and keypoint valid), then
    /// per split and scene the JSON files (parse, every entry's rotations, cam_K, depth_scale,
    /// obj_ids with a model), and per image its camera entry, rgb present, depth present,
    /// 16-bit and of the rgb size, ground-truth masks present, 8-bit and of the rgb size where
    /// the scene has mask folders. Empty for a valid dataset.
    ///
    /// [`CheckDepth::Quick`] reads only image headers; [`CheckDepth::Full`] decodes every image
    /// (a truncated PNG fails only when decoded), checks that the camera's principal point lies
    /// in the image and that each depth image has a reading.
    pub fn problems(&self, depth: CheckDepth) -> Vec<Problem> {
        let mut problems = Vec::new();
        for &obj_id in self.models.keys() {
            match self.model_path(obj_id) {
                Err(e) => problems.push(Problem::of(&e)),
                Ok(_) => {
                    if let Err(e) = self.load_mesh(obj_id) {
                        problems.push(Problem::of(&e));
                    }
                }
            }
            if let Err(e) = self.reference(obj_id) {
                problems.push(Problem::of(&e));
            }
            if let Some(path) = self.urdf_path(obj_id) {
                if let Err(e) = crate::articulated::urdf::load(&path) {
                    problems.push(Problem::new("urdf", e.to_string()));
                }
            }
        }
        for split in SPLITS {
            let dir = self.root.join(split.dir_name());
            match list_scenes(&dir) {
                Ok((_, strays)) => {
                    for s in strays {
                        problems.push(Problem::new(
                            "stray folder",
                            format!(
                                "folder `{s}` is not a 6-digit scene id: {}",
                                dir.join(&s).display()
                            ),
                        ));
                    }
                }
                Err(e) => problems.push(Problem::of(&e)),
            }
            for scene_id in self.scenes(split) {
                self.scene_problems(split, scene_id, depth, &mut problems);
            }
        }
        problems
    }

    fn scene_problems(
        &self,
        split: Split,
        scene_id: u32,
        depth: CheckDepth,
        problems: &mut Vec<Problem>,
    ) {
        use rayon::prelude::*;
        let dir = self.scene_dir(split, scene_id);
        let cams = match self.cameras_cached(split, scene_id) {
            Ok(c) => c,
            Err(e) => {
                problems.push(Problem::of(&e));
                return;
            }
        };
        for entry in cams.values() {
            if let Err(e) = entry {
                problems.push(Problem::of(e));
            }
        }
        let gt = match self.scene_gt_entries(split, scene_id) {
            Ok(Some(gt)) => Some(gt),
            Ok(None) => {
                // `eval` needs ground truth on every test scene; train scenes may lack it.
                if split == Split::Test {
                    problems.push(Problem::new(
                        "missing file",
                        format!(
                            "missing scene_gt.json (required in test scenes): {}",
                            dir.join("scene_gt.json").display()
                        ),
                    ));
                }
                None
            }
            Err(e) => {
                problems.push(Problem::of(&e));
                None
            }
        };
        if let Some(gt) = &gt {
            for (im_id, entry) in &gt.images {
                match entry {
                    Err(e) => problems.push(Problem::of(e)),
                    Ok(records) => {
                        for (i, r) in records.iter().enumerate() {
                            if let Err(e) = &r.camera_from_object {
                                problems.push(Problem::of(e));
                            }
                            if let Err(e) = self.check_gt_object(*im_id, i, r.obj_id, &gt.path) {
                                problems.push(Problem::new("unknown object", e.to_string()));
                            }
                        }
                    }
                }
            }
            let cam_path = dir.join("scene_camera.json");
            for im_id in gt.images.keys().filter(|k| !cams.contains_key(k)) {
                problems.push(Problem::new(
                    "missing field",
                    format!(
                        "image {im_id} of scene_gt.json has no camera in {}",
                        cam_path.display()
                    ),
                ));
            }
        }
        let mask_kinds: Vec<MaskKind> = [MaskKind::Visib, MaskKind::Rigid]
            .into_iter()
            .filter(|k| dir.join(k.dir_name()).is_dir())
            .collect();
        let images = match self.images(split, Some(scene_id)) {
            Ok(ims) => ims,
            Err(e) => {
                problems.push(Problem::of(&e));
                return;
            }
        };
        let per_image: Vec<Vec<Problem>> = images
            .par_iter()
            .map(|&id| {
                let n_instances = gt
                    .as_ref()
                    .and_then(|g| g.images.get(&id.im_id))
                    .and_then(|e| e.as_ref().ok())
                    .map_or(0, |v| v.len());
                let cam = cams.get(&id.im_id);
                if cam.is_none() {
                    // The entry's own errors are reported above.
                    let missing = self.camera(id).err();
                    return missing.iter().map(Problem::of).collect();
                }
                let cam = cam.and_then(|c| c.as_ref().ok());
                self.image_problems(id, cam, &mask_kinds, n_instances, depth)
            })
            .collect();
        problems.extend(per_image.into_iter().flatten());
    }

    fn image_problems(
        &self,
        id: ImageId,
        cam: Option<&SceneCamera>,
        mask_kinds: &[MaskKind],
        n_instances: usize,
        depth: CheckDepth,
    ) -> Vec<Problem> {
        let mut problems = Vec::new();
        let rgb_path = self.rgb_path(id);
        let rgb = match depth {
            CheckDepth::Quick => header(&rgb_path).map(|(size, _)| size),
            CheckDepth::Full => read_rgb(&rgb_path).map(|im| im.dimensions()),
        };
        let rgb_size = match rgb {
            Ok(s) => s,
            Err(e) => {
                problems.push(Problem::of(&e));
                return problems;
            }
        };
        if let (Some(cam), CheckDepth::Full) = (cam, depth) {
            let (cx, cy) = (cam.cam_k[2], cam.cam_k[5]);
            let (w, h) = (rgb_size.0 as f64, rgb_size.1 as f64);
            if !((0.0..=w).contains(&cx) && (0.0..=h).contains(&cy)) {
                problems.push(Problem::new(
                    "bad field",
                    format!(
                        "field `{}.cam_K`: principal point ({cx}, {cy}) lies outside the {}x{} \
                         image {}: {}",
                        id.im_id,
                        rgb_size.0,
                        rgb_size.1,
                        rgb_path.display(),
                        self.scene_dir(id.split, id.scene_id)
                            .join("scene_camera.json")
                            .display()
                    ),
                ));
            }
        }
        let depth_path = self.depth_path(id);
        match (depth, cam) {
            (CheckDepth::Full, Some(cam)) => match read_depth_png(&depth_path, cam.depth_scale) {
                Ok(d) => {
                    if (d.width, d.height) != rgb_size {
                        problems.push(size_problem((d.width, d.height), rgb_size, &depth_path));
                    }
                    if !d.depth_m.iter().any(|z| *z > 0.0) {
                        problems.push(Problem::new(
                            "bad image",
                            format!(
                                "image: no valid depth reading (every pixel is 0): {}",
                                depth_path.display()
                            ),
                        ));
                    }
                }
                Err(e) => problems.push(Problem::of(&e)),
            },
            _ => match header(&depth_path) {
                Ok((size, color)) => {
                    if color != image::ColorType::L16 {
                        problems.push(Problem::new(
                            "bad image",
                            format!(
                                "image: expected a 16-bit grayscale depth PNG, found {color:?}: {}",
                                depth_path.display()
                            ),
                        ));
                    }
                    if size != rgb_size {
                        problems.push(size_problem(size, rgb_size, &depth_path));
                    }
                }
                Err(e) => problems.push(Problem::of(&e)),
            },
        }
        for &kind in mask_kinds {
            for gt_index in 0..n_instances {
                let path = self.mask_path(id, kind, gt_index);
                let read = match depth {
                    CheckDepth::Quick => header(&path).and_then(|(size, color)| {
                        if color == image::ColorType::L8 {
                            Ok(size)
                        } else {
                            Err(DatasetError::Image {
                                reason: format!(
                                    "expected an 8-bit grayscale mask, found {color:?}"
                                ),
                                path: path.clone(),
                            })
                        }
                    }),
                    CheckDepth::Full => read_mask(&path).map(|m| m.dimensions()),
                };
                match read {
                    Ok(size) if size != rgb_size => {
                        problems.push(size_problem(size, rgb_size, &path))
                    }
                    Ok(_) => {}
                    Err(e) => problems.push(Problem::of(&e)),
                }
            }
        }
        problems
    }
}

/// The image ids of the `rgb/XXXXXX.{png,jpg}` files in a folder (none when it is missing).
fn rgb_stems(dir: &Path) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let path = e.path();
            let ext = path.extension()?.to_str()?.to_ascii_lowercase();
            let stem = path.file_stem()?.to_str()?;
            (RGB_EXTENSIONS.contains(&ext.as_str()) && stem.len() == 6)
                .then(|| stem.parse::<u32>().ok())
                .flatten()
        })
        .collect()
}

fn size_problem(size: (u32, u32), rgb_size: (u32, u32), path: &Path) -> Problem {
    Problem::of(&DatasetError::Image {
        reason: format!(
            "size {}x{} differs from the rgb image's {}x{}",
            size.0, size.1, rgb_size.0, rgb_size.1
        ),
        path: path.to_path_buf(),
    })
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
