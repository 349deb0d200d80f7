//! The generalisation suite's data (`partpose synth --variants K --seed S`): K new instances
//! per category, each drawn from a parametric family with wide ranges ([`draw_variant`]), and
//! captures the demo lacks — several rest poses (every stable face, upside down, leaning on the
//! flexible part), same-category clutter, occluders, the flexible part across the rigid part,
//! several and coloured lights, dim and glossy scenes, three sensor models and three depth
//! scales in different scenes of one set, cameras 0.3–1.2 m away, and plain, tiled and
//! object-coloured tables.
//!
//! Protocol (docs/generalisation.md): seeds below 1000 are development data, seeds from 1000
//! up are for reporting only. Same seed, same bytes.
//!
//! Besides the BOP layout this writes `models/rigid_parts.json` (each instance's rigid-part
//! box in the mesh frame, mm), `models/variants.json` (every drawn parameter),
//! `models/formats/obj_XXXXXX.{ply,obj,glb}` (each mesh in all three formats; `models/` itself
//! holds one format per instance, in turn, so a run loads all three), per scene
//! `scene_variant.json` (sensor, depth scale, rest pose, lighting, table, clutter) and
//! `scene_gt_info.json` (BOP's visible fractions, plus the rigid part's).
//!
//! This module owns the set's configuration, its instances' record and the writing of a set;
//! `sensors` holds the three sensor models, `instances` draws the instances from the
//! parametric families, `scenes` the rest poses and each scene's capture conditions.

mod instances;
mod scenes;
mod sensors;

pub use instances::{draw_variant, variants};
pub use scenes::{plan, stable_faces, SceneVariant};
pub use sensors::SensorModel;

use super::capture::render_view_with;
use super::config::SynthConfig;
use super::objects::{self, Category, Deformation, DemoObject, Design, Rest, PART_RIGID};
use super::scene::SrgbEncoder;
use super::writer::{
    ensure_dir, for_each_view, write_json, write_reference_view, write_scene_files, write_view,
    ModelRecords,
};
use super::{Progress, SynthError, SynthSummary};
use crate::dataset::bop;
use crate::dataset::Split;
use crate::mesh::{write_glb, write_obj, write_ply, Mesh};
use scenes::make_variant_pattern;
use sensors::{hd720, kinect_wide, realsense};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicUsize;
use std::sync::Mutex;

/// First seed of the reporting range: nothing may be tuned on seeds from here up.
pub const FIRST_REPORTING_SEED: u64 = 1000;

/// The variant sets' numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VariantConfig {
    /// Instances per category.
    pub per_category: u32,
    pub train_patterns: u32,
    pub train_views: u32,
    pub test_patterns: u32,
    pub test_views: u32,
    /// Each scene takes one of these sensors and one of the depth scales.
    pub sensors: Vec<SensorModel>,
    pub depth_scales: Vec<f32>,
    /// Camera distance range (log-uniform) …
    pub distance_m: [f32; 2],
    /// … shortened so that the rigid part's longest side still spans this many pixels.
    pub min_part_px: f32,
    pub elevation_deg: [f32; 2],
    /// The aim point moves up to this fraction of the half image width off the rigid part.
    pub aim_offset: f32,
    /// Probability of leaning the rigid part on its flexible part.
    pub lean_prob: f32,
    /// Probability that a cable or strap crosses over its rigid part.
    pub crossing_prob: f32,
    /// Probability of an occluder standing next to the rigid part.
    pub occluder_prob: f32,
    /// Inclusive range of other instances of the same category in a scene.
    pub same_category_distractors: [u32; 2],
}

impl Default for VariantConfig {
    fn default() -> Self {
        VariantConfig {
            per_category: 10,
            train_patterns: 3,
            train_views: 6,
            test_patterns: 4,
            test_views: 6,
            sensors: vec![realsense(), hd720(), kinect_wide()],
            depth_scales: vec![0.1, 1.0, 0.05],
            distance_m: [0.3, 1.2],
            min_part_px: 28.0,
            elevation_deg: [25.0, 80.0],
            aim_offset: 0.3,
            lean_prob: 0.25,
            crossing_prob: 0.3,
            occluder_prob: 0.5,
            same_category_distractors: [1, 2],
        }
    }
}

impl VariantConfig {
    pub(super) fn validate(&self) -> Result<(), SynthError> {
        let bad = |field: &str, reason: &str| {
            Err(SynthError::Config {
                field: format!("variants.{field}"),
                reason: reason.to_string(),
            })
        };
        if self.per_category == 0 {
            return bad("per_category", "must be at least 1");
        }
        if self.sensors.is_empty() || self.depth_scales.is_empty() {
            return bad("sensors/depth_scales", "need at least one");
        }
        if self
            .depth_scales
            .iter()
            .any(|s| !(s.is_finite() && *s > 0.0))
        {
            return bad("depth_scales", "must be positive");
        }
        for (f, [lo, hi]) in [
            ("distance_m", self.distance_m),
            ("elevation_deg", self.elevation_deg),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
                return bad(f, "must be a range [low, high] with 0 < low < high");
            }
        }
        if self.train_views == 0 || self.test_views == 0 {
            return bad("train_views/test_views", "must be at least 1");
        }
        Ok(())
    }

    fn patterns(&self, split: Split) -> (u32, u32) {
        match split {
            Split::Train => (self.train_patterns, self.train_views),
            Split::Test => (self.test_patterns, self.test_views),
        }
    }
}

