//! The evaluation run: ground truth of a split, each method's results CSV (plus the
//! `results.jsonl` and `.config.json` that `partpose estimate` writes beside it), per-instance
//! metrics and their aggregates per object, category and method — everything `summary.json`
//! holds.
//!
//! A method is scored on the objects it was run on (those in its CSV or its results.jsonl),
//! over every ground-truth instance of those objects in the selected scenes; an object whose
//! every attempt failed still counts, since results.jsonl records the attempts.
//!
//! Articulated objects (those with `models/obj_XXXXXX.urdf`) also get per-part and per-joint
//! tables ([`ArticulatedTables`]) from the part and joint errors `estimate` wrote into
//! results.jsonl ([`articulated_tables`]).

use super::articulated::{ArticulatedSummary, JointRow, PartError, PartRow};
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
    /// Per-part and per-joint tables of the articulated objects in scope; `None` when none is
    /// articulated. Absent from older summary.json files, hence the default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub articulated: Option<ArticulatedTables>,
    /// Success by the runner-up's margin; `None` when no results.jsonl line of the method
    /// records a runner-up (articulated objects, or an older `estimate`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin_bands: Option<Vec<MarginBand>>,
    #[serde(skip)]
    pub instances: Vec<InstanceEval>,
}

/// A method's articulated results, rows sorted by object then part or joint name
/// ([`super::articulated::ArticulatedSummary`]). Part rows: n counts the ground-truth parts of
/// the pairs results.jsonl records (a failed pair's parts are failures); joint rows are over
/// the estimated pairs only, since a failed pair has no joint state to compare.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArticulatedTables {
    pub parts: Vec<PartRow>,
    pub joints: Vec<JointRow>,
}

/// What the articulated tables need of an object's URDF, read once per object.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArticulatedParts {
    /// Link (part) names in URDF order: the parts a failed pair misses.
    pub links: Vec<String>,
    /// Each movable joint's report unit ("deg" or "mm", [`crate::articulated::Joint::unit`]).
    pub joint_units: BTreeMap<String, String>,
}

impl ArticulatedParts {
    pub fn of(model: &crate::articulated::Articulated) -> ArticulatedParts {
        ArticulatedParts {
            links: model.links.iter().map(|l| l.name.clone()).collect(),
            joint_units: model
                .joints
                .iter()
                .filter(|j| j.is_movable())
                .map(|j| (j.name.clone(), j.unit().to_string()))
                .collect(),
        }
    }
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

/// The results.jsonl lines beside a results CSV (none when it has no journal); a line that
/// does not parse (a torn last line) is skipped.
fn read_journal(csv: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(csv.with_extension("jsonl"))
        .map(|text| {
            text.lines()
                .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                .collect()
        })
        .unwrap_or_default()
}

fn line_obj_id(v: &serde_json::Value) -> Option<u32> {
    v.get("obj_id")
        .and_then(|x| x.as_u64())
        .and_then(|id| u32::try_from(id).ok())
}

/// The objects a results CSV was run on: its rows' objects plus every object its journal
/// names (attempts that failed leave no CSV row).
fn attempted_objects(journal: &[serde_json::Value], estimates: &[Estimate]) -> BTreeSet<u32> {
    let mut out: BTreeSet<u32> = estimates.iter().map(|e| e.obj_id).collect();
    out.extend(journal.iter().filter_map(line_obj_id));
    out
}

fn timing(
    journal: &[serde_json::Value],
    estimates: &[Estimate],
    objects: &BTreeSet<u32>,
) -> Option<Timing> {
    let lines: Vec<&serde_json::Value> = journal
        .iter()
        .filter(|v| line_obj_id(v).is_some_and(|id| objects.contains(&id)))
        .collect();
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
        .copied()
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

/// The part of a results.jsonl line's `articulated` field the tables read: only these
/// fields, so lines of an older or newer `estimate` that differ elsewhere still parse.
#[derive(Deserialize)]
struct JournalArticulated {
    #[serde(default)]
    parts: Vec<JournalPart>,
    #[serde(default)]
    joint_errors: BTreeMap<String, f64>,
}

#[derive(Deserialize)]
struct JournalPart {
    link: String,
    /// `None` when the pair had no usable ground truth.
    #[serde(default)]
    error: Option<PartError>,
}

/// A part's success under the evaluation's thresholds. At the project's thresholds it is the
/// line's own flag, which `estimate` judged in metres and radians before the errors were
/// converted to mm and degrees (so a part exactly at a threshold is judged as a rigid object
/// is); other thresholds are applied to the converted errors.
fn part_success(e: &PartError, cfg: &EvalConfig) -> bool {
    if cfg.success_t_m == super::SUCCESS_T_M && cfg.success_r_rad == super::SUCCESS_R_RAD {
        e.success
    } else {
        ((e.trans_err_mm / 1000.0) as f32) <= cfg.success_t_m
            && (e.rot_err_deg.to_radians() as f32) <= cfg.success_r_rad
    }
}

fn line_key(v: &serde_json::Value) -> Option<(u32, u32, u32)> {
    let id = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_u64())
            .and_then(|x| u32::try_from(x).ok())
    };
    Some((id("scene_id")?, id("im_id")?, id("obj_id")?))
}

