//! Whether a wrong rotation shows the rigid part as the truth does. The part's surface (the
//! mesh's triangles inside its recorded box) is cast from the capture's camera at the true pose
//! and at the true pose turned by the estimate's rotation error about the box's centre, and the
//! two images are compared pixel by pixel in depth and in albedo (vertex colour times texture;
//! no shading). A failure whose turn looks alike is one that no score comparing the part with
//! this image can tell from the truth: the part is symmetric under that turn as far as this view
//! shows (a plain housing turned about its long axis, a print on the face the camera cannot
//! see). Translation error is left out on purpose: it is the rotation that is in question.

use crate::geometry::{Intrinsics, Pose};
use crate::mesh::Mesh;
use crate::render::raycast::RayCaster;
use glam::{Mat3, Vec2, Vec3};

/// When two casts of the part count as alike. These define the measurement; nothing was tuned
/// on results.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LookAlikeRule {
    /// Silhouettes must overlap at least this much (intersection over union).
    pub min_iou: f32,
    /// Depths on the overlap may differ by this much (metres) at the 95th percentile.
    pub depth_tolerance_m: f32,
    /// A pixel's albedo differs when a channel (sRGB in [0, 1]) differs by more than this.
    pub colour_tolerance: f32,
    /// At most this fraction of the overlap may differ in albedo.
    pub max_colour_mismatch: f32,
}

impl Default for LookAlikeRule {
    fn default() -> Self {
        Self {
            min_iou: 0.9,
            depth_tolerance_m: 0.002,
            colour_tolerance: 0.2,
            max_colour_mismatch: 0.02,
        }
    }
}

/// How two casts of the part differ.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Comparison {
    pub iou: f32,
    /// 95th percentile of |Δdepth| over the overlap (mm).
    pub depth_p95_mm: f32,
    /// Fraction of the overlap whose albedo differs.
    pub colour_mismatch: f32,
}

impl Comparison {
    pub fn alike(&self, rule: &LookAlikeRule) -> bool {
        self.iou >= rule.min_iou
            && self.depth_p95_mm <= rule.depth_tolerance_m * 1000.0
            && self.colour_mismatch <= rule.max_colour_mismatch
    }
}

/// An object's rigid part, ready to be cast.
pub struct RigidPart {
    caster: RayCaster,
    mesh: Mesh,
    centre: Vec3,
}

impl RigidPart {
    /// The triangles of `mesh` whose centroid lies inside the box (`centre`, `half` size, mesh
    /// frame, metres) grown by 1 mm; `None` when there are none.
    pub fn new(mesh: &Mesh, centre: Vec3, half: Vec3) -> Option<Self> {
        let mut part = mesh.clone();
        let grown = half + Vec3::splat(0.001);
        part.triangles.retain(|t| {
            let c = t.iter().map(|&i| mesh.positions[i as usize]).sum::<Vec3>() / 3.0;
            ((c - centre).abs() - grown).max_element() <= 0.0
        });
        if part.triangles.is_empty() {
            return None;
        }
        let caster = RayCaster::new(&part).ok()?;
        Some(Self {
            caster,
            mesh: part,
            centre,
        })
    }

    /// Per pixel of `k`'s image: depth (m) and albedo where the part is hit.
    fn cast(&self, k: &Intrinsics, camera_from_mesh: &Pose) -> Vec<Option<(f32, Vec3)>> {
        let (w, h) = (k.width as usize, k.height as usize);
        let mut out = vec![None; w * h];
        let Some((u0, v0, u1, v1)) = self.caster.screen_box(k, camera_from_mesh) else {
            return out;
        };
        let mesh_from_camera = camera_from_mesh.inverse();
        let origin = mesh_from_camera.translation;
        for v in v0 as usize..=v1 as usize {
            for u in u0 as usize..=u1 as usize {
                let d = mesh_from_camera.transform_vector(k.ray(Vec2::new(u as f32, v as f32)));
                if let Some(hit) = self.caster.intersect(origin, d, f32::INFINITY) {
                    out[v * w + u] = Some((hit.t, self.albedo(hit.triangle, hit.barycentric)));
                }
            }
        }
        out
    }

    fn albedo(&self, triangle: u32, b: Vec2) -> Vec3 {
        let t = self.mesh.triangles[triangle as usize];
        let w = [1.0 - b.x - b.y, b.x, b.y];
        let lerp = |a: &[Vec3]| -> Vec3 { (0..3).map(|i| a[t[i] as usize] * w[i]).sum() };
        let mut c = if self.mesh.colors.len() == self.mesh.positions.len() {
            lerp(&self.mesh.colors)
        } else {
            Vec3::ONE
        };
        if let (Some(tex), true) = (
            &self.mesh.texture,
            self.mesh.uvs.len() == self.mesh.positions.len(),
        ) {
            let uv: Vec2 = (0..3).map(|i| self.mesh.uvs[t[i] as usize] * w[i]).sum();
            c *= tex.sample_nearest(uv);
        }
        c
    }

