//! The pose back end on the synthetic demo data: estimates from the ground-truth rigid mask's
//! ROI position, success rates per method, and the estimate job's outputs.

use partpose::dataset::{Dataset, ImageId, MaskKind, Split};
use partpose::geometry::{rotation_error_rad, Pose};
use partpose::mesh::Mesh;
use partpose::perception::Observation;
use partpose::pose::{self, Anchor, EstimatorConfig, ObjectModel, RoiParams};
use partpose::render::{RenderConfig, Renderer};
use std::path::{Path, PathBuf};

fn demo_root() -> Option<PathBuf> {
    let root = std::env::var("PARTPOSE_DEMO").unwrap_or_else(|_| "/tmp/demo".into());
    let p = PathBuf::from(root);
    p.join("test").is_dir().then_some(p)
}

fn rigid_roi(ds: &Dataset, obj_id: u32) -> RoiParams {
    let demo = partpose::dataset::synth::objects::scanned(obj_id).unwrap();
    RoiParams::from_centre_diameter(
        &ds.model(obj_id).unwrap().bounds,
        demo.rigid_center,
        2.0 * demo.rigid_half_size.length(),
    )
}

struct Case {
    t_err_m: f32,
    r_err_rad: f32,
    gt_score: f32,
    score: f32,
    coarse_best_rad: f32,
    refined_best_rad: f32,
    ms: f64,
    times: pose::PoseTimes,
    /// (rotation error, translation error mm, score) of every refined candidate.
    candidates: Vec<(f32, f32, f32)>,
}

fn run_case(
    ds: &Dataset,
    renderer: &mut Renderer,
    model: &ObjectModel,
    id: ImageId,
    roi: &RoiParams,
    cfg: &EstimatorConfig,
) -> Case {
    let gt = ds.scene_gt(id.split, id.scene_id).unwrap().unwrap();
    let list = &gt[&id.im_id];
    let index = list.iter().position(|g| g.obj_id == model.obj_id).unwrap();
    let gt_pose: Pose = list[index].camera_from_object;
    let rgb = ds.load_rgb(id).unwrap();
    let depth = ds.load_depth(id).unwrap();
    let k = ds.intrinsics(id).unwrap();
    let m = ds.load_mask(id, MaskKind::Rigid, index).unwrap();
    let mask: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
    let pos = partpose::roi::position(&mask, &depth, &k, &Default::default()).unwrap();
    let obs = Observation {
        rgb: &rgb,
        depth: &depth,
        intrinsics: &k,
    };
    let anchor = Anchor {
        p_camera: pos.p_camera,
        mask: Some(&mask),
    };
    let e = pose::estimate(renderer, model, obs, &anchor, roi, cfg).unwrap();
    let gt_score =
        pose::score_poses(renderer, model, obs, &anchor, roi, cfg, &[gt_pose]).unwrap()[0];
    let rerr = |p: &Pose| rotation_error_rad(&p.rotation, &gt_pose.rotation);
    Case {
        t_err_m: (e.camera_from_object.translation - gt_pose.translation).length(),
        r_err_rad: rerr(&e.camera_from_object),
        gt_score: gt_score.score,
        score: e.score,
        coarse_best_rad: e
            .coarse
            .iter()
            .map(|(p, _)| rerr(p))
            .fold(f32::MAX, f32::min),
        refined_best_rad: e
            .candidates
            .iter()
            .map(|(p, _)| rerr(p))
            .fold(f32::MAX, f32::min),
        ms: e.times.total_ms,
        times: e.times,
        candidates: e
            .candidates
            .iter()
            .map(|(p, s)| {
                (
                    rerr(p),
                    (p.translation - gt_pose.translation).length() * 1000.0,
                    *s,
                )
            })
            .collect(),
    }
}

fn success(c: &Case) -> bool {
    c.t_err_m <= 0.03 && c.r_err_rad <= 0.3
}

fn setup(root: &Path, obj_id: u32, cfg: &EstimatorConfig) -> (Dataset, Renderer, ObjectModel) {
    let ds = Dataset::open(root).unwrap();
    let mut renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mesh = Mesh::load(&ds.model_path(obj_id).unwrap()).unwrap();
    let model = ObjectModel::new(&mut renderer, obj_id, &mesh, cfg).unwrap();
    (ds, renderer, model)
}

/// Diagnostics: `PARTPOSE_OBJ=1 PARTPOSE_STRIDE=5 cargo test --release --test pose -- --ignored
/// --nocapture diagnose`.
#[test]
#[ignore]
fn diagnose() {
    let Some(root) = demo_root() else { return };
    let obj_id: u32 = std::env::var("PARTPOSE_OBJ").map_or(1, |s| s.parse().unwrap());
    let stride: usize = std::env::var("PARTPOSE_STRIDE").map_or(5, |s| s.parse().unwrap());
    let cfg = EstimatorConfig::default();
    let (ds, mut renderer, model) = setup(&root, obj_id, &cfg);
    let roi = rigid_roi(&ds, obj_id);
    let images: Vec<ImageId> = ds
        .images(Split::Test, None)
        .unwrap()
        .into_iter()
        .filter(|id| id.scene_id >= (obj_id - 1) * 5 + 1 && id.scene_id <= obj_id * 5)
        .step_by(stride)
        .collect();
    let mut ok = 0;
    for id in &images {
        let c = run_case(&ds, &mut renderer, &model, *id, &roi, &cfg);
        ok += success(&c) as usize;
        println!(
            "{:>3}/{:>2} t {:6.1} mm r {:5.2} | score {:6.2} gt {:6.2} | coarse best {:4.2} refined best {:4.2} | {:4.0} ms {}",
            id.scene_id,
            id.im_id,
            c.t_err_m * 1000.0,
            c.r_err_rad,
            c.score,
            c.gt_score,
            c.coarse_best_rad,
            c.refined_best_rad,
            c.ms,
            if success(&c) { "ok" } else { "FAIL" }
        );
        if !success(&c) {
            for (r, t, s) in &c.candidates {
                println!("      candidate r {r:5.2} t {t:6.1} mm score {s:6.2}");
            }
        }
        if std::env::var("PARTPOSE_TIMES").is_ok() {
            println!("    {:?}", c.times);
        }
    }
    println!("object {obj_id}: {ok}/{} successes", images.len());
}
