//! glTF 2.0 / GLB reading through the `gltf` crate: metres (as the glTF spec says), every mesh
//! instance placed by its node's world transform, base-colour texture and factor, `COLOR_0`,
//! `TEXCOORD_n` (the set the base-colour texture names) and normals. All primitives are merged.

use super::{srgb_to_linear, Mesh, MeshError, Texture};
use glam::{Mat3, Mat4, Vec2, Vec3, Vec4};
use std::collections::HashMap;
use std::path::Path;

/// Deeper node hierarchies than this are treated as malformed (guards against cycles, which
/// the glTF validator does not reject).
const MAX_NODE_DEPTH: usize = 256;

/// glTF colours (factors, `COLOR_0`) are linear; ours are sRGB-encoded.
/// Computed in f64 so that 1.0 maps to exactly 1.0.
fn linear_to_srgb(c: f32) -> f32 {
    let c = (c as f64).clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    };
    s as f32
}

/// Converts gltf's decoded image to RGBA8; `None` for a size that does not match its data.
fn to_rgba8(img: &gltf::image::Data) -> Option<Texture> {
    use gltf::image::Format;
    let px = img.width as usize * img.height as usize;
    let (channels, bytes_per_channel) = match img.format {
        Format::R8 => (1, 1),
        Format::R8G8 => (2, 1),
        Format::R8G8B8 => (3, 1),
        Format::R8G8B8A8 => (4, 1),
        Format::R16 => (1, 2),
        Format::R16G16 => (2, 2),
        Format::R16G16B16 => (3, 2),
        Format::R16G16B16A16 => (4, 2),
        Format::R32G32B32FLOAT => (3, 4),
        Format::R32G32B32A32FLOAT => (4, 4),
    };
    if img.pixels.len() < px * channels * bytes_per_channel {
        return None;
    }
    let channel = |i: usize| -> u8 {
        let at = i * bytes_per_channel;
        match bytes_per_channel {
            1 => img.pixels[at],
            // 16-bit data is native-endian u16; keep the high byte.
            2 => (u16::from_ne_bytes([img.pixels[at], img.pixels[at + 1]]) >> 8) as u8,
            _ => {
                let f = f32::from_ne_bytes([
                    img.pixels[at],
                    img.pixels[at + 1],
                    img.pixels[at + 2],
                    img.pixels[at + 3],
                ]);
                (linear_to_srgb(f) * 255.0).round() as u8
            }
        }
    };
    let mut rgba = Vec::with_capacity(px * 4);
    for p in 0..px {
        let base = p * channels;
        let c = |k: usize| channel(base + k);
        let texel = match channels {
            1 => [c(0), c(0), c(0), 255],
            2 => [c(0), c(0), c(0), c(1)],
            3 => [c(0), c(1), c(2), 255],
            _ => [c(0), c(1), c(2), c(3)],
        };
        rgba.extend_from_slice(&texel);
    }
    Some(Texture {
        width: img.width,
        height: img.height,
        rgba,
    })
}

struct Ctx<'a> {
    path: &'a Path,
    buffers: &'a [gltf::buffer::Data],
    images: &'a [gltf::image::Data],
    textures: HashMap<(usize, [u32; 4]), Texture>,
    parts: Vec<Mesh>,
}

