//! The sampler interface and random search.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::space::{HIGH, LOW};
use super::{FrozenTrial, SearchSpace};

/// Proposes parameters from the frozen history (all trials so far, in number order, running
/// ones included so that a sampler can treat them as constant liars).
///
/// `number` is the number the new trial will get; samplers draw from [`trial_rng`] so that
/// a trial's proposal depends only on the seed, its number and the history, and a study that
/// was killed and resumed proposes what an uninterrupted run would have.
pub trait Sampler: Send + Sync {
    fn sample(
        &self,
        space: &SearchSpace,
        trials: &[FrozenTrial],
        number: usize,
    ) -> BTreeMap<String, f64>;

    fn name(&self) -> &'static str;
}

/// The RNG of trial `number`: one ChaCha8 stream per trial number, keyed by the seed.
pub fn trial_rng(seed: u64, number: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(number as u64);
    rng
}

/// Independent uniform draws in [0, 1) (Optuna's `RandomSampler` for a float distribution).
#[derive(Debug, Clone)]
pub struct RandomSampler {
    pub seed: u64,
}

impl RandomSampler {
    pub fn new(seed: u64) -> Self {
        Self { seed }
    }
}

/// Uniform draws for every parameter, in the space's order.
pub(crate) fn sample_uniform(space: &SearchSpace, rng: &mut ChaCha8Rng) -> BTreeMap<String, f64> {
    space
        .names
        .iter()
        .map(|n| (n.clone(), LOW + (HIGH - LOW) * rng.random::<f64>()))
        .collect()
}

impl Sampler for RandomSampler {
    fn sample(
        &self,
        space: &SearchSpace,
        _trials: &[FrozenTrial],
        number: usize,
    ) -> BTreeMap<String, f64> {
        sample_uniform(space, &mut trial_rng(self.seed, number))
    }

    fn name(&self) -> &'static str {
        "random"
    }
}

/// The values a [`PartialFixedSampler`] fixes for one trial (name → value), given the trials
/// so far and the trial's number; empty leaves the trial to the inner sampler.
pub type FixedValues = dyn Fn(&[FrozenTrial], usize) -> BTreeMap<String, f64> + Send + Sync;

/// Another sampler with some parameters fixed (the shape of Optuna's `PartialFixedSampler`),
/// where which parameters and which values may change from trial to trial. The inner sampler
/// is always asked first, so its draws (and its own seeded stream) stay what they would be;
/// then the fixed values replace its proposals for the parameters the space has.
pub struct PartialFixedSampler {
    pub inner: Box<dyn Sampler>,
    pub fixed: Box<FixedValues>,
}

impl Sampler for PartialFixedSampler {
    fn sample(
        &self,
        space: &SearchSpace,
        trials: &[FrozenTrial],
        number: usize,
    ) -> BTreeMap<String, f64> {
        let mut params = self.inner.sample(space, trials, number);
        for (name, value) in (self.fixed)(trials, number) {
            if let Some(p) = params.get_mut(&name) {
                *p = value;
            }
        }
        params
    }

    fn name(&self) -> &'static str {
        self.inner.name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_is_seeded_per_trial_and_in_range() {
        let space = SearchSpace::new(["a", "b", "c"]);
        let s = RandomSampler::new(4);
        let p3 = s.sample(&space, &[], 3);
        assert_eq!(p3, s.sample(&space, &[], 3));
        assert_ne!(p3, s.sample(&space, &[], 4));
        assert_ne!(p3, RandomSampler::new(5).sample(&space, &[], 3));
        assert_eq!(p3.len(), 3);
        assert!(p3.values().all(|v| (0.0..1.0).contains(v)));
    }
}
