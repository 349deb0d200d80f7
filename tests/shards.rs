//! Sharded batches: `estimate --shard I/N` in N separate processes, joined by `partpose
//! merge`, give the single process's CSV row for row; merge names a missing, doubled,
//! incomplete or foreign shard.

mod common;
#[path = "data/bop_rigid/fixture.rs"]
#[allow(dead_code)]
mod fixture;

use common::partpose;
use partpose::dataset::read_results_csv;
use std::path::{Path, PathBuf};

fn capture() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| fixture::build(3, 50.0)).path()
}

fn estimate(out: &Path, extra: &[&str]) -> std::process::Child {
    std::process::Command::new(assert_cmd::cargo::cargo_bin("partpose"))
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .args([
            "estimate",
            "--training-free",
            "--gt-rigid-mask",
            "--quiet",
            "--dataset",
        ])
        .arg(capture())
        .arg("--out")
        .arg(out)
        .args(extra)
        .spawn()
        .unwrap()
}

fn merge(out: &Path, shards: &[PathBuf]) -> (bool, String) {
    let a = partpose()
        .arg("merge")
        .arg("--out")
        .arg(out)
        .args(shards)
        .assert();
    let o = a.get_output();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
    )
}

/// Rows without the time column (measured).
fn rows(csv: &Path) -> Vec<String> {
    read_results_csv(csv)
        .unwrap()
        .iter()
        .map(|e| {
            format!(
                "{} {} {} {} {:?}",
                e.scene_id, e.im_id, e.obj_id, e.score, e.camera_from_object
            )
        })
        .collect()
}

#[test]
fn three_shards_merged_are_the_single_process_csv() {
    let dir = tempfile::tempdir().unwrap();
    let single = dir.path().join("single.csv");
    let shards: Vec<PathBuf> = (0..3)
        .map(|i| dir.path().join(format!("shard{i}.csv")))
        .collect();
    // The three shards run at once, as separate processes.
    let children: Vec<_> = shards
        .iter()
        .enumerate()
        .map(|(i, out)| estimate(out, &["--shard", &format!("{i}/3")]))
        .collect();
    assert!(estimate(&single, &[]).wait().unwrap().success());
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    let per_shard: Vec<usize> = shards.iter().map(|s| rows(s).len()).collect();
    assert_eq!(per_shard, [2, 2, 2], "6 images dealt to 3 shards");
    let merged = dir.path().join("merged.csv");
    let (ok, said) = merge(&merged, &shards);
    assert!(ok, "{said}");
    assert!(
        said.contains("merged 3 shard(s): 6 pairs, 6 ok, 0 failed"),
        "{said}"
    );
    assert_eq!(rows(&merged), rows(&single));
    let lines = common::jsonl(&merged.with_extension("jsonl"));
    let pairs: Vec<u64> = lines.iter().map(|l| l["pair"].as_u64().unwrap()).collect();
    assert_eq!(pairs, [0, 1, 2, 3, 4, 5]);

    // A missing shard, a shard given twice, an incomplete one, one of another batch.
    let (ok, said) = merge(&dir.path().join("m1.csv"), &shards[..2]);
    assert!(!ok && said.contains("shard(s) 2/3 missing"), "{said}");
    let twice = [shards[0].clone(), shards[0].clone(), shards[1].clone()];
    let (ok, said) = merge(&dir.path().join("m2.csv"), &twice);
    assert!(!ok && said.contains("shard 0/3 is given twice"), "{said}");
    let torn = dir.path().join("torn.csv");
    for ext in ["csv", "config.json"] {
        std::fs::copy(shards[2].with_extension(ext), torn.with_extension(ext)).unwrap();
    }
    let text = std::fs::read_to_string(shards[2].with_extension("jsonl")).unwrap();
    std::fs::write(
        torn.with_extension("jsonl"),
        text.lines().next().unwrap().to_string() + "\n",
    )
    .unwrap();
    let (ok, said) = merge(
        &dir.path().join("m3.csv"),
        &[shards[0].clone(), shards[1].clone(), torn.clone()],
    );
    assert!(
        !ok && said.contains("is incomplete: 1 of its 2 pairs are done"),
        "{said}"
    );
    let other = dir.path().join("other.csv");
    assert!(
        estimate(&other, &["--shard", "2/3", "--stride", "1", "--scene", "2"])
            .wait()
            .unwrap()
            .success()
    );
    let (ok, said) = merge(
        &dir.path().join("m4.csv"),
        &[shards[0].clone(), shards[1].clone(), other],
    );
    assert!(
        !ok && said.contains("is not a shard of the same batch"),
        "{said}"
    );
}

