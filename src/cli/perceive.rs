//! `partpose perceive`: keypoint transfer, segmentation and the ROI's 3D position for every
//! (image, object) of a split, one JSON line each.

use super::StageArgs;
use crate::dataset::Split;
use crate::perception::PerceptionConfig;
use crate::pipeline::Frame;
use anyhow::Context;
use image::{GrayImage, Luma};
use serde::Serialize;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    dataset: super::DatasetArgs,
    #[arg(long, default_value = "test")]
    split: Split,
    /// Only this object (default: every object of each image's scene_gt, or every object with
    /// a model where there is no scene_gt).
    #[arg(long)]
    obj_id: Option<u32>,
    /// Only this scene.
    #[arg(long)]
    scene: Option<u32>,
    #[command(flatten)]
    stages: StageArgs,
    /// Use another object's reference image and keypoint (cross-instance transfer).
    #[arg(long)]
    reference_from: Option<u32>,
    /// Write the three masks as MDIR/{scene:06}_{im:06}_{obj:06}_{k}.png.
    #[arg(long)]
    masks_out: Option<PathBuf>,
    /// Only shard I of N (0 <= I < N): the images dealt round-robin, as `estimate --shard`.
    #[arg(long)]
    shard: Option<crate::pipeline::batch::Shard>,
    /// Output JSON lines, one per pair, flushed as each is done.
    #[arg(long)]
    out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// `json`: one JSON line per pair (and at start and end) on stderr instead of the bar.
    #[arg(long, value_enum, default_value = "text")]
    log_format: super::progress::LogFormat,
}

#[derive(Serialize)]
struct Line {
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    keypoint_uv: Option<[f32; 2]>,
    similarity: Option<f32>,
    mask_areas_px: Option<[usize; 3]>,
    p_camera_mm: Option<[f32; 3]>,
    time_s: f64,
    error: Option<String>,
    /// What the checks against the scene and the object's size did.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    notes: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let mut perceiver = crate::pipeline::Perceiver::new(&args.stages.stages())?;
    let cfg = PerceptionConfig::default();
    let images = ds.images(args.split, args.scene)?;
    let mut jobs = crate::pipeline::pairs(&ds, &images, args.obj_id.as_slice())?;
    if let Some(shard) = args.shard {
        jobs = shard.select(jobs, |(id, _)| *id);
    }
    if let Some(dir) = &args.masks_out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&args.out)
            .with_context(|| format!("cannot create {}", args.out.display()))?,
    );
    let mut progress =
        super::progress::Progress::new("perceive", "images·objects", args.quiet, args.log_format);
    let total = jobs.len();
    progress.item(0, total, None);
    let (mut ok, mut failed) = (0usize, 0usize);
    for (id, obj_id) in jobs {
        let started = Instant::now();
        let result = Frame::read(&ds, id).and_then(|frame| {
            perceiver.perceive(&ds, frame.obs(), obj_id, args.reference_from, &cfg)
        });
        let time_s = started.elapsed().as_secs_f64();
        let line = match result {
            Ok(p) => {
                ok += 1;
                if let Some(dir) = &args.masks_out {
                    for (k, mask) in p.masks.masks.iter().enumerate() {
                        let img = GrayImage::from_fn(p.masks.width, p.masks.height, |x, y| {
                            let v = mask[(y * p.masks.width + x) as usize];
                            Luma([if v > 0.5 { 255 } else { 0 }])
                        });
                        let path = dir.join(format!(
                            "{:06}_{:06}_{:06}_{k}.png",
                            id.scene_id, id.im_id, obj_id
                        ));
                        img.save(&path)
                            .with_context(|| format!("cannot write {}", path.display()))?;
                    }
                }
                let area = |k: usize| p.masks.masks[k].iter().filter(|v| **v > 0.5).count();
                let mm = p.position.p_camera * 1000.0;
                Line {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id,
                    keypoint_uv: Some([p.keypoint_uv.x, p.keypoint_uv.y]),
                    similarity: Some(p.similarity),
                    mask_areas_px: Some([area(0), area(1), area(2)]),
                    p_camera_mm: Some([mm.x, mm.y, mm.z]),
                    time_s,
                    error: None,
                    notes: p.notes,
                }
            }
            Err(err) => {
                failed += 1;
                Line {
                    scene_id: id.scene_id,
                    im_id: id.im_id,
                    obj_id,
                    keypoint_uv: None,
                    similarity: None,
                    mask_areas_px: None,
                    p_camera_mm: None,
                    time_s,
                    error: Some(format!("{err:#}")),
                    notes: Vec::new(),
                }
            }
        };
        serde_json::to_writer(&mut out, &line)?;
        out.write_all(b"\n")?;
        out.flush()?;
        progress.item(
            ok + failed,
            total,
            Some(serde_json::json!({
                "scene_id": line.scene_id, "im_id": line.im_id, "obj_id": line.obj_id,
                "status": if line.error.is_none() { "ok" } else { "failed" },
                "reason": line.error, "time_s": line.time_s,
            })),
        );
    }
    progress.finish(
        ok + failed,
        total,
        serde_json::json!({"ok": ok, "failed": failed}),
    );
    out.flush()?;
    if !args.quiet {
        println!(
            "perceived {ok} image·object pairs, {failed} failed; wrote {}",
            args.out.display()
        );
    }
    Ok(())
}
