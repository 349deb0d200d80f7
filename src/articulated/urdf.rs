//! URDF files of articulated objects: reading one into an [`Articulated`] (each link's visual
//! meshes in metres in the link frame, each joint's origin, axis and limits) and writing one
//! that reads back to the same model.
//!
//! Owns the URDF conventions at the file edge, so nothing past it sees them: ROS metres times
//! a mesh's `scale` (where [`Mesh::load`] reads PLY and OBJ as BOP millimetres), fixed-axis
//! roll-pitch-yaw (`R = Rz(yaw) · Ry(pitch) · Rx(roll)`), the default axis (1, 0, 0), and mesh
//! references relative to the URDF's folder. Owns no kinematics (see [`super`]).
//!
//! What is read: per link, every `<visual>` whose geometry is a `<mesh>` (PLY, OBJ, glTF or
//! GLB, as [`Mesh::load`] reads them), a `<box>`, a `<cylinder>` or a `<sphere>`, merged into
//! one mesh and coloured by its `<material>` colour when the file gives none; capsules are
//! skipped. Joints of type revolute, continuous (a revolute joint limited to −π..π),
//! prismatic or fixed; `<mimic>`, `<dynamics>`, `<calibration>`, collisions, inertials and
//! transmissions are ignored.

use super::{Articulated, ArticulatedError, Joint, JointKind, Link};
use crate::geometry::Pose;
use crate::mesh::{Mesh, MM_PER_M};
use glam::{DMat3, DVec3, Mat3, Vec3};
use std::f32::consts::PI;
use std::path::{Path, PathBuf};

/// Joint types partpose models (URDF spells them in lower case).
const SUPPORTED_JOINT_TYPES: [&str; 4] = ["revolute", "continuous", "prismatic", "fixed"];

/// What [`write`] puts in every `<limit>` besides the range: URDF requires effort and
/// velocity, and partpose only ever reads the range.
const WRITTEN_EFFORT_AND_VELOCITY: &str = "effort=\"1\" velocity=\"1\"";

/// Tessellation of `<cylinder>` and `<sphere>` visuals: fine enough that the silhouette is
/// within 0.5 % of the radius, coarse enough to stay a few hundred triangles.
const ROUND_SEGMENTS: usize = 32;
const SPHERE_RINGS: usize = 16;

