//! Per-part and per-joint metrics of articulated objects, as the EfficientCAPER paper's tables
//! report them: per part (link) the rotation error (°), the translation error of the part's
//! box centre (mm), the 3D IoU of the part's box and the rigid success rule; per movable joint
//! the state error in the joint's unit (° for revolute, mm for prismatic). Aggregated per
//! (object, part) and per (object, joint) by [`ArticulatedSummary`] into serialisable rows
//! and two Markdown tables ([`markdown_tables`]).
//!
//! Metres and radians inside; the report units are in the names (`rot_err_deg`,
//! `trans_err_mm`). Definitions:
//! - Rotation error = angle of R_estᵀ R_gt ([`rotation_error_rad`]), as for rigid objects.
//! - Translation error = distance between the part's bounding-box centre placed by the
//!   estimated and by the true pose. EfficientCAPER reports the error of the part's centre; the
//!   link frame's origin sits on a joint axis, often far from the part (a door's hinge), so
//!   its error would understate what a rotation error does to the part.
//! - 3D IoU = exact IoU of the link mesh's axis-aligned box (in the link frame) placed by the
//!   estimated and by the true pose ([`box_iou_3d`]).
//! - Success = the rigid rule of [`super::metrics::evaluate_instance`]: translation error at
//!   most [`super::SUCCESS_T_M`] and rotation error at most [`super::SUCCESS_R_RAD`] (or the
//!   thresholds of an [`super::EvalConfig`], through [`part_error_with`]).
//! - As for rigid instances, n counts ground-truth parts; a part without an estimate
//!   ([`ArticulatedSummary::add_missing`]) fails every rate, and error statistics are over the
//!   estimated parts.

use super::{SUCCESS_R_RAD, SUCCESS_T_M};
use crate::articulated::JointKind;
use crate::geometry::{rotation_error_rad, Pose};
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The exact IoU of two oriented boxes, each given by its pose in a common frame and its half
/// extents (metres), by [`super::iou::box_iou`].
pub fn box_iou_3d(a_from_box: &Pose, a_half: Vec3, b_from_box: &Pose, b_half: Vec3) -> f64 {
    let oriented = |p: &Pose, half: Vec3| super::iou::OrientedBox {
        centre: p.translation.as_dvec3(),
        axes: p.rotation.as_dmat3(),
        half: half.as_dvec3(),
    };
    super::iou::box_iou(&oriented(a_from_box, a_half), &oriented(b_from_box, b_half))
}

/// The pose of a part's box (centre `box_centre_in_part`, axes the link frame's) in the frame
/// `frame_from_part` maps into.
fn box_pose(frame_from_part: &Pose, box_centre_in_part: Vec3) -> Pose {
    Pose::new(
        frame_from_part.rotation,
        frame_from_part.transform_point(box_centre_in_part),
    )
}

/// 3D IoU of a part: its mesh's axis-aligned box in the link frame (centre and half extents,
/// metres) placed by the estimated and by the true `camera_from_part`, compared in the camera
/// frame.
pub fn part_iou(
    est_camera_from_part: &Pose,
    gt_camera_from_part: &Pose,
    box_centre_in_part: Vec3,
    box_half: Vec3,
) -> f64 {
    box_iou_3d(
        &box_pose(est_camera_from_part, box_centre_in_part),
        box_half,
        &box_pose(gt_camera_from_part, box_centre_in_part),
        box_half,
    )
}

/// The errors of one part's estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PartError {
    /// Angle of R_estᵀ R_gt, degrees.
    pub rot_err_deg: f64,
    /// Distance between the box centre placed by the estimated and by the true pose, mm.
    pub trans_err_mm: f64,
    /// IoU of the part's box at the two poses ([`part_iou`]).
    pub iou_3d: f64,
    /// The rigid success rule on the two errors above.
    pub success: bool,
}

/// [`part_error_with`] at the project's success thresholds ([`SUCCESS_T_M`],
/// [`SUCCESS_R_RAD`]).
pub fn part_error(
    est_camera_from_part: &Pose,
    gt_camera_from_part: &Pose,
    box_centre_in_part: Vec3,
    box_half: Vec3,
) -> PartError {
    part_error_with(
        est_camera_from_part,
        gt_camera_from_part,
        box_centre_in_part,
        box_half,
        SUCCESS_T_M,
        SUCCESS_R_RAD,
    )
}

