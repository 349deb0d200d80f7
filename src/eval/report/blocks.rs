//! The report's content as [`Block`]s: Table II and its companions from the summary.

use super::{Block, ReportInputs};
use crate::eval::articulated::{joint_cells, part_cells, JOINT_HEADER, PART_HEADER};
use crate::eval::summary::{ArticulatedTables, MarginBand};
use crate::eval::{EvalConfig, MethodSummary, Metrics, Summary};
use std::path::{Path, PathBuf};

fn pct(v: f64) -> String {
    format!("{:.1}%", 100.0 * v)
}

fn pm(mean: Option<f64>, std: Option<f64>, digits: usize) -> String {
    match (mean, std) {
        (Some(m), Some(s)) => format!("{m:.digits$} ± {s:.digits$}"),
        _ => "—".into(),
    }
}

pub(super) fn opt_pct(v: Option<f64>) -> String {
    v.map(pct).unwrap_or_else(|| "—".into())
}

/// Marks the largest value of each numeric column (from `first_col`) bold, as the paper
/// underlines the best method.
fn bold_best(rows: &mut [Vec<String>], first_col: usize, values: &[Vec<Option<f64>>]) {
    if rows.len() < 2 {
        return;
    }
    let cols = values.first().map(|v| v.len()).unwrap_or(0);
    for c in 0..cols {
        let best = values
            .iter()
            .filter_map(|r| r.get(c).copied().flatten())
            .fold(f64::NEG_INFINITY, f64::max);
        if !best.is_finite() {
            continue;
        }
        for (r, vals) in rows.iter_mut().zip(values) {
            if vals.get(c).copied().flatten() == Some(best) {
                if let Some(cell) = r.get_mut(first_col + c) {
                    *cell = format!("**{cell}**");
                }
            }
        }
    }
}

/// Columns of Table II: every object, then every category, then all.
pub(super) struct Columns {
    objects: Vec<u32>,
    categories: Vec<String>,
}

impl Columns {
    /// Categories in the order of their first object (the paper's Pouch, Cable, String).
    pub(super) fn of<'a>(
        summaries: impl Iterator<Item = &'a MethodSummary> + Clone,
        info: &std::collections::BTreeMap<u32, crate::eval::summary::ObjectInfo>,
    ) -> Columns {
        let objects: std::collections::BTreeSet<u32> = summaries
            .clone()
            .flat_map(|m| m.objects.keys().copied())
            .collect();
        let present: std::collections::BTreeSet<String> = summaries
            .flat_map(|m| m.categories.keys().cloned())
            .collect();
        let mut categories: Vec<String> = Vec::new();
        for o in info.values() {
            if let Some(c) = &o.category {
                if present.contains(c) && !categories.contains(c) {
                    categories.push(c.clone());
                }
            }
        }
        Columns {
            objects: objects.into_iter().collect(),
            categories,
        }
    }

    pub(super) fn header(&self, first: &str) -> Vec<String> {
        let mut h = vec![first.to_string()];
        h.extend(self.objects.iter().map(|o| format!("obj {o}")));
        h.extend(self.categories.iter().cloned());
        h.push("All".into());
        h
    }

    pub(super) fn values(
        &self,
        m: &MethodSummary,
        f: &dyn Fn(&Metrics) -> Option<f64>,
    ) -> Vec<Option<f64>> {
        let mut v: Vec<Option<f64>> = self
            .objects
            .iter()
            .map(|o| m.objects.get(o).and_then(f))
            .collect();
        v.extend(
            self.categories
                .iter()
                .map(|c| m.categories.get(c).and_then(f)),
        );
        v.push(f(&m.all));
        v
    }
}

