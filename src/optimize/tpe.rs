//! The Tree-structured Parzen Estimator with Optuna 5's semantics and defaults.
//!
//! Per proposal: the COMPLETE/PRUNED history (plus RUNNING trials as constant liars) is split
//! into the best `gamma(n)` trials ("below") and the rest ("above"); each side becomes a
//! mixture of products of truncated normals on [0, 1] (one kernel per trial plus a wide prior
//! kernel), `n_ei_candidates` points are drawn from the "below" mixture and the one with the
//! largest `log l(x) − log g(x)` is proposed. Bandwidths follow Optuna's rules: each kernel's
//! sigma is the larger distance to its sorted neighbours (the domain ends count as neighbours,
//! except for the outermost kernels, which use their inner neighbour), clipped to
//! `[(high − low) / min(100, 1 + n_kernels), high − low]` (the "magic clip").
//!
//! Hand-written on purpose, not from a statistics crate: the truncated-normal mixture, the
//! bandwidth rules and the order of floating-point operations follow Optuna's code so that our
//! proposals match Optuna's on the same history (`benches/tpe_vs_optuna.py`, and the journal
//! interop tests), which a general-purpose KDE would not.

use std::collections::BTreeMap;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::sampler::{sample_uniform, trial_rng, Sampler};
use super::space::{HIGH, LOW};
use super::{FrozenTrial, SearchSpace, TrialState};

/// TPE settings; the defaults are Optuna 5's `TPESampler(multivariate=True)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TpeConfig {
    /// Random proposals until this many trials are COMPLETE or PRUNED.
    pub n_startup_trials: usize,
    /// Candidates drawn from l(x) per proposal.
    pub n_ei_candidates: usize,
    /// gamma(n) = min(ceil(gamma_fraction · n), gamma_max) trials form l(x).
    pub gamma_fraction: f64,
    pub gamma_max: usize,
    /// Weight of the prior kernel, before normalisation (observations weigh 1 or less).
    pub prior_weight: f64,
    /// Lower-bound the bandwidths by (high − low) / min(100, 1 + n_kernels).
    pub consider_magic_clip: bool,
    /// Let the outermost kernels use the domain ends as neighbours too.
    pub consider_endpoints: bool,
    /// Newest trials keep weight 1; older ones ramp down once there are more than this many.
    pub weights_flat: usize,
    /// Put RUNNING trials into g(x) so parallel workers do not propose the same point.
    pub constant_liar: bool,
}

impl Default for TpeConfig {
    fn default() -> Self {
        Self {
            n_startup_trials: 10,
            n_ei_candidates: 24,
            gamma_fraction: 0.1,
            gamma_max: 25,
            prior_weight: 1.0,
            consider_magic_clip: true,
            consider_endpoints: false,
            weights_flat: 25,
            constant_liar: true,
        }
    }
}

impl TpeConfig {
    /// Optuna's `default_gamma`.
    pub fn gamma(&self, n: usize) -> usize {
        ((self.gamma_fraction * n as f64).ceil() as usize).min(self.gamma_max)
    }

    /// Optuna's `default_weights`: flat for up to `weights_flat` trials, then a linear ramp
    /// from 1/n for the oldest, in trial-number order.
    pub fn weights(&self, n: usize) -> Vec<f64> {
        if n < self.weights_flat || n == 0 {
            return vec![1.0; n];
        }
        let ramp_len = n - self.weights_flat;
        let start = 1.0 / n as f64;
        let mut w: Vec<f64> = (0..ramp_len)
            .map(|i| {
                if ramp_len == 1 {
                    start
                } else {
                    start + (1.0 - start) * i as f64 / (ramp_len - 1) as f64
                }
            })
            .collect();
        w.extend(std::iter::repeat_n(1.0, self.weights_flat));
        w
    }
}

/// Multivariate TPE (Optuna 5 semantics; see the module docs).
#[derive(Debug, Clone)]
pub struct TpeSampler {
    pub config: TpeConfig,
    pub seed: u64,
}

impl TpeSampler {
    pub fn new(config: TpeConfig, seed: u64) -> Self {
        Self { config, seed }
    }
}

