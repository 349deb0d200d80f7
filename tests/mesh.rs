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
    let mut mesh = cuboid(
        Vec3::new(-0.0123, 0.004, 0.5),
        Vec3::new(0.0377, 0.0265, 0.5321),
    );
    mesh.colors = (0..8)
        .map(|i| Vec3::new(i as f32 / 7.0, 0.2, 1.0))
        .collect();
    mesh.uvs = (0..8).map(|i| Vec2::new(i as f32 / 8.0, 0.25)).collect();
    write_ply(&path, &mesh).unwrap();

    // The file is BOP-style: binary little-endian, millimetres, uchar colours.
    let bytes = std::fs::read(&path).unwrap();
    let head = String::from_utf8_lossy(&bytes[..400.min(bytes.len())]).to_string();
    assert!(head.contains("format binary_little_endian 1.0"), "{head}");
    assert!(head.contains("property uchar red"), "{head}");
    assert!(head.contains("property float texture_u"), "{head}");
    assert!(
        head.contains("property list uchar int vertex_indices"),
        "{head}"
    );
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
        assert!(
            (*a - *b).abs().max_element() <= 0.5 / 255.0 + 1e-6,
            "{a} vs {b}"
        );
    }
    for (a, b) in back.uvs.iter().zip(&mesh.uvs) {
        assert!((*a - *b).abs().max_element() <= 1e-6, "{a} vs {b}");
    }
}

#[test]
fn ascii_box_fixture_loads_in_metres_with_colours_and_area_weighted_normals() {
    let mesh = Mesh::load(&data("ascii_box.ply")).unwrap();
    assert_eq!(mesh.positions.len(), 8);
    // Six quads, fan-triangulated.
    assert_eq!(mesh.triangles.len(), 12);
    assert_eq!(mesh.triangles[0], [0, 2, 3]);
    assert_eq!(mesh.triangles[1], [0, 3, 1]);
    assert_eq!(mesh.positions[7], Vec3::new(0.01, 0.015, 0.03));
    assert_eq!(mesh.colors[4], Vec3::new(0.2, 0.4, 0.6));
    let b = mesh.bounds();
    assert!(
        (b.min - Vec3::new(-0.01, -0.015, -0.03))
            .abs()
            .max_element()
            < 1e-7
    );
    assert!((b.size - Vec3::new(0.02, 0.03, 0.06)).abs().max_element() < 1e-7);
    // 20 x 30 x 60 mm: diagonal sqrt(400 + 900 + 3600) = 70 mm, also the diameter.
    assert!((b.diagonal() - 0.07).abs() < 1e-7, "{}", b.diagonal());
    assert!((mesh.diameter() - 0.07).abs() < 1e-7, "{}", mesh.diameter());
    // The file has no normals: the corner (+,+,+) touches the x, y and z faces whose areas are
    // 30x60, 20x60 and 20x30 mm², so its area-weighted normal is (3, 2, 1)/sqrt(14).
    let want = Vec3::new(3.0, 2.0, 1.0) / 14f32.sqrt();
    assert!(
        (mesh.normals[7] - want).abs().max_element() < 1e-6,
        "{}",
        mesh.normals[7]
    );
}

#[test]
fn cube_bounds_diagonal_and_diameter_are_exact() {
    let mesh = cuboid(Vec3::splat(-0.05), Vec3::splat(0.05));
    let b = mesh.bounds();
    assert_eq!(b.min, Vec3::splat(-0.05));
    assert_eq!(b.size, Vec3::splat(0.1));
    assert_eq!(b.center(), Vec3::ZERO);
    assert!((b.diagonal() - 0.1 * 3f32.sqrt()).abs() < 1e-7);
    assert!((mesh.diameter() - 0.1 * 3f32.sqrt()).abs() < 1e-7);
}

