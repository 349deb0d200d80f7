//! Grasp poses by the PartPose paper's picking rule (IV-C), and the picking-success proxy the
//! evaluation reports in place of real grasp attempts.
//!
//! The rigid part is the mesh inside the ROI sphere; its model-frame bounding box gives the
//! grasp point (the box centre) and the closing direction: across the shortest box axis, or
//! across the second-shortest where the shortest is below the gripper's minimum opening (a flat
//! tag is gripped across its width, fingers along its thickness). The fingers approach along the
//! shorter of the two remaining axes (so they lie parallel to the shortest or second-shortest
//! axis, as in the paper), from the camera's side.
//! `world_from_gripper = world_from_camera · camera_from_object · object_from_gripper`.
//!
//! Gripper frame: x = closing direction, z = approach (from the gripper into the object),
//! y = z × x; origin at the grasp point. Owns no pose estimation and no I/O beyond reading the
//! ROI a results CSV was made with.

use crate::dataset::Dataset;
use crate::geometry::Pose;
use crate::mesh::Bounds;
use crate::roi::{RoiFile, RoiParams, RoiSpec};
use glam::{Mat3, Vec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum GraspError {
    #[error("no mesh vertex of object {obj_id} lies inside the ROI sphere ({source_name})")]
    EmptyRigidPart { obj_id: u32, source_name: String },
    /// `--roi rigid-box` / `demo-rigid` without the object's entry in the dataset's
    /// `models/rigid_parts.json`; `reason` names the file and the object.
    #[error("--roi rigid-box: {reason}")]
    NoRigidRecord { obj_id: u32, reason: String },
    #[error(transparent)]
    Roi(#[from] crate::roi::RoiError),
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
}

/// The gripper: a two-finger parallel gripper (defaults: ROBOTIS RH-P12-RN's 106 mm stroke).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GraspConfig {
    /// A rigid part thinner than this along its shortest axis is gripped across its
    /// second-shortest axis instead.
    pub min_opening_m: f32,
    /// The widest the fingers open; a grasp needing more is reported as not fitting.
    pub max_opening_m: f32,
    /// Added to the part's width for the commanded opening (each side gets half).
    pub clearance_m: f32,
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            min_opening_m: 0.015,
            max_opening_m: 0.106,
            clearance_m: 0.010,
        }
    }
}

/// The picking-success proxy: the grasp planned from the estimated pose, applied to the true
/// pose, must put its centre inside the rigid part's box shrunk by `margin_fraction` of each
/// extent on every side, and close within `max_closing_angle_rad` of the true closing axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PickingConfig {
    pub margin_fraction: f32,
    pub max_closing_angle_rad: f32,
}

impl Default for PickingConfig {
    fn default() -> Self {
        Self {
            margin_fraction: 0.25,
            max_closing_angle_rad: 15f32.to_radians(),
        }
    }
}

/// An object's rigid part: the ROI sphere (model frame) and the box of the mesh inside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigidPart {
    pub obj_id: u32,
    pub roi_centre: Vec3,
    pub roi_diameter_m: f32,
    pub bounds: Bounds,
    /// Where the ROI came from, for the report.
    pub source: String,
}

/// The ROI the results CSV was made with: `<stem>.config.json` beside it (written by
/// `partpose estimate`), `rois.<obj_id>.roi`.
pub fn roi_from_results_config(csv: &Path, obj_id: u32) -> Option<(RoiParams, String)> {
    let path = csv.with_extension("config.json");
    let text = std::fs::read_to_string(&path).ok()?;
    let json: serde_json::Value = serde_json::from_str(&text).ok()?;
    let entry = json.get("rois")?.get(obj_id.to_string())?;
    let roi: RoiParams = serde_json::from_value(entry.get("roi")?.clone()).ok()?;
    let source = entry
        .get("source")
        .and_then(|s| s.as_str())
        .unwrap_or("?")
        .to_string();
    Some((roi, format!("{} (as used for {})", source, csv.display())))
}

