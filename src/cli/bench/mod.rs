//! `partpose bench <what>`: benchmarks that print a table (or JSON with `--json`), one file
//! each, each with its args struct and `run` function.

mod estimate;
mod noise;
mod perceive;
mod real;
mod render;
mod suite;
mod tpe;
mod train;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub bench: Bench,
}

#[derive(clap::Subcommand)]
pub enum Bench {
    /// Batched rendering: many tiles of a ~2k- and a ~16k-triangle mesh in one call.
    Render(render::RenderArgs),
    /// The perception front end: per-stage ms over a split's images.
    Perceive(perceive::PerceiveArgs),
    /// The full estimate and a tracking step: per-stage ms over a split's images.
    Estimate(estimate::EstimateArgs),
    /// Our TPE (or random search) on standard test functions: best after 50/100/200 trials,
    /// µs per suggestion (benches/tpe_vs_optuna.py compares with Optuna).
    Tpe(tpe::TpeArgs),
    /// ROI learning: perception once per view, then ms per trial with the cache warm and the
    /// minutes `--trials` trials take; `--rank-rois` compares with the full estimator.
    Train(train::TrainArgs),
    /// The generalisation suite: a variant set (synth --variants), ROIs learned on its train
    /// split, and every test image estimated with the learned ROI, the rigid part's box,
    /// training-free and whole-object; success and time per category and instance.
    Suite(suite::SuiteArgs),
    /// Captured frames with ground truth (scripts/import_rgbd.py): keypoint self-transfer,
    /// mask IoU against the dataset's masks, ADD-S with the whole and the rigid-part box, time.
    Real(real::RealArgs),
    /// Sensor statistics of a dataset's captures (depth noise, quantisation, holes, colour
    /// noise), measured the same way on real and synthetic frames.
    Noise(noise::NoiseArgs),
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.bench {
        Bench::Render(a) => render::run_render(a),
        Bench::Perceive(a) => perceive::run(a),
        Bench::Estimate(a) => estimate::run(a),
        Bench::Tpe(a) => tpe::run(a),
        Bench::Train(a) => train::run(a),
        Bench::Suite(a) => suite::run(a),
        Bench::Real(a) => real::run(a),
        Bench::Noise(a) => noise::run(a),
    }
}