/// One side's mixture, stored dimension-major (`mus[d * n_kernels + k]`) so the density
/// loop runs over contiguous kernels; the last kernel is the prior.
#[derive(Debug, Clone)]
struct Parzen {
    dim: usize,
    n_kernels: usize,
    /// Normalised kernel weights.
    weights: Vec<f64>,
    mus: Vec<f64>,
    sigmas: Vec<f64>,
    inv_sigmas: Vec<f64>,
    /// ln of each kernel's mass on the domain (dimension-major, like `mus`).
    log_masses: Vec<f64>,
    /// Per kernel: ln w_k + Σ_d (−ln √(2π) − ln σ_kd − ln mass_kd); the log-density of a point
    /// under kernel k is this minus ½ Σ_d z_d².
    log_const: Vec<f64>,
}

impl Parzen {
    /// `columns[d][i]` is coordinate d of observation i (observations in trial-number order).
    fn new(columns: &[Vec<f64>], cfg: &TpeConfig) -> Self {
        let dim = columns.len();
        let n = columns.first().map_or(0, Vec::len);
        let mut weights = if n == 0 {
            vec![1.0]
        } else {
            let mut w = cfg.weights(n);
            w.push(cfg.prior_weight);
            w
        };
        let total: f64 = weights.iter().sum();
        for w in &mut weights {
            *w /= total;
        }
        let n_kernels = n + 1;
        let mut mus = Vec::with_capacity(n_kernels * dim);
        let mut sigmas = Vec::with_capacity(n_kernels * dim);
        for column in columns {
            mus.extend_from_slice(column);
            mus.push(0.5 * (LOW + HIGH));
            sigmas.extend(bandwidths(column, cfg));
            sigmas.push(HIGH - LOW);
        }
        let mut log_const: Vec<f64> = weights
            .iter()
            .map(|w| w.ln() - dim as f64 * LN_SQRT_2PI)
            .collect();
        // One log of the product of sigmas per kernel (σ ≥ 0.01: no underflow in any sane
        // dimension).
        let mut sigma_product = vec![1.0; n_kernels];
        let mut log_masses = Vec::with_capacity(n_kernels * dim);
        for d in 0..dim {
            let row = d * n_kernels;
            for k in 0..n_kernels {
                let (mu, sigma) = (mus[row + k], sigmas[row + k]);
                let log_mass = log_gauss_mass((LOW - mu) / sigma, (HIGH - mu) / sigma);
                log_const[k] -= log_mass;
                log_masses.push(log_mass);
                sigma_product[k] *= sigma;
            }
        }
        for (c, p) in log_const.iter_mut().zip(&sigma_product) {
            *c -= p.ln();
        }
        Self {
            dim,
            n_kernels,
            weights,
            inv_sigmas: sigmas.iter().map(|s| 1.0 / s).collect(),
            log_masses,
            mus,
            sigmas,
            log_const,
        }
    }

    /// What drawing from this mixture needs, computed once per proposal.
    fn sampler(&self) -> MixtureSampler<'_> {
        let mut acc = 0.0;
        let cumulative = self
            .weights
            .iter()
            .map(|w| {
                acc += w;
                acc
            })
            .collect();
        let tails = self
            .mus
            .iter()
            .zip(&self.sigmas)
            .map(|(&mu, &sigma)| (ndtr((LOW - mu) / sigma), ndtr(-(HIGH - mu) / sigma)))
            .collect();
        MixtureSampler {
            parzen: self,
            cumulative,
            tails,
        }
    }
    /// ln of the mixture density at x (logsumexp over kernels); `scratch` is reused.
    fn log_pdf(&self, x: &[f64], scratch: &mut Vec<f64>) -> f64 {
        let nk = self.n_kernels;
        scratch.clear();
        scratch.resize(nk, 0.0);
        for (d, &xd) in x.iter().enumerate().take(self.dim) {
            let mus = &self.mus[d * nk..(d + 1) * nk];
            let inv = &self.inv_sigmas[d * nk..(d + 1) * nk];
            for ((q, &mu), &iv) in scratch.iter_mut().zip(mus).zip(inv) {
                let z = (xd - mu) * iv;
                *q += z * z;
            }
        }
        let mut max = f64::NEG_INFINITY;
        for (q, &c) in scratch.iter_mut().zip(&self.log_const) {
            *q = c - 0.5 * *q;
            max = max.max(*q);
        }
        if max == f64::NEG_INFINITY {
            return max;
        }
        // Kernels more than LOGSUMEXP_CUTOFF below the largest add under e^-40 ≈ 4e-18 each
        // to a sum that is at least 1: skipping their exp changes nothing in f64 and most
        // kernels are that far from any one point.
        let sum: f64 = scratch
            .iter()
            .filter(|&&l| l > max - LOGSUMEXP_CUTOFF)
            .map(|l| (l - max).exp())
            .sum();
        max + sum.ln()
    }
}

