//! The host path: the compute rasteriser's algorithm (`shaders/depth_compute.wgsl` and
//! `shaders/color_compute.wgsl`) run in Rust on the host's cores, one tile per task, with no
//! submission, dispatch or readback. On CPU adapters (lavapipe) a call's cost there is per
//! triangle and view inside the shader's invocations (about 250–450 ns each, `bench render`);
//! here a triangle that covers no pixel centre costs its vertices' projection (once per view)
//! and a bounding-box test.
//!
//! The arithmetic is the shader's, step for step: the same clip matrix, the same pixel
//! coordinates (OpenCV centres), the same edge functions and row spans, 1/z kept per pixel,
//! and for colour the maximum of (1/z bits << 32 | RGBA8), so ties resolve as on the device.
//! Depth agrees with the compute path to float rounding; colour within a level (the device's
//! `pow` is approximate).

use std::time::Instant;

use glam::{Mat4, Vec2, Vec3, Vec4};
use rayon::prelude::*;

use super::{RenderTimings, Renders, View};
use crate::geometry::{clip_from_camera, sphere_outside_frustum};
use crate::mesh::{linear_to_srgb, srgb_to_linear, Mesh};

/// The host copy of an uploaded mesh (white vertex colours and zero normals where the mesh
/// has none, as on the device).
pub(super) struct HostMesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    normals: Vec<Vec3>,
    /// sRGB vertex colours in [0, 1].
    colours: Vec<Vec3>,
    /// The same in linear light (exact), for triangles of one colour.
    linear: Vec<Vec3>,
    uvs: Vec<Vec2>,
    texture: Option<HostTexture>,
}

/// The base-colour texture: sRGB RGBA8, sampled bilinearly with repeat, one level (the
/// device's sampler, `resources::base_colour_sampler`).
struct HostTexture {
    width: u32,
    height: u32,
    rgba: Vec<u8>,
}

impl HostMesh {
    /// The host copy of `mesh`, already checked by [`super::Renderer::upload`]; `colours` are
    /// the uploaded RGBA8 vertex colours.
    pub(super) fn new(mesh: &Mesh, colours: impl Iterator<Item = [u8; 4]>) -> HostMesh {
        let n = mesh.positions.len();
        let texture = match (&mesh.texture, mesh.uvs.is_empty()) {
            (Some(t), false) => Some(HostTexture {
                width: t.width,
                height: t.height,
                rgba: t.rgba.clone(),
            }),
            _ => None,
        };
        let colours: Vec<Vec3> = colours
            .map(|c| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32) / 255.0)
            .collect();
        let linear = colours
            .iter()
            .map(|c| {
                Vec3::new(
                    srgb_to_linear(c.x),
                    srgb_to_linear(c.y),
                    srgb_to_linear(c.z),
                )
            })
            .collect();
        HostMesh {
            positions: mesh.positions.clone(),
            triangles: mesh.triangles.clone(),
            normals: if mesh.normals.len() == n {
                mesh.normals.clone()
            } else {
                vec![Vec3::ZERO; n]
            },
            colours,
            linear,
            uvs: if mesh.uvs.len() == n {
                mesh.uvs.clone()
            } else {
                vec![Vec2::ZERO; n]
            },
            texture,
        }
    }

    /// In every view, each triangle with a vertex at or before the near plane `near_m` lies
    /// wholly outside one of the tile's four side planes (planes through the camera centre,
    /// so the test holds for vertices behind the camera too): then no such triangle shows, and
    /// the host rasteriser, which drops them, draws what clipping would.
    pub(super) fn near_plane_unseen(&self, views: &[View], near_m: f32) -> bool {
        const NEAR: u8 = 16;
        views.iter().all(|v| {
            let (m, k) = (v.camera_from_object, &v.intrinsics);
            let (w, h) = (k.width as f32, k.height as f32);
            // Pixel centres at integers: the tile spans −0.5 … size − 0.5.
            let (l, t) = (k.cx + 0.5, k.cy + 0.5);
            let code = |p: Vec3| {
                let q = m.transform_point(p);
                let mut c = 0u8;
                c |= ((k.fx * q.x + l * q.z) < 0.0) as u8;
                c |= (((k.fx * q.x + (l - w) * q.z) > 0.0) as u8) << 1;
                c |= (((k.fy * q.y + t * q.z) < 0.0) as u8) << 2;
                c |= (((k.fy * q.y + (t - h) * q.z) > 0.0) as u8) << 3;
                c | if q.z <= near_m { NEAR } else { 0 }
            };
            let codes: Vec<u8> = self.positions.iter().map(|&p| code(p)).collect();
            if codes.iter().all(|c| c & NEAR == 0) {
                return true;
            }
            self.triangles.iter().all(|tri| {
                let [a, b, c] = tri.map(|i| codes[i as usize]);
                (a | b | c) & NEAR == 0 || a & b & c & !NEAR != 0
            })
        })
    }
}