/// Reads the URDF at `path` into a model (metres, radians; the root link's frame is the object
/// frame).
///
/// Mesh references are resolved against the URDF's folder: a plain relative name as is, a
/// `file://` prefix stripped (an absolute path is used as it stands), and
/// `package://PKG/rest` — with no ROS package path to look in — at the first of these that
/// exists: `rest` under the nearest enclosing folder named `PKG` (the URDF inside its
/// package, as ROS lays it out), `rest` under the URDF's folder, or `PKG/rest` under it.
///
/// Errors name the joint, link or value and the file: [`ArticulatedError::UnknownJointType`]
/// for floating, planar or any other type, [`ArticulatedError::LimitsReversed`],
/// [`ArticulatedError::ZeroAxis`], [`ArticulatedError::NoMesh`] for a link without a usable
/// visual, [`ArticulatedError::MissingMesh`], [`ArticulatedError::Mesh`] for a mesh file that
/// does not load, [`ArticulatedError::UnknownLink`], [`ArticulatedError::NotATree`], and
/// [`ArticulatedError::Xml`] for anything else the file gets wrong.
pub fn load(path: &Path) -> Result<Articulated, ArticulatedError> {
    let text = std::fs::read_to_string(path).map_err(|e| ArticulatedError::Io {
        reason: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // urdf-rs rejects an unknown joint type (and, from URDF 1.2 on, reversed limits) with a
    // generic deserialisation message; the scan finds them first so the named error wins.
    let scanned = scan_joints(&text);
    for j in &scanned {
        check_scanned(j, path)?;
    }
    let robot = urdf_rs::read_from_string(&text).map_err(|e| xml_error(e.to_string(), path))?;

    let mut links = Vec::with_capacity(robot.links.len());
    for link in &robot.links {
        if links.iter().any(|l: &Link| l.name == link.name) {
            return Err(xml_error(
                format!("two links are named '{}'", link.name),
                path,
            ));
        }
        links.push(Link {
            name: link.name.clone(),
            mesh: link_mesh(link, &robot.materials, dir, path)?,
        });
    }
    let mut joints: Vec<Joint> = Vec::with_capacity(robot.joints.len());
    for joint in &robot.joints {
        if joints.iter().any(|j| j.name == joint.name) {
            return Err(xml_error(
                format!("two joints are named '{}'", joint.name),
                path,
            ));
        }
        let scan = scanned.iter().find(|s| s.name == joint.name);
        joints.push(read_joint(joint, scan, &links, path)?);
    }
    Articulated::new(robot.name, links, joints, path)
}

/// Writes `model` as a URDF at `path`, link `i`'s visual being the mesh file `mesh_files[i]`
/// (a name relative to the URDF's folder) in millimetres, as [`crate::mesh::write_ply`] writes
/// meshes, hence `scale="0.001 0.001 0.001"`. Every joint keeps its type (revolute,
/// prismatic or fixed), origin (`xyz` and fixed-axis `rpy`), axis and limits, so [`load`]
/// gives back the same joints and link poses (to float precision). The file is written
/// atomically; the meshes must be written first.
///
/// The synthetic data generator writes its articulated models beside the BOP models this way:
/// `models/obj_XXXXXX.urdf` with the link meshes `models/obj_XXXXXX_<link>.ply`
/// (see [`write_with_meshes`]).
pub fn write(
    path: &Path,
    model: &Articulated,
    mesh_files: &[String],
) -> Result<(), ArticulatedError> {
    if mesh_files.len() != model.links.len() {
        return Err(ArticulatedError::Write {
            reason: format!(
                "{} mesh files given for the {} links of model '{}'",
                mesh_files.len(),
                model.links.len(),
                model.name
            ),
            path: path.to_path_buf(),
        });
    }
    let text = to_urdf(model, mesh_files).map_err(|reason| ArticulatedError::Write {
        reason,
        path: path.to_path_buf(),
    })?;
    crate::files::write_atomic(path, text.as_bytes()).map_err(|e| ArticulatedError::Write {
        reason: e.to_string(),
        path: path.to_path_buf(),
    })
}

/// Writes every link's mesh beside `path` as `<stem>_<link>.ply` (millimetres, as BOP models
/// are; characters other than letters, digits, `-`, `_` and `.` in the link name become `_`)
/// and then the URDF itself with [`write`]. Returns the mesh files written, in link order.
/// For `models/obj_000001.urdf` and a link `lid` the mesh is `models/obj_000001_lid.ply`.
pub fn write_with_meshes(
    path: &Path,
    model: &Articulated,
) -> Result<Vec<PathBuf>, ArticulatedError> {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model");
    let mut names: Vec<String> = Vec::with_capacity(model.links.len());
    for (i, link) in model.links.iter().enumerate() {
        let safe: String = link
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let mut name = format!("{stem}_{safe}.ply");
        // Two link names may sanitise alike; the index keeps their files apart.
        if names.contains(&name) {
            name = format!("{stem}_{safe}_{i}.ply");
        }
        names.push(name);
    }
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut written = Vec::with_capacity(names.len());
    for (link, name) in model.links.iter().zip(&names) {
        let file = dir.join(name);
        crate::mesh::write_ply(&file, &link.mesh).map_err(|e| ArticulatedError::Write {
            reason: format!("link '{}': {e}", link.name),
            path: path.to_path_buf(),
        })?;
        written.push(file);
    }
    write(path, model, &names)?;
    Ok(written)
}

/// `R = Rz(yaw) · Ry(pitch) · Rx(roll)`, URDF's fixed-axis roll-pitch-yaw (radians).
pub fn rotation_from_rpy([roll, pitch, yaw]: [f64; 3]) -> Mat3 {
    (DMat3::from_rotation_z(yaw) * DMat3::from_rotation_y(pitch) * DMat3::from_rotation_x(roll))
        .as_mat3()
}

/// The roll, pitch and yaw (radians) with `rotation_from_rpy(rpy_from_rotation(r)) ≈ r`;
/// pitch in [−π/2, π/2]. At pitch ±π/2 only yaw ∓ roll is defined, and yaw is taken as 0.
pub fn rpy_from_rotation(r: &Mat3) -> [f64; 3] {
    let m = r.as_dmat3();
    // Element (row, column) is m.col(column)[row].
    let e = |row: usize, col: usize| m.col(col)[row];
    let cos_pitch = e(0, 0).hypot(e(1, 0));
    let pitch = (-e(2, 0)).atan2(cos_pitch);
    // atan2(0, 0) = 0 picks yaw = 0 at the singularity; near it the yaw is noisy but roll is
    // solved given that yaw (rows 0 and 1 of columns 1 and 2), so the product stays exact.
    let yaw = e(1, 0).atan2(e(0, 0));
    let (sy, cy) = yaw.sin_cos();
    let roll = (sy * e(0, 2) - cy * e(1, 2)).atan2(cy * e(1, 1) - sy * e(0, 1));
    [roll, pitch, yaw]
}

fn xml_error(reason: String, path: &Path) -> ArticulatedError {
    ArticulatedError::Xml {
        reason,
        path: path.to_path_buf(),
    }
}

fn pose_of(origin: &urdf_rs::Pose) -> Pose {
    Pose::new(
        rotation_from_rpy(origin.rpy.0),
        DVec3::from(origin.xyz.0).as_vec3(),
    )
}

/// A `<joint>` directly under `<robot>` as the text has it, before urdf-rs judges it.
#[derive(Debug, Default)]
struct ScannedJoint {
    name: String,
    kind: Option<String>,
    /// `lower` and `upper` of its `<limit>`, when it has one.
    limit: Option<(Option<String>, Option<String>)>,
}

fn check_scanned(j: &ScannedJoint, path: &Path) -> Result<(), ArticulatedError> {
    let Some(kind) = j.kind.as_deref() else {
        return Ok(());
    };
    if !SUPPORTED_JOINT_TYPES.contains(&kind) {
        return Err(ArticulatedError::UnknownJointType {
            joint: j.name.clone(),
            kind: kind.to_string(),
            path: path.to_path_buf(),
        });
    }
    if kind == "revolute" || kind == "prismatic" {
        if let Some((Some(lower), Some(upper))) = &j.limit {
            if let (Ok(lower), Ok(upper)) =
                (lower.trim().parse::<f64>(), upper.trim().parse::<f64>())
            {
                if lower > upper {
                    return Err(ArticulatedError::LimitsReversed {
                        joint: j.name.clone(),
                        lower,
                        upper,
                        path: path.to_path_buf(),
                    });
                }
            }
        }
    }
    Ok(())
}

/// The joints of a URDF text, found by a tag scan that skips comments, CDATA, processing
/// instructions and declarations. Malformed text ends the scan early; urdf-rs reports it.
fn scan_joints(text: &str) -> Vec<ScannedJoint> {
    let mut joints: Vec<ScannedJoint> = Vec::new();
    let mut stack: Vec<&str> = Vec::new();
    let mut open_joint: Option<usize> = None;
    let mut rest = text;
    while let Some(start) = rest.find('<') {
        rest = &rest[start..];
        let skip_past = |end: &str| rest.find(end).map(|i| i + end.len());
        let consumed = if rest.starts_with("<!--") {
            skip_past("-->")
        } else if rest.starts_with("<![CDATA[") {
            skip_past("]]>")
        } else if rest.starts_with("<?") {
            skip_past("?>")
        } else if rest.starts_with("<!") {
            skip_past(">")
        } else {
            tag_end(rest).map(|end| {
                let tag = parse_tag(&rest[1..end]);
                if tag.closing {
                    if stack.pop() == Some("joint") {
                        open_joint = None;
                    }
                } else {
                    let parent = stack.last().copied();
                    if tag.name == "joint" && parent == Some("robot") && stack.len() == 1 {
                        joints.push(ScannedJoint {
                            name: tag.attribute("name").unwrap_or_default(),
                            kind: tag.attribute("type"),
                            limit: None,
                        });
                        open_joint = (!tag.self_closing).then(|| joints.len() - 1);
                    } else if tag.name == "limit" && parent == Some("joint") {
                        if let Some(j) = open_joint.and_then(|i| joints.get_mut(i)) {
                            j.limit = Some((tag.attribute("lower"), tag.attribute("upper")));
                        }
                    }
                    if !tag.self_closing {
                        stack.push(tag.name);
                    }
                }
                end + 1
            })
        };
        match consumed {
            Some(n) => rest = &rest[n..],
            None => break,
        }
    }
    joints
}

/// The index of the `>` that closes the tag starting at `s[0]` (quoted `>` skipped).
fn tag_end(s: &str) -> Option<usize> {
    let mut quote = None;
    for (i, c) in s.char_indices() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if c == '"' || c == '\'' => quote = Some(c),
            None if c == '>' => return Some(i),
            None => {}
        }
    }
    None
}

