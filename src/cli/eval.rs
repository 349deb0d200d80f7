//! `partpose eval`: success rates, errors, plots, overlays and the report for one or more BOP
//! results CSVs against the split's scene_gt.
//!
//! Table III and IV runs are named on the command line:
//! `--transfer semantic=sem.csv --transfer geometric=geo.csv --transfer combined=both.csv`
//! (a name given twice concatenates its CSVs, e.g. one per target object) and
//! `--w-r 0.01=a.csv --w-r 0.1=b.csv --w-r 1.0=c.csv`; `--study NAME=DIR` (or just `DIR`)
//! adds a study's optimisation history.

use crate::config::read_config;
use crate::dataset::Split;
use crate::eval::plots::read_study;
use crate::eval::report::{console_table, ReportInputs};
use crate::eval::summary::EvalRequest;
use crate::eval::{EvalConfig, MethodInput};
use crate::roi::RoiSpec;
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    dataset: super::DatasetArgs,
    #[arg(long, default_value = "test")]
    split: Split,
    /// BOP results CSVs, one per method (Table II rows, in this order); `A.csv+B.csv` makes one
    /// method of several CSVs (e.g. one per scene or object).
    #[arg(long, num_args = 1.., required = true)]
    results: Vec<PathBuf>,
    /// Method names, comma-separated, one per --results (default: each CSV's file stem).
    #[arg(long, value_delimiter = ',')]
    names: Vec<String>,
    /// Knowledge-transfer runs, `NAME=CSV` (Table III; compared with the first method).
    #[arg(long, value_name = "NAME=CSV")]
    transfer: Vec<String>,
    /// w_r robustness runs, `W=CSV` (Table IV).
    #[arg(long = "w-r", value_name = "W=CSV")]
    w_r: Vec<String>,
    /// Studies whose optimisation history to plot: `NAME=DIR` or `DIR` (journal.jsonl inside).
    #[arg(long, value_name = "[NAME=]DIR")]
    study: Vec<String>,
    /// The ROI that defines each object's rigid part for grasps, the picking proxy and the
    /// overlays: a roi.json, a trials folder, `demo-rigid` or `mx,my,mz,md`. Default: the ROI
    /// recorded beside the first results CSV, else the whole box.
    #[arg(long)]
    roi: Option<RoiSpec>,
    /// Only these scenes (comma-separated).
    #[arg(long, value_delimiter = ',')]
    scene: Vec<u32>,
    /// Only these objects (comma-separated).
    #[arg(long, value_delimiter = ',')]
    obj_id: Vec<u32>,
    /// Only the images the first method attempted (the `scene_id`/`im_id` of the
    /// `results.jsonl` beside its CSVs): for runs on a subset (`estimate --stride`). n is still
    /// every ground-truth instance in those images.
    #[arg(long)]
    attempted_only: bool,
    /// Evaluation configuration (JSON, any subset of the fields; the rest default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Skip the overlay grids (the slowest part).
    #[arg(long)]
    no_overlays: bool,
    /// Output folder: summary.json, instances.csv, report.md, report.html, plots/, overlays/.
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    quiet: bool,
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// `A.csv+B.csv` → both; any other path as it is.
fn split_plus(path: &Path) -> Vec<PathBuf> {
    let text = path.to_string_lossy();
    let parts: Vec<&str> = text.split('+').collect();
    if parts.len() > 1 && parts.iter().all(|p| p.ends_with(".csv")) {
        parts.into_iter().map(PathBuf::from).collect()
    } else {
        vec![path.to_path_buf()]
    }
}

/// `NAME=PATH` pairs, a repeated name collecting its paths, first-seen order kept.
fn named(list: &[String], flag: &str) -> anyhow::Result<Vec<MethodInput>> {
    let mut out: Vec<MethodInput> = Vec::new();
    for item in list {
        let Some((name, path)) = item.split_once('=') else {
            bail!("{flag} {item:?}: expected NAME=CSV");
        };
        let paths = split_plus(Path::new(path));
        match out.iter_mut().find(|m| m.name == name) {
            Some(m) => m.csvs.extend(paths),
            None => out.push(MethodInput {
                name: name.to_string(),
                csvs: paths,
            }),
        }
    }
    Ok(out)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ds = args.dataset.open()?;
    let cfg: EvalConfig = read_config(args.config.as_deref(), "evaluation")?;
    let edges = &cfg.margin_band_edges;
    if edges.iter().any(|e| !e.is_finite()) || edges.windows(2).any(|w| w[0] >= w[1]) {
        bail!(
            "evaluation config: margin_band_edges must be finite and strictly ascending, got {edges:?}"
        );
    }
    if !args.names.is_empty() && args.names.len() != args.results.len() {
        bail!(
            "--names gives {} names for {} --results files",
            args.names.len(),
            args.results.len()
        );
    }
    let methods: Vec<MethodInput> = args
        .results
        .iter()
        .enumerate()
        .map(|(i, csv)| {
            let csvs = split_plus(csv);
            MethodInput {
                name: args.names.get(i).cloned().unwrap_or_else(|| stem(&csvs[0])),
                csvs,
            }
        })
        .collect();
    let mut seen = std::collections::BTreeSet::new();
    for m in &methods {
        if !seen.insert(&m.name) {
            bail!("two methods are named {:?}; give --names", m.name);
        }
    }
    let mut w_r = named(&args.w_r, "--w-r")?;
    w_r.sort_by(|a, b| {
        let num = |s: &str| s.parse::<f64>().unwrap_or(f64::INFINITY);
        num(&a.name).total_cmp(&num(&b.name))
    });
    let images = if args.attempted_only {
        let mut set = std::collections::BTreeSet::new();
        for csv in &methods[0].csvs {
            let path = csv.with_extension("jsonl");
            let text = std::fs::read_to_string(&path).with_context(|| {
                format!(
                    "--attempted-only needs {} (written by `partpose estimate`)",
                    path.display()
                )
            })?;
            for (n, line) in text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
            {
                let v: serde_json::Value = serde_json::from_str(line)
                    .with_context(|| format!("{} line {}: not JSON", path.display(), n + 1))?;
                match (v["scene_id"].as_u64(), v["im_id"].as_u64()) {
                    (Some(s), Some(i)) => set.insert((s as u32, i as u32)),
                    _ => bail!("{} line {}: no scene_id/im_id", path.display(), n + 1),
                };
            }
        }
        Some(set)
    } else {
        None
    };
    let request = EvalRequest {
        images,
        split: args.split,
        methods,
        transfer: named(&args.transfer, "--transfer")?,
        w_r,
        roi: args.roi.clone(),
        scenes: (!args.scene.is_empty()).then(|| args.scene.clone()),
        objects: (!args.obj_id.is_empty()).then(|| args.obj_id.clone()),
    };
    let mut studies = Vec::new();
    for s in &args.study {
        let (name, dir) = match s.split_once('=') {
            Some((n, d)) => (n.to_string(), PathBuf::from(d)),
            None => (stem(Path::new(s)), PathBuf::from(s)),
        };
        studies.push(read_study(&name, &dir)?);
    }
    let inputs = ReportInputs {
        studies: &studies,
        command: std::env::args().collect::<Vec<_>>().join(" "),
        overlays: !args.no_overlays,
    };
    let (summary, html) = crate::eval::run(&ds, &request, &cfg, &inputs, &args.out)?;
    if !args.quiet {
        for w in &summary.warnings {
            eprintln!("warning: {w}");
        }
        print!("{}", console_table(&summary));
        println!(
            "wrote {} and {}",
            args.out.join("summary.json").display(),
            html.display()
        );
    }
    Ok(())
}
