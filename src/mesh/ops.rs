//! Mesh geometry: diameter, rigid transforms, merging and level-of-detail simplification.

use super::{Mesh, MISSING_COLOR};
use crate::geometry::Pose;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Points per kd-tree leaf in the diameter search: small enough that leaf boxes are tight,
/// large enough that the brute-force leaf pairs amortise the bookkeeping.
const DIAMETER_LEAF_SIZE: usize = 16;

/// Tunables of [`Mesh::simplified_with`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimplifyConfig {
    /// Largest geometric error meshopt may introduce, relative to the mesh extent. Large on
    /// purpose: the triangle budget, not the error, is what a coarse pass needs to hold.
    pub target_error: f32,
    /// Weight of colour (per channel, sRGB 0–1) in meshopt's attribute-aware error.
    pub color_weight: f32,
    /// Weight of texture coordinates in meshopt's attribute-aware error.
    pub uv_weight: f32,
    /// Weight of vertex normals, so silhouettes and creases survive.
    pub normal_weight: f32,
    /// Sloppy passes tried (each with a smaller target) before giving up on the budget.
    pub sloppy_attempts: usize,
}

impl Default for SimplifyConfig {
    fn default() -> Self {
        Self {
            target_error: 1.0,
            color_weight: 1.0,
            uv_weight: 1.0,
            normal_weight: 0.5,
            sloppy_attempts: 8,
        }
    }
}

/// An axis-aligned box of a kd-tree node over `order[start..end]`.
struct Node {
    min: Vec3,
    max: Vec3,
    start: usize,
    end: usize,
    /// Children (indices into the node list), `None` for a leaf.
    children: Option<(usize, usize)>,
}

fn build_tree(points: &[Vec3], order: &mut [u32], start: usize, nodes: &mut Vec<Node>) -> usize {
    let slice = &order[..];
    let (mut min, mut max) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for &i in slice {
        let p = points[i as usize];
        min = min.min(p);
        max = max.max(p);
    }
    let id = nodes.len();
    nodes.push(Node {
        min,
        max,
        start,
        end: start + order.len(),
        children: None,
    });
    if order.len() > DIAMETER_LEAF_SIZE {
        let extent = max - min;
        let axis = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        let mid = order.len() / 2;
        order.select_nth_unstable_by(mid, |&a, &b| {
            points[a as usize][axis].total_cmp(&points[b as usize][axis])
        });
        let (left, right) = order.split_at_mut(mid);
        let l = build_tree(points, left, start, nodes);
        let r = build_tree(points, right, start + mid, nodes);
        nodes[id].children = Some((l, r));
    }
    id
}

/// Squared largest distance between any point of box `a` and any point of box `b`.
fn max_dist2(a: &Node, b: &Node) -> f32 {
    let d = (a.max - b.min).abs().max((b.max - a.min).abs());
    d.length_squared()
}