/// Draws from a [`Parzen`] mixture: a kernel by weight, then each coordinate from its
/// truncated normal by inverting the CDF.
struct MixtureSampler<'a> {
    parzen: &'a Parzen,
    cumulative: Vec<f64>,
    /// Per kernel and dimension (layout of `mus`): Φ(a) and Φ(−b), the mass left of and right
    /// of the domain.
    tails: Vec<(f64, f64)>,
}

impl MixtureSampler<'_> {
    fn sample(&self, rng: &mut ChaCha8Rng, out: &mut [f64]) {
        let p = self.parzen;
        let u: f64 = rng.random();
        let k = self
            .cumulative
            .partition_point(|&c| c <= u)
            .min(p.n_kernels - 1);
        for (d, o) in out.iter_mut().enumerate() {
            let i = d * p.n_kernels + k;
            let (mu, sigma) = (p.mus[i], p.sigmas[i]);
            let q: f64 = rng.random();
            let a = (LOW - mu) / sigma;
            let b = (HIGH - mu) / sigma;
            let (lower_tail, upper_tail) = self.tails[i];
            let x = truncnorm_ppf_with(q, a, b, p.log_masses[i], lower_tail, upper_tail);
            *o = (x * sigma + mu).clamp(LOW, HIGH);
        }
    }
}

/// See [`Parzen::log_pdf`].
const LOGSUMEXP_CUTOFF: f64 = 40.0;

/// Optuna's bandwidth rule for one dimension (see the module docs); `mus` in trial order.
fn bandwidths(mus: &[f64], cfg: &TpeConfig) -> Vec<f64> {
    let n = mus.len();
    if n == 0 {
        return Vec::new();
    }
    // (value, index) pairs sorted by value: the neighbours of each kernel.
    let mut sorted: Vec<(f64, u32)> = mus.iter().zip(0u32..).map(|(&m, i)| (m, i)).collect();
    sorted.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
    let at = |r: usize| -> f64 {
        // Rank r among LOW, the sorted values, HIGH.
        if r == 0 {
            LOW
        } else if r > n {
            HIGH
        } else {
            sorted[r - 1].0
        }
    };
    let max_sigma = HIGH - LOW;
    let min_sigma = if cfg.consider_magic_clip {
        // +1 kernel for the prior.
        (HIGH - LOW) / (1.0 + (n + 1) as f64).min(100.0)
    } else {
        MIN_SIGMA_NO_CLIP
    };
    let trim_ends = !cfg.consider_endpoints && n >= 2;
    let mut sigmas = vec![0.0; n];
    for r in 1..=n {
        let (left, mid, right) = (at(r - 1), at(r), at(r + 1));
        let sigma = if trim_ends && r == 1 {
            right - mid
        } else if trim_ends && r == n {
            mid - left
        } else {
            (mid - left).max(right - mid)
        };
        sigmas[sorted[r - 1].1 as usize] = sigma.clamp(min_sigma, max_sigma);
    }
    sigmas
}

/// Optuna's EPS floor for bandwidths without the magic clip.
const MIN_SIGMA_NO_CLIP: f64 = 1e-12;

impl Sampler for TpeSampler {
    fn sample(
        &self,
        space: &SearchSpace,
        trials: &[FrozenTrial],
        number: usize,
    ) -> BTreeMap<String, f64> {
        let mut rng = trial_rng(self.seed, number);
        let cfg = &self.config;
        let finished = trials
            .iter()
            .filter(|t| matches!(t.state, TrialState::Complete | TrialState::Pruned))
            .count();
        if finished < cfg.n_startup_trials {
            return sample_uniform(space, &mut rng);
        }
        let point = propose(space, trials, number, cfg, &mut rng);
        space.names.iter().cloned().zip(point).collect()
    }