/// One Table II block: a row per (name, summary), a column per object / category / all.
fn rate_table(
    rows_in: &[(String, &MethodSummary)],
    cols: &Columns,
    first: &str,
    f: &dyn Fn(&Metrics) -> Option<f64>,
) -> Block {
    let mut rows = Vec::new();
    let mut values = Vec::new();
    for (name, m) in rows_in {
        let v = cols.values(m, f);
        let mut row = vec![name.clone()];
        row.extend(v.iter().map(|x| opt_pct(*x)));
        rows.push(row);
        values.push(v);
    }
    bold_best(&mut rows, 1, &values);
    Block::Table(cols.header(first), rows)
}

fn object_legend(summary: &Summary, objects: &[u32]) -> String {
    let parts: Vec<String> = objects
        .iter()
        .map(|o| {
            let info = summary.objects.get(o);
            let cat = info
                .and_then(|i| i.category.clone())
                .unwrap_or_else(|| "—".into());
            let n = summary
                .methods
                .values()
                .filter_map(|m| m.objects.get(o))
                .map(|m| m.n)
                .max()
                .unwrap_or(0);
            format!("obj {o} = {cat} (n = {n})")
        })
        .collect();
    format!("Objects: {}.", parts.join("; "))
}
pub(super) fn method_rows<'a>(
    order: &[String],
    map: &'a std::collections::BTreeMap<String, MethodSummary>,
) -> Vec<(String, &'a MethodSummary)> {
    order
        .iter()
        .filter_map(|n| map.get(n).map(|m| (n.clone(), m)))
        .collect()
}

/// The confidence section: each method's success in the bands of the runner-up's margin
/// (every method's bands have the same edges, the evaluation's).
fn margin_blocks(methods: &[(&String, &Vec<MarginBand>)]) -> Vec<Block> {
    let Some((_, first)) = methods.first() else {
        return Vec::new();
    };
    let mut header = vec!["Method".to_string()];
    header.extend(first.iter().map(|band| format!("margin {}", band.range())));
    let rows = methods
        .iter()
        .map(|(name, bands)| {
            let mut row = vec![name.to_string()];
            row.extend(bands.iter().map(|band| match band.instances {
                0 => "—".into(),
                n => format!(
                    "{} / {n} ({:.0} %)",
                    band.successes,
                    100.0 * band.successes as f64 / n as f64
                ),
            }));
            row
        })
        .collect();
    vec![
        Block::Heading(2, "Confidence: success by the runner-up's margin".into()),
        Block::Paragraph(
            "Successful estimates of each band of the margin (score points) between the \
             estimate and its runner-up, the best final candidate in another basin \
             (`runner_up` in results.jsonl; rigid objects only). A small margin means the image \
             left the choice between two poses nearly open."
                .into(),
        ),
        Block::Table(header, rows),
    ]
}

/// The "Articulated objects" section: per method, the per-part and the per-joint table
/// (EfficientCAPER's layout, [`crate::eval::articulated`]).
fn articulated_blocks(methods: &[(String, &ArticulatedTables)], cfg: &EvalConfig) -> Vec<Block> {
    let header = |h: &[&str]| h.iter().map(|c| c.to_string()).collect::<Vec<_>>();
    let mut b = vec![
        Block::Heading(2, "Articulated objects".into()),
        Block::Paragraph(format!(
            "Per part (URDF link) of each articulated object, from the part errors `estimate` \
             wrote into results.jsonl: rotation error (°), error of the part's box centre (mm), \
             3D IoU of the part's box at the estimated and at the true pose, and success \
             (translation ≤ {:.0} mm and rotation ≤ {} rad). n counts the ground-truth parts of \
             the pairs with ground-truth joint states that results.jsonl records; a failed pair's \
             parts fail every rate, and error statistics are over the estimated parts. Joint \
             errors (° for revolute, mm for prismatic joints) are over the estimated pairs only: \
             a failed pair has no joint state to compare. Medians are the upper middle value of \
             an even count.",
            cfg.success_t_m * 1000.0,
            cfg.success_r_rad,
        )),
    ];
    for (name, t) in methods {
        b.push(Block::Heading(3, name.clone()));
        if t.parts.is_empty() {
            b.push(Block::Paragraph(
                "No part results: results.jsonl is missing, or none of its pairs has \
                 ground-truth joint states."
                    .into(),
            ));
        } else {
            b.push(Block::Table(
                header(&PART_HEADER),
                t.parts.iter().map(part_cells).collect(),
            ));
        }
        if t.joints.is_empty() {
            if !t.parts.is_empty() {
                b.push(Block::Paragraph(
                    "No joint errors: no pair was estimated, or the objects have no movable \
                     joint."
                        .into(),
                ));
            }
        } else {
            b.push(Block::Table(
                header(&JOINT_HEADER),
                t.joints.iter().map(joint_cells).collect(),
            ));
        }
    }
    b
}