/// The exact largest distance between two points (BOP's model diameter), by a dual-tree
/// branch and bound: a pair of boxes whose farthest corners are no farther apart than the best
/// pair found so far cannot hold the answer and is skipped. Seeded with the extreme points along
/// 13 directions, this visits few box pairs on part-like shapes.
pub fn diameter_of(points: &[Vec3]) -> f32 {
    let points: Vec<Vec3> = points.iter().copied().filter(|p| p.is_finite()).collect();
    if points.len() < 2 {
        return 0.0;
    }
    // Lower bound: all pairs among the extremes along axes, face and body diagonals.
    let mut dirs = Vec::with_capacity(13);
    for x in -1i32..=1 {
        for y in -1i32..=1 {
            for z in -1i32..=1 {
                let d = Vec3::new(x as f32, y as f32, z as f32);
                // One of each ±d pair.
                if (x, y, z) > (0, 0, 0) {
                    dirs.push(d);
                }
            }
        }
    }
    let mut extremes = Vec::with_capacity(2 * dirs.len());
    for d in &dirs {
        let (mut lo, mut hi) = (0usize, 0usize);
        let (mut lo_v, mut hi_v) = (f32::INFINITY, f32::NEG_INFINITY);
        for (i, p) in points.iter().enumerate() {
            let v = p.dot(*d);
            if v < lo_v {
                lo_v = v;
                lo = i;
            }
            if v > hi_v {
                hi_v = v;
                hi = i;
            }
        }
        extremes.push(points[lo]);
        extremes.push(points[hi]);
    }
    let mut best2 = 0.0f32;
    for (i, a) in extremes.iter().enumerate() {
        for b in &extremes[i + 1..] {
            best2 = best2.max(a.distance_squared(*b));
        }
    }

    let mut order: Vec<u32> = (0..points.len() as u32).collect();
    let mut nodes = Vec::new();
    let root = build_tree(&points, &mut order, 0, &mut nodes);
    let sorted: Vec<Vec3> = order.iter().map(|&i| points[i as usize]).collect();

    let mut stack = vec![(root, root)];
    while let Some((a, b)) = stack.pop() {
        let (na, nb) = (&nodes[a], &nodes[b]);
        if max_dist2(na, nb) <= best2 {
            continue;
        }
        match (na.children, nb.children) {
            (None, None) => {
                let pa = &sorted[na.start..na.end];
                let pb = &sorted[nb.start..nb.end];
                for p in pa {
                    for q in pb {
                        best2 = best2.max(p.distance_squared(*q));
                    }
                }
            }
            _ if a == b => {
                if let Some((l, r)) = na.children {
                    stack.push((l, l));
                    stack.push((r, r));
                    stack.push((l, r));
                }
            }
            (Some((l, r)), nb_children) => {
                // Split the larger box (or the only inner one) so bounds tighten fastest.
                let split_a = nb_children.is_none()
                    || (na.max - na.min).length_squared() >= (nb.max - nb.min).length_squared();
                if split_a {
                    push_ordered(&mut stack, &nodes, (l, b), (r, b));
                } else if let Some((bl, br)) = nb_children {
                    push_ordered(&mut stack, &nodes, (a, bl), (a, br));
                }
            }
            (None, Some((bl, br))) => push_ordered(&mut stack, &nodes, (a, bl), (a, br)),
        }
    }
    best2.sqrt()
}

/// Pushes two pairs so the more promising one (larger bound) is popped first.
fn push_ordered(
    stack: &mut Vec<(usize, usize)>,
    nodes: &[Node],
    p: (usize, usize),
    q: (usize, usize),
) {
    let bp = max_dist2(&nodes[p.0], &nodes[p.1]);
    let bq = max_dist2(&nodes[q.0], &nodes[q.1]);
    if bp >= bq {
        stack.push(q);
        stack.push(p);
    } else {
        stack.push(p);
        stack.push(q);
    }
}

impl Mesh {
    /// BOP's model diameter: the largest distance between two vertices (metres), exact.
    pub fn diameter(&self) -> f32 {
        diameter_of(&self.positions)
    }

    /// The mesh moved rigidly by `pose` (`pose` maps this mesh's frame to the new one).
    pub fn transformed(&self, pose: &Pose) -> Mesh {
        let mut out = self.clone();
        for p in &mut out.positions {
            *p = pose.transform_point(*p);
        }
        for n in &mut out.normals {
            *n = pose.transform_vector(*n).try_normalize().unwrap_or(Vec3::Z);
        }
        out
    }

    /// Appends `other` (already in this mesh's frame). Per-vertex colours or uvs that only one
    /// side has are padded (white, zero). One mesh holds one texture, so when the two sides'
    /// textures differ, each textured side is baked into vertex colours (nearest texel per
    /// vertex) and the texture and uvs are dropped: keep meshes separate where texture detail
    /// matters.
    pub fn merge(&mut self, other: &Mesh) {
        let offset = self.positions.len() as u32;
        let n_self = self.positions.len();
        let n_other = other.positions.len();
        if self.texture != other.texture {
            self.bake_texture_into_colors();
            let mut o = other.clone();
            o.bake_texture_into_colors();
            self.append_same_texture(&o, offset, n_self, n_other);
        } else {
            self.append_same_texture(other, offset, n_self, n_other);
        }
    }

