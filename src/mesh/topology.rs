//! Mesh topology: whether a triangle mesh is a closed surface wound outwards (what makes
//! back-face culling safe).

use super::Mesh;

/// Whether every directed edge appears once and its reverse once (a closed, consistently
/// wound surface) and the enclosed signed volume is positive (wound outwards).
/// Vertices are welded by exact position first: flat-shaded meshes split vertices per face.
pub(crate) fn closed_and_outward(mesh: &Mesh) -> bool {
    let (unique, paired, volume) = edges_and_volume(mesh);
    unique && paired && volume > 0.0
}

/// Whether no edge is walked twice in the same direction (every part consistently wound) and
/// the signed volume is positive (wound outwards): then a face seen from behind is a back
/// face, even where the parts of a mesh meet or its scan is open.
pub(crate) fn wound_outward(mesh: &Mesh) -> bool {
    let (unique, _, volume) = edges_and_volume(mesh);
    unique && volume > 0.0
}

/// (no directed edge twice, every directed edge has its reverse, signed volume × 6).
fn edges_and_volume(mesh: &Mesh) -> (bool, bool, f32) {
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
    (unique, paired, volume)
}
