//! A small procedural mesh builder: rounded boxes, lathed solids, swept tubes and ribbons and
//! parametric grids, each closed and wound outwards, with vertex colours and one label per
//! triangle (the part it belongs to). Used only by the demo object and scene generators.

use crate::mesh::Mesh;
use glam::{Mat3, Vec2, Vec3};

/// Triangles with less area than this (m²) are dropped: they come from coincident grid rows
/// (crease duplicates, lathe poles) and carry no surface.
const DEGENERATE_AREA_M2: f32 = 1e-14;

#[derive(Debug, Default, Clone)]
pub struct MeshBuilder {
    pub mesh: Mesh,
    /// One label per triangle.
    pub labels: Vec<u32>,
    /// Vertices whose normal was given analytically (kept when the rest are computed).
    fixed_normal: Vec<bool>,
    label: u32,
}

/// A rigid placement of a primitive: `world = rotation · local + centre`.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub rotation: Mat3,
    pub centre: Vec3,
}

impl Frame {
    pub fn at(centre: Vec3) -> Self {
        Frame {
            rotation: Mat3::IDENTITY,
            centre,
        }
    }
    pub fn new(rotation: Mat3, centre: Vec3) -> Self {
        Frame { rotation, centre }
    }
    pub fn point(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.centre
    }
}

