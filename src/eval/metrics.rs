//! Per-instance pose metrics and their aggregates: the paper's translation / rotation errors and
//! success, the NOCS family's (rotation°, translation cm) thresholds and box IoU, and the
//! symmetry-aware point metrics (ADD-S for every object, BOP's MSSD where models_info.json lists
//! symmetries).

use super::iou::pose_box_iou;
use super::EvalConfig;
use crate::dataset::{Estimate, GtInstance};
use crate::geometry::{rotation_error_rad, Pose};
use crate::mesh::Bounds;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// What the metrics need of one object: its model points, box, diameter and symmetries.
#[derive(Debug, Clone)]
pub struct ObjectGeometry {
    pub obj_id: u32,
    /// Model vertices used by ADD/ADD-S/MSSD (metres, a deterministic subsample).
    pub points: Vec<Vec3>,
    pub bounds: Bounds,
    pub diameter_m: f32,
    /// BOP symmetry transforms (identity first); only the identity when none are listed.
    pub symmetries: Vec<Pose>,
}

impl ObjectGeometry {
    pub fn is_symmetric(&self) -> bool {
        self.symmetries.len() > 1
    }
}

/// Every `stride`-th vertex so that at most `max_points` remain (deterministic).
pub fn subsample(points: &[Vec3], max_points: usize) -> Vec<Vec3> {
    let stride = points.len().div_ceil(max_points.max(1)).max(1);
    points.iter().step_by(stride).copied().collect()
}

/// BOP's symmetry transforms from one models_info entry (`symmetries_discrete`: 4×4 row-major
/// with translation in mm; `symmetries_continuous`: `{axis, offset mm}`, discretised into
/// `continuous_steps` rotations). The identity is always first.
pub fn symmetries_from_json(
    entry: &serde_json::Value,
    continuous_steps: usize,
) -> Result<Vec<Pose>, String> {
    let mut discrete = vec![Pose::IDENTITY];
    if let Some(list) = entry.get("symmetries_discrete") {
        let list = list
            .as_array()
            .ok_or("symmetries_discrete: expected a list of 16-number matrices")?;
        for (i, m) in list.iter().enumerate() {
            let v: Vec<f64> = m
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default();
            if v.len() != 16 {
                return Err(format!(
                    "symmetries_discrete[{i}]: expected 16 numbers, got {}",
                    v.len()
                ));
            }
            let r = [v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]];
            discrete.push(Pose::from_bop(&r, &[v[3], v[7], v[11]]));
        }
    }
    let mut continuous: Vec<Pose> = vec![Pose::IDENTITY];
    if let Some(list) = entry.get("symmetries_continuous") {
        let list = list
            .as_array()
            .ok_or("symmetries_continuous: expected a list of {axis, offset}")?;
        for (i, s) in list.iter().enumerate() {
            let vec3 = |name: &str| -> Result<Vec3, String> {
                let v: Vec<f32> = s
                    .get(name)
                    .and_then(|a| a.as_array())
                    .map(|a| {
                        a.iter()
                            .filter_map(|x| x.as_f64())
                            .map(|x| x as f32)
                            .collect()
                    })
                    .unwrap_or_default();
                match v[..] {
                    [x, y, z] => Ok(Vec3::new(x, y, z)),
                    _ => Err(format!(
                        "symmetries_continuous[{i}].{name}: expected 3 numbers"
                    )),
                }
            };
            let axis = vec3("axis")?
                .try_normalize()
                .ok_or(format!("symmetries_continuous[{i}].axis: zero vector"))?;
            let offset = vec3("offset").unwrap_or(Vec3::ZERO) / 1000.0;
            let steps = continuous_steps.max(1);
            let mut next = Vec::new();
            for base in &continuous {
                for k in 0..steps {
                    let angle = std::f32::consts::TAU * k as f32 / steps as f32;
                    let r = crate::geometry::rotation_from_axis_angle(axis, angle);
                    // Rotation about the axis through `offset`.
                    let about = Pose::new(r, offset - r * offset);
                    next.push(about.compose(base));
                }
            }
            continuous = next;
        }
    }
    let mut out = Vec::with_capacity(discrete.len() * continuous.len());
    for c in &continuous {
        for d in &discrete {
            out.push(c.compose(d));
        }
    }
    Ok(out)
}

