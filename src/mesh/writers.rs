//! Writing the two formats besides PLY that the loaders read: a textured Wavefront OBJ (with
//! its MTL and PNG texture; millimetres) and a binary glTF 2.0 (GLB; metres, linear
//! `COLOR_0`). Both carry positions, normals and colours exactly enough that loading them back
//! gives the same geometry as the PLY (colours to 8 bits).

use super::{Mesh, MeshError, MM_PER_M};
use std::io::Write;
use std::path::Path;

fn write_err(path: &Path) -> impl Fn(std::io::Error) -> MeshError + '_ {
    move |source| MeshError::Write {
        source,
        path: path.to_path_buf(),
    }
}

/// A Wavefront OBJ in millimetres with `<stem>.mtl` and a `<stem>.png` diffuse texture beside
/// it. Each vertex's colour is one texel and its uv that texel's centre, so the loader's
/// nearest-texel bake returns the vertex colours exactly.
pub fn write_obj(path: &Path, mesh: &Mesh) -> Result<(), MeshError> {
    mesh.validate_structure(path)?;
    let err = write_err(path);
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("mesh")
        .to_string();
    let n = mesh.positions.len();
    let side = (n as f64).sqrt().ceil().max(1.0) as usize;
    let mut rgba = vec![255u8; side * side * 4];
    let has_colours = mesh.colors.len() == n;
    for i in 0..n {
        let c = if has_colours {
            mesh.colors[i]
        } else {
            glam::Vec3::ONE
        };
        for ch in 0..3 {
            rgba[4 * i + ch] = (c[ch].clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    let png = path.with_file_name(format!("{stem}.png"));
    image::save_buffer(
        &png,
        &rgba,
        side as u32,
        side as u32,
        image::ExtendedColorType::Rgba8,
    )
    .map_err(|e| MeshError::Texture {
        texture: png.clone(),
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let mtl = path.with_file_name(format!("{stem}.mtl"));
    std::fs::write(
        &mtl,
        format!("newmtl body\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {stem}.png\n"),
    )
    .map_err(write_err(&mtl))?;
    let mut normals = mesh.normals.clone();
    if normals.len() != n {
        let mut m = mesh.clone();
        m.compute_normals();
        normals = m.normals;
    }
    let mut out = String::with_capacity(n * 80 + mesh.triangles.len() * 40);
    out.push_str("# written by partpose; units: millimetres\n");
    out.push_str(&format!("mtllib {stem}.mtl\no {stem}\n"));
    let mm = MM_PER_M as f32;
    for p in &mesh.positions {
        out.push_str(&format!("v {} {} {}\n", p.x * mm, p.y * mm, p.z * mm));
    }
    for i in 0..n {
        let u = ((i % side) as f32 + 0.5) / side as f32;
        let v = ((i / side) as f32 + 0.5) / side as f32;
        // OBJ's v grows upwards.
        out.push_str(&format!("vt {u} {}\n", 1.0 - v));
    }
    for nrm in &normals {
        out.push_str(&format!("vn {} {} {}\n", nrm.x, nrm.y, nrm.z));
    }
    out.push_str("usemtl body\n");
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| i + 1);
        out.push_str(&format!("f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}\n"));
    }
    std::fs::write(path, out).map_err(err)
}

fn srgb_to_linear(c: f32) -> f32 {
    let c = c as f64;
    (if c <= 0.040_45 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }) as f32
}

/// A binary glTF 2.0 file: one mesh, one primitive (POSITION in metres, NORMAL, COLOR_0 as
/// linear RGB floats, u32 indices).
pub fn write_glb(path: &Path, mesh: &Mesh) -> Result<(), MeshError> {
    mesh.validate_structure(path)?;
    let n = mesh.positions.len();
    let mut normals = mesh.normals.clone();
    if normals.len() != n {
        let mut m = mesh.clone();
        m.compute_normals();
        normals = m.normals;
    }
    let mut bin: Vec<u8> = Vec::with_capacity(n * 36 + mesh.triangles.len() * 12);
    let push3 = |bin: &mut Vec<u8>, v: [f32; 3]| {
        for x in v {
            bin.extend_from_slice(&x.to_le_bytes());
        }
    };
    for p in &mesh.positions {
        push3(&mut bin, p.to_array());
    }
    for nrm in &normals {
        push3(&mut bin, nrm.normalize_or(glam::Vec3::Z).to_array());
    }
    let has_colours = mesh.colors.len() == n;
    if has_colours {
        for c in &mesh.colors {
            push3(&mut bin, c.to_array().map(srgb_to_linear));
        }
    }
    let index_offset = bin.len();
    for t in &mesh.triangles {
        for i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let bounds = mesh.bounds();
    let (lo, hi) = (bounds.min, bounds.min + bounds.size);
    let v3 = (n * 12) as u64;
    let mut views = vec![
        format!(r#"{{"buffer":0,"byteOffset":0,"byteLength":{v3},"target":34962}}"#),
        format!(r#"{{"buffer":0,"byteOffset":{v3},"byteLength":{v3},"target":34962}}"#),
    ];
    let mut accessors = vec![
        format!(
            r#"{{"bufferView":0,"componentType":5126,"count":{n},"type":"VEC3","min":[{},{},{}],"max":[{},{},{}]}}"#,
            lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
        ),
        format!(r#"{{"bufferView":1,"componentType":5126,"count":{n},"type":"VEC3"}}"#),
    ];
    let mut attributes = String::from(r#""POSITION":0,"NORMAL":1"#);
    if has_colours {
        views.push(format!(
            r#"{{"buffer":0,"byteOffset":{},"byteLength":{v3},"target":34962}}"#,
            2 * v3
        ));
        accessors.push(format!(
            r#"{{"bufferView":2,"componentType":5126,"count":{n},"type":"VEC3"}}"#
        ));
        attributes.push_str(r#","COLOR_0":2"#);
    }
    let iv = views.len();
    views.push(format!(
        r#"{{"buffer":0,"byteOffset":{index_offset},"byteLength":{},"target":34963}}"#,
        mesh.triangles.len() * 12
    ));
    accessors.push(format!(
        r#"{{"bufferView":{iv},"componentType":5125,"count":{},"type":"SCALAR"}}"#,
        mesh.triangles.len() * 3
    ));
    let json = format!(
        r#"{{"asset":{{"version":"2.0","generator":"partpose"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],"meshes":[{{"primitives":[{{"attributes":{{{attributes}}},"indices":{}}}]}}],"buffers":[{{"byteLength":{}}}],"bufferViews":[{}],"accessors":[{}]}}"#,
        accessors.len() - 1,
        bin.len(),
        views.join(","),
        accessors.join(",")
    );
    let mut json = json.into_bytes();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    let err = write_err(path);
    let mut f = std::fs::File::create(path).map_err(&err)?;
    f.write_all(&out).map_err(err)
}
