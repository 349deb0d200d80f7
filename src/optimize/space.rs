//! The search space: named float parameters, each in [0, 1].

use serde::{Deserialize, Serialize};

use super::OptimizeError;

/// Named parameters, each a float in [0, 1]; the order of `names` is the sampler's dimension
/// order (and so part of what a seed reproduces).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SearchSpace {
    pub names: Vec<String>,
}

/// Bounds of every parameter: callers map [0, 1] onto their own ranges.
pub const LOW: f64 = 0.0;
pub const HIGH: f64 = 1.0;

impl SearchSpace {
    pub fn new<I, S>(names: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        Self {
            names: names.into_iter().map(Into::into).collect(),
        }
    }

    pub fn dim(&self) -> usize {
        self.names.len()
    }

    /// Non-empty, no duplicate names.
    pub fn validate(&self) -> Result<(), OptimizeError> {
        if self.names.is_empty() {
            return Err(OptimizeError::InvalidSpace {
                reason: "no parameters".into(),
            });
        }
        for (i, n) in self.names.iter().enumerate() {
            if n.is_empty() {
                return Err(OptimizeError::InvalidSpace {
                    reason: format!("parameter {i} has an empty name"),
                });
            }
            if self.names[..i].contains(n) {
                return Err(OptimizeError::InvalidSpace {
                    reason: format!("parameter {n:?} is named twice"),
                });
            }
        }
        Ok(())
    }

    /// Optuna's `distribution_to_json` of `FloatDistribution(0.0, 1.0)`: a JSON string inside
    /// the journal's JSON, exactly as Optuna writes it (key order included, so a diff of two
    /// journals shows only real differences).
    pub fn distribution_json() -> String {
        format!(
            "{{\"name\": \"FloatDistribution\", \"attributes\": {{\"step\": null, \"low\": {LOW:?}, \"high\": {HIGH:?}, \"log\": false}}}}"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distribution_json_is_optunas_text() {
        assert_eq!(
            SearchSpace::distribution_json(),
            r#"{"name": "FloatDistribution", "attributes": {"step": null, "low": 0.0, "high": 1.0, "log": false}}"#
        );
    }

    #[test]
    fn duplicate_names_are_rejected() {
        let e = SearchSpace::new(["mx", "my", "mx"]).validate().unwrap_err();
        assert!(e.to_string().contains("\"mx\" is named twice"), "{e}");
        assert!(SearchSpace::new(["mx", "my"]).validate().is_ok());
    }
}
