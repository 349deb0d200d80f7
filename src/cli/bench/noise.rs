//! `partpose bench noise`: the sensor statistics of a dataset's captures, measured the same
//! way on real and synthetic frames: depth noise on the support (σ at 1 m, the z² model),
//! the depth quantisation step (at 1 m), holes overall, at depth edges and on dark surfaces,
//! and colour noise.

use crate::dataset::{Dataset, DepthImage, Split};
use crate::segment::region::support;
use crate::segment::RegionConfig;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct NoiseArgs {
    /// Dataset root (BOP layout).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: Split,
    /// Use every n-th image.
    #[arg(long, default_value_t = 1)]
    every: usize,
}

/// What one frame shows.
#[derive(Debug, Clone, Copy)]
struct Stats {
    sigma_1m_mm: f32,
    step_1m_mm: f32,
    holes: f32,
    edge_holes: f32,
    dark_holes: f32,
    rgb_sigma: f32,
}

fn valid(z: f32) -> bool {
    z > 0.0 && z.is_finite()
}

/// The depth quantisation step at the median depth, scaled to 1 m by z²: the median gap
/// between neighbouring distinct readings within 2 % of the median depth.
fn quantisation_step(depth: &DepthImage) -> f32 {
    let mut z: Vec<f32> = depth
        .depth_m
        .iter()
        .copied()
        .filter(|z| valid(*z))
        .collect();
    if z.is_empty() {
        return f32::NAN;
    }
    z.sort_by(|a, b| a.total_cmp(b));
    let med = z[z.len() / 2];
    let mut near: Vec<f32> = z
        .iter()
        .copied()
        .filter(|v| (v - med).abs() < 0.02 * med)
        .collect();
    near.dedup_by(|a, b| (*a - *b).abs() < 1e-7);
    let mut gaps: Vec<f32> = near.windows(2).map(|w| w[1] - w[0]).collect();
    if gaps.is_empty() {
        return f32::NAN;
    }
    gaps.sort_by(|a, b| a.total_cmp(b));
    gaps[gaps.len() / 2] / (med * med)
}

fn frame_stats(
    rgb: &image::RgbImage,
    depth: &DepthImage,
    k: &crate::geometry::Intrinsics,
) -> Stats {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let d = &depth.depth_m;
    let sigma = support(depth, k, &RegionConfig::default())
        .map(|s| s.sigma_at_1m_m)
        .unwrap_or(f32::NAN);
    let holes = d.iter().filter(|z| !valid(**z)).count() as f32 / d.len() as f32;
    // Edge pixels: the readings of the 5×5 window spread over more than 3 % of their depth.
    let (mut edge, mut edge_missing, mut dark, mut dark_missing) = (0usize, 0usize, 0usize, 0usize);
    let mut residuals = Vec::new();
    for y in 2..h.saturating_sub(2) {
        for x in 2..w.saturating_sub(2) {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for yy in y - 2..=y + 2 {
                for xx in x - 2..=x + 2 {
                    let z = d[yy * w + xx];
                    if valid(z) {
                        lo = lo.min(z);
                        hi = hi.max(z);
                    }
                }
            }
            let i = y * w + x;
            let is_edge = hi > lo && hi - lo > 0.03 * lo;
            if is_edge {
                edge += 1;
                edge_missing += !valid(d[i]) as usize;
            }
            let p = rgb.get_pixel(x as u32, y as u32);
            let luma = 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
            if luma < 30.0 && !is_edge {
                dark += 1;
                dark_missing += !valid(d[i]) as usize;
            }
            if (x + y) % 3 == 0 {
                let g = |xx: usize, yy: usize| rgb.get_pixel(xx as u32, yy as u32)[1] as f32;
                let r = g(x, y) - 0.25 * (g(x - 1, y) + g(x + 1, y) + g(x, y - 1) + g(x, y + 1));
                residuals.push(r);
            }
        }
    }
    // Colour noise: the robust spread of a pixel less the mean of its four neighbours, which
    // for white noise of σ is σ·√(1 + 1/4); texture and edges are the MAD's outliers.
    residuals.sort_by(|a, b| a.total_cmp(b));
    let med = residuals.get(residuals.len() / 2).copied().unwrap_or(0.0);
    let mut dev: Vec<f32> = residuals.iter().map(|r| (r - med).abs()).collect();
    dev.sort_by(|a, b| a.total_cmp(b));
    let rgb_sigma = dev
        .get(dev.len() / 2)
        .map(|m| 1.4826 * m / 1.25f32.sqrt())
        .unwrap_or(f32::NAN);
    let share = |a: usize, b: usize| if b > 0 { a as f32 / b as f32 } else { f32::NAN };
    Stats {
        sigma_1m_mm: sigma * 1000.0,
        step_1m_mm: quantisation_step(depth) * 1000.0,
        holes,
        edge_holes: share(edge_missing, edge),
        dark_holes: share(dark_missing, dark),
        rgb_sigma,
    }
}

fn median(mut v: Vec<f32>) -> f32 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub fn run(args: NoiseArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let images = ds.images(args.split, None)?;
    let mut all = Vec::new();
    for id in images.into_iter().step_by(args.every.max(1)) {
        let (rgb, depth, k) = (ds.load_rgb(id)?, ds.load_depth(id)?, ds.intrinsics(id)?);
        all.push(frame_stats(&rgb, &depth, &k));
    }
    println!(
        "{} images of {}: medians over images",
        all.len(),
        args.dataset.display()
    );
    type Get = fn(&Stats) -> f32;
    let rows: [(&str, Get); 6] = [
        ("depth σ on the support at 1 m (mm)", |s| s.sigma_1m_mm),
        ("depth quantisation step at 1 m (mm)", |s| s.step_1m_mm),
        ("pixels without depth (%)", |s| 100.0 * s.holes),
        ("  at depth edges (%)", |s| 100.0 * s.edge_holes),
        ("  on dark surfaces, luma < 30 (%)", |s| {
            100.0 * s.dark_holes
        }),
        ("colour noise σ, green, 8-bit", |s| s.rgb_sigma),
    ];
    for (name, get) in rows {
        println!("{name:<38} {:>8.2}", median(all.iter().map(get).collect()));
    }
    Ok(())
}