/// `--log-format json`: one JSON object per event on stderr (start, one per pair, end), each
/// with the counts, the rate and the ETA, and each pair's ids and status; no bar.
#[test]
fn json_log_has_one_event_per_pair() {
    let dir = tempfile::tempdir().unwrap();
    let a = partpose()
        .args(["estimate", "--training-free", "--gt-rigid-mask", "--quiet"])
        .args(["--scene", "2", "--log-format", "json", "--dataset"])
        .arg(capture())
        .arg("--out")
        .arg(dir.path().join("r.csv"))
        .assert()
        .success();
    let stderr = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    let events: Vec<serde_json::Value> = stderr
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    let kinds: Vec<&str> = events
        .iter()
        .map(|e| e["event"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["start", "item", "item", "item", "end"]);
    for (k, e) in events[1..4].iter().enumerate() {
        assert_eq!(e["job"], "estimate");
        assert_eq!(e["done"], k + 1);
        assert_eq!(e["total"], 3);
        assert_eq!(
            (e["scene_id"].as_u64(), e["status"].as_str()),
            (Some(2), Some("ok"))
        );
        assert!(e["items_per_s"].as_f64().unwrap() > 0.0 && e["eta_s"].is_number());
    }
    assert_eq!(
        (events[4]["ok"].as_u64(), events[4]["failed"].as_u64()),
        (Some(3), Some(0))
    );
}

/// The capture with a third scene, a copy of scene 2 (object 2 again): object 2 is then in
/// scenes 2 and 3, object 1 only in scene 1.
fn two_scene_capture() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        common::copy_dir(capture(), dir.path());
        common::copy_dir(
            &dir.path().join("test/000002"),
            &dir.path().join("test/000003"),
        );
        dir
    })
    .path()
}

fn track(out: &Path, extra: &[&str]) -> std::process::Child {
    std::process::Command::new(assert_cmd::cargo::cargo_bin("partpose"))
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .args(["track", "--obj-id", "2", "--training-free", "--quiet"])
        .arg("--dataset")
        .arg(two_scene_capture())
        .arg("--out")
        .arg(out)
        .args(extra)
        .spawn()
        .unwrap()
}

/// `track` without `--scene` tracks every scene whose ground truth names the object, each on
/// its own; `--shard I/N` deals whole scenes; `merge` joins track shards into the single
/// process's CSV and journal.
#[test]
fn track_shards_deal_whole_scenes_and_merge_to_the_single_process_track() {
    let dir = tempfile::tempdir().unwrap();
    let single = dir.path().join("single.csv");
    let shards: Vec<PathBuf> = (0..2)
        .map(|i| dir.path().join(format!("track{i}.csv")))
        .collect();
    let children: Vec<_> = shards
        .iter()
        .enumerate()
        .map(|(i, out)| track(out, &["--shard", &format!("{i}/2")]))
        .collect();
    assert!(track(&single, &[]).wait().unwrap().success());
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    let lines = common::jsonl(&single.with_extension("jsonl"));
    let ids: Vec<(u64, u64, &str)> = lines
        .iter()
        .map(|l| {
            (
                l["scene_id"].as_u64().unwrap(),
                l["im_id"].as_u64().unwrap(),
                l["mode"].as_str().unwrap(),
            )
        })
        .collect();
    // Scene 1 has no object 2; each of scenes 2 and 3 starts with a full estimate.
    assert_eq!(
        ids,
        [
            (2, 0, "estimate"),
            (2, 1, "track"),
            (2, 2, "track"),
            (3, 0, "estimate"),
            (3, 1, "track"),
            (3, 2, "track")
        ]
    );
    for (shard, scene) in shards.iter().zip([2u32, 3]) {
        let r = read_results_csv(shard).unwrap();
        assert!(r.iter().all(|e| e.scene_id == scene), "{shard:?}");
        assert_eq!(r.len(), 3);
    }
    let merged = dir.path().join("merged.csv");
    let (ok, said) = merge(&merged, &shards);
    assert!(ok, "{said}");
    assert!(said.contains("6 pairs, 6 ok, 0 failed"), "{said}");
    assert_eq!(rows(&merged), rows(&single));
    let modes = |p: &Path| -> Vec<(u64, String)> {
        common::jsonl(&p.with_extension("jsonl"))
            .iter()
            .map(|l| (l["pair"].as_u64().unwrap(), l["mode"].to_string()))
            .collect()
    };
    assert_eq!(modes(&merged), modes(&single));
    // A track shard and an estimate shard are not one batch.
    let est = dir.path().join("est.csv");
    assert!(estimate(&est, &["--shard", "1/2"])
        .wait()
        .unwrap()
        .success());
    let (ok, said) = merge(&dir.path().join("m.csv"), &[shards[0].clone(), est]);
    assert!(
        !ok && said.contains("is not a shard of the same batch"),
        "{said}"
    );
}
