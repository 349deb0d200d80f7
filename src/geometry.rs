//! Rigid transforms, pinhole cameras (with the renderer's clip-space projection and frustum
//! test), rotation metrics and the icosphere of viewpoints.
//!
//! Owns the maths every stage shares; owns no I/O. Frames are named in transforms
//! (`camera_from_object` maps object coordinates into the camera frame). Units are metres and
//! radians. Cameras follow OpenCV: x right, y down, z forward, and pixel (u, v) is centred on
//! integer coordinates, so the top-left pixel covers [-0.5, 0.5]².

use glam::{Mat3, Mat4, Quat, Vec2, Vec3, Vec4};
use serde::{Deserialize, Serialize};

/// A rigid transform `x_to = rotation · x_from + translation` (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rotation: Mat3::IDENTITY,
        translation: Vec3::ZERO,
    };

    pub fn new(rotation: Mat3, translation: Vec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// The inverse transform (`from_to` becomes `to_from`).
    pub fn inverse(&self) -> Pose {
        let rt = self.rotation.transpose();
        Pose {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// Composition: `a_from_b.compose(&b_from_c) = a_from_c`.
    pub fn compose(&self, rhs: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation * rhs.translation + self.translation,
        }
    }

    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    pub fn transform_vector(&self, v: Vec3) -> Vec3 {
        self.rotation * v
    }

    pub fn to_mat4(&self) -> Mat4 {
        Mat4::from_cols(
            self.rotation.x_axis.extend(0.0),
            self.rotation.y_axis.extend(0.0),
            self.rotation.z_axis.extend(0.0),
            self.translation.extend(1.0),
        )
    }

    pub fn from_mat4(m: &Mat4) -> Pose {
        Pose {
            rotation: Mat3::from_mat4(*m),
            translation: m.w_axis.truncate(),
        }
    }

    /// From BOP's row-major 3×3 rotation and a translation in millimetres.
    pub fn from_bop(r_row_major: &[f64; 9], t_mm: &[f64; 3]) -> Pose {
        let r = r_row_major;
        let rotation = Mat3::from_cols(
            Vec3::new(r[0] as f32, r[3] as f32, r[6] as f32),
            Vec3::new(r[1] as f32, r[4] as f32, r[7] as f32),
            Vec3::new(r[2] as f32, r[5] as f32, r[8] as f32),
        );
        let translation = Vec3::new(t_mm[0] as f32, t_mm[1] as f32, t_mm[2] as f32) / 1000.0;
        Pose {
            rotation,
            translation,
        }
    }

    /// To BOP's row-major rotation and a translation in millimetres.
    pub fn to_bop(&self) -> ([f64; 9], [f64; 3]) {
        let r = self.rotation;
        let rows = [r.row(0), r.row(1), r.row(2)];
        let mut out = [0.0; 9];
        for (i, row) in rows.iter().enumerate() {
            out[3 * i] = row.x as f64;
            out[3 * i + 1] = row.y as f64;
            out[3 * i + 2] = row.z as f64;
        }
        let t = self.translation * 1000.0;
        (out, [t.x as f64, t.y as f64, t.z as f64])
    }
}

/// The nearest pixel centre's index for a coordinate (OpenCV: centres at integers), i.e.
/// ⌊x + ½⌋, without the libm call `f32::floor` is on baseline x86-64: a truncation, corrected
/// below zero. Exact for |x| < 2²³; NaN gives 0 and huge values saturate (both land outside
/// any image a caller checks against).
#[inline]
pub fn nearest_pixel(x: f32) -> i64 {
    let y = x + 0.5;
    let t = y as i64;
    if (t as f32) > y {
        t - 1
    } else {
        t
    }
}

/// Largest deviation of `R^T R` from identity and of det R from 1; 0 for an exact rotation.
pub fn rotation_defect(r: &Mat3) -> f32 {
    let rtr = r.transpose() * *r;
    let mut worst = (r.determinant() - 1.0).abs();
    for c in 0..3 {
        for k in 0..3 {
            let want = if c == k { 1.0 } else { 0.0 };
            worst = worst.max((rtr.col(c)[k] - want).abs());
        }
    }
    worst
}

/// Rotation error `2·acos|q_a · q_b|` (radians), the angle of `R_aᵀ R_b`.
pub fn rotation_error_rad(a: &Mat3, b: &Mat3) -> f32 {
    let qa = Quat::from_mat3(a).normalize();
    let qb = Quat::from_mat3(b).normalize();
    let d = qa.dot(qb).abs().min(1.0);
    2.0 * d.acos()
}

/// Rotation about a unit axis by an angle (radians), Rodrigues.
pub fn rotation_from_axis_angle(axis: Vec3, angle_rad: f32) -> Mat3 {
    Mat3::from_axis_angle(axis.normalize(), angle_rad)
}

/// A rotation whose third column (the camera's z axis in the target frame) is `forward`,
/// with `up_hint` used to fix the roll. Used to build look-at cameras and viewpoints.
pub fn rotation_looking_along(forward: Vec3, up_hint: Vec3) -> Mat3 {
    let z = forward.normalize();
    let mut x = up_hint.cross(z);
    if x.length_squared() < 1e-10 {
        x = z.any_orthonormal_vector();
    }
    let x = x.normalize();
    let y = z.cross(x);
    Mat3::from_cols(x, y, z)
}

/// Pinhole intrinsics for an image of `width × height` pixels (OpenCV convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    pub fn new(fx: f32, fy: f32, cx: f32, cy: f32, width: u32, height: u32) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        }
    }

    /// From BOP's `cam_K` (row-major 3×3) and the image size.
    pub fn from_cam_k(k: &[f64; 9], width: u32, height: u32) -> Self {
        Self::new(
            k[0] as f32,
            k[4] as f32,
            k[2] as f32,
            k[5] as f32,
            width,
            height,
        )
    }

    /// BOP's `cam_K`, row-major.
    pub fn to_cam_k(&self) -> [f64; 9] {
        [
            self.fx as f64,
            0.0,
            self.cx as f64,
            0.0,
            self.fy as f64,
            self.cy as f64,
            0.0,
            0.0,
            1.0,
        ]
    }

    /// Pixel coordinates of a camera-frame point, or `None` behind the camera.
    pub fn project(&self, p_camera: Vec3) -> Option<Vec2> {
        if p_camera.z <= 0.0 {
            return None;
        }
        Some(Vec2::new(
            self.fx * p_camera.x / p_camera.z + self.cx,
            self.fy * p_camera.y / p_camera.z + self.cy,
        ))
    }

    /// The camera-frame point at pixel (u, v) and depth z (metres): `z · K⁻¹ [u, v, 1]`.
    pub fn unproject(&self, uv: Vec2, z: f32) -> Vec3 {
        Vec3::new(
            (uv.x - self.cx) / self.fx * z,
            (uv.y - self.cy) / self.fy * z,
            z,
        )
    }

    /// The unit-depth ray direction through pixel (u, v).
    pub fn ray(&self, uv: Vec2) -> Vec3 {
        self.unproject(uv, 1.0)
    }

    /// Intrinsics of the window whose top-left pixel is (x0, y0) in this image.
    pub fn crop(&self, x0: f32, y0: f32, width: u32, height: u32) -> Self {
        Self::new(self.fx, self.fy, self.cx - x0, self.cy - y0, width, height)
    }

    /// Intrinsics after resampling the image to `width × height`; pixel centres stay centred
    /// (`u' + 0.5 = s · (u + 0.5)`).
    pub fn resize(&self, width: u32, height: u32) -> Self {
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        Self::new(
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        )
    }

    /// A square window of `size × size` pixels, centred on pixel `centre`, covering `side_px`
    /// pixels of this image. Composition of `crop` and `resize`.
    pub fn square_window(&self, centre: Vec2, side_px: f32, size: u32) -> Self {
        // In edge coordinates (u + 0.5) the window starts at centre + 0.5 − side/2 and is scaled
        // by s; back in centre coordinates: u' = (u − centre + side/2)·s − 0.5.
        let s = size as f32 / side_px;
        Self::new(
            self.fx * s,
            self.fy * s,
            (self.cx - centre.x + side_px / 2.0) * s - 0.5,
            (self.cy - centre.y + side_px / 2.0) * s - 0.5,
            size,
            size,
        )
    }

    pub fn contains(&self, uv: Vec2) -> bool {
        uv.x >= -0.5
            && uv.y >= -0.5
            && uv.x < self.width as f32 - 0.5
            && uv.y < self.height as f32 - 0.5
    }
}

