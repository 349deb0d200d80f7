//! Exact intersection-over-union of two oriented boxes (the NOCS family's 3D IoU of the model's
//! bounding box at the estimated and at the true pose).
//!
//! The intersection of two boxes is the convex polyhedron of points inside all 12 face
//! half-spaces. Its vertices are the feasible intersections of plane triples; each face plane
//! then holds a convex polygon of those vertices, and the volume is the sum of the pyramids
//! from an interior point to each face (area · height / 3). Exact up to floating point, and it
//! never misses a thin sliver the way a sampling grid would.

use crate::geometry::Pose;
use crate::mesh::Bounds;
use glam::{DMat3, DVec3};

/// A box with its own axes: `centre + axes · (s ⊙ half)` for s ∈ [-1, 1]³.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    pub centre: DVec3,
    /// Columns are the box's unit axes.
    pub axes: DMat3,
    pub half: DVec3,
}

impl OrientedBox {
    /// A model-frame axis-aligned box placed by `frame_from_model`.
    pub fn from_bounds(bounds: &Bounds, frame_from_model: &Pose) -> OrientedBox {
        let centre = frame_from_model.transform_point(bounds.center());
        OrientedBox {
            centre: centre.as_dvec3(),
            axes: frame_from_model.rotation.as_dmat3(),
            half: (bounds.size * 0.5).as_dvec3(),
        }
    }

    pub fn volume(&self) -> f64 {
        8.0 * self.half.x * self.half.y * self.half.z
    }

    /// The six face planes as (outward unit normal n, offset d): inside is n·x ≤ d.
    fn planes(&self) -> [(DVec3, f64); 6] {
        let mut out = [(DVec3::ZERO, 0.0); 6];
        for i in 0..3 {
            let axis = self.axes.col(i).normalize_or_zero();
            let c = axis.dot(self.centre);
            out[2 * i] = (axis, c + self.half[i]);
            out[2 * i + 1] = (-axis, -c + self.half[i]);
        }
        out
    }
}

/// Volume of the intersection of two oriented boxes (same units as their sizes, cubed).
pub fn intersection_volume(a: &OrientedBox, b: &OrientedBox) -> f64 {
    let planes: Vec<(DVec3, f64)> = a.planes().into_iter().chain(b.planes()).collect();
    // Tolerance relative to the boxes' size: poses come from f32 (≈1e-7 relative), so nearly
    // coincident faces (a quarter turn, equal poses) differ by that much, not by f64 ulps.
    let scale = (a.half + b.half).max_element().max(1e-12);
    let eps = 1e-6 * scale;
    let mut vertices: Vec<DVec3> = Vec::new();
    for i in 0..planes.len() {
        for j in i + 1..planes.len() {
            for k in j + 1..planes.len() {
                let (n1, d1) = planes[i];
                let (n2, d2) = planes[j];
                let (n3, d3) = planes[k];
                let det = n1.dot(n2.cross(n3));
                if det.abs() < 1e-12 {
                    continue;
                }
                let x = (d1 * n2.cross(n3) + d2 * n3.cross(n1) + d3 * n1.cross(n2)) / det;
                if planes.iter().all(|(n, d)| n.dot(x) <= d + eps)
                    && !vertices.iter().any(|v| v.distance(x) < eps * 10.0)
                {
                    vertices.push(x);
                }
            }
        }
    }
    if vertices.len() < 4 {
        return 0.0;
    }
    let interior = vertices.iter().copied().sum::<DVec3>() / vertices.len() as f64;
    let mut volume = 0.0;
    let mut seen: Vec<(DVec3, f64)> = Vec::new();
    for &(n, d) in &planes {
        // Coincident faces of the two boxes (e.g. identical poses) bound the same polygon;
        // count it once.
        if seen
            .iter()
            .any(|(m, e)| m.dot(n) > 1.0 - 1e-12 && (e - d).abs() < eps * 10.0)
        {
            continue;
        }
        seen.push((n, d));
        let on: Vec<DVec3> = vertices
            .iter()
            .copied()
            .filter(|v| (n.dot(*v) - d).abs() < eps * 10.0)
            .collect();
        if on.len() < 3 {
            continue;
        }
        let c = on.iter().copied().sum::<DVec3>() / on.len() as f64;
        let u = n.any_orthonormal_vector();
        let w = n.cross(u);
        let mut ordered: Vec<(f64, DVec3)> = on
            .iter()
            .map(|p| ((*p - c).dot(w).atan2((*p - c).dot(u)), *p))
            .collect();
        ordered.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut twice_area = DVec3::ZERO;
        for idx in 0..ordered.len() {
            let p = ordered[idx].1 - c;
            let q = ordered[(idx + 1) % ordered.len()].1 - c;
            twice_area += p.cross(q);
        }
        let area = 0.5 * twice_area.dot(n).abs();
        let height = (d - n.dot(interior)).max(0.0);
        volume += area * height / 3.0;
    }
    volume
}

