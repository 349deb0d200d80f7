//! `partpose grasp`: one grasp per estimate of a BOP results CSV by the paper's picking rule,
//! written as JSON (4×4 row-major matrices with millimetre translations, opening width).

use crate::config::read_config;
use crate::dataset::{read_results_csv, Split};
use crate::grasp::{grasps_for_estimates, GraspConfig};
use crate::roi::RoiSpec;
use anyhow::Context;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    dataset: super::DatasetArgs,
    #[arg(long, default_value = "test")]
    split: Split,
    /// The BOP results CSV.
    #[arg(long)]
    results: PathBuf,
    /// The ROI that defines the rigid part: a roi.json, a trials folder, `demo-rigid` or
    /// `mx,my,mz,md`. Default: the ROI recorded beside the CSV, else the whole box.
    #[arg(long)]
    roi: Option<RoiSpec>,
    /// Gripper configuration (JSON, any subset of the fields).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output file (grasps.json).
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let cfg: GraspConfig = read_config(args.config.as_deref(), "gripper")?;
    let estimates = read_results_csv(&args.results)?;
    let spec = args.roi.clone();
    let file = grasps_for_estimates(
        &ds,
        args.split,
        &estimates,
        spec.as_ref(),
        Some(&args.results),
        &cfg,
    )?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(&args.out, serde_json::to_string_pretty(&file)? + "\n")
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if !args.quiet {
        for (obj, plan) in &file.objects {
            let g = &plan.grasp;
            let s = plan.rigid_part.bounds.size * 1000.0;
            println!(
                "object {obj}: rigid part {:.0} × {:.0} × {:.0} mm from {}; close along {}, {:.0} mm opening{}",
                s.x,
                s.y,
                s.z,
                plan.rigid_part.source,
                ["x", "y", "z"][g.closing_axis.min(2)],
                g.opening_m * 1000.0,
                if g.fits { "" } else { " (exceeds the gripper's stroke)" }
            );
        }
        println!("{} grasps; wrote {}", file.grasps.len(), args.out.display());
    }
    Ok(())
}
