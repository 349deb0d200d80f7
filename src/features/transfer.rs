//! Keypoint transfer: the reference keypoint's feature, cosine similarity to every test cell,
//! the best match refined below the grid's resolution.

use super::{FeatureMap, FeaturesError};
use glam::Vec2;
use rayon::prelude::*;

/// One place the keypoint may have gone to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Pixel in the test image (OpenCV convention).
    pub uv: Vec2,
    /// Cosine similarity at the match, in [-1, 1].
    pub similarity: f32,
}

/// The transferred keypoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Transfer {
    /// Pixel in the test image (OpenCV convention): the best match.
    pub uv: Vec2,
    /// Cosine similarity at the best match, in [-1, 1].
    pub similarity: f32,
    /// Similarity of every test cell, row-major over the test map's grid.
    pub similarity_map: Vec<f32>,
    /// The best match and the runners-up at separate peaks of the map (best first, at most
    /// [`MAX_MATCHES`]), for a caller that rejects a match by what it knows of the scene.
    pub matches: Vec<Match>,
}

/// Peaks of the similarity map returned as matches.
pub const MAX_MATCHES: usize = 5;
/// A match this similar is the reference's own patch. Other views of the development sets
/// (demo, variant seeds < 1000) stay below 0.995.
const SAME_VIEW_COSINE: f32 = 0.999;
/// Peaks of the cell map refined before the matches are ranked.
const CANDIDATE_PEAKS: usize = 32;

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
        .par_chunks_exact(test.dim)
        .map(|cell| dot(cell, &query))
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
    // Where the keypoint sits relative to the plateau of its own descriptor in the
    // reference. Where the test patch is the reference's own (cosine ≥ SAME_VIEW_COSINE: the
    // same image, or one nearly so), the match is the test plateau's centre plus the same
    // offset, so a keypoint off its plateau's centre (anywhere on a uniform face) comes back
    // where it was. Seen from elsewhere, the plateau's shape changes and the offset no longer
    // holds: its centre is the match.
    // Computed only for such a match: it depends on the reference alone, but costs a pass
    // over its map.
    let ref_grid = reference.image_to_grid(reference_uv);
    let offset_px = || {
        let own: Vec<f32> = reference
            .data
            .chunks_exact(reference.dim)
            .map(|cell| dot(cell, &query))
            .collect();
        let (gw, gh) = (reference.grid_width as i64, reference.grid_height as i64);
        let near = (
            (ref_grid.x.round() as i64).clamp(0, gw - 1),
            (ref_grid.y.round() as i64).clamp(0, gh - 1),
        );
        // The plateau is grown from the cell nearest the keypoint, as the test's is grown
        // from the cell nearest its sub-cell match.
        match plateau_centre(&own, (reference.grid_width, reference.grid_height), near) {
            Some(c) => reference_uv - reference.grid_to_image(c),
            None => Vec2::ZERO,
        }
    };
    let (gw, gh) = (test.grid_width as i64, test.grid_height as i64);
    let ok = |i: usize| allowed.as_ref().is_none_or(|a| a[i]);
    // Candidate peaks: the cells above their eight neighbours, best first. Each is refined
    // below the grid's resolution before they are ranked: a keypoint between cells of
    // different descriptors (an edge) matches no cell well but its own position exactly, and
    // its cell can rank below a broad bump elsewhere.
    let mut peaks: Vec<(usize, f32)> = (0..similarity_map.len())
        .filter(|&i| ok(i))
        .filter(|&i| {
            let c = ((i as i64) % gw, (i as i64) / gw);
            neighbourhood(c, (gw, gh), 1)
                .all(|n| n == c || similarity_map[cell_index(n, gw)] <= similarity_map[i])
        })
        .map(|i| (i, similarity_map[i]))
        .collect();
    if peaks.is_empty() {
        // A map without a strict peak (constant): its best allowed cell.
        peaks = similarity_map
            .iter()
            .enumerate()
            .filter(|(i, _)| ok(*i))
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, s)| vec![(i, *s)])
            .unwrap_or_default();
    }
    peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
    peaks.truncate(CANDIDATE_PEAKS);
    let mut refined: Vec<(Vec2, f32)> = peaks
        .par_iter()
        .map(|&(i, s)| {
            let (g, r) = refine_peak(test, &query, ((i as i64) % gw, (i as i64) / gw));
            (g, r.max(s))
        })
        .collect();
    refined.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut matches: Vec<Match> = Vec::new();
    let mut kept: Vec<Vec2> = Vec::new();
    for (g, similarity) in refined {
        // The next match comes from another peak: one near a kept one is its slope.
        if kept
            .iter()
            .any(|k| (*k - g).abs().max_element() <= PLATEAU_RADIUS_CELLS as f32)
        {
            continue;
        }
        kept.push(g);
        let seed = (g.x.round() as i64, g.y.round() as i64);
        let uv = match plateau_centre(&similarity_map, (test.grid_width, test.grid_height), seed) {
            Some(c) if similarity >= SAME_VIEW_COSINE => test.grid_to_image(c) + offset_px(),
            Some(c) => test.grid_to_image(c),
            None => test.grid_to_image(g),
        };
        matches.push(Match { uv, similarity });
        if matches.len() == MAX_MATCHES {
            break;
        }
    }
    let first = *matches.first().ok_or_else(|| FeaturesError::Input {
        reason: "the test feature map is empty".into(),
    })?;
    Ok(Transfer {
        uv: first.uv,
        similarity: first.similarity,
        similarity_map,
        matches,
    })
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn cell_index((x, y): (i64, i64), gw: i64) -> usize {
    (y * gw + x) as usize
}

