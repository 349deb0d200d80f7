//! CPU reference ray caster: a triangle mesh in a bounding-volume hierarchy (binned SAH, built
//! once) and rays through pixel centres (OpenCV: pixel (u, v) is centred on integer
//! coordinates). It is the independent reference the GPU renderer is tested against and the
//! image generator of the synthetic demo data.
//!
//! Owns ray/triangle intersection and per-pixel attributes (camera-space z, triangle id, label,
//! interpolated normal and colour); owns no shading model and no file I/O.

use crate::geometry::{Intrinsics, Pose};
use crate::mesh::Mesh;
use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// Triangle id of a pixel no ray hit.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// SAH bins per axis: 16 is where build quality stops improving for meshes of this size.
const SAH_BINS: usize = 16;
/// Leaves hold at most this many triangles; below it a split costs more than it saves.
const MAX_LEAF_TRIANGLES: usize = 4;
/// Relative cost of one node traversal against one triangle test in the SAH.
const SAH_TRAVERSAL_COST: f32 = 1.0;
/// Barycentric slack so rays through a shared edge hit one of its two triangles: f32
/// Möller–Trumbore can reject both by ~1e-7 (a pixel seeing through a closed surface); 1e-5
/// overlaps them, and grows a 5 mm triangle by only 50 nm.
const EDGE_EPSILON: f32 = 1e-5;
/// Deepest BVH this builder makes is far below this (≈ 2·log2 n); the stack never overflows.
const TRAVERSAL_STACK: usize = 64;

#[derive(Debug, thiserror::Error)]
pub enum RayCastError {
    #[error("triangle {triangle} references vertex {index} but the mesh has {vertices} vertices")]
    IndexOutOfRange {
        triangle: usize,
        index: u32,
        vertices: usize,
    },
    #[error("{labels} triangle labels given for a mesh of {triangles} triangles")]
    LabelCount { labels: usize, triangles: usize },
}

/// One ray/triangle intersection: `origin + t · dir` with barycentrics (`b1`, `b2`) of the
/// triangle's second and third vertex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    pub t: f32,
    pub triangle: u32,
    pub barycentric: Vec2,
}

/// Per-pixel result of [`RayCaster::cast`], row-major, `width · height` entries each.
#[derive(Debug, Clone, PartialEq)]
pub struct RayCastImage {
    pub width: u32,
    pub height: u32,
    /// Camera-space z in metres; 0 where no triangle was hit.
    pub depth_m: Vec<f32>,
    /// Hit triangle index, or [`NO_TRIANGLE`].
    pub triangle: Vec<u32>,
    /// The hit triangle's label (see [`RayCaster::with_labels`]); 0 on a miss.
    pub label: Vec<u32>,
    /// Interpolated unit normal in the camera frame (zero on a miss).
    pub normal_camera: Vec<Vec3>,
    /// Interpolated vertex colour (sRGB in [0, 1]); white when the mesh has none, zero on a miss.
    pub color: Vec<Vec3>,
}

impl RayCastImage {
    /// Pixels whose label is `label` (e.g. a part mask), as 0/255.
    pub fn mask_of_label(&self, label: u32) -> Vec<u8> {
        self.label
            .iter()
            .zip(&self.triangle)
            .map(|(&l, &t)| {
                if t != NO_TRIANGLE && l == label {
                    255
                } else {
                    0
                }
            })
            .collect()
    }

    /// Pixels hit by any triangle, as 0/255.
    pub fn mask(&self) -> Vec<u8> {
        self.triangle
            .iter()
            .map(|&t| if t != NO_TRIANGLE { 255 } else { 0 })
            .collect()
    }
}

#[derive(Debug, Clone, Copy)]
struct Aabb {
    min: Vec3,
    max: Vec3,
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };
    fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }
    fn merge(&mut self, o: &Aabb) {
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
    }
    fn half_area(&self) -> f32 {
        let d = (self.max - self.min).max(Vec3::ZERO);
        d.x * d.y + d.y * d.z + d.z * d.x
    }
    /// Slab test; returns the entry distance when the ray meets the box before `t_max`.
    #[inline]
    fn hit(&self, origin: Vec3, inv_dir: Vec3, t_max: f32) -> Option<f32> {
        let t0 = (self.min - origin) * inv_dir;
        let t1 = (self.max - origin) * inv_dir;
        let near = t0.min(t1).max_element().max(0.0);
        let far = t0.max(t1).min_element().min(t_max);
        (near <= far).then_some(near)
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Aabb,
    /// Leaf: first index into `order`; interior: index of the left child (right = left + 1).
    first_or_left: u32,
    /// Leaf: triangle count (> 0); interior: 0.
    count: u32,
}