struct Tag<'a> {
    name: &'a str,
    closing: bool,
    self_closing: bool,
    attributes: Vec<(&'a str, String)>,
}

impl Tag<'_> {
    fn attribute(&self, key: &str) -> Option<String> {
        self.attributes
            .iter()
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v.clone())
    }
}

/// A tag's text between `<` and `>`.
fn parse_tag(inner: &str) -> Tag<'_> {
    let (closing, inner) = match inner.strip_prefix('/') {
        Some(r) => (true, r),
        None => (false, inner),
    };
    let (self_closing, inner) = match inner.trim_end().strip_suffix('/') {
        Some(r) => (true, r),
        None => (false, inner),
    };
    let name_end = inner
        .find(|c: char| c.is_whitespace())
        .unwrap_or(inner.len());
    let mut tag = Tag {
        name: &inner[..name_end],
        closing,
        self_closing,
        attributes: Vec::new(),
    };
    let mut s = &inner[name_end..];
    while let Some(eq) = s.find('=') {
        let key = s[..eq].trim();
        let value = s[eq + 1..].trim_start();
        let Some(quote) = value.chars().next().filter(|&c| c == '"' || c == '\'') else {
            break;
        };
        let Some(close) = value[1..].find(quote) else {
            break;
        };
        tag.attributes.push((key, unescape(&value[1..1 + close])));
        s = &value[close + 2..];
    }
    tag
}

