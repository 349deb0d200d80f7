//! BOP files one at a time: the error type, the layout's paths, and readers and writers of
//! `models_info.json`, `scene_camera.json`, `scene_gt.json`, 16-bit depth PNGs and the
//! PartPose reference keypoint.
//!
//! Owns the millimetre ↔ metre conversion at the file edge and every per-file check (a file is
//! refused with an error naming the file and the field). Owns no cross-file checks (an obj_id
//! without a model, a depth image whose size differs from its rgb): those are in
//! [`super::Dataset`].
//!
//! Writers are deterministic: top-level keys are decimal ids in numeric order, one entry per
//! line as BOP's toolkit writes them, object keys in a fixed order, and each number printed as
//! the shortest decimal that reads back to the same `f32` (`f64` for `cam_K`). Same input, same
//! bytes.

use super::{DepthImage, GtInstance, Keypoint, ModelInfo, SceneCamera, Split};
use crate::geometry::{rotation_defect, Pose};
use crate::mesh::Bounds;
use glam::Vec3;
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Largest `rotation_defect` accepted for a rotation read from a file. BOP files carry about
/// six significant digits, which leaves defects near 1e-6; 1e-3 still refuses anything that is
/// not meant to be a rotation (a scaled or sheared matrix, a transposed row order is accepted
/// since it is a rotation too).
pub const ROTATION_TOLERANCE: f32 = 1e-3;

/// The largest value a 16-bit depth PNG holds.
const DEPTH_PNG_MAX: f64 = u16::MAX as f64;

/// What went wrong with a dataset file. Every variant names the file (`path`, last) and, where
/// there is one, the field, key or line.
#[derive(Debug, Clone, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot {op} {}: {reason}", path.display())]
    Io {
        op: &'static str,
        reason: String,
        path: PathBuf,
    },
    #[error("missing {what}: {}", path.display())]
    Missing { what: String, path: PathBuf },
    #[error("invalid JSON at line {line}, column {column}: {reason}: {}", path.display())]
    Json {
        line: usize,
        column: usize,
        reason: String,
        path: PathBuf,
    },
    #[error("field `{field}`: {reason}: {}", path.display())]
    Field {
        field: String,
        reason: String,
        path: PathBuf,
    },
    #[error("image: {reason}: {}", path.display())]
    Image { reason: String, path: PathBuf },
    /// A mesh that cannot be read, or whose size says it is in another unit than assumed.
    #[error("mesh: {reason}: {}", path.display())]
    Mesh { reason: String, path: PathBuf },
    #[error("line {line}, column `{column}`: {reason}: {}", path.display())]
    Csv {
        line: usize,
        column: String,
        reason: String,
        path: PathBuf,
    },
}

impl DatasetError {
    pub(crate) fn field(field: impl Into<String>, reason: impl Into<String>, path: &Path) -> Self {
        DatasetError::Field {
            field: field.into(),
            reason: reason.into(),
            path: path.to_path_buf(),
        }
    }

