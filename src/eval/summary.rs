//! The evaluation run: ground truth of a split, each method's results CSV (plus the
//! `results.jsonl` and `.config.json` that `partpose estimate` writes beside it), per-instance
//! metrics and their aggregates per object, category and method — everything `summary.json`
//! holds.
//!
//! A method is scored on the objects it was run on (those in its CSV or its results.jsonl),
//! over every ground-truth instance of those objects in the selected scenes; an object whose
//! every attempt failed still counts, since results.jsonl records the attempts.

use super::metrics::{evaluate_instance, match_image, subsample, symmetries_from_json};
use super::{EvalConfig, EvalError, InstanceEval, Metrics, ObjectGeometry};
use crate::dataset::{read_results_csv, Dataset, Estimate, GtInstance, Split};
use crate::grasp::{self, ObjectGrasp, RigidPart};
use crate::mesh::Mesh;
use crate::roi::RoiSpec;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One method: a name and its results CSVs (several are concatenated, e.g. one per object).
#[derive(Debug, Clone, PartialEq)]
pub struct MethodInput {
    pub name: String,
    pub csvs: Vec<PathBuf>,
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalRequest {
    pub split: Split,
    /// Table II rows, in this order.
    pub methods: Vec<MethodInput>,
    /// Table III rows (semantic / geometric / combined …), compared with the first method.
    pub transfer: Vec<MethodInput>,
    /// Table IV columns: the w_r value as text, and the results made with that study's ROI.
    pub w_r: Vec<MethodInput>,
    /// The ROI that defines each object's rigid part (grasps, proxy, overlays).
    pub roi: Option<RoiSpec>,
    /// Only these scenes / objects (all when `None`).
    pub scenes: Option<Vec<u32>>,
    pub objects: Option<Vec<u32>>,
    /// Only these (scene_id, im_id) images (all when `None`).
    pub images: Option<BTreeSet<(u32, u32)>>,
}

/// Run-time statistics from results.jsonl (or the CSV's time column when there is none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub source: String,
    pub attempts: usize,
    pub failed: usize,
    pub time_s_mean: Option<f64>,
    pub time_s_std: Option<f64>,
    pub perception_ms_mean: Option<f64>,
    pub pose_ms_mean: Option<f64>,
    pub pose_ms_std: Option<f64>,
    pub coarse_ms_mean: Option<f64>,
    pub refine_ms_mean: Option<f64>,
    /// The most frequent failure reasons with their counts.
    pub failure_reasons: Vec<(String, usize)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub csvs: Vec<String>,
    pub all: Metrics,
    pub objects: BTreeMap<u32, Metrics>,
    pub categories: BTreeMap<String, Metrics>,
    pub timing: Option<Timing>,
    /// Estimates that matched no ground-truth instance (wrong image or object, or extras).
    pub unmatched_estimates: usize,
    /// `partpose estimate`'s resolved configuration, when found beside the CSV.
    pub estimate_config: Option<serde_json::Value>,
    #[serde(skip)]
    pub instances: Vec<InstanceEval>,
}

/// An object's rigid part and grasp as used by the evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    pub category: Option<String>,
    pub diameter_mm: f32,
    pub symmetric: bool,
    pub rigid_part: Option<RigidPart>,
    pub grasp: Option<ObjectGrasp>,
    /// Why no grasp could be planned.
    pub grasp_problem: Option<String>,
}

/// Everything summary.json holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub dataset: String,
    pub split: Split,
    pub config: EvalConfig,
    pub method_order: Vec<String>,
    pub methods: BTreeMap<String, MethodSummary>,
    pub transfer_order: Vec<String>,
    pub transfer: BTreeMap<String, MethodSummary>,
    /// The first method restricted to the transfer runs' objects ("without transfer").
    pub transfer_baseline: Option<MethodSummary>,
    pub w_r_order: Vec<String>,
    pub w_r: BTreeMap<String, MethodSummary>,
    pub objects: BTreeMap<u32, ObjectInfo>,
    pub scenes: Vec<u32>,
    /// Non-fatal problems, shown in the report.
    pub warnings: Vec<String>,
}