/// IoU of two oriented boxes in [0, 1]; 0 when either has no volume.
pub fn box_iou(a: &OrientedBox, b: &OrientedBox) -> f64 {
    let (va, vb) = (a.volume(), b.volume());
    if va <= 0.0 || vb <= 0.0 {
        return 0.0;
    }
    let inter = intersection_volume(a, b).clamp(0.0, va.min(vb));
    inter / (va + vb - inter)
}

/// 3D IoU of the model's bounding box at the estimated pose vs. the true pose.
pub fn pose_box_iou(bounds: &Bounds, camera_from_est: &Pose, camera_from_true: &Pose) -> f64 {
    box_iou(
        &OrientedBox::from_bounds(bounds, camera_from_est),
        &OrientedBox::from_bounds(bounds, camera_from_true),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation_from_axis_angle;
    use glam::{Mat3, Vec3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn bounds() -> Bounds {
        Bounds {
            min: Vec3::new(-0.05, -0.03, -0.02),
            size: Vec3::new(0.10, 0.06, 0.04),
        }
    }

    #[test]
    fn identical_boxes_have_iou_one() {
        let p = Pose::new(
            rotation_from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 0.7),
            Vec3::new(0.01, 0.02, 0.3),
        );
        assert!((pose_box_iou(&bounds(), &p, &p) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn half_shift_along_x_gives_one_third() {
        // Overlap is half of each box: 0.5 / (2 − 0.5) = 1/3.
        let a = Pose::IDENTITY;
        let b = Pose::new(Mat3::IDENTITY, Vec3::new(0.05, 0.0, 0.0));
        assert!((pose_box_iou(&bounds(), &a, &b) - 1.0 / 3.0).abs() < 1e-9);
        let far = Pose::new(Mat3::IDENTITY, Vec3::new(0.2, 0.0, 0.0));
        assert_eq!(pose_box_iou(&bounds(), &a, &far), 0.0);
    }

    #[test]
    fn a_quarter_turn_of_a_cube_is_the_same_box_and_of_a_slab_is_not() {
        let cube = Bounds {
            min: Vec3::splat(-0.02),
            size: Vec3::splat(0.04),
        };
        let turn = Pose::new(
            rotation_from_axis_angle(Vec3::Z, std::f32::consts::FRAC_PI_2),
            Vec3::ZERO,
        );
        assert!((pose_box_iou(&cube, &Pose::IDENTITY, &turn) - 1.0).abs() < 1e-6);
        // 0.10 × 0.06 turned by 90°: overlap 0.06 × 0.06 → 36 / (60 + 60 − 36) = 3/7.
        let iou = pose_box_iou(&bounds(), &Pose::IDENTITY, &turn);
        assert!((iou - 3.0 / 7.0).abs() < 1e-6, "{iou}");
    }

    #[test]
    fn agrees_with_monte_carlo_on_random_poses() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let b = bounds();
        for _ in 0..5 {
            let axis = Vec3::new(rng.random(), rng.random(), rng.random()) - 0.5;
            let rel = Pose::new(
                rotation_from_axis_angle(axis.normalize(), rng.random_range(0.0..1.5)),
                (Vec3::new(rng.random(), rng.random(), rng.random()) - 0.5) * 0.04,
            );
            let exact = pose_box_iou(&b, &Pose::IDENTITY, &rel);
            // Sample the first box; the fraction inside the second estimates inter / va.
            let inv = rel.inverse();
            let samples = 200_000;
            let mut inside = 0usize;
            for _ in 0..samples {
                let p = b.min + Vec3::new(rng.random(), rng.random(), rng.random()) * b.size;
                let q = inv.transform_point(p);
                let lo = b.min - Vec3::splat(1e-7);
                let hi = b.max() + Vec3::splat(1e-7);
                if q.cmpge(lo).all() && q.cmple(hi).all() {
                    inside += 1;
                }
            }
            let frac = inside as f64 / samples as f64;
            let mc = frac / (2.0 - frac);
            assert!((exact - mc).abs() < 0.01, "exact {exact} vs sampled {mc}");
        }
    }
}