fn unescape(s: &str) -> String {
    s.replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&")
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&apos;")
}

fn read_joint(
    joint: &urdf_rs::Joint,
    scanned: Option<&ScannedJoint>,
    links: &[Link],
    path: &Path,
) -> Result<Joint, ArticulatedError> {
    let link_index = |name: &str, role: &'static str| {
        links
            .iter()
            .position(|l| l.name == name)
            .ok_or_else(|| ArticulatedError::UnknownLink {
                joint: joint.name.clone(),
                role,
                link: name.to_string(),
                path: path.to_path_buf(),
            })
    };
    let parent = link_index(&joint.parent.link, "parent")?;
    let child = link_index(&joint.child.link, "child")?;
    let unknown = |kind: &str| ArticulatedError::UnknownJointType {
        joint: joint.name.clone(),
        kind: kind.to_string(),
        path: path.to_path_buf(),
    };
    let kind = match joint.joint_type {
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => JointKind::Revolute,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        urdf_rs::JointType::Floating => return Err(unknown("floating")),
        urdf_rs::JointType::Planar => return Err(unknown("planar")),
        urdf_rs::JointType::Spherical => return Err(unknown("spherical")),
    };
    let raw_axis = DVec3::from(joint.axis.xyz.0);
    let axis_length = raw_axis.length();
    let axis = if axis_length.is_finite() && axis_length > 1e-12 {
        (raw_axis / axis_length).as_vec3()
    } else if kind == JointKind::Fixed {
        // URDF ignores a fixed joint's axis; any unit vector does.
        Vec3::X
    } else {
        return Err(ArticulatedError::ZeroAxis {
            joint: joint.name.clone(),
            path: path.to_path_buf(),
        });
    };
    // Without a scan entry (text the scan could not follow) trust urdf-rs's limits.
    let has_limit = scanned.is_none_or(|s| s.limit.is_some());
    let (lower, upper) = match joint.joint_type {
        urdf_rs::JointType::Fixed => (0.0, 0.0),
        urdf_rs::JointType::Continuous => (-std::f64::consts::PI, std::f64::consts::PI),
        _ if !has_limit => {
            return Err(xml_error(
                format!(
                    "joint '{}' is {} but has no <limit> (URDF requires one{})",
                    joint.name,
                    if kind == JointKind::Revolute {
                        "revolute"
                    } else {
                        "prismatic"
                    },
                    if kind == JointKind::Revolute {
                        "; type=\"continuous\" is the unlimited hinge"
                    } else {
                        ""
                    }
                ),
                path,
            ))
        }
        _ => revolute_or_prismatic_limits(joint, kind, path)?,
    };
    if lower > upper {
        return Err(ArticulatedError::LimitsReversed {
            joint: joint.name.clone(),
            lower,
            upper,
            path: path.to_path_buf(),
        });
    }
    Ok(Joint {
        name: joint.name.clone(),
        kind,
        parent,
        child,
        origin: pose_of(&joint.origin),
        axis,
        lower: lower as f32,
        upper: upper as f32,
    })
}