/// One ground-truth instance with its image.
#[derive(Debug, Clone)]
struct GtEntry {
    scene_id: u32,
    im_id: u32,
    index: usize,
    gt: GtInstance,
}

/// `models/categories.json` (a partpose addition: `{"1": "pouch_drink", …}`), when present.
pub fn read_categories(ds: &Dataset) -> BTreeMap<u32, String> {
    let path = ds.root.join("models").join("categories.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return BTreeMap::new();
    };
    let Ok(map) = serde_json::from_str::<BTreeMap<String, String>>(&text) else {
        return BTreeMap::new();
    };
    map.into_iter()
        .filter_map(|(k, v)| k.parse().ok().map(|id| (id, v)))
        .collect()
}

fn load_geometry(
    ds: &Dataset,
    obj_id: u32,
    raw_info: &serde_json::Value,
    cfg: &EvalConfig,
) -> Result<(ObjectGeometry, Mesh), EvalError> {
    let info = ds.model(obj_id)?;
    let mesh = ds.load_mesh(obj_id)?;
    let info_path = ds.root.join("models").join("models_info.json");
    let symmetries = match raw_info.get(obj_id.to_string()) {
        Some(entry) => {
            symmetries_from_json(entry, cfg.continuous_symmetry_steps).map_err(|reason| {
                EvalError::Input {
                    what: format!("models_info.json entry {obj_id}"),
                    reason,
                    path: info_path.clone(),
                }
            })?
        }
        None => vec![crate::geometry::Pose::IDENTITY],
    };
    Ok((
        ObjectGeometry {
            obj_id,
            points: subsample(&mesh.positions, cfg.model_points),
            bounds: info.bounds,
            diameter_m: info.diameter_m,
            symmetries,
        },
        mesh,
    ))
}

/// The objects a results CSV was run on: its rows' objects plus every object results.jsonl
/// beside it names (attempts that failed leave no CSV row).
fn attempted_objects(csv: &Path, estimates: &[Estimate]) -> BTreeSet<u32> {
    let mut out: BTreeSet<u32> = estimates.iter().map(|e| e.obj_id).collect();
    if let Ok(text) = std::fs::read_to_string(csv.with_extension("jsonl")) {
        for line in text.lines() {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
                if let Some(id) = v.get("obj_id").and_then(|x| x.as_u64()) {
                    out.insert(id as u32);
                }
            }
        }
    }
    out
}