#[test]
fn obj_with_mtl_texture_loads_in_metres_with_image_convention_uvs() {
    let mesh = Mesh::load(&data("textured_quad.obj")).unwrap();
    assert_eq!(mesh.triangles.len(), 2);
    let b = mesh.bounds();
    assert!((b.min - Vec3::new(0.0, 0.0, 0.005)).abs().max_element() < 1e-7);
    assert!((b.size - Vec3::new(0.04, 0.02, 0.0)).abs().max_element() < 1e-7);
    let tex = mesh.texture.as_ref().unwrap();
    assert_eq!((tex.width, tex.height), (2, 2));
    assert!(mesh.colors.is_empty());
    // The vertex at OBJ texture coordinate (0, 0) sits at the image's bottom-left: blue.
    let i = mesh
        .positions
        .iter()
        .position(|p| p.x == 0.0 && p.y == 0.0)
        .unwrap();
    assert_eq!(mesh.uvs[i], Vec2::new(0.0, 1.0));
    let near_corner = mesh.uvs[i] + Vec2::new(0.1, -0.1);
    assert_eq!(tex.sample_nearest(near_corner), Vec3::new(0.0, 0.0, 1.0));
    // ... and (1, 1) at the top-right: green.
    let j = mesh
        .positions
        .iter()
        .position(|p| p.x > 0.03 && p.y > 0.01)
        .unwrap();
    assert_eq!(
        tex.sample_nearest(mesh.uvs[j] + Vec2::new(-0.1, 0.1)),
        Vec3::new(0.0, 1.0, 0.0)
    );
    assert_eq!(mesh.normals[0], Vec3::Z);
}

#[test]
fn obj_diffuse_colour_and_vertex_colours_become_vertex_colours() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("kd.mtl"), "newmtl orange\nKd 1.0 0.5 0.0\n").unwrap();
    let kd = dir.path().join("kd.obj");
    std::fs::write(
        &kd,
        "mtllib kd.mtl\nv 0 0 0\nv 10 0 0\nv 0 10 0\nusemtl orange\nf 1 2 3\n",
    )
    .unwrap();
    let mesh = Mesh::load(&kd).unwrap();
    assert_eq!(mesh.colors, vec![Vec3::new(1.0, 0.5, 0.0); 3]);
    assert_eq!(mesh.positions[1], Vec3::new(0.01, 0.0, 0.0));

    let vc = dir.path().join("vc.obj");
    std::fs::write(
        &vc,
        "v 0 0 0 1 0 0\nv 10 0 0 0 1 0\nv 0 10 0 0 0 1\nf 1 2 3\n",
    )
    .unwrap();
    let mesh = Mesh::load(&vc).unwrap();
    assert_eq!(mesh.colors[1], Vec3::new(0.0, 1.0, 0.0));
    assert_eq!(mesh.normals[0], Vec3::Z);
}

#[test]
fn obj_missing_material_library_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.obj");
    std::fs::write(
        &path,
        "mtllib nowhere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    )
    .unwrap();
    let e = error_text(Mesh::load(&path));
    assert!(e.contains("nowhere.mtl") && e.contains("a.obj"), "{e}");
}

fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A one-triangle glTF: buffer = 3 positions (f32) + 3 u16 indices, embedded as base64.
/// Node 0 (translation (0, 0, 1)) has child node 1 (translation (1, 2, 3), scale 2) with the
/// mesh; node 2 instances the mesh again untransformed.
fn tiny_gltf_json(buffer_uri: Option<&str>, material: &str) -> (String, Vec<u8>) {
    let mut bin = Vec::new();
    for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    for i in [0u16, 1, 2] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin.extend_from_slice(&[0, 0]); // pad to 4 bytes
    let buffer = match buffer_uri {
        Some(_) => format!(
            r#"{{"byteLength": {}, "uri": "data:application/octet-stream;base64,{}"}}"#,
            bin.len(),
            base64(&bin)
        ),
        None => format!(r#"{{"byteLength": {}}}"#, bin.len()),
    };
    let json = format!(
        r#"{{
  "asset": {{"version": "2.0"}},
  "scene": 0,
  "scenes": [{{"nodes": [0, 2]}}],
  "nodes": [
    {{"translation": [0, 0, 1], "children": [1]}},
    {{"translation": [1, 2, 3], "scale": [2, 2, 2], "mesh": 0}},
    {{"mesh": 0}}
  ],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}, "indices": 1, "material": 0}}]}}],
  "materials": [{material}],
  "buffers": [{buffer}],
  "bufferViews": [
    {{"buffer": 0, "byteOffset": 0, "byteLength": 36}},
    {{"buffer": 0, "byteOffset": 36, "byteLength": 6}}
  ],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
      "min": [0, 0, 0], "max": [1, 1, 0]}},
    {{"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}}
  ]
}}"#
    );
    (json, bin)
}

