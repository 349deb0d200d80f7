//! Triangle meshes: loading PLY / OBJ / glTF into one in-memory form (metres), bounds and
//! diameter, and simplified level-of-detail copies for coarse render passes.
//!
//! Owns file parsing and mesh geometry; owns no rendering. Units: BOP's PLY and OBJ files are in
//! millimetres and glTF is in metres (docs/dataset.md); everything in a [`Mesh`] is metres.
//! Texture coordinates follow the image convention (v = 0 at the top row of the texture, as in
//! glTF); PLY and OBJ store v = 0 at the bottom and are flipped at the file edge.
//!
//! ```
//! use glam::Vec3;
//! use partpose::mesh::Mesh;
//! // A single right triangle with 30 mm and 40 mm legs.
//! let mut mesh = Mesh {
//!     positions: vec![Vec3::ZERO, Vec3::new(0.03, 0.0, 0.0), Vec3::new(0.0, 0.04, 0.0)],
//!     triangles: vec![[0, 1, 2]],
//!     ..Mesh::default()
//! };
//! mesh.compute_normals();
//! assert_eq!(mesh.normals[0], Vec3::Z);
//! assert!((mesh.diameter() - 0.05).abs() < 1e-7);
//! assert_eq!(mesh.bounds().size, Vec3::new(0.03, 0.04, 0.0));
//! ```

mod gltf_file;
mod obj;
mod ops;
mod ply;
mod topology;
mod writers;

pub use ops::{diameter_of, SimplifyConfig};
pub use ply::write_ply;
pub(crate) use topology::{closed_and_outward, wound_outward};
pub use writers::{write_glb, write_obj};

/// The sRGB transfer function: an sRGB-encoded value in [0, 1] (a vertex colour, a texel) →
/// linear light.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// [`srgb_to_linear`] of every 8-bit value (`i / 255`), as a table.
pub fn srgb_byte_to_linear() -> &'static [f32; 256] {
    static LUT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0)))
}

/// Linear light in [0, 1] → sRGB-encoded (the inverse of [`srgb_to_linear`]).
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Millimetres per metre: BOP model files are in millimetres.
pub(crate) const MM_PER_M: f64 = 1000.0;

/// Everything that can go wrong reading or writing a mesh. Every variant names the file
/// (`path`, last) and, where it applies, the element, line, property or index.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("cannot read mesh file {}: {source}", path.display())]
    Io {
        source: std::io::Error,
        path: PathBuf,
    },
    #[error("cannot write mesh file {}: {source}", path.display())]
    Write {
        source: std::io::Error,
        path: PathBuf,
    },
    #[error("unsupported mesh file extension '{extension}' (expected .ply, .obj, .gltf or .glb): {}", path.display())]
    UnsupportedFormat { extension: String, path: PathBuf },
    #[error("bad PLY header at line {line}: {reason}: {}", path.display())]
    Header {
        line: usize,
        reason: String,
        path: PathBuf,
    },
    #[error("unknown PLY property type '{type_name}' for property '{property}' at header line {line}: {}", path.display())]
    UnknownPropertyType {
        property: String,
        type_name: String,
        line: usize,
        path: PathBuf,
    },
    #[error("PLY encoding '{encoding}' is not supported (only ascii and binary_little_endian; convert the file, e.g. with MeshLab): {}", path.display())]
    UnsupportedEncoding { encoding: String, path: PathBuf },
    #[error("truncated binary PLY: element '{element}' {index} (of {count}) runs past the end of the file: {}", path.display())]
    Truncated {
        element: String,
        index: usize,
        count: usize,
        path: PathBuf,
    },
    #[error("bad PLY data at line {line}, element '{element}' {index}, property '{property}': {reason}: {}", path.display())]
    Parse {
        element: String,
        index: usize,
        property: String,
        line: usize,
        reason: String,
        path: PathBuf,
    },
    #[error("bad list in element '{element}' {index}, property '{property}': {reason}: {}", path.display())]
    BadList {
        element: String,
        index: usize,
        property: String,
        reason: String,
        path: PathBuf,
    },
    #[error("mesh has no {what}: {}", path.display())]
    Empty { what: &'static str, path: PathBuf },
    #[error("element '{element}' lacks property '{property}': {}", path.display())]
    MissingProperty {
        element: String,
        property: String,
        path: PathBuf,
    },
    #[error("vertex {vertex} has a non-finite coordinate (NaN or infinity): {}", path.display())]
    NonFinite { vertex: usize, path: PathBuf },
    #[error("face {face} references vertex {index}, but there are only {vertex_count} vertices: {}", path.display())]
    IndexOutOfRange {
        face: usize,
        index: i64,
        vertex_count: usize,
        path: PathBuf,
    },
    #[error("attribute '{attribute}' has {len} entries but the mesh has {expected} vertices: {}", path.display())]
    AttributeLength {
        attribute: &'static str,
        len: usize,
        expected: usize,
        path: PathBuf,
    },
    #[error("cannot load texture {}: {reason}: {}", texture.display(), path.display())]
    Texture {
        texture: PathBuf,
        reason: String,
        path: PathBuf,
    },
    #[error("bad OBJ file: {reason}: {}", path.display())]
    Obj { reason: String, path: PathBuf },
    #[error("bad glTF file: {reason}: {}", path.display())]
    Gltf { reason: String, path: PathBuf },
}