fn timing(csvs: &[PathBuf], estimates: &[Estimate], objects: &BTreeSet<u32>) -> Option<Timing> {
    let mut lines: Vec<serde_json::Value> = Vec::new();
    for csv in csvs {
        if let Ok(text) = std::fs::read_to_string(csv.with_extension("jsonl")) {
            lines.extend(
                text.lines()
                    .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                    .filter(|v| {
                        v.get("obj_id")
                            .and_then(|x| x.as_u64())
                            .is_some_and(|id| objects.contains(&(id as u32)))
                    }),
            );
        }
    }
    let stat = |values: Vec<f64>| super::metrics::mean_std(&values);
    if lines.is_empty() {
        // BOP's time column: one value per image, repeated on its rows.
        let mut per_image: BTreeMap<(u32, u32), f64> = BTreeMap::new();
        for e in estimates.iter().filter(|e| objects.contains(&e.obj_id)) {
            per_image.insert((e.scene_id, e.im_id), e.time_s as f64);
        }
        let s = stat(per_image.into_values().collect())?;
        return Some(Timing {
            source: "the CSV's time column (per image)".into(),
            attempts: estimates.len(),
            failed: 0,
            time_s_mean: Some(s.0),
            time_s_std: Some(s.1),
            perception_ms_mean: None,
            pose_ms_mean: None,
            pose_ms_std: None,
            coarse_ms_mean: None,
            refine_ms_mean: None,
            failure_reasons: Vec::new(),
        });
    }
    let num = |v: &serde_json::Value, path: &[&str]| -> Option<f64> {
        let mut cur = v;
        for p in path {
            cur = cur.get(*p)?;
        }
        cur.as_f64()
    };
    let ok: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|v| v.get("status").and_then(|s| s.as_str()) == Some("ok"))
        .collect();
    let collect = |path: &[&str]| -> Vec<f64> { ok.iter().filter_map(|v| num(v, path)).collect() };
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    for v in &lines {
        if v.get("status").and_then(|s| s.as_str()) != Some("ok") {
            let r = v
                .get("reason")
                .and_then(|s| s.as_str())
                .unwrap_or("(no reason given)");
            // The first clause names the stage; the rest carries per-image numbers.
            let key: String = r.split(':').next().unwrap_or(r).chars().take(120).collect();
            *reasons.entry(key).or_default() += 1;
        }
    }
    let mut reasons: Vec<(String, usize)> = reasons.into_iter().collect();
    reasons.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    reasons.truncate(5);
    let time = stat(collect(&["time_s"]));
    let pose = stat(collect(&["pose_times", "total_ms"]));
    Some(Timing {
        source: "results.jsonl (per image·object)".into(),
        attempts: lines.len(),
        failed: lines.len() - ok.len(),
        time_s_mean: time.map(|t| t.0),
        time_s_std: time.map(|t| t.1),
        perception_ms_mean: stat(collect(&["perception_ms"])).map(|t| t.0),
        pose_ms_mean: pose.map(|t| t.0),
        pose_ms_std: pose.map(|t| t.1),
        coarse_ms_mean: stat(collect(&["pose_times", "coarse_ms"])).map(|t| t.0),
        refine_ms_mean: stat(collect(&["pose_times", "refine_ms"])).map(|t| t.0),
        failure_reasons: reasons,
    })
}

struct Context<'a> {
    gt: &'a [GtEntry],
    geometry: &'a BTreeMap<u32, ObjectGeometry>,
    objects: &'a BTreeMap<u32, ObjectInfo>,
    diameters: BTreeMap<u32, f32>,
    symmetric: BTreeSet<u32>,
    filter: Option<BTreeSet<u32>>,
    cfg: &'a EvalConfig,
}

