//! Wavefront OBJ reading through `tobj`: millimetres on disk (like BOP's PLY, per docs/dataset.md),
//! colour from the MTL diffuse texture (`map_Kd`), the diffuse colour `Kd`, or OBJ vertex
//! colours (`v x y z r g b`). Every object in the file is merged into one mesh.

use super::{Mesh, MeshError, Texture, MM_PER_M};
use glam::{Vec2, Vec3};
use std::cell::RefCell;
use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

/// Counts the newlines the parser has consumed, so a parse error can say where it stopped.
struct LineCounting<R> {
    inner: R,
    lines: usize,
}

impl<R: BufRead> Read for LineCounting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.lines += buf[..n].iter().filter(|&&b| b == b'\n').count();
        Ok(n)
    }
}

impl<R: BufRead> BufRead for LineCounting<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.inner.fill_buf()
    }
    fn consume(&mut self, amt: usize) {
        if let Ok(buf) = self.inner.fill_buf() {
            let amt = amt.min(buf.len());
            self.lines += buf[..amt].iter().filter(|&&b| b == b'\n').count();
        }
        self.inner.consume(amt);
    }
}

/// The texture file named by a `map_Kd` value, which may carry options before the name
/// (`-bm 0.5 tex.png`); names with spaces are kept when there are no options.
fn texture_name(map_kd: &str) -> &str {
    let s = map_kd.trim();
    if s.starts_with('-') {
        s.split_whitespace().last().unwrap_or(s)
    } else {
        s
    }
}

pub(crate) fn read_obj(path: &Path) -> Result<Mesh, MeshError> {
    let obj_err = |reason: String| MeshError::Obj {
        reason,
        path: path.to_path_buf(),
    };
    let file = std::fs::File::open(path).map_err(|source| MeshError::Io {
        source,
        path: path.to_path_buf(),
    })?;
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut reader = LineCounting {
        inner: BufReader::new(file),
        lines: 0,
    };
    let options = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
    };
    // tobj folds an unreadable MTL into a generic error; keep the real one to report it.
    let mtl_failure: RefCell<Option<String>> = RefCell::new(None);
    let loaded = tobj::load_obj_buf(&mut reader, &options, |mtl: &Path| {
        let mtl_path = dir.join(mtl);
        let result = tobj::load_mtl(&mtl_path);
        if let Err(e) = &result {
            *mtl_failure.borrow_mut() = Some(format!(
                "cannot load material library {}: {e}",
                mtl_path.display()
            ));
        }
        result
    });
    let (models, materials) = loaded.map_err(|e| {
        obj_err(format!(
            "{e} (detected after {} lines)",
            reader.lines.max(1)
        ))
    })?;
    if let Some(reason) = mtl_failure.into_inner() {
        return Err(obj_err(reason));
    }
    let materials = materials.map_err(|e| obj_err(format!("bad material library: {e}")))?;

    let mut textures: HashMap<PathBuf, Texture> = HashMap::new();
    let mut mesh = Mesh::default();
    for (mi, model) in models.iter().enumerate() {
        let m = &model.mesh;
        let n = m.positions.len() / 3;
        let err_model = |what: &str| obj_err(format!("object '{}' (#{mi}): {what}", model.name));
        let mut part = Mesh {
            positions: m
                .positions
                .chunks_exact(3)
                .map(|p| {
                    Vec3::new(
                        (p[0] as f64 / MM_PER_M) as f32,
                        (p[1] as f64 / MM_PER_M) as f32,
                        (p[2] as f64 / MM_PER_M) as f32,
                    )
                })
                .collect(),
            ..Mesh::default()
        };
        if m.indices.len() % 3 != 0 {
            return Err(err_model("face indices are not triangles"));
        }
        part.triangles = m
            .indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect();
        // Checked per object: after merging, a bad index could land in another object's range.
        for (face, tri) in part.triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::IndexOutOfRange {
                    face,
                    index: index as i64,
                    vertex_count: n,
                    path: path.to_path_buf(),
                });
            }
        }
        if m.normals.len() == 3 * n {
            part.normals = m
                .normals
                .chunks_exact(3)
                .map(|v| Vec3::new(v[0], v[1], v[2]))
                .collect();
        }
        let material = m.material_id.and_then(|id| materials.get(id));
        let texture_file = material
            .and_then(|mat| mat.diffuse_texture.as_deref())
            .map(texture_name)
            .filter(|s| !s.is_empty());
        if let (Some(name), true) = (texture_file, m.texcoords.len() == 2 * n) {
            let tex_path = dir.join(name);
            let tex = match textures.get(&tex_path) {
                Some(t) => t.clone(),
                None => {
                    let t = Texture::load(&tex_path, path)?;
                    textures.insert(tex_path.clone(), t.clone());
                    t
                }
            };
            part.texture = Some(tex);
            // OBJ's v grows upwards; ours grows down the image.
            part.uvs = m
                .texcoords
                .chunks_exact(2)
                .map(|t| Vec2::new(t[0], 1.0 - t[1]))
                .collect();
        } else if m.vertex_color.len() == 3 * n {
            part.colors = m
                .vertex_color
                .chunks_exact(3)
                .map(|c| Vec3::new(c[0], c[1], c[2]).clamp(Vec3::ZERO, Vec3::ONE))
                .collect();
        } else if let Some(kd) = material.and_then(|mat| mat.diffuse) {
            let c = Vec3::from(kd).clamp(Vec3::ZERO, Vec3::ONE);
            part.colors = vec![c; n];
        }
        if part.normals.len() != n {
            part.compute_normals();
        }
        if mi == 0 {
            mesh = part;
        } else {
            mesh.merge(&part);
        }
    }
    Ok(mesh)
}
