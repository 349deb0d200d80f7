//! PLY reading (ASCII and binary little-endian) and writing (binary little-endian), in BOP's
//! millimetres on disk and metres in memory.
//!
//! The reader understands what BOP and common scanners write: vertex `x y z`, optional
//! `nx ny nz`, `red green blue [alpha]` (integer or float 0–1), `texture_u texture_v`
//! (or `s t`, `u v`), and a face list `vertex_indices` / `vertex_index` of any integer types,
//! with polygons fan-triangulated. Other elements and properties are read and skipped.

use super::{Mesh, MeshError, Texture, MM_PER_M};
use glam::{Vec2, Vec3};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// What a colour channel of this type is divided by to land in [0, 1]: integer channels
    /// span their unsigned range, float channels are already 0–1.
    fn colour_scale(self) -> f64 {
        match self {
            Scalar::U8 | Scalar::I8 => 255.0,
            Scalar::U16 | Scalar::I16 => 65535.0,
            Scalar::U32 | Scalar::I32 => u32::MAX as f64,
            Scalar::F32 | Scalar::F64 => 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLittleEndian,
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    texture_file: Option<String>,
    /// Byte offset of the first byte after `end_header\n`.
    body_offset: usize,
    /// Number of header lines, so ASCII body lines can be reported by file line number.
    header_lines: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header, MeshError> {
    let header_err = |line: usize, reason: String| MeshError::Header {
        line,
        reason,
        path: path.to_path_buf(),
    };
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture_file = None;
    let mut pos = 0usize;
    let mut line_no = 0usize;
    loop {
        if pos >= bytes.len() {
            return Err(header_err(
                line_no,
                "file ends before 'end_header'".to_string(),
            ));
        }
        let rest = &bytes[pos..];
        let len = rest.iter().position(|&b| b == b'\n');
        let (raw, next) = match len {
            Some(l) => (&rest[..l], pos + l + 1),
            None => (rest, bytes.len()),
        };
        pos = next;
        line_no += 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| header_err(line_no, "header line is not text".to_string()))?
            .trim_end_matches('\r');
        let mut tokens = line.split_whitespace();
        let keyword = tokens.next().unwrap_or("");
        if line_no == 1 {
            if keyword != "ply" {
                return Err(header_err(
                    1,
                    "not a PLY file (first line is not 'ply')".to_string(),
                ));
            }
            continue;
        }
        match keyword {
            "format" => {
                let name = tokens.next().unwrap_or("");
                encoding = Some(match name {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => {
                        return Err(MeshError::UnsupportedEncoding {
                            encoding: name.to_string(),
                            path: path.to_path_buf(),
                        })
                    }
                    other => {
                        return Err(header_err(line_no, format!("unknown format '{other}'")));
                    }
                });
            }
            "comment" => {
                let key = tokens.next().unwrap_or("");
                if key.eq_ignore_ascii_case("texturefile") {
                    let name: Vec<&str> = tokens.collect();
                    if !name.is_empty() {
                        texture_file = Some(name.join(" "));
                    }
                }
            }
            "obj_info" | "" => {}
            "element" => {
                let name = tokens
                    .next()
                    .ok_or_else(|| header_err(line_no, "'element' without a name".to_string()))?;
                let count = tokens
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| {
                        header_err(
                            line_no,
                            format!("element '{name}' needs a non-negative integer count"),
                        )
                    })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            "property" => {
                let toks: Vec<&str> = tokens.collect();
                let element = elements.last_mut().ok_or_else(|| {
                    header_err(line_no, "'property' before any 'element'".to_string())
                })?;
                let unknown = |type_name: &str, property: &str| MeshError::UnknownPropertyType {
                    property: property.to_string(),
                    type_name: type_name.to_string(),
                    line: line_no,
                    path: path.to_path_buf(),
                };
                let property = match toks.as_slice() {
                    ["list", count, item, name] => {
                        let count_ty = Scalar::parse(count).ok_or_else(|| unknown(count, name))?;
                        let item_ty = Scalar::parse(item).ok_or_else(|| unknown(item, name))?;
                        if !count_ty.is_integer() {
                            return Err(header_err(
                                line_no,
                                format!("list '{name}' has a non-integer count type '{count}'"),
                            ));
                        }
                        Property {
                            name: name.to_string(),
                            kind: Kind::List {
                                count: count_ty,
                                item: item_ty,
                            },
                        }
                    }
                    [ty, name] if *ty != "list" => Property {
                        name: name.to_string(),
                        kind: Kind::Scalar(Scalar::parse(ty).ok_or_else(|| unknown(ty, name))?),
                    },
                    _ => {
                        return Err(header_err(
                            line_no,
                            format!("malformed property line '{line}'"),
                        ))
                    }
                };
                element.properties.push(property);
            }
            "end_header" => break,
            other => {
                return Err(header_err(line_no, format!("unknown keyword '{other}'")));
            }
        }
    }
    let encoding = encoding.ok_or_else(|| header_err(line_no, "no 'format' line".to_string()))?;
    Ok(Header {
        encoding,
        elements,
        texture_file,
        body_offset: pos,
        header_lines: line_no,
    })
}

/// Why a single value could not be read.
enum ValueError {
    /// The data ended (binary: truncated; ASCII: too few tokens).
    End,
    /// An ASCII token that is not a number of the declared type.
    Bad { line: usize, reason: String },
}

/// The body of a PLY file, read value by value.
enum Body<'a> {
    Ascii {
        text: &'a [u8],
        pos: usize,
        /// Line number (1-based, in the whole file) of the byte at `pos`.
        line: usize,
    },
    Binary {
        data: &'a [u8],
        pos: usize,
    },
}

