//! `partpose render` on every demo object: its depth and mask agree with an independent CPU
//! ray cast of the same mesh at the ground-truth pose, and with the synthesised noise-free
//! capture on the rigid part.

mod common;

use assert_cmd::Command;
use partpose::dataset::{read_depth_png, read_mask, Dataset, ImageId, MaskKind, Split};
use partpose::mesh::Mesh;
use partpose::render::raycast::RayCaster;

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

#[test]
fn render_job_agrees_with_ray_cast_and_capture() {
    let data = common::small_dataset(&[1, 2, 3, 4, 5, 6], 1, 1, false);
    let ds = Dataset::open(data.path()).unwrap();
    for scene in ds.scenes(Split::Test) {
        let id = ImageId {
            split: Split::Test,
            scene_id: scene,
            im_id: 0,
        };
        let gt = &ds.scene_gt(Split::Test, scene).unwrap().unwrap()[&0][0];
        let out = tempfile::tempdir().unwrap();
        Command::cargo_bin("partpose")
            .unwrap()
            .args(["render", "--dataset"])
            .arg(data.path())
            .args([
                "--split",
                "test",
                "--scene",
                &scene.to_string(),
                "--image",
                "0",
            ])
            .args(["--obj-id", &gt.obj_id.to_string(), "--out"])
            .arg(out.path())
            .assert()
            .success();
        let camera = ds.camera(id).unwrap();
        let rendered = read_depth_png(&out.path().join("depth.png"), camera.depth_scale).unwrap();
        let mask = read_mask(&out.path().join("mask.png")).unwrap();
        for name in ["rgb.png", "overlay.png"] {
            assert!(out.path().join(name).exists(), "{name} missing");
        }
        // The independent reference: a CPU ray cast of the same mesh file at the same pose.
        let mesh = Mesh::load(&ds.model_path(gt.obj_id).unwrap()).unwrap();
        let k = ds.intrinsics(id).unwrap();
        let cast = RayCaster::new(&mesh)
            .unwrap()
            .cast(&k, &gt.camera_from_object);
        let (mut inter, mut union) = (0usize, 0usize);
        let mut diffs = Vec::new();
        for i in 0..rendered.depth_m.len() {
            let a = mask.as_raw()[i] > 0;
            let b = cast.depth_m[i] > 0.0;
            inter += (a && b) as usize;
            union += (a || b) as usize;
            if a && b {
                diffs.push((rendered.depth_m[i] - cast.depth_m[i]).abs() * 1000.0);
            }
        }
        let iou = inter as f32 / union as f32;
        let med = median(diffs);
        assert!(iou > 0.97, "obj {}: mask IoU {iou} vs ray cast", gt.obj_id);
        assert!(
            med < 0.2,
            "obj {}: median |Δz| {med} mm vs ray cast",
            gt.obj_id
        );
        // The capture itself, on the rigid part where it is seen (noise-free synthesis).
        let captured = ds.load_depth(id).unwrap();
        let rigid = ds.load_mask(id, MaskKind::Rigid, 0).unwrap();
        let on_rigid: Vec<f32> = (0..captured.depth_m.len())
            .filter(|&i| {
                rigid.as_raw()[i] > 0 && captured.depth_m[i] > 0.0 && rendered.depth_m[i] > 0.0
            })
            .map(|i| (rendered.depth_m[i] - captured.depth_m[i]).abs() * 1000.0)
            .collect();
        assert!(
            on_rigid.len() > 200,
            "obj {}: rigid part barely seen",
            gt.obj_id
        );
        let med = median(on_rigid);
        assert!(
            med < 0.5,
            "obj {}: median |Δz| {med} mm vs capture on the rigid part",
            gt.obj_id
        );
    }
}

#[test]
fn render_job_names_a_missing_ground_truth() {
    let data = common::small_dataset(&[3], 1, 1, true);
    let scene = Dataset::open(data.path()).unwrap().scenes(Split::Test)[0];
    let out = tempfile::tempdir().unwrap();
    let assert = Command::cargo_bin("partpose")
        .unwrap()
        .args(["render", "--dataset"])
        .arg(data.path())
        .args([
            "--split",
            "test",
            "--scene",
            &scene.to_string(),
            "--image",
            "0",
            "--obj-id",
            "5",
            "--out",
        ])
        .arg(out.path())
        .assert()
        .failure();
    let stderr = String::from_utf8_lossy(&assert.get_output().stderr).to_string();
    assert!(stderr.contains("no ground truth for obj_id 5"), "{stderr}");
}