impl MeshBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn set_label(&mut self, label: u32) {
        self.label = label;
    }

    fn vertex(&mut self, p: Vec3, normal: Option<Vec3>, colour: Vec3) -> u32 {
        self.mesh.positions.push(p);
        self.mesh.normals.push(normal.unwrap_or(Vec3::Z));
        self.fixed_normal.push(normal.is_some());
        self.mesh.colors.push(colour.clamp(Vec3::ZERO, Vec3::ONE));
        (self.mesh.positions.len() - 1) as u32
    }

    fn tri(&mut self, a: u32, b: u32, c: u32) {
        let p = &self.mesh.positions;
        let area2 = (p[b as usize] - p[a as usize])
            .cross(p[c as usize] - p[a as usize])
            .length_squared();
        if area2 < 4.0 * DEGENERATE_AREA_M2 * DEGENERATE_AREA_M2 {
            return;
        }
        self.mesh.triangles.push([a, b, c]);
        self.labels.push(self.label);
    }

    /// A `rows × cols` grid of vertices from `f(i, j) -> (position, analytic normal, colour)`,
    /// joined by quads. `wrap` joins the last column to the first. Triangles are wound so the
    /// face normal is `∂P/∂j × ∂P/∂i`, reversed with `flip`.
    pub fn grid(
        &mut self,
        rows: usize,
        cols: usize,
        wrap: bool,
        flip: bool,
        mut f: impl FnMut(usize, usize) -> (Vec3, Option<Vec3>, Vec3),
    ) {
        let base = self.mesh.positions.len() as u32;
        for i in 0..rows {
            for j in 0..cols {
                let (p, n, c) = f(i, j);
                self.vertex(p, n, c);
            }
        }
        let idx = |i: usize, j: usize| base + (i * cols + j % cols) as u32;
        let jmax = if wrap { cols } else { cols.saturating_sub(1) };
        for i in 0..rows.saturating_sub(1) {
            for j in 0..jmax {
                let (a, b, c, d) = (idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j));
                if flip {
                    self.tri(a, c, b);
                    self.tri(a, d, c);
                } else {
                    self.tri(a, b, c);
                    self.tri(a, c, d);
                }
            }
        }
    }

    /// A box of half extents `half` with edges rounded by `radius`, about `frame`; about
    /// `cell` metres between vertices. `colour(local_point, local_normal)`.
    pub fn rounded_box(
        &mut self,
        frame: Frame,
        half: Vec3,
        radius: f32,
        cell: f32,
        colour: impl Fn(Vec3, Vec3) -> Vec3,
    ) {
        let radius = radius.min(half.min_element() * 0.999);
        let inner = half - Vec3::splat(radius);
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let mut n = Vec3::ZERO;
                n[axis] = sign;
                // (u, v, n) right-handed so that ∂j × ∂i along (u, v) points along n.
                let mut u = Vec3::ZERO;
                u[(axis + 1) % 3] = 1.0;
                let v = n.cross(u);
                let hu = (u * half).abs().max_element();
                let hv = (v * half).abs().max_element();
                let hn = half[axis];
                let nu = ((2.0 * hu / cell).ceil() as usize).max(2) + 1;
                let nv = ((2.0 * hv / cell).ceil() as usize).max(2) + 1;
                self.grid(nv, nu, false, false, |i, j| {
                    let s = -1.0 + 2.0 * j as f32 / (nu - 1) as f32;
                    let t = -1.0 + 2.0 * i as f32 / (nv - 1) as f32;
                    let p = n * hn + u * (s * hu) + v * (t * hv);
                    let q = p.clamp(-inner, inner);
                    let d = p - q;
                    let normal = d.try_normalize().unwrap_or(n);
                    let local = q + normal * radius;
                    (
                        frame.point(local),
                        Some(frame.rotation * normal),
                        colour(local, normal),
                    )
                });
            }
        }
    }

    /// The lathe profile (radius, z) of a closed cylinder of radius `r` and `height`, creased at
    /// both rims.
    pub fn cylinder_profile(r: f32, height: f32) -> [(f32, f32); 6] {
        [
            (0.0, 0.0),
            (r, 0.0),
            (r, 0.0),
            (r, height),
            (r, height),
            (0.0, height),
        ]
    }

    /// A solid of revolution about `frame`'s z axis. The profile runs from the bottom pole to
    /// the top pole: `profile(i, angle_rad) -> (radius, z, colour)` for `i < profile_points`.
    /// Repeat a profile point to make a crease there.
    pub fn lathe(
        &mut self,
        frame: Frame,
        profile_points: usize,
        segments: usize,
        profile: impl Fn(usize, f32) -> (f32, f32, Vec3),
    ) {
        self.grid(profile_points, segments, true, false, |i, j| {
            let a = j as f32 / segments as f32 * std::f32::consts::TAU;
            let (r, z, c) = profile(i, a);
            (frame.point(Vec3::new(r * a.cos(), r * a.sin(), z)), None, c)
        });
    }

    /// Sweeps a closed section (counter-clockwise in the (side, up) plane) along `path`, with
    /// `up` giving each point's up direction (made orthogonal to the tangent), and closes both
    /// ends. `colour(path_index, section_index)`. Repeat a section point to make a crease.
    pub fn sweep(
        &mut self,
        path: &[Vec3],
        up: &[Vec3],
        section: &[Vec2],
        colour: impl Fn(usize, usize) -> Vec3,
    ) {
        if path.len() < 2 || up.len() != path.len() || section.len() < 3 {
            return;
        }
        let frames: Vec<(Vec3, Vec3, Vec3)> = (0..path.len())
            .map(|k| {
                let prev = path[k.saturating_sub(1)];
                let next = path[(k + 1).min(path.len() - 1)];
                let t = (next - prev).normalize_or(Vec3::X);
                let b = (up[k] - t * up[k].dot(t)).normalize_or(t.any_orthonormal_vector());
                // side × up = tangent, so a counter-clockwise section faces outwards.
                let n = b.cross(t);
                (t, n, b)
            })
            .collect();
        let ring = |k: usize, s: Vec2| path[k] + frames[k].1 * s.x + frames[k].2 * s.y;
        self.grid(path.len(), section.len(), true, false, |i, j| {
            (ring(i, section[j]), None, colour(i, j))
        });
        // End caps as fans; the centre carries the cap's own normal.
        for (k, sign) in [(0usize, -1.0f32), (path.len() - 1, 1.0)] {
            let normal = frames[k].0 * sign;
            let centre = self.vertex(path[k], Some(normal), colour(k, 0));
            let first = self.mesh.positions.len() as u32;
            for (j, s) in section.iter().enumerate() {
                self.vertex(ring(k, *s), Some(normal), colour(k, j));
            }
            let m = section.len() as u32;
            for j in 0..m {
                let (a, b) = (first + j, first + (j + 1) % m);
                if sign > 0.0 {
                    self.tri(centre, a, b);
                } else {
                    self.tri(centre, b, a);
                }
            }
        }
    }

    /// Rotates everything built so far about `centre` (positions and given normals).
    pub fn rotate_about(&mut self, centre: Vec3, rotation: Mat3) {
        for p in &mut self.mesh.positions {
            *p = rotation * (*p - centre) + centre;
        }
        for n in &mut self.mesh.normals {
            *n = rotation * *n;
        }
    }

    /// Area-weighted normals for every vertex without an analytic one; colours quantised to
    /// 8 bits so the mesh survives a PLY round trip unchanged.
    pub fn finish(mut self) -> (Mesh, Vec<u32>) {
        let fixed: Vec<Vec3> = self.mesh.normals.clone();
        self.mesh.compute_normals();
        for (i, keep) in self.fixed_normal.iter().enumerate() {
            if *keep {
                self.mesh.normals[i] = fixed[i].normalize_or(Vec3::Z);
            }
        }
        for c in &mut self.mesh.colors {
            *c = (*c * 255.0).round() / 255.0;
        }
        (self.mesh, self.labels)
    }
}