    pub(crate) fn io(op: &'static str, err: &std::io::Error, path: &Path) -> Self {
        DatasetError::Io {
            op,
            reason: err.to_string(),
            path: path.to_path_buf(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Layout

/// `root/<split>/<scene_id:06>`, e.g. `root/test/000001`.
pub fn scene_dir(root: &Path, split: Split, scene_id: u32) -> PathBuf {
    root.join(split.dir_name()).join(format!("{scene_id:06}"))
}

/// `root/models/models_info.json`.
pub fn models_info_path(root: &Path) -> PathBuf {
    root.join("models").join("models_info.json")
}

/// `root/reference/obj_XXXXXX`, holding `rgb.png` and `keypoint.json`.
pub fn reference_dir(root: &Path, obj_id: u32) -> PathBuf {
    root.join("reference").join(format!("obj_{obj_id:06}"))
}

/// Which BOP mask folder: the whole visible object or (PartPose) its rigid part only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MaskKind {
    /// `mask_visib/`: visible pixels of the whole object.
    Visib,
    /// `mask_rigid/`: visible pixels of the rigid part only.
    Rigid,
}

impl MaskKind {
    pub fn dir_name(&self) -> &'static str {
        match self {
            MaskKind::Visib => "mask_visib",
            MaskKind::Rigid => "mask_rigid",
        }
    }
}

/// `scene/<kind>/<im_id:06>_<gt_index:06>.png`, BOP's mask naming.
pub fn mask_path(scene: &Path, kind: MaskKind, im_id: u32, gt_index: usize) -> PathBuf {
    scene
        .join(kind.dir_name())
        .join(format!("{im_id:06}_{gt_index:06}.png"))
}

// ---------------------------------------------------------------------------------------------
// Number formatting

/// Shortest decimal that reads back to the same `f32`; `-0` is written as `0`.
fn fmt_f32(out: &mut String, x: f32) {
    let x = if x == 0.0 { 0.0 } else { x };
    let _ = write!(out, "{x}");
}

/// `cam_K` entries: a value that is exactly an `f32` (intrinsics are `f32` in memory, so most
/// are) is written as the `f32`'s shortest text (`612.4`, not `612.4000244140625`); it reads
/// back to the same `f32`. Other values keep their shortest `f64` text.
fn fmt_f64(out: &mut String, x: f64) {
    let x = if x == 0.0 { 0.0 } else { x };
    let single = x as f32;
    if single as f64 == x {
        let _ = write!(out, "{single}");
    } else {
        let _ = write!(out, "{x}");
    }
}

/// A length held in metres, written in millimetres as the shortest decimal that reads back
/// (through [`mm_to_m`]) to the same `f32`: 0.0781 m is written `78.1`, not `78.100006`.
pub(crate) fn fmt_mm(out: &mut String, m: f32) {
    if m == 0.0 {
        out.push('0');
        return;
    }
    let mm = m as f64 * 1000.0;
    for decimals in 0..=12 {
        let s = format!("{mm:.decimals$}");
        if s.parse::<f64>().map(mm_to_m) == Ok(m) {
            out.push_str(&s);
            return;
        }
    }
    // Shortest f64 text always reads back to the same f64, hence the same f32.
    let _ = write!(out, "{mm}");
}

/// Millimetres on disk to metres in memory, in f64 so that the decimal text decides the value.
pub(crate) fn mm_to_m(mm: f64) -> f32 {
    (mm / 1000.0) as f32
}

fn fmt_array_mm(out: &mut String, values_m: &[f32]) {
    out.push('[');
    for (i, v) in values_m.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        fmt_mm(out, *v);
    }
    out.push(']');
}

/// A pose from BOP's row-major rotation and translation in mm. Unlike `Pose::from_bop`, the
/// mm → m division is done in f64 so that text written by [`fmt_mm`] reads back exactly.
pub(crate) fn pose_from_bop(r: &[f64; 9], t_mm: &[f64; 3]) -> Pose {
    let rotation = glam::Mat3::from_cols(
        Vec3::new(r[0] as f32, r[3] as f32, r[6] as f32),
        Vec3::new(r[1] as f32, r[4] as f32, r[7] as f32),
        Vec3::new(r[2] as f32, r[5] as f32, r[8] as f32),
    );
    let translation = Vec3::new(mm_to_m(t_mm[0]), mm_to_m(t_mm[1]), mm_to_m(t_mm[2]));
    Pose::new(rotation, translation)
}

fn check_finite_f32(values: &[f32], field: &str, path: &Path) -> Result<(), DatasetError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(DatasetError::field(field, "not a finite number", path))
    }
}

fn fmt_array_f32(out: &mut String, values: &[f32]) {
    out.push('[');
    for (i, v) in values.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        fmt_f32(out, *v);
    }
    out.push(']');
}

/// A pose as BOP's row-major rotation and its translation (still in metres; [`fmt_mm`] writes
/// it in mm), as the `f32`s the pose has in memory, so that the file round-trips exactly.
pub(crate) fn pose_to_bop_f32(pose: &Pose) -> ([f32; 9], [f32; 3]) {
    let r = pose.rotation;
    let rows = [r.row(0), r.row(1), r.row(2)];
    let mut rot = [0.0f32; 9];
    for (i, row) in rows.iter().enumerate() {
        rot[3 * i] = row.x;
        rot[3 * i + 1] = row.y;
        rot[3 * i + 2] = row.z;
    }
    let t = pose.translation;
    (rot, [t.x, t.y, t.z])
}

