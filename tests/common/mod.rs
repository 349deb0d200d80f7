//! Shared by the integration tests: a small synthesised demo dataset.

use partpose::synth::{synthesize, SynthConfig};

/// Synthesises `objects` with one train view, `test_patterns` test patterns and, per pattern,
/// one elevation ring of `azimuths` views (all other settings as the demo's).
pub fn small_dataset(
    objects: &[u32],
    test_patterns: u32,
    azimuths: u32,
    noise: bool,
) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temporary folder");
    let mut cfg = SynthConfig {
        objects: objects.to_vec(),
        noise,
        ..SynthConfig::default()
    };
    cfg.views.train_patterns = 1;
    cfg.views.train_views = 1;
    cfg.views.test_patterns = test_patterns;
    cfg.views.test_elevations_deg = vec![60.0];
    cfg.views.test_azimuths = azimuths;
    synthesize(dir.path(), &cfg, &|_, _| {}).expect("synthesis");
    dir
}

/// Synthesises `objects` with `train_patterns` train patterns of `train_views` views each and
/// no test split (for ROI learning).
#[allow(dead_code)]
pub fn train_dataset(
    objects: &[u32],
    train_patterns: u32,
    train_views: u32,
    noise: bool,
) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temporary folder");
    let mut cfg = SynthConfig {
        objects: objects.to_vec(),
        noise,
        ..SynthConfig::default()
    };
    cfg.views.train_patterns = train_patterns;
    cfg.views.train_views = train_views;
    cfg.views.test_patterns = 0;
    synthesize(dir.path(), &cfg, &|_, _| {}).expect("synthesis");
    dir
}