fn line_ok(v: &serde_json::Value) -> bool {
    v.get("status").and_then(|s| s.as_str()) == Some("ok")
}

/// One results.jsonl line per (scene_id, im_id, obj_id) that `keep` accepts: when several CSVs
/// of a method record a pair, the ok line with the highest score (the estimate evaluated), else
/// a failed one.
fn line_per_pair(
    journal: &[serde_json::Value],
    keep: impl Fn((u32, u32, u32)) -> bool,
) -> BTreeMap<(u32, u32, u32), &serde_json::Value> {
    let score = |v: &serde_json::Value| {
        v.get("score")
            .and_then(|x| x.as_f64())
            .unwrap_or(f64::NEG_INFINITY)
    };
    let mut chosen: BTreeMap<(u32, u32, u32), &serde_json::Value> = BTreeMap::new();
    for v in journal {
        let Some(key) = line_key(v).filter(|&k| keep(k)) else {
            continue;
        };
        let better = match chosen.get(&key) {
            None => true,
            Some(old) => match (line_ok(old), line_ok(v)) {
                (false, true) => true,
                (true, true) => score(v) > score(old),
                _ => false,
            },
        };
        if better {
            chosen.insert(key, v);
        }
    }
    chosen
}

/// The articulated tables of one method from its results.jsonl lines (`journal`), over the
/// objects in `scope` that `models` knows (the articulated ones whose URDF loaded), and the
/// (scene_id, im_id, obj_id) pairs of `gt_pairs` (the selected images whose ground truth has
/// joint states: a part can only be scored against them). `None` when no object in scope is
/// articulated.
///
/// Per pair: an `ok` line with an `articulated` field adds every part that has an error and
/// every joint error (in its URDF joint's unit); a failed line adds every link of the model as
/// a missing part and no joint error, so joint statistics are over the estimated pairs. An ok
/// line without `articulated` (its joint search could not use the ground truth, see its
/// `gt_problem`) adds nothing, like a part without an error. When several CSVs of a method
/// record one pair, the ok line with the highest score counts, as for rigid estimates. Joints
/// the URDF does not have and unreadable `articulated` fields become `warnings`.
pub fn articulated_tables(
    journal: &[serde_json::Value],
    models: &BTreeMap<u32, ArticulatedParts>,
    scope: &BTreeSet<u32>,
    gt_pairs: &BTreeSet<(u32, u32, u32)>,
    cfg: &EvalConfig,
    warnings: &mut Vec<String>,
) -> Option<ArticulatedTables> {
    if !scope.iter().any(|o| models.contains_key(o)) {
        return None;
    }
    let chosen = line_per_pair(journal, |key| {
        scope.contains(&key.2) && models.contains_key(&key.2) && gt_pairs.contains(&key)
    });
    let mut acc = ArticulatedSummary::new();
    let mut unreadable: BTreeMap<u32, usize> = BTreeMap::new();
    let mut unknown_joints: BTreeSet<(u32, String)> = BTreeSet::new();
    for (&(_, _, obj_id), v) in &chosen {
        // Filtered above: every chosen line's object has a model.
        let Some(model) = models.get(&obj_id) else {
            continue;
        };
        if !line_ok(v) {
            for link in &model.links {
                acc.add_missing(obj_id, link);
            }
            continue;
        }
        let Some(raw) = v.get("articulated").filter(|a| !a.is_null()) else {
            continue;
        };
        let Ok(line) = serde_json::from_value::<JournalArticulated>(raw.clone()) else {
            *unreadable.entry(obj_id).or_default() += 1;
            continue;
        };
        for part in &line.parts {
            if let Some(e) = &part.error {
                let judged = PartError {
                    success: part_success(e, cfg),
                    ..*e
                };
                acc.add(obj_id, &part.link, &judged);
            }
        }
        for (joint, err) in &line.joint_errors {
            match model.joint_units.get(joint) {
                Some(unit) => acc.add_joint(obj_id, joint, unit, *err),
                None => {
                    unknown_joints.insert((obj_id, joint.clone()));
                }
            }
        }
    }
    for (obj_id, count) in unreadable {
        warnings.push(format!(
            "object {obj_id}: {count} results.jsonl line(s) with an unreadable `articulated` \
             field; left out of the articulated tables"
        ));
    }
    for (obj_id, joint) in unknown_joints {
        warnings.push(format!(
            "object {obj_id}: results.jsonl has errors of joint '{joint}', which is not a \
             movable joint of the object's URDF (results of another model?); left out of the \
             joint table"
        ));
    }
    let (parts, joints) = acc.finish();
    Some(ArticulatedTables { parts, joints })
}

