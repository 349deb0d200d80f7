//! `partpose synth`: write the embedded demo dataset (BOP layout) into a folder.

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use partpose_synth::{synthesize, write_assets, SynthConfig};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use crate::dataset::synth as partpose_synth;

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
    if !args.objects.is_empty() {
        cfg.objects = args.objects.clone();
    }
    let bar = if !args.quiet && std::io::stderr().is_terminal() {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} synth [{bar:40}] {pos}/{len} images {elapsed} (eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        Some(bar)
    } else {
        None
    };
    let start = Instant::now();
    let report = |done: usize, total: usize| {
        if let Some(bar) = &bar {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
    };
    let summary = synthesize(&out, &cfg, &report)
        .with_context(|| format!("synthesising into {}", out.display()))?;
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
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