fn write_file(path: &Path, text: &str) -> Result<(), DatasetError> {
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).map_err(|e| DatasetError::io("create", &e, parent))?;
        }
    }
    std::fs::write(path, text).map_err(|e| DatasetError::io("write", &e, path))
}

// ---------------------------------------------------------------------------------------------
// Writers

/// Writes `models_info.json` (millimetres, BOP keys). Entries are keyed by `obj_id`; a repeated
/// id is refused.
pub fn write_models_info(path: &Path, infos: &[ModelInfo]) -> Result<(), DatasetError> {
    let mut by_id = BTreeMap::new();
    for info in infos {
        if by_id.insert(info.obj_id, info).is_some() {
            return Err(DatasetError::field(
                info.obj_id.to_string(),
                "obj_id given twice",
                path,
            ));
        }
    }
    let mut out = String::from("{\n");
    for (n, (id, info)) in by_id.iter().enumerate() {
        let (min, size) = (info.bounds.min, info.bounds.size);
        let values = [info.diameter_m, min.x, min.y, min.z, size.x, size.y, size.z];
        check_finite_f32(&values, &id.to_string(), path)?;
        let _ = write!(out, "  \"{id}\": {{");
        for (i, key) in [
            "diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z",
        ]
        .iter()
        .enumerate()
        {
            if i > 0 {
                out.push_str(", ");
            }
            let _ = write!(out, "\"{key}\": ");
            fmt_mm(&mut out, values[i]);
        }
        out.push('}');
        out.push_str(if n + 1 < by_id.len() { ",\n" } else { "\n" });
    }
    out.push_str("}\n");
    write_file(path, &out)
}

/// Writes `scene_camera.json`: `cam_K`, `depth_scale`, and `cam_R_w2c`/`cam_t_w2c` (the inverse
/// of `world_from_camera`, in mm) where the camera has a world pose.
pub fn write_scene_camera(
    path: &Path,
    cams: &BTreeMap<u32, SceneCamera>,
) -> Result<(), DatasetError> {
    let mut out = String::from("{\n");
    for (n, (im_id, cam)) in cams.iter().enumerate() {
        if !cam.cam_k.iter().all(|v| v.is_finite()) {
            return Err(DatasetError::field(
                format!("{im_id}.cam_K"),
                "not a finite number",
                path,
            ));
        }
        if !(cam.depth_scale.is_finite() && cam.depth_scale > 0.0) {
            return Err(DatasetError::field(
                format!("{im_id}.depth_scale"),
                format!("must be a positive number, got {}", cam.depth_scale),
                path,
            ));
        }
        let _ = write!(out, "  \"{im_id}\": {{\"cam_K\": [");
        for (i, v) in cam.cam_k.iter().enumerate() {
            if i > 0 {
                out.push_str(", ");
            }
            fmt_f64(&mut out, *v);
        }
        out.push(']');
        if let Some(world_from_camera) = &cam.world_from_camera {
            let (r, t) = pose_to_bop_f32(&world_from_camera.inverse());
            check_finite_f32(&r, &format!("{im_id}.cam_R_w2c"), path)?;
            check_finite_f32(&t, &format!("{im_id}.cam_t_w2c"), path)?;
            out.push_str(", \"cam_R_w2c\": ");
            fmt_array_f32(&mut out, &r);
            out.push_str(", \"cam_t_w2c\": ");
            fmt_array_mm(&mut out, &t);
        }
        out.push_str(", \"depth_scale\": ");
        fmt_f32(&mut out, cam.depth_scale);
        out.push('}');
        out.push_str(if n + 1 < cams.len() { ",\n" } else { "\n" });
    }
    out.push_str("}\n");
    write_file(path, &out)
}