    fn append_same_texture(&mut self, other: &Mesh, offset: u32, n_self: usize, n_other: usize) {
        let mut normals_other = other.normals.clone();
        if normals_other.len() != n_other {
            let mut o = other.clone();
            o.compute_normals();
            normals_other = o.normals;
        }
        if self.normals.len() != n_self {
            self.compute_normals();
        }
        self.normals.extend(normals_other);
        pad_attribute(
            &mut self.colors,
            &other.colors,
            n_self,
            n_other,
            Vec3::splat(MISSING_COLOR),
        );
        pad_attribute(&mut self.uvs, &other.uvs, n_self, n_other, Vec2::ZERO);
        self.positions.extend_from_slice(&other.positions);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + offset)));
    }

    /// The triangles with a vertex or their centroid inside the sphere (`centre`, `radius`,
    /// mesh frame), with unused vertices dropped. Attributes and texture are kept.
    pub fn within_sphere(&self, centre: Vec3, radius: f32) -> Mesh {
        self.within(|p| p.distance_squared(centre) <= radius * radius)
    }

    /// The triangles with a vertex or their centroid inside the axis-aligned box (`centre`,
    /// `half` its half extents; mesh frame), with unused vertices dropped. Attributes and
    /// texture are kept.
    pub fn within_box(&self, centre: Vec3, half: Vec3) -> Mesh {
        self.within(|p| ((p - centre).abs() - half).max_element() <= 0.0)
    }

    /// The triangles with a vertex or their centroid where `inside` holds.
    fn within(&self, inside: impl Fn(Vec3) -> bool) -> Mesh {
        let n = self.positions.len();
        let kept: Vec<[u32; 3]> = self
            .triangles
            .iter()
            .filter(|t| t.iter().all(|&i| (i as usize) < n))
            .filter(|t| {
                let [a, b, c] = t.map(|i| self.positions[i as usize]);
                inside(a) || inside(b) || inside(c) || inside((a + b + c) / 3.0)
            })
            .copied()
            .collect();
        let mut map = vec![u32::MAX; n];
        let mut out = Mesh {
            texture: self.texture.clone(),
            ..Mesh::default()
        };
        let pick = |v: &Vec<Vec3>, i: usize| v.len() == n && n > 0 && i < n;
        for t in &kept {
            let mut tri = [0u32; 3];
            for (slot, &i) in tri.iter_mut().zip(t) {
                let i = i as usize;
                if map[i] == u32::MAX {
                    map[i] = out.positions.len() as u32;
                    out.positions.push(self.positions[i]);
                    if pick(&self.normals, i) {
                        out.normals.push(self.normals[i]);
                    }
                    if pick(&self.colors, i) {
                        out.colors.push(self.colors[i]);
                    }
                    if self.uvs.len() == n {
                        out.uvs.push(self.uvs[i]);
                    }
                }
                *slot = map[i];
            }
            out.triangles.push(tri);
        }
        out
    }

    /// Replaces a texture by per-vertex colours sampled at the uvs (times any vertex colours);
    /// no-op without a texture.
    pub fn bake_texture_into_colors(&mut self) {
        let Some(tex) = self.texture.take() else {
            return;
        };
        if self.uvs.len() == self.positions.len() {
            // Vertex colours multiply the texture (glTF's rule, and the renderer's).
            let has_colors = self.colors.len() == self.uvs.len();
            self.colors = self
                .uvs
                .iter()
                .enumerate()
                .map(|(i, uv)| {
                    let texel = tex.sample_nearest(*uv);
                    if has_colors {
                        texel * self.colors[i]
                    } else {
                        texel
                    }
                })
                .collect();
        }
        self.uvs.clear();
    }

    /// A copy with every triangle split in four at its edges' midpoints (shared edges share
    /// their midpoint, and every per-vertex attribute is interpolated): the same surface with
    /// four times the triangles, e.g. to stand in for a dense scan.
    pub fn subdivided(&self) -> Mesh {
        let n = self.positions.len();
        let (normals, colors, uvs) = (
            self.normals.len() == n,
            self.colors.len() == n,
            self.uvs.len() == n,
        );
        let mut out = self.clone();
        let mut midpoints: std::collections::HashMap<(u32, u32), u32> =
            std::collections::HashMap::with_capacity(self.triangles.len() * 3 / 2);
        let mut midpoint = |out: &mut Mesh, a: u32, b: u32| -> u32 {
            *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let (i, j) = (a as usize, b as usize);
                out.positions
                    .push((self.positions[i] + self.positions[j]) * 0.5);
                if normals {
                    out.normals
                        .push((self.normals[i] + self.normals[j]).normalize_or_zero());
                }
                if colors {
                    out.colors.push((self.colors[i] + self.colors[j]) * 0.5);
                }
                if uvs {
                    out.uvs.push((self.uvs[i] + self.uvs[j]) * 0.5);
                }
                (out.positions.len() - 1) as u32
            })
        };
        let mut triangles = Vec::with_capacity(self.triangles.len() * 4);
        for &[a, b, c] in &self.triangles {
            let ab = midpoint(&mut out, a, b);
            let bc = midpoint(&mut out, b, c);
            let ca = midpoint(&mut out, c, a);
            triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
        }
        out.triangles = triangles;
        out
    }

    /// A copy with at most `max_triangles` triangles, with default [`SimplifyConfig`].
    pub fn simplified(&self, max_triangles: usize) -> Mesh {
        self.simplified_with(max_triangles, &SimplifyConfig::default())
    }

    /// A copy with at most `max_triangles` triangles: meshopt's attribute-aware edge collapse
    /// (colours, uvs and normals weigh in, so colour boundaries and texture seams survive),
    /// then meshopt's sloppy grid clustering if topology stopped the collapse short of the
    /// budget. Unused vertices are dropped. A mesh already within budget is returned as is.
    pub fn simplified_with(&self, max_triangles: usize, config: &SimplifyConfig) -> Mesh {
        if self.triangles.len() <= max_triangles {
            return self.clone();
        }
        let n = self.positions.len();
        if self.triangles.iter().flatten().any(|&i| i as usize >= n) || n == 0 {
            // Invalid input: meshopt would read out of bounds. Nothing sane to keep.
            return Mesh {
                texture: self.texture.clone(),
                ..Mesh::default()
            };
        }
        let indices: Vec<u32> = self.triangles.iter().flatten().copied().collect();
        let positions: Vec<[f32; 3]> = self.positions.iter().map(|p| p.to_array()).collect();
        let bytes = meshopt::typed_to_bytes(&positions);
        let Ok(adapter) = meshopt::VertexDataAdapter::new(bytes, 12, 0) else {
            return self.clone();
        };
        let target = max_triangles * 3;

        let has_colors = self.colors.len() == n;
        let has_uvs = self.uvs.len() == n;
        let has_normals = self.normals.len() == n;
        let mut weights = Vec::new();
        if has_colors {
            weights.extend([config.color_weight; 3]);
        }
        if has_uvs {
            weights.extend([config.uv_weight; 2]);
        }
        if has_normals {
            weights.extend([config.normal_weight; 3]);
        }
        let stride = weights.len().max(1);
        let mut attributes = Vec::with_capacity(n * stride);
        for i in 0..n {
            if has_colors {
                attributes.extend(self.colors[i].to_array());
            }
            if has_uvs {
                attributes.extend(self.uvs[i].to_array());
            }
            if has_normals {
                attributes.extend(self.normals[i].to_array());
            }
            if weights.is_empty() {
                attributes.push(0.0);
            }
        }
        if weights.is_empty() {
            weights.push(0.0);
        }
        let locks = vec![false; n];
        let mut result = meshopt::simplify_with_attributes_and_locks(
            &indices,
            &adapter,
            &attributes,
            &weights,
            stride * std::mem::size_of::<f32>(),
            &locks,
            target,
            config.target_error,
            meshopt::SimplifyOptions::None,
            None,
        );
        let mut sloppy_target = target;
        let mut attempts = 0;
        while result.len() > target && attempts < config.sloppy_attempts {
            result = meshopt::simplify_sloppy(&indices, &adapter, sloppy_target, f32::MAX, None);
            sloppy_target = sloppy_target * 3 / 4;
            attempts += 1;
        }
        // The budget is a promise to the renderer: if even clustering overshoots, drop the
        // surplus triangles rather than break it.
        result.truncate(target - target % 3);
        self.compacted(&result)
    }

    /// The sub-mesh of the given flat triangle indices, with unused vertices dropped.
    fn compacted(&self, indices: &[u32]) -> Mesh {
        let n = self.positions.len();
        let mut remap = vec![u32::MAX; n];
        let mut kept: Vec<usize> = Vec::new();
        let mut triangles = Vec::with_capacity(indices.len() / 3);
        for tri in indices.chunks_exact(3) {
            let mut t = [0u32; 3];
            for (k, &i) in tri.iter().enumerate() {
                let i = i as usize;
                if remap[i] == u32::MAX {
                    remap[i] = kept.len() as u32;
                    kept.push(i);
                }
                t[k] = remap[i];
            }
            triangles.push(t);
        }
        let pick = |v: &Vec<Vec3>| -> Vec<Vec3> {
            if v.len() == n {
                kept.iter().map(|&i| v[i]).collect()
            } else {
                Vec::new()
            }
        };
        Mesh {
            positions: pick(&self.positions),
            normals: pick(&self.normals),
            colors: pick(&self.colors),
            uvs: if self.uvs.len() == n {
                kept.iter().map(|&i| self.uvs[i]).collect()
            } else {
                Vec::new()
            },
            texture: self.texture.clone(),
            triangles,
        }
    }

    /// Level-of-detail copies, one per triangle budget, in the order given; each is simplified
    /// from this mesh (not from the previous level), so errors do not compound.
    pub fn lods(&self, budgets: &[usize]) -> Vec<Mesh> {
        budgets.iter().map(|&b| self.simplified(b)).collect()
    }
}