    fn name(&self) -> &'static str {
        "tpe"
    }
}

/// The split into l(x) and g(x) trials and the EI maximisation over the candidates.
fn propose(
    space: &SearchSpace,
    trials: &[FrozenTrial],
    number: usize,
    cfg: &TpeConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let dim = space.dim();
    // The names in key order with their dimension, to read a trial's params by walking its
    // (sorted) map instead of looking each name up.
    let mut by_name: Vec<(&str, usize)> = space
        .names
        .iter()
        .enumerate()
        .map(|(d, n)| (n.as_str(), d))
        .collect();
    by_name.sort_unstable();
    let columns = |ts: &[&FrozenTrial]| -> Vec<Vec<f64>> {
        let mut cols = vec![Vec::with_capacity(ts.len()); dim];
        let mut point = vec![0.0; dim];
        for t in ts {
            let walked = t.params.len() == dim
                && t.params.iter().zip(&by_name).all(|((k, &v), &(n, d))| {
                    point[d] = v;
                    k == n
                });
            // Trials with other params (an Optuna study with extra ones): look names up;
            // trials missing one of ours are left out, as Optuna does.
            let ok = walked
                || by_name.iter().all(|&(n, d)| match t.params.get(n) {
                    Some(&v) => {
                        point[d] = v;
                        true
                    }
                    None => false,
                });
            if ok {
                for (c, &v) in cols.iter_mut().zip(&point) {
                    c.push(v);
                }
            }
        }
        cols
    };
    // Positions (in `trials`, which is in number order) of the trials TPE looks at.
    let (mut complete, mut pruned, mut considered) = (Vec::new(), Vec::new(), Vec::new());
    for (i, t) in trials
        .iter()
        .enumerate()
        .filter(|(_, t)| t.number != number)
    {
        match t.state {
            TrialState::Complete if t.value.is_some_and(f64::is_finite) => complete.push(i),
            TrialState::Pruned => pruned.push(i),
            TrialState::Running if cfg.constant_liar => {}
            _ => continue,
        }
        considered.push(i);
    }
    // Running trials do not count towards gamma (optuna#4073).
    let n_below = cfg.gamma(complete.len() + pruned.len());
    let n_below_complete = n_below.min(complete.len());
    // The best n_below_complete by value, ties to the lower number (as Python's stable
    // `sorted` does); only the set matters, so a selection suffices.
    if n_below_complete > 0 && n_below_complete < complete.len() {
        let value = |i: usize| trials[i].value.unwrap_or(f64::INFINITY);
        complete.select_nth_unstable_by(n_below_complete - 1, |&i, &j| {
            value(i).total_cmp(&value(j)).then(i.cmp(&j))
        });
    }
    let mut is_below = vec![false; trials.len()];
    for &i in &complete[..n_below_complete] {
        is_below[i] = true;
    }
    // Our pruned trials carry no intermediate values, so Optuna ranks them all equal and
    // the earliest fill the rest of l(x).
    let n_below_pruned = (n_below - n_below_complete).min(pruned.len());
    for &i in &pruned[..n_below_pruned] {
        is_below[i] = true;
    }
    // Both sides in trial-number order (the order the weights ramp over).
    let (below, above): (Vec<&FrozenTrial>, Vec<&FrozenTrial>) = considered
        .iter()
        .map(|&i| (&trials[i], is_below[i]))
        .fold((Vec::new(), Vec::new()), |(mut b, mut a), (t, low)| {
            if low {
                b.push(t);
            } else {
                a.push(t);
            }
            (b, a)
        });
    let l = Parzen::new(&columns(&below), cfg);
    let g = Parzen::new(&columns(&above), cfg);

    let mut best = vec![0.5; dim];
    let mut best_score = f64::NEG_INFINITY;
    let mut candidate = vec![0.0; dim];
    let mut scratch = Vec::with_capacity(l.n_kernels.max(g.n_kernels));
    let draw = l.sampler();
    for i in 0..cfg.n_ei_candidates.max(1) {
        draw.sample(rng, &mut candidate);
        let score = l.log_pdf(&candidate, &mut scratch) - g.log_pdf(&candidate, &mut scratch);
        // First maximum wins, as np.argmax; a NaN score never wins.
        if i == 0 || score > best_score {
            best_score = if score.is_nan() {
                f64::NEG_INFINITY
            } else {
                score
            };
            best.copy_from_slice(&candidate);
        }
    }
    best
}

