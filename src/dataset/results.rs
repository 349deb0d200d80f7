//! BOP results CSV: `scene_id,im_id,obj_id,score,R,t,time`, R as 9 space-separated floats
//! (row-major), t as 3 space-separated floats in millimetres, time in seconds. Readable by
//! the BOP toolkit; errors name the line (1-based, the header is line 1) and the column.

use super::bop::{fmt_mm, pose_from_bop, pose_to_bop_f32, DatasetError, ROTATION_TOLERANCE};
use super::Estimate;
use crate::geometry::rotation_defect;
use std::fmt::Write as _;
use std::path::Path;

/// The header line the BOP toolkit expects.
pub const RESULTS_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";

const COLUMNS: [&str; 7] = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"];

fn csv_error(line: usize, column: &str, reason: impl Into<String>, path: &Path) -> DatasetError {
    DatasetError::Csv {
        line,
        column: column.to_string(),
        reason: reason.into(),
        path: path.to_path_buf(),
    }
}

fn floats<const N: usize>(
    text: &str,
    line: usize,
    column: &str,
    path: &Path,
) -> Result<[f64; N], DatasetError> {
    let parts: Vec<&str> = text.split_whitespace().collect();
    if parts.len() != N {
        return Err(csv_error(
            line,
            column,
            format!("expected {N} space-separated numbers, got {}", parts.len()),
            path,
        ));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| csv_error(line, column, format!("`{p}` is not a number"), path))?;
    }
    Ok(out)
}

fn int(text: &str, line: usize, column: &str, path: &Path) -> Result<u32, DatasetError> {
    text.trim()
        .parse::<u32>()
        .map_err(|_| csv_error(line, column, format!("`{text}` is not an id"), path))
}

/// Reads a BOP results CSV. The header is required; blank lines are skipped.
pub fn read_results_csv(path: &Path) -> Result<Vec<Estimate>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            DatasetError::Missing {
                what: "results CSV".into(),
                path: path.to_path_buf(),
            }
        } else {
            DatasetError::io("read", &e, path)
        }
    })?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    match lines.next() {
        Some((_, h)) if h.trim() == RESULTS_HEADER => {}
        Some((_, h)) => {
            return Err(csv_error(
                1,
                "header",
                format!("expected `{RESULTS_HEADER}`, got `{}`", h.trim()),
                path,
            ))
        }
        None => return Err(csv_error(1, "header", "empty file", path)),
    }
    let mut out = Vec::new();
    for (line, raw) in lines {
        let raw = raw.trim();
        if raw.is_empty() {
            continue;
        }
        let cells: Vec<&str> = raw.split(',').collect();
        if cells.len() != COLUMNS.len() {
            let column = COLUMNS.get(cells.len()).copied().unwrap_or("time");
            return Err(csv_error(
                line,
                column,
                format!("expected 7 comma-separated columns, got {}", cells.len()),
                path,
            ));
        }
        let scene_id = int(cells[0], line, "scene_id", path)?;
        let im_id = int(cells[1], line, "im_id", path)?;
        let obj_id = int(cells[2], line, "obj_id", path)?;
        let [score] = floats::<1>(cells[3], line, "score", path)?;
        let r = floats::<9>(cells[4], line, "R", path)?;
        let t = floats::<3>(cells[5], line, "t", path)?;
        let [time] = floats::<1>(cells[6], line, "time", path)?;
        let pose = pose_from_bop(&r, &t);
        let defect = rotation_defect(&pose.rotation);
        if defect.is_nan() || defect > ROTATION_TOLERANCE {
            return Err(csv_error(
                line,
                "R",
                format!("not a rotation (defect {defect:.3e})"),
                path,
            ));
        }
        out.push(Estimate {
            scene_id,
            im_id,
            obj_id,
            score: score as f32,
            camera_from_object: pose,
            time_s: time as f32,
        });
    }
    Ok(out)
}

/// Writes a BOP results CSV, rows in the given order, each number the shortest decimal that
/// reads back to the same `f32` (deterministic bytes).
pub fn write_results_csv(path: &Path, estimates: &[Estimate]) -> Result<(), DatasetError> {
    let mut out = String::from(RESULTS_HEADER);
    out.push('\n');
    out += &results_csv_rows(path, estimates)?;
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).map_err(|e| DatasetError::io("create", &e, parent))?;
        }
    }
    std::fs::write(path, out).map_err(|e| DatasetError::io("write", &e, path))
}

/// The rows of a BOP results CSV (no header), as [`write_results_csv`] writes them; `path`
/// names the file in an error (a non-finite number).
pub fn results_csv_rows(path: &Path, estimates: &[Estimate]) -> Result<String, DatasetError> {
    let mut out = String::new();
    for (i, e) in estimates.iter().enumerate() {
        let (r, t) = pose_to_bop_f32(&e.camera_from_object);
        let all_finite = r.iter().chain(&t).all(|v| v.is_finite())
            && e.score.is_finite()
            && e.time_s.is_finite();
        if !all_finite {
            return Err(csv_error(
                i + 2,
                "R/t/score/time",
                "not a finite number",
                path,
            ));
        }
        let r_text = r
            .iter()
            .map(|x| (if *x == 0.0 { 0.0 } else { *x }).to_string())
            .collect::<Vec<_>>()
            .join(" ");
        let t_text = t
            .iter()
            .map(|&x| {
                let mut s = String::new();
                fmt_mm(&mut s, x);
                s
            })
            .collect::<Vec<_>>()
            .join(" ");
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{}",
            e.scene_id, e.im_id, e.obj_id, e.score, r_text, t_text, e.time_s
        );
    }
    Ok(out)
}