fn assert_tiny_gltf_geometry(mesh: &Mesh) {
    assert_eq!(mesh.positions.len(), 6);
    assert_eq!(mesh.triangles, vec![[0, 1, 2], [3, 4, 5]]);
    // world = T(0,0,1) · T(1,2,3) · S(2): p -> 2p + (1, 2, 4).
    assert_eq!(mesh.positions[0], Vec3::new(1.0, 2.0, 4.0));
    assert_eq!(mesh.positions[1], Vec3::new(3.0, 2.0, 4.0));
    assert_eq!(mesh.positions[2], Vec3::new(1.0, 4.0, 4.0));
    // The second instance is untouched (glTF is already in metres).
    assert_eq!(mesh.positions[4], Vec3::new(1.0, 0.0, 0.0));
    assert_eq!(mesh.normals[0], Vec3::Z);
}

#[test]
fn gltf_node_transforms_and_base_colour_factor_are_applied() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.gltf");
    let material = r#"{"pbrMetallicRoughness": {"baseColorFactor": [1.0, 0.2140411, 0.0, 1.0]}}"#;
    let (json, _) = tiny_gltf_json(Some("embedded"), material);
    std::fs::write(&path, json).unwrap();
    let mesh = Mesh::load(&path).unwrap();
    assert_tiny_gltf_geometry(&mesh);
    // The factor is linear; 0.2140411 linear is 0.5 in sRGB.
    assert!(
        (mesh.colors[0] - Vec3::new(1.0, 0.5, 0.0))
            .abs()
            .max_element()
            < 1e-4,
        "{}",
        mesh.colors[0]
    );
    assert!(mesh.texture.is_none());
}

#[test]
fn glb_with_binary_chunk_loads_like_gltf() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.glb");
    let (json, bin) = tiny_gltf_json(None, "{}");
    let mut json = json.into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut glb = Vec::new();
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&(total as u32).to_le_bytes());
    glb.extend_from_slice(&(json.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(&json);
    glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"BIN\0");
    glb.extend_from_slice(&bin);
    std::fs::write(&path, &glb).unwrap();
    let mesh = Mesh::load(&path).unwrap();
    assert_tiny_gltf_geometry(&mesh);
    // No material: glTF's default base colour is white.
    assert_eq!(mesh.colors[0], Vec3::ONE);

    // Every truncation of the GLB is an error, never a panic.
    for cut in 0..glb.len() {
        let p = dir.path().join("cut.glb");
        std::fs::write(&p, &glb[..cut]).unwrap();
        assert!(Mesh::load(&p).is_err(), "GLB cut at {cut} loaded");
    }
}

