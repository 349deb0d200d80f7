//! Keypoint-anchored proposals: which trials are centred where the reference keypoint lies
//! on the model, or where the best trial puts it.

use super::{KeypointOnModel, ATTR_ANCHOR_IN_BOX};
use crate::optimize::{best_of, trial_rng, FrozenTrial, PartialFixedSampler, Sampler};
use rand::Rng;
use std::collections::BTreeMap;

/// Keypoint-anchored proposals, fixed over another sampler's ([`AnchorProposals::around`]).
///
/// Hypotheses put the ROI centre at the keypoint region's p, so the ROI is only consistent
/// across views when its centre lies where p lies on the model. That is a small target in the
/// 4-D box (on the demo pouches, TPE's 200 trials never hit the cap and settled on
/// whole-object ROIs). Every trial records where its estimates put p in the model's box
/// ([`ATTR_ANCHOR_IN_BOX`], a median over views); from trial `after` on, every `every`-th
/// trial is centred there for the best trial so far, with a uniform diameter, and the inner
/// sampler proposes all others (and the mask weights). No labels are used: the estimates of
/// the best ROI so far locate the keypoint on the model, and TPE learns from the result.
#[derive(Debug, Clone, Copy)]
pub struct AnchorProposals {
    pub seed: u64,
    pub every: usize,
    pub after: usize,
    /// The reference keypoint's place on the model ([`keypoint_on_model`]): every other
    /// anchored trial is centred there.
    pub keypoint: Option<KeypointOnModel>,
}

impl AnchorProposals {
    /// The centre of trial `number` for diameter `md`, when it is an anchored trial:
    /// alternately the keypoint's place on the model (moved in along the matched view's ray by
    /// a uniform fraction `u` of `md · inward_box`) and the best trial's p, each standing in
    /// for the other when missing.
    fn anchor(&self, trials: &[FrozenTrial], number: usize, md: f64, u: f64) -> Option<[f64; 3]> {
        if self.every == 0
            || number < self.after
            || !(number - self.after).is_multiple_of(self.every)
        {
            return None;
        }
        let from_best = || {
            let a = best_of(trials)?
                .user_attrs
                .get(ATTR_ANCHOR_IN_BOX)?
                .as_array()?;
            let v: Vec<f64> = a.iter().filter_map(|x| x.as_f64()).collect();
            match v[..] {
                [x, y, z] => {
                    for (field, c) in ["mx", "my", "mz"].into_iter().zip(&v) {
                        crate::roi::unit_value(field, *c).ok()?;
                    }
                    Some([x, y, z])
                }
                _ => None,
            }
        };
        let from_keypoint = || {
            self.keypoint.map(|k| {
                let mut c = k.in_box;
                for (c, d) in c.iter_mut().zip(k.inward_box) {
                    *c = (*c + u * md * d).clamp(0.0, 1.0);
                }
                c
            })
        };
        if ((number - self.after) / self.every).is_multiple_of(2) {
            from_keypoint().or_else(from_best)
        } else {
            from_best().or_else(from_keypoint)
        }
    }

    /// What trial `number` fixes: the ROI's centre and a uniform diameter on an anchored
    /// trial, nothing on the others.
    pub fn values(&self, trials: &[FrozenTrial], number: usize) -> BTreeMap<String, f64> {
        // Its own stream, so that the inner sampler's draws stay what they would be.
        let mut rng = trial_rng(self.seed ^ 0x616e_6368_6f72, number);
        let (md, u) = (rng.random::<f64>(), rng.random::<f64>());
        match self.anchor(trials, number, md, u) {
            Some([x, y, z]) => [("mx", x), ("my", y), ("mz", z), ("md", md)]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
            None => BTreeMap::new(),
        }
    }

