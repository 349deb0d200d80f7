//! Overlay grids: per method and object, test images cropped around the true ROI with the
//! estimated pose's silhouette contour drawn over the rgb (green when the estimate succeeds,
//! red otherwise), the ROI sphere at the estimated pose (yellow circle) and the true ROI centre
//! (white cross). Failures come first.
//!
//! Silhouettes come from the CPU ray caster on the tile's own intrinsics, so overlays need no
//! GPU and are the same bytes on every machine.

use super::{EvalError, InstanceEval, Summary};
use crate::dataset::{Dataset, ImageId, Split};
use crate::geometry::{Intrinsics, Pose};
use crate::grasp::RigidPart;
use crate::mesh::Mesh;
use crate::render::raycast::{RayCaster, NO_TRIANGLE};
use glam::{Vec2, Vec3};
use image::{Rgb, RgbImage};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OverlayConfig {
    /// Tiles per object grid (failures first, then successes, each spread over the scenes).
    pub tiles_per_object: usize,
    pub columns: usize,
    pub tile_px: u32,
    /// The crop covers this many ROI diameters around the true ROI centre …
    pub window_roi_diameters: f32,
    /// … clamped to this range of source pixels.
    pub min_window_px: f32,
    pub max_window_px: f32,
}

impl Default for OverlayConfig {
    fn default() -> Self {
        Self {
            tiles_per_object: 12,
            columns: 4,
            tile_px: 240,
            window_roi_diameters: 3.0,
            min_window_px: 96.0,
            max_window_px: 480.0,
        }
    }
}

const GREEN: Rgb<u8> = Rgb([40, 230, 60]);
const RED: Rgb<u8> = Rgb([240, 40, 40]);
const YELLOW: Rgb<u8> = Rgb([255, 220, 0]);
const WHITE_PX: Rgb<u8> = Rgb([255, 255, 255]);
const GAP: u32 = 6;
const HEADER: u32 = 34;
const LABEL: u32 = 20;

/// Up to `k` items spread evenly over the list (all of them when it is short).
fn spread<T: Copy>(items: &[T], k: usize) -> Vec<T> {
    if items.len() <= k {
        return items.to_vec();
    }
    (0..k).map(|i| items[i * items.len() / k]).collect()
}

/// Failures first, then successes, at most `n` in all; a quarter of the tiles stay for
/// successes when there are some, so a grid also shows what a good estimate looks like.
pub fn choose_tiles<'a>(instances: &[&'a InstanceEval], n: usize) -> Vec<&'a InstanceEval> {
    let failures: Vec<&InstanceEval> = instances.iter().copied().filter(|i| !i.success).collect();
    let successes: Vec<&InstanceEval> = instances.iter().copied().filter(|i| i.success).collect();
    let keep_for_successes = successes.len().min(n / 4);
    let mut out = spread(&failures, n - keep_for_successes);
    out.extend(spread(&successes, n - out.len()));
    out
}