struct Context<'a> {
    gt: &'a [GtEntry],
    /// The articulated objects whose URDF loaded.
    articulated: &'a BTreeMap<u32, ArticulatedParts>,
    /// The (scene_id, im_id, obj_id) of the selected ground truth with joint states.
    joint_gt: BTreeSet<(u32, u32, u32)>,
    geometry: &'a BTreeMap<u32, ObjectGeometry>,
    objects: &'a BTreeMap<u32, ObjectInfo>,
    diameters: BTreeMap<u32, f32>,
    symmetric: BTreeSet<u32>,
    filter: Option<BTreeSet<u32>>,
    cfg: &'a EvalConfig,
}

/// One method's summary; its non-fatal problems (prefixed with its name) go to `warnings`.
fn evaluate_method(
    ctx: &Context,
    input: &MethodInput,
    restrict: Option<&BTreeSet<u32>>,
    warnings: &mut Vec<String>,
) -> Result<MethodSummary, EvalError> {
    let mut estimates: Vec<Estimate> = Vec::new();
    let mut scope: BTreeSet<u32> = BTreeSet::new();
    // Read once: the scope, the timings and the articulated tables all come from it.
    let mut journal: Vec<serde_json::Value> = Vec::new();
    for csv in &input.csvs {
        let rows = read_results_csv(csv)?;
        let lines = read_journal(csv);
        scope.extend(attempted_objects(&lines, &rows));
        estimates.extend(rows);
        journal.extend(lines);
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
    let mut articulated_warnings = Vec::new();
    let articulated = articulated_tables(
        &journal,
        ctx.articulated,
        &scope,
        &ctx.joint_gt,
        ctx.cfg,
        &mut articulated_warnings,
    );
    warnings.extend(
        articulated_warnings
            .into_iter()
            .map(|w| format!("{}: {w}", input.name)),
    );
    Ok(MethodSummary {
        csvs: input.csvs.iter().map(|p| p.display().to_string()).collect(),
        all: metrics(&|_| true),
        objects,
        categories,
        timing: timing(&journal, &estimates, &scope),
        unmatched_estimates: in_scope - matched_count,
        estimate_config,
        articulated,
        margin_bands: margin_bands(&journal, &instances, &ctx.cfg.margin_band_edges),
        instances,
    })
}

/// The estimates whose runner-up's margin (results.jsonl's `runner_up.margin`, score points)
/// lies in `[from, to)`, and how many of them succeed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarginBand {
    /// `None`: no lower (upper) edge.
    pub from: Option<f32>,
    pub to: Option<f32>,
    pub instances: usize,
    pub successes: usize,
}

impl MarginBand {
    /// The band's range as a report writes it: "< 1", "1–2", "≥ 2".
    pub fn range(&self) -> String {
        match (self.from, self.to) {
            (None, Some(to)) => format!("< {to}"),
            (Some(from), Some(to)) => format!("{from}–{to}"),
            (Some(from), None) => format!("≥ {from}"),
            (None, None) => "any".into(),
        }
    }
}

