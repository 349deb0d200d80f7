//! Rerun recordings: `estimate --rerun` and `track --rerun` write an `.rrd` that the SDK's own
//! decoder reads back with every entity the docs promise, and the recorded pose is the CSV's.
//! Without the `rerun` feature, `--rerun` is refused with how to build it.

mod common;
#[path = "data/bop_rigid/fixture.rs"]
#[allow(dead_code)]
mod fixture;

use common::partpose;
use std::path::Path;

fn capture() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| fixture::build(3, 50.0)).path()
}

/// `partpose JOB ARGS… --dataset <capture> --out OUT --rerun RRD`.
fn run(job: &[&str], out: &Path, rrd: &Path) -> assert_cmd::assert::Assert {
    partpose()
        .args(job)
        .args(["--training-free", "--quiet", "--dataset"])
        .arg(capture())
        .arg("--out")
        .arg(out)
        .arg("--rerun")
        .arg(rrd)
        .assert()
}

#[cfg(feature = "rerun")]
mod with_rerun {
    use super::*;
    use partpose::dataset::read_results_csv;
    use partpose::record::read;

    fn has(c: &partpose::record::Contents, entity: &str, component: &str) -> bool {
        c.entities
            .get(entity)
            .is_some_and(|(components, _)| components.contains(component))
    }

    #[test]
    fn an_estimate_recording_holds_every_entity_and_the_csv_pose() {
        let dir = tempfile::tempdir().unwrap();
        let (out, rrd) = (dir.path().join("r.csv"), dir.path().join("r.rrd"));
        run(&["estimate", "--gt-rigid-mask", "--scene", "1"], &out, &rrd).success();
        let c = read(&rrd).unwrap();
        let rows = read_results_csv(&out).unwrap();
        assert!(!rows.is_empty());
        assert!(c.timelines.contains("image") && c.timelines.contains("im_id"));
        let s = "scene_000001";
        assert!(
            has(&c, &format!("{s}/camera"), "Pinhole:image_from_camera"),
            "{c:?}"
        );
        assert!(has(&c, &format!("{s}/camera"), "Transform3D:translation"));
        assert!(has(&c, &format!("{s}/camera/rgb"), "EncodedImage:blob"));
        assert!(has(&c, &format!("{s}/camera/depth"), "DepthImage:buffer"));
        for row in &rows {
            let o = format!("{s}/camera/obj_{:06}", row.obj_id);
            for (entity, component) in [
                ("estimate/mesh", "Mesh3D:vertex_positions"),
                ("estimate/mesh", "Mesh3D:triangle_indices"),
                ("estimate/roi", "Ellipsoids3D:half_sizes"),
                ("estimate/grasp", "Arrows3D:vectors"),
                ("truth", "Transform3D:translation"),
                ("truth/mesh", "Mesh3D:vertex_positions"),
                ("observed", "Points3D:positions"),
                ("hypotheses", "Boxes3D:half_sizes"),
                ("hypotheses", "Boxes3D:labels"),
                ("result", "TextDocument:text"),
            ] {
                assert!(
                    has(&c, &format!("{o}/{entity}"), component),
                    "{o}/{entity} {component}: {:?}",
                    c.entities.keys()
                );
            }
        }
        // Each image's recorded estimate is its CSV row's translation.
        for row in &rows {
            let o = format!("{s}/camera/obj_{:06}/estimate", row.obj_id);
            let logged = &c.translations[&o];
            let t = row.camera_from_object.translation.to_array();
            assert!(
                logged
                    .iter()
                    .any(|l| (0..3).all(|i| (l[i] - t[i]).abs() < 1e-5)),
                "{o}: CSV {t:?}, recorded {logged:?}"
            );
        }
        // One camera pose per image of the scene.
        let images = rows
            .iter()
            .map(|r| r.im_id)
            .collect::<std::collections::BTreeSet<_>>();
        assert_eq!(c.translations[&format!("{s}/camera")].len(), images.len());
    }

    #[test]
    fn a_track_recording_has_one_step_per_image() {
        let dir = tempfile::tempdir().unwrap();
        let (out, rrd) = (dir.path().join("t.csv"), dir.path().join("t.rrd"));
        run(&["track", "--scene", "2", "--obj-id", "2"], &out, &rrd).success();
        let c = read(&rrd).unwrap();
        let rows = read_results_csv(&out).unwrap();
        let logged = &c.translations["scene_000002/camera/obj_000002/estimate"];
        assert_eq!(logged.len(), rows.len());
        for (row, l) in rows.iter().zip(logged) {
            let t = row.camera_from_object.translation.to_array();
            assert!((0..3).all(|i| (l[i] - t[i]).abs() < 1e-5), "{t:?} vs {l:?}");
        }
    }

    #[test]
    fn an_unwritable_recording_is_refused_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        let blocker = dir.path().join("file");
        std::fs::write(&blocker, "not a folder").unwrap();
        let a = run(
            &["estimate"],
            &dir.path().join("r.csv"),
            &blocker.join("r.rrd"),
        )
        .failure();
        let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
        assert!(err.contains("r.rrd") || err.contains("file"), "{err}");
        assert!(!dir.path().join("r.jsonl").exists());
    }
}

#[cfg(not(feature = "rerun"))]
#[test]
fn without_the_feature_a_recording_is_refused_with_how_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let a = run(
        &["estimate"],
        &dir.path().join("r.csv"),
        &dir.path().join("r.rrd"),
    )
    .failure();
    let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(err.contains("--features rerun"), "{err}");
    assert!(!dir.path().join("r.jsonl").exists());
}