/// Writes `scene_gt.json`: per image, the instances' `cam_R_m2c`, `cam_t_m2c` (mm) and `obj_id`,
/// in the given order (the order is the `gt_index` of the mask files).
pub fn write_scene_gt(
    path: &Path,
    gt: &BTreeMap<u32, Vec<GtInstance>>,
) -> Result<(), DatasetError> {
    let mut out = String::from("{\n");
    for (n, (im_id, instances)) in gt.iter().enumerate() {
        let _ = write!(out, "  \"{im_id}\": [");
        for (i, inst) in instances.iter().enumerate() {
            let (r, t) = pose_to_bop_f32(&inst.camera_from_object);
            check_finite_f32(&r, &format!("{im_id}[{i}].cam_R_m2c"), path)?;
            check_finite_f32(&t, &format!("{im_id}[{i}].cam_t_m2c"), path)?;
            if i > 0 {
                out.push_str(", ");
            }
            out.push_str("{\"cam_R_m2c\": ");
            fmt_array_f32(&mut out, &r);
            out.push_str(", \"cam_t_m2c\": ");
            fmt_array_mm(&mut out, &t);
            let _ = write!(out, ", \"obj_id\": {}", inst.obj_id);
            if !inst.joint_states.is_empty() {
                out.push_str(", \"joint_states\": {");
                for (k, (name, q)) in inst.joint_states.iter().enumerate() {
                    check_finite_f32(&[*q], &format!("{im_id}[{i}].joint_states.{name}"), path)?;
                    let sep = if k > 0 { ", " } else { "" };
                    let _ = write!(out, "{sep}{}: {q}", Value::String(name.clone()));
                }
                out.push('}');
            }
            out.push('}');
        }
        out.push(']');
        out.push_str(if n + 1 < gt.len() { ",\n" } else { "\n" });
    }
    out.push_str("}\n");
    write_file(path, &out)
}

/// Writes a 16-bit depth PNG: `value = round(depth_mm / depth_scale)`, 0 (no reading) stays 0.
///
/// A depth that does not fit in 16 bits (beyond `65535 · depth_scale` mm, 6.5 m at 0.1 mm) is
/// refused rather than clamped: a clamped value would read back as a wrong but plausible
/// depth. Negative or non-finite depths are refused too; "no reading" is 0.
pub fn write_depth_png(
    path: &Path,
    depth: &DepthImage,
    depth_scale: f32,
) -> Result<(), DatasetError> {
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(DatasetError::field(
            "depth_scale",
            format!("must be a positive number, got {depth_scale}"),
            path,
        ));
    }
    let expected = depth.width as usize * depth.height as usize;
    if depth.depth_m.len() != expected {
        return Err(DatasetError::Image {
            reason: format!(
                "{} depth values for a {}x{} image",
                depth.depth_m.len(),
                depth.width,
                depth.height
            ),
            path: path.to_path_buf(),
        });
    }
    let mut values = Vec::with_capacity(expected);
    for (i, &z) in depth.depth_m.iter().enumerate() {
        let (x, y) = (i % depth.width as usize, i / depth.width as usize);
        if !z.is_finite() || z < 0.0 {
            return Err(DatasetError::Image {
                reason: format!("depth at pixel ({x}, {y}) is {z}; use 0 for no reading"),
                path: path.to_path_buf(),
            });
        }
        // f64 so that mm / scale is exact for values written at 0.1 mm steps.
        let v = (z as f64 * 1000.0 / depth_scale as f64).round();
        if v > DEPTH_PNG_MAX {
            return Err(DatasetError::Image {
                reason: format!(
                    "depth {z} m at pixel ({x}, {y}) exceeds 16 bits at depth_scale {depth_scale}"
                ),
                path: path.to_path_buf(),
            });
        }
        values.push(v as u16);
    }
    let img: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
        image::ImageBuffer::from_raw(depth.width, depth.height, values).ok_or_else(|| {
            DatasetError::Image {
                reason: "buffer does not match the image size".into(),
                path: path.to_path_buf(),
            }
        })?;
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).map_err(|e| DatasetError::io("create", &e, parent))?;
        }
    }
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| DatasetError::Image {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })
}

/// Writes `keypoint.json`: `{"obj_id": N, "uv": [u, v]}`.
pub fn write_keypoint(path: &Path, kp: &Keypoint) -> Result<(), DatasetError> {
    check_finite_f32(&kp.uv, "uv", path)?;
    let mut out = format!("{{\"obj_id\": {}, \"uv\": ", kp.obj_id);
    fmt_array_f32(&mut out, &kp.uv);
    out.push_str("}\n");
    write_file(path, &out)
}

// ---------------------------------------------------------------------------------------------
// Readers