#[test]
fn gltf_base_colour_texture_is_decoded() {
    let dir = tempfile::tempdir().unwrap();
    let png = std::fs::read(data("checker.png")).unwrap();
    let path = dir.path().join("tex.gltf");
    // Same triangle, with TEXCOORD_0 = positions' xy (accessor 2 reads the position view as VEC2
    // with a 12-byte stride; the index accessor moves to 2).
    let (json, _) = tiny_gltf_json(
        Some("embedded"),
        r#"{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}"#,
    );
    let json = json
        .replace(
            r#""attributes": {"POSITION": 0}"#,
            r#""attributes": {"POSITION": 0, "TEXCOORD_0": 1}"#,
        )
        .replace(
            r#"{"buffer": 0, "byteOffset": 0, "byteLength": 36}"#,
            r#"{"buffer": 0, "byteOffset": 0, "byteLength": 36, "byteStride": 12}"#,
        )
        .replace(
            r#"{"bufferView": 1, "componentType": 5123"#,
            r#"{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC2"},
    {"bufferView": 1, "componentType": 5123"#,
        )
        .replace(r#""indices": 1"#, r#""indices": 2"#)
        .replace(
            r#""materials""#,
            &format!(
                r#""textures": [{{"source": 0}}],
  "images": [{{"uri": "data:image/png;base64,{}"}}],
  "materials""#,
                base64(&png)
            ),
        );
    std::fs::write(&path, json).unwrap();
    let mesh = Mesh::load(&path).unwrap();
    let tex = mesh.texture.as_ref().unwrap();
    assert_eq!((tex.width, tex.height), (2, 2));
    // glTF uvs are image-convention already: (0, 0) is the top-left texel, red.
    assert_eq!(mesh.uvs[0], Vec2::ZERO);
    assert_eq!(tex.sample_nearest(mesh.uvs[0]), Vec3::new(1.0, 0.0, 0.0));
    assert_eq!(mesh.uvs[2], Vec2::new(0.0, 1.0));
}

/// A UV sphere of radius 0.05 m with `rings` x `segments` quads and a colour gradient.
fn uv_sphere(rings: usize, segments: usize) -> Mesh {
    let mut mesh = Mesh::default();
    for r in 0..=rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=segments {
            let phi = 2.0 * std::f32::consts::PI * s as f32 / segments as f32;
            let p = Vec3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ) * 0.05;
            mesh.positions.push(p);
            mesh.colors
                .push(Vec3::new(r as f32 / rings as f32, 0.5, 0.2));
        }
    }
    let row = segments as u32 + 1;
    for r in 0..rings as u32 {
        for s in 0..segments as u32 {
            let a = r * row + s;
            let b = a + row;
            if r != 0 {
                mesh.triangles.push([a, b, a + 1]);
            }
            if r + 1 != rings as u32 {
                mesh.triangles.push([a + 1, b, b + 1]);
            }
        }
    }
    mesh.compute_normals();
    mesh
}

#[test]
fn simplifying_a_20k_triangle_sphere_to_2000_keeps_budget_bounds_and_colours() {
    let mesh = uv_sphere(100, 101);
    assert!(mesh.triangles.len() > 19_000, "{}", mesh.triangles.len());
    let lod = mesh.simplified(2000);
    assert!(lod.triangles.len() <= 2000, "{}", lod.triangles.len());
    assert!(lod.triangles.len() >= 1000, "{}", lod.triangles.len());
    lod.validate(Path::new("lod")).unwrap();
    assert_eq!(lod.colors.len(), lod.positions.len());
    let (a, b) = (mesh.bounds(), lod.bounds());
    let tolerance = 0.03 * a.diagonal();
    assert!(
        (a.min - b.min).abs().max_element() < tolerance,
        "{:?} vs {:?}",
        a,
        b
    );
    assert!(
        (a.size - b.size).abs().max_element() < tolerance,
        "{:?} vs {:?}",
        a,
        b
    );

    let lods = mesh.lods(&[16_000, 2000, 500]);
    let counts: Vec<usize> = lods.iter().map(|m| m.triangles.len()).collect();
    assert!(
        counts[0] <= 16_000 && counts[1] <= 2000 && counts[2] <= 500,
        "{counts:?}"
    );
    assert!(counts[0] > counts[1] && counts[1] > counts[2], "{counts:?}");
}