/// A limited joint's range. URDF 1.2 writes an omitted bound as infinite: a revolute joint
/// then gets one full turn from its other bound (−π..π with neither), while a prismatic joint
/// has no sensible range and is refused.
fn revolute_or_prismatic_limits(
    joint: &urdf_rs::Joint,
    kind: JointKind,
    path: &Path,
) -> Result<(f64, f64), ArticulatedError> {
    let (lower, upper) = (joint.limit.lower, joint.limit.upper);
    if lower.is_nan() || upper.is_nan() {
        return Err(xml_error(
            format!("joint '{}' has a NaN limit", joint.name),
            path,
        ));
    }
    if kind == JointKind::Prismatic {
        if !(lower.is_finite() && upper.is_finite()) {
            return Err(xml_error(
                format!(
                    "prismatic joint '{}' needs finite lower and upper limits (got {lower}, {upper})",
                    joint.name
                ),
                path,
            ));
        }
        return Ok((lower, upper));
    }
    let turn = std::f64::consts::TAU;
    Ok(match (lower.is_finite(), upper.is_finite()) {
        (true, true) => (lower, upper),
        (true, false) => (lower, lower + turn),
        (false, true) => (upper - turn, upper),
        (false, false) => (-std::f64::consts::PI, std::f64::consts::PI),
    })
}

/// All of a link's usable visuals merged, in the link frame (metres).
fn link_mesh(
    link: &urdf_rs::Link,
    materials: &[urdf_rs::Material],
    dir: &Path,
    path: &Path,
) -> Result<Mesh, ArticulatedError> {
    let mut merged: Option<Mesh> = None;
    for visual in &link.visual {
        let mut mesh = match &visual.geometry {
            urdf_rs::Geometry::Mesh { filename, scale } => {
                mesh_file(&link.name, filename, scale.map(|s| s.0), dir, path)?
            }
            urdf_rs::Geometry::Box { size } => box_mesh(DVec3::from(size.0).as_vec3()),
            urdf_rs::Geometry::Cylinder { radius, length } => {
                cylinder_mesh(*radius as f32, *length as f32)
            }
            urdf_rs::Geometry::Sphere { radius } => sphere_mesh(*radius as f32),
            urdf_rs::Geometry::Capsule { .. } => continue,
        };
        if let Some(colour) = visual_colour(visual, materials) {
            if mesh.colors.is_empty() && mesh.texture.is_none() {
                mesh.colors = vec![colour; mesh.positions.len()];
            }
        }
        let mesh = mesh.transformed(&pose_of(&visual.origin));
        match merged.as_mut() {
            Some(acc) => acc.merge(&mesh),
            None => merged = Some(mesh),
        }
    }
    merged.ok_or_else(|| ArticulatedError::NoMesh {
        link: link.name.clone(),
        path: path.to_path_buf(),
    })
}

/// The visual's RGB (sRGB in [0, 1]): its own `<color>`, or that of the robot-level material
/// it names.
fn visual_colour(visual: &urdf_rs::Visual, materials: &[urdf_rs::Material]) -> Option<Vec3> {
    let material = visual.material.as_ref()?;
    let rgba = match &material.color {
        Some(c) => c.rgba.0,
        None => {
            materials
                .iter()
                .find(|m| !material.name.is_empty() && m.name == material.name)?
                .color
                .as_ref()?
                .rgba
                .0
        }
    };
    Some(
        DVec3::new(rgba[0], rgba[1], rgba[2])
            .as_vec3()
            .clamp(Vec3::ZERO, Vec3::ONE),
    )
}

/// A `<mesh>` visual in the link's visual frame (metres): loaded, then scaled from the
/// loader's units to the file's metres and by the URDF `scale`.
fn mesh_file(
    link: &str,
    filename: &str,
    scale: Option<[f64; 3]>,
    dir: &Path,
    path: &Path,
) -> Result<Mesh, ArticulatedError> {
    let file = resolve_mesh(filename, dir).map_err(|tried| ArticulatedError::MissingMesh {
        link: link.to_string(),
        mesh: tried,
        path: path.to_path_buf(),
    })?;
    let mut mesh = Mesh::load(&file).map_err(|source| ArticulatedError::Mesh {
        link: link.to_string(),
        source: Box::new(source),
    })?;
    let scale = DVec3::from(scale.unwrap_or([1.0; 3]));
    if !scale.is_finite() || scale.cmpeq(DVec3::ZERO).any() {
        return Err(xml_error(
            format!(
                "link '{link}': mesh {filename} has scale {} {} {}, which must be finite and non-zero",
                scale.x, scale.y, scale.z
            ),
            path,
        ));
    }
    // Mesh::load divides PLY and OBJ coordinates by 1000 (BOP millimetres); URDF files are in
    // metres, so that is undone here. glTF is metres to both.
    let extension = file
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let loader_to_file = if matches!(extension.as_str(), "gltf" | "glb") {
        1.0
    } else {
        MM_PER_M
    };
    apply_scale(&mut mesh, (scale * loader_to_file).as_vec3());
    Ok(mesh)
}