/// A triangle mesh prepared for ray queries in its own frame.
#[derive(Debug, Clone)]
pub struct RayCaster {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    colors: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    labels: Vec<u32>,
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl RayCaster {
    /// Builds the BVH over `mesh`; every triangle is labelled 0.
    pub fn new(mesh: &Mesh) -> Result<Self, RayCastError> {
        Self::with_labels(mesh, vec![0; mesh.triangles.len()])
    }

    /// Builds the BVH over `mesh` with one label per triangle (e.g. a part or instance id),
    /// reported per pixel by [`RayCaster::cast`].
    pub fn with_labels(mesh: &Mesh, labels: Vec<u32>) -> Result<Self, RayCastError> {
        if labels.len() != mesh.triangles.len() {
            return Err(RayCastError::LabelCount {
                labels: labels.len(),
                triangles: mesh.triangles.len(),
            });
        }
        let n = mesh.positions.len();
        for (i, tri) in mesh.triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&k| k as usize >= n) {
                return Err(RayCastError::IndexOutOfRange {
                    triangle: i,
                    index: bad,
                    vertices: n,
                });
            }
        }
        let mut caster = RayCaster {
            positions: mesh.positions.clone(),
            normals: if mesh.normals.len() == n {
                mesh.normals.clone()
            } else {
                Vec::new()
            },
            colors: if mesh.colors.len() == n {
                mesh.colors.clone()
            } else {
                Vec::new()
            },
            triangles: mesh.triangles.clone(),
            labels,
            nodes: Vec::new(),
            order: Vec::new(),
        };
        caster.build();
        Ok(caster)
    }

    /// Vertex positions (mesh frame).
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Triangles as vertex indices, in the mesh's order (triangle ids index this).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Label of triangle `triangle` (as given to [`RayCaster::with_labels`]).
    pub fn label(&self, triangle: u32) -> u32 {
        self.labels.get(triangle as usize).copied().unwrap_or(0)
    }

    /// The mesh's axis-aligned bounds `(min, max)`, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        self.nodes.first().map(|n| (n.bounds.min, n.bounds.max))
    }

    fn build(&mut self) {
        let tri_count = self.triangles.len();
        if tri_count == 0 {
            return;
        }
        let mut boxes = Vec::with_capacity(tri_count);
        let mut centroids = Vec::with_capacity(tri_count);
        for t in &self.triangles {
            let mut b = Aabb::EMPTY;
            for &k in t {
                b.grow(self.positions[k as usize]);
            }
            centroids.push((b.min + b.max) * 0.5);
            boxes.push(b);
        }
        self.order = (0..tri_count as u32).collect();
        self.nodes = Vec::with_capacity(2 * tri_count / MAX_LEAF_TRIANGLES + 1);
        self.nodes.push(Node {
            bounds: Aabb::EMPTY,
            first_or_left: 0,
            count: tri_count as u32,
        });
        // Explicit work list instead of recursion: deterministic, no stack depth concerns.
        let mut work = vec![0usize];
        while let Some(ni) = work.pop() {
            let first = self.nodes[ni].first_or_left as usize;
            let count = self.nodes[ni].count as usize;
            let mut bounds = Aabb::EMPTY;
            let mut cbounds = Aabb::EMPTY;
            for &t in &self.order[first..first + count] {
                bounds.merge(&boxes[t as usize]);
                cbounds.grow(centroids[t as usize]);
            }
            self.nodes[ni].bounds = bounds;
            if count <= MAX_LEAF_TRIANGLES {
                continue;
            }
            let Some((axis, split_pos)) = best_split(
                &self.order[first..first + count],
                &boxes,
                &centroids,
                &cbounds,
                bounds.half_area(),
            ) else {
                continue;
            };
            // Partition in place: triangles with centroid below the split go left.
            let slice = &mut self.order[first..first + count];
            let mut left = 0;
            for i in 0..slice.len() {
                if centroids[slice[i] as usize][axis] < split_pos {
                    slice.swap(i, left);
                    left += 1;
                }
            }
            if left == 0 || left == count {
                continue;
            }
            let li = self.nodes.len();
            self.nodes.push(Node {
                bounds: Aabb::EMPTY,
                first_or_left: first as u32,
                count: left as u32,
            });
            self.nodes.push(Node {
                bounds: Aabb::EMPTY,
                first_or_left: (first + left) as u32,
                count: (count - left) as u32,
            });
            self.nodes[ni].first_or_left = li as u32;
            self.nodes[ni].count = 0;
            work.push(li + 1);
            work.push(li);
        }
    }

    /// Möller–Trumbore; `Some((t, b1, b2))` for a front- or back-facing hit in `(0, t_max)`.
    #[inline]
    fn intersect_triangle(&self, tri: u32, origin: Vec3, dir: Vec3) -> Option<(f32, f32, f32)> {
        let [a, b, c] = self.triangles[tri as usize];
        let p0 = self.positions[a as usize];
        let e1 = self.positions[b as usize] - p0;
        let e2 = self.positions[c as usize] - p0;
        let pvec = dir.cross(e2);
        let det = e1.dot(pvec);
        if det.abs() < f32::MIN_POSITIVE {
            return None;
        }
        let inv = 1.0 / det;
        let tvec = origin - p0;
        let u = tvec.dot(pvec) * inv;
        if !(-EDGE_EPSILON..=1.0 + EDGE_EPSILON).contains(&u) {
            return None;
        }
        let qvec = tvec.cross(e1);
        let v = dir.dot(qvec) * inv;
        if v < -EDGE_EPSILON || u + v > 1.0 + EDGE_EPSILON {
            return None;
        }
        let t = e2.dot(qvec) * inv;
        (t > 0.0).then_some((t, u, v))
    }

    /// The nearest hit of the ray `origin + t · dir` with `0 < t < t_max` (`dir` need not be
    /// unit length; `t` is in units of `dir`).
    pub fn intersect(&self, origin: Vec3, dir: Vec3, t_max: f32) -> Option<RayHit> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv_dir = dir.recip();
        let mut best: Option<RayHit> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; TRAVERSAL_STACK];
        let mut sp = 0usize;
        self.nodes[0].bounds.hit(origin, inv_dir, t_best)?;
        let mut current = 0u32;
        loop {
            let node = &self.nodes[current as usize];
            if node.count > 0 {
                let first = node.first_or_left as usize;
                for &tri in &self.order[first..first + node.count as usize] {
                    if let Some((t, u, v)) = self.intersect_triangle(tri, origin, dir) {
                        if t < t_best {
                            t_best = t;
                            best = Some(RayHit {
                                t,
                                triangle: tri,
                                barycentric: Vec2::new(u, v),
                            });
                        }
                    }
                }
            } else {
                let l = node.first_or_left;
                let hl = self.nodes[l as usize].bounds.hit(origin, inv_dir, t_best);
                let hr = self.nodes[l as usize + 1]
                    .bounds
                    .hit(origin, inv_dir, t_best);
                match (hl, hr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, l + 1) } else { (l + 1, l) };
                        if sp < TRAVERSAL_STACK {
                            stack[sp] = far;
                            sp += 1;
                        }
                        current = near;
                        continue;
                    }
                    (Some(_), None) => {
                        current = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        current = l + 1;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next subtree that can still hold a nearer hit.
            loop {
                if sp == 0 {
                    return best;
                }
                sp -= 1;
                let cand = stack[sp];
                if self.nodes[cand as usize]
                    .bounds
                    .hit(origin, inv_dir, t_best)
                    .is_some()
                {
                    current = cand;
                    break;
                }
            }
        }
    }

    /// Whether anything blocks the ray within `(0, t_max)` (shadow rays): stops at the first
    /// hit instead of looking for the nearest.
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        let inv_dir = dir.recip();
        let mut stack = [0u32; TRAVERSAL_STACK];
        let mut sp = 0usize;
        if self.nodes[0].bounds.hit(origin, inv_dir, t_max).is_none() {
            return false;
        }
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if node.count > 0 {
                let first = node.first_or_left as usize;
                for &tri in &self.order[first..first + node.count as usize] {
                    if let Some((t, _, _)) = self.intersect_triangle(tri, origin, dir) {
                        if t < t_max {
                            return true;
                        }
                    }
                }
            } else {
                for child in [node.first_or_left, node.first_or_left + 1] {
                    if sp < TRAVERSAL_STACK
                        && self.nodes[child as usize]
                            .bounds
                            .hit(origin, inv_dir, t_max)
                            .is_some()
                    {
                        stack[sp] = child;
                        sp += 1;
                    }
                }
            }
        }
        false
    }

    /// The interpolated unit normal (mesh frame) at a hit; the geometric normal when the
    /// mesh has no vertex normals. Oriented as stored, not flipped towards the ray.
    pub fn normal_at(&self, hit: &RayHit) -> Vec3 {
        let [a, b, c] = self.triangles[hit.triangle as usize];
        let (u, v) = (hit.barycentric.x, hit.barycentric.y);
        let n = if self.normals.is_empty() {
            let p0 = self.positions[a as usize];
            (self.positions[b as usize] - p0).cross(self.positions[c as usize] - p0)
        } else {
            self.normals[a as usize] * (1.0 - u - v)
                + self.normals[b as usize] * u
                + self.normals[c as usize] * v
        };
        n.normalize_or_zero()
    }

    /// The geometric (face) unit normal of a triangle, by its winding.
    pub fn face_normal(&self, triangle: u32) -> Vec3 {
        let [a, b, c] = self.triangles[triangle as usize];
        let p0 = self.positions[a as usize];
        (self.positions[b as usize] - p0)
            .cross(self.positions[c as usize] - p0)
            .normalize_or_zero()
    }

    /// The interpolated vertex colour at a hit (white when the mesh has none).
    pub fn color_at(&self, hit: &RayHit) -> Vec3 {
        if self.colors.is_empty() {
            return Vec3::ONE;
        }
        let [a, b, c] = self.triangles[hit.triangle as usize];
        let (u, v) = (hit.barycentric.x, hit.barycentric.y);
        self.colors[a as usize] * (1.0 - u - v)
            + self.colors[b as usize] * u
            + self.colors[c as usize] * v
    }

    /// Pixel rectangle `(u0, v0, u1, v1)` (inclusive) that can see the mesh, or `None` if it
    /// is off-screen; the whole image when the mesh reaches behind the camera.
    pub fn screen_box(
        &self,
        k: &Intrinsics,
        camera_from_mesh: &Pose,
    ) -> Option<(u32, u32, u32, u32)> {
        let (lo, hi) = self.bounds()?;
        let full = Some((0, 0, k.width.saturating_sub(1), k.height.saturating_sub(1)));
        let mut umin = f32::INFINITY;
        let mut umax = f32::NEG_INFINITY;
        let mut vmin = f32::INFINITY;
        let mut vmax = f32::NEG_INFINITY;
        for i in 0..8 {
            let corner = Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            );
            let p = camera_from_mesh.transform_point(corner);
            if p.z <= 1e-6 {
                return full;
            }
            let uv = Vec2::new(k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
            umin = umin.min(uv.x);
            umax = umax.max(uv.x);
            vmin = vmin.min(uv.y);
            vmax = vmax.max(uv.y);
        }
        let w = k.width as f32;
        let h = k.height as f32;
        if umax < -1.0 || vmax < -1.0 || umin > w || vmin > h {
            return None;
        }
        // One pixel of margin: the box of the corners bounds the projection exactly, but
        // pixel-centre rounding should never be the reason a pixel is skipped.
        let u0 = (umin.floor() - 1.0).clamp(0.0, w - 1.0) as u32;
        let u1 = (umax.ceil() + 1.0).clamp(0.0, w - 1.0) as u32;
        let v0 = (vmin.floor() - 1.0).clamp(0.0, h - 1.0) as u32;
        let v1 = (vmax.ceil() + 1.0).clamp(0.0, h - 1.0) as u32;
        Some((u0, v0, u1, v1))
    }

    /// Casts one ray per pixel centre of a `k.width × k.height` image with the mesh at
    /// `camera_from_mesh`. Rows run in parallel; the result does not depend on thread count.
    pub fn cast(&self, k: &Intrinsics, camera_from_mesh: &Pose) -> RayCastImage {
        let (w, h) = (k.width as usize, k.height as usize);
        let mut img = RayCastImage {
            width: k.width,
            height: k.height,
            depth_m: vec![0.0; w * h],
            triangle: vec![NO_TRIANGLE; w * h],
            label: vec![0; w * h],
            normal_camera: vec![Vec3::ZERO; w * h],
            color: vec![Vec3::ZERO; w * h],
        };
        let Some((u0, v0, u1, v1)) = self.screen_box(k, camera_from_mesh) else {
            return img;
        };
        let mesh_from_camera = camera_from_mesh.inverse();
        let origin = mesh_from_camera.translation;
        let rows: Vec<(usize, Vec<(usize, RayHit)>)> = (v0 as usize..=v1 as usize)
            .into_par_iter()
            .map(|v| {
                let mut hits = Vec::new();
                for u in u0 as usize..=u1 as usize {
                    // Camera-frame direction with z = 1, so the hit's t is camera-space z.
                    let d_cam = k.ray(Vec2::new(u as f32, v as f32));
                    let d = mesh_from_camera.transform_vector(d_cam);
                    if let Some(hit) = self.intersect(origin, d, f32::INFINITY) {
                        hits.push((u, hit));
                    }
                }
                (v, hits)
            })
            .collect();
        for (v, hits) in rows {
            for (u, hit) in hits {
                let i = v * w + u;
                img.depth_m[i] = hit.t;
                img.triangle[i] = hit.triangle;
                img.label[i] = self.label(hit.triangle);
                img.normal_camera[i] = camera_from_mesh
                    .transform_vector(self.normal_at(&hit))
                    .normalize_or_zero();
                img.color[i] = self.color_at(&hit);
            }
        }
        img
    }
}