#[test]
fn simplifying_a_triangle_soup_falls_back_to_sloppy_and_holds_the_budget() {
    // 5000 disconnected triangles: edge collapse cannot merge them.
    let mut mesh = Mesh::default();
    for i in 0..5000u32 {
        let o = Vec3::new((i % 70) as f32, (i / 70) as f32, 0.0) * 0.01;
        mesh.positions
            .extend([o, o + Vec3::X * 0.005, o + Vec3::Y * 0.005]);
        mesh.triangles.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    mesh.compute_normals();
    let lod = mesh.simplified(300);
    assert!(lod.triangles.len() <= 300, "{}", lod.triangles.len());
    assert!(!lod.triangles.is_empty());
    lod.validate(Path::new("lod")).unwrap();
}

#[test]
fn transformed_and_merged_meshes_keep_frames_and_indices() {
    let cube = cuboid(Vec3::ZERO, Vec3::splat(0.01));
    let quarter_turn = Pose::new(
        Mat3::from_rotation_z(std::f32::consts::FRAC_PI_2),
        Vec3::new(0.0, 0.0, 0.3),
    );
    let moved = cube.transformed(&quarter_turn);
    let b = moved.bounds();
    assert!(
        (b.min - Vec3::new(-0.01, 0.0, 0.3)).abs().max_element() < 1e-6,
        "{b:?}"
    );
    assert!(
        (b.size - Vec3::splat(0.01)).abs().max_element() < 1e-6,
        "{b:?}"
    );
    // A normal along +x turns to +y.
    let i = (0..8).find(|&i| cube.normals[i].x > 0.5).unwrap();
    assert!((moved.normals[i].y - cube.normals[i].x).abs() < 1e-6);

    let mut scene = cube.clone();
    scene.merge(&moved);
    assert_eq!(scene.positions.len(), 16);
    assert_eq!(scene.triangles.len(), 24);
    assert_eq!(scene.triangles[12], cube.triangles[0].map(|v| v + 8));
    scene.validate(Path::new("scene")).unwrap();
    let b = scene.bounds();
    assert!(
        (b.size - Vec3::new(0.02, 0.01, 0.31)).abs().max_element() < 1e-6,
        "{b:?}"
    );
}

#[test]
fn write_ply_writes_the_texture_beside_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut mesh = cuboid(Vec3::ZERO, Vec3::splat(0.02));
    mesh.uvs = vec![Vec2::new(0.25, 0.75); 8];
    mesh.texture = Some(Texture {
        width: 1,
        height: 1,
        rgba: vec![10, 20, 30, 255],
    });
    let path = dir.path().join("obj_000002.ply");
    write_ply(&path, &mesh).unwrap();
    assert!(dir.path().join("obj_000002.png").exists());
    let back = Mesh::load(&path).unwrap();
    assert_eq!(back.texture, mesh.texture);
    assert_eq!(back.uvs[0], Vec2::new(0.25, 0.75));
}

// ---- malformed input: errors name the file and the place ----

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

const ASCII_HEADER: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n\
                            property float y\nproperty float z\nelement face 1\n\
                            property list uchar int vertex_indices\nend_header\n";

#[test]
fn missing_file_names_the_path() {
    for name in ["nope.ply", "nope.obj", "nope.gltf", "nope.glb"] {
        let p = Path::new("/nonexistent/dir").join(name);
        let e = error_text(Mesh::load(&p));
        assert!(e.contains(&format!("/nonexistent/dir/{name}")), "{e}");
        assert!(e.contains("cannot read"), "{e}");
    }
    let e = error_text(Mesh::load(Path::new("model.stl")));
    assert!(e.contains("'stl'") && e.contains("model.stl"), "{e}");
}

#[test]
fn empty_mesh_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "empty.ply",
        b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
          property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n",
    );
    let e = error_text(Mesh::load(&p));
    assert!(e.contains("no vertices") && e.contains("empty.ply"), "{e}");
    let p = write(
        dir.path(),
        "points.ply",
        ASCII_HEADER
            .replace("element face 1", "element face 0")
            .as_bytes(),
    );
    let text = std::fs::read_to_string(&p).unwrap() + "0 0 0\n1 0 0\n0 1 0\n";
    std::fs::write(&p, text).unwrap();
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("no triangles") && e.contains("points.ply"),
        "{e}"
    );
    let e = Mesh::default()
        .validate(Path::new("built.ply"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no vertices") && e.contains("built.ply"), "{e}");
}

#[test]
fn nan_vertex_is_named_by_index() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "nan.ply",
        format!("{ASCII_HEADER}0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n").as_bytes(),
    );
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("vertex 1 ") && e.contains("non-finite") && e.contains("nan.ply"),
        "{e}"
    );

    // Binary, infinity in vertex 5.
    let mut mesh = cuboid(Vec3::ZERO, Vec3::ONE);
    let p = dir.path().join("inf.ply");
    write_ply(&p, &mesh).unwrap();
    let mut bytes = std::fs::read(&p).unwrap();
    let body = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    // Vertex 5's z: 6 floats (24 bytes) per vertex, z at offset 8.
    let at = body + 5 * 24 + 8;
    bytes[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let e = error_text(Mesh::load(&p));
    assert!(e.contains("vertex 5 ") && e.contains("inf.ply"), "{e}");
    mesh.positions[5].z = f32::INFINITY;
    let e = mesh.validate(Path::new("m.ply")).unwrap_err().to_string();
    assert!(e.contains("vertex 5 "), "{e}");
    // write_ply refuses to write what could not be read back.
    let e = write_ply(&dir.path().join("out.ply"), &mesh)
        .unwrap_err()
        .to_string();
    assert!(e.contains("vertex 5 ") && e.contains("out.ply"), "{e}");

    let p = write(
        dir.path(),
        "nan.obj",
        b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
    );
    let e = error_text(Mesh::load(&p));
    assert!(e.contains("vertex 1 ") && e.contains("nan.obj"), "{e}");
}

