//! The `partpose` command line: one file per subcommand, each turning its `Args` into the
//! library's options and calling one library function. No command imports another's module;
//! what several share (the stage arguments, the progress bar) is here. Progress bars and
//! terminal output live in the CLI; the library reports through callbacks.

use crate::stages::{FeatureSpec, SegmentSpec, Stages};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;

mod bench;
mod bench_estimate;
mod bench_noise;
mod bench_perceive;
mod bench_real;
mod bench_suite;
mod bench_tpe;
mod bench_train;
mod demo;
mod estimate;
mod eval;
mod grasp;
mod info;
mod perceive;
mod render;
mod synth;
mod track;
mod train;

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
    /// Track one object through a scene: a full estimate, then refinement from the previous
    /// pose (moved by the camera's motion), re-initialised when lost.
    Track(track::Args),
    /// Success rates, errors, plots, overlays and report.md / report.html against scene_gt.
    Eval(eval::Args),
    /// One grasp per estimate by the paper's picking rule (grasps.json).
    Grasp(grasp::Args),
    /// Learn an object's ROI from the train split's two-view consistency (crash-safe study;
    /// writes roi.json and history.png).
    Train(train::Args),
    /// Everything on the embedded demo data: synth, train, estimate (three methods), track,
    /// grasps, eval; prints the Table II rows and the report's path. Resumable.
    Demo(demo::Args),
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
        Command::Track(args) => track::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Grasp(args) => grasp::run(args),
        Command::Train(args) => train::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Bench(args) => bench::run(args),
    }
}

/// The command-line choice of both model-backed stages, shared by the jobs that perceive.
#[derive(clap::Args, Debug, Clone)]
pub struct StageArgs {
    /// `builtin` or `dinov2=MODEL.onnx`.
    #[arg(long, default_value = "builtin")]
    pub features: FeatureSpec,
    /// `builtin` or `sam=ENCODER.onnx,DECODER.onnx`.
    #[arg(long, default_value = "builtin")]
    pub segment: SegmentSpec,
    /// The ONNX Runtime library (else ORT_DYLIB_PATH, else python's onnxruntime package).
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
}

impl StageArgs {
    pub fn stages(&self) -> Stages {
        Stages {
            features: self.features.clone(),
            segment: self.segment.clone(),
            ort_lib: self.ort_lib.clone(),
        }
    }
}

/// The one progress bar: hidden when quiet or when stderr is no terminal. `template` is
/// indicatif's (`{bar:40} {pos}/{len} …`).
pub fn progress_bar(len: u64, quiet: bool, template: &str) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len).with_style(
            ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    }
}
