//! Mesh loading, writing and geometry, driven through the public API with real files.

use glam::{Mat3, Vec2, Vec3};
use partpose::geometry::Pose;
use partpose::mesh::{write_ply, Mesh, MeshError, Texture};
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/mesh")
        .join(name)
}

/// An axis-aligned box from `min` to `max` (metres), 8 shared vertices, 12 triangles wound
/// outwards.
fn cuboid(min: Vec3, max: Vec3) -> Mesh {
    let positions: Vec<Vec3> = (0..8)
        .map(|i| {
            Vec3::new(
                if i & 1 == 0 { min.x } else { max.x },
                if i & 2 == 0 { min.y } else { max.y },
                if i & 4 == 0 { min.z } else { max.z },
            )
        })
        .collect();
    let triangles = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    let mut mesh = Mesh {
        positions,
        triangles,
        ..Mesh::default()
    };
    mesh.compute_normals();
    mesh
}

fn error_text(result: Result<Mesh, MeshError>) -> String {
    match result {
        Ok(_) => "unexpectedly loaded".to_string(),
        Err(e) => e.to_string(),
    }
}

#[test]
fn write_ply_then_load_round_trips_in_metres() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("obj_000001.ply");
    let mut mesh = cuboid(Vec3::new(-0.0123, 0.004, 0.5), Vec3::new(0.0377, 0.0265, 0.5321));
    mesh.colors = (0..8).map(|i| Vec3::new(i as f32 / 7.0, 0.2, 1.0)).collect();
    mesh.uvs = (0..8).map(|i| Vec2::new(i as f32 / 8.0, 0.25)).collect();
    write_ply(&path, &mesh).unwrap();

    // The file is BOP-style: binary little-endian, millimetres, uchar colours.
    let bytes = std::fs::read(&path).unwrap();
    let head = String::from_utf8_lossy(&bytes[..400.min(bytes.len())]).to_string();
    assert!(head.contains("format binary_little_endian 1.0"), "{head}");
    assert!(head.contains("property uchar red"), "{head}");
    assert!(head.contains("property float texture_u"), "{head}");
    assert!(head.contains("property list uchar int vertex_indices"), "{head}");
    let body = head.find("end_header\n").unwrap() + "end_header\n".len();
    let x_mm = f32::from_le_bytes(bytes[body..body + 4].try_into().unwrap());
    assert!((x_mm - -12.3).abs() < 1e-4, "first x on disk is {x_mm} mm");

    let back = Mesh::load(&path).unwrap();
    assert_eq!(back.triangles, mesh.triangles);
    for (a, b) in back.positions.iter().zip(&mesh.positions) {
        assert!((*a - *b).abs().max_element() <= 1e-6, "{a} vs {b}");
    }
    for (a, b) in back.normals.iter().zip(&mesh.normals) {
        assert!((*a - *b).abs().max_element() <= 1e-6);
    }
    for (a, b) in back.colors.iter().zip(&mesh.colors) {
        // uchar quantisation: half a step.
        assert!((*a - *b).abs().max_element() <= 0.5 / 255.0 + 1e-6, "{a} vs {b}");
    }
    for (a, b) in back.uvs.iter().zip(&mesh.uvs) {
        assert!((*a - *b).abs().max_element() <= 1e-6, "{a} vs {b}");
    }
}
