//! `partpose demo`: every job on the embedded demo data, in the order a user runs them —
//! synth → train (each object) → estimate (learned ROI, training-free, whole-object) →
//! knowledge transfer between the two instances of each category (semantic, geometric,
//! combined) → track one scene → grasps → eval — then the Table II rows and the report's path.
//!
//! Each step runs this same binary as a child process, exactly as a user would type it (the
//! commands are printed), so the demo exercises the real command lines. Rerunning reuses what
//! is done: a step is skipped when its output exists, outputs are written under a temporary
//! name and renamed when complete, and `train` resumes its own study.

use super::{run_step, run_to, s};
use anyhow::Context;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Output folder (dataset, studies, results, report).
    #[arg(long)]
    out: PathBuf,
    /// A shorter run: every `--quick-stride`-th test image, 24 trials per object, and the
    /// studies start from the ones shipped in `./trials` (200 trials each, learned on this same
    /// demo data), so no new trial runs unless `--fresh-studies` is given.
    #[arg(long)]
    quick: bool,
    /// Start each object's study from `DIR/obj_XXXXXX/journal.jsonl` when OUT has none yet
    /// (default with --quick: ./trials when it exists).
    #[arg(long)]
    studies_from: Option<PathBuf>,
    /// Learn every ROI from scratch, also with --quick.
    #[arg(long)]
    fresh_studies: bool,
    /// Trials per object (default 200; 24 with --quick).
    #[arg(long)]
    trials: Option<usize>,
    /// With --quick, estimate every N-th test (image, object) pair.
    #[arg(long, default_value_t = 9)]
    quick_stride: usize,
    /// Worker threads for train and estimate (default: the machine's cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Only these objects (default: all of the dataset's).
    #[arg(long, value_delimiter = ',')]
    obj_id: Vec<u32>,
}

/// The three methods of the paper's Table II: (name, extra estimate flags).
const METHODS: [(&str, &[&str]); 3] = [
    ("partpose", &[]),
    ("training_free", &["--training-free"]),
    ("whole_object", &["--whole-object"]),
];

