//! PNG plots with plotters: success per object and method (grouped bars), error CDFs with the
//! success thresholds marked, and a study's optimisation history (value per trial, best so far).
//!
//! Text uses DejaVu Sans, embedded in the binary (assets/fonts/, Bitstream Vera licence), so
//! plots look the same on a machine without fonts.

use super::{EvalError, Summary};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};

const FONT: &str = "sans-serif";
static DEJAVU: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Method colours (a colour-blind-friendly cycle).
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(213, 94, 0),
    RGBColor(120, 120, 120),
    RGBColor(240, 228, 66),
];

/// Registers the embedded font with plotters (once per process).
pub fn ensure_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType file checked in with the crate; a failure would only
        // leave text out of the plots, never stop the evaluation.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU);
    });
}

fn plot_err(what: &str, e: impl std::fmt::Display) -> EvalError {
    EvalError::Plot {
        what: what.to_string(),
        reason: e.to_string(),
    }
}

fn save(buf: Vec<u8>, w: u32, h: u32, path: &Path) -> Result<(), EvalError> {
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| EvalError::write("plot", "buffer size", path))?;
    img.save(path)
        .map_err(|e| EvalError::write("plot", e, path))
}

/// One group of bars: a label and one value (fraction) per method, `None` where the method was
/// not run on it.
pub struct BarGroup {
    pub label: String,
    pub values: Vec<Option<f64>>,
}

/// Grouped bar panels (one per `(title, groups)`), one colour per method.
pub fn grouped_bars(
    path: &Path,
    methods: &[String],
    panels: &[(String, Vec<BarGroup>)],
) -> Result<(), EvalError> {
    ensure_font();
    const LEGEND_H: u32 = 34;
    let (w, h) = (1100u32, LEGEND_H + 330 * panels.len().max(1) as u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err("bars", e))?;
        // One legend for all panels, in a row across the top.
        let mut x = 70i32;
        for (m, name) in methods.iter().enumerate() {
            let color = PALETTE[m % PALETTE.len()];
            root.draw(&Rectangle::new([(x, 10), (x + 16, 26)], color.filled()))
                .map_err(|e| plot_err("bars", e))?;
            root.draw(&Text::new(
                name.clone(),
                (x + 22, 10),
                (FONT, 15).into_font(),
            ))
            .map_err(|e| plot_err("bars", e))?;
            x += 40 + 9 * name.chars().count() as i32;
        }
        let (_, body) = root.split_vertically(LEGEND_H);
        let areas = body.split_evenly((panels.len().max(1), 1));
        let centre_top = |size: u32| {
            (FONT, size)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Top))
        };
        let centre_bottom = |size: u32| {
            (FONT, size)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Bottom))
        };
        for ((title, groups), area) in panels.iter().zip(areas) {
            let n = groups.len().max(1) as f64;
            let mut chart = ChartBuilder::on(&area)
                .caption(title, (FONT, 20))
                .margin(12)
                .x_label_area_size(30)
                .y_label_area_size(54)
                .build_cartesian_2d(-0.5f64..n - 0.5, 0f64..1.12)
                .map_err(|e| plot_err("bars", e))?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(0)
                .x_label_formatter(&|_| String::new())
                .y_labels(6)
                .y_label_formatter(&|v| format!("{:.0} %", v * 100.0))
                .light_line_style(RGBColor(238, 238, 238))
                .label_style((FONT, 14))
                .draw()
                .map_err(|e| plot_err("bars", e))?;
            let k = methods.len().max(1) as f64;
            let width = 0.8 / k;
            for m in 0..methods.len() {
                let color = PALETTE[m % PALETTE.len()];
                let bars: Vec<(f64, f64)> = groups
                    .iter()
                    .enumerate()
                    .filter_map(|(i, g)| {
                        g.values
                            .get(m)
                            .copied()
                            .flatten()
                            .map(|v| (i as f64 - 0.4 + m as f64 * width, v))
                    })
                    .collect();
                chart
                    .draw_series(bars.iter().map(|&(x0, v)| {
                        Rectangle::new([(x0, 0.0), (x0 + width * 0.92, v)], color.filled())
                    }))
                    .map_err(|e| plot_err("bars", e))?;
                if k <= 4.0 {
                    chart
                        .draw_series(bars.iter().map(|&(x0, v)| {
                            Text::new(
                                format!("{:.0}", v * 100.0),
                                (x0 + width * 0.46, v + 0.01),
                                centre_bottom(11),
                            )
                        }))
                        .map_err(|e| plot_err("bars", e))?;
                }
            }
            // Group labels under the axis, in the root's pixel coordinates.
            for (i, g) in groups.iter().enumerate() {
                let (px, py) = chart.backend_coord(&(i as f64, 0.0));
                root.draw(&Text::new(g.label.clone(), (px, py + 6), centre_top(13)))
                    .map_err(|e| plot_err("bars", e))?;
            }
        }
        root.present().map_err(|e| plot_err("bars", e))?;
    }
    save(buf, w, h, path)
}

