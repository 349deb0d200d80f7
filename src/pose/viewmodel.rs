//! The sparse viewpoint model: the refinement's render-free stand-in for the renderer.
//!
//! Built once per object and ROI crop of its mesh: surface points sampled at random with a
//! density tied to the fine crop's pixel size (each with its face normal and linear-light
//! albedo), a Fibonacci sphere of viewpoints around the ROI centre, and per viewpoint the set of
//! points visible from it (an orthographic point z-buffer along the viewpoint's direction).
//!
//! At run time a hypothesis takes its nearest viewpoint's points ([`ViewModel::seen_from`]),
//! moves them into the camera and drops those facing away; the score, the depth offset and
//! ICP's source project them into the crop (`pose::score::score_points` and its neighbours).
//! An articulated object's joint search scores its links' points together
//! (`pose::score::score_points_composite`). [`ViewModel::render`] instead splats each point as
//! a small disc on its own tangent plane into a tile with a z-buffer, shading as the renderer's
//! shaders do, for anything that wants [`Renders`] (the tests compare it with the rendered
//! depth; nothing in the estimator draws from it). Only the final check renders the full mesh.
//!
//! Why these numbers (none was chosen on data):
//! - `points_per_pixel` 2: the points are scattered at random (Poisson), so a disc of radius
//!   `r` leaves a fraction exp(−π r² ρ) of the surface uncovered; with 2 points per crop pixel
//!   and `splat_radius_spacings` 1.5 (r ≈ 1.06 crop pixels) that is exp(−π · 2.25) ≈ 0.1 %.
//! - `viewpoints` 1000: neighbours on the sphere are ~6.5° apart, less than the ±15° turns the
//!   first refinement steps take and far less than the ~30° the hypotheses are apart.
//! - The visibility z-buffer's cell is 2 spacings (4 points per cell on average, an empty cell
//!   1.8 %); a point is visible when it is within 2 spacings, plus what its own slope across a
//!   cell allows, of the nearest point in its cell, and (on a mesh that is not consistently
//!   wound outwards) turned the same way as that nearest point.
//! - `points_per_score` 500: the sums' sampling error is ~1/√500 ≈ 4.5 %, and neighbouring
//!   poses share the subset, so their differences are steadier still. On the development seeds
//!   (variant seeds 11 and 12, every 3rd test pair, 192) 1000 scored 150 (147 with ICP's points
//!   capped too), 500 scored 154 at 58 % of the pose time, 300 scored 144; earlier, 3000 gave
//!   the same success as 1000 for 1.8× the time.

use super::crop::colour_contrast;
use crate::geometry::{Intrinsics, Pose};
use crate::mesh::{linear_to_srgb, srgb_to_linear, Mesh};
use crate::render::{RenderConfig, Renders, View};
use glam::{Vec2, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The visibility cache's file format: magic, version (u32), point and viewpoint counts (u64),
/// then per viewpoint a bitset over the points (u64 words, little-endian).
const CACHE_MAGIC: &[u8; 8] = b"PPVMVIS\0";
const CACHE_VERSION: u32 = 1;

/// What [`ViewModel::use_cache`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CacheUse {
    Loaded(PathBuf),
    Built(PathBuf),
    /// The file was there but not readable as this model's (cut short, another version).
    Replaced(PathBuf),
}

#[derive(Debug, thiserror::Error)]
pub enum ViewCacheError {
    #[error("viewpoint cache {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// How dense and how many: see the module's derivations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ViewModelConfig {
    pub viewpoints: usize,
    /// Surface points per fine-crop pixel (at the crop's scale: the pixel's footprint on a
    /// surface facing the camera at the ROI's depth).
    pub points_per_pixel: f32,
    /// Splat disc radius in point spacings.
    pub splat_radius_spacings: f32,
    /// A model larger than this many points is sampled more sparsely (memory bound).
    pub max_points: usize,
    /// Points one full score sums over (a random subset of what the pose sees): the sums'
    /// relative sampling error is about 1/√n, 4.5 % at 500. Sampled scores (every `stride`-th
    /// pixel in x and y for renders) use n / stride².
    pub points_per_score: usize,
}

impl Default for ViewModelConfig {
    fn default() -> Self {
        Self {
            viewpoints: 1000,
            points_per_pixel: 2.0,
            splat_radius_spacings: 1.5,
            max_points: 150_000,
            points_per_score: 500,
        }
    }
}