/// The errors of one part's estimate against its ground truth; success when the translation
/// error is at most `success_t_m` and the rotation error at most `success_r_rad` (pass an
/// [`super::EvalConfig`]'s `success_t_m` / `success_r_rad`). The comparison is made in metres
/// and radians in f32, as [`super::metrics::evaluate_instance`] makes it, so a part at exactly
/// a threshold is judged as a rigid object would be.
pub fn part_error_with(
    est_camera_from_part: &Pose,
    gt_camera_from_part: &Pose,
    box_centre_in_part: Vec3,
    box_half: Vec3,
    success_t_m: f32,
    success_r_rad: f32,
) -> PartError {
    let re_rad = rotation_error_rad(
        &est_camera_from_part.rotation,
        &gt_camera_from_part.rotation,
    );
    // The centre transformed in f64: the difference of two points about a metre from the
    // camera would otherwise carry f32's rounding of their absolute positions.
    let centre = box_centre_in_part.as_dvec3();
    let place = |p: &Pose| p.rotation.as_dmat3() * centre + p.translation.as_dvec3();
    let te_m = place(est_camera_from_part).distance(place(gt_camera_from_part));
    PartError {
        rot_err_deg: (re_rad as f64).to_degrees(),
        trans_err_mm: te_m * 1000.0,
        iou_3d: part_iou(
            est_camera_from_part,
            gt_camera_from_part,
            box_centre_in_part,
            box_half,
        ),
        success: (te_m as f32) <= success_t_m && re_rad <= success_r_rad,
    }
}

/// The state error of one joint in its report unit ([`crate::articulated::Joint::unit`]):
/// degrees for a revolute joint, millimetres for a prismatic one, 0 for a fixed one. States
/// are radians or metres. A revolute error is wrapped to [0°, 180°]: states 360° apart pose
/// the part identically, so the wrapped angle is how far off the part actually is (this also
/// covers continuous joints).
pub fn joint_error(kind: JointKind, est: f32, gt: f32) -> f64 {
    let delta = est as f64 - gt as f64;
    match kind {
        JointKind::Revolute => {
            let d = delta.abs().rem_euclid(std::f64::consts::TAU);
            d.min(std::f64::consts::TAU - d).to_degrees()
        }
        JointKind::Prismatic => delta.abs() * 1000.0,
        JointKind::Fixed => 0.0,
    }
}

/// One (object, part) row of the articulated report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartRow {
    pub obj_id: u32,
    pub part: String,
    /// Ground-truth parts (estimated or not).
    pub n: usize,
    /// Parts with an estimate; the error statistics are over these.
    pub estimated: usize,
    /// Fractions of `n`.
    pub success_rate: f64,
    pub rot_err_deg_mean: Option<f64>,
    /// The project's median ([`crate::stats::median`]: the upper middle for an even count).
    pub rot_err_deg_median: Option<f64>,
    pub trans_err_mm_mean: Option<f64>,
    pub trans_err_mm_median: Option<f64>,
    pub iou_3d_mean: Option<f64>,
    /// Fractions of `n` with 3D IoU ≥ 0.25 and ≥ 0.5.
    pub iou25_rate: f64,
    pub iou50_rate: f64,
}

/// One (object, joint) row of the articulated report; errors in `unit`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointRow {
    pub obj_id: u32,
    pub joint: String,
    /// "deg" or "mm" ([`crate::articulated::Joint::unit`]).
    pub unit: String,
    pub n: usize,
    pub err_mean: f64,
    /// The project's median ([`crate::stats::median`]: the upper middle for an even count).
    pub err_median: f64,
}

/// Accumulates per-part and per-joint errors over many (image, object) estimates; rows come
/// out sorted by object id, then part or joint name.
#[derive(Debug, Clone, Default)]
pub struct ArticulatedSummary {
    /// `None`: a ground-truth part without an estimate.
    parts: BTreeMap<(u32, String), Vec<Option<PartError>>>,
    /// Keyed by unit too, so a joint reported once in degrees and once in millimetres (a
    /// model that changed) gets two rows instead of a mean of mixed units.
    joints: BTreeMap<(u32, String, String), Vec<f64>>,
}