fn evaluate_method(
    ctx: &Context,
    input: &MethodInput,
    restrict: Option<&BTreeSet<u32>>,
) -> Result<MethodSummary, EvalError> {
    let mut estimates: Vec<Estimate> = Vec::new();
    let mut scope: BTreeSet<u32> = BTreeSet::new();
    for csv in &input.csvs {
        let rows = read_results_csv(csv)?;
        scope.extend(attempted_objects(csv, &rows));
        estimates.extend(rows);
    }
    scope.retain(|o| ctx.geometry.contains_key(o));
    if let Some(f) = &ctx.filter {
        scope.retain(|o| f.contains(o));
    }
    if let Some(r) = restrict {
        scope.retain(|o| r.contains(o));
    }
    let mut by_image: BTreeMap<(u32, u32), Vec<&Estimate>> = BTreeMap::new();
    for e in &estimates {
        by_image.entry((e.scene_id, e.im_id)).or_default().push(e);
    }
    // Group the ground truth by image so matching sees all instances of an image at once.
    let mut gt_by_image: BTreeMap<(u32, u32), Vec<&GtEntry>> = BTreeMap::new();
    for g in ctx.gt.iter().filter(|g| scope.contains(&g.gt.obj_id)) {
        gt_by_image
            .entry((g.scene_id, g.im_id))
            .or_default()
            .push(g);
    }
    let mut matched_count = 0usize;
    let mut jobs: Vec<(&GtEntry, Option<&Estimate>)> = Vec::new();
    for (key, entries) in &gt_by_image {
        let gts: Vec<GtInstance> = entries.iter().map(|g| g.gt.clone()).collect();
        let ests: Vec<&Estimate> = by_image
            .get(key)
            .map(|l| {
                l.iter()
                    .copied()
                    .filter(|e| scope.contains(&e.obj_id))
                    .collect()
            })
            .unwrap_or_default();
        let matched = match_image(&gts, &ests);
        matched_count += matched.iter().filter(|m| m.is_some()).count();
        jobs.extend(entries.iter().copied().zip(matched));
    }
    let in_scope = estimates
        .iter()
        .filter(|e| scope.contains(&e.obj_id))
        .count();
    let mut instances: Vec<InstanceEval> = jobs
        .par_iter()
        .map(|(g, e)| {
            let geometry = &ctx.geometry[&g.gt.obj_id];
            let mut inst =
                evaluate_instance(&g.gt, (g.scene_id, g.im_id, g.index), *e, geometry, ctx.cfg);
            if let (Some(est), Some(grasp)) = (
                inst.est,
                ctx.objects.get(&g.gt.obj_id).and_then(|o| o.grasp.as_ref()),
            ) {
                inst.picking = Some(grasp::picking_proxy(
                    grasp,
                    &est,
                    &inst.gt,
                    &ctx.cfg.picking,
                ));
            } else if inst.est.is_none()
                && ctx
                    .objects
                    .get(&g.gt.obj_id)
                    .is_some_and(|o| o.grasp.is_some())
            {
                inst.picking = Some(false);
            }
            inst
        })
        .collect();
    instances.sort_by_key(|i| (i.obj_id, i.scene_id, i.im_id, i.gt_index));
    let metrics = |f: &dyn Fn(&InstanceEval) -> bool| {
        let list: Vec<&InstanceEval> = instances.iter().filter(|i| f(i)).collect();
        Metrics::from_instances(&list, &ctx.diameters, &ctx.symmetric, ctx.cfg)
    };
    let objects: BTreeMap<u32, Metrics> = scope
        .iter()
        .map(|&o| (o, metrics(&|i| i.obj_id == o)))
        .collect();
    let mut categories: BTreeMap<String, Metrics> = BTreeMap::new();
    let cats: BTreeSet<String> = scope
        .iter()
        .filter_map(|o| ctx.objects.get(o).and_then(|i| i.category.clone()))
        .collect();
    for c in cats {
        let m = metrics(&|i| {
            ctx.objects
                .get(&i.obj_id)
                .and_then(|o| o.category.as_deref())
                == Some(c.as_str())
        });
        categories.insert(c, m);
    }
    let estimate_config = input.csvs.first().and_then(|csv| {
        std::fs::read_to_string(csv.with_extension("config.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
    });
    Ok(MethodSummary {
        csvs: input.csvs.iter().map(|p| p.display().to_string()).collect(),
        all: metrics(&|_| true),
        objects,
        categories,
        timing: timing(&input.csvs, &estimates, &scope),
        unmatched_estimates: in_scope - matched_count,
        estimate_config,
        instances,
    })
}

/// Runs the whole evaluation (no files written; see [`super::report::write_all`]).
pub fn evaluate(
    ds: &Dataset,
    request: &EvalRequest,
    cfg: &EvalConfig,
) -> Result<Summary, EvalError> {
    let mut warnings = Vec::new();
    let scenes: Vec<u32> = match &request.scenes {
        Some(s) => s.clone(),
        None => ds.scenes(request.split),
    };
    let mut gt: Vec<GtEntry> = Vec::new();
    let mut used_scenes = Vec::new();
    for &scene_id in &scenes {
        let Some(scene) = ds.scene_gt(request.split, scene_id)? else {
            warnings.push(format!(
                "scene {scene_id} has no scene_gt.json; not evaluated"
            ));
            continue;
        };
        used_scenes.push(scene_id);
        for (im_id, list) in scene {
            if request
                .images
                .as_ref()
                .is_some_and(|set| !set.contains(&(scene_id, im_id)))
            {
                continue;
            }
            for (index, g) in list.into_iter().enumerate() {
                gt.push(GtEntry {
                    scene_id,
                    im_id,
                    index,
                    gt: g,
                });
            }
        }
    }
    if gt.is_empty() {
        return Err(EvalError::NoGroundTruth {
            split: request.split.dir_name().into(),
            path: ds.root.join(request.split.dir_name()),
        });
    }
    let filter: Option<BTreeSet<u32>> = request
        .objects
        .as_ref()
        .map(|o| o.iter().copied().collect());
    let gt_objects: BTreeSet<u32> = gt
        .iter()
        .map(|g| g.gt.obj_id)
        .filter(|o| filter.as_ref().is_none_or(|f| f.contains(o)))
        .collect();
    let info_path = ds.root.join("models").join("models_info.json");
    let raw_info: serde_json::Value = std::fs::read_to_string(&info_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let categories = read_categories(ds);
    // The ROI each object was estimated with, from the methods' CSVs in command-line order.
    let all_csvs: Vec<PathBuf> = request
        .methods
        .iter()
        .flat_map(|m| m.csvs.iter().cloned())
        .collect();
    let mut geometry = BTreeMap::new();
    let mut objects = BTreeMap::new();
    for &obj in &gt_objects {
        let (geo, mesh) = load_geometry(ds, obj, &raw_info, cfg)?;
        let (rigid, grasp, problem) =
            match grasp::rigid_part(ds, &mesh.positions, obj, request.roi.as_ref(), &all_csvs) {
                Ok(part) => {
                    let g = grasp::plan_grasp(obj, &part.bounds, &cfg.grasp);
                    (Some(part), Some(g), None)
                }
                Err(e) => {
                    warnings.push(format!("object {obj}: no grasp for the picking proxy: {e}"));
                    (None, None, Some(e.to_string()))
                }
            };
        objects.insert(
            obj,
            ObjectInfo {
                category: categories.get(&obj).cloned(),
                diameter_mm: geo.diameter_m * 1000.0,
                symmetric: geo.is_symmetric(),
                rigid_part: rigid,
                grasp,
                grasp_problem: problem,
            },
        );
        geometry.insert(obj, geo);
    }
    let ctx = Context {
        gt: &gt,
        geometry: &geometry,
        objects: &objects,
        diameters: geometry.iter().map(|(k, g)| (*k, g.diameter_m)).collect(),
        symmetric: geometry
            .iter()
            .filter(|(_, g)| g.is_symmetric())
            .map(|(k, _)| *k)
            .collect(),
        filter,
        cfg,
    };
    let mut run = |list: &[MethodInput],
                   restrict: Option<&BTreeSet<u32>>|
     -> Result<(Vec<String>, BTreeMap<String, MethodSummary>), EvalError> {
        let mut order = Vec::new();
        let mut out = BTreeMap::new();
        for m in list {
            let s = evaluate_method(&ctx, m, restrict)?;
            if s.all.n == 0 {
                warnings.push(format!(
                    "{}: no ground-truth instance of its objects in the selected scenes",
                    m.name
                ));
            }
            order.push(m.name.clone());
            out.insert(m.name.clone(), s);
        }
        Ok((order, out))
    };
    let (method_order, methods) = run(&request.methods, None)?;
    let (transfer_order, transfer) = run(&request.transfer, None)?;
    let (w_r_order, w_r) = run(&request.w_r, None)?;
    let transfer_baseline = match (request.methods.first(), transfer.is_empty()) {
        (Some(first), false) => {
            let targets: BTreeSet<u32> = transfer
                .values()
                .flat_map(|s| s.objects.keys().copied())
                .collect();
            Some(evaluate_method(&ctx, first, Some(&targets))?)
        }
        _ => None,
    };
    Ok(Summary {
        dataset: ds.root.display().to_string(),
        split: request.split,
        config: cfg.clone(),
        method_order,
        methods,
        transfer_order,
        transfer,
        transfer_baseline,
        w_r_order,
        w_r,
        objects,
        scenes: used_scenes,
        warnings,
    })
}