/// The clip-space transform of a pinhole camera with OpenCV axes and pixel centres, for a
/// viewport exactly `width × height` pixels.
///
/// A camera point projecting to (u, v) by [`Intrinsics::project`] lands at framebuffer
/// position (u + 0.5, v + 0.5) inside the viewport, the centre of pixel (u, v), because the
/// rasteriser samples pixel (u, v) at its centre u + 0.5. NDC y points up, image v down.
/// Depth maps [near, far] to [0, 1]; clip w is the camera z.
pub fn clip_from_camera(k: &Intrinsics, near_m: f32, far_m: f32) -> Mat4 {
    let w = k.width as f32;
    let h = k.height as f32;
    let depth_scale = far_m / (far_m - near_m);
    Mat4::from_cols(
        Vec4::new(2.0 * k.fx / w, 0.0, 0.0, 0.0),
        Vec4::new(0.0, -2.0 * k.fy / h, 0.0, 0.0),
        Vec4::new(
            2.0 * (k.cx + 0.5) / w - 1.0,
            1.0 - 2.0 * (k.cy + 0.5) / h,
            depth_scale,
            1.0,
        ),
        Vec4::new(0.0, 0.0, -near_m * depth_scale, 0.0),
    )
}

/// Whether a sphere (camera frame) lies entirely outside the tile's frustum.
pub(crate) fn sphere_outside_frustum(
    center: Vec3,
    radius: f32,
    k: &Intrinsics,
    near: f32,
    far: f32,
) -> bool {
    if center.z + radius < near || center.z - radius > far {
        return true;
    }
    // Side planes through the camera centre and the outer pixel edges (u = -0.5, w - 0.5).
    let left = (-0.5 - k.cx) / k.fx;
    let right = (k.width as f32 - 0.5 - k.cx) / k.fx;
    let top = (-0.5 - k.cy) / k.fy;
    let bottom = (k.height as f32 - 0.5 - k.cy) / k.fy;
    // Signed distance to the plane x = a z is (x - a z) / sqrt(1 + a²), positive inside.
    let outside = |coord: f32, a: f32, sign: f32| {
        sign * (coord - a * center.z) < -radius * (1.0 + a * a).sqrt()
    };
    outside(center.x, left, 1.0)
        || outside(center.x, right, -1.0)
        || outside(center.y, top, 1.0)
        || outside(center.y, bottom, -1.0)
}

