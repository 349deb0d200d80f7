//! Hand-made scene pieces for the tests that ray cast their own captures: boxes with flat
//! colours and normals, and deterministic sensor noise.

use glam::Vec3;
use partpose::mesh::Mesh;

/// Appends an axis-aligned box from `min` to `max` with one colour (sRGB) to `mesh`, faces
/// wound outwards, 4 own vertices per face (flat colour and normal).
pub fn add_box(mesh: &mut Mesh, min: Vec3, max: Vec3, colour: Vec3) {
    let c = |i: u32| {
        Vec3::new(
            if i & 1 == 0 { min.x } else { max.x },
            if i & 2 == 0 { min.y } else { max.y },
            if i & 4 == 0 { min.z } else { max.z },
        )
    };
    // Each face's corners counter-clockwise seen from outside.
    let faces: [[u32; 4]; 6] = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    for f in faces {
        let base = mesh.positions.len() as u32;
        let p: Vec<Vec3> = f.iter().map(|&i| c(i)).collect();
        let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize();
        for q in p {
            mesh.positions.push(q);
            mesh.normals.push(n);
            mesh.colors.push(colour);
        }
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.triangles.push([base, base + 2, base + 3]);
    }
}

/// A mesh with nothing in it.
pub fn empty() -> Mesh {
    Mesh {
        positions: vec![],
        normals: vec![],
        colors: vec![],
        uvs: vec![],
        texture: None,
        triangles: vec![],
    }
}

/// Deterministic standard normal samples (LCG + Box–Muller).
pub struct Noise(pub u64);
impl Noise {
    pub fn uniform(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 + 0.5) / (1u64 << 24) as f32
    }
    pub fn normal(&mut self) -> f32 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f32::consts::TAU * b).cos()
    }
}
