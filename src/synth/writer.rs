//! Writing a run: the demo dataset ([`synthesize`]; a variant set goes to
//! [`super::variants`]), the image, scene and reference files both kinds of set share, and the
//! committed demo assets ([`write_assets`]).

use super::capture::{make_pattern, render_reference, render_reference_of, render_view};
use super::capture::{ViewImages, ViewSpec};
use super::config::{CameraConfig, SynthConfig};
use super::objects;
use super::scene::SrgbEncoder;
use super::variants;
use super::{io_err, scene_id, Progress, SynthError, SynthSummary};
use crate::dataset::bop::{self, MaskKind};
use crate::dataset::{DepthImage, GtInstance, Keypoint, ModelInfo, RigidBox, SceneCamera, Split};
use crate::geometry::Pose;
use crate::mesh::{diameter_of, write_ply};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

pub(super) fn ensure_dir(dir: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(dir).map_err(|e| io_err("create", &e, dir))
}

/// A scene folder's image and mask folders.
pub(super) fn ensure_scene_dirs(dir: &Path) -> Result<(), SynthError> {
    for sub in [
        "rgb",
        "depth",
        MaskKind::Visib.dir_name(),
        MaskKind::Rigid.dir_name(),
    ] {
        ensure_dir(&dir.join(sub))?;
    }
    Ok(())
}