// ---- Truncated-normal numerics (log-space, after SciPy's and Optuna's formulations) ----

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
/// Below this, ln Φ(a) uses the asymptotic series (Φ underflows the direct form's accuracy).
const LOG_NDTR_SERIES_BELOW: f64 = -20.0;
/// Above this, ln Φ(a) ≈ −Φ(−a) (ln(1 − ε) ≈ −ε).
const LOG_NDTR_TAIL_ABOVE: f64 = 6.0;

/// Φ(a), the standard normal CDF, accurate in both tails.
fn ndtr(a: f64) -> f64 {
    let x = a * std::f64::consts::FRAC_1_SQRT_2;
    if x < -std::f64::consts::FRAC_1_SQRT_2 {
        0.5 * libm::erfc(-x)
    } else if x < std::f64::consts::FRAC_1_SQRT_2 {
        0.5 + 0.5 * libm::erf(x)
    } else {
        1.0 - 0.5 * libm::erfc(x)
    }
}

/// ln Φ(a).
fn log_ndtr(a: f64) -> f64 {
    if a > LOG_NDTR_TAIL_ABOVE {
        return -ndtr(-a);
    }
    if a > LOG_NDTR_SERIES_BELOW {
        return ndtr(a).ln();
    }
    // ln Φ(a) = −a²/2 − ln(−a) − ln √(2π) + ln(1 − 1/a² + 3/a⁴ − …).
    let log_lhs = -0.5 * a * a - (-a).ln() - LN_SQRT_2PI;
    let denom_cons = 1.0 / (a * a);
    let (mut last, mut rhs, mut numerator, mut denom, mut sign): (f64, f64, f64, f64, f64) =
        (0.0, 1.0, 1.0, 1.0, 1.0);
    let mut i = 0.0;
    while (last - rhs).abs() > f64::EPSILON {
        i += 1.0;
        last = rhs;
        sign = -sign;
        denom *= denom_cons;
        numerator *= 2.0 * i - 1.0;
        rhs += sign * numerator * denom;
    }
    log_lhs + rhs.ln()
}

/// ln(e^p − e^q) for p ≥ q.
fn log_diff(p: f64, q: f64) -> f64 {
    p + (-(q - p).exp()).ln_1p()
}

/// ln(e^p + e^q).
fn log_sum(p: f64, q: f64) -> f64 {
    let m = p.max(q);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + ((p - m).exp() + (q - m).exp()).ln()
}

/// ln ∫_a^b φ: the standard normal mass of [a, b], computed in the left tail for accuracy.
fn log_gauss_mass(a: f64, b: f64) -> f64 {
    if b <= 0.0 {
        log_diff(log_ndtr(b), log_ndtr(a))
    } else if a > 0.0 {
        log_diff(log_ndtr(-a), log_ndtr(-b))
    } else if a < -FULL_MASS_Z && b > FULL_MASS_Z {
        // Both tails hold under 1e-16 together: the mass is 1 to f64 precision.
        0.0
    } else {
        (-ndtr(a) - ndtr(-b)).ln_1p()
    }
}

/// Φ(−8.3) ≈ 5e-17 (see [`log_gauss_mass`]).
const FULL_MASS_Z: f64 = 8.3;

const NEWTON_RTOL: f64 = 1e-8;
const NEWTON_ATOL: f64 = 1e-12;

/// x with ln Φ(x) = y (y ≤ 0), by Newton's method from a tail or logistic first guess.
fn ndtri_exp(y: f64) -> f64 {
    // Near y = 0 solve for −x in the other tail, where the iteration is well conditioned.
    let flipped = y > -1e-2;
    let z = if flipped { (-y.exp_m1()).ln() } else { y };
    let mut x = if z < -5.0 {
        -(-2.0 * (z + LN_SQRT_2PI)).sqrt()
    } else {
        -(3f64.sqrt() / std::f64::consts::PI) * (-z).exp_m1().ln()
    };
    for _ in 0..100 {
        let log_ndtr_x = log_ndtr(x);
        let log_pdf_x = -0.5 * x * x - LN_SQRT_2PI;
        let dx = (log_ndtr_x - z) * (log_ndtr_x - log_pdf_x).exp();
        x -= dx;
        // Optuna's relative tolerance, plus an absolute one for roots near 0 (the median of
        // a kernel), where a relative test never passes and Newton would run all 100 steps.
        if !dx.is_finite() || dx.abs() < NEWTON_RTOL * x.abs() || dx.abs() < NEWTON_ATOL {
            break;
        }
    }
    if flipped {
        -x
    } else {
        x
    }
}

