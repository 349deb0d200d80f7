//! The `partpose` command line: one file per subcommand, each turning its `Args` into the
//! library's options and calling one library function. No command imports another's module;
//! what several share (the stage arguments, the progress bar) is here. Progress bars and
//! terminal output live in the CLI; the library reports through callbacks.

use crate::stages::{FeatureSpec, SegmentSpec, Stages};
use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};

use std::time::Instant;

mod bench;
mod demo;
mod estimate;
mod eval;
mod grasp;
mod info;
mod merge;
mod perceive;
mod progress;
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
    /// The full pipeline: BOP results CSV plus `<stem>.jsonl` (status, reasons, timings),
    /// streamed and resumable.
    Estimate(estimate::Args),
    /// Join the outputs of a sharded `estimate` (`--shard I/N`) into one CSV and JSONL,
    /// checking that every pair is there exactly once.
    Merge(merge::Args),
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
        Command::Merge(args) => merge::run(args),
        Command::Track(args) => track::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Grasp(args) => grasp::run(args),
        Command::Train(args) => train::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Bench(args) => bench::run(args),
    }
}

/// A batch that finished with some of its items failed (exit code [`SomeFailed::EXIT_CODE`]):
/// the work is done and recorded, but not all of it succeeded.
#[derive(Debug, thiserror::Error)]
#[error("{failed} of {total} pairs failed (their reasons are in {}); pass --allow-failures to exit 0", jsonl.display())]
pub struct SomeFailed {
    pub failed: usize,
    pub total: usize,
    pub jsonl: PathBuf,
}

impl SomeFailed {
    /// 1 is any error (including every item failed), 2 a usage error (clap's), 3 this.
    pub const EXIT_CODE: i32 = 3;
}

/// The exit code for an error `run` returned.
pub fn exit_code(err: &anyhow::Error) -> i32 {
    if err.downcast_ref::<SomeFailed>().is_some() {
        SomeFailed::EXIT_CODE
    } else {
        1
    }
}

/// The dataset a job reads and what the user states about it where its files are silent.
#[derive(clap::Args, Debug, Clone)]
pub struct DatasetArgs {
    /// Dataset root (BOP layout: models/, reference/, train/, test/).
    #[arg(long)]
    pub dataset: PathBuf,
    /// depth_scale (mm per depth-PNG unit) for scene_camera entries that have none; without
    /// it such an entry fails its image. Never overrides an entry's own value.
    #[arg(long)]
    pub depth_scale: Option<f32>,
    /// The unit the mesh files are written in (`mm` or `m`); default: the format's (PLY and
    /// OBJ in mm, glTF in m). A mesh whose size disagrees with models_info.json is refused.
    #[arg(long)]
    pub mesh_unit: Option<crate::dataset::MeshUnit>,
}

impl DatasetArgs {
    pub fn open(&self) -> anyhow::Result<crate::dataset::Dataset> {
        let options = crate::dataset::DatasetOptions {
            depth_scale: self.depth_scale,
            mesh_unit: self.mesh_unit,
        };
        crate::dataset::Dataset::open_with(&self.dataset, options)
            .with_context(|| format!("opening dataset {}", self.dataset.display()))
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

/// Where the sparse viewpoint models' visibility is cached between runs.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ViewCacheArgs {
    /// Cache folder for the viewpoint models' visibility (`viewmodel-<key>.bin`, keyed by the
    /// mesh crop's sampled points and the settings); default `<trials>/cache`.
    #[arg(long, value_name = "DIR")]
    pub view_cache: Option<PathBuf>,
    /// Work visibility out as viewpoints are met, without reading or writing a cache.
    #[arg(long, conflicts_with = "view_cache")]
    pub no_view_cache: bool,
}

impl ViewCacheArgs {
    pub fn dir(&self, trials: &Path) -> Option<PathBuf> {
        (!self.no_view_cache).then(|| {
            self.view_cache
                .clone()
                .unwrap_or_else(|| trials.join("cache"))
        })
    }
}

pub use progress::progress_bar;

/// Runs one of this binary's subcommands as a child process (the steps of `demo` and
/// `bench suite`), failing with the step's label and command line.
pub(crate) fn run_step(label: &str, args: &[String]) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("cannot find the partpose binary")?;
    eprintln!("step {label}: partpose {}", args.join(" "));
    let started = Instant::now();
    let status = std::process::Command::new(&exe)
        .args(args)
        .status()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    if !status.success() {
        bail!(
            "step '{label}' failed ({status}): partpose {}",
            args.join(" ")
        );
    }
    eprintln!(
        "step {label}: done in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// A path as a command-line argument.
pub(crate) fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Runs `partpose estimate`-like steps into a temporary CSV and renames the CSV and its
/// sidecars (`.jsonl`, `.config.json`) once it succeeded, so a killed run is redone, not kept.
pub(crate) fn run_to(label: &str, out_csv: &Path, mut args: Vec<String>) -> anyhow::Result<()> {
    if out_csv.exists() {
        eprintln!("step {label}: {} exists, reused", out_csv.display());
        return Ok(());
    }
    let stem = out_csv
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("results");
    let tmp = out_csv.with_file_name(format!("{stem}.partial.csv"));
    // A killed step's leftovers may be of another configuration (another binary's): redone.
    for ext in ["jsonl", "config.json", "csv"] {
        let stale = tmp.with_extension(ext);
        if stale.exists() {
            std::fs::remove_file(&stale)
                .with_context(|| format!("cannot remove {}", stale.display()))?;
        }
    }
    args.extend(["--out".into(), s(&tmp)]);
    run_step(label, &args)?;
    // The CSV last: its presence marks the step done.
    for ext in ["jsonl", "config.json", "csv"] {
        let from = tmp.with_extension(ext);
        if from.exists() {
            std::fs::rename(&from, out_csv.with_extension(ext))
                .with_context(|| format!("cannot rename {}", from.display()))?;
        }
    }
    Ok(())
}

/// Runs `partpose synth ARGS --out DATA` unless DATA is complete: into `DATA.partial`, renamed
/// to DATA once it succeeded, so a run killed during synthesis redoes it rather than reusing
/// half a dataset.
pub(crate) fn synth_once(data: &Path, mut args: Vec<String>) -> anyhow::Result<()> {
    if data.join("synth_config.json").exists() {
        eprintln!("synth: {} exists, reused", data.display());
        return Ok(());
    }
    let mut tmp = data.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = PathBuf::from(tmp);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("cannot remove {}", tmp.display()))?;
    }
    if data.exists() {
        // An incomplete dataset from before this rule: redone.
        std::fs::remove_dir_all(data)
            .with_context(|| format!("cannot remove {}", data.display()))?;
    }
    args.extend(["--out".into(), s(&tmp)]);
    run_step("synth", &args)?;
    std::fs::rename(&tmp, data)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), data.display()))
}