/// Empirical CDF of errors per method over all n instances (a missing estimate never reaches
/// the curve, so a method's curve tops out at its estimated fraction), with the threshold as a
/// dashed vertical line.
pub fn error_cdf(
    path: &Path,
    title: &str,
    x_desc: &str,
    series: &[(String, Vec<f64>, usize)],
    x_max: f64,
    threshold: f64,
) -> Result<(), EvalError> {
    ensure_font();
    let (w, h) = (900u32, 520u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err("cdf", e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 20))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, 0f64..1.02)
            .map_err(|e| plot_err("cdf", e))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("fraction of ground-truth instances")
            .y_label_formatter(&|v| format!("{:.0} %", v * 100.0))
            .label_style((FONT, 14))
            .draw()
            .map_err(|e| plot_err("cdf", e))?;
        for (m, (name, errors, n)) in series.iter().enumerate() {
            let color = PALETTE[m % PALETTE.len()];
            let mut sorted = errors.clone();
            sorted.sort_by(|a, b| a.total_cmp(b));
            let n = (*n).max(1) as f64;
            let mut points = vec![(0.0, 0.0)];
            let mut reached = 0.0;
            for (k, e) in sorted.iter().take_while(|e| **e <= x_max).enumerate() {
                points.push((*e, k as f64 / n));
                reached = (k + 1) as f64 / n;
                points.push((*e, reached));
            }
            points.push((x_max, reached));
            chart
                .draw_series(LineSeries::new(points, color.stroke_width(2)))
                .map_err(|e| plot_err("cdf", e))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        chart
            .draw_series(DashedLineSeries::new(
                vec![(threshold, 0.0), (threshold, 1.02)],
                6,
                4,
                BLACK.stroke_width(1),
            ))
            .map_err(|e| plot_err("cdf", e))?
            .label(format!(
                "threshold {}",
                (threshold * 1000.0).round() / 1000.0
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(1)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 13))
            .draw()
            .map_err(|e| plot_err("cdf", e))?;
        root.present().map_err(|e| plot_err("cdf", e))?;
    }
    save(buf, w, h, path)
}

/// One study's trials, in trial-number order: (number, value) of the completed ones.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyHistory {
    pub name: String,
    pub dir: PathBuf,
    pub trials: Vec<(u32, f64)>,
    pub failed: usize,
}

/// Reads `DIR/journal.jsonl` in Optuna's JournalFileBackend format: trial ids follow the order
/// of `CREATE_TRIAL` (op 4) records; a trial completes with `SET_TRIAL_STATE_VALUES` (op 6,
/// state 1 = COMPLETE) carrying its values, or is created complete. Lines that do not parse
/// (a torn last line) are skipped.
pub fn read_study(name: &str, dir: &Path) -> Result<StudyHistory, EvalError> {
    let path = if dir.is_file() {
        dir.to_path_buf()
    } else {
        dir.join("journal.jsonl")
    };
    let text = std::fs::read_to_string(&path).map_err(|e| EvalError::Input {
        what: "study journal".into(),
        reason: e.to_string(),
        path: path.clone(),
    })?;
    const CREATE_TRIAL: u64 = 4;
    const SET_TRIAL_STATE_VALUES: u64 = 6;
    const COMPLETE: u64 = 1;
    const FAIL: u64 = 3;
    let mut next_id = 0u32;
    let mut values: std::collections::BTreeMap<u32, f64> = Default::default();
    let mut failed = 0usize;
    let first_value = |v: &serde_json::Value| -> Option<f64> {
        v.get("values")
            .and_then(|x| x.as_array())
            .and_then(|a| a.first())
            .and_then(|x| x.as_f64())
            .or_else(|| v.get("value").and_then(|x| x.as_f64()))
    };
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        match v.get("op_code").and_then(|x| x.as_u64()) {
            Some(CREATE_TRIAL) => {
                let id = next_id;
                next_id += 1;
                if v.get("state").and_then(|x| x.as_u64()) == Some(COMPLETE) {
                    if let Some(val) = first_value(&v) {
                        values.insert(id, val);
                    }
                }
            }
            Some(SET_TRIAL_STATE_VALUES) => {
                let id = v.get("trial_id").and_then(|x| x.as_u64()).map(|x| x as u32);
                match (id, v.get("state").and_then(|x| x.as_u64())) {
                    (Some(id), Some(COMPLETE)) => {
                        if let Some(val) = first_value(&v) {
                            values.insert(id, val);
                        }
                    }
                    (Some(_), Some(FAIL)) => failed += 1,
                    _ => {}
                }
            }
            _ => {}
        }
    }
    Ok(StudyHistory {
        name: name.to_string(),
        dir: dir.to_path_buf(),
        trials: values.into_iter().collect(),
        failed,
    })
}

