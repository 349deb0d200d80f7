//! Configuration files: any subset of a configuration's fields, merged into its defaults.

use anyhow::Context;
use std::path::Path;

/// Reads `--config` (any subset of the fields) or the defaults. The file is merged into the
/// defaults field by field, at every depth: a file that sets one refinement field keeps every
/// other default of the job (the train job's light estimator stays light), and a field the
/// configuration does not have is an error that names it.
pub fn read_config<T: serde::de::DeserializeOwned + serde::Serialize + Default>(
    path: Option<&Path>,
    what: &str,
) -> anyhow::Result<T> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let patch = read_json(path, what)?;
    let mut merged = serde_json::to_value(T::default())?;
    merge_json(&mut merged, patch, "")
        .map_err(|field| anyhow::anyhow!("{what} config {}: no field `{field}`", path.display()))?;
    serde_json::from_value(merged)
        .with_context(|| format!("invalid {what} config {}", path.display()))
}

/// Whether the JSON configuration at `path` sets the top-level field `field` (`false` without a
/// file). Errors as [`read_config`]'s.
pub fn config_names(path: Option<&Path>, field: &str, what: &str) -> anyhow::Result<bool> {
    match path {
        Some(path) => Ok(read_json(path, what)?.get(field).is_some()),
        None => Ok(false),
    }
}

/// The JSON configuration file at `path`, parsed.
fn read_json(path: &Path, what: &str) -> anyhow::Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("invalid {what} config {}", path.display()))
}

/// Merges `patch` into `base`: objects field by field, anything else replaced. A patch field
/// that `base` lacks is returned as its dotted path.
fn merge_json(
    base: &mut serde_json::Value,
    patch: serde_json::Value,
    at: &str,
) -> Result<(), String> {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                let field = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                match b.get_mut(&k) {
                    Some(slot) => merge_json(slot, v, &field)?,
                    None => return Err(field),
                }
            }
            Ok(())
        }
        (b, p) => {
            *b = p;
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::TrainConfig;

    #[test]
    fn a_partial_config_keeps_the_other_defaults_and_names_unknown_fields() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("train.json");
        std::fs::write(&file, r#"{"estimator": {"refine": {"search_rounds": 5}}}"#).unwrap();
        let cfg: TrainConfig = read_config(Some(&file), "train").unwrap();
        let light = TrainConfig::default();
        assert_eq!(cfg.estimator.refine.search_rounds, 5);
        // The train estimator's own settings survive (not the full estimator's).
        assert_eq!(cfg.estimator.crop.fine_px, light.estimator.crop.fine_px);
        assert_eq!(cfg.estimator.keep, light.estimator.keep);
        assert_eq!(
            cfg.estimator.refine.flip_hypotheses,
            light.estimator.refine.flip_hypotheses
        );
        std::fs::write(&file, r#"{"estimator": {"refine": {"serach_rounds": 5}}}"#).unwrap();
        let err = read_config::<TrainConfig>(Some(&file), "train").unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("estimator.refine.serach_rounds") && text.contains("train.json"),
            "{text}"
        );
        // A field at 0 in the defaults can be set.
        std::fs::write(
            &file,
            r#"{"estimator": {"fine_score": {"colour_disagreement": 0.5}}}"#,
        )
        .unwrap();
        let cfg: TrainConfig = read_config(Some(&file), "train").unwrap();
        assert_eq!(cfg.estimator.fine_score.colour_disagreement, 0.5);
        assert_eq!(light.estimator.fine_score.colour_disagreement, 0.0);
    }
}