/// Success of the matched `instances` by the margin their results.jsonl line (`journal`, one
/// per pair as [`line_per_pair`] picks it) records, in the bands `edges` (ascending) cut;
/// `None` when no line records a margin.
fn margin_bands(
    journal: &[serde_json::Value],
    instances: &[InstanceEval],
    edges: &[f32],
) -> Option<Vec<MarginBand>> {
    let margins: BTreeMap<(u32, u32, u32), f32> = line_per_pair(journal, |_| true)
        .into_iter()
        .filter_map(|(key, v)| Some((key, v.get("runner_up")?.get("margin")?.as_f64()? as f32)))
        .collect();
    if margins.is_empty() {
        return None;
    }
    let mut bands: Vec<MarginBand> = (0..=edges.len())
        .map(|b| MarginBand {
            from: b.checked_sub(1).map(|i| edges[i]),
            to: edges.get(b).copied(),
            instances: 0,
            successes: 0,
        })
        .collect();
    for inst in instances.iter().filter(|i| i.est.is_some()) {
        let Some(&m) = margins.get(&(inst.scene_id, inst.im_id, inst.obj_id)) else {
            continue;
        };
        let band = &mut bands[edges.iter().take_while(|&&e| m >= e).count()];
        band.instances += 1;
        band.successes += usize::from(inst.success);
    }
    Some(bands)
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
    // Each articulated object's URDF once, for its part names and joint units.
    let mut articulated = BTreeMap::new();
    for &obj in &gt_objects {
        let Some(path) = ds.urdf_path(obj) else {
            continue;
        };
        match crate::articulated::urdf::load(&path) {
            Ok(model) => {
                articulated.insert(obj, ArticulatedParts::of(&model));
            }
            Err(e) => warnings.push(format!(
                "object {obj}: its URDF does not load ({e}); left out of the articulated tables"
            )),
        }
    }
    let ctx = Context {
        gt: &gt,
        articulated: &articulated,
        joint_gt: gt
            .iter()
            .filter(|g| !g.gt.joint_states.is_empty())
            .map(|g| (g.scene_id, g.im_id, g.gt.obj_id))
            .collect(),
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
            let s = evaluate_method(&ctx, m, restrict, &mut warnings)?;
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
            // Its warnings repeat the first method's.
            Some(evaluate_method(
                &ctx,
                first,
                Some(&targets),
                &mut Vec::new(),
            )?)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::batch::{ArticulatedLine, Line, PartLine};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9
    }

    fn err(rot_err_deg: f64, trans_err_mm: f64, iou_3d: f64, success: bool) -> PartError {
        PartError {
            rot_err_deg,
            trans_err_mm,
            iou_3d,
            success,
        }
    }

    /// A line's parts: link name and error.
    type Parts<'a> = Vec<(&'a str, Option<PartError>)>;

    /// A results.jsonl line as `estimate` writes it (its own struct, serialised), so the
    /// reader is checked against the writer's format.
    fn line(
        (scene_id, im_id, obj_id): (u32, u32, u32),
        score: Option<f32>,
        articulated: Option<(Parts, Vec<(&str, f64)>)>,
    ) -> serde_json::Value {
        let articulated = articulated.map(|(parts, joints)| ArticulatedLine {
            anchor: "base".into(),
            parts: parts
                .into_iter()
                .enumerate()
                .map(|(i, (link, error))| PartLine {
                    link: link.into(),
                    part_id: 100 * obj_id + i as u32 + 1,
                    camera_from_part: crate::geometry::Pose::IDENTITY,
                    error,
                })
                .collect(),
            joint_states_gt: None,
            joint_errors: joints
                .into_iter()
                .map(|(n, e)| (n.to_string(), e))
                .collect(),
            score_before: 0.5,
            score: 0.6,
            score_at_truth: None,
            evaluations: 10,
            time_ms: 1.0,
        });
        let l = Line {
            pair: 0,
            scene_id,
            im_id,
            obj_id,
            status: if score.is_some() { "ok" } else { "failed" }.into(),
            reason: score.is_none().then(|| "pose: no hypothesis".to_string()),
            method: "partpose".into(),
            roi: None,
            roi_source: None,
            score,
            camera_from_object: None,
            hypotheses: 0,
            refined: 0,
            perception_ms: 0.0,
            p_camera_mm: None,
            mask_px: None,
            pose_times: None,
            time_s: 0.1,
            t_err_mm: None,
            r_err_rad: None,
            score_at_truth: None,
            breakdown: None,
            breakdown_at_truth: None,
            gt_problem: None,
            rescoring_decimated: None,
            joint_states: None,
            articulated,
            warnings: Vec::new(),
            keypoint_matches: Vec::new(),
            runner_up: None,
        };
        serde_json::to_value(&l).expect("a line serialises")
    }

    /// Object 7: links base and lid, a revolute hinge and a prismatic slide.
    fn models() -> BTreeMap<u32, ArticulatedParts> {
        BTreeMap::from([(
            7,
            ArticulatedParts {
                links: vec!["base".into(), "lid".into()],
                joint_units: BTreeMap::from([
                    ("hinge".into(), "deg".into()),
                    ("slide".into(), "mm".into()),
                ]),
            },
        )])
    }

    #[test]
    fn articulated_tables_count_failed_pairs_as_missing_parts_and_skip_what_is_out_of_scope() {
        let journal = vec![
            // Scene 1, image 1: both parts estimated.
            line(
                (1, 1, 7),
                Some(0.9),
                Some((
                    vec![
                        ("base", Some(err(2.0, 10.0, 0.8, true))),
                        ("lid", Some(err(10.0, 40.0, 0.3, false))),
                    ],
                    vec![("hinge", 4.0), ("slide", 5.0)],
                )),
            ),
            // Image 2, twice (two CSVs): the higher score counts, the 0.2 line does not.
            line(
                (1, 2, 7),
                Some(0.2),
                Some((
                    vec![("base", Some(err(90.0, 500.0, 0.0, false)))],
                    vec![("hinge", 90.0)],
                )),
            ),
            line(
                (1, 2, 7),
                Some(0.8),
                Some((
                    vec![
                        ("base", Some(err(4.0, 20.0, 0.6, true))),
                        ("lid", Some(err(6.0, 20.0, 0.55, true))),
                    ],
                    vec![("hinge", 2.0), ("slide", 7.0), ("ghost", 1.0)],
                )),
            ),
            // Image 3 failed: both parts missing, no joint error.
            line((1, 3, 7), None, None),
            // Image 4 has no ground-truth joint states (not in gt_pairs): ignored.
            line(
                (1, 4, 7),
                Some(0.9),
                Some((vec![("base", Some(err(80.0, 80.0, 0.0, false)))], vec![])),
            ),
            line((1, 5, 7), None, None),
            // Image 6: ok, but the joint search could not use the truth (no `articulated`).
            line((1, 6, 7), Some(0.7), None),
            // Object 5 is rigid (no model), object 9 out of scope.
            line((1, 1, 5), Some(0.9), None),
            line((1, 1, 9), None, None),
        ];
        let gt_pairs: BTreeSet<(u32, u32, u32)> = [
            (1, 1, 7),
            (1, 2, 7),
            (1, 3, 7),
            (1, 6, 7),
            (1, 1, 5),
            (1, 1, 9),
        ]
        .into();
        let mut models = models();
        models.insert(9, models[&7].clone());
        let scope: BTreeSet<u32> = [5, 7].into();
        let mut warnings = Vec::new();
        let t = articulated_tables(
            &journal,
            &models,
            &scope,
            &gt_pairs,
            &EvalConfig::default(),
            &mut warnings,
        )
        .expect("object 7 is articulated");

        let keys: Vec<(u32, &str)> = t
            .parts
            .iter()
            .map(|r| (r.obj_id, r.part.as_str()))
            .collect();
        assert_eq!(keys, [(7, "base"), (7, "lid")]);
        // base: images 1 and 2 estimated, 3 missing: n = 3. Success 2/3; rot 2, 4: mean 3,
        // median (upper middle) 4; trans 10, 20: mean 15, median 20; IoU 0.8, 0.6: mean 0.7,
        // both ≥ 0.25 and ≥ 0.5: 2/3.
        let base = &t.parts[0];
        assert_eq!((base.n, base.estimated), (3, 2));
        assert!(close(base.success_rate, 2.0 / 3.0));
        assert_eq!(base.rot_err_deg_mean, Some(3.0));
        assert_eq!(base.rot_err_deg_median, Some(4.0));
        assert_eq!(base.trans_err_mm_mean, Some(15.0));
        assert_eq!(base.trans_err_mm_median, Some(20.0));
        assert!(close(base.iou_3d_mean.unwrap_or(f64::NAN), 0.7));
        assert!(close(base.iou25_rate, 2.0 / 3.0));
        assert!(close(base.iou50_rate, 2.0 / 3.0));
        // lid: success 1/3; rot 10, 6: mean 8, median 10; trans 40, 20: mean 30, median 40;
        // IoU 0.3, 0.55: mean 0.425, ≥ 0.25 2/3, ≥ 0.5 1/3.
        let lid = &t.parts[1];
        assert_eq!((lid.n, lid.estimated), (3, 2));
        assert!(close(lid.success_rate, 1.0 / 3.0));
        assert_eq!(lid.rot_err_deg_median, Some(10.0));
        assert_eq!(lid.trans_err_mm_mean, Some(30.0));
        assert_eq!(lid.trans_err_mm_median, Some(40.0));
        assert!(close(lid.iou_3d_mean.unwrap_or(f64::NAN), 0.425));
        assert!(close(lid.iou25_rate, 2.0 / 3.0));
        assert!(close(lid.iou50_rate, 1.0 / 3.0));

        // Joints over the two estimated pairs only: hinge 4, 2 → mean 3, median 4 (deg);
        // slide 5, 7 → mean 6, median 7 (mm). "ghost" is not in the URDF: a warning.
        let joints: Vec<(&str, &str, usize, f64, f64)> = t
            .joints
            .iter()
            .map(|r| {
                (
                    r.joint.as_str(),
                    r.unit.as_str(),
                    r.n,
                    r.err_mean,
                    r.err_median,
                )
            })
            .collect();
        assert_eq!(
            joints,
            [("hinge", "deg", 2, 3.0, 4.0), ("slide", "mm", 2, 6.0, 7.0)]
        );
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(warnings[0].contains("'ghost'"), "{warnings:?}");
    }

    #[test]
    fn articulated_tables_are_none_without_an_articulated_object_in_scope() {
        let journal = vec![line((1, 1, 5), Some(0.9), None)];
        let gt: BTreeSet<(u32, u32, u32)> = [(1, 1, 5), (1, 1, 7)].into();
        let scope: BTreeSet<u32> = [5].into();
        let cfg = EvalConfig::default();
        let mut warnings = Vec::new();
        let t = articulated_tables(&journal, &models(), &scope, &gt, &cfg, &mut warnings);
        assert_eq!(t, None);
        // In scope but without any line: tables, empty.
        let scope: BTreeSet<u32> = [5, 7].into();
        let t = articulated_tables(&journal, &models(), &scope, &gt, &cfg, &mut warnings);
        assert_eq!(
            t,
            Some(ArticulatedTables {
                parts: vec![],
                joints: vec![]
            })
        );
        assert!(warnings.is_empty());
    }

    #[test]
    fn articulated_success_follows_the_evaluation_thresholds() {
        // 25 mm and 10°: a success at the defaults (30 mm, 0.3 rad), a failure at 20 mm; and
        // the line's own flag is kept at the defaults even where the converted errors would
        // say otherwise (it was judged before rounding).
        let journal = vec![
            line(
                (1, 1, 7),
                Some(0.9),
                Some((vec![("base", Some(err(10.0, 25.0, 0.5, true)))], vec![])),
            ),
            line(
                (1, 2, 7),
                Some(0.9),
                Some((vec![("base", Some(err(10.0, 30.0, 0.5, false)))], vec![])),
            ),
        ];
        let gt: BTreeSet<(u32, u32, u32)> = [(1, 1, 7), (1, 2, 7)].into();
        let scope: BTreeSet<u32> = [7].into();
        let rate = |cfg: &EvalConfig| {
            articulated_tables(&journal, &models(), &scope, &gt, cfg, &mut Vec::new())
                .map(|t| t.parts[0].success_rate)
        };
        assert_eq!(rate(&EvalConfig::default()), Some(0.5));
        let strict = EvalConfig {
            success_t_m: 0.020,
            ..EvalConfig::default()
        };
        assert_eq!(rate(&strict), Some(0.0));
        let loose = EvalConfig {
            success_t_m: 0.040,
            ..EvalConfig::default()
        };
        assert_eq!(rate(&loose), Some(1.0));
    }

    #[test]
    fn method_summaries_without_articulated_omit_the_field_and_older_json_reads_back() {
        let cfg = EvalConfig::default();
        let all = Metrics::from_instances(&[], &BTreeMap::new(), &BTreeSet::new(), &cfg);
        let m = MethodSummary {
            csvs: vec![],
            all,
            objects: BTreeMap::new(),
            categories: BTreeMap::new(),
            timing: None,
            unmatched_estimates: 0,
            estimate_config: None,
            articulated: None,
            margin_bands: None,
            instances: vec![],
        };
        let json = serde_json::to_value(&m).expect("serialises");
        assert!(json.get("articulated").is_none());
        let back: MethodSummary = serde_json::from_value(json).expect("reads back");
        assert_eq!(back, m);
    }
}
