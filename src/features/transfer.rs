//! Keypoint transfer: the reference keypoint's feature, cosine similarity to every test cell,
//! the best match refined below the grid's resolution.

use super::{FeatureMap, FeaturesError};
use glam::Vec2;

/// The transferred keypoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Transfer {
    /// Pixel in the test image (OpenCV convention).
    pub uv: Vec2,
    /// Cosine similarity at the best cell, in [-1, 1].
    pub similarity: f32,
    /// Similarity of every test cell, row-major over the test map's grid.
    pub similarity_map: Vec<f32>,
}

/// The feature at a fractional grid position (bilinear, renormalised).
pub fn sample(map: &FeatureMap, g: Vec2) -> Vec<f32> {
    let gx = g.x.clamp(0.0, (map.grid_width - 1) as f32);
    let gy = g.y.clamp(0.0, (map.grid_height - 1) as f32);
    let (x0, y0) = (gx.floor() as u32, gy.floor() as u32);
    let (x1, y1) = (
        (x0 + 1).min(map.grid_width - 1),
        (y0 + 1).min(map.grid_height - 1),
    );
    let (fx, fy) = (gx - x0 as f32, gy - y0 as f32);
    let mut out = vec![0.0; map.dim];
    for (cx, cy, wgt) in [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x1, y0, fx * (1.0 - fy)),
        (x0, y1, (1.0 - fx) * fy),
        (x1, y1, fx * fy),
    ] {
        for (o, v) in out.iter_mut().zip(map.cell(cx, cy)) {
            *o += wgt * v;
        }
    }
    let norm = out.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 0.0 {
        out.iter_mut().for_each(|v| *v /= norm);
    }
    out
}

/// Counts of flagged pixels over boxes, by a summed-area table.
struct FlagIntegral {
    width: usize,
    height: usize,
    sums: Vec<u32>,
}

impl FlagIntegral {
    fn new(flags: &[bool], width: usize, height: usize) -> Self {
        let mut sums = vec![0u32; (width + 1) * (height + 1)];
        for y in 0..height {
            let mut row = 0u32;
            for x in 0..width {
                row += flags[y * width + x] as u32;
                sums[(y + 1) * (width + 1) + x + 1] = sums[y * (width + 1) + x + 1] + row;
            }
        }
        Self {
            width,
            height,
            sums,
        }
    }