/// ADD: mean distance of corresponding model points (metres).
pub fn add(points: &[Vec3], est: &Pose, gt: &Pose) -> f32 {
    if points.is_empty() {
        return 0.0;
    }
    let sum: f32 = points
        .iter()
        .map(|p| est.transform_point(*p).distance(gt.transform_point(*p)))
        .sum();
    sum / points.len() as f32
}

/// ADD-S: mean distance from each estimated point to the closest true point (metres).
pub fn add_s(points: &[Vec3], est: &Pose, gt: &Pose) -> f32 {
    if points.is_empty() {
        return 0.0;
    }
    let truth: Vec<Vec3> = points.iter().map(|p| gt.transform_point(*p)).collect();
    let sum: f32 = points
        .iter()
        .map(|p| {
            let e = est.transform_point(*p);
            truth
                .iter()
                .map(|t| t.distance_squared(e))
                .fold(f32::INFINITY, f32::min)
                .sqrt()
        })
        .sum();
    sum / points.len() as f32
}

/// BOP's MSSD: min over symmetries S of the max over points of |est·x − gt·S·x| (metres).
pub fn mssd(points: &[Vec3], symmetries: &[Pose], est: &Pose, gt: &Pose) -> f32 {
    symmetries
        .iter()
        .map(|s| {
            let gs = gt.compose(s);
            points
                .iter()
                .map(|p| est.transform_point(*p).distance(gs.transform_point(*p)))
                .fold(0.0, f32::max)
        })
        .fold(f32::INFINITY, f32::min)
}

/// The evaluation of one ground-truth instance against the method's matched estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceEval {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    /// Index of the instance in the image's scene_gt list.
    pub gt_index: usize,
    pub gt: Pose,
    /// `None`: no estimate (counted as a failure everywhere).
    pub est: Option<Pose>,
    pub score: Option<f32>,
    pub te_m: Option<f32>,
    pub re_rad: Option<f32>,
    pub success_t: bool,
    pub success_r: bool,
    pub success: bool,
    /// One flag per [`EvalConfig::nocs`] threshold.
    pub nocs: Vec<bool>,
    pub iou: Option<f32>,
    pub add_m: Option<f32>,
    pub add_s_m: Option<f32>,
    /// Only for objects with symmetries listed.
    pub mssd_m: Option<f32>,
    /// The picking proxy; `None` when no grasp could be planned for the object.
    pub picking: Option<bool>,
}

/// Evaluates one estimate (or its absence) against one ground-truth instance.
pub fn evaluate_instance(
    gt: &GtInstance,
    ids: (u32, u32, usize),
    est: Option<&Estimate>,
    geometry: &ObjectGeometry,
    cfg: &EvalConfig,
) -> InstanceEval {
    let (scene_id, im_id, gt_index) = ids;
    let g = gt.camera_from_object;
    let mut out = InstanceEval {
        scene_id,
        im_id,
        obj_id: gt.obj_id,
        gt_index,
        gt: g,
        est: None,
        score: None,
        te_m: None,
        re_rad: None,
        success_t: false,
        success_r: false,
        success: false,
        nocs: vec![false; cfg.nocs.len()],
        iou: None,
        add_m: None,
        add_s_m: None,
        mssd_m: None,
        picking: None,
    };
    let Some(e) = est else {
        return out;
    };
    let p = e.camera_from_object;
    let te = (p.translation - g.translation).length();
    let re = rotation_error_rad(&p.rotation, &g.rotation);
    out.est = Some(p);
    out.score = Some(e.score);
    out.te_m = Some(te);
    out.re_rad = Some(re);
    out.success_t = te <= cfg.success_t_m;
    out.success_r = re <= cfg.success_r_rad;
    out.success = out.success_t && out.success_r;
    out.nocs = cfg
        .nocs
        .iter()
        .map(|n| re <= n.rot_deg.to_radians() && te <= n.t_cm / 100.0)
        .collect();
    out.iou = Some(pose_box_iou(&geometry.bounds, &p, &g) as f32);
    out.add_m = Some(add(&geometry.points, &p, &g));
    out.add_s_m = Some(add_s(&geometry.points, &p, &g));
    if geometry.is_symmetric() {
        out.mssd_m = Some(mssd(&geometry.points, &geometry.symmetries, &p, &g));
    }
    out
}