impl Ctx<'_> {
    fn err(&self, reason: String) -> MeshError {
        MeshError::Gltf {
            reason,
            path: self.path.to_path_buf(),
        }
    }

    /// Base-colour texture with the factor multiplied in (in linear light, as glTF defines),
    /// so the renderer needs no per-material factor.
    fn texture(&mut self, image: usize, factor: Vec4) -> Result<Texture, MeshError> {
        let key = (image, factor.to_array().map(f32::to_bits));
        if let Some(t) = self.textures.get(&key) {
            return Ok(t.clone());
        }
        let data = self
            .images
            .get(image)
            .ok_or_else(|| self.err(format!("image {image} is missing")))?;
        let mut tex = to_rgba8(data)
            .ok_or_else(|| self.err(format!("image {image} has fewer pixels than its size")))?;
        if factor != Vec4::ONE {
            for texel in tex.rgba.chunks_exact_mut(4) {
                for k in 0..3 {
                    let lin = srgb_to_linear(texel[k] as f32 / 255.0) * factor[k];
                    texel[k] = (linear_to_srgb(lin) * 255.0).round() as u8;
                }
                texel[3] = (texel[3] as f32 * factor.w.clamp(0.0, 1.0)).round() as u8;
            }
        }
        self.textures.insert(key, tex.clone());
        Ok(tex)
    }

    fn visit(&mut self, node: gltf::Node<'_>, parent: Mat4, depth: usize) -> Result<(), MeshError> {
        if depth > MAX_NODE_DEPTH {
            return Err(self.err(format!(
                "node hierarchy deeper than {MAX_NODE_DEPTH} (a cycle?) at node {}",
                node.index()
            )));
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                self.primitive(&prim, world, node.index(), mesh.index())?;
            }
        }
        for child in node.children() {
            self.visit(child, world, depth + 1)?;
        }
        Ok(())
    }

    fn primitive(
        &mut self,
        prim: &gltf::Primitive<'_>,
        world: Mat4,
        node: usize,
        mesh_index: usize,
    ) -> Result<(), MeshError> {
        use gltf::mesh::Mode;
        let where_ = format!("node {node}, mesh {mesh_index}, primitive {}", prim.index());
        let buffers = self.buffers;
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let Some(positions) = reader.read_positions() else {
            return Err(self.err(format!("{where_}: no POSITION attribute")));
        };
        let local: Vec<Vec3> = positions.map(Vec3::from).collect();
        let n = local.len();
        let flat: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..n as u32).collect(),
        };
        let triangles: Vec<[u32; 3]> = match prim.mode() {
            Mode::Triangles => flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
            Mode::TriangleStrip => (2..flat.len())
                .map(|i| {
                    // Every other strip triangle is reversed to keep one winding.
                    if i % 2 == 0 {
                        [flat[i - 2], flat[i - 1], flat[i]]
                    } else {
                        [flat[i - 1], flat[i - 2], flat[i]]
                    }
                })
                .collect(),
            Mode::TriangleFan => (2..flat.len())
                .map(|i| [flat[0], flat[i - 1], flat[i]])
                .collect(),
            // Points and lines have no surface to render.
            _ => return Ok(()),
        };
        for (face, tri) in triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(self.err(format!(
                    "{where_}: triangle {face} references vertex {index}, but there are only {n}"
                )));
            }
        }
        let normal_from_local = Mat3::from_mat4(world).inverse().transpose();
        let mirrored = Mat3::from_mat4(world).determinant() < 0.0;
        let mut part = Mesh {
            positions: local.iter().map(|p| world.transform_point3(*p)).collect(),
            triangles: if mirrored {
                triangles.iter().map(|t| [t[0], t[2], t[1]]).collect()
            } else {
                triangles
            },
            ..Mesh::default()
        };
        if let Some(normals) = reader.read_normals() {
            let normals: Vec<Vec3> = normals
                .map(|v| {
                    (normal_from_local * Vec3::from(v))
                        .try_normalize()
                        .unwrap_or(Vec3::Z)
                })
                .collect();
            if normals.len() == n {
                part.normals = normals;
            }
        }
        if part.normals.len() != n {
            part.compute_normals();
        }

        let pbr = prim.material().pbr_metallic_roughness();
        let factor = Vec4::from(pbr.base_color_factor());
        let colors: Option<Vec<Vec3>> = reader
            .read_colors(0)
            .map(|c| c.into_rgb_f32().map(Vec3::from).collect());
        let colors = colors.filter(|c| c.len() == n);
        if let Some(info) = pbr.base_color_texture() {
            let set = info.tex_coord();
            let uvs: Option<Vec<Vec2>> = reader
                .read_tex_coords(set)
                .map(|t| t.into_f32().map(Vec2::from).collect());
            match uvs {
                Some(uvs) if uvs.len() == n => {
                    let image = info.texture().source().index();
                    part.texture = Some(self.texture(image, factor)?);
                    part.uvs = uvs;
                }
                _ => {
                    return Err(self.err(format!(
                        "{where_}: base-colour texture uses TEXCOORD_{set}, which is missing"
                    )))
                }
            }
            if let Some(c) = colors {
                part.colors = c.iter().map(|c| c.map(linear_to_srgb)).collect();
            }
        } else {
            let rgb = factor.truncate();
            part.colors = match colors {
                Some(c) => c.iter().map(|c| (*c * rgb).map(linear_to_srgb)).collect(),
                None => vec![rgb.map(linear_to_srgb); n],
            };
        }
        self.parts.push(part);
        Ok(())
    }
}

pub(crate) fn read_gltf(path: &Path) -> Result<Mesh, MeshError> {
    if !path.exists() {
        // gltf's own message for this ("I/O error") would hide which file is missing.
        return Err(MeshError::Io {
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
            path: path.to_path_buf(),
        });
    }
    // gltf 1.4's validator indexes accessors before checking them and panics on some
    // malformed files; a bad file must be an error, so the panic is caught here.
    let imported =
        std::panic::catch_unwind(|| gltf::import(path)).map_err(|_| MeshError::Gltf {
            reason: "malformed glTF (the gltf reader failed while validating it)".to_string(),
            path: path.to_path_buf(),
        })?;
    let (doc, buffers, images) = imported.map_err(|e| MeshError::Gltf {
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let mut ctx = Ctx {
        path,
        buffers: &buffers,
        images: &images,
        textures: HashMap::new(),
        parts: Vec::new(),
    };
    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    match scene {
        Some(scene) => {
            for node in scene.nodes() {
                ctx.visit(node, Mat4::IDENTITY, 0)?;
            }
        }
        None => {
            // No scene: the spec leaves rendering to the application; draw the root nodes.
            let mut is_child = vec![false; doc.nodes().len()];
            for node in doc.nodes() {
                for c in node.children() {
                    if let Some(flag) = is_child.get_mut(c.index()) {
                        *flag = true;
                    }
                }
            }
            for node in doc.nodes() {
                if !is_child.get(node.index()).copied().unwrap_or(true) {
                    ctx.visit(node, Mat4::IDENTITY, 0)?;
                }
            }
        }
    }
    let mut parts = ctx.parts.into_iter();
    let mut mesh = parts.next().unwrap_or_default();
    for part in parts {
        mesh.merge(&part);
    }
    Ok(mesh)
}
