//! `partpose render`: renders an object at its ground-truth pose with one image's camera.

use crate::dataset::{self, DepthImage, ImageId, Split};
use crate::render::{RenderConfig, RenderOptions, Renderer, View};
use anyhow::{bail, Context};
use image::{GrayImage, Luma, Rgb, RgbImage};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    dataset: super::DatasetArgs,
    /// `train` or `test`.
    #[arg(long, default_value = "test")]
    split: Split,
    #[arg(long)]
    scene: u32,
    #[arg(long)]
    image: u32,
    #[arg(long)]
    obj_id: u32,
    /// Output folder for depth.png, mask.png, rgb.png and overlay.png.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let id = ImageId {
        split: args.split,
        scene_id: args.scene,
        im_id: args.image,
    };
    let camera = ds.camera(id)?;
    let k = ds.intrinsics(id)?;
    let gt = ds
        .scene_gt(args.split, args.scene)?
        .with_context(|| format!("scene {} has no scene_gt.json", args.scene))?;
    let Some(instance) = gt
        .get(&args.image)
        .and_then(|list| list.iter().find(|g| g.obj_id == args.obj_id))
    else {
        bail!(
            "image {} of scene {} has no ground truth for obj_id {}",
            args.image,
            args.scene,
            args.obj_id
        );
    };
    let mesh = ds.load_mesh(args.obj_id)?;
    let mut renderer = Renderer::new(RenderConfig::default())?;
    let gpu_mesh = renderer.upload(&mesh)?;
    let renders = renderer.render(
        &gpu_mesh,
        &[View {
            camera_from_object: instance.camera_from_object,
            intrinsics: k,
        }],
        RenderOptions::default(),
    )?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let (w, h) = (k.width, k.height);
    let depth = DepthImage {
        width: w,
        height: h,
        depth_m: renders.depth_m(0).to_vec(),
    };
    dataset::write_depth_png(&args.out.join("depth.png"), &depth, camera.depth_scale)?;
    let mask = GrayImage::from_fn(w, h, |x, y| {
        Luma([if depth.depth_m[(y * w + x) as usize] > 0.0 {
            255
        } else {
            0
        }])
    });
    let color = renders.color(0);
    let rgb = RgbImage::from_fn(w, h, |x, y| {
        let c = color[(y * w + x) as usize];
        Rgb([c[0], c[1], c[2]])
    });
    let mut overlay = ds.load_rgb(id)?;
    draw_contour(&mut overlay, &depth.depth_m, w, h, Rgb([40, 255, 60]));
    for (name, result) in [
        ("mask.png", mask.save(args.out.join("mask.png"))),
        ("rgb.png", rgb.save(args.out.join("rgb.png"))),
        ("overlay.png", overlay.save(args.out.join("overlay.png"))),
    ] {
        result.with_context(|| format!("cannot write {}", args.out.join(name).display()))?;
    }
    let covered = depth.depth_m.iter().filter(|z| **z > 0.0).count();
    println!(
        "rendered obj {} ({} triangles) for {}/{:06}/{:06} on {}: {covered} px covered; wrote {}",
        args.obj_id,
        mesh.triangles.len(),
        args.split.dir_name(),
        args.scene,
        args.image,
        renderer.adapter_info(),
        args.out.display()
    );
    Ok(())
}

/// Marks the pixels of a rendered silhouette that touch the background (2 px wide).
pub fn draw_contour(img: &mut RgbImage, depth_m: &[f32], w: u32, h: u32, color: Rgb<u8>) {
    let inside = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && x < w as i64
            && y < h as i64
            && depth_m[(y as u32 * w + x as u32) as usize] > 0.0
    };
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            if !inside(x, y) {
                continue;
            }
            let edge = [
                (-1, 0),
                (1, 0),
                (0, -1),
                (0, 1),
                (-2, 0),
                (2, 0),
                (0, -2),
                (0, 2),
            ]
            .iter()
            .any(|(dx, dy)| !inside(x + dx, y + dy));
            if edge {
                img.put_pixel(x as u32, y as u32, color);
            }
        }
    }
}