/// Mean of a list; `None` when empty.
fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// [`crate::stats::median`] of f64 values (taken in f32, which reported errors do not need
/// more than).
fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f32> = values.iter().map(|x| *x as f32).collect();
    crate::stats::median(&mut v).map(f64::from)
}

impl ArticulatedSummary {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records one estimated part of object `obj_id`.
    pub fn add(&mut self, obj_id: u32, part_name: &str, e: &PartError) {
        self.parts
            .entry((obj_id, part_name.to_string()))
            .or_default()
            .push(Some(*e));
    }

    /// Records a ground-truth part that has no estimate (a failure for every rate).
    pub fn add_missing(&mut self, obj_id: u32, part_name: &str) {
        self.parts
            .entry((obj_id, part_name.to_string()))
            .or_default()
            .push(None);
    }

    /// Records one joint's state error `err`, already in `unit` ([`joint_error`]).
    pub fn add_joint(&mut self, obj_id: u32, joint_name: &str, unit: &str, err: f64) {
        self.joints
            .entry((obj_id, joint_name.to_string(), unit.to_string()))
            .or_default()
            .push(err);
    }

    /// The per-part rows, sorted by object id then part name.
    pub fn part_rows(&self) -> Vec<PartRow> {
        self.parts
            .iter()
            .map(|((obj_id, part), list)| {
                let n = list.len();
                let est: Vec<&PartError> = list.iter().flatten().collect();
                let rate = |f: &dyn Fn(&PartError) -> bool| {
                    if n == 0 {
                        0.0
                    } else {
                        est.iter().filter(|e| f(e)).count() as f64 / n as f64
                    }
                };
                let rot: Vec<f64> = est.iter().map(|e| e.rot_err_deg).collect();
                let trans: Vec<f64> = est.iter().map(|e| e.trans_err_mm).collect();
                let iou: Vec<f64> = est.iter().map(|e| e.iou_3d).collect();
                PartRow {
                    obj_id: *obj_id,
                    part: part.clone(),
                    n,
                    estimated: est.len(),
                    success_rate: rate(&|e| e.success),
                    rot_err_deg_mean: mean(&rot),
                    rot_err_deg_median: median(&rot),
                    trans_err_mm_mean: mean(&trans),
                    trans_err_mm_median: median(&trans),
                    iou_3d_mean: mean(&iou),
                    iou25_rate: rate(&|e| e.iou_3d >= 0.25),
                    iou50_rate: rate(&|e| e.iou_3d >= 0.5),
                }
            })
            .collect()
    }

    /// The per-joint rows, sorted by object id, joint name, then unit.
    pub fn joint_rows(&self) -> Vec<JointRow> {
        self.joints
            .iter()
            .filter_map(|((obj_id, joint, unit), errs)| {
                Some(JointRow {
                    obj_id: *obj_id,
                    joint: joint.clone(),
                    unit: unit.clone(),
                    n: errs.len(),
                    err_mean: mean(errs)?,
                    err_median: median(errs)?,
                })
            })
            .collect()
    }

    /// Both row lists ([`ArticulatedSummary::part_rows`], [`ArticulatedSummary::joint_rows`]).
    pub fn finish(&self) -> (Vec<PartRow>, Vec<JointRow>) {
        (self.part_rows(), self.joint_rows())
    }
}

/// A Markdown table cell: '|' would end the cell early.
fn cell(s: &str) -> String {
    s.replace('|', "\\|")
}

fn pct(v: f64) -> String {
    format!("{:.1}%", 100.0 * v)
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "—".into())
}

/// The per-part table's header ([`part_cells`] fills its rows).
pub const PART_HEADER: [&str; 9] = [
    "Object",
    "Part",
    "n",
    "Success",
    "Rot. err. ° (mean / median)",
    "Trans. err. mm (mean / median)",
    "3D IoU (mean)",
    "IoU25",
    "IoU50",
];

/// The per-joint table's header ([`joint_cells`] fills its rows).
pub const JOINT_HEADER: [&str; 6] = ["Object", "Joint", "n", "Median err.", "Mean err.", "Unit"];