/// One object's (or one ROI crop's) sparse viewpoint model.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewModel {
    /// Mean distance between neighbouring points (metres) and the splat disc radius.
    pub spacing_m: f32,
    pub radius_m: f32,
    /// Model-frame centre the viewpoints look at (the ROI centre).
    pub centre: Vec3,
    /// Both faces of a triangle can be seen (the whole mesh is not closed and wound outwards).
    pub two_sided: bool,
    pub points: Vec<Vec3>,
    /// Unit face normals (model frame).
    pub normals: Vec<Vec3>,
    /// Linear-light albedo (vertex colour × texture).
    pub albedo: Vec<[f32; 3]>,
    /// Per point, its albedo edge: the largest [`colour_contrast`] of its albedo against the
    /// points within 1.35 fine-crop pixels facing the same way: a band about two pixels wide
    /// along every print border, as a render's neighbours two pixels apart see it.
    pub edge: Vec<f32>,
    /// Unit directions from `centre` towards each viewpoint's camera (model frame).
    pub viewpoints: Vec<Vec3>,
    /// Per viewpoint, the indices of the points it sees, worked out on first use (a training
    /// trial's crop meets a few hundred of the viewpoints, and building all of them up front
    /// would cost more than the trial: about 1 ms each for 30k points), or all at once and
    /// read back from disk by [`ViewModel::use_cache`].
    visible: Vec<std::sync::OnceLock<Vec<u32>>>,
    /// The renderer's shading: colour = albedo · (ambient + diffuse · |n · l|).
    pub(crate) ambient: f32,
    pub(crate) diffuse: f32,
    points_per_score: usize,
}

/// Unit vectors spread evenly over the sphere (Fibonacci lattice).
pub fn fibonacci_sphere(n: usize) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).max(0.0).sqrt();
            let a = golden * i as f32;
            Vec3::new(r * a.cos(), y, r * a.sin())
        })
        .collect()
}

/// A small deterministic generator (SplitMix64), so the same mesh always gives the same model.
struct SplitMix(u64);

impl SplitMix {
    fn next_f32(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Linear light in [0, 1] → 8-bit sRGB, by a 4096-entry table.
pub(crate) fn linear_to_srgb_u8(v: f32) -> u8 {
    srgb_byte_of(linear_to_srgb_table(), v)
}

/// The table behind [`linear_to_srgb_u8`], for a loop that looks it up once.
pub(crate) fn linear_to_srgb_table() -> &'static [u8] {
    static LUT: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    LUT.get_or_init(|| {
        (0..4096)
            .map(|i| {
                let s = linear_to_srgb(i as f32 / 4095.0);
                (s * 255.0).round().clamp(0.0, 255.0) as u8
            })
            .collect()
    })
}

/// [`linear_to_srgb_u8`] from its table.
#[inline]
pub(crate) fn srgb_byte_of(table: &[u8], v: f32) -> u8 {
    // Rounding by truncation: the argument is in [0, 4095.5].
    table[(v.clamp(0.0, 1.0) * 4095.0 + 0.5) as usize]
}

impl ViewModel {
    /// The point spacing for a ROI of diameter `roi_diameter_m` seen in a fine crop of
    /// `fine_px` pixels that spans `crop_scale` ROI diameters.
    pub fn spacing_for(
        roi_diameter_m: f32,
        crop_scale: f32,
        fine_px: u32,
        cfg: &ViewModelConfig,
    ) -> f32 {
        let pixel = crop_scale * roi_diameter_m / fine_px.max(1) as f32;
        pixel / cfg.points_per_pixel.max(1e-3).sqrt()
    }