/// An RGBA8 texture (sRGB-encoded), row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl Texture {
    /// Decodes an image file (PNG or JPEG); `mesh_path` is the mesh that named it, for errors.
    pub fn load(texture: &Path, mesh_path: &Path) -> Result<Texture, MeshError> {
        let err = |reason: String| MeshError::Texture {
            texture: texture.to_path_buf(),
            reason,
            path: mesh_path.to_path_buf(),
        };
        let img = image::ImageReader::open(texture)
            .map_err(|e| err(e.to_string()))?
            .with_guessed_format()
            .map_err(|e| err(e.to_string()))?
            .decode()
            .map_err(|e| err(e.to_string()))?;
        let rgba = img.to_rgba8();
        Ok(Texture {
            width: rgba.width(),
            height: rgba.height(),
            rgba: rgba.into_raw(),
        })
    }

    /// The texel nearest to `uv` (image convention, v = 0 at the top, wrapping), as sRGB in [0, 1].
    pub fn sample_nearest(&self, uv: Vec2) -> Vec3 {
        if self.width == 0 || self.height == 0 || self.rgba.len() < 4 {
            return Vec3::splat(MISSING_COLOR);
        }
        let wrap = |t: f32| {
            let f = t - t.floor();
            if f.is_finite() {
                f
            } else {
                0.0
            }
        };
        let x = ((wrap(uv.x) * self.width as f32) as u32).min(self.width - 1);
        let y = ((wrap(uv.y) * self.height as f32) as u32).min(self.height - 1);
        let i = 4 * (y as usize * self.width as usize + x as usize);
        match self.rgba.get(i..i + 3) {
            Some(p) => Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32) / 255.0,
            None => Vec3::splat(MISSING_COLOR),
        }
    }
}

/// Colour (each channel) given to vertices that have none when merged with coloured ones:
/// white, which is also what the renderer assumes for a mesh without colours, and which leaves
/// a texture unchanged where colours multiply it (glTF's rule).
pub(crate) const MISSING_COLOR: f32 = 1.0;

/// An indexed triangle mesh in metres. `normals` always has one entry per vertex;
/// `colors` (sRGB in [0, 1]) and `uvs` are either empty or one per vertex.
/// `uvs` use the image convention: v = 0 at the texture's top row.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub colors: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub texture: Option<Texture>,
    pub triangles: Vec<[u32; 3]>,
}

/// An axis-aligned box in the mesh's frame (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub min: Vec3,
    pub size: Vec3,
}

impl Bounds {
    pub fn max(&self) -> Vec3 {
        self.min + self.size
    }
    pub fn center(&self) -> Vec3 {
        self.min + self.size * 0.5
    }
    pub fn diagonal(&self) -> f32 {
        self.size.length()
    }
}