fn axis_name(i: usize) -> &'static str {
    ["x", "y", "z"].get(i).copied().unwrap_or("?")
}

/// The report's content.
pub fn build_blocks(
    summary: &Summary,
    inputs: &ReportInputs,
    images: &[(String, String)],
    overlays: &[(String, u32, PathBuf)],
    out: &Path,
) -> Vec<Block> {
    let cfg = &summary.config;
    let mut b = Vec::new();
    let rows = method_rows(&summary.method_order, &summary.methods);
    let cols = Columns::of(rows.iter().map(|(_, m)| *m), &summary.objects);
    let total_n: usize = rows.iter().map(|(_, m)| m.all.n).max().unwrap_or(0);
    b.push(Block::Heading(1, "Pose estimation report".into()));
    let scenes = match (summary.scenes.first(), summary.scenes.last()) {
        (Some(a), Some(z)) if summary.scenes.len() > 1 => {
            format!("{} scenes ({a}–{z})", summary.scenes.len())
        }
        (Some(a), _) => format!("scene {a}"),
        _ => "no scenes".into(),
    };
    b.push(Block::Paragraph(format!(
        "Dataset `{}`, split `{}`, {scenes}; {} method(s): {}. An estimate is successful when its \
         translation error is ≤ {:.0} mm and its rotation error ≤ {} rad (PartPose, IV-C). Rates \
         are over all n ground-truth instances of the objects each method was run on; an \
         instance without an estimate counts as a failure.",
        summary.dataset,
        summary.split.dir_name(),
        rows.len(),
        rows.iter()
            .map(|(n, m)| format!("**{n}** ({} of n = {} estimated)", m.all.estimated, m.all.n))
            .collect::<Vec<_>>()
            .join(", "),
        cfg.success_t_m * 1000.0,
        cfg.success_r_rad,
    )));
    // Headline: the best method's all-object numbers in one sentence, as the paper's abstract.
    if let Some((name, m)) = rows
        .iter()
        .max_by(|a, b| a.1.all.success.total_cmp(&b.1.all.success))
    {
        b.push(Block::Paragraph(format!(
            "Headline: **{name}** reaches {} translational and {} rotational success ({} both; \
             picking proxy {}) over {} instances, with errors of {} mm and {} rad.",
            pct(m.all.success_t),
            pct(m.all.success_r),
            pct(m.all.success),
            opt_pct(m.all.picking),
            m.all.n,
            pm(m.all.te_mm_mean, m.all.te_mm_std, 1),
            pm(m.all.re_rad_mean, m.all.re_rad_std, 2),
        )));
    }
    if !summary.warnings.is_empty() {
        b.push(Block::Heading(3, "Warnings".into()));
        b.push(Block::List(summary.warnings.clone()));
    }

    b.push(Block::Heading(
        2,
        "Success rate of pose estimation and picking (Table II)".into(),
    ));
    b.push(Block::Paragraph(format!(
        "{} Category and All columns pool the instances (n-weighted). The best value of each \
         column is bold.",
        object_legend(summary, &cols.objects)
    )));
    b.push(Block::Heading(3, "Translation".into()));
    b.push(rate_table(&rows, &cols, "Translation", &|m| {
        Some(m.success_t)
    }));
    b.push(Block::Heading(3, "Rotation".into()));
    b.push(rate_table(&rows, &cols, "Rotation", &|m| Some(m.success_r)));
    b.push(Block::Heading(3, "Both (translation and rotation)".into()));
    b.push(rate_table(&rows, &cols, "Success", &|m| Some(m.success)));
    b.push(Block::Heading(3, "Picking (proxy)".into()));
    b.push(rate_table(&rows, &cols, "Picking proxy", &|m| m.picking));
    b.push(Block::Paragraph(format!(
        "The picking rate is a **proxy**, not a robot trial: the grasp planned from the \
         estimated pose (the paper's rule, see Settings) is applied to the true pose; it counts \
         as a pick when its centre lies inside the rigid part's box shrunk by {:.0} % of each \
         extent on every side and its closing axis is within {:.0}° of the planned one. A missing \
         estimate is a failed pick.",
        cfg.picking.margin_fraction * 100.0,
        cfg.picking.max_closing_angle_rad.to_degrees()
    )));

    b.push(Block::Heading(2, "Errors (mean ± std)".into()));
    b.push(Block::Paragraph(
        "Over the estimated instances only (population standard deviation); translation in mm, \
         rotation in rad."
            .into(),
    ));
    {
        let mut header = vec!["Method".to_string()];
        for o in &cols.objects {
            header.push(format!("obj {o} [mm]"));
            header.push(format!("obj {o} [rad]"));
        }
        header.push("All [mm]".into());
        header.push("All [rad]".into());
        let rows_e: Vec<Vec<String>> = rows
            .iter()
            .map(|(n, m)| {
                let mut r = vec![n.clone()];
                for o in &cols.objects {
                    match m.objects.get(o) {
                        Some(x) => {
                            r.push(pm(x.te_mm_mean, x.te_mm_std, 1));
                            r.push(pm(x.re_rad_mean, x.re_rad_std, 2));
                        }
                        None => r.extend(["—".to_string(), "—".to_string()]),
                    }
                }
                r.push(pm(m.all.te_mm_mean, m.all.te_mm_std, 1));
                r.push(pm(m.all.re_rad_mean, m.all.re_rad_std, 2));
                r
            })
            .collect();
        b.push(Block::Table(header, rows_e));
    }

    b.push(Block::Heading(
        2,
        "Category-level and symmetry-aware metrics".into(),
    ));
    {
        let mut header = vec!["Method".to_string()];
        header.extend(
            cfg.nocs
                .iter()
                .map(|t| format!("{}°{}cm", t.rot_deg, t.t_cm)),
        );
        header.extend(
            [
                "IoU25",
                "IoU50",
                "ADD < 0.1d",
                "ADD-S < 0.1d",
                "ADD-S mean [mm]",
                "MSSD AR",
            ]
            .map(String::from),
        );
        let mut values = Vec::new();
        let mut rows_n = Vec::new();
        for (n, m) in &rows {
            let a = &m.all;
            let mut v: Vec<Option<f64>> = cfg
                .nocs
                .iter()
                .map(|t| a.nocs.get(&t.name()).copied())
                .collect();
            v.extend([Some(a.iou25), Some(a.iou50), Some(a.add), Some(a.add_s)]);
            let mut r = vec![n.clone()];
            r.extend(v.iter().map(|x| opt_pct(*x)));
            r.push(
                a.add_s_mm_mean
                    .map(|x| format!("{x:.1}"))
                    .unwrap_or("—".into()),
            );
            r.push(opt_pct(a.mssd_ar));
            rows_n.push(r);
            values.push(v);
        }
        bold_best(&mut rows_n, 1, &values);
        b.push(Block::Table(header, rows_n));
        let symmetric: Vec<String> = summary
            .objects
            .iter()
            .filter(|(_, o)| o.symmetric)
            .map(|(k, _)| k.to_string())
            .collect();
        b.push(Block::Paragraph(format!(
            "All objects. NOCS thresholds: rotation error ≤ a° and translation error ≤ b cm (plain \
             rotation error, no symmetry reduction). IoU: exact volume of the intersection of the \
             model's bounding box at the estimated and at the true pose (convex clipping of the two \
             oriented boxes), over their union; ≥ 25 % / ≥ 50 %. ADD / ADD-S: mean (closest-)point \
             distance over {} model vertices, below 10 % of the diameter. MSSD (BOP): average recall \
             over thresholds 0.05–0.5 × diameter, only for objects whose models_info.json lists \
             symmetries ({}). The paper itself uses translation and rotation errors only, since the \
             captured shapes differ from the models.",
            cfg.model_points,
            if symmetric.is_empty() {
                "none here".to_string()
            } else {
                format!("objects {}", symmetric.join(", "))
            }
        )));
    }

    let articulated: Vec<(String, &ArticulatedTables)> = rows
        .iter()
        .filter_map(|(n, m)| m.articulated.as_ref().map(|a| (n.clone(), a)))
        .collect();
    if !articulated.is_empty() {
        b.extend(articulated_blocks(&articulated, cfg));
    }

    if let Some(base) = &summary.transfer_baseline {
        b.push(Block::Heading(
            2,
            "Cross-instance knowledge transfer (Table III)".into(),
        ));
        let mut t_rows = vec![("w/o knowledge transfer".to_string(), base)];
        t_rows.extend(
            method_rows(&summary.transfer_order, &summary.transfer)
                .into_iter()
                .map(|(n, m)| (format!("{n} knowledge transfer"), m)),
        );
        let tcols = Columns::of(t_rows.iter().map(|(_, m)| *m), &summary.objects);
        b.push(Block::Paragraph(format!(
            "Target objects {}; \"w/o knowledge transfer\" is {} on the same objects. Semantic: the \
             reference keypoint of another instance of the category (`estimate --reference-from`); \
             geometric: that instance's learned ROI (`estimate --roi OTHER/roi.json`); combined: both.",
            tcols
                .objects
                .iter()
                .map(|o| o.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            summary.method_order.first().cloned().unwrap_or_default()
        )));
        b.push(Block::Heading(3, "Translation".into()));
        b.push(rate_table(&t_rows, &tcols, "Translation", &|m| {
            Some(m.success_t)
        }));
        b.push(Block::Heading(3, "Rotation".into()));
        b.push(rate_table(&t_rows, &tcols, "Rotation", &|m| {
            Some(m.success_r)
        }));
    }

    if !summary.w_r.is_empty() {
        b.push(Block::Heading(
            2,
            "Robustness to the rotational weight w_r (Table IV)".into(),
        ));
        let list = method_rows(&summary.w_r_order, &summary.w_r);
        let mut header = vec!["w_r".to_string()];
        header.extend(list.iter().map(|(n, _)| n.clone()));
        let row = |name: &str, f: &dyn Fn(&Metrics) -> String| {
            let mut r = vec![name.to_string()];
            r.extend(list.iter().map(|(_, m)| f(&m.all)));
            r
        };
        let table_rows = vec![
            row("Trans. success", &|m| pct(m.success_t)),
            row("Rot. success", &|m| pct(m.success_r)),
            row("Success", &|m| pct(m.success)),
            row("Trans. [mm]", &|m| pm(m.te_mm_mean, m.te_mm_std, 1)),
            row("Rot. [rad]", &|m| pm(m.re_rad_mean, m.re_rad_std, 2)),
            row("n", &|m| m.n.to_string()),
        ];
        b.push(Block::Table(header, table_rows));
        let objs: std::collections::BTreeSet<u32> = list
            .iter()
            .flat_map(|(_, m)| m.objects.keys().copied())
            .collect();
        b.push(Block::Paragraph(format!(
            "Each column: the ROI learned by `train --w-r W` (w_t = 1.0), then `estimate` with it, \
             pooled over objects {}. Errors are mean ± std, laid out as the paper's Table IV.",
            objs.iter().map(|o| o.to_string()).collect::<Vec<_>>().join(", ")
        )));
    }

    if !inputs.studies.is_empty() {
        b.push(Block::Heading(2, "Optimisation history".into()));
        let list: Vec<String> = inputs
            .studies
            .iter()
            .map(|s| {
                let best = s.trials.iter().map(|t| t.1).fold(f64::INFINITY, f64::min);
                format!(
                    "{}: {} completed trials, {} failed, best objective {:.4} ({})",
                    s.name,
                    s.trials.len(),
                    s.failed,
                    best,
                    s.dir.display()
                )
            })
            .collect();
        b.push(Block::List(list));
        b.push(Block::Image(
            "Objective per trial (dots) and best so far (lines)".into(),
            "plots/history.png".into(),
        ));
    }

    let banded: Vec<(&String, &Vec<MarginBand>)> = rows
        .iter()
        .filter_map(|(n, m)| m.margin_bands.as_ref().map(|bands| (n, bands)))
        .collect();
    b.extend(margin_blocks(&banded));

    b.push(Block::Heading(2, "Timings".into()));
    {
        let header = [
            "Method",
            "attempts",
            "failed",
            "per image·object [s]",
            "perception [ms]",
            "pose [ms]",
            "coarse [ms]",
            "refine [ms]",
            "source",
        ]
        .map(String::from)
        .to_vec();
        let f = |v: Option<f64>, d: usize| v.map(|x| format!("{x:.d$}")).unwrap_or("—".into());
        let mut reasons = Vec::new();
        let t_rows: Vec<Vec<String>> = rows
            .iter()
            .map(|(n, m)| match &m.timing {
                Some(t) => {
                    for (r, c) in &t.failure_reasons {
                        reasons.push(format!("{n}: {c} × {r}"));
                    }
                    vec![
                        n.clone(),
                        t.attempts.to_string(),
                        t.failed.to_string(),
                        pm(t.time_s_mean, t.time_s_std, 2),
                        f(t.perception_ms_mean, 0),
                        pm(t.pose_ms_mean, t.pose_ms_std, 0),
                        f(t.coarse_ms_mean, 0),
                        f(t.refine_ms_mean, 0),
                        t.source.clone(),
                    ]
                }
                None => vec![n.clone(), "—".into()],
            })
            .collect();
        b.push(Block::Table(header, t_rows));
        if !reasons.is_empty() {
            b.push(Block::Paragraph("Most frequent failure reasons:".into()));
            b.push(Block::List(reasons));
        }
    }

    b.push(Block::Heading(2, "Plots".into()));
    for (caption, path) in images {
        b.push(Block::Image(caption.clone(), path.clone()));
    }
    if !overlays.is_empty() {
        b.push(Block::Heading(2, "Overlays".into()));
        b.push(Block::Paragraph(
            "Per method and object, test images cropped around the true ROI: the estimated pose's \
             silhouette contour (green: successful, red: not), the ROI sphere at the estimated pose \
             (yellow) and the true ROI centre (white cross). Failures first."
                .into(),
        ));
        for (method, obj, path) in overlays {
            let rel = path.strip_prefix(out).unwrap_or(path).display().to_string();
            b.push(Block::Image(format!("{method}, object {obj}"), rel));
        }
    }

    b.push(Block::Heading(2, "Settings".into()));
    let mut settings = vec![
        format!("Command: `{}`", inputs.command),
        format!(
            "Success: translation ≤ {} mm, rotation ≤ {} rad; with several estimates for one \
             (image, object) the highest score is evaluated.",
            cfg.success_t_m * 1000.0,
            cfg.success_r_rad
        ),
    ];
    for (n, m) in &rows {
        let method = m
            .estimate_config
            .as_ref()
            .and_then(|c| c.get("method"))
            .and_then(|v| v.as_str())
            .unwrap_or("?");
        let mut rois = Vec::new();
        if let Some(r) = m
            .estimate_config
            .as_ref()
            .and_then(|c| c.get("rois"))
            .and_then(|r| r.as_object())
        {
            for (obj, choice) in r {
                let roi = choice.get("roi");
                let get = |k: &str| {
                    roi.and_then(|x| x.get(k))
                        .and_then(|v| v.as_f64())
                        .unwrap_or(f64::NAN)
                };
                rois.push(format!(
                    "obj {obj}: m = ({:.3}, {:.3}, {:.3}, {:.3})",
                    get("mx"),
                    get("my"),
                    get("mz"),
                    get("md")
                ));
            }
        }
        settings.push(format!(
            "**{n}**: {} — estimate method `{method}`{}{}; {} estimates matched no ground truth.",
            m.csvs.join(", "),
            if rois.is_empty() { "" } else { "; ROI " },
            rois.join(", "),
            m.unmatched_estimates
        ));
    }
    for (obj, o) in &summary.objects {
        match (&o.rigid_part, &o.grasp) {
            (Some(r), Some(g)) => settings.push(format!(
                "Grasp, obj {obj}: rigid part = mesh inside the ROI sphere (⌀ {:.0} mm) from {}; box \
                 {:.0} × {:.0} × {:.0} mm; close along model {} ({:.0} mm opening incl. clearance{}), \
                 approach along {}.",
                r.roi_diameter_m * 1000.0,
                r.source,
                r.bounds.size.x * 1000.0,
                r.bounds.size.y * 1000.0,
                r.bounds.size.z * 1000.0,
                axis_name(g.closing_axis),
                g.opening_m * 1000.0,
                if g.fits { "" } else { ", exceeds the gripper's stroke" },
                axis_name(g.approach_axis)
            )),
            _ => settings.push(format!(
                "Grasp, obj {obj}: none ({})",
                o.grasp_problem.clone().unwrap_or_default()
            )),
        }
    }
    settings.push(format!(
        "Ground-truth instances evaluated (largest method): {total_n}."
    ));
    b.push(Block::List(settings));
    b.push(Block::Details(
        "Evaluation configuration (JSON)".into(),
        serde_json::to_string_pretty(cfg).unwrap_or_default(),
    ));
    for (n, m) in &rows {
        if let Some(c) = &m.estimate_config {
            b.push(Block::Details(
                format!("{n}: estimate configuration (JSON)"),
                serde_json::to_string_pretty(c).unwrap_or_default(),
            ));
        }
    }
    b.push(Block::Paragraph(
        "Outputs beside this report: summary.json (every number above), instances.csv (one row \
         per ground-truth instance and method), plots/, overlays/."
            .into(),
    ));
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::articulated::{ArticulatedSummary, PartError};
    use crate::eval::report::{console_table, render_html, render_markdown};
    use std::collections::{BTreeMap, BTreeSet};

    fn method(articulated: Option<ArticulatedTables>) -> MethodSummary {
        let cfg = EvalConfig::default();
        MethodSummary {
            csvs: vec!["results.csv".into()],
            all: Metrics::from_instances(&[], &BTreeMap::new(), &BTreeSet::new(), &cfg),
            objects: BTreeMap::new(),
            categories: BTreeMap::new(),
            timing: None,
            unmatched_estimates: 0,
            estimate_config: None,
            articulated,
            margin_bands: None,
            instances: vec![],
        }
    }

    fn summary(methods: Vec<(&str, MethodSummary)>) -> Summary {
        Summary {
            dataset: "ds".into(),
            split: crate::dataset::Split::Test,
            config: EvalConfig::default(),
            method_order: methods.iter().map(|(n, _)| n.to_string()).collect(),
            methods: methods
                .into_iter()
                .map(|(n, m)| (n.to_string(), m))
                .collect(),
            transfer_order: vec![],
            transfer: BTreeMap::new(),
            transfer_baseline: None,
            w_r_order: vec![],
            w_r: BTreeMap::new(),
            objects: BTreeMap::new(),
            scenes: vec![1],
            warnings: vec![],
        }
    }

    fn markdown(s: &Summary) -> String {
        let inputs = ReportInputs {
            studies: &[],
            command: "partpose eval".into(),
            overlays: false,
        };
        render_markdown(&build_blocks(s, &inputs, &[], &[], Path::new(".")))
    }

    /// Object 7: lid estimated twice (2° / 10 mm / IoU 0.6 success, 6° / 40 mm / IoU 0.3
    /// failure) and missing once; hinge errors 1° and 3°.
    fn tables() -> ArticulatedTables {
        let mut acc = ArticulatedSummary::new();
        let e = |rot_err_deg, trans_err_mm, iou_3d, success| PartError {
            rot_err_deg,
            trans_err_mm,
            iou_3d,
            success,
        };
        acc.add(7, "lid", &e(2.0, 10.0, 0.6, true));
        acc.add(7, "lid", &e(6.0, 40.0, 0.3, false));
        acc.add_missing(7, "lid");
        acc.add_joint(7, "hinge", "deg", 1.0);
        acc.add_joint(7, "hinge", "deg", 3.0);
        let (parts, joints) = acc.finish();
        ArticulatedTables { parts, joints }
    }

    #[test]
    fn the_report_has_an_articulated_section_with_each_methods_tables() {
        let s = summary(vec![
            ("rigid", method(None)),
            ("partpose", method(Some(tables()))),
        ]);
        let md = markdown(&s);
        assert!(md.contains("## Articulated objects"), "{md}");
        assert!(md.contains("### partpose"), "{md}");
        // n = 3: success 1/3 = 33.3%; rot mean 4, median (upper) 6; trans mean 25, median 40;
        // IoU mean 0.45, ≥ 0.25 2/3 = 66.7%, ≥ 0.5 1/3 = 33.3%.
        assert!(
            md.contains(
                "| 7 | lid | 3 | 33.3% | 4.00 / 6.00 | 25.0 / 40.0 | 0.450 | 66.7% | 33.3% |"
            ),
            "{md}"
        );
        // hinge: median (upper middle of 1, 3) 3, mean 2.
        assert!(md.contains("| 7 | hinge | 2 | 3.00 | 2.00 | deg |"), "{md}");
        assert!(
            md.contains("| Object | Part | n | Success | Rot. err. ° (mean / median) |"),
            "{md}"
        );
        // The method without articulated objects gets no subsection.
        assert!(!md.contains("### rigid"), "{md}");
        // The section sits between the category-level metrics and the timings.
        let at = |t: &str| md.find(t).unwrap_or(usize::MAX);
        assert!(at("## Category-level") < at("## Articulated objects"));
        assert!(at("## Articulated objects") < at("## Timings"));

        let inputs = ReportInputs {
            studies: &[],
            command: "partpose eval".into(),
            overlays: false,
        };
        let blocks = build_blocks(&s, &inputs, &[], &[], Path::new("."));
        let html = render_html(&blocks, Path::new("."), "report").expect("no images to inline");
        assert!(html.contains("Articulated objects"), "{html}");
        assert!(html.contains("hinge"), "{html}");

        let console = console_table(&s);
        assert!(
            console.contains("partpose obj 7: lid 33.3%; hinge 3.00 deg"),
            "{console}"
        );
    }

    #[test]
    fn the_report_has_no_articulated_section_without_articulated_objects() {
        let md = markdown(&summary(vec![("rigid", method(None))]));
        assert!(!md.contains("Articulated objects"), "{md}");
        assert!(!console_table(&summary(vec![("rigid", method(None))])).contains("Articulated"));
    }

    #[test]
    fn a_method_with_articulated_objects_but_no_results_says_so() {
        let empty = ArticulatedTables {
            parts: vec![],
            joints: vec![],
        };
        let md = markdown(&summary(vec![("partpose", method(Some(empty)))]));
        assert!(md.contains("## Articulated objects"), "{md}");
        assert!(md.contains("No part results"), "{md}");
    }
}