    /// Samples `mesh` (metres, model frame; texture sampled where it has one) at `spacing_m`
    /// and works out what each viewpoint around `centre` sees.
    pub fn build(
        mesh: &Mesh,
        centre: Vec3,
        spacing_m: f32,
        two_sided: bool,
        render: &RenderConfig,
        cfg: &ViewModelConfig,
    ) -> ViewModel {
        let area: f32 = mesh.triangles.iter().map(|t| triangle_area(mesh, t)).sum();
        // Sparser when the budget says so: the count goes with 1 / spacing².
        let wanted = area / (spacing_m * spacing_m).max(1e-12);
        let spacing_m = if wanted > cfg.max_points as f32 {
            spacing_m * (wanted / cfg.max_points as f32).sqrt()
        } else {
            spacing_m
        };
        let density = 1.0 / (spacing_m * spacing_m).max(1e-12);
        let mut rng = SplitMix(0x005e_ed0f_7015);
        let (mut points, mut normals, mut albedo) = (Vec::new(), Vec::new(), Vec::new());
        let textured = mesh.texture.is_some() && mesh.uvs.len() == mesh.positions.len();
        let coloured = mesh.colors.len() == mesh.positions.len();
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            let face = (b - a).cross(c - a);
            let expected = 0.5 * face.length() * density;
            let count = (expected + rng.next_f32()).floor() as usize;
            if count == 0 || face.length_squared() < 1e-20 {
                continue;
            }
            let normal = face.normalize();
            for _ in 0..count {
                let (r1, r2) = (rng.next_f32().sqrt(), rng.next_f32());
                let w = [1.0 - r1, r1 * (1.0 - r2), r1 * r2];
                points.push(a * w[0] + b * w[1] + c * w[2]);
                normals.push(normal);
                let mut col = [1.0f32; 3];
                if coloured {
                    let v = t.map(|i| mesh.colors[i as usize]);
                    let s = v[0] * w[0] + v[1] * w[1] + v[2] * w[2];
                    col = [s.x, s.y, s.z].map(srgb_to_linear);
                }
                if textured {
                    let uv: Vec2 = t
                        .iter()
                        .zip(w)
                        .map(|(&i, wi)| mesh.uvs[i as usize] * wi)
                        .sum();
                    if let Some(tex) = &mesh.texture {
                        let texel = tex.sample_nearest(uv);
                        col = [
                            col[0] * srgb_to_linear(texel.x),
                            col[1] * srgb_to_linear(texel.y),
                            col[2] * srgb_to_linear(texel.z),
                        ];
                    }
                }
                albedo.push(col);
            }
        }
        // Points within 1.35 fine-crop pixels: at 2 random points per pixel² the points that
        // find one across a border make a band 2.0 pixels wide on average (1.2 within 1 pixel),
        // as wide as a render's band of pixels whose neighbours straddle the border.
        let pixel_m = spacing_m * cfg.points_per_pixel.max(1e-3).sqrt();
        let edge = albedo_edges(
            &points,
            &normals,
            &albedo,
            (1.35 * pixel_m).max(1.5 * spacing_m),
        );
        let viewpoints = fibonacci_sphere(cfg.viewpoints.max(1));
        let visible = viewpoints
            .iter()
            .map(|_| std::sync::OnceLock::new())
            .collect();
        ViewModel {
            spacing_m,
            radius_m: cfg.splat_radius_spacings * spacing_m,
            centre,
            two_sided,
            points,
            normals,
            albedo,
            edge,
            viewpoints,
            visible,
            ambient: render.ambient,
            diffuse: render.diffuse,
            points_per_score: cfg.points_per_score,
        }
    }

    /// Index of the viewpoint nearest to the direction `dir` (model frame; on equal distance
    /// the higher index). The Fibonacci lattice is ordered by y, and for unit vectors
    /// |Δy| ≤ the chord between them, so the scan starts at the viewpoint of nearest y and
    /// stops on each side once |Δy| exceeds the best chord so far: exact, and about 2 √n
    /// dot products instead of n.
    pub fn nearest_viewpoint(&self, dir: Vec3) -> usize {
        let d = dir.normalize_or_zero();
        let n = self.viewpoints.len();
        if n == 0 {
            return 0;
        }
        let start = (((1.0 - d.y) * n as f32 * 0.5 - 0.5).round().max(0.0) as usize).min(n - 1);
        let mut best = (self.viewpoints[start].dot(d), start);
        // Outwards from `start` on one side, until |Δy| exceeds the best chord so far.
        let mut scan = |side: &mut dyn Iterator<Item = usize>| {
            for i in side {
                let v = self.viewpoints[i];
                if (v.y - d.y).abs() > (2.0 - 2.0 * best.0).max(0.0).sqrt() + 1e-6 {
                    break;
                }
                let dot = v.dot(d);
                if dot > best.0 || (dot == best.0 && i > best.1) {
                    best = (dot, i);
                }
            }
        };
        scan(&mut (start + 1..n));
        scan(&mut (0..start).rev());
        best.1
    }