/// Value per completed trial (dots) and the best so far (line), one colour per study.
pub fn history(path: &Path, studies: &[StudyHistory]) -> Result<(), EvalError> {
    ensure_font();
    let (w, h) = (900u32, 520u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let max_trial = studies
        .iter()
        .flat_map(|s| s.trials.iter().map(|t| t.0))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let mut all: Vec<f64> = studies
        .iter()
        .flat_map(|s| s.trials.iter().map(|t| t.1))
        .filter(|v| v.is_finite())
        .collect();
    all.sort_by(|a, b| a.total_cmp(b));
    // The 95th percentile as the top, so a few penalised trials do not flatten the rest.
    let top = all
        .get(((all.len() as f64 * 0.95) as usize).min(all.len().saturating_sub(1)))
        .copied()
        .unwrap_or(1.0)
        .max(1e-6)
        * 1.1;
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err("history", e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Optimisation history", (FONT, 20))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..max_trial + 1.0, 0f64..top)
            .map_err(|e| plot_err("history", e))?;
        chart
            .configure_mesh()
            .x_desc("trial")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc("objective (m + w_r·rad)")
            .label_style((FONT, 14))
            .draw()
            .map_err(|e| plot_err("history", e))?;
        for (k, s) in studies.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            chart
                .draw_series(
                    s.trials
                        .iter()
                        .filter(|t| t.1 <= top)
                        .map(|&(i, v)| Circle::new((i as f64, v), 2, color.mix(0.5).filled())),
                )
                .map_err(|e| plot_err("history", e))?;
            let mut best = f64::INFINITY;
            let line: Vec<(f64, f64)> = s
                .trials
                .iter()
                .map(|&(i, v)| {
                    best = best.min(v);
                    (i as f64, best.min(top))
                })
                .collect();
            chart
                .draw_series(LineSeries::new(line, color.stroke_width(2)))
                .map_err(|e| plot_err("history", e))?
                .label(format!("{} (best so far)", s.name))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 13))
            .draw()
            .map_err(|e| plot_err("history", e))?;
        root.present().map_err(|e| plot_err("history", e))?;
    }
    save(buf, w, h, path)
}

/// The bar groups of a summary: objects, then categories, then all, for one rate.
pub fn success_groups(
    summary: &Summary,
    object_label: &dyn Fn(u32) -> String,
    rate: &dyn Fn(&super::Metrics) -> f64,
) -> Vec<BarGroup> {
    let methods: Vec<&super::MethodSummary> = summary
        .method_order
        .iter()
        .filter_map(|m| summary.methods.get(m))
        .collect();
    let mut groups = Vec::new();
    for &obj in summary.objects.keys() {
        groups.push(BarGroup {
            label: object_label(obj),
            values: methods
                .iter()
                .map(|m| m.objects.get(&obj).map(rate))
                .collect(),
        });
    }
    // Categories in the order of their first object, as the report's tables.
    let present: std::collections::BTreeSet<&String> =
        methods.iter().flat_map(|m| m.categories.keys()).collect();
    let mut cats: Vec<&String> = Vec::new();
    for c in summary.objects.values().filter_map(|o| o.category.as_ref()) {
        if present.contains(c) && !cats.contains(&c) {
            cats.push(c);
        }
    }
    for c in cats {
        groups.push(BarGroup {
            label: c.clone(),
            values: methods
                .iter()
                .map(|m| m.categories.get(c).map(rate))
                .collect(),
        });
    }
    groups.push(BarGroup {
        label: "all".into(),
        values: methods.iter().map(|m| Some(rate(&m.all))).collect(),
    });
    groups
}