/// The model-frame box of the vertices within the sphere; `None` when none are.
pub fn rigid_box(positions: &[Vec3], centre: Vec3, diameter_m: f32) -> Option<Bounds> {
    // A hair of slack: the whole-box ROI's sphere passes exactly through the box corners.
    let r2 = (0.5 * diameter_m).powi(2) * (1.0 + 1e-5);
    let (lo, hi) = positions
        .iter()
        .filter(|p| p.distance_squared(centre) <= r2)
        .fold(None, |acc: Option<(Vec3, Vec3)>, p| match acc {
            None => Some((*p, *p)),
            Some((l, h)) => Some((l.min(*p), h.max(*p))),
        })?;
    Some(Bounds {
        min: lo,
        size: hi - lo,
    })
}

/// Resolves an object's rigid part: `spec` first (a file for another object falls through),
/// then the ROI recorded beside the first of `results_csvs` that names the object, then the
/// whole bounding box.
pub fn rigid_part(
    ds: &Dataset,
    positions: &[Vec3],
    obj_id: u32,
    spec: Option<&RoiSpec>,
    results_csvs: &[PathBuf],
) -> Result<RigidPart, GraspError> {
    let bounds = ds.model(obj_id)?.bounds;
    let mut chosen: Option<(RoiParams, String)> = None;
    match spec {
        Some(RoiSpec::RigidBox) => {
            let (centre, half) = crate::dataset::rigid_box(&ds.root, obj_id)
                .map_err(|reason| GraspError::NoRigidRecord { obj_id, reason })?;
            let b = Bounds {
                min: centre - half,
                size: 2.0 * half,
            };
            return Ok(RigidPart {
                obj_id,
                roi_centre: centre,
                roi_diameter_m: 2.0 * half.length(),
                bounds: b,
                source: "the rigid-part box of the dataset's record (models/rigid_parts.json)"
                    .into(),
            });
        }
        // A roi.json learned for another object falls through to the ROI the results were
        // estimated with (which says which part the estimate compared).
        Some(RoiSpec::File(path)) if RoiFile::read(path)?.obj_id != obj_id => {}
        Some(spec) => {
            // The ROI only describes which part an estimate compared, so a roi.json learned on
            // another mesh is taken as named (its source says so), as `--force-roi` would.
            chosen = spec
                .resolve(ds, obj_id, true)?
                .map(|choice| (choice.roi, choice.source));
        }
        None => {}
    }
    if chosen.is_none() {
        chosen = results_csvs
            .iter()
            .find_map(|csv| roi_from_results_config(csv, obj_id));
    }
    let (roi, source) = chosen.unwrap_or((
        RoiParams::WHOLE_BOX,
        "the whole bounding box (no ROI given)".into(),
    ));
    let centre = roi.centre(&bounds);
    let diameter = roi.diameter(&bounds);
    let part =
        rigid_box(positions, centre, diameter).ok_or_else(|| GraspError::EmptyRigidPart {
            obj_id,
            source_name: source.clone(),
        })?;
    Ok(RigidPart {
        obj_id,
        roi_centre: centre,
        roi_diameter_m: diameter,
        bounds: part,
        source,
    })
}

/// The grasp planned once per object in its model frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectGrasp {
    pub obj_id: u32,
    /// Approach sign not yet chosen (+ box axis); see [`grasp_for_estimate`].
    pub object_from_gripper: Pose,
    /// Model axis index (0 = x, 1 = y, 2 = z) the fingers close along / approach along.
    pub closing_axis: usize,
    pub approach_axis: usize,
    /// The part's extent across the fingers plus clearance.
    pub opening_m: f32,
    /// Whether that opening is within the gripper's stroke.
    pub fits: bool,
    pub rigid: Bounds,
}

/// The paper's rule on a rigid part's box.
pub fn plan_grasp(obj_id: u32, rigid: &Bounds, cfg: &GraspConfig) -> ObjectGrasp {
    let size = rigid.size;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| size[a].total_cmp(&size[b]).then(a.cmp(&b)));
    let (closing, approach) = if size[order[0]] < cfg.min_opening_m {
        (order[1], order[0])
    } else {
        (order[0], order[1])
    };
    let x = Vec3::AXES[closing];
    let z = Vec3::AXES[approach];
    let y = z.cross(x);
    let opening = size[closing] + cfg.clearance_m;
    ObjectGrasp {
        obj_id,
        object_from_gripper: Pose::new(Mat3::from_cols(x, y, z), rigid.center()),
        closing_axis: closing,
        approach_axis: approach,
        opening_m: opening,
        fits: opening <= cfg.max_opening_m,
        rigid: *rigid,
    }
}