#[test]
fn face_index_out_of_range_names_the_face() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "range.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
         property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n\
         0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n"
            .as_bytes(),
    );
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("face 1 references vertex 7")
            && e.contains("only 3 vertices")
            && e.contains("range.ply"),
        "{e}"
    );
    let neg = write(
        dir.path(),
        "neg.ply",
        format!("{ASCII_HEADER}0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n").as_bytes(),
    );
    let e = error_text(Mesh::load(&neg));
    assert!(e.contains("face 0 references vertex -1"), "{e}");

    let mut mesh = cuboid(Vec3::ZERO, Vec3::ONE);
    mesh.triangles[3] = [0, 1, 8];
    let e = mesh
        .validate(Path::new("built.ply"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("face 3 references vertex 8"), "{e}");

    let p = write(
        dir.path(),
        "range.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
    );
    let e = error_text(Mesh::load(&p));
    assert!(e.contains("range.obj"), "{e}");
}

#[test]
fn truncated_binary_ply_names_element_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = cuboid(Vec3::ZERO, Vec3::ONE);
    let full = dir.path().join("full.ply");
    write_ply(&full, &mesh).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    // Last face (index 11 of 12) loses its final byte.
    let p = write(dir.path(), "cut.ply", &bytes[..bytes.len() - 1]);
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("truncated") && e.contains("element 'face' 11 (of 12)") && e.contains("cut.ply"),
        "{e}"
    );
    // Vertex 7 (24 bytes each: 6 floats) cut in half.
    let body = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let p = write(dir.path(), "cut2.ply", &bytes[..body + 7 * 24 + 12]);
    let e = error_text(Mesh::load(&p));
    assert!(e.contains("element 'vertex' 7 (of 8)"), "{e}");
    // Every truncation is an error, never a panic.
    for cut in 0..bytes.len() {
        let p = write(dir.path(), "every.ply", &bytes[..cut]);
        assert!(Mesh::load(&p).is_err(), "cut at {cut} loaded");
    }
}

#[test]
fn unknown_property_type_names_property_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "type.ply",
        ASCII_HEADER
            .replace("property float y", "property flaot y")
            .as_bytes(),
    );
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("'flaot'")
            && e.contains("'y'")
            && e.contains("line 5")
            && e.contains("type.ply"),
        "{e}"
    );
    let p = write(
        dir.path(),
        "be.ply",
        ASCII_HEADER
            .replace("ascii", "binary_big_endian")
            .as_bytes(),
    );
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("binary_big_endian") && e.contains("be.ply"),
        "{e}"
    );
}

