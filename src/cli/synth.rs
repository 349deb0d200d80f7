//! `partpose synth`: write the embedded demo dataset (BOP layout) into a folder.

use anyhow::Context;
use std::path::PathBuf;
use std::time::Instant;

use crate::synth::{synthesize, write_assets, SynthConfig};

#[derive(clap::Args)]
pub struct Args {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of every random choice; the same seed writes the same bytes.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Exact depth and noise-free colour (no sensor noise, holes or dropouts).
    #[arg(long)]
    pub no_noise: bool,
    /// Comma-separated object ids (default: all six).
    #[arg(long, value_delimiter = ',')]
    pub objects: Vec<u32>,
    /// Write a variant set instead of the demo: K new instances per category drawn from the
    /// parametric families, captured with several rest poses, clutter, occluders, lights,
    /// sensors and tables (docs/generalisation.md). Seeds below 1000 are development data;
    /// seeds from 1000 up are for reporting only.
    #[arg(long, value_name = "K")]
    pub variants: Option<u32>,
    /// Write the articulated objects instead of the demo: a hinged-lid box (revolute), a
    /// drawer unit (prismatic) and pliers (revolute), ids 7 to 9, with URDF models and joint
    /// states in scene_gt.json (docs/dataset.md).
    #[arg(long, conflicts_with = "variants")]
    pub articulated: bool,
    /// With --variants: train patterns × views and test patterns × views per instance
    /// (default 3x6 and 4x6).
    #[arg(long, value_name = "PxV")]
    pub train_views: Option<String>,
    #[arg(long, value_name = "PxV")]
    pub test_views: Option<String>,
    /// A JSON SynthConfig; flags given on the command line override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Maintainers: regenerate the committed objects/ and reference_images/ in this checkout.
    #[arg(long, hide = true)]
    pub write_assets: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(repo) = &args.write_assets {
        write_assets(repo).with_context(|| format!("writing assets into {}", repo.display()))?;
        println!("wrote objects/ and reference_images/ in {}", repo.display());
        return Ok(());
    }
    let out = args.out.clone().context("--out DIR is required")?;
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str::<SynthConfig>(&text)
                .with_context(|| format!("parsing {}", path.display()))?
        }
        None => SynthConfig::default(),
    };
    if let Some(seed) = args.seed {
        cfg.seed = seed;
    }
    if args.no_noise {
        cfg.noise = false;
    }
    if args.articulated {
        cfg.articulated = true;
        cfg.objects = crate::synth::articulated::ARTICULATED_OBJECT_IDS.to_vec();
    }
    if !args.objects.is_empty() {
        cfg.objects = args.objects.clone();
    }
    if let Some(k) = args.variants {
        let mut vc = cfg.variants.take().unwrap_or_default();
        vc.per_category = k;
        cfg.variants = Some(vc);
    }
    let parse_pv = |text: &str, flag: &str| -> anyhow::Result<(u32, u32)> {
        let (p, v) = text
            .split_once('x')
            .with_context(|| format!("{flag} {text}: expected PATTERNSxVIEWS, e.g. 3x6"))?;
        let p: u32 = p
            .trim()
            .parse()
            .with_context(|| format!("{flag} {text}: bad pattern count"))?;
        let v: u32 = v
            .trim()
            .parse()
            .with_context(|| format!("{flag} {text}: bad view count"))?;
        Ok((p, v))
    };
    for (text, flag, train) in [
        (&args.train_views, "--train-views", true),
        (&args.test_views, "--test-views", false),
    ] {
        let Some(text) = text else { continue };
        let (p, v) = parse_pv(text, flag)?;
        let vc = cfg
            .variants
            .as_mut()
            .with_context(|| format!("{flag} needs --variants K"))?;
        if train {
            (vc.train_patterns, vc.train_views) = (p, v);
        } else {
            (vc.test_patterns, vc.test_views) = (p, v);
        }
    }
    let bar = super::progress_bar(
        0,
        args.quiet,
        "{spinner} synth [{bar:40}] {pos}/{len} images {elapsed} (eta {eta})",
    );
    let start = Instant::now();
    let report = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let summary = synthesize(&out, &cfg, &report)
        .with_context(|| format!("synthesising into {}", out.display()))?;
    bar.finish_and_clear();
    if !args.quiet {
        println!(
            "wrote {} objects, {} scenes, {} images to {} in {:.1} s",
            summary.objects,
            summary.scenes,
            summary.images,
            out.display(),
            start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