/// The cells within `r` of `c` (Chebyshev distance) inside the grid.
fn neighbourhood(
    (cx, cy): (i64, i64),
    (gw, gh): (i64, i64),
    r: i64,
) -> impl Iterator<Item = (i64, i64)> {
    (cy - r..=cy + r)
        .flat_map(move |y| (cx - r..=cx + r).map(move |x| (x, y)))
        .filter(move |&(x, y)| x >= 0 && y >= 0 && x < gw && y < gh)
}

/// Steps of the sub-cell search per cell.
const REFINE_STEPS: i64 = 8;

/// The position within a cell of `best` whose bilinearly sampled feature is most similar to
/// the query, on a grid of 1/[`REFINE_STEPS`] cell: a keypoint between grid cells is found
/// where it is (to a fraction of the stride), not at the nearest cell.
fn refine_peak(test: &FeatureMap, query: &[f32], (bx, by): (i64, i64)) -> (Vec2, f32) {
    let mut best = (Vec2::new(bx as f32, by as f32), f32::NEG_INFINITY);
    for dy in -REFINE_STEPS..=REFINE_STEPS {
        for dx in -REFINE_STEPS..=REFINE_STEPS {
            let g = Vec2::new(
                bx as f32 + dx as f32 / REFINE_STEPS as f32,
                by as f32 + dy as f32 / REFINE_STEPS as f32,
            );
            if g.x < 0.0
                || g.y < 0.0
                || g.x > (test.grid_width - 1) as f32
                || g.y > (test.grid_height - 1) as f32
            {
                continue;
            }
            let s = dot(&sample(test, g), query);
            if s > best.1 {
                best = (g, s);
            }
        }
    }
    best
}

/// Cells this close to the best similarity count as equally good matches.
const PLATEAU_COSINE: f32 = 0.015;
/// The plateau is looked for within this many cells of the best one.
const PLATEAU_RADIUS_CELLS: i64 = 6;

/// The similarity-weighted centre of the plateau around a cell: the cells connected to it
/// whose similarity is within [`PLATEAU_COSINE`] of its own. Where a part's descriptors are
/// nearly the same over its surface, the argmax wanders over it with noise, while the
/// plateau's centre stays put; the keypoint keeps its offset from it (measured in the
/// reference). `None` when the plateau is the cell alone.
fn plateau_centre(map: &[f32], (gw, gh): (u32, u32), (bx, by): (i64, i64)) -> Option<Vec2> {
    let (gw, gh) = (gw as i64, gh as i64);
    if bx < 0 || by < 0 || bx >= gw || by >= gh {
        return None;
    }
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
            if map[j] < floor || !seen.insert((nx, ny)) {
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

    /// A cluttered 320×240 RGB-D view: 25 boxes of random colours, sizes and heights on a
    /// table 0.6 m away, with per-pixel colour noise.
    fn clutter(
        seed: u64,
    ) -> (
        image::RgbImage,
        crate::dataset::DepthImage,
        crate::geometry::Intrinsics,
    ) {
        use rand::{Rng, SeedableRng};
        let (w, h) = (320u32, 240u32);
        let k = crate::geometry::Intrinsics::new(300.0, 300.0, 160.0, 120.0, w, h);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut rgb = image::RgbImage::from_fn(w, h, |_, _| {
            let g = rng.random_range(100..130u8);
            image::Rgb([g, g, g.saturating_sub(10)])
        });
        let mut depth = vec![0.6f32; (w * h) as usize];
        for _ in 0..25 {
            let (bw, bh) = (rng.random_range(10..50u32), rng.random_range(10..50u32));
            let (x0, y0) = (rng.random_range(0..w - bw), rng.random_range(0..h - bh));
            let colour = [rng.random::<u8>(), rng.random::<u8>(), rng.random::<u8>()];
            let top = 0.6 - rng.random_range(0.01..0.08f32);
            for y in y0..y0 + bh {
                for x in x0..x0 + bw {
                    let n = rng.random_range(0..12u8);
                    rgb.put_pixel(x, y, image::Rgb(colour.map(|c| c.saturating_add(n))));
                    let d = &mut depth[(y * w + x) as usize];
                    *d = d.min(top);
                }
            }
        }
        let depth = crate::dataset::DepthImage {
            width: w,
            height: h,
            depth_m: depth,
        };
        (rgb, depth, k)
    }

    #[test]
    fn an_image_transfers_to_itself_within_two_pixels() {
        use crate::features::{BuiltinFeatures, FeatureExtractor, FeatureInput};
        use rand::{Rng, SeedableRng};
        let mut f = BuiltinFeatures::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for seed in 0..3 {
            let (rgb, depth, k) = clutter(seed);
            let with_depth = f
                .extract(FeatureInput {
                    rgb: &rgb,
                    depth: Some(&depth),
                    intrinsics: Some(&k),
                    foreground: None,
                })
                .unwrap();
            let colour_only = f
                .extract(FeatureInput {
                    rgb: &rgb,
                    depth: None,
                    intrinsics: None,
                    foreground: None,
                })
                .unwrap();
            let mut tried = 0;
            while tried < 15 {
                // Keypoints are on objects: the table is the same everywhere.
                let kp = Vec2::new(rng.random_range(8.0..312.0), rng.random_range(8.0..232.0));
                if depth.depth_m[(kp.y.round() as u32 * 320 + kp.x.round() as u32) as usize] >= 0.6
                {
                    continue;
                }
                tried += 1;
                for (name, map) in [("depth", &with_depth), ("colour only", &colour_only)] {
                    let t = transfer(map, kp, map, None).unwrap();
                    assert!(
                        t.uv.distance(kp) <= 2.0,
                        "scene {seed}, {name}: keypoint {kp} came back at {} (similarity {})",
                        t.uv,
                        t.similarity
                    );
                }
            }
        }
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
