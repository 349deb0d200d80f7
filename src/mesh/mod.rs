//! Triangle meshes: loading PLY / OBJ / glTF into one in-memory form (metres), bounds and
//! diameter, and simplified level-of-detail copies for coarse render passes.
//!
//! Owns file parsing and mesh geometry; owns no rendering.

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// An RGBA8 texture (sRGB-encoded), row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

/// An indexed triangle mesh in metres. `normals` always has one entry per vertex;
/// `colors` (sRGB in [0, 1]) and `uvs` are either empty or one per vertex.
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