/// Signed volume of a closed mesh (positive when wound outwards); used by tests.
pub fn signed_volume(mesh: &Mesh, triangles: impl Iterator<Item = usize>) -> f32 {
    triangles
        .map(|t| {
            let [a, b, c] = mesh.triangles[t];
            let (a, b, c) = (
                mesh.positions[a as usize],
                mesh.positions[b as usize],
                mesh.positions[c as usize],
            );
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(b: MeshBuilder) -> f32 {
        let (m, _) = b.finish();
        signed_volume(&m, 0..m.triangles.len())
    }

    #[test]
    fn rounded_box_is_closed_and_outward_with_the_expected_volume() {
        let mut b = MeshBuilder::new();
        b.rounded_box(
            Frame::at(Vec3::new(0.1, 0.0, 0.0)),
            Vec3::new(0.03, 0.02, 0.01),
            0.002,
            0.002,
            |_, _| Vec3::ONE,
        );
        let v = volume(b);
        // 6×4×2 cm box minus rounded-edge material (< 2 %).
        assert!(v > 0.98 * 48e-6 && v < 48e-6, "{v}");
    }

    #[test]
    fn lathe_cylinder_and_sweep_tube_are_outward() {
        let mut b = MeshBuilder::new();
        let prof = [
            (0.0, -0.01),
            (0.01, -0.01),
            (0.01, -0.01),
            (0.01, 0.01),
            (0.01, 0.01),
            (0.0, 0.01),
        ];
        b.lathe(Frame::at(Vec3::ZERO), prof.len(), 64, |i, _| {
            (prof[i].0, prof[i].1, Vec3::ONE)
        });
        let v = volume(b);
        let want = std::f32::consts::PI * 1e-4 * 0.02;
        assert!((v - want).abs() < 0.01 * want, "{v} vs {want}");

        let mut b = MeshBuilder::new();
        let path: Vec<Vec3> = (0..20)
            .map(|k| Vec3::new(k as f32 * 0.01, 0.0, 0.0))
            .collect();
        let up = vec![Vec3::Z; path.len()];
        let sec: Vec<Vec2> = (0..16)
            .map(|j| {
                let a = j as f32 / 16.0 * std::f32::consts::TAU;
                Vec2::new(a.cos(), a.sin()) * 0.002
            })
            .collect();
        b.sweep(&path, &up, &sec, |_, _| Vec3::ONE);
        assert!(volume(b) > 0.0);
    }
}