/// Reads and parses a JSON file; a syntax error names its line and column.
pub(crate) fn read_json(path: &Path, what: &str) -> Result<Value, DatasetError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(DatasetError::Missing {
                what: what.to_string(),
                path: path.to_path_buf(),
            })
        }
        Err(e) => return Err(DatasetError::io("read", &e, path)),
    };
    serde_json::from_str(&text).map_err(|e| DatasetError::Json {
        line: e.line(),
        column: e.column(),
        reason: e.to_string(),
        path: path.to_path_buf(),
    })
}

fn as_object<'a>(
    v: &'a Value,
    field: &str,
    path: &Path,
) -> Result<&'a serde_json::Map<String, Value>, DatasetError> {
    v.as_object()
        .ok_or_else(|| DatasetError::field(field, "expected a JSON object", path))
}

/// A top-level key: an id as a decimal string.
fn parse_id(key: &str, path: &Path) -> Result<u32, DatasetError> {
    key.parse::<u32>()
        .map_err(|_| DatasetError::field(key, "key is not a decimal id", path))
}

fn get<'a>(
    obj: &'a serde_json::Map<String, Value>,
    key: &str,
    field: &str,
    path: &Path,
) -> Result<&'a Value, DatasetError> {
    obj.get(key)
        .ok_or_else(|| DatasetError::field(field, "missing", path))
}

fn number(v: &Value, field: &str, path: &Path) -> Result<f64, DatasetError> {
    v.as_f64()
        .ok_or_else(|| DatasetError::field(field, format!("expected a number, got {v}"), path))
}