/// What a call needs besides the mesh and the views.
#[derive(Clone, Copy)]
pub(super) struct HostParams {
    pub near_m: f32,
    pub far_m: f32,
    pub ambient: f32,
    pub diffuse: f32,
    pub cull_back_faces: bool,
    pub cull_views_outside_frustum: bool,
    /// The mesh's bounding sphere (object frame).
    pub center: Vec3,
    pub radius: f32,
}

/// Renders every view into `out` (tiles view-major, as the device paths return them).
pub(super) fn render(
    mesh: &HostMesh,
    views: &[View],
    p: HostParams,
    color: bool,
    out: &mut Renders,
    started: Instant,
) {
    let (tw, th) = (views[0].intrinsics.width, views[0].intrinsics.height);
    let n = tw as usize * th as usize;
    out.tile_width = tw;
    out.tile_height = th;
    out.count = views.len();
    out.depth_m.clear();
    out.depth_m.resize(n * views.len(), 0.0);
    out.color.clear();
    if color {
        out.color.resize(n * views.len(), [0; 4]);
        out.depth_m
            .par_chunks_mut(n)
            .zip(out.color.par_chunks_mut(n))
            .zip(views.par_iter())
            .for_each(|((depth, colour), v)| tile(mesh, v, &p, depth, Some(colour)));
    } else {
        out.depth_m
            .par_chunks_mut(n)
            .zip(views.par_iter())
            .for_each(|(depth, v)| tile(mesh, v, &p, depth, None));
    }
    out.timings = RenderTimings {
        record_ms: 0.0,
        device_ms: started.elapsed().as_secs_f64() * 1e3,
        readback_ms: 0.0,
    };
}

/// A vertex projected into one tile: OpenCV pixel coordinates and 1/w (= 1/z).
#[derive(Clone, Copy, Default)]
struct Projected {
    s: Vec2,
    w: f32,
    iz: f32,
}

/// One triangle in one tile, set up for the row walk (the shader's `Setup`).
struct Setup {
    lo: Vec2,
    hi: Vec2,
    a: Vec3,
    cy: Vec3,
    c_at_y0: Vec3,
    iz: Vec3,
}

fn setup(v: [Projected; 3], near_m: f32, size: Vec2, cull: bool) -> Option<Setup> {
    if v[0].w.min(v[1].w.min(v[2].w)) <= near_m {
        return None;
    }
    let (s0, s1, s2) = (v[0].s, v[1].s, v[2].s);
    let area = (s1 - s0).perp_dot(s2 - s0);
    // With v pointing down, a triangle counter-clockwise seen from the camera has area < 0.
    if area == 0.0 || (cull && area > 0.0) {
        return None;
    }
    let lo = s0.min(s1.min(s2)).ceil().max(Vec2::ZERO);
    let hi = s0.max(s1.max(s2)).floor().min(size - Vec2::ONE);
    if lo.x > hi.x || lo.y > hi.y {
        return None;
    }
    let inv_area = 1.0 / area;
    let ex = Vec3::new(s2.x - s1.x, s0.x - s2.x, s1.x - s0.x);
    let ey = Vec3::new(s2.y - s1.y, s0.y - s2.y, s1.y - s0.y);
    let ox = Vec3::new(s1.x, s2.x, s0.x);
    let oy = Vec3::new(s1.y, s2.y, s0.y);
    Some(Setup {
        lo,
        hi,
        a: -ey * inv_area,
        cy: ex * inv_area,
        c_at_y0: (ey * ox - ex * oy) * inv_area,
        iz: Vec3::new(v[0].iz, v[1].iz, v[2].iz),
    })
}

/// The covered pixels of row `y`, `x0..=x1` (empty when `x1 < x0`), and the barycentrics at
/// x = 0 (the shader's `row_span`).
fn row_span(s: &Setup, y: f32) -> (f32, f32, Vec3) {
    let c = s.cy * y + s.c_at_y0;
    let (mut x0, mut x1) = (s.lo.x, s.hi.x);
    for k in 0..3 {
        let a = s.a[k];
        if a > 0.0 {
            x0 = x0.max((-c[k] / a).ceil());
        } else if a < 0.0 {
            x1 = x1.min((-c[k] / a).floor());
        } else if c[k] < 0.0 {
            return (x0, x0 - 1.0, c);
        }
    }
    (x0, x1, c)
}