#[test]
fn random_bytes_and_mutations_are_errors_not_panics() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let dir = tempfile::tempdir().unwrap();
    let ascii = std::fs::read(data("ascii_box.ply")).unwrap();
    let obj = std::fs::read(data("textured_quad.obj")).unwrap();
    let mut binary_mesh = cuboid(Vec3::ZERO, Vec3::ONE);
    binary_mesh.colors = vec![Vec3::ONE; 8];
    let bin_path = dir.path().join("bin.ply");
    write_ply(&bin_path, &binary_mesh).unwrap();
    let binary = std::fs::read(&bin_path).unwrap();
    for trial in 0..300 {
        for (name, base) in [
            ("m.ply", &ascii),
            ("b.ply", &binary),
            ("m.obj", &obj),
            ("m.glb", &binary),
        ] {
            let mut bytes = base.clone();
            if trial % 3 == 0 {
                bytes = (0..rng.random_range(0..400))
                    .map(|_| rng.random())
                    .collect();
            } else {
                for _ in 0..rng.random_range(1..6) {
                    let i = rng.random_range(0..bytes.len());
                    bytes[i] = rng.random();
                }
            }
            let p = write(dir.path(), name, &bytes);
            // Either outcome is fine; a loaded mesh must pass its own checks.
            if let Ok(m) = Mesh::load(&p) {
                m.validate(&p).unwrap();
            }
        }
    }
}

#[test]
fn glb_mutations_are_errors_or_valid_meshes() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let dir = tempfile::tempdir().unwrap();
    let (json, _) = tiny_gltf_json(Some("embedded"), "{}");
    let bytes = json.into_bytes();
    for _ in 0..300 {
        let mut b = bytes.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(0..b.len());
            b[i] = *b"0123456789-,:{}[]\"e.a "
                .get(rng.random_range(0..22))
                .unwrap_or(&b'0');
        }
        let p = write(dir.path(), "m.gltf", &b);
        if let Ok(m) = Mesh::load(&p) {
            m.validate(&p).unwrap();
        }
    }
}

/// Timings on a 100k-vertex mesh; run with `cargo test --release --test mesh -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_on_100k_vertices() {
    let mesh = uv_sphere(316, 316);
    println!(
        "sphere: {} vertices, {} triangles",
        mesh.positions.len(),
        mesh.triangles.len()
    );
    let t = std::time::Instant::now();
    let d = mesh.diameter();
    println!("diameter (sphere, worst case) {d} m in {:?}", t.elapsed());
    let stretched = mesh.transformed(&Pose::IDENTITY);
    let mut stretched = stretched;
    for p in &mut stretched.positions {
        *p *= Vec3::new(1.0, 0.6, 0.3);
    }
    let t = std::time::Instant::now();
    let d = stretched.diameter();
    println!("diameter (ellipsoid) {d} m in {:?}", t.elapsed());
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("big.ply");
    let t = std::time::Instant::now();
    write_ply(&p, &mesh).unwrap();
    println!("write_ply in {:?}", t.elapsed());
    let t = std::time::Instant::now();
    let back = Mesh::load(&p).unwrap();
    println!(
        "load binary PLY in {:?} ({} tris)",
        t.elapsed(),
        back.triangles.len()
    );
    let t = std::time::Instant::now();
    let lods = mesh.lods(&[16_000, 2000]);
    println!(
        "lods 16k + 2k in {:?}: {:?}",
        t.elapsed(),
        lods.iter().map(|m| m.triangles.len()).collect::<Vec<_>>()
    );
}

#[test]
fn missing_texture_file_names_texture_and_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let header = ASCII_HEADER.replace(
        "element vertex 3",
        "comment TextureFile missing_texture.png\nelement vertex 3",
    );
    let p = write(
        dir.path(),
        "textured.ply",
        format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").as_bytes(),
    );
    let e = error_text(Mesh::load(&p));
    assert!(
        e.contains("missing_texture.png") && e.contains("textured.ply"),
        "{e}"
    );
}

#[test]
fn huge_element_counts_without_data_fail_fast() {
    let dir = tempfile::tempdir().unwrap();
    let header = ASCII_HEADER.replace(
        "element face 1",
        "element marker 1000000000000000\nelement face 1",
    );
    let p = write(
        dir.path(),
        "marker.ply",
        format!("{header}0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").as_bytes(),
    );
    assert_eq!(Mesh::load(&p).unwrap().triangles.len(), 1);
    let p = write(
        dir.path(),
        "claims.ply",
        ASCII_HEADER
            .replace("ascii", "binary_little_endian")
            .replace("vertex 3", "vertex 4000000000")
            .as_bytes(),
    );
    let e = error_text(Mesh::load(&p));
    assert!(e.contains("element 'vertex' 0 (of 4000000000)"), "{e}");
}