    /// Flagged pixels and all pixels in the clamped box [x0, x1) × [y0, y1).
    fn count(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> (u32, u32) {
        let cx = |x: i64| x.clamp(0, self.width as i64) as usize;
        let cy = |y: i64| y.clamp(0, self.height as i64) as usize;
        let (x0, x1, y0, y1) = (cx(x0), cx(x1), cy(y0), cy(y1));
        if x1 <= x0 || y1 <= y0 {
            return (0, 0);
        }
        let w = self.width + 1;
        let n = self.sums[y1 * w + x1] + self.sums[y0 * w + x0]
            - self.sums[y0 * w + x1]
            - self.sums[y1 * w + x0];
        (n, ((x1 - x0) * (y1 - y0)) as u32)
    }
}

/// Transfers the keypoint `reference_uv` of the reference map into the test map. With
/// `candidates` (one flag per test image pixel), only cells whose window (one grid step
/// across) is mostly flagged may receive it; when no cell qualifies, every cell may.
pub fn transfer(
    reference: &FeatureMap,
    reference_uv: Vec2,
    test: &FeatureMap,
    candidates: Option<&[bool]>,
) -> Result<Transfer, FeaturesError> {
    if reference.dim != test.dim {
        return Err(FeaturesError::Input {
            reason: format!(
                "reference features have {} channels but test features {}: use the same extractor",
                reference.dim, test.dim
            ),
        });
    }
    let inside = reference_uv.x >= -0.5
        && reference_uv.y >= -0.5
        && reference_uv.x < reference.image_width as f32 - 0.5
        && reference_uv.y < reference.image_height as f32 - 0.5;
    if !inside || test.grid_width == 0 || test.grid_height == 0 {
        return Err(FeaturesError::Input {
            reason: format!(
                "reference keypoint ({:.1}, {:.1}) is outside the {}×{} reference image",
                reference_uv.x, reference_uv.y, reference.image_width, reference.image_height
            ),
        });
    }
    let query = sample(reference, reference.image_to_grid(reference_uv));
    let similarity_map: Vec<f32> = test
        .data
        .chunks_exact(test.dim)
        .map(|cell| cell.iter().zip(&query).map(|(a, b)| a * b).sum())
        .collect();
    let allowed: Option<Vec<bool>> = candidates.and_then(|flags| {
        let (w, h) = (test.image_width as usize, test.image_height as usize);
        if flags.len() != w * h {
            return None;
        }
        // A cell may receive the keypoint when most pixels of the window it stands for are
        // flagged: the segmenter seeds there and the ROI's depth is read there, so a lone
        // flagged pixel in a sensor hole (dark or shiny surfaces) is no place for it.
        let integral = FlagIntegral::new(flags, w, h);
        let half = (0.5 * test.step.x.max(test.step.y)).ceil().max(1.0) as i64;
        let cells: Vec<bool> = (0..similarity_map.len())
            .map(|i| {
                let g = Vec2::new(
                    (i as u32 % test.grid_width) as f32,
                    (i as u32 / test.grid_width) as f32,
                );
                let uv = test.grid_to_image(g).round();
                let (x, y) = (uv.x as i64, uv.y as i64);
                let (n, total) = integral.count(x - half, y - half, x + half + 1, y + half + 1);
                total > 0 && 2 * n > total
            })
            .collect();
        cells.iter().any(|&c| c).then_some(cells)
    });
    let (best, &similarity) = similarity_map
        .iter()
        .enumerate()
        .filter(|(i, _)| allowed.as_ref().is_none_or(|a| a[*i]))
        .max_by(|a, b| a.1.total_cmp(b.1))
        .ok_or_else(|| FeaturesError::Input {
            reason: "the test feature map is empty".into(),
        })?;
    let (bx, by) = (
        (best as u32 % test.grid_width) as i64,
        (best as u32 / test.grid_width) as i64,
    );
    // Sub-cell refinement: a parabola through the best cell and its neighbours, per axis.
    let at = |x: i64, y: i64| -> Option<f32> {
        if x < 0 || y < 0 || x >= test.grid_width as i64 || y >= test.grid_height as i64 {
            None
        } else {
            Some(similarity_map[(y as u32 * test.grid_width + x as u32) as usize])
        }
    };
    let offset = |minus: Option<f32>, plus: Option<f32>| -> f32 {
        match (minus, plus) {
            (Some(m), Some(p)) => {
                let denom = m - 2.0 * similarity + p;
                if denom < -1e-6 {
                    (0.5 * (m - p) / denom).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            }
            _ => 0.0,
        }
    };
    let dx = offset(at(bx - 1, by), at(bx + 1, by));
    let dy = offset(at(bx, by - 1), at(bx, by + 1));
    let peak = Vec2::new(bx as f32 + dx, by as f32 + dy);
    let plateau = plateau_centre(
        &similarity_map,
        (test.grid_width, test.grid_height),
        (bx, by),
        allowed.as_deref(),
    );
    let uv = test.grid_to_image(plateau.unwrap_or(peak));
    Ok(Transfer {
        uv,
        similarity,
        similarity_map,
    })
}

/// Cells this close to the best similarity count as equally good matches.
const PLATEAU_COSINE: f32 = 0.015;
/// The plateau is looked for within this many cells of the best one.
const PLATEAU_RADIUS_CELLS: i64 = 6;

/// The similarity-weighted centre of the plateau around the best cell: the cells connected to
/// it whose similarity is within [`PLATEAU_COSINE`] of the best. Where a part's descriptors
/// are nearly the same over its surface, the argmax wanders over it with noise, while the
/// plateau's centre stays where the reference keypoint is — at the part's centre. `None` when
/// the plateau is the best cell alone.
fn plateau_centre(
    map: &[f32],
    (gw, gh): (u32, u32),
    (bx, by): (i64, i64),
    allowed: Option<&[bool]>,
) -> Option<Vec2> {
    let (gw, gh) = (gw as i64, gh as i64);
    let best = map[(by * gw + bx) as usize];
    let floor = best - PLATEAU_COSINE;
    let mut seen = std::collections::HashSet::from([(bx, by)]);
    let mut stack = vec![(bx, by)];
    let (mut sum, mut weight, mut cells) = (Vec2::ZERO, 0.0f32, 0usize);
    while let Some((x, y)) = stack.pop() {
        let wgt = map[(y * gw + x) as usize] - floor;
        sum += wgt * Vec2::new(x as f32, y as f32);
        weight += wgt;
        cells += 1;
        for (nx, ny) in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
            if nx < 0 || ny < 0 || nx >= gw || ny >= gh {
                continue;
            }
            if (nx - bx).abs() > PLATEAU_RADIUS_CELLS || (ny - by).abs() > PLATEAU_RADIUS_CELLS {
                continue;
            }
            let j = (ny * gw + nx) as usize;
            if map[j] < floor || allowed.is_some_and(|a| !a[j]) || !seen.insert((nx, ny)) {
                continue;
            }
            stack.push((nx, ny));
        }
    }
    (cells > 1 && weight > 0.0).then(|| sum / weight)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map_with_peak(peak: (u32, u32)) -> FeatureMap {
        let (w, h, dim) = (20u32, 10u32, 3usize);
        let mut data = Vec::new();
        for y in 0..h {
            for x in 0..w {
                // A smooth bump around the peak in channel 0, background in channel 1.
                let d2 = (x as f32 - peak.0 as f32).powi(2) + (y as f32 - peak.1 as f32).powi(2);
                let a = (-d2 / 2.0).exp();
                let v = [a, 1.0 - a, 0.1];
                let n = v.iter().map(|t| t * t).sum::<f32>().sqrt();
                data.extend(v.iter().map(|t| t / n));
            }
        }
        FeatureMap {
            grid_width: w,
            grid_height: h,
            dim,
            data,
            origin: Vec2::new(3.5, 3.5),
            step: Vec2::splat(8.0),
            image_width: 160,
            image_height: 80,
        }
    }

    #[test]
    fn finds_the_planted_peak_at_its_pixel() {
        let reference = map_with_peak((4, 4));
        let test = map_with_peak((13, 6));
        let ref_uv = reference.grid_to_image(Vec2::new(4.0, 4.0));
        let t = transfer(&reference, ref_uv, &test, None).unwrap();
        // Cell (13, 6) is centred at pixel 3.5 + 8·(13, 6) = (107.5, 51.5).
        assert!((t.uv - Vec2::new(107.5, 51.5)).length() < 0.5, "{:?}", t.uv);
        assert!(t.similarity > 0.99);
        assert_eq!(t.similarity_map.len(), 200);
    }

    #[test]
    fn keypoint_outside_the_reference_is_an_error() {
        let m = map_with_peak((4, 4));
        let err = transfer(&m, Vec2::new(500.0, 10.0), &m, None).unwrap_err();
        assert!(
            err.to_string()
                .contains("outside the 160×80 reference image"),
            "{err}"
        );
    }
}
