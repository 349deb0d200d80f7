//! `partpose bench tpe`: our samplers on standard test functions, best value after 50/100/200
//! trials and the time per suggestion near the end; benches/tpe_vs_optuna.py runs Optuna on
//! the same functions and compares.
//!
//! With `--study DIR` it instead runs one worker of a journaled study (`Study`, the code
//! `partpose train` runs) on the test function, each trial taking at least `--sleep-ms`:
//! a cheap objective for running several worker processes on one study.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::optimize::{
    FrozenTrial, RandomSampler, Sampler, SamplerKind, SearchSpace, Study, TpeConfig, TpeSampler,
    TrialOutcome, TrialState,
};

/// Checkpoints (trial counts) at which the best value is reported.
const CHECKPOINTS: [usize; 3] = [50, 100, 200];
/// Suggestions timed at the end of each run (the mean is reported as "at N trials").
const TIMED_SUGGESTIONS: usize = 10;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Function {
    /// Σ x², x ∈ [−5.12, 5.12]; minimum 0.
    Sphere,
    /// Σ 100 (x₊ − x²)² + (1 − x)², x ∈ [−2.048, 2.048]; minimum 0.
    Rosenbrock,
    /// Σ (x⁴ − 16 x² + 5 x) / 2, x ∈ [−5, 5]; minimum −39.166… per dimension.
    Styblinski,
}

impl Function {
    /// The domain every coordinate of [0, 1] is mapped onto.
    pub fn bounds(self) -> (f64, f64) {
        match self {
            Function::Sphere => (-5.12, 5.12),
            Function::Rosenbrock => (-2.048, 2.048),
            Function::Styblinski => (-5.0, 5.0),
        }
    }

    /// The global minimum in `dim` dimensions (values are reported as regret above it).
    pub fn minimum(self, dim: usize) -> f64 {
        match self {
            Function::Sphere | Function::Rosenbrock => 0.0,
            Function::Styblinski => -39.166_165_703_771_42 * dim as f64,
        }
    }