fn numbers<const N: usize>(v: &Value, field: &str, path: &Path) -> Result<[f64; N], DatasetError> {
    let arr = v.as_array().ok_or_else(|| {
        DatasetError::field(field, format!("expected {N} numbers, got {v}"), path)
    })?;
    if arr.len() != N {
        return Err(DatasetError::field(
            field,
            format!("expected {N} numbers, got {}", arr.len()),
            path,
        ));
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(arr) {
        *o = number(x, field, path)?;
    }
    Ok(out)
}

fn obj_id(v: &Value, field: &str, path: &Path) -> Result<u32, DatasetError> {
    v.as_u64()
        .and_then(|x| u32::try_from(x).ok())
        .ok_or_else(|| DatasetError::field(field, format!("expected an id, got {v}"), path))
}

/// A BOP rotation + translation (mm) pair; refuses a matrix that is not a rotation.
fn read_pose(
    obj: &serde_json::Map<String, Value>,
    r_key: &str,
    t_key: &str,
    prefix: &str,
    path: &Path,
) -> Result<Pose, DatasetError> {
    let r_field = format!("{prefix}.{r_key}");
    let t_field = format!("{prefix}.{t_key}");
    let r: [f64; 9] = numbers(get(obj, r_key, &r_field, path)?, &r_field, path)?;
    let t: [f64; 3] = numbers(get(obj, t_key, &t_field, path)?, &t_field, path)?;
    let pose = pose_from_bop(&r, &t);
    let defect = rotation_defect(&pose.rotation);
    if defect.is_nan() || defect > ROTATION_TOLERANCE {
        return Err(DatasetError::field(
            r_field,
            format!("not a rotation (|RᵀR − I|, |det R − 1| up to {defect:.3e})"),
            path,
        ));
    }
    if !pose.translation.is_finite() {
        return Err(DatasetError::field(t_field, "not a finite number", path));
    }
    Ok(pose)
}

/// Reads `models_info.json` (mm) into metres, keyed by obj_id.
pub fn read_models_info(path: &Path) -> Result<BTreeMap<u32, ModelInfo>, DatasetError> {
    let json = read_json(path, "models_info.json")?;
    let top = as_object(&json, "(top level)", path)?;
    let mut out = BTreeMap::new();
    for (key, entry) in top {
        let id = parse_id(key, path)?;
        let obj = as_object(entry, key, path)?;
        let mut mm = [0.0f64; 7];
        for (value, name) in mm.iter_mut().zip([
            "diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z",
        ]) {
            let field = format!("{key}.{name}");
            *value = number(get(obj, name, &field, path)?, &field, path)?;
        }
        if mm[0].is_nan() || mm[0] <= 0.0 {
            return Err(DatasetError::field(
                format!("{key}.diameter"),
                format!("must be positive, got {}", mm[0]),
                path,
            ));
        }
        for (i, name) in ["size_x", "size_y", "size_z"].iter().enumerate() {
            if mm[4 + i] < 0.0 {
                return Err(DatasetError::field(
                    format!("{key}.{name}"),
                    format!("must not be negative, got {}", mm[4 + i]),
                    path,
                ));
            }
        }
        let m = mm_to_m;
        out.insert(
            id,
            ModelInfo {
                obj_id: id,
                diameter_m: m(mm[0]),
                bounds: Bounds {
                    min: Vec3::new(m(mm[1]), m(mm[2]), m(mm[3])),
                    size: Vec3::new(m(mm[4]), m(mm[5]), m(mm[6])),
                },
            },
        );
    }
    Ok(out)
}

/// Checks a `cam_K` that [`crate::geometry::Intrinsics`] can represent: positive focal lengths,
/// no skew, last row `0 0 1`.
fn check_cam_k(k: &[f64; 9], field: &str, path: &Path) -> Result<(), DatasetError> {
    let shape_ok = k[1] == 0.0 && k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0;
    if !shape_ok {
        return Err(DatasetError::field(
            field,
            "expected [fx, 0, cx, 0, fy, cy, 0, 0, 1]",
            path,
        ));
    }
    if !(k[0] > 0.0 && k[4] > 0.0 && k.iter().all(|v| v.is_finite())) {
        return Err(DatasetError::field(
            field,
            "focal lengths must be positive",
            path,
        ));
    }
    Ok(())
}

/// One entry of a file keyed by image id, as read: the value, or why that entry is unusable.
/// The file's other entries are unaffected.
pub type Entries<T> = BTreeMap<u32, Result<T, DatasetError>>;

/// Reads `scene_camera.json`, strictly: the first bad entry is the error.
/// [`read_scene_camera_entries`] with no stated `depth_scale`.
pub fn read_scene_camera(path: &Path) -> Result<BTreeMap<u32, SceneCamera>, DatasetError> {
    read_scene_camera_entries(path, None)?
        .into_iter()
        .map(|(k, v)| Ok((k, v?)))
        .collect()
}

/// Reads `scene_camera.json` entry by entry. The file as a whole fails only when it cannot be
/// read or parsed, or a key is not a decimal image id; a bad entry is that image's error.
///
/// `cam_K` is required. `depth_scale` is required too (the depth of every job is
/// `png_value · depth_scale` mm, so a guessed scale gives depths that look valid and are
/// wrong); `stated_depth_scale` (`--depth-scale`) is used where an entry has none, never over
/// an entry's own value. It must be positive. `cam_R_w2c`/`cam_t_w2c` are optional but come
/// together.
pub fn read_scene_camera_entries(
    path: &Path,
    stated_depth_scale: Option<f32>,
) -> Result<Entries<SceneCamera>, DatasetError> {
    let json = read_json(path, "scene_camera.json")?;
    let top = as_object(&json, "(top level)", path)?;
    let mut out = BTreeMap::new();
    for (key, entry) in top {
        let im_id = parse_id(key, path)?;
        out.insert(
            im_id,
            scene_camera_entry(key, entry, stated_depth_scale, path),
        );
    }
    Ok(out)
}

fn scene_camera_entry(
    key: &str,
    entry: &Value,
    stated_depth_scale: Option<f32>,
    path: &Path,
) -> Result<SceneCamera, DatasetError> {
    let obj = as_object(entry, key, path)?;
    let k_field = format!("{key}.cam_K");
    let cam_k: [f64; 9] = numbers(get(obj, "cam_K", &k_field, path)?, &k_field, path)?;
    check_cam_k(&cam_k, &k_field, path)?;
    let world_from_camera = match (obj.contains_key("cam_R_w2c"), obj.contains_key("cam_t_w2c")) {
        (false, false) => None,
        (true, false) => {
            return Err(DatasetError::field(
                format!("{key}.cam_t_w2c"),
                "missing (cam_R_w2c is given)",
                path,
            ))
        }
        (false, true) => {
            return Err(DatasetError::field(
                format!("{key}.cam_R_w2c"),
                "missing (cam_t_w2c is given)",
                path,
            ))
        }
        (true, true) => Some(read_pose(obj, "cam_R_w2c", "cam_t_w2c", key, path)?.inverse()),
    };
    let scale_field = format!("{key}.depth_scale");
    let depth_scale = match (obj.get("depth_scale"), stated_depth_scale) {
        (Some(v), _) => number(v, &scale_field, path)? as f32,
        (None, Some(stated)) => stated,
        (None, None) => {
            return Err(DatasetError::field(
                scale_field,
                "missing (depth is png_value · depth_scale mm; if the dataset really has \
                 none, state it with --depth-scale)",
                path,
            ))
        }
    };
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(DatasetError::field(
            scale_field,
            format!("must be a positive number, got {depth_scale}"),
            path,
        ));
    }
    Ok(SceneCamera {
        cam_k,
        depth_scale,
        world_from_camera,
    })
}