impl Body<'_> {
    /// The file line of the next ASCII token (0 for binary bodies).
    fn line(&self) -> usize {
        match self {
            Body::Ascii { line, .. } => *line,
            Body::Binary { .. } => 0,
        }
    }

    fn read(&mut self, ty: Scalar) -> Result<f64, ValueError> {
        match self {
            Body::Binary { data, pos } => {
                let size = ty.size();
                let bytes = data.get(*pos..*pos + size).ok_or(ValueError::End)?;
                *pos += size;
                let mut b8 = [0u8; 8];
                b8[..size].copy_from_slice(bytes);
                let [b0, b1, b2, b3, ..] = b8;
                Ok(match ty {
                    Scalar::I8 => b0 as i8 as f64,
                    Scalar::U8 => b0 as f64,
                    Scalar::I16 => i16::from_le_bytes([b0, b1]) as f64,
                    Scalar::U16 => u16::from_le_bytes([b0, b1]) as f64,
                    Scalar::I32 => i32::from_le_bytes([b0, b1, b2, b3]) as f64,
                    Scalar::U32 => u32::from_le_bytes([b0, b1, b2, b3]) as f64,
                    Scalar::F32 => f32::from_le_bytes([b0, b1, b2, b3]) as f64,
                    Scalar::F64 => f64::from_le_bytes(b8),
                })
            }
            Body::Ascii { text, pos, line } => {
                while let Some(&b) = text.get(*pos) {
                    if b == b'\n' {
                        *line += 1;
                    } else if !b.is_ascii_whitespace() {
                        break;
                    }
                    *pos += 1;
                }
                let start = *pos;
                while text.get(*pos).is_some_and(|b| !b.is_ascii_whitespace()) {
                    *pos += 1;
                }
                if start == *pos {
                    return Err(ValueError::End);
                }
                let token = String::from_utf8_lossy(&text[start..*pos]);
                let bad = |reason: String| ValueError::Bad {
                    line: *line,
                    reason,
                };
                if ty.is_integer() {
                    let v: i64 = token
                        .parse()
                        .map_err(|_| bad(format!("'{token}' is not an integer")))?;
                    Ok(v as f64)
                } else {
                    // Rust's parser accepts "nan"/"inf"; those are caught later with the vertex
                    // index, which is the more useful message.
                    token
                        .parse::<f64>()
                        .map_err(|_| bad(format!("'{token}' is not a number")))
                }
            }
        }
    }
}