/// One per-part row as unescaped cells under [`PART_HEADER`]: the one formatting that both
/// [`markdown_tables`] and the eval report's tables use, so the two cannot disagree.
pub fn part_cells(r: &PartRow) -> Vec<String> {
    vec![
        r.obj_id.to_string(),
        r.part.clone(),
        r.n.to_string(),
        pct(r.success_rate),
        format!(
            "{} / {}",
            num(r.rot_err_deg_mean, 2),
            num(r.rot_err_deg_median, 2)
        ),
        format!(
            "{} / {}",
            num(r.trans_err_mm_mean, 1),
            num(r.trans_err_mm_median, 1)
        ),
        num(r.iou_3d_mean, 3),
        pct(r.iou25_rate),
        pct(r.iou50_rate),
    ]
}

/// One per-joint row as unescaped cells under [`JOINT_HEADER`].
pub fn joint_cells(r: &JointRow) -> Vec<String> {
    vec![
        r.obj_id.to_string(),
        r.joint.clone(),
        r.n.to_string(),
        format!("{:.2}", r.err_median),
        format!("{:.2}", r.err_mean),
        r.unit.clone(),
    ]
}

/// One Markdown table: header, alignment row (numbers right-aligned from column 2 on), rows.
fn markdown_table(s: &mut String, header: &[&str], align: &str, rows: &[Vec<String>]) {
    // Writing to a String cannot fail.
    let _ = writeln!(s, "| {} |", header.join(" | "));
    let _ = writeln!(s, "{align}");
    for r in rows {
        let cells: Vec<String> = r.iter().map(|c| cell(c)).collect();
        let _ = writeln!(s, "| {} |", cells.join(" | "));
    }
}