/// One instance of a `scene_gt.json` entry read leniently: its object, and its pose or why the
/// pose is unusable (a job that does not need the pose can still use the instance).
#[derive(Debug, Clone)]
pub struct GtRecord {
    pub obj_id: u32,
    pub camera_from_object: Result<Pose, DatasetError>,
    /// The optional `joint_states` key of an articulated object (radians or metres by joint).
    pub joint_states: Result<BTreeMap<String, f32>, DatasetError>,
}

/// Reads `scene_gt.json` strictly: the first bad entry or instance is the error. Does not
/// check obj_ids against the models ([`super::Dataset::scene_gt`] does).
pub fn read_scene_gt(path: &Path) -> Result<BTreeMap<u32, Vec<GtInstance>>, DatasetError> {
    let mut out = BTreeMap::new();
    for (im_id, records) in read_scene_gt_entries(path)? {
        let instances = records?
            .into_iter()
            .map(|r| {
                Ok(GtInstance {
                    obj_id: r.obj_id,
                    camera_from_object: r.camera_from_object?,
                    joint_states: r.joint_states?,
                })
            })
            .collect::<Result<Vec<_>, DatasetError>>()?;
        out.insert(im_id, instances);
    }
    Ok(out)
}

/// Reads `scene_gt.json` entry by entry. The file as a whole fails only when it cannot be
/// read or parsed, or a key is not a decimal image id. An image's entry fails when it is not a
/// list or one of its instances has no readable `obj_id` (its objects are then unknown); an
/// instance whose pose is bad keeps its object and carries the pose's error.
pub fn read_scene_gt_entries(path: &Path) -> Result<Entries<Vec<GtRecord>>, DatasetError> {
    let json = read_json(path, "scene_gt.json")?;
    let top = as_object(&json, "(top level)", path)?;
    let mut out = BTreeMap::new();
    for (key, entry) in top {
        let im_id = parse_id(key, path)?;
        out.insert(im_id, scene_gt_entry(key, entry, path));
    }
    Ok(out)
}

/// An instance's optional `joint_states`: an object of joint name → finite number.
fn read_joint_states(
    obj: &serde_json::Map<String, Value>,
    prefix: &str,
    path: &Path,
) -> Result<BTreeMap<String, f32>, DatasetError> {
    let mut out = BTreeMap::new();
    let Some(v) = obj.get("joint_states") else {
        return Ok(out);
    };
    let field = format!("{prefix}.joint_states");
    let map = v.as_object().ok_or_else(|| {
        DatasetError::field(&field, "expected an object of joint name to state", path)
    })?;
    for (name, q) in map {
        let q = q.as_f64().filter(|q| q.is_finite()).ok_or_else(|| {
            DatasetError::field(
                format!("{field}.{name}"),
                "expected a finite number (radians or metres)",
                path,
            )
        })?;
        out.insert(name.clone(), q as f32);
    }
    Ok(out)
}

fn scene_gt_entry(key: &str, entry: &Value, path: &Path) -> Result<Vec<GtRecord>, DatasetError> {
    let list = entry
        .as_array()
        .ok_or_else(|| DatasetError::field(key, "expected a list of instances", path))?;
    let mut records = Vec::with_capacity(list.len());
    for (i, inst) in list.iter().enumerate() {
        let prefix = format!("{key}[{i}]");
        let obj = as_object(inst, &prefix, path)?;
        let id_field = format!("{prefix}.obj_id");
        let obj_id = obj_id(get(obj, "obj_id", &id_field, path)?, &id_field, path)?;
        records.push(GtRecord {
            obj_id,
            camera_from_object: read_pose(obj, "cam_R_m2c", "cam_t_m2c", &prefix, path),
            joint_states: read_joint_states(obj, &prefix, path),
        });
    }
    Ok(records)
}