impl Mesh {
    /// Loads a mesh, choosing the reader by extension (`.ply`, `.obj`, `.gltf`, `.glb`),
    /// converts it to metres, checks it ([`Mesh::validate`]) and fills in normals if the file
    /// has none.
    pub fn load(path: &Path) -> Result<Mesh, MeshError> {
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let mut mesh = match extension.as_str() {
            "ply" => ply::read_ply(path)?,
            "obj" => obj::read_obj(path)?,
            "gltf" | "glb" => gltf_file::read_gltf(path)?,
            _ => {
                return Err(MeshError::UnsupportedFormat {
                    extension,
                    path: path.to_path_buf(),
                })
            }
        };
        if mesh.normals.len() != mesh.positions.len() || mesh.normals.iter().any(|n| !n.is_finite())
        {
            mesh.compute_normals();
        }
        mesh.validate(path)?;
        Ok(mesh)
    }

    /// Checks the invariants every consumer relies on: at least one vertex and one triangle,
    /// finite positions, triangle indices in range, and per-vertex attributes of the right
    /// length. `path` is only used to name the source in the error.
    pub fn validate(&self, path: &Path) -> Result<(), MeshError> {
        self.validate_structure(path)?;
        if self.normals.len() != self.positions.len() {
            return Err(MeshError::AttributeLength {
                attribute: "normals",
                len: self.normals.len(),
                expected: self.positions.len(),
                path: path.to_path_buf(),
            });
        }
        Ok(())
    }

    /// [`Mesh::validate`] without the normals check (for meshes whose normals are yet to be
    /// computed); normals, if present, must still be one per vertex.
    pub(crate) fn validate_structure(&self, path: &Path) -> Result<(), MeshError> {
        let path_buf = || path.to_path_buf();
        if self.positions.is_empty() {
            return Err(MeshError::Empty {
                what: "vertices",
                path: path_buf(),
            });
        }
        if self.triangles.is_empty() {
            return Err(MeshError::Empty {
                what: "triangles",
                path: path_buf(),
            });
        }
        if let Some(vertex) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(MeshError::NonFinite {
                vertex,
                path: path_buf(),
            });
        }
        let n = self.positions.len();
        for (face, tri) in self.triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::IndexOutOfRange {
                    face,
                    index: bad as i64,
                    vertex_count: n,
                    path: path_buf(),
                });
            }
        }
        let check = |attribute: &'static str, len: usize, optional: bool| {
            if len == n || (optional && len == 0) {
                Ok(())
            } else {
                Err(MeshError::AttributeLength {
                    attribute,
                    len,
                    expected: n,
                    path: path_buf(),
                })
            }
        };
        check("normals", self.normals.len(), true)?;
        check("colors", self.colors.len(), true)?;
        check("uvs", self.uvs.len(), true)?;
        Ok(())
    }

    /// Area-weighted vertex normals: each triangle adds its unnormalised face normal (length =
    /// twice its area) to its corners, so small sliver triangles barely count. Vertices on no
    /// (non-degenerate) triangle get +z rather than NaN.
    pub fn compute_normals(&mut self) {
        let mut acc = vec![Vec3::ZERO; self.positions.len()];
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|i| i as usize);
            let (Some(pa), Some(pb), Some(pc)) = (
                self.positions.get(a),
                self.positions.get(b),
                self.positions.get(c),
            ) else {
                continue;
            };
            let n = (*pb - *pa).cross(*pc - *pa);
            if !n.is_finite() {
                continue;
            }
            acc[a] += n;
            acc[b] += n;
            acc[c] += n;
        }
        self.normals = acc
            .into_iter()
            .map(|n| n.try_normalize().unwrap_or(Vec3::Z))
            .collect();
    }

    /// The axis-aligned bounds of all vertices (zero-size at the origin for an empty mesh).
    pub fn bounds(&self) -> Bounds {
        let mut it = self.positions.iter().filter(|p| p.is_finite());
        let Some(first) = it.next() else {
            return Bounds {
                min: Vec3::ZERO,
                size: Vec3::ZERO,
            };
        };
        let (min, max) = it.fold((*first, *first), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        Bounds {
            min,
            size: max - min,
        }
    }
}