/// One grasp for one estimate, in the frames a robot needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    pub object_from_gripper: Pose,
    pub camera_from_gripper: Pose,
    pub world_from_gripper: Pose,
}

/// Places the object's grasp at an estimated pose, turning it half a turn about its closing
/// axis where needed so that the fingers approach from the camera's side (a parallel gripper
/// is the same grasp either way round).
pub fn grasp_for_estimate(
    grasp: &ObjectGrasp,
    camera_from_object: &Pose,
    world_from_camera: &Pose,
) -> Grasp {
    let mut object_from_gripper = grasp.object_from_gripper;
    let approach_camera = camera_from_object.transform_vector(object_from_gripper.rotation.z_axis);
    if approach_camera.z < 0.0 {
        let r = object_from_gripper.rotation;
        object_from_gripper.rotation = Mat3::from_cols(r.x_axis, -r.y_axis, -r.z_axis);
    }
    let camera_from_gripper = camera_from_object.compose(&object_from_gripper);
    Grasp {
        object_from_gripper,
        camera_from_gripper,
        world_from_gripper: world_from_camera.compose(&camera_from_gripper),
    }
}

/// The proxy's verdict: the estimated-pose grasp, seen in the true object frame, has its centre
/// inside the shrunk rigid box and its closing axis near the planned one (either sign).
pub fn picking_proxy(grasp: &ObjectGrasp, est: &Pose, gt: &Pose, cfg: &PickingConfig) -> bool {
    let true_from_gripper = gt
        .inverse()
        .compose(&est.compose(&grasp.object_from_gripper));
    let c = true_from_gripper.translation;
    let keep = (1.0 - 2.0 * cfg.margin_fraction).max(0.0);
    let half = grasp.rigid.size * 0.5 * keep;
    let inside = (c - grasp.rigid.center()).abs().cmple(half).all();
    let planned = grasp.object_from_gripper.rotation.x_axis;
    let got = true_from_gripper.rotation.x_axis;
    let angle = planned.dot(got).abs().min(1.0).acos();
    inside && angle <= cfg.max_closing_angle_rad
}

/// A pose as a row-major 4×4 with the translation in millimetres (the BOP unit on disk).
pub fn mat4_mm(p: &Pose) -> [[f64; 4]; 4] {
    let (r, t) = p.to_bop();
    [
        [r[0], r[1], r[2], t[0]],
        [r[3], r[4], r[5], t[1]],
        [r[6], r[7], r[8], t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// One estimate's grasp as written to grasps.json (4×4 row-major, translation in mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspRecord {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    pub score: f32,
    pub world_from_gripper: [[f64; 4]; 4],
    pub camera_from_gripper: [[f64; 4]; 4],
    pub object_from_gripper: [[f64; 4]; 4],
    pub opening_mm: f32,
    pub fits_gripper: bool,
    pub closing_axis: String,
    pub approach_axis: String,
    /// `world` when scene_camera.json gives the camera pose, else `camera` (world = camera).
    pub frame: String,
}

/// An object's rigid part and the grasp planned on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectPlan {
    pub rigid_part: RigidPart,
    pub grasp: ObjectGrasp,
}

/// grasps.json: the settings, each object's rigid part and grasp, and one grasp per estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspFile {
    pub config: GraspConfig,
    pub objects: std::collections::BTreeMap<u32, ObjectPlan>,
    pub grasps: Vec<GraspRecord>,
}

fn axis_label(i: usize) -> String {
    ["x", "y", "z"].get(i).copied().unwrap_or("?").to_string()
}

