//! `partpose bench train`: the cost of ROI learning — perception once per view (the cache),
//! then milliseconds per trial with the cache warm, extrapolated to `--trials` trials — and,
//! with `--rank-rois`, how well the train estimator's consistency ranks ROIs against the full
//! estimator's.

use crate::cli::StageArgs;
use crate::dataset::Dataset;
use crate::pose::{EstimatorConfig, ObjectModel};
use crate::roi::RoiParams;
use crate::train::{self, load_train_set, workers, TrainConfig, TrialParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Dataset root (BOP layout) with a train split.
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long)]
    obj_id: u32,
    /// Trials to extrapolate to.
    #[arg(long, default_value_t = 200)]
    trials: usize,
    /// Trials actually run and timed (random parameters, after one untimed warm-up trial).
    #[arg(long, default_value_t = 8)]
    measure: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    train_mask: bool,
    /// Perception cache folder; default the train job's, trials/obj_XXXXXX/cache.
    #[arg(long)]
    cache: Option<PathBuf>,
    /// Training configuration (JSON, any subset of TrainConfig).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Also evaluate this many ROIs (the rigid-part box of models/rigid_parts.json and the
    /// whole box first, when known, then random ones) with the train and the full estimator, and report the rank
    /// correlation of their values.
    #[arg(long, default_value_t = 0)]
    rank_rois: usize,
    /// Pairs used by the ranking (the full estimator is slow; 0 = all).
    #[arg(long, default_value_t = 5)]
    rank_pairs: usize,
    /// Extra ROIs for the ranking, put first: a roi.json file, `mx,my,mz,md` or `demo-rigid`
    /// (repeatable).
    #[arg(long = "roi")]
    rois: Vec<String>,
    /// Use a `--roi` roi.json learned for another object or mesh (as for `estimate`).
    #[arg(long)]
    force_roi: bool,
    /// Rank with the train estimator only (the full one takes ~2 s per view).
    #[arg(long)]
    no_full: bool,
    #[command(flatten)]
    stages: StageArgs,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Report {
    obj_id: u32,
    views: usize,
    pairs: usize,
    perception_s: f64,
    measured_trials: usize,
    ms_per_trial_mean: f64,
    ms_per_trial_median: f64,
    ms_per_view: f64,
    /// CPU time per trial, all threads (Linux only).
    cpu_ms_per_trial: Option<f64>,
    trials: usize,
    minutes_for_trials: f64,
    ranking: Option<Ranking>,
}

#[derive(Serialize)]
struct Ranking {
    pairs: usize,
    rois: Vec<RankedRoi>,
    spearman: f64,
    /// Whether both estimators put the same ROI first.
    same_best: bool,
}

#[derive(Serialize)]
struct RankedRoi {
    label: String,
    roi: RoiParams,
    train_value: f64,
    full_value: f64,
}

fn random_params(rng: &mut ChaCha8Rng, train_mask: bool) -> TrialParams {
    let mut u = || rng.random_range(0.0f32..=1.0);
    TrialParams {
        roi: RoiParams {
            mx: u(),
            my: u(),
            mz: u(),
            md: u(),
        },
        mask_weights: train_mask.then(|| crate::roi::MaskWeights { w1: u(), w2: u() }),
    }
}

/// CPU seconds this process has used (all threads: user + system), from /proc/self/stat;
/// `None` off Linux. Clock ticks are taken as 100 Hz, Linux's USER_HZ on every common
/// platform. On a shared machine wall time depends on the others' load; CPU time much less.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) start at the state, field 3.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Ranks (average ranks for ties) of `v`, ascending.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut out = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        for k in i..=j {
            out[idx[k]] = (i + j) as f64 / 2.0;
        }
        i = j + 1;
    }
    out
}

