//! The evaluation's outputs: `summary.json`, `instances.csv`, the plots, the overlays and the
//! report — `report.md` and a self-contained `report.html` (images inlined) with the same
//! content, laid out like Section IV of the PartPose paper: Table II (rows = methods, columns =
//! objects, categories and all; translation, rotation, both, picking proxy), errors as
//! mean ± std, the NOCS-family and symmetry-aware metrics, the articulated objects' per-part and
//! per-joint tables when there are any, Table III (knowledge transfer) and Table IV (w_r) when
//! their runs are given, timings, and the settings used.
//!
//! Both formats render one list of [`Block`]s, so they cannot drift apart.
//!
//! Files: this one writes the outputs; `blocks` assembles the report's content from the
//! summary, `markdown` and `html` render it.

mod blocks;
mod html;
mod markdown;

pub use blocks::build_blocks;
pub use html::{base64, render_html};
pub use markdown::render_markdown;

use super::plots::{self, StudyHistory};
use super::{EvalError, Metrics, Summary};
use crate::dataset::Dataset;
use blocks::{method_rows, opt_pct, Columns};
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A piece of the report, rendered to Markdown and HTML alike.
#[derive(Debug, Clone)]
pub enum Block {
    Heading(usize, String),
    Paragraph(String),
    List(Vec<String>),
    /// Header, rows; a cell starting with `**` is shown bold (best of its column).
    Table(Vec<String>, Vec<Vec<String>>),
    /// Caption and the image's path relative to the output folder.
    Image(String, String),
    /// A collapsible block of preformatted text.
    Details(String, String),
}
/// Everything the report needs besides the summary.
pub struct ReportInputs<'a> {
    pub studies: &'a [StudyHistory],
    /// The command line that produced the report, for the settings section.
    pub command: String,
    pub overlays: bool,
}

/// Writes summary.json, instances.csv, plots, overlays, report.md and report.html into `out`.
/// Returns the path of report.html.
pub fn write_all(
    ds: &Dataset,
    summary: &Summary,
    inputs: &ReportInputs,
    out: &Path,
) -> Result<PathBuf, EvalError> {
    std::fs::create_dir_all(out.join("plots")).map_err(|e| EvalError::write("folder", e, out))?;
    let summary_path = out.join("summary.json");
    let json = serde_json::to_string_pretty(summary)
        .map_err(|e| EvalError::write("summary.json", e, &summary_path))?;
    std::fs::write(&summary_path, json + "\n")
        .map_err(|e| EvalError::write("summary.json", e, &summary_path))?;
    write_instances_csv(summary, &out.join("instances.csv"))?;

    let mut images: Vec<(String, String)> = Vec::new();
    let methods: Vec<String> = summary.method_order.clone();
    let label = |o: u32| format!("obj {o}");
    let panels = vec![
        (
            "Translation success (≤ 30 mm)".to_string(),
            plots::success_groups(summary, &label, &|m| m.success_t),
        ),
        (
            "Rotation success (≤ 0.3 rad)".to_string(),
            plots::success_groups(summary, &label, &|m| m.success_r),
        ),
        (
            "Success (both)".to_string(),
            plots::success_groups(summary, &label, &|m| m.success),
        ),
    ];
    plots::grouped_bars(&out.join("plots/success.png"), &methods, &panels)?;
    images.push((
        "Success rate per object, category and method".into(),
        "plots/success.png".into(),
    ));
    let series =
        |f: &dyn Fn(&super::InstanceEval) -> Option<f64>| -> Vec<(String, Vec<f64>, usize)> {
            summary
                .method_order
                .iter()
                .filter_map(|n| summary.methods.get(n).map(|m| (n, m)))
                .map(|(n, m)| {
                    (
                        n.clone(),
                        m.instances.iter().filter_map(f).collect(),
                        m.all.n,
                    )
                })
                .collect()
        };
    let cfg = &summary.config;
    plots::error_cdf(
        &out.join("plots/cdf_translation.png"),
        "Translation error, cumulative (all objects)",
        "translation error [mm]",
        &series(&|i| i.te_m.map(|t| t as f64 * 1000.0)),
        cfg.cdf_max_t_mm as f64,
        cfg.success_t_m as f64 * 1000.0,
    )?;
    plots::error_cdf(
        &out.join("plots/cdf_rotation.png"),
        "Rotation error, cumulative (all objects)",
        "rotation error [rad]",
        &series(&|i| i.re_rad.map(|r| r as f64)),
        cfg.cdf_max_r_rad as f64,
        cfg.success_r_rad as f64,
    )?;
    images.push((
        "Translation error CDF (the curve ends below 100 % by the share of missing estimates)"
            .into(),
        "plots/cdf_translation.png".into(),
    ));
    images.push(("Rotation error CDF".into(), "plots/cdf_rotation.png".into()));
    if !inputs.studies.is_empty() {
        plots::history(&out.join("plots/history.png"), inputs.studies)?;
    }
    let overlays = if inputs.overlays {
        super::overlays::write_overlays(ds, summary, out)?
    } else {
        Vec::new()
    };
    let blocks = build_blocks(summary, inputs, &images, &overlays, out);
    let md = render_markdown(&blocks);
    let md_path = out.join("report.md");
    std::fs::write(&md_path, md).map_err(|e| EvalError::write("report.md", e, &md_path))?;
    let html = render_html(&blocks, out, "Pose estimation report")?;
    let html_path = out.join("report.html");
    std::fs::write(&html_path, html).map_err(|e| EvalError::write("report.html", e, &html_path))?;
    Ok(html_path)
}