/// The level-1 icosphere: the 12 vertices of an icosahedron plus its 30 edge midpoints,
/// projected onto the unit sphere (42 unit vectors), in a fixed order.
pub fn icosphere_level1() -> Vec<Vec3> {
    let t = (1.0 + 5.0f32.sqrt()) / 2.0;
    let base = [
        Vec3::new(-1.0, t, 0.0),
        Vec3::new(1.0, t, 0.0),
        Vec3::new(-1.0, -t, 0.0),
        Vec3::new(1.0, -t, 0.0),
        Vec3::new(0.0, -1.0, t),
        Vec3::new(0.0, 1.0, t),
        Vec3::new(0.0, -1.0, -t),
        Vec3::new(0.0, 1.0, -t),
        Vec3::new(t, 0.0, -1.0),
        Vec3::new(t, 0.0, 1.0),
        Vec3::new(-t, 0.0, -1.0),
        Vec3::new(-t, 0.0, 1.0),
    ];
    let mut points: Vec<Vec3> = base.iter().map(|v| v.normalize()).collect();
    // Icosahedron edges join vertices at the minimal distance (2 in these coordinates).
    for i in 0..base.len() {
        for j in (i + 1)..base.len() {
            if (base[i].distance(base[j]) - 2.0).abs() < 1e-3 {
                points.push((base[i] + base[j]).normalize());
            }
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn arb_rotation() -> impl Strategy<Value = Mat3> {
        (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0)
            .prop_filter("non-degenerate quaternion", |(a, b, c, d)| {
                a * a + b * b + c * c + d * d > 0.01
            })
            .prop_map(|(a, b, c, d)| Mat3::from_quat(Quat::from_xyzw(a, b, c, d).normalize()))
    }

    fn arb_pose() -> impl Strategy<Value = Pose> {
        (arb_rotation(), -1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0)
            .prop_map(|(r, x, y, z)| Pose::new(r, Vec3::new(x, y, z)))
    }

    proptest! {
        #[test]
        fn nearest_pixel_is_floor_of_x_plus_a_half(x in -5000.0f32..5000.0) {
            prop_assert_eq!(nearest_pixel(x), (x + 0.5).floor() as i64);
        }

        #[test]
        fn pose_inverse_round_trips(pose in arb_pose(), x in -1.0f32..1.0, y in -1.0f32..1.0, z in -1.0f32..1.0) {
            let p = Vec3::new(x, y, z);
            let back = pose.inverse().transform_point(pose.transform_point(p));
            prop_assert!(back.distance(p) < 1e-5);
            prop_assert!(rotation_defect(&pose.compose(&pose.inverse()).rotation) < 1e-5);
        }

        #[test]
        fn rotation_error_is_the_relative_angle(r in arb_rotation(), angle in 0.0f32..3.1, ax in -1.0f32..1.0, ay in -1.0f32..1.0) {
            let axis = Vec3::new(ax, ay, 1.0).normalize();
            let other = r * rotation_from_axis_angle(axis, angle);
            prop_assert!((rotation_error_rad(&r, &other) - angle).abs() < 2e-3);
            prop_assert!(rotation_error_rad(&r, &r) < 2e-3);
        }

        #[test]
        fn bop_round_trip(pose in arb_pose()) {
            let (r, t) = pose.to_bop();
            let back = Pose::from_bop(&r, &t);
            prop_assert!(rotation_error_rad(&back.rotation, &pose.rotation) < 2e-3);
            prop_assert!(back.translation.distance(pose.translation) < 1e-6);
        }

        #[test]
        fn project_unproject_round_trip(u in 0.0f32..640.0, v in 0.0f32..480.0, z in 0.1f32..3.0) {
            let k = Intrinsics::new(615.0, 615.5, 320.5, 240.25, 640, 480);
            let p = k.unproject(Vec2::new(u, v), z);
            let uv = k.project(p).unwrap();
            prop_assert!((uv - Vec2::new(u, v)).length() < 1e-3);
            prop_assert!((p.z - z).abs() < 1e-6);
        }

        #[test]
        fn window_maps_pixel_centres(u in 100.0f32..500.0, v in 100.0f32..400.0, side in 20.0f32..200.0) {
            let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0, 640, 480);
            let centre = Vec2::new(u, v);
            let w = k.square_window(centre, side, 64);
            let p = k.unproject(centre, 0.5);
            let uv = w.project(p).unwrap();
            // The window's centre is at (size-1)/2 in OpenCV pixel coordinates.
            prop_assert!((uv - Vec2::splat(31.5)).length() < 1e-2);
        }
    }

    #[test]
    fn icosphere_has_42_distinct_unit_vertices() {
        let pts = icosphere_level1();
        assert_eq!(pts.len(), 42);
        for (i, a) in pts.iter().enumerate() {
            assert!((a.length() - 1.0).abs() < 1e-6);
            for b in &pts[i + 1..] {
                assert!(a.distance(*b) > 0.3, "vertices too close: {a} {b}");
            }
        }
    }

    #[test]
    fn crop_then_resize_halves_focal_length() {
        let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0, 640, 480);
        let c = k.crop(100.0, 50.0, 200, 200).resize(100, 100);
        assert_eq!(c.fx, 300.0);
        // Pixel (100, 50) of the image is pixel (0,0) of the crop and (-0.25,-0.25) after halving.
        let p = k.unproject(Vec2::new(100.0, 50.0), 1.0);
        let uv = c.project(p).unwrap();
        assert!((uv - Vec2::new(-0.25, -0.25)).length() < 1e-4);
    }

    #[test]
    fn rotation_defect_flags_a_scaled_matrix() {
        assert!(rotation_defect(&Mat3::IDENTITY) < 1e-7);
        assert!(rotation_defect(&(Mat3::IDENTITY * 1.1)) > 0.2);
    }

    #[test]
    fn projection_puts_projected_points_at_pixel_centres() {
        let k = Intrinsics::new(300.0, 310.0, 63.25, 60.75, 128, 120);
        let m = clip_from_camera(&k, 0.01, 10.0);
        for p in [Vec3::new(0.01, -0.02, 0.3), Vec3::new(-0.05, 0.04, 0.7)] {
            let uv = k.project(p).unwrap_or(Vec2::ZERO);
            let clip = m * p.extend(1.0);
            let ndc = clip.truncate() / clip.w;
            // wgpu viewport: x_fb = (ndc.x + 1)/2 · w, y_fb = (1 - ndc.y)/2 · h.
            let fb = Vec2::new((ndc.x + 1.0) * 0.5 * 128.0, (1.0 - ndc.y) * 0.5 * 120.0);
            assert!(
                (fb - (uv + Vec2::splat(0.5))).length() < 1e-3,
                "{fb} vs {uv}"
            );
            assert!((clip.w - p.z).abs() < 1e-6);
            assert!(ndc.z > 0.0 && ndc.z < 1.0);
        }
        let near = m * Vec4::new(0.0, 0.0, 0.01, 1.0);
        let far = m * Vec4::new(0.0, 0.0, 10.0, 1.0);
        assert!((near.z / near.w).abs() < 1e-6);
        assert!((far.z / far.w - 1.0).abs() < 1e-6);
    }

    #[test]
    fn frustum_test_keeps_visible_and_drops_hidden_spheres() {
        let k = Intrinsics::new(300.0, 300.0, 63.5, 63.5, 128, 128);
        assert!(!sphere_outside_frustum(
            Vec3::new(0.0, 0.0, 0.3),
            0.05,
            &k,
            0.01,
            10.0
        ));
        // Just off the right edge (x/z = 0.213 at the edge), but the radius reaches in.
        assert!(!sphere_outside_frustum(
            Vec3::new(0.08, 0.0, 0.3),
            0.02,
            &k,
            0.01,
            10.0
        ));
        assert!(sphere_outside_frustum(
            Vec3::new(0.2, 0.0, 0.3),
            0.02,
            &k,
            0.01,
            10.0
        ));
        assert!(sphere_outside_frustum(
            Vec3::new(0.0, 0.0, -0.3),
            0.05,
            &k,
            0.01,
            10.0
        ));
    }
}