/// The q-quantile of the standard normal truncated to [a, b].
///
/// Solves Φ(x) = Φ(a) + q·mass on the lower side or 1 − Φ(x) = Φ(−b) + (1 − q)·mass on the
/// upper side, whichever target is smaller: both are sums of non-negative terms (no
/// cancellation) and [`ndtri`] is accurate for them. Targets below [`TINY_PROBABILITY`]
/// (kernels far outside the domain, which ours never have) take Optuna's log-space Newton.
#[cfg(test)]
fn truncnorm_ppf(q: f64, a: f64, b: f64) -> f64 {
    truncnorm_ppf_with(q, a, b, log_gauss_mass(a, b), ndtr(a), ndtr(-b))
}

/// The q-quantile of the standard normal truncated to [a, b], given ln mass(a, b), Φ(a)
/// and Φ(−b) (see `truncnorm_ppf`).
fn truncnorm_ppf_with(
    q: f64,
    a: f64,
    b: f64,
    log_mass: f64,
    lower_tail: f64,
    upper_tail: f64,
) -> f64 {
    if q <= 0.0 {
        return a;
    }
    if q >= 1.0 {
        return b;
    }
    let mass = log_mass.exp();
    let lower = lower_tail + q * mass;
    let upper = upper_tail + (1.0 - q) * mass;
    let x = if lower.min(upper) >= TINY_PROBABILITY {
        if lower <= upper {
            ndtri(lower)
        } else {
            -ndtri(upper)
        }
    } else if a < 0.0 {
        ndtri_exp(log_sum(log_ndtr(a), q.ln() + log_mass))
    } else {
        -ndtri_exp(log_sum(log_ndtr(-b), (-q).ln_1p() + log_mass))
    };
    x.clamp(a, b)
}

/// Below this a probability goes to the log-space path of [`truncnorm_ppf`].
const TINY_PROBABILITY: f64 = 1e-300;

/// Φ⁻¹(p) for 0 < p ≤ ½: Acklam's rational approximation (relative error < 1.2e-9), then
/// one Halley step on Φ, which brings it to the accuracy of erfc.
fn ndtri(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_671_054_254_796,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_TAIL: f64 = 0.02425;
    let x = if p < P_TAIL {
        let t = (-2.0 * p.ln()).sqrt();
        (((((C[0] * t + C[1]) * t + C[2]) * t + C[3]) * t + C[4]) * t + C[5])
            / ((((D[0] * t + D[1]) * t + D[2]) * t + D[3]) * t + 1.0)
    } else {
        let t = p - 0.5;
        let r = t * t;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * t
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    };
    let e = ndtr(x) - p;
    let u = e * SQRT_2PI * (0.5 * x * x).exp();
    x - u / (1.0 + 0.5 * x * u)
}