    /// The key of this model's visibility: a SHA-256 over everything it depends on (the
    /// format version, the points, their normals, spacing, sidedness and viewpoints), so a
    /// changed mesh, crop, density or viewpoint count gives another key. Hex, 32 digits.
    pub fn visibility_key(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(CACHE_MAGIC);
        h.update(CACHE_VERSION.to_le_bytes());
        h.update(self.spacing_m.to_le_bytes());
        h.update([self.two_sided as u8]);
        for v in self
            .points
            .iter()
            .chain(&self.normals)
            .chain(&self.viewpoints)
        {
            for c in v.to_array() {
                h.update(c.to_le_bytes());
            }
        }
        h.finalize()[..16]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }

    /// The visibility of every viewpoint from `dir/viewmodel-<key>.bin` when it is there and
    /// whole; else worked out (all viewpoints, in parallel) and written there atomically. A
    /// cache that cannot be read is rebuilt; one that cannot be written is an error for the
    /// caller to report, and the model is complete either way.
    pub fn use_cache(&self, dir: &Path) -> Result<CacheUse, ViewCacheError> {
        let path = dir.join(format!("viewmodel-{}.bin", self.visibility_key()));
        let found = match std::fs::read(&path) {
            Ok(bytes) => Some(self.decode(&bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(ViewCacheError::Io { path, source: e }),
        };
        if let Some(Some(lists)) = found {
            for (slot, list) in self.visible.iter().zip(lists) {
                let _ = slot.set(list);
            }
            return Ok(CacheUse::Loaded(path));
        }
        self.compute_all();
        self.write_cache(&path)?;
        Ok(match found {
            Some(_) => CacheUse::Replaced(path),
            None => CacheUse::Built(path),
        })
    }

    /// Works out every viewpoint's visibility not yet known (in parallel).
    pub fn compute_all(&self) {
        (0..self.viewpoints.len()).into_par_iter().for_each(|v| {
            self.visible_from(v);
        });
    }

    fn write_cache(&self, path: &Path) -> Result<(), ViewCacheError> {
        let io = |source| ViewCacheError::Io {
            path: path.to_path_buf(),
            source,
        };
        let dir = path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut bytes = Vec::new();
        bytes.extend_from_slice(CACHE_MAGIC);
        bytes.extend_from_slice(&CACHE_VERSION.to_le_bytes());
        bytes.extend_from_slice(&(self.points.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&(self.viewpoints.len() as u64).to_le_bytes());
        let words = self.points.len().div_ceil(64);
        for v in 0..self.viewpoints.len() {
            let mut bits = vec![0u64; words];
            for &i in self.visible_from(v) {
                bits[i as usize / 64] |= 1 << (i % 64);
            }
            for w in bits {
                bytes.extend_from_slice(&w.to_le_bytes());
            }
        }
        let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(io)?;
        std::io::Write::write_all(&mut tmp, &bytes).map_err(io)?;
        // Readable by everyone, as a plain file would be (a temporary file is the owner's
        // only): a cache folder may be shared by a cluster's users.
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            tmp.as_file()
                .set_permissions(std::fs::Permissions::from_mode(0o644))
                .map_err(io)?;
        }
        tmp.persist(path).map_err(|e| io(e.error))?;
        Ok(())
    }

    /// The visibility lists in a cache file's bytes; `None` when they are not this model's
    /// (another version or size) or cut short.
    fn decode(&self, bytes: &[u8]) -> Option<Vec<Vec<u32>>> {
        let header = CACHE_MAGIC.len() + 4 + 16;
        let words = self.points.len().div_ceil(64);
        let want = header + self.viewpoints.len() * words * 8;
        if bytes.len() != want || &bytes[..CACHE_MAGIC.len()] != CACHE_MAGIC {
            return None;
        }
        let u = |at: usize, n: usize| -> u64 {
            let mut b = [0u8; 8];
            b[..n].copy_from_slice(&bytes[at..at + n]);
            u64::from_le_bytes(b)
        };
        let m = CACHE_MAGIC.len();
        if u(m, 4) != CACHE_VERSION as u64
            || u(m + 4, 8) != self.points.len() as u64
            || u(m + 12, 8) != self.viewpoints.len() as u64
        {
            return None;
        }
        Some(
            bytes[header..]
                .chunks_exact(words * 8)
                .map(|chunk| {
                    let mut list = Vec::new();
                    for (wi, w) in chunk.chunks_exact(8).enumerate() {
                        let mut w = u64::from_le_bytes(w.try_into().expect("8 bytes"));
                        while w != 0 {
                            list.push((wi * 64) as u32 + w.trailing_zeros());
                            w &= w - 1;
                        }
                    }
                    list
                })
                .collect(),
        )
    }

    /// Indices of the points visible from viewpoint `v`.
    pub fn visible_from(&self, v: usize) -> &[u32] {
        self.visible[v].get_or_init(|| {
            visibility(
                &self.points,
                &self.normals,
                self.viewpoints[v],
                self.spacing_m,
                self.two_sided,
            )
        })
    }

    /// The points `pose` sees (its nearest viewpoint's), thinned to every `keep`-th so that
    /// neighbours are at least `min_spacing_px` apart in a tile of focal length `f_px`; and
    /// `keep`.
    pub fn seen_from(&self, pose: &Pose, f_px: f32, min_spacing_px: f32) -> (&[u32], usize) {
        let z_ref = pose.transform_point(self.centre).z.max(1e-3);
        let spacing_px = self.spacing_m * f_px / z_ref;
        let keep = ((min_spacing_px / spacing_px).powi(2).floor() as usize).max(1);
        (self.visible_from(self.viewpoint_of(pose)), keep)
    }

    /// Points a score sampled at every `stride`-th pixel sums over
    /// ([`ViewModelConfig::points_per_score`] / stride²).
    pub fn budget(&self, stride: usize) -> usize {
        (self.points_per_score / (stride * stride).max(1)).max(1)
    }

    /// The viewpoint a camera at `pose` looks from.
    pub fn viewpoint_of(&self, pose: &Pose) -> usize {
        let camera_in_model = pose.inverse().translation;
        self.nearest_viewpoint(camera_in_model - self.centre)
    }

    /// Splats every view into a tile of its intrinsics' size (all views must share it), with
    /// shaded sRGB colour when `color`: what [`crate::render::Renderer::render`] returns for
    /// the mesh the model was sampled from.
    pub fn render(&self, views: &[View], color: bool) -> Renders {
        let Some(first) = views.first() else {
            return Renders::from_tiles(0, 0, 0, Vec::new(), Vec::new());
        };
        let (w, h) = (first.intrinsics.width, first.intrinsics.height);
        let n = (w * h) as usize;
        let tiles: Vec<(Vec<f32>, Vec<[u8; 4]>)> = views
            .par_iter()
            .map(|v| self.splat(&v.camera_from_object, &v.intrinsics, color))
            .collect();
        let mut depth = Vec::with_capacity(n * views.len());
        let mut colours = Vec::with_capacity(if color { n * views.len() } else { 0 });
        for (d, c) in tiles {
            depth.extend(d);
            colours.extend(c);
        }
        Renders::from_tiles(w, h, views.len(), depth, colours)
    }

    fn splat(&self, pose: &Pose, k: &Intrinsics, color: bool) -> (Vec<f32>, Vec<[u8; 4]>) {
        let (w, h) = (k.width as i64, k.height as i64);
        let n = (w * h) as usize;
        let mut depth = vec![f32::INFINITY; n];
        let mut winner = vec![u32::MAX; n];
        let f = k.fx.max(k.fy);
        // Points closer together than this many tile pixels are thinned (every `keep`-th, the
        // discs grown to match): the work goes with the tile's pixels, not the model's points.
        let (visible, keep) = self.seen_from(pose, f, MIN_SPACING_PX);
        let r = self.radius_m * (keep as f32).sqrt();
        for &i in visible.iter().step_by(keep) {
            let i = i as usize;
            let q = pose.transform_point(self.points[i]);
            let nq = pose.rotation * self.normals[i];
            let facing = nq.dot(q);
            // Facing the camera, and not so oblique that the disc's depth slope explodes.
            if q.z <= 1e-3 || (!self.two_sided && facing >= 0.0) || nq.z.abs() < 0.05 {
                continue;
            }
            let (u, v) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
            // The tangent plane's depth, linearised in the pixel offsets from (u, v): for
            // z = (n·q) / (n·d(u, v)), dz/du = −z² n.x / (fx n·q), dz/dv likewise.
            let z0 = q.z;
            let gu = -z0 * nq.x / (k.fx * (nq.dot(q) / z0));
            let gv = -z0 * nq.y / (k.fy * (nq.dot(q) / z0));
            let rp = r * f / z0;
            let rp2 = rp * rp;
            // Integer floor and ceiling (f32::floor is a libm call on baseline x86-64); tile
            // coordinates are far inside ±OFFSET.
            const OFFSET: f32 = 1.0e6;
            let floor = |x: f32| (x + OFFSET) as i64 - OFFSET as i64;
            let (x0, x1) = (-floor(rp - u), floor(u + rp));
            let (y0, y1) = (-floor(rp - v), floor(v + rp));
            for y in y0.max(0)..=y1.min(h - 1) {
                let dv = y as f32 - v;
                let row = (y * w) as usize;
                for x in x0.max(0)..=x1.min(w - 1) {
                    let du = x as f32 - u;
                    if du * du + dv * dv > rp2 {
                        continue;
                    }
                    let z = z0 + gu * du + gv * dv;
                    let j = row + x as usize;
                    // The disc's radius holds in depth too (an oblique face's long ellipse
                    // would otherwise reach in front of its neighbours).
                    if (z - z0).abs() <= r && z < depth[j] {
                        depth[j] = z;
                        winner[j] = i as u32;
                    }
                }
            }
        }
        let colours = if color {
            winner
                .iter()
                .map(|&i| {
                    if i == u32::MAX {
                        return [0, 0, 0, 0];
                    }
                    let i = i as usize;
                    let q = pose.transform_point(self.points[i]);
                    let nq = pose.rotation * self.normals[i];
                    let lambert = nq.dot(-q.normalize_or_zero()).abs();
                    let s = self.ambient + self.diffuse * lambert;
                    let a = self.albedo[i];
                    [
                        linear_to_srgb_u8(a[0] * s),
                        linear_to_srgb_u8(a[1] * s),
                        linear_to_srgb_u8(a[2] * s),
                        255,
                    ]
                })
                .collect()
        } else {
            Vec::new()
        };
        for z in &mut depth {
            if !z.is_finite() {
                *z = 0.0;
            }
        }
        (depth, colours)
    }
}

/// Below this many tile pixels between neighbouring points, the splat thins them.
const MIN_SPACING_PX: f32 = 0.7;

/// [`ViewModel::edge`]: each point's largest albedo contrast with the points within `radius`
/// that face the same way (normals less than 90° apart: not the other sheet of a thin part),
/// through a hash grid of `radius` cells. Albedo carries no shading, so a crease needs no
/// test of its own, and a scan's face normals scatter too much between neighbouring
/// triangles for a tighter one (it halved the edges found on the demo's scanned caps).
fn albedo_edges(points: &[Vec3], normals: &[Vec3], albedo: &[[f32; 3]], radius: f32) -> Vec<f32> {
    use std::collections::HashMap;
    let cell = |p: Vec3| (p / radius).floor().as_ivec3();
    let mut grid: HashMap<glam::IVec3, Vec<u32>> = HashMap::new();
    for (i, &p) in points.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i as u32);
    }
    let r2 = radius * radius;
    points
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let c = cell(p);
            let mut e = 0.0f32;
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let Some(list) = grid.get(&(c + glam::IVec3::new(dx, dy, dz))) else {
                            continue;
                        };
                        for &k in list {
                            let k = k as usize;
                            if points[k].distance_squared(p) <= r2
                                && normals[k].dot(normals[i]) >= 0.0
                            {
                                e = e.max(colour_contrast(albedo[i], albedo[k]));
                            }
                        }
                    }
                }
            }
            e
        })
        .collect()
}