/// Scales positions per axis. Normals follow by the inverse transpose (which keeps the
/// file's creases, unlike recomputing them); a mirroring scale also reverses every triangle's
/// winding, so outward faces stay front faces.
fn apply_scale(mesh: &mut Mesh, s: Vec3) {
    for p in &mut mesh.positions {
        *p *= s;
    }
    let uniform_positive = s.x > 0.0 && s.x == s.y && s.y == s.z;
    if uniform_positive {
        return;
    }
    let inverse = s.recip();
    for n in &mut mesh.normals {
        *n = (*n * inverse).try_normalize().unwrap_or(Vec3::Z);
    }
    if s.x * s.y * s.z < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
}

/// Where a URDF mesh reference points (see [`load`]), or, when no candidate exists, the path
/// it was most plausibly meant as.
fn resolve_mesh(filename: &str, dir: &Path) -> Result<PathBuf, PathBuf> {
    if let Some(rest) = filename.strip_prefix("package://") {
        let (package, inner) = rest.split_once('/').unwrap_or((rest, ""));
        let absolute = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
        let mut candidates: Vec<PathBuf> = absolute
            .ancestors()
            .filter(|a| a.file_name().is_some_and(|n| n == package))
            .map(|a| a.join(inner))
            .take(1)
            .collect();
        candidates.push(dir.join(inner));
        candidates.push(dir.join(package).join(inner));
        return match candidates.iter().find(|c| c.is_file()) {
            Some(found) => Ok(found.clone()),
            None => Err(dir.join(inner)),
        };
    }
    let plain = Path::new(filename.strip_prefix("file://").unwrap_or(filename));
    let full = if plain.is_absolute() {
        plain.to_path_buf()
    } else {
        dir.join(plain)
    };
    if full.is_file() {
        Ok(full)
    } else {
        Err(full)
    }
}

/// A quad's four corners, counter-clockwise seen from outside, as two triangles.
fn push_quad(m: &mut Mesh, corners: [Vec3; 4], normal: Vec3) {
    let base = m.positions.len() as u32;
    m.positions.extend(corners);
    m.normals.extend([normal; 4]);
    m.triangles.push([base, base + 1, base + 2]);
    m.triangles.push([base, base + 2, base + 3]);
}

/// URDF `<box size>`: centred on the origin, flat faces.
fn box_mesh(size: Vec3) -> Mesh {
    let h = size * 0.5;
    let mut m = Mesh::default();
    // (normal, u, v) with u × v = normal, so the corners run counter-clockwise from outside.
    for (n, u, v) in [
        (Vec3::X, Vec3::Y, Vec3::Z),
        (Vec3::NEG_X, Vec3::Z, Vec3::Y),
        (Vec3::Y, Vec3::Z, Vec3::X),
        (Vec3::NEG_Y, Vec3::X, Vec3::Z),
        (Vec3::Z, Vec3::X, Vec3::Y),
        (Vec3::NEG_Z, Vec3::Y, Vec3::X),
    ] {
        let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(a, b)| (n + u * a + v * b) * h);
        push_quad(&mut m, corners, n);
    }
    m
}

/// URDF `<cylinder radius length>`: about z, centred on the origin; smooth sides, flat caps.
fn cylinder_mesh(radius: f32, length: f32) -> Mesh {
    let mut m = Mesh::default();
    let z = 0.5 * length;
    let ring: Vec<Vec3> = (0..ROUND_SEGMENTS)
        .map(|i| {
            let a = std::f32::consts::TAU * i as f32 / ROUND_SEGMENTS as f32;
            Vec3::new(a.cos(), a.sin(), 0.0)
        })
        .collect();
    for i in 0..ROUND_SEGMENTS {
        let (a, b) = (ring[i], ring[(i + 1) % ROUND_SEGMENTS]);
        let base = m.positions.len() as u32;
        m.positions.extend([
            a * radius - Vec3::Z * z,
            b * radius - Vec3::Z * z,
            b * radius + Vec3::Z * z,
            a * radius + Vec3::Z * z,
        ]);
        m.normals.extend([a, b, b, a]);
        m.triangles.push([base, base + 1, base + 2]);
        m.triangles.push([base, base + 2, base + 3]);
    }
    for (side, normal) in [(1.0f32, Vec3::Z), (-1.0, Vec3::NEG_Z)] {
        let centre = m.positions.len() as u32;
        m.positions.push(normal * z);
        m.normals.push(normal);
        for r in &ring {
            m.positions.push(*r * radius + normal * z);
            m.normals.push(normal);
        }
        for i in 0..ROUND_SEGMENTS as u32 {
            let (a, b) = (centre + 1 + i, centre + 1 + (i + 1) % ROUND_SEGMENTS as u32);
            m.triangles.push(if side > 0.0 {
                [centre, a, b]
            } else {
                [centre, b, a]
            });
        }
    }
    m
}