    /// The part at `truth` against the part at `truth` turned to `estimated_rotation` about
    /// the box's centre (which stays where the truth puts it).
    pub fn compare(
        &self,
        k: &Intrinsics,
        truth: &Pose,
        estimated_rotation: Mat3,
        rule: &LookAlikeRule,
    ) -> Comparison {
        let centre = truth.transform_point(self.centre);
        let turned = Pose::new(
            estimated_rotation,
            centre - estimated_rotation * self.centre,
        );
        let a = self.cast(k, truth);
        let b = self.cast(k, &turned);
        let (mut both, mut either, mut mismatch) = (0usize, 0usize, 0usize);
        let mut dz = Vec::new();
        for (pa, pb) in a.iter().zip(&b) {
            match (pa, pb) {
                (Some((za, ca)), Some((zb, cb))) => {
                    both += 1;
                    either += 1;
                    dz.push((za - zb).abs());
                    if (*ca - *cb).abs().max_element() > rule.colour_tolerance {
                        mismatch += 1;
                    }
                }
                (None, None) => {}
                _ => either += 1,
            }
        }
        if both == 0 {
            return Comparison {
                iou: 0.0,
                depth_p95_mm: f32::INFINITY,
                colour_mismatch: 1.0,
            };
        }
        dz.sort_by(f32::total_cmp);
        let p95 = dz[((dz.len() - 1) as f32 * 0.95).round() as usize];
        Comparison {
            iou: both as f32 / either as f32,
            depth_p95_mm: p95 * 1000.0,
            colour_mismatch: mismatch as f32 / both as f32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation_from_axis_angle;
    use crate::synth::builder::{Frame, MeshBuilder};
    use std::f32::consts::PI;

    /// A 60 × 30 × 20 mm housing, white, with a red square on one end of its top face when
    /// `printed`, and a 10 mm stub on its +x end (a cable's strain relief) when `stub`.
    fn housing(printed: bool, stub: bool) -> (Mesh, Vec3, Vec3) {
        let half = Vec3::new(0.03, 0.015, 0.01);
        let mut b = MeshBuilder::new();
        b.rounded_box(Frame::at(Vec3::ZERO), half, 0.001, 0.002, |p, n| {
            if printed && n.z > 0.9 && p.x > 0.015 {
                Vec3::new(0.9, 0.1, 0.1)
            } else {
                Vec3::ONE
            }
        });
        if stub {
            let s = Vec3::new(0.005, 0.004, 0.004);
            b.rounded_box(
                Frame::at(Vec3::new(0.035, 0.0, 0.0)),
                s,
                0.001,
                0.002,
                |_, _| Vec3::ONE,
            );
        }
        let (mesh, _) = b.finish();
        let half = if stub {
            Vec3::new(0.04, 0.015, 0.01)
        } else {
            half
        };
        // The box is centred on the housing with the stub: centre x 5 mm.
        let centre = if stub {
            Vec3::new(0.005, 0.0, 0.0)
        } else {
            Vec3::ZERO
        };
        (mesh, centre, half)
    }

    fn camera() -> Intrinsics {
        Intrinsics::new(600.0, 600.0, 320.0, 240.0, 640, 480)
    }

    /// Seen from above and a little from the side, 0.35 m away.
    fn truth() -> Pose {
        Pose::new(
            rotation_from_axis_angle(Vec3::X, PI - 0.5),
            Vec3::new(0.0, 0.0, 0.35),
        )
    }

    fn turned(axis: Vec3, angle: f32) -> Mat3 {
        truth().rotation * rotation_from_axis_angle(axis, angle)
    }

    #[test]
    fn a_plain_housing_turned_about_its_long_axis_looks_as_it_did() {
        let rule = LookAlikeRule::default();
        let (mesh, centre, half) = housing(false, false);
        let part = RigidPart::new(&mesh, centre, half).unwrap();
        let c = part.compare(&camera(), &truth(), turned(Vec3::X, PI), &rule);
        assert!(c.alike(&rule), "{c:?}");
        assert!(c.iou > 0.98 && c.depth_p95_mm < 0.5, "{c:?}");
        // The truth against itself: identical.
        let same = part.compare(&camera(), &truth(), truth().rotation, &rule);
        assert_eq!(
            (same.iou, same.depth_p95_mm, same.colour_mismatch),
            (1.0, 0.0, 0.0)
        );
    }

    #[test]
    fn a_print_on_the_visible_face_tells_the_turn_apart() {
        let rule = LookAlikeRule::default();
        let (mesh, centre, half) = housing(true, false);
        let part = RigidPart::new(&mesh, centre, half).unwrap();
        // About the long axis the print goes to the bottom, out of view: the colour differs.
        let c = part.compare(&camera(), &truth(), turned(Vec3::X, PI), &rule);
        assert!(!c.alike(&rule), "{c:?}");
        assert!(c.iou > 0.98 && c.colour_mismatch > 0.1, "{c:?}");
    }

    #[test]
    fn an_end_to_end_turn_moves_the_cable_stub() {
        let rule = LookAlikeRule::default();
        let (mesh, centre, half) = housing(false, true);
        let part = RigidPart::new(&mesh, centre, half).unwrap();
        // About the long axis the stub stays where it was.
        let c = part.compare(&camera(), &truth(), turned(Vec3::X, PI), &rule);
        assert!(c.alike(&rule), "{c:?}");
        // About the vertical axis the ends swap: silhouette and depth differ.
        let c = part.compare(&camera(), &truth(), turned(Vec3::Z, PI), &rule);
        assert!(!c.alike(&rule), "{c:?}");
        assert!(c.iou < 0.9, "{c:?}");
    }

    #[test]
    fn triangles_outside_the_box_are_not_the_part() {
        let (mesh, _, _) = housing(false, true);
        // A box around the stub only.
        let part = RigidPart::new(&mesh, Vec3::new(0.035, 0.0, 0.0), Vec3::splat(0.0045)).unwrap();
        assert!(part.mesh.triangles.len() < mesh.triangles.len() / 4);
        assert!(RigidPart::new(&mesh, Vec3::splat(1.0), Vec3::splat(0.01)).is_none());
    }
}