fn pad_attribute<T: Copy>(mine: &mut Vec<T>, theirs: &[T], n_self: usize, n_other: usize, fill: T) {
    let mine_has = mine.len() == n_self && n_self > 0;
    let theirs_has = theirs.len() == n_other && n_other > 0;
    if !mine_has && !theirs_has {
        mine.clear();
        return;
    }
    if !mine_has {
        *mine = vec![fill; n_self];
    }
    if theirs_has {
        mine.extend_from_slice(theirs);
    } else {
        mine.extend(std::iter::repeat_n(fill, n_other));
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn subdividing_quadruples_the_triangles_and_keeps_the_surface() {
        let mut m = Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)],
            colors: vec![Vec3::ZERO, Vec3::ONE, Vec3::ONE, Vec3::ONE],
            triangles: vec![[0, 1, 2], [1, 3, 2]],
            ..Mesh::default()
        };
        m.compute_normals();
        let s = m.subdivided();
        assert_eq!(s.triangles.len(), 8);
        // 4 corners + 5 edges (the diagonal is shared, so it gets one midpoint).
        assert_eq!(s.positions.len(), 9);
        assert_eq!(s.colors.len(), 9);
        assert_eq!(s.normals.len(), 9);
        assert_eq!(s.bounds(), m.bounds());
        let area = |m: &Mesh| -> f32 {
            m.triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| m.positions[i as usize]);
                    0.5 * (b - a).cross(c - a).length()
                })
                .sum()
        };
        assert!((area(&s) - area(&m)).abs() < 1e-6);
        // The midpoint of the edge 0–1 takes the mean colour.
        let mid = s
            .positions
            .iter()
            .position(|p| *p == Vec3::new(0.5, 0.0, 0.0))
            .unwrap();
        assert_eq!(s.colors[mid], Vec3::splat(0.5));
    }

    #[test]
    fn within_sphere_keeps_the_triangles_near_the_centre_and_their_attributes() {
        use super::*;
        // Two triangles: one around the origin, one 1 m away along x.
        let mesh = Mesh {
            positions: vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(0.01, 0.0, 0.0),
                Vec3::new(0.0, 0.01, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(1.01, 0.0, 0.0),
                Vec3::new(1.0, 0.01, 0.0),
            ],
            normals: vec![Vec3::Z; 6],
            colors: (0..6).map(|i| Vec3::splat(i as f32 / 10.0)).collect(),
            uvs: Vec::new(),
            texture: None,
            triangles: vec![[3, 4, 5], [0, 1, 2]],
        };
        let near = mesh.within_sphere(Vec3::ZERO, 0.05);
        assert_eq!(near.triangles, vec![[0, 1, 2]]);
        assert_eq!(near.positions, mesh.positions[..3].to_vec());
        assert_eq!(near.colors, mesh.colors[..3].to_vec());
        assert_eq!(near.normals.len(), 3);
        // A sphere around the far triangle keeps only it, renumbered from 0.
        let far = mesh.within_sphere(Vec3::new(1.0, 0.0, 0.0), 0.05);
        assert_eq!(far.triangles, vec![[0, 1, 2]]);
        assert_eq!(far.positions[0], Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(far.colors[0], Vec3::splat(0.3));
        assert!(mesh
            .within_sphere(Vec3::splat(5.0), 0.05)
            .triangles
            .is_empty());
    }

    #[test]
    fn within_box_keeps_the_triangles_touching_the_box() {
        use super::*;
        // One triangle with a corner at the origin, one 1 m away along x, and one whose
        // vertices are all outside a 1 cm box around the origin but whose centroid is inside.
        let mesh = Mesh {
            positions: vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(0.02, 0.0, 0.0),
                Vec3::new(0.0, 0.02, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(1.01, 0.0, 0.0),
                Vec3::new(1.0, 0.01, 0.0),
                Vec3::new(-0.02, -0.02, 0.0),
                Vec3::new(0.04, -0.02, 0.0),
                Vec3::new(-0.02, 0.04, 0.0),
            ],
            normals: Vec::new(),
            colors: Vec::new(),
            uvs: Vec::new(),
            texture: None,
            triangles: vec![[3, 4, 5], [0, 1, 2], [6, 7, 8]],
        };
        let half = Vec3::splat(0.005);
        let near = mesh.within_box(Vec3::ZERO, half);
        assert_eq!(near.triangles, vec![[0, 1, 2], [3, 4, 5]]);
        assert_eq!(near.positions[0], Vec3::ZERO);
        assert_eq!(near.positions[3], Vec3::new(-0.02, -0.02, 0.0));
        // The box is axis-aligned: 1.5 cm along x reaches the far triangle only from x = 1.
        let far = mesh.within_box(Vec3::new(1.012, 0.0, 0.0), Vec3::new(0.003, 0.005, 0.005));
        assert_eq!(far.triangles, vec![[0, 1, 2]]);
        assert!(mesh.within_box(Vec3::splat(5.0), half).triangles.is_empty());
    }

    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(points: &[Vec3]) -> f32 {
        let mut best = 0.0f32;
        for (i, a) in points.iter().enumerate() {
            for b in &points[i + 1..] {
                best = best.max(a.distance(*b));
            }
        }
        best
    }

    #[test]
    fn diameter_matches_brute_force_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for trial in 0..20 {
            let n = 50 + trial * 40;
            let stretch = Vec3::new(1.0, rng.random_range(0.1..1.0), rng.random_range(0.1..1.0));
            let pts: Vec<Vec3> = (0..n)
                .map(|_| {
                    Vec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    ) * stretch
                })
                .collect();
            assert_eq!(diameter_of(&pts), brute(&pts), "trial {trial}");
        }
    }

    #[test]
    fn diameter_of_points_on_a_sphere_is_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pts: Vec<Vec3> = (0..3000)
            .map(|_| {
                Vec3::new(
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize_or(Vec3::X)
            })
            .collect();
        assert_eq!(diameter_of(&pts), brute(&pts));
    }

    #[test]
    fn merge_bakes_differing_textures_into_colours() {
        let tex = super::super::Texture {
            width: 2,
            height: 1,
            rgba: vec![255, 0, 0, 255, 0, 0, 255, 255],
        };
        let mut a = Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            triangles: vec![[0, 1, 2]],
            uvs: vec![
                Vec2::new(0.1, 0.5),
                Vec2::new(0.9, 0.5),
                Vec2::new(0.9, 0.5),
            ],
            texture: Some(tex),
            ..Mesh::default()
        };
        a.compute_normals();
        let b = a.clone();
        let mut c = a.clone();
        c.texture = None;
        c.uvs.clear();
        a.merge(&b);
        assert!(a.texture.is_some() && a.uvs.len() == 6 && a.colors.is_empty());
        a.merge(&c);
        assert!(a.texture.is_none() && a.uvs.is_empty());
        assert_eq!(a.colors[0], Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(a.colors[1], Vec3::new(0.0, 0.0, 1.0));
        assert_eq!(a.colors[6], Vec3::splat(MISSING_COLOR));
        assert_eq!(a.triangles[2], [6, 7, 8]);
    }
}