/// Where a vertex property lands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    X,
    Y,
    Z,
    Nx,
    Ny,
    Nz,
    Red,
    Green,
    Blue,
    U,
    V,
}

const SLOT_COUNT: usize = 11;

fn vertex_slot(name: &str) -> Option<Slot> {
    Some(match name {
        "x" => Slot::X,
        "y" => Slot::Y,
        "z" => Slot::Z,
        "nx" => Slot::Nx,
        "ny" => Slot::Ny,
        "nz" => Slot::Nz,
        "red" | "r" | "diffuse_red" => Slot::Red,
        "green" | "g" | "diffuse_green" => Slot::Green,
        "blue" | "b" | "diffuse_blue" => Slot::Blue,
        "texture_u" | "s" | "u" => Slot::U,
        "texture_v" | "t" | "v" => Slot::V,
        _ => return None,
    })
}

/// Reads a PLY file into a mesh in metres (normals may be missing; the caller fills them).
pub(crate) fn read_ply(path: &Path) -> Result<Mesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
        source,
        path: path.to_path_buf(),
    })?;
    let (mut mesh, texture_file) = parse_ply(&bytes, path)?;
    if let Some(name) = texture_file {
        let dir = path.parent().unwrap_or(Path::new("."));
        mesh.texture = Some(Texture::load(&dir.join(name), path)?);
    }
    Ok(mesh)
}

