//! Pose hypotheses (FoundationPose's scheme, PartPose III-E): a camera looking at the object
//! from each of the 42 level-1 icosphere viewpoints, each rolled by 6 in-plane angles, with the
//! translation that puts the ROI centre on the observed point p.

use crate::geometry::{icosphere_level1, rotation_looking_along, Pose};
use glam::{Mat3, Vec3};

/// Viewpoints of the level-1 icosphere.
pub const VIEWPOINTS: usize = 42;
/// In-plane rotations per viewpoint (60° apart).
pub const IN_PLANE_ROTATIONS: usize = 6;

/// The 252 `camera_from_object` rotations, viewpoint-major.
pub fn viewpoint_rotations() -> Vec<Mat3> {
    let mut out = Vec::with_capacity(VIEWPOINTS * IN_PLANE_ROTATIONS);
    for v in icosphere_level1() {
        // The camera sits along v (object frame) and looks back at the origin.
        let object_from_camera = rotation_looking_along(-v, Vec3::Z);
        let camera_from_object = object_from_camera.transpose();
        for k in 0..IN_PLANE_ROTATIONS {
            let angle = k as f32 * std::f32::consts::TAU / IN_PLANE_ROTATIONS as f32;
            out.push(Mat3::from_rotation_z(angle) * camera_from_object);
        }
    }
    out
}

/// One pose per rotation with `t = p − R · o`: the model-frame ROI centre `o` lands on the
/// camera-frame point `p`.
pub fn hypotheses(rotations: &[Mat3], p_camera: Vec3, roi_centre_model: Vec3) -> Vec<Pose> {
    rotations
        .iter()
        .map(|r| Pose::new(*r, p_camera - *r * roi_centre_model))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{rotation_defect, rotation_error_rad};

    #[test]
    fn rotations_are_252_distinct_and_cover_so3() {
        let rs = viewpoint_rotations();
        assert_eq!(rs.len(), 252);
        assert!(rs.iter().all(|r| rotation_defect(r) < 1e-5));
        // Camera looks along −v: the object's viewpoint direction maps to −z... i.e. the
        // camera's optical axis (0,0,1) in the object frame is −v for the first of each six.
        let views = icosphere_level1();
        let r0 = rs[0];
        let axis_in_object = r0.transpose() * Vec3::Z;
        assert!((axis_in_object + views[0]).length() < 1e-5);
        // No two hypotheses coincide.
        let mut min = f32::MAX;
        for i in 0..rs.len() {
            for j in (i + 1)..rs.len() {
                min = min.min(rotation_error_rad(&rs[i], &rs[j]));
            }
        }
        assert!(min > 0.3, "closest pair {min} rad");
        // Any rotation lies within ~0.6 rad of some hypothesis (coverage of SO(3)).
        let probes = [
            Mat3::from_euler(glam::EulerRot::XYZ, 0.3, 1.1, -2.0),
            Mat3::from_euler(glam::EulerRot::XYZ, -2.5, 0.2, 0.7),
            Mat3::from_euler(glam::EulerRot::XYZ, 1.4, -0.9, 2.9),
        ];
        for p in probes {
            let best = rs
                .iter()
                .map(|r| rotation_error_rad(r, &p))
                .fold(f32::MAX, f32::min);
            assert!(
                best < 0.6,
                "probe is {best} rad from the nearest hypothesis"
            );
        }
    }

    #[test]
    fn translation_puts_the_roi_centre_on_p() {
        let rs = viewpoint_rotations();
        let p = Vec3::new(0.01, -0.02, 0.3);
        let o = Vec3::new(0.0, 0.05, 0.01);
        for h in hypotheses(&rs, p, o) {
            assert!((h.transform_point(o) - p).length() < 1e-6);
        }
    }
}