/// One drawn instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub obj_id: u32,
    pub category: Category,
    /// housing, pouch, buckle, clip, tag or carabiner.
    pub family: String,
    pub design: Design,
    /// Cable or strap: the largest initial turn (rad) and curvature (1/m) of its random
    /// shapes; a stiff strap has small ones.
    pub line_limits: Option<[f32; 2]>,
    /// The format of `models/obj_XXXXXX.*`: ply, obj or glb.
    pub format: String,
}

/// Categories in id order: instance ids are `category_index · K + k + 1`.
pub const CATEGORIES: [Category; 3] = [
    Category::CableAttached,
    Category::PouchDrink,
    Category::StringLike,
];

const FORMATS: [&str; 3] = ["ply", "obj", "glb"];
impl Variant {
    pub fn scanned(&self) -> DemoObject {
        objects::build_design(
            self.obj_id,
            &self.design,
            &Deformation::scanned(self.category),
            &Rest::SCANNED,
        )
    }
}
/// `px_count_all`, `px_count_visib`, `visib_fract` of the whole object (BOP), and the same
/// for the rigid part.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Visibility {
    pub px_count_all: usize,
    pub px_count_visib: usize,
    pub visib_fract: f32,
    pub rigid_px_count_all: usize,
    pub rigid_px_count_visib: usize,
    pub rigid_visib_fract: f32,
}

fn write_mesh_as(dir: &Path, obj_id: u32, format: &str, mesh: &Mesh) -> Result<(), SynthError> {
    let path = dir.join(format!("obj_{obj_id:06}.{format}"));
    match format {
        "obj" => write_obj(&path, mesh)?,
        "glb" => write_glb(&path, mesh)?,
        _ => write_ply(&path, mesh)?,
    }
    Ok(())
}

/// Writes a variant set into `out` (BOP layout plus the records above).
pub fn synthesize_variants(
    out: &Path,
    cfg: &SynthConfig,
    vc: &VariantConfig,
    progress: Progress,
) -> Result<SynthSummary, SynthError> {
    vc.validate()?;
    let set = variants(cfg.seed, vc.per_category);
    let models = out.join("models");
    let formats = models.join("formats");
    ensure_dir(&formats)?;
    write_json(&out.join("synth_config.json"), cfg)?;
    let mut records = ModelRecords::default();
    for v in &set {
        let obj = v.scanned();
        for f in FORMATS {
            write_mesh_as(&formats, v.obj_id, f, &obj.mesh)?;
        }
        write_mesh_as(&models, v.obj_id, &v.format, &obj.mesh)?;
        records.add(&obj);
        let reference_cfg = SynthConfig {
            camera: realsense().camera,
            ..cfg.clone()
        };
        write_reference_view(out, &reference_cfg, &obj, cfg.seed)?;
    }
    records.write(out)?;
    write_json(&models.join("variants.json"), &set)?;

    let per_object =
        (vc.train_patterns * vc.train_views + vc.test_patterns * vc.test_views) as usize;
    let total = set.len() * per_object;
    let done = AtomicUsize::new(0);
    let encoder = SrgbEncoder::new();
    let mut scenes = 0;
    for split in [Split::Train, Split::Test] {
        let (patterns, _) = vc.patterns(split);
        for v in &set {
            for pattern in 0..patterns {
                let pat = make_variant_pattern(cfg, vc, v, split, pattern);
                let dir = bop::scene_dir(out, split, super::scene_id(v.obj_id, patterns, pattern));
                for sub in ["rgb", "depth", "mask_visib", "mask_rigid"] {
                    ensure_dir(&dir.join(sub))?;
                }
                let visibility = Mutex::new(BTreeMap::new());
                for_each_view(&pat.views, &done, total, progress, |view| {
                    let mut img = render_view_with(
                        cfg,
                        &pat.sensor.camera,
                        &pat.sensor.depth_noise,
                        &pat.sensor.rgb_noise,
                        &pat.scene,
                        view,
                        &encoder,
                    );
                    // A 16-bit depth PNG at this scale cannot hold farther readings: the
                    // sensor reports none there.
                    let max_m = 65535.0 * pat.sensor.camera.depth_scale / 1000.0;
                    for d in &mut img.depth_m {
                        if *d > max_m {
                            *d = 0.0;
                        }
                    }
                    let alone = pat
                        .scene
                        .object_labels(&pat.sensor.camera.intrinsics(), &view.world_from_camera);
                    let all = alone.iter().filter(|&&l| l != 0).count();
                    let rigid_all = alone.iter().filter(|&&l| l == PART_RIGID).count();
                    let vis = img.mask_visib.iter().filter(|&&m| m > 0).count();
                    let rigid_vis = img.mask_rigid.iter().filter(|&&m| m > 0).count();
                    let frac = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f32 / b as f32 };
                    if let Ok(mut m) = visibility.lock() {
                        m.insert(
                            view.im_id,
                            vec![Visibility {
                                px_count_all: all,
                                px_count_visib: vis,
                                visib_fract: frac(vis, all),
                                rigid_px_count_all: rigid_all,
                                rigid_px_count_visib: rigid_vis,
                                rigid_visib_fract: frac(rigid_vis, rigid_all),
                            }],
                        );
                    }
                    write_view(&dir, view.im_id, &img, pat.sensor.camera.depth_scale)
                })?;
                write_scene_files(
                    &dir,
                    &pat.views,
                    &pat.sensor.camera,
                    v.obj_id,
                    &pat.world_from_object,
                )?;
                let vis = visibility.into_inner().unwrap_or_default();
                write_json(&dir.join("scene_gt_info.json"), &vis)?;
                write_json(&dir.join("scene_variant.json"), &pat.record)?;
                scenes += 1;
            }
        }
    }
    Ok(SynthSummary {
        objects: set.len(),
        scenes,
        images: done.into_inner(),
    })
}