/// Matches a method's estimates to the ground truth of one image: per object, the estimates
/// sorted by score (highest first) take the nearest unmatched instance of that object in turn,
/// so with one instance per object the highest-scoring estimate is the one evaluated.
/// Returns, per gt index, the matched estimate.
pub fn match_image<'a>(
    gts: &[GtInstance],
    estimates: &[&'a Estimate],
) -> Vec<Option<&'a Estimate>> {
    let mut out: Vec<Option<&Estimate>> = vec![None; gts.len()];
    let mut by_obj: BTreeMap<u32, Vec<&Estimate>> = BTreeMap::new();
    for e in estimates {
        by_obj.entry(e.obj_id).or_default().push(e);
    }
    for (obj, mut list) in by_obj {
        list.sort_by(|a, b| b.score.total_cmp(&a.score));
        for e in list {
            let best = gts
                .iter()
                .enumerate()
                .filter(|(i, g)| g.obj_id == obj && out[*i].is_none())
                .min_by(|(_, a), (_, b)| {
                    let da = (a.camera_from_object.translation - e.camera_from_object.translation)
                        .length();
                    let db = (b.camera_from_object.translation - e.camera_from_object.translation)
                        .length();
                    da.total_cmp(&db)
                })
                .map(|(i, _)| i);
            match best {
                Some(i) => out[i] = Some(e),
                None => break,
            }
        }
    }
    out
}

/// Mean and population standard deviation; `None` for an empty list.
pub fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// The aggregate `M` of summary.json over a set of ground-truth instances. Rates are fractions
/// of `n` (the number of instances; a missing estimate is a failure); error statistics are over
/// the `estimated` instances only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub n: usize,
    pub estimated: usize,
    pub success_t: f64,
    pub success_r: f64,
    pub success: f64,
    pub te_mm_mean: Option<f64>,
    pub te_mm_std: Option<f64>,
    pub re_rad_mean: Option<f64>,
    pub re_rad_std: Option<f64>,
    /// Fraction within each NOCS (rotation, translation) threshold, by name ("5deg2cm", …).
    pub nocs: BTreeMap<String, f64>,
    pub iou25: f64,
    pub iou50: f64,
    /// Fraction with ADD below `add_fraction · diameter`, and with ADD-S below it.
    pub add: f64,
    pub add_s: f64,
    pub add_s_mm_mean: Option<f64>,
    /// BOP's average recall of MSSD over thresholds 0.05…0.5 · diameter; `None` when no
    /// instance's object lists symmetries.
    pub mssd_ar: Option<f64>,
    pub mssd_mm_mean: Option<f64>,
    /// Picking-proxy success rate over the instances with a planned grasp.
    pub picking: Option<f64>,
    pub picking_n: usize,
}

