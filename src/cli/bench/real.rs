//! `partpose bench real`: the front end and the full estimate on captured frames with ground
//! truth (converted by `scripts/import_rgbd.py`), per (image, object): keypoint error where
//! the reference is the same frame, mask IoU against the dataset's visible masks, ADD-S with
//! the whole box and the rigid-part box as ROI, and time.

use crate::cli::StageArgs;
use crate::dataset::{Dataset, MaskKind, Split};
use crate::eval::metrics::{add_s, subsample};
use crate::perception::{self, Observation, PerceptionConfig};
use crate::pipeline::{gt_of, AnchorOptions, Frame, Method, Worker};
use crate::pose::EstimatorConfig;
use crate::render::RenderConfig;
use crate::roi::RoiChoice;
use crate::roi::RoiParams;
use crate::segment::{mask_iou, MaskChoice};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct RealArgs {
    /// Dataset root (BOP layout with mask_visib/ and scene_gt.json).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: Split,
    #[command(flatten)]
    stages: StageArgs,
    /// Leave out the full estimate (perception only).
    #[arg(long)]
    no_estimate: bool,
    /// Also write the rows as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// One (image, object).
#[derive(Debug, Clone, Serialize)]
struct Row {
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    /// Distance to the reference keypoint (px) where the reference is this very frame.
    self_transfer_px: Option<f32>,
    keypoint_on_object: Option<bool>,
    iou_mask0: Option<f32>,
    iou_best: Option<f32>,
    perceive_ms: f64,
    add_s_whole_mm: Option<f32>,
    add_s_rigid_mm: Option<f32>,
    diameter_mm: f32,
    estimate_s: Option<f64>,
    error: Option<String>,
    notes: Vec<String>,
}

pub fn run(args: RealArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    let (mut features, mut segmenter) = args.stages.stages().build()?;
    let cfg = PerceptionConfig::default();
    let images = ds.images(args.split, None)?;
    let jobs = crate::pipeline::pairs(&ds, &images, &[])?;
    let mut worker = (!args.no_estimate)
        .then(|| Worker::new(&args.stages.stages(), RenderConfig::default()))
        .transpose()?;
    let est = EstimatorConfig::default();
    let mut references = BTreeMap::new();
    let mut reference_rgb = BTreeMap::new();
    let mut points = BTreeMap::new();
    let mut gts = BTreeMap::new();
    let mut rows = Vec::new();
    for (id, obj_id) in jobs {
        if let std::collections::btree_map::Entry::Vacant(e) = references.entry(obj_id) {
            e.insert(perception::load_reference(&ds, obj_id, features.as_mut())?);
            reference_rgb.insert(obj_id, ds.reference(obj_id)?.0);
            let mesh = ds.load_mesh(obj_id)?;
            points.insert(obj_id, subsample(&mesh.positions, 2000));
        }
        if let std::collections::btree_map::Entry::Vacant(e) = gts.entry(id.scene_id) {
            e.insert(ds.scene_gt(id.split, id.scene_id)?);
        }
        let gt = gt_of(gts[&id.scene_id].as_ref(), id.im_id, obj_id);
        let diameter_mm = ds.model(obj_id)?.diameter_m * 1000.0;
        let mut row = Row {
            scene_id: id.scene_id,
            im_id: id.im_id,
            obj_id,
            self_transfer_px: None,
            keypoint_on_object: None,
            iou_mask0: None,
            iou_best: None,
            perceive_ms: 0.0,
            add_s_whole_mm: None,
            add_s_rigid_mm: None,
            diameter_mm,
            estimate_s: None,
            error: None,
            notes: Vec::new(),
        };
        let img = Frame::read(&ds, id)?;
        let reference = &references[&obj_id];
        let started = Instant::now();
        let per = perception::perceive(
            features.as_mut(),
            segmenter.as_mut(),
            reference,
            Observation {
                rgb: &img.rgb,
                depth: &img.depth,
                intrinsics: &img.k,
            },
            &cfg,
            perception::object_size(&ds, obj_id),
        );
        row.perceive_ms = started.elapsed().as_secs_f64() * 1000.0;
        match per {
            Err(e) => row.error = Some(format!("perception: {e:#}")),
            Ok(p) => {
                if reference_rgb[&obj_id] == img.rgb {
                    row.self_transfer_px = Some(p.keypoint_uv.distance(reference.keypoint_uv));
                }
                if let Some((index, _)) = gt {
                    if let Ok(m) = ds.load_mask(id, MaskKind::Visib, index) {
                        let truth: Vec<bool> = m.pixels().map(|p| p.0[0] > 127).collect();
                        let (u, v) = (
                            p.keypoint_uv.x.round() as u32,
                            p.keypoint_uv.y.round() as u32,
                        );
                        row.keypoint_on_object = Some(truth[(v * m.width() + u) as usize]);
                        let ious: Vec<f32> = p
                            .masks
                            .masks
                            .iter()
                            .map(|mk| {
                                let b: Vec<bool> = mk.iter().map(|x| *x > 0.5).collect();
                                mask_iou(&b, &truth)
                            })
                            .collect();
                        row.iou_mask0 = Some(ious[0]);
                        row.iou_best = ious.iter().copied().reduce(f32::max);
                    }
                }
                row.notes = p.notes;
            }
        }
        if let (Some(worker), Some((_, truth))) = (worker.as_mut(), gt) {
            let started = Instant::now();
            let mut choices = vec![(
                false,
                RoiChoice {
                    roi: RoiParams::WHOLE_BOX,
                    mask: MaskChoice::Index { index: 0 },
                    source: "whole box".into(),
                    part_box: None,
                },
            )];
            // Real objects have no rigid-part record: only a generator's set gets that row.
            let rigid = crate::dataset::rigid_box(&ds.root, obj_id).ok();
            if let Some((centre, half)) = rigid {
                let bounds = ds.model(obj_id)?.bounds;
                choices.push((
                    true,
                    RoiChoice {
                        roi: RoiParams::from_centre_diameter(&bounds, centre, 2.0 * half.length()),
                        mask: MaskChoice::Index { index: 0 },
                        source: "rigid-part box".into(),
                        part_box: Some(crate::roi::PartBox { centre, half }),
                    },
                ));
            }
            for (rigid, choice) in &choices {
                let opts = AnchorOptions {
                    method: Method {
                        training_free: true,
                        whole_object: false,
                    },
                    ..Default::default()
                };
                match worker.estimate(&ds, &img, obj_id, choice, &est, opts) {
                    Ok(out) => {
                        let e = add_s(&points[&obj_id], &out.estimate.camera_from_object, &truth)
                            * 1000.0;
                        if *rigid {
                            row.add_s_rigid_mm = Some(e);
                        } else {
                            row.add_s_whole_mm = Some(e);
                        }
                    }
                    Err(e) if row.error.is_none() => {
                        row.error = Some(format!("estimate ({}): {e:#}", choice.source))
                    }
                    Err(_) => {}
                }
            }
            row.estimate_s = Some(started.elapsed().as_secs_f64() / choices.len() as f64);
        }
        rows.push(row);
    }
    print_table(&rows);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}

fn print_table(rows: &[Row]) {
    let opt = |v: Option<f32>, prec: usize| match v {
        Some(x) => format!("{x:.prec$}"),
        None => "-".into(),
    };
    println!(
        "{:>5} {:>6} {:>4} {:>8} {:>6} {:>6} {:>6} {:>9} {:>9} {:>7} {:>8} {:>7}",
        "scene",
        "image",
        "obj",
        "self px",
        "kp on",
        "IoU m0",
        "best",
        "ADD-S box",
        "ADD-S rig",
        "0.1·d",
        "perc ms",
        "est s"
    );
    for r in rows {
        println!(
            "{:>5} {:>6} {:>4} {:>8} {:>6} {:>6} {:>6} {:>9} {:>9} {:>7.1} {:>8.0} {:>7}",
            r.scene_id,
            r.im_id,
            r.obj_id,
            opt(r.self_transfer_px, 1),
            r.keypoint_on_object
                .map(|b| if b { "yes" } else { "no" })
                .unwrap_or("-"),
            opt(r.iou_mask0, 2),
            opt(r.iou_best, 2),
            opt(r.add_s_whole_mm, 1),
            opt(r.add_s_rigid_mm, 1),
            0.1 * r.diameter_mm,
            r.perceive_ms,
            r.estimate_s
                .map(|s| format!("{s:.1}"))
                .unwrap_or_else(|| "-".into())
        );
        if let Some(e) = &r.error {
            println!("      error: {e}");
        }
    }
    let n = rows.len();
    let self_rows: Vec<f32> = rows.iter().filter_map(|r| r.self_transfer_px).collect();
    let mut best: Vec<f32> = rows.iter().filter_map(|r| r.iou_best).collect();
    best.sort_by(|a, b| a.total_cmp(b));
    let within = |v: Option<f32>, r: &Row| v.is_some_and(|e| e <= 0.1 * r.diameter_mm);
    let with_gt = rows
        .iter()
        .filter(|r| r.add_s_whole_mm.is_some() || r.estimate_s.is_some())
        .count();
    println!(
        "{n} pairs; self-transfer within 2 px: {} of {}; best-mask IoU median {} (≥ 0.5: {} of {}); \
         ADD-S ≤ 0.1·d whole box: {} of {with_gt}, rigid box: {} of {}",
        self_rows.iter().filter(|e| **e <= 2.0).count(),
        self_rows.len(),
        best.get(best.len() / 2)
            .map(|v| format!("{v:.2}"))
            .unwrap_or_else(|| "-".into()),
        best.iter().filter(|v| **v >= 0.5).count(),
        best.len(),
        rows.iter().filter(|r| within(r.add_s_whole_mm, r)).count(),
        rows.iter().filter(|r| within(r.add_s_rigid_mm, r)).count(),
        rows.iter().filter(|r| r.add_s_rigid_mm.is_some()).count(),
    );
}