/// Calls `f(pixel index, x, barycentrics at x = 0 of the row, 1/z)` for every pixel centre
/// `s` covers whose 1/z is at least `inv_far`, row by row.
fn covered(s: &Setup, width: usize, inv_far: f32, mut f: impl FnMut(usize, f32, Vec3, f32)) {
    let dz_dx = s.a.dot(s.iz);
    let mut y = s.lo.y;
    while y <= s.hi.y {
        let (x0, x1, c) = row_span(s, y);
        let z0 = c.dot(s.iz);
        let row = y as usize * width;
        let mut x = x0;
        while x <= x1 {
            let inv_z = dz_dx * x + z0;
            if inv_z >= inv_far {
                f(row + x as usize, x, c, inv_z);
            }
            x += 1.0;
        }
        y += 1.0;
    }
}

/// sRGB in [0, 1] → linear light, by linear interpolation in a 4096-entry table (within
/// 2e-5 of the exact curve, below a tenth of an 8-bit level).
fn srgb_to_linear_fast(c: f32) -> f32 {
    const N: usize = 4096;
    static LUT: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    let lut = LUT.get_or_init(|| {
        (0..=N)
            .map(|i| srgb_to_linear(i as f32 / N as f32))
            .collect()
    });
    let x = c.clamp(0.0, 1.0) * N as f32;
    let i = (x as usize).min(N - 1);
    let f = x - i as f32;
    lut[i] + (lut[i + 1] - lut[i]) * f
}

/// Linear light in [0, 1] → the sRGB byte `round(255 · linear_to_srgb(c))`, by a binary search
/// over the 255 values of linear light where the rounded byte steps up (no `powf` per pixel).
fn linear_to_byte(c: f32) -> u64 {
    static STEPS: std::sync::OnceLock<[f32; 255]> = std::sync::OnceLock::new();
    let steps = STEPS.get_or_init(|| {
        std::array::from_fn(|k| {
            // The smallest c whose byte is k + 1, by bisection on the exact encoding.
            let byte = |c: f32| (linear_to_srgb(c).clamp(0.0, 1.0) * 255.0).round();
            let (mut lo, mut hi) = (0.0f32, 1.0f32);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if byte(mid) > k as f32 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            hi
        })
    });
    steps.partition_point(|&t| t <= c) as u64
}

impl HostTexture {
    /// Linear RGB at `uv` ((0, 0) the top-left of row 0): bilinear over texel centres,
    /// repeating, each texel decoded from sRGB before filtering.
    fn sample(&self, uv: Vec2) -> Vec3 {
        let lut = crate::mesh::srgb_byte_to_linear();
        let (w, h) = (self.width as i64, self.height as i64);
        let x = uv.x * w as f32 - 0.5;
        let y = uv.y * h as f32 - 0.5;
        let (fx, fy) = (x - x.floor(), y - y.floor());
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        let texel = |tx: i64, ty: i64| {
            let i = (ty.rem_euclid(h) * w + tx.rem_euclid(w)) as usize * 4;
            let t = &self.rgba[i..i + 3];
            Vec3::new(lut[t[0] as usize], lut[t[1] as usize], lut[t[2] as usize])
        };
        let top = texel(x0, y0).lerp(texel(x0 + 1, y0), fx);
        let bottom = texel(x0, y0 + 1).lerp(texel(x0 + 1, y0 + 1), fx);
        top.lerp(bottom, fy)
    }
}