const SQRT_2PI: f64 = 2.506_628_274_631_000_5;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::RandomSampler;

    #[test]
    fn gamma_and_weights_are_optunas() {
        let c = TpeConfig::default();
        assert_eq!(
            [0, 1, 10, 11, 99, 250, 1000].map(|n| c.gamma(n)),
            [0, 1, 1, 2, 10, 25, 25]
        );
        assert_eq!(c.weights(3), vec![1.0; 3]);
        let w = c.weights(30);
        assert_eq!(w.len(), 30);
        // np.linspace(1/30, 1, 5) then 25 ones.
        assert!((w[0] - 1.0 / 30.0).abs() < 1e-15);
        assert!((w[2] - (1.0 / 30.0 + 0.5 * (1.0 - 1.0 / 30.0))).abs() < 1e-15);
        assert_eq!(w[4], 1.0);
        assert!(w[5..].iter().all(|&x| x == 1.0));
        assert_eq!(c.weights(26), [vec![1.0 / 26.0], vec![1.0; 25]].concat());
    }

    #[test]
    fn bandwidths_follow_optuna() {
        let c = TpeConfig::default();
        // Sorted: 0.1, 0.2, 0.6 with endpoints 0 and 1; n_kernels = 4 → min sigma 1/5.
        let s = bandwidths(&[0.6, 0.1, 0.2], &c);
        // 0.6: its inner neighbour 0.2 → 0.4; 0.1: inner neighbour → 0.1 → clipped to 0.2;
        // 0.2: max(0.1, 0.4) = 0.4.
        assert_eq!(s.len(), 3);
        assert!((s[0] - 0.4).abs() < 1e-12, "{s:?}");
        assert!((s[1] - 0.2).abs() < 1e-12, "{s:?}");
        assert!((s[2] - 0.4).abs() < 1e-12, "{s:?}");
        // One observation: both domain ends count; max(0.3, 0.7).
        assert!((bandwidths(&[0.3], &c)[0] - 0.7).abs() < 1e-12);
    }

    #[test]
    fn normal_numerics_match_reference_values() {
        // Φ and ln Φ against Optuna's `_truncnorm` (numbers printed by optuna 5.1).
        assert!((ndtr(1.0) - 0.841_344_746_068_542_9).abs() < 1e-15);
        assert!((log_ndtr(-10.0) - (-53.231_285_150_512_46)).abs() < 1e-9);
        assert!((log_ndtr(-30.0) - (-454.321_243_956_343_15)).abs() < 1e-8);
        assert!((log_ndtr(8.0) - (-6.220_960_574_271_819e-16)).abs() < 1e-25);
        // Optuna's ppf at three (q, a, b) and its logpdf.
        assert!((truncnorm_ppf(0.3, -50.0, 0.5) - (-0.815_340_422_334_235_1)).abs() < 1e-9);
        assert!((truncnorm_ppf(1e-6, 30.0, 60.0) - 30.000_000_033_296_438).abs() < 1e-9);
        assert!((truncnorm_ppf(0.9, -0.2, 99.0) - 1.572_425_337_745_191_8).abs() < 1e-9);
        let z = (0.3 - 0.1) / 0.4;
        let logpdf = -0.5 * z * z - LN_SQRT_2PI - log_gauss_mass(-2.0, 1.5) - 0.4f64.ln();
        assert!((logpdf - (-0.033_823_450_596_527_69)).abs() < 1e-12);
        // Mass of [-1, 1] is 0.682689492137086.
        assert!((log_gauss_mass(-1.0, 1.0).exp() - 0.682_689_492_137_086).abs() < 1e-14);
        // Far right tail stays finite and accurate: mass of [40, 41] ≈ φ-tail.
        let m = log_gauss_mass(40.0, 41.0);
        assert!((m - log_ndtr(-40.0)).abs() < 1e-6, "{m}");
        // ppf inverts the truncated cdf, including far tails.
        for &(a, b) in &[
            (-1.0, 1.0),
            (-50.0, 0.5),
            (30.0, 60.0),
            (-0.2, 99.0),
            (40.0, 41.0),
        ] {
            for &q in &[1e-6, 0.1, 0.5, 0.9, 1.0 - 1e-9] {
                let x = truncnorm_ppf(q, a, b);
                assert!(x >= a - 1e-9 && x <= b + 1e-9, "{a} {b} {q} {x}");
                let cdf = (log_gauss_mass(a, x) - log_gauss_mass(a, b)).exp();
                assert!((cdf - q).abs() < 1e-6 * q.max(1e-3), "{a} {b} {q}: {cdf}");
            }
        }
    }

    #[test]
    fn ndtri_inverts_ndtr_to_full_precision() {
        for &p in &[
            1e-300, 1e-100, 1e-20, 1e-5, 0.01, 0.024, 0.025, 0.1, 0.3, 0.4999, 0.5,
        ] {
            let x = ndtri(p);
            let back = ndtr(x);
            // Φ's relative condition number grows like x², so allow that many ulps.
            assert!(
                ((back - p) / p).abs() < 1e-13 * (1.0 + x * x),
                "{p}: {x} → {back}"
            );
        }
        assert_eq!(ndtri(0.5), 0.0);
    }

    #[test]
    fn parzen_density_integrates_to_one_on_the_unit_square() {
        // Points (0.1, 0.9), (0.5, 0.5), (0.95, 0.2), as columns.
        let columns = vec![vec![0.1, 0.5, 0.95], vec![0.9, 0.5, 0.2]];
        let p = Parzen::new(&columns, &TpeConfig::default());
        let n = 200;
        let mut total = 0.0;
        let mut scratch = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let x = [(i as f64 + 0.5) / n as f64, (j as f64 + 0.5) / n as f64];
                total += p.log_pdf(&x, &mut scratch).exp();
            }
        }
        total /= (n * n) as f64;
        assert!((total - 1.0).abs() < 2e-3, "{total}");
    }

    fn run(sampler: &dyn Sampler, space: &SearchSpace, trials_n: usize) -> f64 {
        let mut trials: Vec<FrozenTrial> = Vec::new();
        for number in 0..trials_n {
            let params = sampler.sample(space, &trials, number);
            let value: f64 = params.values().map(|x| (x - 0.3) * (x - 0.3)).sum();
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
        trials
            .iter()
            .filter_map(|t| t.value)
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn tpe_beats_random_on_a_sphere() {
        let space = SearchSpace::new(["a", "b", "c", "d"]);
        let (mut tpe_wins, mut tpe_sum, mut rnd_sum) = (0, 0.0, 0.0);
        for seed in 0..10 {
            let t = run(&TpeSampler::new(TpeConfig::default(), seed), &space, 100);
            let r = run(&RandomSampler::new(seed), &space, 100);
            tpe_wins += usize::from(t < r);
            tpe_sum += t;
            rnd_sum += r;
        }
        // Random search over 100 points in 4-D reaches ~0.02 on average; TPE an order less.
        assert!(tpe_wins >= 9, "TPE won {tpe_wins}/10");
        assert!(tpe_sum < 0.3 * rnd_sum, "tpe {tpe_sum} random {rnd_sum}");
    }

    #[test]
    fn tpe_is_deterministic_by_seed_and_stays_in_the_box() {
        let space = SearchSpace::new(["x", "y"]);
        let s = TpeSampler::new(TpeConfig::default(), 11);
        let mut trials = Vec::new();
        for number in 0..30 {
            let p = s.sample(&space, &trials, number);
            assert!(p.values().all(|v| (0.0..=1.0).contains(v)));
            trials.push(FrozenTrial {
                number,
                value: Some(p["x"] + p["y"]),
                params: p,
                state: TrialState::Complete,
                user_attrs: BTreeMap::new(),
                trial_id: number,
                datetime_start: None,
                datetime_complete: None,
            });
        }
        let again = s.sample(&space, &trials, 30);
        assert_eq!(again, s.sample(&space, &trials, 30));
        assert_ne!(
            again,
            TpeSampler::new(TpeConfig::default(), 12).sample(&space, &trials, 30)
        );
    }

    #[test]
    fn constant_liar_steers_away_from_running_trials() {
        let space = SearchSpace::new(["x"]);
        let s = TpeSampler::new(TpeConfig::default(), 3);
        let mut trials: Vec<FrozenTrial> = (0..20)
            .map(|number| {
                let x = number as f64 / 19.0;
                FrozenTrial {
                    number,
                    params: BTreeMap::from([("x".to_string(), x)]),
                    state: TrialState::Complete,
                    value: Some((x - 0.5).abs()),
                    user_attrs: BTreeMap::new(),
                    trial_id: number,
                    datetime_start: None,
                    datetime_complete: None,
                }
            })
            .collect();
        let free = s.sample(&space, &trials, 20)["x"];
        assert!((free - 0.5).abs() < 0.1, "{free}");
        // Many running trials at the optimum make g(x) large there.
        for number in 20..40 {
            trials.push(FrozenTrial {
                number,
                params: BTreeMap::from([("x".to_string(), 0.5)]),
                state: TrialState::Running,
                value: None,
                user_attrs: BTreeMap::new(),
                trial_id: number,
                datetime_start: None,
                datetime_complete: None,
            });
        }
        let liar = s.sample(&space, &trials, 40)["x"];
        assert!((liar - 0.5).abs() > (free - 0.5).abs(), "{liar} vs {free}");
    }
}
