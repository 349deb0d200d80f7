//! The `partpose` command line: one file per subcommand, each with its `Args` and `run`.
//! Progress bars and terminal output live here; the library reports through callbacks.

use clap::{Parser, Subcommand};

mod bench;
mod bench_perceive;
mod estimate;
mod info;
mod perceive;
mod render;
mod stages;
mod synth;

#[derive(Parser)]
#[command(
    name = "partpose",
    version,
    about = "6D pose of multi-part deformable objects, focused on their rigid part"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Write the embedded demo dataset (BOP layout) from the committed demo objects.
    Synth(synth::Args),
    /// Print a dataset's objects, scenes and image counts, and any problems found.
    Info(info::Args),
    /// Render an object at its ground-truth pose with an image's camera.
    Render(render::Args),
    /// Keypoint transfer, segmentation and the ROI's 3D position for every image.
    Perceive(perceive::Args),
    /// The full pipeline: BOP results CSV plus results.jsonl (status, reasons, timings).
    Estimate(estimate::Args),
    /// Benchmarks that print a table.
    Bench(bench::Args),
}

pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Synth(args) => synth::run(args),
        Command::Info(args) => info::run(args),
        Command::Render(args) => render::run(args),
        Command::Perceive(args) => perceive::run(args),
        Command::Estimate(args) => estimate::run(args),
        Command::Bench(args) => bench::run(args),
    }
}