/// Binned SAH split of `tris`: `(axis, centroid position)` or `None` when a leaf is cheaper.
fn best_split(
    tris: &[u32],
    boxes: &[Aabb],
    centroids: &[Vec3],
    cbounds: &Aabb,
    parent_half_area: f32,
) -> Option<(usize, f32)> {
    let mut best: Option<(usize, f32, f32)> = None;
    for axis in [0usize, 1, 2] {
        let lo = cbounds.min[axis];
        let extent = cbounds.max[axis] - lo;
        if extent <= 0.0 {
            continue;
        }
        let scale = SAH_BINS as f32 / extent;
        let mut bin_box = [Aabb::EMPTY; SAH_BINS];
        let mut bin_count = [0usize; SAH_BINS];
        for &t in tris {
            let b = (((centroids[t as usize][axis] - lo) * scale) as usize).min(SAH_BINS - 1);
            bin_box[b].merge(&boxes[t as usize]);
            bin_count[b] += 1;
        }
        // Sweep from the right to get the cost of every right side, then from the left.
        let mut right_area = [0.0f32; SAH_BINS];
        let mut right_count = [0usize; SAH_BINS];
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for i in (1..SAH_BINS).rev() {
            acc.merge(&bin_box[i]);
            n += bin_count[i];
            right_area[i] = acc.half_area();
            right_count[i] = n;
        }
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for i in 0..SAH_BINS - 1 {
            acc.merge(&bin_box[i]);
            n += bin_count[i];
            let nr = right_count[i + 1];
            if n == 0 || nr == 0 {
                continue;
            }
            let cost = acc.half_area() * n as f32 + right_area[i + 1] * nr as f32;
            if best.is_none_or(|(_, _, c)| cost < c) {
                best = Some((axis, lo + (i + 1) as f32 / scale, cost));
            }
        }
    }
    let (axis, pos, cost) = best?;
    let leaf_cost = parent_half_area * tris.len() as f32;
    let split_cost = SAH_TRAVERSAL_COST * parent_half_area + cost;
    (split_cost < leaf_cost || tris.len() > 4 * MAX_LEAF_TRIANGLES).then_some((axis, pos))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Mat3;

    /// A unit-size axis-aligned box centred at the origin, 12 triangles, outward winding.
    fn cube(half: f32) -> Mesh {
        let mut positions = Vec::new();
        let mut normals = Vec::new();
        let mut triangles = Vec::new();
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let n = Vec3::from_array({
                    let mut a = [0.0; 3];
                    a[axis] = sign;
                    a
                });
                let u = Vec3::from_array({
                    let mut a = [0.0; 3];
                    a[(axis + 1) % 3] = 1.0;
                    a
                });
                let v = n.cross(u);
                let base = positions.len() as u32;
                for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                    positions.push((n + u * a + v * b) * half);
                    normals.push(n);
                }
                triangles.push([base, base + 1, base + 2]);
                triangles.push([base, base + 2, base + 3]);
            }
        }
        Mesh {
            positions,
            normals,
            triangles,
            ..Default::default()
        }
    }

    fn camera() -> Intrinsics {
        Intrinsics::new(600.0, 600.0, 319.5, 239.5, 640, 480)
    }

    #[test]
    fn cube_face_depth_is_exact_at_the_centre_pixel() {
        let rc = RayCaster::new(&cube(0.05)).unwrap();
        let pose = Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.0, 0.3));
        let img = rc.cast(&camera(), &pose);
        // Pixel centres (319, 239) and (320, 240) straddle the optical axis; the near face is
        // at z = 0.3 − 0.05.
        let i = 239 * 640 + 319;
        assert!((img.depth_m[i] - 0.25).abs() < 5e-8, "{}", img.depth_m[i]);
        assert!((img.normal_camera[i] - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-6);
    }

    #[test]
    fn cube_silhouette_edges_follow_pixel_centres() {
        let rc = RayCaster::new(&cube(0.05)).unwrap();
        let pose = Pose::new(Mat3::IDENTITY, Vec3::new(0.0, 0.0, 0.3));
        let img = rc.cast(&camera(), &pose);
        // The near face spans x ∈ [−0.05, 0.05] at z = 0.25 → u = 319.5 ± 120. Pixel centres
        // 199.5 … 439.5 are exactly on the edge; 200 and 439 are well inside, 199 and 440 out.
        let row = 239 * 640;
        assert!(img.depth_m[row + 200] > 0.0);
        assert!(img.depth_m[row + 439] > 0.0);
        assert_eq!(img.depth_m[row + 199], 0.0);
        assert_eq!(img.depth_m[row + 440], 0.0);
        let hits = img.depth_m.iter().filter(|&&d| d > 0.0).count();
        assert_eq!(hits, 240 * 240);
    }

    #[test]
    fn bvh_agrees_with_brute_force_on_many_triangles() {
        // A bumpy grid: enough triangles for a deep tree.
        let n = 40;
        let mut mesh = Mesh::default();
        for j in 0..=n {
            for i in 0..=n {
                let x = i as f32 / n as f32 - 0.5;
                let y = j as f32 / n as f32 - 0.5;
                mesh.positions
                    .push(Vec3::new(x, y, 0.05 * (7.0 * x).sin() * (5.0 * y).cos()));
                mesh.normals.push(Vec3::Z);
            }
        }
        for j in 0..n {
            for i in 0..n {
                let a = (j * (n + 1) + i) as u32;
                let b = a + 1;
                let c = a + (n + 1) as u32;
                mesh.triangles.push([a, b, c + 1]);
                mesh.triangles.push([a, c + 1, c]);
            }
        }
        let rc = RayCaster::new(&mesh).unwrap();
        let origin = Vec3::new(0.03, -0.02, 1.0);
        for s in 0..200 {
            let a = s as f32 * 0.137;
            let dir = Vec3::new(0.4 * a.sin(), 0.4 * (1.3 * a).cos(), -1.0);
            let got = rc.intersect(origin, dir, f32::INFINITY).map(|h| h.t);
            let mut want: Option<f32> = None;
            for t in 0..mesh.triangles.len() as u32 {
                if let Some((tt, _, _)) = rc.intersect_triangle(t, origin, dir) {
                    want = Some(want.map_or(tt, |w: f32| w.min(tt)));
                }
            }
            assert_eq!(got, want, "ray {s}");
        }
    }

    #[test]
    fn occlusion_sees_the_cube_between_two_points_only() {
        let rc = RayCaster::new(&cube(0.05)).unwrap();
        let from = Vec3::new(0.0, 0.0, -0.2);
        assert!(rc.occluded(from, Vec3::Z, 1.0));
        // Stops short of the cube's near face at z = −0.05.
        assert!(!rc.occluded(from, Vec3::Z, 0.149));
        assert!(!rc.occluded(from, Vec3::X, 1.0));
    }

    #[test]
    fn labels_must_match_triangle_count() {
        let err = RayCaster::with_labels(&cube(0.1), vec![1; 3]).unwrap_err();
        assert!(err.to_string().contains("3 triangle labels"), "{err}");
    }
}