/// Plans every estimate's grasp. `csv` is the results file the estimates came from (its
/// `.config.json` supplies the ROI when `spec` does not).
pub fn grasps_for_estimates(
    ds: &Dataset,
    split: crate::dataset::Split,
    estimates: &[crate::dataset::Estimate],
    spec: Option<&RoiSpec>,
    csv: Option<&Path>,
    cfg: &GraspConfig,
) -> Result<GraspFile, GraspError> {
    let mut objects = std::collections::BTreeMap::new();
    let mut grasps = Vec::with_capacity(estimates.len());
    for e in estimates {
        if let std::collections::btree_map::Entry::Vacant(slot) = objects.entry(e.obj_id) {
            let mesh = ds.load_mesh(e.obj_id)?;
            let csvs: Vec<PathBuf> = csv.map(Path::to_path_buf).into_iter().collect();
            let part = rigid_part(ds, &mesh.positions, e.obj_id, spec, &csvs)?;
            let grasp = plan_grasp(e.obj_id, &part.bounds, cfg);
            slot.insert(ObjectPlan {
                rigid_part: part,
                grasp,
            });
        }
        let g = &objects[&e.obj_id].grasp;
        let id = crate::dataset::ImageId {
            split,
            scene_id: e.scene_id,
            im_id: e.im_id,
        };
        let world_from_camera = ds.camera(id).ok().and_then(|c| c.world_from_camera);
        let grasp = grasp_for_estimate(
            g,
            &e.camera_from_object,
            &world_from_camera.unwrap_or(Pose::IDENTITY),
        );
        grasps.push(GraspRecord {
            scene_id: e.scene_id,
            im_id: e.im_id,
            obj_id: e.obj_id,
            score: e.score,
            world_from_gripper: mat4_mm(&grasp.world_from_gripper),
            camera_from_gripper: mat4_mm(&grasp.camera_from_gripper),
            object_from_gripper: mat4_mm(&grasp.object_from_gripper),
            opening_mm: g.opening_m * 1000.0,
            fits_gripper: g.fits,
            closing_axis: axis_label(g.closing_axis),
            approach_axis: axis_label(g.approach_axis),
            frame: if world_from_camera.is_some() {
                "world"
            } else {
                "camera"
            }
            .into(),
        });
    }
    Ok(GraspFile {
        config: cfg.clone(),
        objects,
        grasps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation_from_axis_angle;

    fn slab() -> Bounds {
        // 100 × 60 × 40 mm, centred at (10, 0, 5) mm.
        Bounds {
            min: Vec3::new(-0.04, -0.03, -0.015),
            size: Vec3::new(0.10, 0.06, 0.04),
        }
    }

    #[test]
    fn closes_across_the_shortest_axis_or_the_second_when_too_thin() {
        let g = plan_grasp(1, &slab(), &GraspConfig::default());
        assert_eq!((g.closing_axis, g.approach_axis), (2, 1));
        assert!((g.opening_m - 0.05).abs() < 1e-6);
        assert!(g.fits);
        assert!(
            g.object_from_gripper
                .translation
                .distance(Vec3::new(0.01, 0.0, 0.005))
                < 1e-7
        );
        let thin = GraspConfig {
            min_opening_m: 0.045,
            ..Default::default()
        };
        let g = plan_grasp(1, &slab(), &thin);
        assert_eq!((g.closing_axis, g.approach_axis), (1, 2));
        assert!((crate::geometry::rotation_defect(&g.object_from_gripper.rotation)) < 1e-6);
    }

    #[test]
    fn proxy_accepts_the_true_pose_and_rejects_a_shift_or_a_turn() {
        let g = plan_grasp(1, &slab(), &GraspConfig::default());
        let cfg = PickingConfig::default();
        let gt = Pose::new(
            rotation_from_axis_angle(Vec3::Y, 0.4),
            Vec3::new(0.0, 0.0, 0.3),
        );
        assert!(picking_proxy(&g, &gt, &gt, &cfg));
        // 26 mm along x leaves the inner half of the 100 mm box (±25 mm).
        let shifted = Pose::new(gt.rotation, gt.translation + gt.rotation * Vec3::X * 0.026);
        assert!(!picking_proxy(&g, &shifted, &gt, &cfg));
        // A half turn about the closing axis is the same grasp; 30° about the approach is not.
        let flip = gt.compose(&Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::PI),
            Vec3::new(0.02, 0.0, 0.005),
        ));
        assert!(picking_proxy(&g, &flip, &gt, &cfg));
        let turned = Pose::new(
            gt.rotation * rotation_from_axis_angle(Vec3::Y, 0.52),
            gt.translation,
        );
        assert!(!picking_proxy(&g, &turned, &gt, &cfg));
    }
}