impl Metrics {
    pub fn from_instances(
        instances: &[&InstanceEval],
        diameters: &BTreeMap<u32, f32>,
        symmetric: &BTreeSet<u32>,
        cfg: &EvalConfig,
    ) -> Metrics {
        let n = instances.len();
        let rate = |f: &dyn Fn(&InstanceEval) -> bool| {
            if n == 0 {
                0.0
            } else {
                instances.iter().filter(|i| f(i)).count() as f64 / n as f64
            }
        };
        let te: Vec<f64> = instances
            .iter()
            .filter_map(|i| i.te_m)
            .map(|t| t as f64 * 1000.0)
            .collect();
        let re: Vec<f64> = instances
            .iter()
            .filter_map(|i| i.re_rad)
            .map(|r| r as f64)
            .collect();
        let (te_mean, te_std) = mean_std(&te).unzip();
        let (re_mean, re_std) = mean_std(&re).unzip();
        let nocs = cfg
            .nocs
            .iter()
            .enumerate()
            .map(|(k, t)| (t.name(), rate(&|i| i.nocs.get(k).copied().unwrap_or(false))))
            .collect();
        let diameter = |i: &InstanceEval| diameters.get(&i.obj_id).copied().unwrap_or(0.0);
        let add_frac = cfg.add_fraction_of_diameter;
        // MSSD applies to the objects with listed symmetries; their instances without an
        // estimate count as misses.
        let mssd_pool: Vec<&&InstanceEval> = instances
            .iter()
            .filter(|i| symmetric.contains(&i.obj_id))
            .collect();
        let mssd_ar = (!mssd_pool.is_empty()).then(|| {
            let thresholds: Vec<f32> = (1..=10).map(|k| 0.05 * k as f32).collect();
            let hits: usize = mssd_pool
                .iter()
                .map(|i| match i.mssd_m {
                    Some(m) => thresholds.iter().filter(|&&t| m < t * diameter(i)).count(),
                    None => 0,
                })
                .sum();
            hits as f64 / (mssd_pool.len() * thresholds.len()) as f64
        });
        let mssd_mm: Vec<f64> = instances
            .iter()
            .filter_map(|i| i.mssd_m)
            .map(|m| m as f64 * 1000.0)
            .collect();
        let adds_mm: Vec<f64> = instances
            .iter()
            .filter_map(|i| i.add_s_m)
            .map(|m| m as f64 * 1000.0)
            .collect();
        let picked: Vec<bool> = instances.iter().filter_map(|i| i.picking).collect();
        Metrics {
            n,
            estimated: te.len(),
            success_t: rate(&|i| i.success_t),
            success_r: rate(&|i| i.success_r),
            success: rate(&|i| i.success),
            te_mm_mean: te_mean,
            te_mm_std: te_std,
            re_rad_mean: re_mean,
            re_rad_std: re_std,
            nocs,
            iou25: rate(&|i| i.iou.is_some_and(|v| v >= 0.25)),
            iou50: rate(&|i| i.iou.is_some_and(|v| v >= 0.5)),
            add: rate(&|i| i.add_m.is_some_and(|v| v < add_frac * diameter(i))),
            add_s: rate(&|i| i.add_s_m.is_some_and(|v| v < add_frac * diameter(i))),
            add_s_mm_mean: mean_std(&adds_mm).map(|m| m.0),
            mssd_ar,
            mssd_mm_mean: mean_std(&mssd_mm).map(|m| m.0),
            picking: (!picked.is_empty())
                .then(|| picked.iter().filter(|p| **p).count() as f64 / picked.len() as f64),
            picking_n: picked.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation_from_axis_angle;
    use glam::Mat3;

    #[test]
    fn bop_symmetries_parse_and_make_a_cylinder_flip_free() {
        let entry = serde_json::json!({
            "symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 20, 0, 0, 0, 1]],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
        });
        let s = symmetries_from_json(&entry, 4).unwrap();
        // (identity + 1 discrete) × 4 continuous steps, identity first.
        assert_eq!(s.len(), 8);
        assert_eq!(s[0], Pose::IDENTITY);
        assert!((s[1].translation - Vec3::new(0.0, 0.0, 0.02)).length() < 1e-7);
        let err = symmetries_from_json(&serde_json::json!({"symmetries_discrete": [[1, 0]]}), 4);
        assert!(err.unwrap_err().contains("symmetries_discrete[0]"));
        // A ring of points about z: turning it by a symmetry step costs ADD but not MSSD/ADD-S.
        let points: Vec<Vec3> = (0..8)
            .map(|k| {
                let a = std::f32::consts::TAU * k as f32 / 8.0;
                Vec3::new(0.05 * a.cos(), 0.05 * a.sin(), 0.0)
            })
            .collect();
        let gt = Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.0, 0.4));
        let est = Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::FRAC_PI_2),
            gt.translation,
        );
        assert!(add(&points, &est, &gt) > 0.07);
        assert!(add_s(&points, &est, &gt) < 1e-6);
        assert!(mssd(&points, &s, &est, &gt) < 1e-6);
    }

    #[test]
    fn the_highest_score_takes_the_instance() {
        let g = GtInstance {
            obj_id: 3,
            camera_from_object: Pose::IDENTITY,
            joint_states: Default::default(),
        };
        let e = |score: f32| Estimate {
            scene_id: 1,
            im_id: 0,
            obj_id: 3,
            score,
            camera_from_object: Pose::IDENTITY,
            time_s: 0.0,
        };
        let (low, high, other) = (
            e(0.2),
            e(0.7),
            Estimate {
                obj_id: 4,
                ..e(0.9)
            },
        );
        let m = match_image(std::slice::from_ref(&g), &[&low, &other, &high]);
        assert_eq!(m[0].map(|x| x.score), Some(0.7));
    }
}