/// Reads `keypoint.json`.
pub fn read_keypoint(path: &Path) -> Result<Keypoint, DatasetError> {
    let json = read_json(path, "keypoint.json")?;
    let obj = as_object(&json, "(top level)", path)?;
    let obj_id = obj_id(get(obj, "obj_id", "obj_id", path)?, "obj_id", path)?;
    let uv: [f64; 2] = numbers(get(obj, "uv", "uv", path)?, "uv", path)?;
    Ok(Keypoint {
        obj_id,
        uv: [uv[0] as f32, uv[1] as f32],
    })
}

fn image_error(e: image::ImageError, path: &Path) -> DatasetError {
    match e {
        image::ImageError::IoError(io) if io.kind() == std::io::ErrorKind::NotFound => {
            DatasetError::Missing {
                what: "image".into(),
                path: path.to_path_buf(),
            }
        }
        other => DatasetError::Image {
            reason: other.to_string(),
            path: path.to_path_buf(),
        },
    }
}

/// Width and height from the file's header, without decoding the pixels.
pub fn image_size(path: &Path) -> Result<(u32, u32), DatasetError> {
    image::image_dimensions(path).map_err(|e| image_error(e, path))
}

/// Reads an 8-bit RGB image (PNG or JPEG; an alpha channel is dropped).
pub fn read_rgb(path: &Path) -> Result<image::RgbImage, DatasetError> {
    let img = image::open(path).map_err(|e| image_error(e, path))?;
    Ok(img.to_rgb8())
}

/// Reads an 8-bit mask (0 = outside); refuses anything but a single-channel 8-bit PNG.
pub fn read_mask(path: &Path) -> Result<image::GrayImage, DatasetError> {
    match image::open(path).map_err(|e| image_error(e, path))? {
        image::DynamicImage::ImageLuma8(m) => Ok(m),
        other => Err(DatasetError::Image {
            reason: format!(
                "expected an 8-bit grayscale mask, found {:?}",
                other.color()
            ),
            path: path.to_path_buf(),
        }),
    }
}

/// Reads a 16-bit depth PNG into metres: `depth_m = value · depth_scale / 1000`, 0 stays 0.
/// Refuses an 8-bit or colour PNG (its values would not be depths) and a bad `depth_scale`.
pub fn read_depth_png(path: &Path, depth_scale: f32) -> Result<DepthImage, DatasetError> {
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(DatasetError::field(
            "depth_scale",
            format!("must be a positive number, got {depth_scale}"),
            path,
        ));
    }
    let img = match image::open(path).map_err(|e| image_error(e, path))? {
        image::DynamicImage::ImageLuma16(m) => m,
        other => {
            return Err(DatasetError::Image {
                reason: format!(
                    "expected a 16-bit grayscale depth PNG, found {:?}",
                    other.color()
                ),
                path: path.to_path_buf(),
            })
        }
    };
    let scale_m = depth_scale as f64 / 1000.0;
    let depth_m = img
        .as_raw()
        .iter()
        .map(|&v| (v as f64 * scale_m) as f32)
        .collect();
    Ok(DepthImage {
        width: img.width(),
        height: img.height(),
        depth_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn mm_text_reads_back_to_the_same_metres(m in -10.0f32..10.0) {
            let mut s = String::new();
            fmt_mm(&mut s, m);
            let back = mm_to_m(s.parse::<f64>().unwrap());
            prop_assert_eq!(back, m);
            // Never longer than the 9 significant digits an f32 needs, plus sign and point.
            prop_assert!(s.len() <= 16, "{}", s);
        }
    }

    #[test]
    fn mm_text_is_the_short_decimal() {
        let text = |m: f32| {
            let mut s = String::new();
            fmt_mm(&mut s, m);
            s
        };
        assert_eq!(text(0.0781), "78.1");
        assert_eq!(text(-0.05), "-50");
        assert_eq!(text(-0.0), "0");
        assert_eq!(text(0.3125), "312.5");
    }
}