/// PNG with fast compression: noisy 8-bit images barely compress, and the default level
/// would cost more time than the rendering.
fn write_png(
    path: &Path,
    bytes: &[u8],
    w: u32,
    h: u32,
    colour: image::ExtendedColorType,
) -> Result<(), SynthError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let file = std::fs::File::create(path).map_err(|e| io_err("create", &e, path))?;
    let writer = std::io::BufWriter::new(file);
    PngEncoder::new_with_quality(writer, CompressionType::Fast, FilterType::Adaptive)
        .write_image(bytes, w, h, colour)
        .map_err(|e| SynthError::Image {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
}

pub(super) fn write_view(
    scene_dir: &Path,
    im_id: u32,
    img: &ViewImages,
    depth_scale: f32,
) -> Result<(), SynthError> {
    let name = format!("{im_id:06}.png");
    write_png(
        &scene_dir.join("rgb").join(&name),
        &img.rgb,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )?;
    bop::write_depth_png(
        &scene_dir.join("depth").join(&name),
        &DepthImage {
            width: img.width,
            height: img.height,
            depth_m: img.depth_m.clone(),
        },
        depth_scale,
    )?;
    for (kind, mask) in [
        (MaskKind::Visib, &img.mask_visib),
        (MaskKind::Rigid, &img.mask_rigid),
    ] {
        write_png(
            &bop::mask_path(scene_dir, kind, im_id, 0),
            mask,
            img.width,
            img.height,
            image::ExtendedColorType::L8,
        )?;
    }
    Ok(())
}

pub(super) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SynthError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| SynthError::Io {
        op: "serialise",
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    std::fs::write(path, text + "\n").map_err(|e| io_err("write", &e, path))
}

/// Writes the demo dataset into `out` (BOP layout plus `mask_rigid/`, `models/categories.json`,
/// `models/rigid_parts.json` and `synth_config.json`), calling `progress(done, total)` as
/// images are finished.
pub fn synthesize(
    out: &Path,
    cfg: &SynthConfig,
    progress: Progress,
) -> Result<SynthSummary, SynthError> {
    cfg.validate()?;
    if let Some(vc) = &cfg.variants {
        return variants::synthesize_variants(out, cfg, vc, progress);
    }
    if cfg.articulated {
        return super::articulated::synthesize_articulated(out, cfg, progress);
    }
    let mut ids = cfg.objects.clone();
    ids.sort_unstable();
    ids.dedup();
    let models = out.join("models");
    ensure_dir(&models)?;
    write_json(&out.join("synth_config.json"), cfg)?;
    let mut records = ModelRecords::default();
    for &id in &ids {
        let obj = objects::scanned(id).ok_or(SynthError::UnknownObject { obj_id: id })?;
        write_ply(&models.join(format!("obj_{id:06}.ply")), &obj.mesh)?;
        records.add(&obj);
        write_reference(out, cfg, id)?;
    }
    records.write(out)?;

    let total = ids.len() * cfg.views_per_object();
    let done = AtomicUsize::new(0);
    let encoder = SrgbEncoder::new();
    let mut scenes = 0;
    for split in [Split::Train, Split::Test] {
        let patterns = match split {
            Split::Train => cfg.views.train_patterns,
            Split::Test => cfg.views.test_patterns,
        };
        for &id in &ids {
            for pattern in 0..patterns {
                let pat = make_pattern(cfg, id, split, pattern)?;
                let dir = bop::scene_dir(out, split, scene_id(id, patterns, pattern));
                ensure_scene_dirs(&dir)?;
                for_each_view(&pat.views, &done, total, progress, |view| {
                    let img = render_view(cfg, &pat.scene, view, &encoder);
                    write_view(&dir, view.im_id, &img, cfg.camera.depth_scale)
                })?;
                write_scene_files(&dir, &pat.views, &cfg.camera, id, &pat.world_from_object)?;
                scenes += 1;
            }
        }
    }
    Ok(SynthSummary {
        objects: ids.len(),
        scenes,
        images: done.into_inner(),
    })
}

/// The per-object records under `models/` that the demo and the variant sets both write:
/// `models_info.json`, `categories.json` and `rigid_parts.json`.
#[derive(Default)]
pub(super) struct ModelRecords {
    infos: Vec<ModelInfo>,
    categories: BTreeMap<String, &'static str>,
    rigid_parts: BTreeMap<String, RigidBox>,
}

impl ModelRecords {
    /// Records `obj` in its scanned shape (the mesh written to `models/`).
    pub(super) fn add(&mut self, obj: &objects::DemoObject) {
        self.add_as(obj, obj.category.name());
    }

    /// As [`ModelRecords::add`], recorded under category `category`.
    pub(super) fn add_as(&mut self, obj: &objects::DemoObject, category: &'static str) {
        let id = obj.obj_id;
        self.infos.push(ModelInfo {
            obj_id: id,
            diameter_m: diameter_of(&obj.mesh.positions),
            bounds: obj.mesh.bounds(),
        });
        self.categories.insert(id.to_string(), category);
        self.rigid_parts.insert(
            id.to_string(),
            RigidBox::from_metres(obj.rigid_center, obj.rigid_half_size),
        );
    }

    pub(super) fn write(&self, out: &Path) -> Result<(), SynthError> {
        bop::write_models_info(&bop::models_info_path(out), &self.infos)?;
        write_json(
            &out.join("models").join("categories.json"),
            &self.categories,
        )?;
        write_json(&crate::dataset::rigid_parts_path(out), &self.rigid_parts)
    }
}

/// Runs `job` on every view in parallel and reports progress as each finishes; the first
/// error is returned once all are done.
pub(super) fn for_each_view(
    views: &[ViewSpec],
    done: &AtomicUsize,
    total: usize,
    progress: Progress,
    job: impl Fn(&ViewSpec) -> Result<(), SynthError> + Sync,
) -> Result<(), SynthError> {
    let first_error = Mutex::new(None);
    views.par_iter().for_each(|view| {
        if let Err(e) = job(view) {
            if let Ok(mut slot) = first_error.lock() {
                slot.get_or_insert(e);
            }
        }
        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(n, total);
    });
    match first_error.into_inner().ok().flatten() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// A scene's `scene_camera.json` (every view through `camera`) and `scene_gt.json` (object
/// `obj_id` at `world_from_object`).
pub(super) fn write_scene_files(
    dir: &Path,
    views: &[ViewSpec],
    camera: &CameraConfig,
    obj_id: u32,
    world_from_object: &Pose,
) -> Result<(), SynthError> {
    write_scene_files_with(
        dir,
        views,
        camera,
        obj_id,
        world_from_object,
        &Default::default(),
    )
}

/// As [`write_scene_files`], with the object's joint states in every instance.
pub(super) fn write_scene_files_with(
    dir: &Path,
    views: &[ViewSpec],
    camera: &CameraConfig,
    obj_id: u32,
    world_from_object: &Pose,
    joint_states: &crate::articulated::JointStates,
) -> Result<(), SynthError> {
    let mut cams = BTreeMap::new();
    let mut gts = BTreeMap::new();
    for view in views {
        cams.insert(
            view.im_id,
            SceneCamera {
                cam_k: camera.intrinsics().to_cam_k(),
                depth_scale: camera.depth_scale,
                world_from_camera: Some(view.world_from_camera),
            },
        );
        gts.insert(
            view.im_id,
            vec![GtInstance {
                obj_id,
                camera_from_object: view.world_from_camera.inverse().compose(world_from_object),
                joint_states: joint_states.clone(),
            }],
        );
    }
    bop::write_scene_camera(&dir.join("scene_camera.json"), &cams)?;
    bop::write_scene_gt(&dir.join("scene_gt.json"), &gts)?;
    Ok(())
}

fn write_reference(out: &Path, cfg: &SynthConfig, obj_id: u32) -> Result<(), SynthError> {
    let dir = bop::reference_dir(out, obj_id);
    ensure_dir(&dir)?;
    if let Some(files) = assets::reference(obj_id) {
        for (name, bytes) in REFERENCE_FILES.iter().zip(files) {
            let path = dir.join(name);
            std::fs::write(&path, bytes).map_err(|e| io_err("write", &e, &path))?;
        }
        return Ok(());
    }
    write_reference_files(&dir, cfg, obj_id)
}

/// The files of a reference folder: the image and keypoint (docs/dataset.md), and partpose's
/// optional depth and camera, which let the built-in descriptor fix the metric scale and
/// leave the table out.
const REFERENCE_FILES: [&str; 4] = ["rgb.png", "keypoint.json", "depth.png", "camera.json"];

/// Depth scale of the reference depth (mm per unit), as in the captures.
const REFERENCE_DEPTH_SCALE: f32 = 0.1;

fn write_reference_files(dir: &Path, cfg: &SynthConfig, obj_id: u32) -> Result<(), SynthError> {
    let (img, kp) = render_reference(cfg, obj_id)?;
    write_reference_images(dir, cfg, &img, &kp)
}

/// The reference folder of a variant instance, rendered with `cfg.camera`.
pub(super) fn write_reference_view(
    out: &Path,
    cfg: &SynthConfig,
    object: &objects::DemoObject,
    seed: u64,
) -> Result<(), SynthError> {
    let dir = bop::reference_dir(out, object.obj_id);
    ensure_dir(&dir)?;
    let (img, kp) = render_reference_of(cfg, object, seed);
    write_reference_images(&dir, cfg, &img, &kp)
}

fn write_reference_images(
    dir: &Path,
    cfg: &SynthConfig,
    img: &ViewImages,
    kp: &Keypoint,
) -> Result<(), SynthError> {
    write_png(
        &dir.join("rgb.png"),
        &img.rgb,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )?;
    bop::write_keypoint(&dir.join("keypoint.json"), kp)?;
    let depth = crate::dataset::DepthImage {
        width: img.width,
        height: img.height,
        depth_m: img.depth_m.clone(),
    };
    bop::write_depth_png(&dir.join("depth.png"), &depth, REFERENCE_DEPTH_SCALE)?;
    let k = cfg.camera.intrinsics().to_cam_k();
    let camera = format!(
        "{{\"cam_K\": [{}], \"depth_scale\": {REFERENCE_DEPTH_SCALE}}}\n",
        k.iter()
            .map(|v| format!("{}", *v as f32))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let path = dir.join("camera.json");
    std::fs::write(&path, camera).map_err(|e| io_err("write", &e, &path))?;
    Ok(())
}

/// Regenerates the committed assets in a repository checkout: `objects/obj_XXXXXX.ply` (the
/// scanned meshes) and `reference_images/obj_XXXXXX/{rgb.png,keypoint.json}`.
pub fn write_assets(repo: &Path) -> Result<(), SynthError> {
    let cfg = SynthConfig::default();
    let objects_dir = repo.join("objects");
    ensure_dir(&objects_dir)?;
    for id in objects::DEMO_OBJECT_IDS {
        let obj = objects::scanned(id).ok_or(SynthError::UnknownObject { obj_id: id })?;
        write_ply(&objects_dir.join(format!("obj_{id:06}.ply")), &obj.mesh)?;
        let dir = repo.join("reference_images").join(format!("obj_{id:06}"));
        ensure_dir(&dir)?;
        write_reference_files(&dir, &cfg, id)?;
    }
    let mut categories = BTreeMap::new();
    for id in objects::DEMO_OBJECT_IDS {
        if let Some(c) = objects::category(id) {
            categories.insert(id.to_string(), c.name());
        }
    }
    write_json(&objects_dir.join("categories.json"), &categories)
}

mod assets {
    macro_rules! reference {
        ($id:literal) => {
            [
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/rgb.png"
                ))
                .as_slice(),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/keypoint.json"
                ))
                .as_slice(),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/depth.png"
                ))
                .as_slice(),
                include_bytes!(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/reference_images/obj_00000",
                    $id,
                    "/camera.json"
                ))
                .as_slice(),
            ]
        };
    }

    /// The committed reference files of a demo object (in the order of `REFERENCE_FILES`),
    /// embedded in the binary so `synth` works from any directory.
    pub fn reference(obj_id: u32) -> Option<[&'static [u8]; 4]> {
        Some(match obj_id {
            1 => reference!("1"),
            2 => reference!("2"),
            3 => reference!("3"),
            4 => reference!("4"),
            5 => reference!("5"),
            6 => reference!("6"),
            _ => return None,
        })
    }
}