fn write_instances_csv(summary: &Summary, path: &Path) -> Result<(), EvalError> {
    let mut s = String::from(
        "method,scene_id,im_id,obj_id,gt_index,estimated,score,te_mm,re_rad,success_t,success_r,success,iou,add_mm,add_s_mm,mssd_mm,picking\n",
    );
    let f = |v: Option<f32>, scale: f32| v.map(|x| format!("{}", x * scale)).unwrap_or_default();
    let groups = [
        (&summary.method_order, &summary.methods, ""),
        (&summary.transfer_order, &summary.transfer, "transfer:"),
        (&summary.w_r_order, &summary.w_r, "w_r="),
    ];
    for (order, map, prefix) in groups {
        for name in order {
            let Some(m) = map.get(name) else { continue };
            for i in &m.instances {
                let _ = writeln!(
                    s,
                    "{prefix}{name},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    i.scene_id,
                    i.im_id,
                    i.obj_id,
                    i.gt_index,
                    i.est.is_some(),
                    f(i.score, 1.0),
                    f(i.te_m, 1000.0),
                    f(i.re_rad, 1.0),
                    i.success_t,
                    i.success_r,
                    i.success,
                    f(i.iou, 1.0),
                    f(i.add_m, 1000.0),
                    f(i.add_s_m, 1000.0),
                    f(i.mssd_m, 1000.0),
                    i.picking.map(|p| p.to_string()).unwrap_or_default()
                );
            }
        }
    }
    std::fs::write(path, s).map_err(|e| EvalError::write("instances.csv", e, path))
}
/// Table II as plain text for the terminal: one line per method with translation / rotation /
/// both success per object and all.
pub fn console_table(summary: &Summary) -> String {
    let rows = method_rows(&summary.method_order, &summary.methods);
    let cols = Columns::of(rows.iter().map(|(_, m)| *m), &summary.objects);
    let width = rows.iter().map(|(n, _)| n.len()).max().unwrap_or(6).max(6);
    let mut s = String::new();
    for (title, f) in [
        (
            "Translation",
            (|m: &Metrics| m.success_t) as fn(&Metrics) -> f64,
        ),
        ("Rotation", |m: &Metrics| m.success_r),
        ("Success", |m: &Metrics| m.success),
    ] {
        let header = cols.header(title);
        let _ = write!(s, "{:<width$}", header[0]);
        for h in &header[1..] {
            let _ = write!(s, " {h:>12}");
        }
        s.push('\n');
        for (n, m) in &rows {
            let _ = write!(s, "{n:<width$}");
            for v in cols.values(m, &|x| Some(f(x))) {
                let _ = write!(s, " {:>12}", opt_pct(v));
            }
            s.push('\n');
        }
        s.push('\n');
    }
    // Articulated objects: one line per (method, object), the per-part success rates and the
    // median joint errors (the report has the full tables).
    let mut articulated = Vec::new();
    for (n, m) in &rows {
        let Some(a) = &m.articulated else { continue };
        let objects: BTreeSet<u32> = a
            .parts
            .iter()
            .map(|r| r.obj_id)
            .chain(a.joints.iter().map(|r| r.obj_id))
            .collect();
        for o in objects {
            let parts: Vec<String> = a
                .parts
                .iter()
                .filter(|r| r.obj_id == o)
                .map(|r| format!("{} {}", r.part, opt_pct(Some(r.success_rate))))
                .collect();
            let joints: Vec<String> = a
                .joints
                .iter()
                .filter(|r| r.obj_id == o)
                .map(|r| format!("{} {:.2} {}", r.joint, r.err_median, r.unit))
                .collect();
            articulated.push(format!(
                "{n:<width$} obj {o}: {}; {}",
                if parts.is_empty() {
                    "—".to_string()
                } else {
                    parts.join(", ")
                },
                if joints.is_empty() {
                    "—".to_string()
                } else {
                    joints.join(", ")
                },
            ));
        }
    }
    push_section(
        &mut s,
        "Articulated (success per part; median joint error)",
        articulated,
    );
    let banded: Vec<String> = rows
        .iter()
        .filter_map(|(n, m)| {
            let bands = m.margin_bands.as_ref()?;
            let cells: Vec<String> = bands
                .iter()
                .map(|b| format!("{}: {}/{}", b.range(), b.successes, b.instances))
                .collect();
            Some(format!("{n:<width$} {}", cells.join(", ")))
        })
        .collect();
    push_section(
        &mut s,
        "Success by the runner-up's margin (score points)",
        banded,
    );
    s
}

/// A titled block of lines and a blank line, when there are any lines.
fn push_section(s: &mut String, title: &str, lines: Vec<String>) {
    if lines.is_empty() {
        return;
    }
    s.push_str(title);
    s.push('\n');
    for line in lines {
        s.push_str(&line);
        s.push('\n');
    }
    s.push('\n');
}