/// Parses PLY bytes (no texture loading: the texture file named in the header, if any, is
/// returned beside the mesh); `path` names the source in errors.
pub(crate) fn parse_ply(bytes: &[u8], path: &Path) -> Result<(Mesh, Option<String>), MeshError> {
    let header = parse_header(bytes, path)?;
    let body_bytes = &bytes[header.body_offset.min(bytes.len())..];
    let mut body = match header.encoding {
        Encoding::Ascii => Body::Ascii {
            text: body_bytes,
            pos: 0,
            line: header.header_lines + 1,
        },
        Encoding::BinaryLittleEndian => Body::Binary {
            data: body_bytes,
            pos: 0,
        },
    };
    let vertex_count = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .map(|e| e.count)
        .ok_or_else(|| MeshError::Empty {
            what: "vertex element",
            path: path.to_path_buf(),
        })?;
    // A count in the header is only a claim: cap reservations by what the body could hold
    // (at least one byte per value) so a corrupt count cannot trigger a huge allocation.
    let reserve_cap = body_bytes.len();

    let mut mesh = Mesh::default();
    let mut have = [false; SLOT_COUNT];
    let mut colour_scale = [1.0f64; 3];

    for element in &header.elements {
        let pbuf = || path.to_path_buf();
        let truncated = |index: usize| MeshError::Truncated {
            element: element.name.clone(),
            index,
            count: element.count,
            path: pbuf(),
        };
        let value_err = |e: ValueError, index: usize, property: &str, body_line: usize| match e {
            ValueError::End => match header.encoding {
                Encoding::BinaryLittleEndian => truncated(index),
                Encoding::Ascii => MeshError::Parse {
                    element: element.name.clone(),
                    index,
                    property: property.to_string(),
                    line: body_line,
                    reason: "file ends before this element is complete".to_string(),
                    path: pbuf(),
                },
            },
            ValueError::Bad { line, reason } => MeshError::Parse {
                element: element.name.clone(),
                index,
                property: property.to_string(),
                line,
                reason,
                path: pbuf(),
            },
        };

        if element.name == "vertex" {
            let slots: Vec<Option<Slot>> = element
                .properties
                .iter()
                .map(|p| match p.kind {
                    Kind::Scalar(_) => vertex_slot(&p.name),
                    Kind::List { .. } => None,
                })
                .collect();
            for (p, slot) in element.properties.iter().zip(&slots) {
                if let (Some(s), Kind::Scalar(ty)) = (slot, p.kind) {
                    have[*s as usize] = true;
                    match s {
                        Slot::Red => colour_scale[0] = ty.colour_scale(),
                        Slot::Green => colour_scale[1] = ty.colour_scale(),
                        Slot::Blue => colour_scale[2] = ty.colour_scale(),
                        _ => {}
                    }
                }
            }
            for axis in ["x", "y", "z"] {
                if !element.properties.iter().any(|p| p.name == axis) {
                    return Err(MeshError::MissingProperty {
                        element: element.name.clone(),
                        property: axis.to_string(),
                        path: pbuf(),
                    });
                }
            }
            let has_normals =
                have[Slot::Nx as usize] && have[Slot::Ny as usize] && have[Slot::Nz as usize];
            let has_colours =
                have[Slot::Red as usize] && have[Slot::Green as usize] && have[Slot::Blue as usize];
            let has_uvs = have[Slot::U as usize] && have[Slot::V as usize];
            let reserve = element.count.min(reserve_cap);
            mesh.positions.reserve(reserve);
            if has_normals {
                mesh.normals.reserve(reserve);
            }
            if has_colours {
                mesh.colors.reserve(reserve);
            }
            if has_uvs {
                mesh.uvs.reserve(reserve);
            }
            let mut vals = [0.0f64; SLOT_COUNT];
            for index in 0..element.count {
                for (p, slot) in element.properties.iter().zip(&slots) {
                    let line = body.line();
                    match p.kind {
                        Kind::Scalar(ty) => {
                            let v = body
                                .read(ty)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                            if let Some(s) = slot {
                                vals[*s as usize] = v;
                            }
                        }
                        Kind::List { count, item } => {
                            skip_list(&mut body, count, item)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                        }
                    }
                }
                let mm = Vec3::new(
                    vals[Slot::X as usize] as f32,
                    vals[Slot::Y as usize] as f32,
                    vals[Slot::Z as usize] as f32,
                );
                if !mm.is_finite() {
                    return Err(MeshError::NonFinite {
                        vertex: index,
                        path: pbuf(),
                    });
                }
                mesh.positions.push(Vec3::new(
                    (vals[Slot::X as usize] / MM_PER_M) as f32,
                    (vals[Slot::Y as usize] / MM_PER_M) as f32,
                    (vals[Slot::Z as usize] / MM_PER_M) as f32,
                ));
                if has_normals {
                    mesh.normals.push(Vec3::new(
                        vals[Slot::Nx as usize] as f32,
                        vals[Slot::Ny as usize] as f32,
                        vals[Slot::Nz as usize] as f32,
                    ));
                }
                if has_colours {
                    mesh.colors.push(Vec3::new(
                        (vals[Slot::Red as usize] / colour_scale[0]).clamp(0.0, 1.0) as f32,
                        (vals[Slot::Green as usize] / colour_scale[1]).clamp(0.0, 1.0) as f32,
                        (vals[Slot::Blue as usize] / colour_scale[2]).clamp(0.0, 1.0) as f32,
                    ));
                }
                if has_uvs {
                    // PLY's v grows upwards; ours grows down the image.
                    mesh.uvs.push(Vec2::new(
                        vals[Slot::U as usize] as f32,
                        1.0 - vals[Slot::V as usize] as f32,
                    ));
                }
            }
        } else if element.name == "face" {
            let index_prop = element
                .properties
                .iter()
                .position(|p| {
                    matches!(p.kind, Kind::List { .. })
                        && (p.name == "vertex_indices" || p.name == "vertex_index")
                })
                .ok_or_else(|| MeshError::MissingProperty {
                    element: element.name.clone(),
                    property: "vertex_indices".to_string(),
                    path: pbuf(),
                })?;
            mesh.triangles.reserve(element.count.min(reserve_cap));
            let mut polygon: Vec<u32> = Vec::with_capacity(4);
            for index in 0..element.count {
                for (pi, p) in element.properties.iter().enumerate() {
                    let line = body.line();
                    match p.kind {
                        Kind::Scalar(ty) => {
                            body.read(ty)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                        }
                        Kind::List { count, item } if pi == index_prop => {
                            let n = read_count(&mut body, count)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                            polygon.clear();
                            for _ in 0..n {
                                let v = body
                                    .read(item)
                                    .map_err(|e| value_err(e, index, &p.name, line))?;
                                if v.fract() != 0.0 || v < 0.0 || v >= vertex_count as f64 {
                                    return Err(MeshError::IndexOutOfRange {
                                        face: index,
                                        index: v as i64,
                                        vertex_count,
                                        path: pbuf(),
                                    });
                                }
                                polygon.push(v as u32);
                            }
                            // Fan triangulation: exact for the convex quads scanners write.
                            for k in 1..polygon.len().saturating_sub(1) {
                                mesh.triangles
                                    .push([polygon[0], polygon[k], polygon[k + 1]]);
                            }
                        }
                        Kind::List { count, item } => {
                            skip_list(&mut body, count, item)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                        }
                    }
                }
            }
        } else if !element.properties.is_empty() {
            // (An element without properties occupies no bytes, however large its count.)
            for index in 0..element.count {
                for p in &element.properties {
                    let line = body.line();
                    match p.kind {
                        Kind::Scalar(ty) => {
                            body.read(ty)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                        }
                        Kind::List { count, item } => {
                            skip_list(&mut body, count, item)
                                .map_err(|e| value_err(e, index, &p.name, line))?;
                        }
                    }
                }
            }
        }
    }
    Ok((mesh, header.texture_file))
}