/// One view into its tile: `depth` gets camera z (0 background), `colour` (when asked) sRGB
/// RGBA8 with alpha 255 on the object.
fn tile(
    mesh: &HostMesh,
    v: &View,
    p: &HostParams,
    depth: &mut [f32],
    colour: Option<&mut [[u8; 4]]>,
) {
    let k = &v.intrinsics;
    if p.cull_views_outside_frustum
        && sphere_outside_frustum(
            v.camera_from_object.transform_point(p.center),
            p.radius,
            k,
            p.near_m,
            p.far_m,
        )
    {
        return;
    }
    let camera_from_object = v.camera_from_object.to_mat4();
    let clip: Mat4 = clip_from_camera(k, p.near_m, p.far_m) * camera_from_object;
    let size = Vec2::new(k.width as f32, k.height as f32);
    let projected: Vec<Projected> = mesh
        .positions
        .iter()
        .map(|q| {
            let c = clip * Vec4::new(q.x, q.y, q.z, 1.0);
            let s = Vec2::new(c.x / c.w + 1.0, 1.0 - c.y / c.w) * 0.5 * size - Vec2::splat(0.5);
            Projected {
                s,
                w: c.w,
                iz: 1.0 / c.w,
            }
        })
        .collect();
    let width = k.width as usize;
    let inv_far = 1.0 / p.far_m;
    match colour {
        None => {
            // 1/z per pixel (0 background): the nearest surface has the largest.
            let mut best = vec![0.0f32; depth.len()];
            for t in &mesh.triangles {
                let vs = t.map(|i| projected[i as usize]);
                let Some(s) = setup(vs, p.near_m, size, p.cull_back_faces) else {
                    continue;
                };
                covered(&s, width, inv_far, |i, _, _, inv_z| {
                    if inv_z > best[i] {
                        best[i] = inv_z;
                    }
                });
            }
            for (z, &inv) in depth.iter_mut().zip(&best) {
                *z = if inv > 0.0 { 1.0 / inv } else { 0.0 };
            }
        }
        Some(colour) => {
            let m = camera_from_object;
            let t = m.w_axis.truncate();
            // The camera centre in the object frame, −Rᵀ t (lighting in the object frame).
            let camera_centre = -Vec3::new(
                m.x_axis.truncate().dot(t),
                m.y_axis.truncate().dot(t),
                m.z_axis.truncate().dot(t),
            );
            let mut best = vec![0u64; depth.len()];
            for tri in &mesh.triangles {
                let [i0, i1, i2] = tri.map(|i| i as usize);
                let vs = [projected[i0], projected[i1], projected[i2]];
                let Some(s) = setup(vs, p.near_m, size, p.cull_back_faces) else {
                    continue;
                };
                let (q0, q1, q2) = (mesh.positions[i0], mesh.positions[i1], mesh.positions[i2]);
                let (n0, n1, n2) = (mesh.normals[i0], mesh.normals[i1], mesh.normals[i2]);
                let (c0, c1, c2) = (mesh.colours[i0], mesh.colours[i1], mesh.colours[i2]);
                let (uv0, uv1, uv2) = (mesh.uvs[i0], mesh.uvs[i1], mesh.uvs[i2]);
                let face_normal = (q1 - q0).cross(q2 - q0);
                let uniform = c0 == c1 && c1 == c2;
                let linear0 = mesh.linear[i0];
                covered(&s, width, inv_far, |i, x, c, inv_z| {
                    let b = &mut best[i];
                    let high = (inv_z.to_bits() as u64) << 32;
                    // Only a surface at least as near can win the maximum.
                    if high >= (*b & 0xffff_ffff_0000_0000) {
                        let w = (c + s.a * x) * s.iz / inv_z;
                        let position = q0 * w.x + q1 * w.y + q2 * w.z;
                        let mut n = n0 * w.x + n1 * w.y + n2 * w.z;
                        if n.dot(n) < 1e-12 {
                            n = face_normal;
                        }
                        let texel = match &mesh.texture {
                            Some(tex) => tex.sample(uv0 * w.x + uv1 * w.y + uv2 * w.z),
                            None => Vec3::ONE,
                        };
                        let lambert = n
                            .normalize()
                            .dot((camera_centre - position).normalize())
                            .abs();
                        // One colour on the whole triangle (the common case) needs no
                        // per-pixel conversion.
                        let albedo = if uniform {
                            linear0
                        } else {
                            let srgb = c0 * w.x + c1 * w.y + c2 * w.z;
                            Vec3::new(
                                srgb_to_linear_fast(srgb.x),
                                srgb_to_linear_fast(srgb.y),
                                srgb_to_linear_fast(srgb.z),
                            )
                        } * texel;
                        let lit = (albedo * (p.ambient + p.diffuse * lambert))
                            .clamp(Vec3::ZERO, Vec3::ONE);
                        let rgba = linear_to_byte(lit.x)
                            | linear_to_byte(lit.y) << 8
                            | linear_to_byte(lit.z) << 16
                            | 255 << 24;
                        *b = (*b).max(high | rgba);
                    }
                });
            }
            for ((z, c), &v) in depth.iter_mut().zip(colour.iter_mut()).zip(&best) {
                let inv = f32::from_bits((v >> 32) as u32);
                *z = if inv > 0.0 { 1.0 / inv } else { 0.0 };
                *c = (v as u32).to_le_bytes();
            }
        }
    }
}
