//! Shared by the integration tests: a small synthesised demo dataset, the `partpose` binary as
//! a command, and file helpers.

// Each test file uses a part of this module.
#![allow(dead_code)]

pub mod boxes;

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

/// The `partpose` binary, with the `XDG_RUNTIME_DIR` the Vulkan loader wants.
pub fn partpose() -> assert_cmd::Command {
    let mut cmd = assert_cmd::Command::cargo_bin("partpose").unwrap();
    cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    cmd
}

/// Copies a folder tree.
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// The lines of a JSONL file.
pub fn jsonl(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}