/// URDF `<sphere radius>`: a latitude-longitude sphere with one vertex at each pole.
fn sphere_mesh(radius: f32) -> Mesh {
    let mut m = Mesh::default();
    let mut push = |dir: Vec3| {
        m.positions.push(dir * radius);
        m.normals.push(dir);
    };
    push(Vec3::Z);
    for i in 1..SPHERE_RINGS {
        let theta = PI * i as f32 / SPHERE_RINGS as f32;
        for j in 0..ROUND_SEGMENTS {
            let phi = std::f32::consts::TAU * j as f32 / ROUND_SEGMENTS as f32;
            push(Vec3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ));
        }
    }
    push(Vec3::NEG_Z);
    let south = (m.positions.len() - 1) as u32;
    let at = |i: usize, j: usize| (1 + (i - 1) * ROUND_SEGMENTS + j % ROUND_SEGMENTS) as u32;
    for j in 0..ROUND_SEGMENTS {
        m.triangles.push([0, at(1, j), at(1, j + 1)]);
        m.triangles
            .push([south, at(SPHERE_RINGS - 1, j + 1), at(SPHERE_RINGS - 1, j)]);
    }
    for i in 1..SPHERE_RINGS - 1 {
        for j in 0..ROUND_SEGMENTS {
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
            m.triangles.push([a, c, b]);
            m.triangles.push([b, c, d]);
        }
    }
    m
}

