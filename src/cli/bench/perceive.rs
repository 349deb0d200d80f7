//! `partpose bench perceive`: per-stage milliseconds of the front end over a split's images.

use crate::cli::StageArgs;
use crate::dataset::{Dataset, Split};
use crate::perception::{self, Observation, PerceptionConfig, StageTimes};
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct PerceiveArgs {
    /// Dataset root (BOP layout).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: Split,
    /// Use every n-th (image, object) pair.
    #[arg(long, default_value_t = 1)]
    every: usize,
    #[command(flatten)]
    stages: StageArgs,
}

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    (v.iter().sum::<f64>() / v.len() as f64, v[v.len() / 2])
}

pub fn run(args: PerceiveArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let (mut features, mut segmenter) = args.stages.stages().build()?;
    let cfg = PerceptionConfig::default();
    let images = ds.images(args.split, None)?;
    let jobs = crate::pipeline::pairs(&ds, &images, &[])?;
    let mut references = BTreeMap::new();
    let mut times: Vec<StageTimes> = Vec::new();
    let mut failed = 0usize;
    for (id, obj_id) in jobs.into_iter().step_by(args.every.max(1)) {
        if let std::collections::btree_map::Entry::Vacant(e) = references.entry(obj_id) {
            e.insert(perception::load_reference(&ds, obj_id, features.as_mut())?);
        }
        let (rgb, depth, k) = (ds.load_rgb(id)?, ds.load_depth(id)?, ds.intrinsics(id)?);
        let obs = Observation {
            rgb: &rgb,
            depth: &depth,
            intrinsics: &k,
        };
        match perception::perceive(
            features.as_mut(),
            segmenter.as_mut(),
            &references[&obj_id],
            obs,
            &cfg,
            perception::object_size(&ds, obj_id),
        ) {
            Ok(p) => times.push(p.times),
            Err(_) => failed += 1,
        }
    }
    println!(
        "front end on {} images ({} failed, not timed); features {}, segmenter {}",
        times.len() + failed,
        failed,
        features.name(),
        segmenter.name()
    );
    println!("{:<10} {:>9} {:>11}", "stage", "mean ms", "median ms");
    type Row = (&'static str, fn(&StageTimes) -> f64);
    let rows: [Row; 5] = [
        ("features", |t| t.features_ms),
        ("transfer", |t| t.transfer_ms),
        ("segment", |t| t.segment_ms),
        ("position", |t| t.position_ms),
        ("total", |t| t.total_ms()),
    ];
    for (name, get) in rows {
        let (mean, median) = stats(times.iter().map(get).collect());
        println!("{name:<10} {mean:>9.1} {median:>11.1}");
    }
    Ok(())
}