/// Reads a list length, refusing negative or fractional counts.
fn read_count(body: &mut Body<'_>, ty: Scalar) -> Result<usize, ValueError> {
    let line = body.line();
    let n = body.read(ty)?;
    if n < 0.0 || n.fract() != 0.0 {
        return Err(ValueError::Bad {
            line,
            reason: format!("list length {n} is not a non-negative integer"),
        });
    }
    Ok(n as usize)
}

fn skip_list(body: &mut Body<'_>, count: Scalar, item: Scalar) -> Result<(), ValueError> {
    let n = read_count(body, count)?;
    if let Body::Binary { data, pos } = body {
        // Skip in one step; a corrupt length runs off the end and reports truncation.
        let bytes = n.checked_mul(item.size()).ok_or(ValueError::End)?;
        let end = pos.checked_add(bytes).ok_or(ValueError::End)?;
        if end > data.len() {
            return Err(ValueError::End);
        }
        *pos = end;
        return Ok(());
    }
    for _ in 0..n {
        body.read(item)?;
    }
    Ok(())
}

/// Writes `mesh` as binary little-endian PLY in millimetres, the BOP model layout:
/// `x y z nx ny nz` floats, `red green blue` uchar when the mesh has colours,
/// `texture_u texture_v` floats when it has uvs, and faces as `list uchar int vertex_indices`.
/// A texture is written beside the file as `<stem>.png` and named by a `comment TextureFile`.
/// Normals are computed if the mesh lacks them. A mesh that fails [`Mesh::validate`] is refused
/// (naming `path`), so every file written here loads back.
pub fn write_ply(path: &Path, mesh: &Mesh) -> Result<(), MeshError> {
    mesh.validate_structure(path)?;
    let write_err = |source: std::io::Error| MeshError::Write {
        source,
        path: path.to_path_buf(),
    };
    let n = mesh.positions.len();
    let computed;
    let normals = if mesh.normals.len() == n {
        &mesh.normals
    } else {
        let mut m = mesh.clone();
        m.compute_normals();
        computed = m.normals;
        &computed
    };
    let has_colours = !mesh.colors.is_empty() && mesh.colors.len() == n;
    let has_uvs = !mesh.uvs.is_empty() && mesh.uvs.len() == n;

    let mut texture_name = None;
    if let Some(tex) = &mesh.texture {
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("texture");
        let name = format!("{stem}.png");
        let tex_path: PathBuf = path.with_file_name(&name);
        image::save_buffer(
            &tex_path,
            &tex.rgba,
            tex.width,
            tex.height,
            image::ExtendedColorType::Rgba8,
        )
        .map_err(|e| MeshError::Texture {
            texture: tex_path.clone(),
            reason: e.to_string(),
            path: path.to_path_buf(),
        })?;
        texture_name = Some(name);
    }

    let mut out = Vec::with_capacity(n * 40 + mesh.triangles.len() * 13 + 512);
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    header.push_str("comment written by partpose; units: millimetres\n");
    if let Some(name) = &texture_name {
        header.push_str(&format!("comment TextureFile {name}\n"));
    }
    header.push_str(&format!("element vertex {n}\n"));
    for p in ["x", "y", "z", "nx", "ny", "nz"] {
        header.push_str(&format!("property float {p}\n"));
    }
    if has_colours {
        for p in ["red", "green", "blue"] {
            header.push_str(&format!("property uchar {p}\n"));
        }
    }
    if has_uvs {
        header.push_str("property float texture_u\nproperty float texture_v\n");
    }
    header.push_str(&format!("element face {}\n", mesh.triangles.len()));
    header.push_str("property list uchar int vertex_indices\nend_header\n");
    out.extend_from_slice(header.as_bytes());

    for (i, (position, normal)) in mesh.positions.iter().zip(normals).enumerate() {
        let p = position.as_dvec3() * MM_PER_M;
        for v in [p.x, p.y, p.z] {
            out.extend_from_slice(&(v as f32).to_le_bytes());
        }
        for v in normal.to_array() {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if has_colours {
            for c in mesh.colors[i].to_array() {
                out.push((c.clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        }
        if has_uvs {
            let uv = mesh.uvs[i];
            out.extend_from_slice(&uv.x.to_le_bytes());
            out.extend_from_slice(&(1.0 - uv.y).to_le_bytes());
        }
    }
    for tri in &mesh.triangles {
        out.push(3);
        for &i in tri {
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    let mut file = std::fs::File::create(path).map_err(write_err)?;
    file.write_all(&out).map_err(write_err)?;
    file.flush().map_err(write_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("t.ply")
    }

    #[test]
    fn ascii_quad_is_fan_triangulated_and_scaled_to_metres() {
        let text = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
                    property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
                    element face 1\nproperty list uchar uint vertex_index\nend_header\n\
                    0 0 0 255 0 0\n10 0 0 0 255 0\n10 20 0 0 0 255\n0 20 0 51 51 51\n4 0 1 2 3\n";
        let (m, _) = parse_ply(text.as_bytes(), p()).unwrap_or_default();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.positions[2], Vec3::new(0.01, 0.02, 0.0));
        assert_eq!(m.colors[3], Vec3::splat(0.2));
        assert!(m.normals.is_empty());
    }

    #[test]
    fn ascii_bad_token_names_line_and_property() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                    property float z\nend_header\n0 zero 0\n";
        let e = parse_ply(text.as_bytes(), p()).err().map(|e| e.to_string());
        let e = e.unwrap_or_default();
        assert!(e.contains("line 8"), "{e}");
        assert!(e.contains("property 'y'"), "{e}");
    }

    #[test]
    fn big_endian_is_refused_by_name() {
        let text = "ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n";
        let e = parse_ply(text.as_bytes(), p()).err().map(|e| e.to_string());
        assert!(e.unwrap_or_default().contains("binary_big_endian"));
    }
}