/// The URDF text of `model` (see [`write`]), or why it has none: the model's fields are
/// public, so a joint may name a link index that is not there.
fn to_urdf(model: &Articulated, mesh_files: &[String]) -> Result<String, String> {
    let link_name = |joint: &Joint, index: usize| {
        model
            .links
            .get(index)
            .map(|l| escape(&l.name))
            .ok_or_else(|| {
                format!(
                    "joint '{}' names link {index}, but model '{}' has {} links",
                    joint.name,
                    model.name,
                    model.links.len()
                )
            })
    };
    let v3 = |v: Vec3| format!("{} {} {}", v.x, v.y, v.z);
    let mut s = String::from("<?xml version=\"1.0\"?>\n");
    s.push_str(
        "<!-- Written by partpose. Lengths in metres, angles in radians; the link meshes are \
         in millimetres, hence their scale. -->\n",
    );
    s.push_str(&format!("<robot name=\"{}\">\n", escape(&model.name)));
    for (link, file) in model.links.iter().zip(mesh_files) {
        s.push_str(&format!(
            "  <link name=\"{}\">\n    <visual>\n      <geometry>\n        \
             <mesh filename=\"{}\" scale=\"0.001 0.001 0.001\"/>\n      </geometry>\n    \
             </visual>\n  </link>\n",
            escape(&link.name),
            escape(file)
        ));
    }
    for joint in &model.joints {
        let kind = match joint.kind {
            JointKind::Revolute => "revolute",
            JointKind::Prismatic => "prismatic",
            JointKind::Fixed => "fixed",
        };
        let [roll, pitch, yaw] = rpy_from_rotation(&joint.origin.rotation);
        s.push_str(&format!(
            "  <joint name=\"{}\" type=\"{kind}\">\n    <parent link=\"{}\"/>\n    \
             <child link=\"{}\"/>\n    <origin xyz=\"{}\" rpy=\"{roll} {pitch} {yaw}\"/>\n    \
             <axis xyz=\"{}\"/>\n",
            escape(&joint.name),
            link_name(joint, joint.parent)?,
            link_name(joint, joint.child)?,
            v3(joint.origin.translation),
            v3(joint.axis),
        ));
        if joint.is_movable() {
            s.push_str(&format!(
                "    <limit lower=\"{}\" upper=\"{}\" {WRITTEN_EFFORT_AND_VELOCITY}/>\n",
                joint.lower, joint.upper
            ));
        }
        s.push_str("  </joint>\n");
    }
    s.push_str("</robot>\n");
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat3, b: &Mat3, tol: f32) -> bool {
        (0..3).all(|c| (a.col(c) - b.col(c)).abs().max_element() < tol)
    }

    #[test]
    fn rpy_turns_about_fixed_x_then_y_then_z() {
        let r = rotation_from_rpy([0.3, -0.4, 1.1]);
        let expected =
            Mat3::from_rotation_z(1.1) * Mat3::from_rotation_y(-0.4) * Mat3::from_rotation_x(0.3);
        assert!(close(&r, &expected, 1e-6));
        // Yaw alone takes x onto y.
        let yaw = rotation_from_rpy([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!((yaw * Vec3::X - Vec3::Y).length() < 1e-6);
    }

    #[test]
    fn rpy_and_matrix_round_trip_everywhere_including_gimbal_lock() {
        use std::f64::consts::FRAC_PI_2;
        let steps = [-3.0, -2.0, -1.2, -0.3, 0.0, 0.5, 1.4, 2.5, 3.1];
        // At the lock, and just short of it where roll and yaw come out of tiny numbers.
        let pitches = [
            -FRAC_PI_2,
            -FRAC_PI_2 + 1e-4,
            -0.9,
            0.0,
            0.7,
            FRAC_PI_2 - 1e-4,
            FRAC_PI_2,
        ];
        for &roll in &steps {
            for &pitch in &pitches {
                for &yaw in &steps {
                    let r = rotation_from_rpy([roll, pitch, yaw]);
                    let rpy = rpy_from_rotation(&r);
                    let back = rotation_from_rpy(rpy);
                    assert!(
                        close(&r, &back, 2e-6),
                        "rpy {roll} {pitch} {yaw} -> {rpy:?}"
                    );
                    assert!(rpy[1].abs() <= FRAC_PI_2 + 1e-12);
                    if pitch.abs() < FRAC_PI_2 - 0.1 {
                        // Away from the singularity the angles themselves come back.
                        let e = |a: f64, b: f64| {
                            let d = (a - b).rem_euclid(std::f64::consts::TAU);
                            d.min(std::f64::consts::TAU - d)
                        };
                        assert!(
                            e(rpy[0], roll) < 1e-5
                                && e(rpy[1], pitch) < 1e-5
                                && e(rpy[2], yaw) < 1e-5
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_tag_scan_finds_robot_joints_and_their_limits_but_not_comments_or_transmissions() {
        let text = r#"<?xml version="1.0"?>
            <robot name="r">
              <!-- <joint name="commented" type="helical"/> -->
              <joint name='a' type="helical"><limit lower="1" upper="0" effort="1" velocity="1"/></joint>
              <joint name="b" type="fixed"/>
              <transmission name="t"><joint name="a"><hardwareInterface>x</hardwareInterface></joint></transmission>
              <joint name="c &amp; d" type="revolute"><parent link="x"/></joint>
            </robot>"#;
        let joints = scan_joints(text);
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c & d"]);
        assert_eq!(joints[0].kind.as_deref(), Some("helical"));
        assert_eq!(
            joints[0].limit,
            Some((Some("1".to_string()), Some("0".to_string())))
        );
        assert!(joints[1].limit.is_none() && joints[2].limit.is_none());
    }

    #[test]
    fn primitives_are_closed_and_wound_outwards() {
        for mesh in [
            box_mesh(Vec3::new(0.1, 0.2, 0.3)),
            cylinder_mesh(0.05, 0.2),
            sphere_mesh(0.04),
        ] {
            assert!(crate::mesh::closed_and_outward(&mesh));
            mesh.validate(Path::new("primitive")).unwrap();
        }
        let b = box_mesh(Vec3::new(0.1, 0.2, 0.3)).bounds();
        assert!((b.size - Vec3::new(0.1, 0.2, 0.3)).length() < 1e-7);
        assert!(b.center().length() < 1e-7);
    }

    #[test]
    fn a_mirroring_scale_keeps_faces_wound_outwards_and_normals_outwards() {
        let mut m = box_mesh(Vec3::splat(0.1));
        apply_scale(&mut m, Vec3::new(-2.0, 1.0, 0.5));
        assert!(crate::mesh::closed_and_outward(&m));
        for (p, n) in m.positions.iter().zip(&m.normals) {
            // On a box centred at the origin every face normal points away from it.
            assert!(p.dot(*n) > 0.0, "{p} {n}");
        }
    }
}