fn triangle_area(mesh: &Mesh, t: &[u32; 3]) -> f32 {
    let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
    0.5 * (b - a).cross(c - a).length()
}

/// The points visible from direction `v`: facing it (unless two-sided) and not
/// behind another point of their z-buffer cell.
fn visibility(
    points: &[Vec3],
    normals: &[Vec3],
    v: Vec3,
    spacing: f32,
    two_sided: bool,
) -> Vec<u32> {
    let a = v.any_orthonormal_vector();
    let b = v.cross(a);
    let cell = 2.0 * spacing;
    let facing = |i: usize| two_sided || normals[i].dot(v) > 0.0;
    let (mut lo, mut hi) = (Vec2::splat(f32::MAX), Vec2::splat(f32::MIN));
    for p in points {
        let s = Vec2::new(a.dot(*p), b.dot(*p));
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let cols = (((hi.x - lo.x) / cell).floor() as usize + 1).min(4096);
    let rows = (((hi.y - lo.y) / cell).floor() as usize + 1).min(4096);
    let key = |p: Vec3| {
        let x = (((a.dot(p) - lo.x) / cell) as usize).min(cols - 1);
        let y = (((b.dot(p) - lo.y) / cell) as usize).min(rows - 1);
        y * cols + x
    };
    // Per cell: the nearest point's height along v and which way its face turns.
    let mut nearest = vec![(f32::MIN, true); if points.is_empty() { 0 } else { cols * rows }];
    for (i, p) in points.iter().enumerate() {
        if facing(i) {
            let e = &mut nearest[key(*p)];
            let h = v.dot(*p);
            if h > e.0 {
                *e = (h, normals[i].dot(v) >= 0.0);
            }
        }
    }
    let mut seen = Vec::with_capacity(points.len() / 2);
    for (i, p) in points.iter().enumerate() {
        if !facing(i) {
            continue;
        }
        // The point's own surface rises across the cell by the cell's width × tan(slope).
        let c = normals[i].dot(v).abs().clamp(0.3, 1.0);
        let tan = (1.0 - c * c).sqrt() / c;
        let tolerance = 2.0 * spacing + std::f32::consts::SQRT_2 * cell * tan;
        let (top, top_faces_v) = nearest[key(*p)];
        // On a two-sided mesh a face turned the other way than the cell's nearest, just behind
        // it, is the back of a thin sheet (a pouch's far side), not more of the front.
        let same_side = !two_sided || (normals[i].dot(v) >= 0.0) == top_faces_v;
        if v.dot(*p) >= top - tolerance && same_side {
            seen.push(i as u32);
        }
    }
    seen
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 40 mm square in z = 0 facing +z, white for x < 0 and red for x ≥ 0 (separate
    /// vertices, so the colours do not blend across the border).
    fn two_colour_square() -> Mesh {
        let (white, red) = (Vec3::splat(0.9), Vec3::new(0.8, 0.1, 0.1));
        let mut mesh = Mesh {
            positions: Vec::new(),
            normals: Vec::new(),
            colors: Vec::new(),
            uvs: Vec::new(),
            texture: None,
            triangles: Vec::new(),
        };
        for (x0, x1, c) in [(-0.02f32, 0.0f32, white), (0.0, 0.02, red)] {
            let base = mesh.positions.len() as u32;
            for (x, y) in [(x0, -0.02f32), (x1, -0.02), (x1, 0.02), (x0, 0.02)] {
                mesh.positions.push(Vec3::new(x, y, 0.0));
                mesh.normals.push(Vec3::Z);
                mesh.colors.push(c);
            }
            mesh.triangles.push([base, base + 1, base + 2]);
            mesh.triangles.push([base, base + 2, base + 3]);
        }
        mesh
    }

    #[test]
    fn albedo_edges_form_a_two_pixel_band_along_the_print_border() {
        let cfg = ViewModelConfig::default();
        let spacing = 0.0005;
        let vm = ViewModel::build(
            &two_colour_square(),
            Vec3::ZERO,
            spacing,
            false,
            &RenderConfig::default(),
            &cfg,
        );
        // One fine-crop pixel: spacing · √(points per pixel). Each point stands for spacing²
        // of surface, so the edge points' area over the border's 40 mm is the band's width.
        let pixel = spacing * cfg.points_per_pixel.sqrt();
        let mut band = 0usize;
        for (p, &e) in vm.points.iter().zip(&vm.edge) {
            if p.x.abs() > 1.35 * pixel + 1e-6 {
                assert!(e < 1e-4, "a point {:.2} mm from the border: {e}", p.x * 1e3);
            }
            band += usize::from(e > 0.4);
        }
        let width_px = band as f32 * vm.spacing_m * vm.spacing_m / 0.04 / pixel;
        assert!((1.7..2.3).contains(&width_px), "band {width_px:.2} px wide");
        // The same face turned over (normals opposite) is another face: no contrast across.
        let mut flipped = two_colour_square();
        flipped.triangles[2..].iter_mut().for_each(|t| t.swap(1, 2));
        let vm = ViewModel::build(
            &flipped,
            Vec3::ZERO,
            spacing,
            true,
            &RenderConfig::default(),
            &cfg,
        );
        assert!(vm.edge.iter().all(|&e| e < 1e-4));
    }
}