/// Spearman's rank correlation (Pearson's on ranks).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    ds.model(args.obj_id)?;
    let cfg: TrainConfig = crate::config::read_config(args.config.as_deref(), "train")?;
    let cache = args.cache.clone().unwrap_or_else(|| {
        crate::roi::study_dir(
            std::path::Path::new(crate::roi::DEFAULT_TRIALS_DIR),
            args.obj_id,
        )
        .join(train::CACHE_DIR)
    });
    let t0 = Instant::now();
    let mut set = load_train_set(
        &ds,
        args.obj_id,
        &cfg,
        args.train_mask,
        &args.stages.stages(),
        &cache,
        &mut train::Silent,
    )?;
    let perception_s = t0.elapsed().as_secs_f64();
    let mut worker = workers(&ds, args.obj_id, &cfg, 1)?
        .pop()
        .ok_or_else(|| anyhow::anyhow!("no renderer"))?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    // Warm-up: the first render calls allocate the atlas and staging buffers.
    let warm = random_params(&mut rng, args.train_mask);
    train::evaluate(
        &mut worker.renderer,
        &worker.model,
        worker.articulated.as_mut(),
        &set,
        &warm,
        &cfg,
    );
    let mut ms: Vec<f64> = Vec::new();
    let mut views = 0usize;
    let cpu0 = cpu_seconds();
    for _ in 0..args.measure.max(1) {
        let p = random_params(&mut rng, args.train_mask);
        let e = train::evaluate(
            &mut worker.renderer,
            &worker.model,
            worker.articulated.as_mut(),
            &set,
            &p,
            &cfg,
        );
        views += e.views.len();
        ms.push(e.ms);
    }
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    let cpu_ms_per_trial = cpu_seconds()
        .zip(cpu0)
        .map(|(b, a)| 1000.0 * (b - a) / ms.len() as f64);
    let mut sorted = ms.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let median = sorted[sorted.len() / 2];

    let ranking = if args.rank_rois > 0 {
        if args.rank_pairs > 0 {
            set.pairs.truncate(args.rank_pairs);
        }
        let full_cfg = TrainConfig {
            estimator: EstimatorConfig::default(),
            ..cfg.clone()
        };
        let mesh = ds.load_mesh(args.obj_id)?;
        let full_model = ObjectModel::new(
            &mut worker.renderer,
            args.obj_id,
            &mesh,
            &full_cfg.estimator,
        )?;
        let bounds = ds.model(args.obj_id)?.bounds;
        let mut candidates: Vec<(String, TrialParams)> = Vec::new();
        for text in &args.rois {
            // As `estimate --roi` reads it (a roi.json, `mx,my,mz,md` or `demo-rigid`).
            let roi = text
                .parse::<crate::roi::RoiSpec>()?
                .resolve(&ds, args.obj_id, args.force_roi)?
                .map_or(RoiParams::WHOLE_BOX, |c| c.roi);
            candidates.push((
                text.chars().take(16).collect(),
                TrialParams {
                    roi,
                    mask_weights: None,
                },
            ));
        }
        // The generator's record of the rigid part, where the dataset has one.
        if let Ok((centre, half)) = crate::dataset::rigid_box(&ds.root, args.obj_id) {
            let roi = RoiParams::from_centre_diameter(&bounds, centre, 2.0 * half.length());
            candidates.push((
                "rigid box".into(),
                TrialParams {
                    roi,
                    mask_weights: None,
                },
            ));
        }
        candidates.push((
            "whole box".into(),
            TrialParams {
                roi: RoiParams::WHOLE_BOX,
                mask_weights: None,
            },
        ));
        let mut rank_rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(1));
        let wanted = args.rank_rois.max(2) + args.rois.len();
        while candidates.len() < wanted {
            let p = random_params(&mut rank_rng, false);
            candidates.push((format!("random {}", candidates.len()), p));
        }
        candidates.truncate(wanted);
        let mut rois = Vec::new();
        for (label, mut p) in candidates {
            if args.train_mask {
                p.mask_weights = Some(crate::roi::MaskWeights { w1: 0.0, w2: 0.0 });
            }
            let tv = train::evaluate(
                &mut worker.renderer,
                &worker.model,
                worker.articulated.as_mut(),
                &set,
                &p,
                &cfg,
            );
            let fv = if args.no_full {
                f64::NAN
            } else {
                train::evaluate(
                    &mut worker.renderer,
                    &full_model,
                    worker.articulated.as_mut(),
                    &set,
                    &p,
                    &full_cfg,
                )
                .consistency
                .value
            };
            if !args.json {
                println!(
                    "  {label:<16} m = ({:.2}, {:.2}, {:.2}, {:.2}): train {:.4}, full {:.4}",
                    p.roi.mx, p.roi.my, p.roi.mz, p.roi.md, tv.consistency.value, fv
                );
            }
            rois.push(RankedRoi {
                label,
                roi: p.roi,
                train_value: tv.consistency.value,
                full_value: fv,
            });
        }
        let tvs: Vec<f64> = rois.iter().map(|r| r.train_value).collect();
        let fvs: Vec<f64> = rois.iter().map(|r| r.full_value).collect();
        let argmin = |v: &[f64]| (0..v.len()).min_by(|&a, &b| v[a].total_cmp(&v[b]));
        Some(Ranking {
            pairs: set.pairs.len(),
            spearman: spearman(&tvs, &fvs),
            same_best: argmin(&tvs) == argmin(&fvs),
            rois,
        })
    } else {
        None
    };

    let report = Report {
        obj_id: args.obj_id,
        views: set.views.len(),
        pairs: set.pairs.len(),
        perception_s,
        measured_trials: ms.len(),
        ms_per_trial_mean: mean,
        ms_per_trial_median: median,
        ms_per_view: ms.iter().sum::<f64>() / views.max(1) as f64,
        cpu_ms_per_trial,
        trials: args.trials,
        minutes_for_trials: mean * args.trials as f64 / 60_000.0,
        ranking,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "object {}: {} views, {} pairs; perception (cache fill or load) {:.1} s",
        report.obj_id, report.views, report.pairs, report.perception_s
    );
    println!(
        "trial (cache warm, {} timed): {:.0} ms mean, {:.0} ms median, {:.0} ms per view",
        report.measured_trials,
        report.ms_per_trial_mean,
        report.ms_per_trial_median,
        report.ms_per_view
    );
    if let Some(cpu) = report.cpu_ms_per_trial {
        println!(
            "CPU time: {cpu:.0} ms per trial (all threads; {:.1} CPU-min for {} trials)",
            cpu * report.trials as f64 / 60_000.0,
            report.trials
        );
    }
    println!(
        "{} trials: {:.1} min (mean trial × trials; the sampler's own time is negligible)",
        report.trials, report.minutes_for_trials
    );
    if let Some(r) = &report.ranking {
        println!(
            "ranking of {} ROIs on {} pairs, train vs full estimator: Spearman {:.2}, same best: {}",
            r.rois.len(),
            r.pairs,
            r.spearman,
            r.same_best
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_is_one_for_the_same_order_and_minus_one_reversed() {
        let a = [0.1, 0.5, 0.3, 0.9];
        assert!((spearman(&a, &[1.0, 5.0, 3.0, 9.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[9.0, 1.0, 3.0, 0.0]) + 1.0).abs() < 1e-12);
        assert_eq!(ranks(&[2.0, 1.0, 2.0]), vec![1.5, 0.0, 1.5]);
    }
}