/// Copies `from/journal.jsonl` to `to/` when `to` has no journal yet, so that `train` continues
/// that study. Nothing to copy is not an error: the study then starts empty.
fn seed_study(from: &Path, to: &Path) -> anyhow::Result<()> {
    let src = from.join(crate::optimize::JOURNAL_FILE);
    let dst = to.join(crate::optimize::JOURNAL_FILE);
    if dst.exists() || !src.exists() {
        return Ok(());
    }
    std::fs::create_dir_all(to).with_context(|| format!("cannot create {}", to.display()))?;
    // Through a temporary name, so that a killed copy never leaves half a journal.
    let tmp = to.join("journal.jsonl.partial");
    std::fs::copy(&src, &tmp)
        .and_then(|_| std::fs::rename(&tmp, &dst))
        .with_context(|| format!("cannot copy {} to {}", src.display(), dst.display()))?;
    eprintln!(
        "demo: study {} starts from {} (--fresh-studies to learn from scratch)",
        to.display(),
        src.display()
    );
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.jobs == Some(0) {
        anyhow::bail!("--jobs must be at least 1");
    }
    let started = Instant::now();
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let data = out.join("data");
    let trials_dir = out.join("trials");
    let results = out.join("results");
    std::fs::create_dir_all(&results)?;
    let jobs = args.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let trials = args.trials.unwrap_or(if args.quick { 24 } else { 200 });
    let stride = if args.quick {
        args.quick_stride.max(1)
    } else {
        1
    };

    // 1. The dataset.
    super::synth_once(&data, vec!["synth".into()])?;
    let ds = crate::dataset::Dataset::open(&data)?;
    let objects: Vec<u32> = if args.obj_id.is_empty() {
        ds.models().keys().copied().collect()
    } else {
        args.obj_id.clone()
    };

    // 2. One study per object (train resumes and stops at --trials completed trials).
    let seed_studies = match (&args.studies_from, args.quick, args.fresh_studies) {
        (_, _, true) => None,
        (Some(dir), _, _) => Some(dir.clone()),
        (None, true, _) => Some(PathBuf::from("trials")).filter(|d| d.is_dir()),
        (None, false, _) => None,
    };
    for &obj in &objects {
        let study = crate::roi::study_dir(&trials_dir, obj);
        if let Some(from) = &seed_studies {
            seed_study(&crate::roi::study_dir(from, obj), &study)?;
        }
        run_step(
            &format!("train object {obj}"),
            &[
                "train".into(),
                "--dataset".into(),
                s(&data),
                "--obj-id".into(),
                obj.to_string(),
                "--study".into(),
                s(&study),
                "--trials".into(),
                trials.to_string(),
                "--jobs".into(),
                jobs.to_string(),
            ],
        )?;
    }

    // 3. The three methods on the test split.
    // What every estimate run of the demo shares.
    let estimate_args = || -> Vec<String> {
        vec![
            "estimate".into(),
            "--dataset".into(),
            s(&data),
            "--split".into(),
            "test".into(),
            "--trials".into(),
            s(&trials_dir),
            "--stride".into(),
            stride.to_string(),
            "--jobs".into(),
            jobs.to_string(),
            // The report counts failed pairs; they do not stop the demo.
            "--allow-failures".into(),
        ]
    };
    let mut csvs = Vec::new();
    for (name, flags) in METHODS {
        let csv = results.join(format!("{name}.csv"));
        let mut a = estimate_args();
        if !args.obj_id.is_empty() {
            let ids: Vec<String> = args.obj_id.iter().map(u32::to_string).collect();
            a.extend(["--obj-id".into(), ids.join(",")]);
        }
        a.extend(flags.iter().map(|f| f.to_string()));
        run_to(&format!("estimate {name}"), &csv, a)?;
        csvs.push(csv);
    }

    // 3b. Knowledge transfer (Table III), per object from the other instance of its
    // category: semantic (its reference keypoint), geometric (its learned ROI), combined.
    let categories = crate::eval::summary::read_categories(&ds);
    let mut transfer: Vec<(String, PathBuf)> = Vec::new();
    for &obj in &objects {
        let Some(cat) = categories.get(&obj) else {
            continue;
        };
        let Some(&other) = categories
            .iter()
            .find(|(o, c)| **o != obj && *c == cat)
            .map(|(o, _)| o)
        else {
            continue;
        };
        let other_roi = crate::roi::RoiFile::path_for(&trials_dir, other);
        let variants: [(&str, Vec<String>); 3] = [
            (
                "semantic",
                vec!["--reference-from".into(), other.to_string()],
            ),
            (
                "geometric",
                vec!["--roi".into(), s(&other_roi), "--force-roi".into()],
            ),
            (
                "combined",
                vec![
                    "--reference-from".into(),
                    other.to_string(),
                    "--roi".into(),
                    s(&other_roi),
                    "--force-roi".into(),
                ],
            ),
        ];
        for (name, extra) in variants {
            let csv = results
                .join("transfer")
                .join(format!("{name}_obj_{obj:06}.csv"));
            std::fs::create_dir_all(results.join("transfer"))?;
            let mut a = estimate_args();
            a.extend(["--obj-id".into(), obj.to_string()]);
            a.extend(extra);
            run_to(&format!("transfer {name} to object {obj}"), &csv, a)?;
            transfer.push((name.to_string(), csv));
        }
    }

    // 4. Tracking through the first test scene of the first object.
    let first_obj = objects
        .first()
        .copied()
        .context("the dataset has no objects")?;
    let scene = ds
        .scenes(crate::dataset::Split::Test)
        .into_iter()
        .find(|sc| {
            ds.scene_gt(crate::dataset::Split::Test, *sc)
                .ok()
                .flatten()
                .is_some_and(|gt| gt.values().flatten().any(|g| g.obj_id == first_obj))
        })
        .context("no test scene shows the first object")?;
    run_to(
        "track",
        &results.join("track.csv"),
        vec![
            "track".into(),
            "--dataset".into(),
            s(&data),
            "--split".into(),
            "test".into(),
            "--scene".into(),
            scene.to_string(),
            "--obj-id".into(),
            first_obj.to_string(),
            "--trials".into(),
            s(&trials_dir),
            "--motion".into(),
            "camera".into(),
        ],
    )?;

    // 5. Grasps from the learned-ROI estimates.
    let grasps = out.join("grasps.json");
    if grasps.exists() {
        eprintln!("demo: grasp: {} exists, reused", grasps.display());
    } else {
        run_step(
            "grasp",
            &[
                "grasp".into(),
                "--dataset".into(),
                s(&data),
                "--results".into(),
                s(&csvs[0]),
                "--roi".into(),
                s(&trials_dir),
                "--out".into(),
                s(&grasps),
            ],
        )?;
    }

    // 6. The report (always redone: it is cheap and reflects whatever is there now).
    let report = out.join("report");
    let mut a: Vec<String> = vec![
        "eval".into(),
        "--dataset".into(),
        s(&data),
        "--split".into(),
        "test".into(),
        "--results".into(),
    ];
    a.extend(csvs.iter().map(|c| s(c)));
    a.extend(["--roi".into(), s(&trials_dir)]);
    for &obj in &objects {
        a.extend([
            "--study".into(),
            s(&crate::roi::study_dir(&trials_dir, obj)),
        ]);
    }
    for (name, csv) in &transfer {
        a.extend(["--transfer".into(), format!("{name}={}", s(csv))]);
    }
    if stride > 1 {
        a.push("--attempted-only".into());
    }
    a.extend(["--out".into(), s(&report)]);
    run_step("eval", &a)?;

    // `eval` printed the Table II rows (translation, rotation and both, per object and
    // category) above.
    println!(
        "report: {}  ({:.1} min in all)",
        report.join("report.html").display(),
        started.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}