    /// `inner` with these proposals fixed on the anchored trials.
    pub fn around(self, inner: Box<dyn Sampler>) -> PartialFixedSampler {
        PartialFixedSampler {
            inner,
            fixed: Box::new(move |trials, number| self.values(trials, number)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::{SearchSpace, TrialState};
    use glam::Vec3;

    fn trial(number: usize, value: f64, anchor: Option<[f64; 3]>) -> FrozenTrial {
        let params = [("mx", 0.1), ("my", 0.2), ("mz", 0.3), ("md", 0.9)]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        let mut user_attrs = BTreeMap::new();
        if let Some(a) = anchor {
            user_attrs.insert(ATTR_ANCHOR_IN_BOX.to_string(), serde_json::json!(a));
        }
        FrozenTrial {
            number,
            params,
            state: TrialState::Complete,
            value: Some(value),
            user_attrs,
            trial_id: number,
            datetime_start: None,
            datetime_complete: None,
        }
    }

    #[test]
    fn anchored_trials_centre_on_the_best_trials_keypoint_location() {
        let space = SearchSpace::new(super::super::param_names(true));
        let proposals = AnchorProposals {
            seed: 3,
            every: 5,
            after: 10,
            keypoint: None,
        };
        let anchored = proposals.around(Box::new(crate::optimize::RandomSampler::new(3)));
        let inner = crate::optimize::RandomSampler::new(3);
        // Trial 4 is the best; its estimates put p at (0.45, 0.85, 0.6) in the box.
        let mut trials: Vec<FrozenTrial> = (0..12)
            .map(|n| trial(n, 0.3 + n as f64 * 0.01, Some([0.9, 0.9, 0.9])))
            .collect();
        trials[4] = trial(4, 0.05, Some([0.45, 0.85, 0.6]));
        for number in [10, 15, 40] {
            let p = anchored.sample(&space, &trials, number);
            let free = inner.sample(&space, &trials, number);
            assert_eq!(
                (p["mx"], p["my"], p["mz"]),
                (0.45, 0.85, 0.6),
                "trial {number}"
            );
            assert!((0.0..1.0).contains(&p["md"]) && p["md"] != free["md"]);
            // The mask weights stay the inner sampler's.
            assert_eq!((p["w1"], p["w2"]), (free["w1"], free["w2"]));
            assert_eq!(p, anchored.sample(&space, &trials, number), "seeded");
        }
        // Start-up trials, the trials between anchors, and a best trial without a location
        // are the inner sampler's.
        for number in [0, 9, 11, 14] {
            assert_eq!(
                anchored.sample(&space, &trials, number),
                inner.sample(&space, &trials, number)
            );
        }
        trials[4] = trial(4, 0.05, None);
        assert_eq!(
            anchored.sample(&space, &trials, 15),
            inner.sample(&space, &trials, 15)
        );
        // With the keypoint's place known, anchored trials alternate between it (moved in
        // along its view ray by at most the ROI's radius) and the best trial's p.
        trials[4] = trial(4, 0.05, Some([0.45, 0.85, 0.6]));
        let keypoint = KeypointOnModel {
            point: Vec3::ZERO,
            in_box: [0.2, 0.3, 1.0],
            inward_box: [0.0, 0.0, -0.5],
            similarity: 0.9,
            view: 0,
        };
        let both = AnchorProposals {
            keypoint: Some(keypoint),
            ..proposals
        }
        .around(Box::new(crate::optimize::RandomSampler::new(3)));
        for number in [10, 20, 30] {
            let p = both.sample(&space, &trials, number);
            assert_eq!((p["mx"], p["my"]), (0.2, 0.3), "trial {number}");
            assert!(p["mz"] <= 1.0 && p["mz"] >= 1.0 - 0.5 * p["md"], "{p:?}");
        }
        let p = both.sample(&space, &trials, 15);
        assert_eq!((p["mx"], p["my"], p["mz"]), (0.45, 0.85, 0.6));
        trials[4] = trial(4, 0.05, None);
        let p = both.sample(&space, &trials, 15);
        assert_eq!((p["mx"], p["my"]), (0.2, 0.3), "the keypoint stands in");
        let off = AnchorProposals {
            every: 0,
            keypoint: Some(keypoint),
            ..proposals
        }
        .around(Box::new(crate::optimize::RandomSampler::new(3)));
        assert_eq!(
            off.sample(&space, &trials, 15),
            inner.sample(&space, &trials, 15)
        );
    }
}
