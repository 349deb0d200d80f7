//! Mesh topology: whether a triangle mesh is a closed surface wound outwards (what makes
//! back-face culling safe).

use super::Mesh;

/// Whether every directed edge appears once and its reverse once (a closed, consistently
/// wound surface) and the enclosed signed volume is positive (wound outwards).
/// Vertices are welded by exact position first: flat-shaded meshes split vertices per face.
pub(crate) fn closed_and_outward(mesh: &Mesh) -> bool {
    let mut ids = std::collections::HashMap::new();
    let welded: Vec<u32> = mesh
        .positions
        .iter()
        .map(|p| {
            let next = ids.len() as u32;
            *ids.entry(p.to_array().map(f32::to_bits)).or_insert(next)
        })
        .collect();
    let w = |i: u32| welded[i as usize];
    let mut edges: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| [(w(t[0]), w(t[1])), (w(t[1]), w(t[2])), (w(t[2]), w(t[0]))])
        .collect();
    edges.sort_unstable();
    let unique = edges.windows(2).all(|w| w[0] != w[1]);
    let paired = unique
        && edges
            .iter()
            .all(|&(a, b)| edges.binary_search(&(b, a)).is_ok());
    let volume: f32 = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            a.dot(b.cross(c))
        })
        .sum();
    paired && volume > 0.0
}