/// The two tables of EfficientCAPER's layout: one row per (object, part) with success, rotation
/// and translation error (mean / median), mean 3D IoU and the IoU25 / IoU50 rates; one row per
/// (object, joint) with the median and mean state error in the joint's unit.
pub fn markdown_tables(parts: &[PartRow], joints: &[JointRow]) -> String {
    let mut s = String::new();
    let part_rows: Vec<Vec<String>> = parts.iter().map(part_cells).collect();
    markdown_table(
        &mut s,
        &PART_HEADER,
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
        &part_rows,
    );
    s.push('\n');
    let joint_rows: Vec<Vec<String>> = joints.iter().map(joint_cells).collect();
    markdown_table(
        &mut s,
        &JOINT_HEADER,
        "|---|---|---:|---:|---:|---|",
        &joint_rows,
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation_from_axis_angle;
    use glam::Mat3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const UNIT_HALF: Vec3 = Vec3::splat(0.5);

    fn at(t: Vec3) -> Pose {
        Pose::new(Mat3::IDENTITY, t)
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn unit_cubes_half_a_side_apart_along_x_have_iou_one_third() {
        // Overlap 0.5 × 1 × 1 = 0.5; union 1 + 1 − 0.5 = 1.5; IoU = 1/3.
        let iou = box_iou_3d(&at(Vec3::ZERO), UNIT_HALF, &at(Vec3::X * 0.5), UNIT_HALF);
        assert!(close(iou, 1.0 / 3.0, 1e-12), "{iou}");
    }

    #[test]
    fn unit_cubes_half_a_side_apart_along_x_and_y_have_iou_one_seventh() {
        // Overlap 0.5 × 0.5 × 1 = 0.25; union 2 − 0.25 = 1.75; IoU = 1/7.
        let iou = box_iou_3d(
            &at(Vec3::ZERO),
            UNIT_HALF,
            &at(Vec3::new(0.5, 0.5, 0.0)),
            UNIT_HALF,
        );
        assert!(close(iou, 1.0 / 7.0, 1e-12), "{iou}");
    }

    #[test]
    fn a_cube_turned_45_degrees_about_z_overlaps_itself_in_an_octagonal_prism() {
        // The turned square is |x| + |y| ≤ √2/2; it cuts from each corner of the unit square a
        // right triangle with legs 1 − √2/2, area ½(1 − √2/2)² = 3/4 − √2/2. Octagon area:
        // 1 − 4(3/4 − √2/2) = 2√2 − 2 = 2(√2 − 1) ≈ 0.828427, times height 1. IoU =
        // 0.828427 / (2 − 0.828427) = (√2 − 1)/(2 − √2) = 1/√2 ≈ 0.707107.
        let octagon = 2.0 * (2f64.sqrt() - 1.0);
        let want = octagon / (2.0 - octagon);
        assert!(close(want, std::f64::consts::FRAC_1_SQRT_2, 1e-12));
        let turned = Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::FRAC_PI_4),
            Vec3::ZERO,
        );
        let iou = box_iou_3d(&Pose::IDENTITY, UNIT_HALF, &turned, UNIT_HALF);
        // f32 rotation entries: ≈1e-7 relative.
        assert!(close(iou, want, 1e-6), "{iou} vs {want}");
    }

    #[test]
    fn coincident_faces_are_counted_once() {
        // The turned cube lifted by half a side: the octagon of the test above over height
        // 0.5, with the top faces of both boxes at different heights and the bottom face of the
        // lifted one inside the other. Intersection (√2 − 1), IoU (√2 − 1)/(3 − √2) ≈ 0.261204.
        let lifted = Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::FRAC_PI_4),
            Vec3::Z * 0.5,
        );
        let iou = box_iou_3d(&Pose::IDENTITY, UNIT_HALF, &lifted, UNIT_HALF);
        let want = (2f64.sqrt() - 1.0) / (3.0 - 2f64.sqrt());
        assert!(close(iou, want, 1e-6), "{iou} vs {want}");
        // A 0.10 × 0.06 × 0.04 slab turned 90° about z: the z faces coincide, and so do the
        // footprints' y sides with the turned x sides. Overlap 0.06 × 0.06 × 0.04, so
        // 36 / (60 + 60 − 36) = 3/7.
        let half = Vec3::new(0.05, 0.03, 0.02);
        let turn = Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::FRAC_PI_2),
            Vec3::ZERO,
        );
        let iou = box_iou_3d(&Pose::IDENTITY, half, &turn, half);
        assert!(close(iou, 3.0 / 7.0, 1e-6), "{iou}");
    }

    #[test]
    fn axis_aligned_boxes_on_a_grid_match_the_product_of_interval_overlaps() {
        // Half extents and offsets on a 0.25 grid make faces coincide, touch and nest in
        // every combination; the overlap of aligned boxes is the product of the per-axis
        // interval overlaps.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut grid = |k: i32| 0.25 * rng.random_range(-k..=k) as f32;
        for _ in 0..500 {
            let ha = Vec3::new(grid(3).abs(), grid(3).abs(), grid(3).abs()) + 0.25;
            let hb = Vec3::new(grid(3).abs(), grid(3).abs(), grid(3).abs()) + 0.25;
            let t = Vec3::new(grid(6), grid(6), grid(6));
            let overlap = |i: usize| {
                let lo = (-ha[i]).max(t[i] - hb[i]);
                let hi = ha[i].min(t[i] + hb[i]);
                (hi - lo).max(0.0) as f64
            };
            let inter = overlap(0) * overlap(1) * overlap(2);
            let (va, vb) = (8.0 * ha.x * ha.y * ha.z, 8.0 * hb.x * hb.y * hb.z);
            let want = inter / (va as f64 + vb as f64 - inter);
            let iou = box_iou_3d(&Pose::IDENTITY, ha, &at(t), hb);
            assert!(close(iou, want, 1e-12), "{ha} {hb} {t}: {iou} vs {want}");
        }
    }

    #[test]
    fn disjoint_and_touching_boxes_have_iou_zero() {
        let far = box_iou_3d(&at(Vec3::ZERO), UNIT_HALF, &at(Vec3::X * 3.0), UNIT_HALF);
        assert_eq!(far, 0.0);
        // Sharing only the face x = 0.5.
        let touch = box_iou_3d(&at(Vec3::ZERO), UNIT_HALF, &at(Vec3::X), UNIT_HALF);
        assert_eq!(touch, 0.0);
        // Separated only along a diagonal: the bounding intervals overlap on every axis of A.
        let turned = Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::FRAC_PI_4),
            Vec3::new(0.9, 0.9, 0.0),
        );
        assert_eq!(
            box_iou_3d(&at(Vec3::ZERO), UNIT_HALF, &turned, UNIT_HALF),
            0.0
        );
    }

    #[test]
    fn identical_boxes_have_iou_one() {
        let iou = box_iou_3d(&Pose::IDENTITY, UNIT_HALF, &Pose::IDENTITY, UNIT_HALF);
        assert!(close(iou, 1.0, 1e-12), "{iou}");
        let p = Pose::new(
            rotation_from_axis_angle(Vec3::new(1.0, 2.0, 3.0), 0.7),
            Vec3::new(0.1, -0.2, 0.9),
        );
        let half = Vec3::new(0.05, 0.03, 0.02);
        let iou = box_iou_3d(&p, half, &p, half);
        assert!(close(iou, 1.0, 1e-12), "{iou}");
    }

    #[test]
    fn a_box_inside_one_twice_its_size_has_iou_one_eighth() {
        // Volumes 1 and 8, intersection 1: IoU 1/8, whichever is clipped against which, and
        // also off-centre and turned as long as it stays inside.
        let small = at(Vec3::ZERO);
        let big = at(Vec3::ZERO);
        let iou = box_iou_3d(&small, UNIT_HALF, &big, Vec3::ONE);
        assert!(close(iou, 0.125, 1e-12), "{iou}");
        let iou = box_iou_3d(&big, Vec3::ONE, &small, UNIT_HALF);
        assert!(close(iou, 0.125, 1e-12), "{iou}");
        let inside = Pose::new(
            rotation_from_axis_angle(Vec3::Z, 0.3),
            Vec3::new(0.2, -0.1, 0.3),
        );
        let iou = box_iou_3d(&big, Vec3::ONE, &inside, UNIT_HALF);
        assert!(close(iou, 0.125, 1e-6), "{iou}");
    }

    #[test]
    fn degenerate_boxes_have_iou_zero() {
        let flat = Vec3::new(0.5, 0.5, 0.0);
        assert_eq!(
            box_iou_3d(&Pose::IDENTITY, flat, &Pose::IDENTITY, flat),
            0.0
        );
        let nan = at(Vec3::splat(f32::NAN));
        assert_eq!(box_iou_3d(&nan, UNIT_HALF, &Pose::IDENTITY, UNIT_HALF), 0.0);
    }

    #[test]
    fn part_iou_places_the_box_centre_by_each_pose() {
        // Both poses turned 30° about z, the estimate shifted by half the box's x size along
        // the turned x axis: the same overlap as two boxes half a side apart, IoU 1/3.
        let r = rotation_from_axis_angle(Vec3::Z, 30f32.to_radians());
        let centre = Vec3::new(0.1, 0.0, 0.0);
        let half = Vec3::new(0.05, 0.02, 0.01);
        let gt = Pose::new(r, Vec3::new(0.0, 0.0, 0.8));
        let est = Pose::new(r, gt.translation + r * Vec3::new(0.05, 0.0, 0.0));
        let iou = part_iou(&est, &gt, centre, half);
        assert!(close(iou, 1.0 / 3.0, 1e-6), "{iou}");
        // Turned 180° about the part origin: the box centre moves from +0.1 to −0.1 along x,
        // and boxes 0.1 wide centred 0.2 apart do not meet, though the frames coincide.
        let flipped = Pose::new(
            r * rotation_from_axis_angle(Vec3::Z, std::f32::consts::PI),
            gt.translation,
        );
        assert_eq!(part_iou(&flipped, &gt, centre, half), 0.0);
    }

    #[test]
    fn part_error_measures_the_box_centre() {
        // Truth: identity rotation, origin at z = 0.5 m; box centre 100 mm along x of the part.
        // Estimate: turned 10° about z (about the part origin) and shifted 3 mm along z. The
        // centre moves along a chord of 10° at radius 100 mm, 2·100·sin 5° = 17.431149 mm, in
        // the xy plane, and 3 mm along z: |Δ| = √(17.431149² + 3²) = √312.84494 = 17.687423 mm.
        // (The frames' origins are only 3 mm apart.) 10° = 0.1745 rad ≤ 0.3 and 17.7 mm ≤
        // 30 mm: a success.
        let gt = at(Vec3::new(0.0, 0.0, 0.5));
        let est = Pose::new(
            rotation_from_axis_angle(Vec3::Z, 10f32.to_radians()),
            Vec3::new(0.0, 0.0, 0.503),
        );
        let centre = Vec3::new(0.1, 0.0, 0.0);
        let half = Vec3::new(0.05, 0.02, 0.01);
        let e = part_error(&est, &gt, centre, half);
        assert!(close(e.rot_err_deg, 10.0, 1e-3), "{}", e.rot_err_deg);
        let chord = 2.0 * 100.0 * 5f64.to_radians().sin();
        let want = (chord * chord + 9.0).sqrt();
        assert!(close(want, 17.687423, 1e-6), "{want}");
        assert!(close(e.trans_err_mm, want, 1e-3), "{}", e.trans_err_mm);
        assert!(e.success);
        assert!(close(e.iou_3d, part_iou(&est, &gt, centre, half), 0.0));
        assert!(e.iou_3d > 0.0 && e.iou_3d < 1.0);

        // 20° = 0.349 rad > 0.3: fails on rotation.
        let turned = Pose::new(
            rotation_from_axis_angle(Vec3::Z, 20f32.to_radians()),
            gt.translation,
        );
        assert!(!part_error(&turned, &gt, centre, half).success);
        // 35 mm along z (centre moves 35 mm too) > 30 mm: fails on translation.
        let shifted = at(Vec3::new(0.0, 0.0, 0.535));
        let e = part_error(&shifted, &gt, centre, half);
        assert!(close(e.trans_err_mm, 35.0, 1e-3), "{}", e.trans_err_mm);
        assert!(!e.success);
        // The thresholds are the caller's when given: 40 mm admits it.
        assert!(part_error_with(&shifted, &gt, centre, half, 0.040, SUCCESS_R_RAD).success);
    }

    #[test]
    fn joint_errors_are_in_the_joint_unit() {
        // |0.1 − 0.15| rad = 0.05 rad = 0.05 · 180/π = 2.864789°.
        let r = joint_error(JointKind::Revolute, 0.1, 0.15);
        assert!(close(r, 2.864789, 1e-4), "{r}");
        // |0.020 − 0.023| m = 3 mm.
        let p = joint_error(JointKind::Prismatic, 0.020, 0.023);
        assert!(close(p, 3.0, 1e-4), "{p}");
        // 3 rad vs −3 rad: 6 rad apart, i.e. 2π − 6 = 0.283185 rad = 16.225352° the short way.
        let w = joint_error(JointKind::Revolute, 3.0, -3.0);
        assert!(close(w, 16.225352, 1e-4), "{w}");
        assert_eq!(joint_error(JointKind::Fixed, 1.0, 0.0), 0.0);
    }

    fn err(rot_err_deg: f64, trans_err_mm: f64, iou_3d: f64, success: bool) -> PartError {
        PartError {
            rot_err_deg,
            trans_err_mm,
            iou_3d,
            success,
        }
    }

    #[test]
    fn summary_rows_have_hand_computed_rates_means_and_medians() {
        let mut s = ArticulatedSummary::new();
        // Object 2 "lid": four estimates and one missing part, n = 5.
        s.add(2, "lid", &err(4.0, 10.0, 0.6, true));
        s.add(2, "lid", &err(1.0, 40.0, 0.3, false));
        s.add(2, "lid", &err(3.0, 20.0, 0.2, true));
        s.add(2, "lid", &err(2.0, 30.0, 0.5, true));
        s.add_missing(2, "lid");
        // Object 2 "base" and object 1 "door", added out of order to check the sorting.
        s.add(2, "base", &err(5.0, 5.0, 0.9, true));
        s.add(1, "door", &err(7.0, 8.0, 0.1, false));
        s.add_joint(2, "hinge", "deg", 3.0);
        s.add_joint(2, "hinge", "deg", 1.0);
        s.add_joint(2, "hinge", "deg", 2.0);
        s.add_joint(1, "slide", "mm", 4.0);
        s.add_joint(1, "slide", "mm", 6.0);
        let (parts, joints) = s.finish();

        let keys: Vec<(u32, &str)> = parts.iter().map(|r| (r.obj_id, r.part.as_str())).collect();
        assert_eq!(keys, [(1, "door"), (2, "base"), (2, "lid")]);
        let lid = &parts[2];
        assert_eq!((lid.n, lid.estimated), (5, 4));
        // Rates over n = 5: success 3/5; IoU ≥ 0.25: 0.6, 0.3, 0.5 → 3/5; ≥ 0.5: 0.6, 0.5 → 2/5.
        assert!(close(lid.success_rate, 0.6, 1e-12));
        assert!(close(lid.iou25_rate, 0.6, 1e-12));
        assert!(close(lid.iou50_rate, 0.4, 1e-12));
        // Means over the 4 estimates: rot (4+1+3+2)/4 = 2.5, trans 100/4 = 25, IoU 1.6/4 = 0.4.
        assert!(close(lid.rot_err_deg_mean.unwrap_or(f64::NAN), 2.5, 1e-12));
        assert!(close(
            lid.trans_err_mm_mean.unwrap_or(f64::NAN),
            25.0,
            1e-12
        ));
        assert!(close(lid.iou_3d_mean.unwrap_or(f64::NAN), 0.4, 1e-12));
        // Medians (the project's: upper middle of an even count): sorted rot 1,2,3,4 → 3;
        // trans 10,20,30,40 → 30.
        assert_eq!(lid.rot_err_deg_median, Some(3.0));
        assert_eq!(lid.trans_err_mm_median, Some(30.0));

        let keys: Vec<(u32, &str)> = joints
            .iter()
            .map(|r| (r.obj_id, r.joint.as_str()))
            .collect();
        assert_eq!(keys, [(1, "slide"), (2, "hinge")]);
        // hinge: mean (3+1+2)/3 = 2, median of 1,2,3 = 2; slide: mean 5, median (upper) 6.
        assert_eq!((joints[1].n, joints[1].unit.as_str()), (3, "deg"));
        assert!(close(joints[1].err_mean, 2.0, 1e-12));
        assert_eq!(joints[1].err_median, 2.0);
        assert!(close(joints[0].err_mean, 5.0, 1e-12));
        assert_eq!(joints[0].err_median, 6.0);
        assert_eq!(joints[0].unit, "mm");
    }

    #[test]
    fn a_part_never_estimated_fails_every_rate_and_has_no_error_statistics() {
        let mut s = ArticulatedSummary::new();
        s.add_missing(3, "drawer");
        let rows = s.part_rows();
        assert_eq!((rows[0].n, rows[0].estimated), (1, 0));
        assert_eq!(rows[0].success_rate, 0.0);
        assert_eq!(rows[0].iou25_rate, 0.0);
        assert_eq!(rows[0].rot_err_deg_median, None);
        assert_eq!(rows[0].iou_3d_mean, None);
    }

    #[test]
    fn rows_round_trip_through_json_and_render_as_markdown() {
        let mut s = ArticulatedSummary::new();
        s.add(2, "lid", &err(2.5, 12.34, 0.75, true));
        s.add_missing(2, "lid");
        s.add_joint(2, "hinge", "deg", 1.5);
        let (parts, joints) = s.finish();
        let json = serde_json::to_string(&(&parts, &joints)).expect("rows serialise");
        let back: (Vec<PartRow>, Vec<JointRow>) =
            serde_json::from_str(&json).expect("rows deserialise");
        assert_eq!(back, (parts.clone(), joints.clone()));

        let md = markdown_tables(&parts, &joints);
        // n = 2, one success: 50.0%; IoU 0.75 counts for both IoU25 and IoU50: 50.0% each.
        assert!(
            md.contains(
                "| 2 | lid | 2 | 50.0% | 2.50 / 2.50 | 12.3 / 12.3 | 0.750 | 50.0% | 50.0% |"
            ),
            "{md}"
        );
        assert!(md.contains("| 2 | hinge | 1 | 1.50 | 1.50 | deg |"), "{md}");
        assert_eq!(md.lines().filter(|l| l.starts_with("|---")).count(), 2);
    }
}