    /// f at the unit-cube point `u`.
    pub fn eval(self, u: &[f64]) -> f64 {
        let (lo, hi) = self.bounds();
        let x: Vec<f64> = u.iter().map(|v| lo + (hi - lo) * v).collect();
        match self {
            Function::Sphere => x.iter().map(|v| v * v).sum(),
            Function::Rosenbrock => x
                .windows(2)
                .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
                .sum(),
            Function::Styblinski => x
                .iter()
                .map(|v| 0.5 * (v.powi(4) - 16.0 * v * v + 5.0 * v))
                .sum(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BenchSampler {
    Tpe,
    Random,
}

#[derive(clap::Args)]
pub struct TpeArgs {
    #[arg(long, value_enum, default_value_t = Function::Sphere)]
    pub function: Function,
    #[arg(long, default_value_t = 2)]
    pub dim: usize,
    /// Seeds 0..N, one run each.
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    #[arg(long, default_value_t = 200)]
    pub trials: usize,
    #[arg(long, value_enum, default_value_t = BenchSampler::Tpe)]
    pub sampler: BenchSampler,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Run one worker of the study in DIR (journal.jsonl, study `bench`, parameters x0…)
    /// until it holds --trials COMPLETE trials, every worker's; other processes may work on
    /// it at the same time.
    #[arg(long)]
    pub study: Option<PathBuf>,
    /// With --study: the least time a trial takes (ms), standing in for an expensive
    /// objective.
    #[arg(long, requires = "study", default_value_t = 0)]
    pub sleep_ms: u64,
    /// With --study: worker threads in this process.
    #[arg(long, requires = "study", default_value_t = 1)]
    pub jobs: usize,
    /// With --study: the sampler's seed.
    #[arg(long, requires = "study", default_value_t = 0)]
    pub seed: u64,
}

/// The study name `--study` uses.
pub const BENCH_STUDY: &str = "bench";

/// One worker of a journaled study on the test function (`--study`).
fn run_study(args: &TpeArgs, dir: &std::path::Path) -> anyhow::Result<()> {
    let space = SearchSpace::new((0..args.dim).map(|i| format!("x{i}")));
    let kind = match args.sampler {
        BenchSampler::Tpe => SamplerKind::Tpe,
        BenchSampler::Random => SamplerKind::Random,
    };
    let mut study = Study::open(dir, BENCH_STUDY, &space, kind, args.seed)?;
    // The first line names this worker, so that a script can find its trials and its lock.
    println!("worker {}", study.worker_prefix());
    let (function, sleep) = (args.function, Duration::from_millis(args.sleep_ms));
    let t0 = Instant::now();
    let mut ran = 0usize;
    study.optimize(
        args.trials,
        args.jobs,
        |p| {
            std::thread::sleep(sleep);
            let point: Vec<f64> = space.names.iter().map(|n| p[n]).collect();
            Ok(TrialOutcome {
                value: function.eval(&point),
                user_attrs: BTreeMap::new(),
            })
        },
        |f| ran += usize::from(f.trial.state == TrialState::Complete),
    )?;
    study.refresh()?;
    println!(
        "ran {ran} trials in {:.2} s; the study has {} COMPLETE of {} trials, best {:.6}",
        t0.elapsed().as_secs_f64(),
        study.completed(),
        study.trials().len(),
        study.best().and_then(|t| t.value).unwrap_or(f64::NAN)
    );
    Ok(())
}

#[derive(Serialize)]
struct Report {
    function: Function,
    dim: usize,
    sampler: BenchSampler,
    trials: usize,
    seeds: u64,
    /// Regret (best value − global minimum) after each checkpoint, one list per checkpoint,
    /// one entry per seed.
    checkpoints: Vec<usize>,
    best_regret: Vec<Vec<f64>>,
    mean: Vec<f64>,
    median: Vec<f64>,
    /// Mean µs (wall clock) of the last `timed_suggestions` suggestions of each run,
    /// averaged over seeds; and the same in this thread's CPU time (Linux only).
    us_per_suggestion: f64,
    cpu_us_per_suggestion: Option<f64>,
    timed_suggestions: usize,
    tpe: TpeConfig,
}

pub fn run(args: TpeArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.dim >= 2 && args.trials > 0,
        "--dim must be at least 2 (Rosenbrock) and --trials positive"
    );
    anyhow::ensure!(args.jobs > 0, "--jobs must be at least 1");
    if let Some(dir) = &args.study {
        return run_study(&args, dir);
    }
    let space = SearchSpace::new((0..args.dim).map(|i| format!("x{i}")));
    let checkpoints: Vec<usize> = CHECKPOINTS
        .iter()
        .copied()
        .filter(|&c| c <= args.trials)
        .chain((!CHECKPOINTS.contains(&args.trials)).then_some(args.trials))
        .collect();
    let mut best_regret = vec![Vec::new(); checkpoints.len()];
    let mut wall = Vec::new();
    let mut cpu = Vec::new();
    let tpe = TpeConfig::default();
    for seed in 0..args.seeds {
        let sampler: Box<dyn Sampler> = match args.sampler {
            BenchSampler::Tpe => Box::new(TpeSampler::new(tpe.clone(), seed)),
            BenchSampler::Random => Box::new(RandomSampler::new(seed)),
        };
        let (bests, timing) = run_one(sampler.as_ref(), &space, args.function, args.trials);
        for (slot, &c) in best_regret.iter_mut().zip(&checkpoints) {
            slot.push(bests[c - 1] - args.function.minimum(args.dim));
        }
        wall.push(timing.wall_us);
        cpu.extend(timing.cpu_us);
    }
    let report = Report {
        function: args.function,
        dim: args.dim,
        sampler: args.sampler,
        trials: args.trials,
        seeds: args.seeds,
        mean: best_regret.iter().map(|v| mean(v)).collect(),
        median: best_regret.iter().map(|v| median(v)).collect(),
        checkpoints,
        best_regret,
        us_per_suggestion: mean(&wall),
        cpu_us_per_suggestion: (!cpu.is_empty() && cpu.len() == wall.len()).then(|| mean(&cpu)),
        timed_suggestions: TIMED_SUGGESTIONS.min(args.trials),
        tpe,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{:?} {}-D, {:?}, {} seeds × {} trials: regret (best − minimum)",
            report.function, report.dim, report.sampler, report.seeds, report.trials
        );
        println!("{:>8} {:>12} {:>12}", "trials", "mean", "median");
        for (i, c) in report.checkpoints.iter().enumerate() {
            println!(
                "{:>8} {:>12.4} {:>12.4}",
                c, report.mean[i], report.median[i]
            );
        }
        println!(
            "{:.1} µs per suggestion, {} µs CPU (mean of the last {} of each run)",
            report.us_per_suggestion,
            report
                .cpu_us_per_suggestion
                .map_or("n/a".to_string(), |c| format!("{c:.1}")),
            report.timed_suggestions
        );
    }
    Ok(())
}

/// Timings of the last suggestions of one run (µs each).
struct Timing {
    wall_us: f64,
    cpu_us: Option<f64>,
}

/// This thread's CPU time in ns (`CLOCK_THREAD_CPUTIME_ID`, what Python's
/// `time.thread_time` reads). CPU time, unlike wall time, barely moves when other jobs
/// share the cores.
#[cfg(unix)]
fn thread_cpu_ns() -> Option<u64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec we own.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

#[cfg(not(unix))]
fn thread_cpu_ns() -> Option<u64> {
    None
}

/// Best value after each trial, and the timings of the last suggestions.
fn run_one(
    sampler: &dyn Sampler,
    space: &SearchSpace,
    function: Function,
    trials_n: usize,
) -> (Vec<f64>, Timing) {
    let mut trials: Vec<FrozenTrial> = Vec::with_capacity(trials_n);
    let mut bests = Vec::with_capacity(trials_n);
    let mut best = f64::INFINITY;
    let mut wall_us = 0.0;
    let timed_from = trials_n.saturating_sub(TIMED_SUGGESTIONS);
    let mut cpu_start = None;
    let mut cpu_ns = 0u64;
    for number in 0..trials_n {
        if number == timed_from {
            cpu_start = thread_cpu_ns();
        }
        let t0 = Instant::now();
        let params = sampler.sample(space, &trials, number);
        let us = t0.elapsed().as_secs_f64() * 1e6;
        if number >= timed_from {
            wall_us += us;
        }
        let point: Vec<f64> = space.names.iter().map(|n| params[n]).collect();
        let value = function.eval(&point);
        best = best.min(value);
        bests.push(best);
        trials.push(FrozenTrial {
            number,
            params,
            state: TrialState::Complete,
            value: Some(value),
            user_attrs: BTreeMap::new(),
            trial_id: number,
            datetime_start: None,
            datetime_complete: None,
        });
    }
    if let (Some(a), Some(b)) = (cpu_start, thread_cpu_ns()) {
        cpu_ns = b.saturating_sub(a);
    }
    let timed = (trials_n - timed_from).max(1) as f64;
    (
        bests,
        Timing {
            wall_us: wall_us / timed,
            cpu_us: cpu_start.map(|_| cpu_ns as f64 / 1e3 / timed),
        },
    )
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn test_functions_have_their_stated_minima() {
        let at = |f: Function, x: f64| {
            let (lo, hi) = f.bounds();
            (x - lo) / (hi - lo)
        };
        assert_eq!(Function::Sphere.eval(&[0.5, 0.5, 0.5]), 0.0);
        let r = Function::Rosenbrock.eval(&[at(Function::Rosenbrock, 1.0); 4]);
        assert!(r.abs() < 1e-20, "{r}");
        let s = Function::Styblinski.eval(&[at(Function::Styblinski, -2.903_534_027_771_178); 3]);
        assert!((s - Function::Styblinski.minimum(3)).abs() < 1e-9, "{s}");
    }
}