fn blend(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// One tile: the crop, the contour, the ROI marks and a coloured border.
fn tile(
    ds: &Dataset,
    split: Split,
    inst: &InstanceEval,
    caster: &RayCaster,
    roi_centre: Vec3,
    roi_diameter: f32,
    cfg: &OverlayConfig,
) -> Result<RgbImage, EvalError> {
    let id = ImageId {
        split,
        scene_id: inst.scene_id,
        im_id: inst.im_id,
    };
    let rgb = ds.load_rgb(id)?;
    let k: Intrinsics = ds.intrinsics(id)?;
    let size = cfg.tile_px;
    let centre_cam = inst.gt.transform_point(roi_centre);
    let centre_px = k.project(centre_cam).unwrap_or(Vec2::new(k.cx, k.cy));
    let side = (cfg.window_roi_diameters * k.fx * roi_diameter / centre_cam.z.max(1e-3))
        .clamp(cfg.min_window_px, cfg.max_window_px);
    let kt = k.square_window(centre_px, side, size);
    let s = size as f32 / side;
    let mut out = RgbImage::from_fn(size, size, |u, v| {
        // Inverse of square_window: source u = (u' + 0.5)/s + centre − side/2.
        let x = (u as f32 + 0.5) / s + centre_px.x - side / 2.0;
        let y = (v as f32 + 0.5) / s + centre_px.y - side / 2.0;
        let (xi, yi) = (x.round() as i64, y.round() as i64);
        if xi >= 0 && yi >= 0 && (xi as u32) < rgb.width() && (yi as u32) < rgb.height() {
            *rgb.get_pixel(xi as u32, yi as u32)
        } else {
            Rgb([90, 90, 90])
        }
    });
    let color = if inst.success { GREEN } else { RED };
    if let Some(est) = inst.est {
        let hit = caster.cast(&kt, &est);
        let inside = |x: i64, y: i64| {
            x >= 0
                && y >= 0
                && x < size as i64
                && y < size as i64
                && hit.triangle[(y as u32 * size + x as u32) as usize] != NO_TRIANGLE
        };
        for y in 0..size as i64 {
            for x in 0..size as i64 {
                if inside(x, y)
                    && [(-1, 0), (1, 0), (0, -1), (0, 1)]
                        .iter()
                        .any(|(dx, dy)| !inside(x + dx, y + dy))
                {
                    blend(&mut out, x, y, color);
                    blend(&mut out, x + 1, y, color);
                    blend(&mut out, x, y + 1, color);
                }
            }
        }
        draw_sphere(&mut out, &kt, &est, roi_centre, roi_diameter);
    }
    // The true ROI centre: a white cross with a dark outline, visible on white parts too.
    if let Some(c) = kt.project(centre_cam) {
        let (cx, cy) = (c.x.round() as i64, c.y.round() as i64);
        for d in -6i64..=6 {
            for o in [-1i64, 1] {
                blend(&mut out, cx + d, cy + o, Rgb([0, 0, 0]));
                blend(&mut out, cx + o, cy + d, Rgb([0, 0, 0]));
            }
        }
        for d in -5i64..=5 {
            blend(&mut out, cx + d, cy, WHITE_PX);
            blend(&mut out, cx, cy + d, WHITE_PX);
        }
    }
    for t in 0..3i64 {
        for i in 0..size as i64 {
            blend(&mut out, i, t, color);
            blend(&mut out, i, size as i64 - 1 - t, color);
            blend(&mut out, t, i, color);
            blend(&mut out, size as i64 - 1 - t, i, color);
        }
    }
    Ok(out)
}

/// The ROI sphere's outline at the estimated pose (its silhouette radius f·r/z).
fn draw_sphere(img: &mut RgbImage, k: &Intrinsics, est: &Pose, centre: Vec3, diameter: f32) {
    let c = est.transform_point(centre);
    let Some(px) = k.project(c) else {
        return;
    };
    let r = k.fx * 0.5 * diameter / c.z;
    let steps = (r * 8.0).clamp(32.0, 2000.0) as usize;
    for i in 0..steps {
        let a = std::f32::consts::TAU * i as f32 / steps as f32;
        let x = px.x + r * a.cos();
        let y = px.y + r * a.sin();
        blend(img, x.round() as i64, y.round() as i64, YELLOW);
    }
    for d in -2i64..=2 {
        blend(
            img,
            px.x.round() as i64 + d,
            px.y.round() as i64 + d,
            YELLOW,
        );
        blend(
            img,
            px.x.round() as i64 + d,
            px.y.round() as i64 - d,
            YELLOW,
        );
    }
}

/// The grid for one method and object; returns the number of tiles drawn.
#[allow(clippy::too_many_arguments)]
pub fn object_grid(
    ds: &Dataset,
    split: Split,
    title: &str,
    instances: &[&InstanceEval],
    mesh: &Mesh,
    rigid: Option<&RigidPart>,
    cfg: &OverlayConfig,
    path: &Path,
) -> Result<usize, EvalError> {
    let chosen = choose_tiles(instances, cfg.tiles_per_object.max(1));
    if chosen.is_empty() {
        return Ok(0);
    }
    let caster = RayCaster::new(mesh).map_err(|e| EvalError::Input {
        what: "mesh for overlays".into(),
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let bounds = mesh.bounds();
    let (roi_centre, roi_d) = match rigid {
        Some(r) => (r.roi_centre, r.roi_diameter_m),
        None => (bounds.center(), bounds.diagonal()),
    };
    let cols = cfg.columns.max(1).min(chosen.len()) as u32;
    let rows = chosen.len().div_ceil(cols as usize) as u32;
    let cell_h = cfg.tile_px + LABEL;
    let w = cols * cfg.tile_px + (cols + 1) * GAP;
    let h = HEADER + rows * cell_h + (rows + 1) * GAP;
    let mut grid = RgbImage::from_pixel(w, h, Rgb([30, 30, 30]));
    let mut labels = Vec::new();
    for (n, inst) in chosen.iter().enumerate() {
        let (c, r) = (n as u32 % cols, n as u32 / cols);
        let x0 = GAP + c * (cfg.tile_px + GAP);
        let y0 = HEADER + GAP + r * (cell_h + GAP);
        let img = tile(ds, split, inst, &caster, roi_centre, roi_d, cfg)?;
        image::imageops::replace(&mut grid, &img, x0 as i64, (y0 + LABEL) as i64);
        let text = match (inst.te_m, inst.re_rad) {
            (Some(t), Some(r)) => format!(
                "scene {} im {}: {:.1} mm, {:.2} rad",
                inst.scene_id,
                inst.im_id,
                t * 1000.0,
                r
            ),
            _ => format!("scene {} im {}: no estimate", inst.scene_id, inst.im_id),
        };
        labels.push((x0 as i32 + 2, y0 as i32 + 3, text, inst.success));
    }
    super::plots::ensure_font();
    let mut raw = grid.into_raw();
    {
        let root = BitMapBackend::with_buffer(&mut raw, (w, h)).into_drawing_area();
        let err = |e: DrawingAreaErrorKind<_>| EvalError::Plot {
            what: "overlay".into(),
            reason: e.to_string(),
        };
        root.draw(&Text::new(
            title.to_string(),
            (GAP as i32, 8),
            ("sans-serif", 18).into_font().color(&WHITE),
        ))
        .map_err(err)?;
        for (x, y, text, ok) in labels {
            let c = if ok {
                RGBColor(120, 240, 130)
            } else {
                RGBColor(255, 130, 130)
            };
            root.draw(&Text::new(
                text,
                (x, y),
                ("sans-serif", 13).into_font().color(&c),
            ))
            .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    let grid = RgbImage::from_raw(w, h, raw)
        .ok_or_else(|| EvalError::write("overlay", "buffer size", path))?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| EvalError::write("overlay", e, parent))?;
    }
    grid.save(path)
        .map_err(|e| EvalError::write("overlay", e, path))?;
    Ok(chosen.len())
}

/// A method name made safe as a folder name.
pub fn safe_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Every method's grids: `OUT/overlays/<method>/obj_XXXXXX.png`. Returns (method, object,
/// path) of those written.
pub fn write_overlays(
    ds: &Dataset,
    summary: &Summary,
    out: &Path,
) -> Result<Vec<(String, u32, PathBuf)>, EvalError> {
    let cfg = &summary.config.overlay;
    let mut written = Vec::new();
    for &obj in summary.objects.keys() {
        let mesh = ds.load_mesh(obj)?;
        let rigid = summary
            .objects
            .get(&obj)
            .and_then(|o| o.rigid_part.as_ref());
        for name in &summary.method_order {
            let Some(m) = summary.methods.get(name) else {
                continue;
            };
            let list: Vec<&InstanceEval> = m.instances.iter().filter(|i| i.obj_id == obj).collect();
            if list.is_empty() {
                continue;
            }
            let ok = list.iter().filter(|i| i.success).count();
            let category = summary
                .objects
                .get(&obj)
                .and_then(|o| o.category.clone())
                .map(|c| format!(" ({c})"))
                .unwrap_or_default();
            let title = format!(
                "{name} · object {obj}{category}: {ok}/{} successful — failures first; yellow: ROI at the estimate, white +: true ROI centre",
                list.len()
            );
            let path = out
                .join("overlays")
                .join(safe_name(name))
                .join(format!("obj_{obj:06}.png"));
            if object_grid(ds, summary.split, &title, &list, &mesh, rigid, cfg, &path)? > 0 {
                written.push((name.clone(), obj, path));
            }
        }
    }
    Ok(written)
}
