//! A small bounded reader of PLY meshes as the BOP datasets ship them: vertex positions,
//! triangles and, where the file has them, vertex colours; ASCII or binary little-endian.
//!
//! The values are those of bop_toolkit's `inout.load_ply`, which the BOP evaluation reads its
//! models with:
//! - in a binary file, a `float` coordinate is the `f32` in the file widened to `f64` (Python's
//!   `struct.unpack("f", …)`), a `double` the `f64` in the file;
//! - in an ASCII file, a coordinate is its text parsed straight to the nearest `f64` (Python's
//!   `float(text)`), whatever type the header declares: no rounding through `f32`;
//! - faces must be triangles (bop_toolkit's "Only triangular faces are supported."): a polygon
//!   of another size is refused, not triangulated.
//!
//! Unlike `load_ply`, this reader also takes the other scalar types of the PLY specification
//! (`char`, `short`, `ushort` and their `int8`… spellings), skips elements other than `vertex`
//! and `face` by their declared layout, refuses `binary_big_endian` (which `load_ply` would read
//! as little-endian), and refuses a file whose body does not match its header: cut short, a
//! line with too few or too many values, an index outside the vertices, a coordinate that is
//! not finite. Element counts are checked against the bytes that follow the header before
//! anything is allocated for them.
//!
//! Vertex colours are the `red`, `green` and `blue` properties when a file declares all three
//! (LM-O's and YCB-Video's BOP models do, as `uchar`): integers are taken clamped to 0..=255,
//! floats as 0..=1 scaled to 255. The evaluation never uses them; the renderer of
//! `synth --models-of` paints the models with them.

use std::path::Path;

use crate::error::{Error, Result};
use crate::files::{MAX_PLY_BYTES, read_limited};

/// A triangle mesh: vertex positions and faces as indices into them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlyMesh {
    /// Vertex positions `[x, y, z]` in model coordinates, in millimetres (the BOP unit).
    pub vertices_mm: Vec<[f64; 3]>,
    /// Triangles, each three indices into `vertices_mm` (all checked to be in range).
    pub faces: Vec<[u32; 3]>,
    /// One RGB colour per vertex where the file has `red`, `green` and `blue`; else empty.
    pub colors: Vec<[u8; 3]>,
}

/// The longest PLY header read, in bytes: real headers take a few hundred.
pub const MAX_PLY_HEADER_BYTES: usize = 1 << 20;

/// Reads a PLY mesh (see the [module docs](self) for what is taken and how).
pub fn read_ply(path: &Path) -> Result<PlyMesh> {
    let bytes = read_limited(path, MAX_PLY_BYTES, "a PLY mesh")?;
    parse_ply(&bytes, path)
}

/// [`read_ply`] on bytes already read; `path` names the file in errors.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<PlyMesh> {
    let header = parse_header(bytes, path)?;
    let body = &bytes[header.body_offset..];
    let mesh = match header.format {
        Format::Ascii => read_ascii(&header, body, path)?,
        Format::BinaryLittleEndian => read_binary(&header, body, path)?,
    };
    if mesh.vertices_mm.is_empty() {
        return Err(Error::PlyNoVertices {
            path: path.to_path_buf(),
        });
    }
    let n = mesh.vertices_mm.len();
    if let Some((k, face)) = mesh
        .faces
        .iter()
        .enumerate()
        .find(|(_, f)| f.iter().any(|&i| i as usize >= n))
    {
        return Err(Error::PlyData {
            path: path.to_path_buf(),
            at: format!("face {k}"),
            reason: format!("indices {face:?} reach outside the {n} vertices"),
        });
    }
    Ok(mesh)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    BinaryLittleEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_int(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Ty },
    List { name: String, count: Ty, item: Ty },
}

impl Property {
    fn name(&self) -> &str {
        match self {
            Self::Scalar { name, .. } | Self::List { name, .. } => name,
        }
    }

    /// The fewest bytes the property takes in a binary file (a list of no items).
    fn min_binary_bytes(&self) -> usize {
        match self {
            Self::Scalar { ty, .. } => ty.size(),
            Self::List { count, .. } => count.size(),
        }
    }
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
    /// 1-based header line of `element …`.
    line: usize,
}

/// What each element is for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    /// `vertex`: the indices of the `x`, `y` and `z` properties, and of `red`, `green` and
    /// `blue` when all three are there.
    Vertex([usize; 3], Option<[usize; 3]>),
    /// `face`: the index of the `vertex_indices` (or `vertex_index`) list.
    Face(usize),
    Other,
}

#[derive(Debug)]
struct Header {
    format: Format,
    elements: Vec<Element>,
    roles: Vec<Role>,
    body_offset: usize,
    /// 1-based line of `end_header`.
    end_line: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let err = |line: usize, reason: String| Error::PlyHeader {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut offset = 0;
    let mut line_no = 0;
    loop {
        line_no += 1;
        if offset >= bytes.len() {
            return Err(err(
                line_no,
                "the file ends before `end_header`".to_string(),
            ));
        }
        let rest = &bytes[offset..bytes.len().min(offset + MAX_PLY_HEADER_BYTES + 1)];
        let Some(len) = rest.iter().position(|&b| b == b'\n') else {
            return Err(if bytes.len() - offset > MAX_PLY_HEADER_BYTES {
                err(
                    line_no,
                    format!("no `end_header` in the first {MAX_PLY_HEADER_BYTES} bytes"),
                )
            } else {
                err(line_no, "the file ends before `end_header`".to_string())
            });
        };
        let raw = &rest[..len];
        offset += len + 1;
        if offset > MAX_PLY_HEADER_BYTES {
            return Err(err(
                line_no,
                format!("no `end_header` in the first {MAX_PLY_HEADER_BYTES} bytes"),
            ));
        }
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let text = String::from_utf8_lossy(raw);
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        if line_no == 1 {
            if words != ["ply"] {
                return Err(err(
                    1,
                    "the file does not start with the line `ply`".to_string(),
                ));
            }
            continue;
        }
        match words.as_slice() {
            [] => {}
            ["comment" | "obj_info", ..] => {}
            ["format", name, version] => {
                if format.is_some() {
                    return Err(err(line_no, "a second `format` line".to_string()));
                }
                if *version != "1.0" {
                    return Err(err(
                        line_no,
                        format!("format version `{}` is not 1.0", esc(version)),
                    ));
                }
                format = Some(match *name {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLittleEndian,
                    "binary_big_endian" => {
                        return Err(err(
                            line_no,
                            "binary_big_endian is not supported; convert the mesh to binary_little_endian or ascii".to_string(),
                        ));
                    }
                    other => return Err(err(line_no, format!("unknown format `{}`", esc(other)))),
                });
            }
            ["element", name, count] => {
                let count = count.parse::<u64>().map_err(|_| {
                    err(
                        line_no,
                        format!("element count `{}` is not a number", esc(count)),
                    )
                })?;
                if elements.iter().any(|e| e.name == *name) {
                    return Err(err(line_no, format!("a second element `{}`", esc(name))));
                }
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                    line: line_no,
                });
            }
            ["property", "list", count, item, name] => {
                let ty = |t: &str| {
                    Ty::parse(t)
                        .ok_or_else(|| err(line_no, format!("unknown property type `{}`", esc(t))))
                };
                let (count, item) = (ty(count)?, ty(item)?);
                if !count.is_int() {
                    return Err(err(
                        line_no,
                        format!("list `{}` has a count of a floating-point type", esc(name)),
                    ));
                }
                let element = elements
                    .last_mut()
                    .ok_or_else(|| err(line_no, "a property before any element".to_string()))?;
                element.properties.push(Property::List {
                    name: name.to_string(),
                    count,
                    item,
                });
            }
            ["property", ty, name] => {
                let ty = Ty::parse(ty)
                    .ok_or_else(|| err(line_no, format!("unknown property type `{}`", esc(ty))))?;
                let element = elements
                    .last_mut()
                    .ok_or_else(|| err(line_no, "a property before any element".to_string()))?;
                element.properties.push(Property::Scalar {
                    name: name.to_string(),
                    ty,
                });
            }
            ["end_header"] => break,
            _ => {
                return Err(err(
                    line_no,
                    format!("`{}` is not a PLY header line", esc(&text)),
                ));
            }
        }
    }
    let format =
        format.ok_or_else(|| err(line_no, "no `format` line before `end_header`".to_string()))?;
    let mut roles = Vec::with_capacity(elements.len());
    for element in &elements {
        roles.push(role_of(element).map_err(|reason| err(element.line, reason))?);
    }
    Ok(Header {
        format,
        elements,
        roles,
        body_offset: offset,
        end_line: line_no,
    })
}

fn role_of(element: &Element) -> std::result::Result<Role, String> {
    if element.count > 0 && element.properties.is_empty() {
        return Err(format!(
            "element `{}` has {} items but no properties",
            esc(&element.name),
            element.count
        ));
    }
    let find = |wanted: &str| element.properties.iter().position(|p| p.name() == wanted);
    match element.name.as_str() {
        "vertex" => {
            let mut xyz = [0; 3];
            for (slot, axis) in xyz.iter_mut().zip(["x", "y", "z"]) {
                let k = find(axis)
                    .ok_or_else(|| format!("element `vertex` has no property `{axis}`"))?;
                if matches!(element.properties[k], Property::List { .. }) {
                    return Err(format!(
                        "vertex property `{axis}` is a list, expected a number"
                    ));
                }
                *slot = k;
            }
            let scalar = |name: &str| {
                find(name).filter(|&k| matches!(element.properties[k], Property::Scalar { .. }))
            };
            let rgb = match (scalar("red"), scalar("green"), scalar("blue")) {
                (Some(r), Some(g), Some(b)) => Some([r, g, b]),
                _ => None,
            };
            Ok(Role::Vertex(xyz, rgb))
        }
        "face" => {
            let k = find("vertex_indices")
                .or_else(|| find("vertex_index"))
                .ok_or("element `face` has no list `vertex_indices`")?;
            match element.properties[k] {
                Property::List { item, .. } if item.is_int() => Ok(Role::Face(k)),
                Property::List { .. } => Err("face indices of a floating-point type".to_string()),
                Property::Scalar { .. } => {
                    Err("face property `vertex_indices` is a number, expected a list".to_string())
                }
            }
        }
        _ => Ok(Role::Other),
    }
}

fn esc(text: &str) -> String {
    crate::json::escape(text)
}

/// Refuses an element whose items cannot fit in the bytes left, before anything is allocated.
fn check_fits(
    element: &Element,
    min_item_bytes: usize,
    left: usize,
    path: &Path,
    at: impl Fn() -> String,
) -> Result<usize> {
    let needed = u128::from(element.count) * min_item_bytes as u128;
    if needed > left as u128 {
        return Err(Error::PlyData {
            path: path.to_path_buf(),
            at: at(),
            reason: format!(
                "element `{}` claims {} items of at least {min_item_bytes} bytes, but {left} bytes follow",
                esc(&element.name),
                element.count
            ),
        });
    }
    // `count · min_item_bytes ≤ left`, and `min_item_bytes ≥ 1` (an element with items has a
    // property), so the count fits a usize.
    Ok(element.count as usize)
}

/// A value read from the file: integers exactly, floats as the `f64` bop_toolkit gets.
#[derive(Debug, Clone, Copy)]
enum Num {
    Int(i64),
    Float(f64),
}

fn read_num(bytes: &[u8], ty: Ty) -> Num {
    // Callers pass exactly `ty.size()` bytes.
    let mut b = [0u8; 8];
    b[..bytes.len()].copy_from_slice(bytes);
    match ty {
        Ty::I8 => Num::Int(i64::from(b[0] as i8)),
        Ty::U8 => Num::Int(i64::from(b[0])),
        Ty::I16 => Num::Int(i64::from(i16::from_le_bytes([b[0], b[1]]))),
        Ty::U16 => Num::Int(i64::from(u16::from_le_bytes([b[0], b[1]]))),
        Ty::I32 => Num::Int(i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
        Ty::U32 => Num::Int(i64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
        // Python's struct.unpack("f") widens the f32 exactly; so does `f64::from`.
        Ty::F32 => Num::Float(f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
        Ty::F64 => Num::Float(f64::from_le_bytes(b)),
    }
}

/// An integer value; `None` for a float.
fn integer(num: Num) -> Option<i64> {
    match num {
        Num::Int(i) => Some(i),
        Num::Float(_) => None,
    }
}

fn read_binary(header: &Header, body: &[u8], path: &Path) -> Result<PlyMesh> {
    let mut mesh = PlyMesh::default();
    let mut pos = 0usize;
    let cut = |pos: usize, what: String| Error::PlyData {
        path: path.to_path_buf(),
        at: format!("byte {}", header.body_offset + pos),
        reason: format!("the file ends inside {what}"),
    };
    for (element, role) in header.elements.iter().zip(&header.roles) {
        let mut min_item: usize = element
            .properties
            .iter()
            .map(Property::min_binary_bytes)
            .sum();
        if let Role::Face(k) = role
            && let Property::List { item, .. } = &element.properties[*k]
        {
            // A face's index list holds exactly three indices.
            min_item += 3 * item.size();
        }
        let count = check_fits(element, min_item, body.len() - pos, path, || {
            format!("byte {}", header.body_offset + pos)
        })?;
        let all_scalar = element
            .properties
            .iter()
            .all(|p| matches!(p, Property::Scalar { .. }));
        if *role == Role::Other && all_scalar {
            // Checked above: count · min_item bytes follow.
            pos += count * min_item;
            continue;
        }
        match role {
            Role::Vertex(..) => mesh.vertices_mm.reserve_exact(count),
            Role::Face(_) => mesh.faces.reserve_exact(count),
            Role::Other => {}
        }
        for item in 0..count {
            let what = || format!("{} {item}", element.name);
            let mut xyz = [0.0; 3];
            let mut rgb = [0u8; 3];
            let mut face = None;
            for (k, property) in element.properties.iter().enumerate() {
                match property {
                    Property::Scalar { ty, .. } => {
                        let end = pos + ty.size();
                        let slice = body.get(pos..end).ok_or_else(|| cut(pos, what()))?;
                        if let Role::Vertex(axes, colour) = role {
                            if let Some(axis) = axes.iter().position(|&a| a == k) {
                                xyz[axis] = match read_num(slice, *ty) {
                                    Num::Int(i) => i as f64,
                                    Num::Float(f) => f,
                                };
                            }
                            if let Some(channel) = channel_of(colour, k) {
                                rgb[channel] = colour_byte(read_num(slice, *ty));
                            }
                        }
                        pos = end;
                    }
                    Property::List {
                        count: cty,
                        item: ity,
                        ..
                    } => {
                        let end = pos + cty.size();
                        let slice = body.get(pos..end).ok_or_else(|| cut(pos, what()))?;
                        let at = header.body_offset + pos;
                        // The header admits integer counts only, so `None` cannot occur.
                        let n = integer(read_num(slice, *cty)).ok_or_else(|| cut(pos, what()))?;
                        pos = end;
                        let is_face_list = *role == Role::Face(k);
                        if n < 0 {
                            return Err(Error::PlyData {
                                path: path.to_path_buf(),
                                at: format!("byte {at}, {}", what()),
                                reason: format!("list `{}` has {n} items", esc(property.name())),
                            });
                        }
                        if is_face_list && n != 3 {
                            return Err(not_triangle(path, format!("byte {at}, face {item}"), n));
                        }
                        let len = (n as usize)
                            .checked_mul(ity.size())
                            .ok_or_else(|| cut(pos, what()))?;
                        let items = body
                            .get(pos..pos.saturating_add(len))
                            .ok_or_else(|| cut(pos, what()))?;
                        if is_face_list {
                            let mut tri = [0u32; 3];
                            for (slot, chunk) in tri.iter_mut().zip(items.chunks_exact(ity.size()))
                            {
                                // The header admits integer indices only (`role_of`).
                                let i = integer(read_num(chunk, *ity))
                                    .ok_or_else(|| cut(pos, what()))?;
                                *slot = index(i, path, || format!("byte {at}, face {item}"))?;
                            }
                            face = Some(tri);
                        }
                        pos += len;
                    }
                }
            }
            match role {
                Role::Vertex(_, colour) => {
                    mesh.vertices_mm
                        .push(finite_vertex(xyz, path, || format!("vertex {item}"))?);
                    if colour.is_some() {
                        mesh.colors.push(rgb);
                    }
                }
                Role::Face(_) => {
                    // A face element's every item reads its index list above.
                    if let Some(tri) = face {
                        mesh.faces.push(tri);
                    }
                }
                Role::Other => {}
            }
        }
    }
    if pos < body.len() {
        log::debug!(
            "{}: {} bytes after the last element are ignored",
            path.display(),
            body.len() - pos
        );
    }
    Ok(mesh)
}

/// Which colour channel property `k` of a vertex is, if any.
fn channel_of(colour: &Option<[usize; 3]>, k: usize) -> Option<usize> {
    colour.as_ref()?.iter().position(|&c| c == k)
}

/// A colour value as a byte: integers clamped to 0..=255, floats read as 0..=1.
fn colour_byte(num: Num) -> u8 {
    match num {
        Num::Int(i) => i.clamp(0, 255) as u8,
        Num::Float(f) => (f * 255.0).round().clamp(0.0, 255.0) as u8,
    }
}

fn not_triangle(path: &Path, at: String, n: i64) -> Error {
    Error::PlyData {
        path: path.to_path_buf(),
        at,
        reason: format!(
            "a face of {n} vertices; only triangles are read (as bop_toolkit's load_ply)"
        ),
    }
}

fn index(i: i64, path: &Path, at: impl Fn() -> String) -> Result<u32> {
    u32::try_from(i).map_err(|_| Error::PlyData {
        path: path.to_path_buf(),
        at: at(),
        reason: format!("vertex index {i} is not 0..={}", u32::MAX),
    })
}

fn finite_vertex(xyz: [f64; 3], path: &Path, at: impl Fn() -> String) -> Result<[f64; 3]> {
    if xyz.iter().all(|v| v.is_finite()) {
        Ok(xyz)
    } else {
        Err(Error::PlyData {
            path: path.to_path_buf(),
            at: at(),
            reason: format!("position {xyz:?} is not finite"),
        })
    }
}

fn read_ascii(header: &Header, body: &[u8], path: &Path) -> Result<PlyMesh> {
    let mut mesh = PlyMesh::default();
    let text = std::str::from_utf8(body).map_err(|e| {
        let line = header.end_line
            + 1
            + body[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
        Error::PlyData {
            path: path.to_path_buf(),
            at: format!("line {line}"),
            reason: "is not UTF-8 text".to_string(),
        }
    })?;
    let mut lines = text.split('\n');
    let mut line_no = header.end_line;
    let mut consumed = 0usize;
    for (element, role) in header.elements.iter().zip(&header.roles) {
        // Each value takes a character and a separator (a space or the newline).
        // A face's index list adds its three indices.
        let values = element.properties.len() + if matches!(role, Role::Face(_)) { 3 } else { 0 };
        let min_item = 2 * values;
        let count = check_fits(
            element,
            min_item,
            body.len().saturating_sub(consumed),
            path,
            || format!("line {}", line_no + 1),
        )?;
        match role {
            Role::Vertex(..) => mesh.vertices_mm.reserve_exact(count),
            Role::Face(_) => mesh.faces.reserve_exact(count),
            Role::Other => {}
        }
        for item in 0..count {
            line_no += 1;
            let data_err = |reason: String| Error::PlyData {
                path: path.to_path_buf(),
                at: format!("line {line_no}, {} {item}", element.name),
                reason,
            };
            let raw = lines
                .next()
                .ok_or_else(|| data_err("the file ends here".to_string()))?;
            consumed += raw.len() + 1;
            let mut words = raw.split_ascii_whitespace();
            let mut next = |what: &str| {
                words
                    .next()
                    .ok_or_else(|| data_err(format!("the line ends before {what}")))
            };
            let mut xyz = [0.0; 3];
            let mut rgb = [0u8; 3];
            let mut face = None;
            for (k, property) in element.properties.iter().enumerate() {
                match property {
                    Property::Scalar { name, ty } => {
                        let word = next(&format!("`{}`", esc(name)))?;
                        let Role::Vertex(axes, colour) = role else {
                            continue;
                        };
                        let number = || {
                            word.parse::<f64>().map_err(|_| {
                                data_err(format!("`{name}` value `{}` is not a number", esc(word)))
                            })
                        };
                        if let Some(axis) = axes.iter().position(|&a| a == k) {
                            // Python's float(text): the nearest f64, whatever the declared type.
                            xyz[axis] = number()?;
                        }
                        if let Some(channel) = channel_of(colour, k) {
                            let value = number()?;
                            rgb[channel] = colour_byte(if ty.is_int() {
                                Num::Int(value as i64)
                            } else {
                                Num::Float(value)
                            });
                        }
                    }
                    Property::List { name, .. } => {
                        let word = next(&format!("the count of `{}`", esc(name)))?;
                        let n = word.parse::<u64>().map_err(|_| {
                            data_err(format!(
                                "list count `{}` of `{}` is not a count",
                                esc(word),
                                esc(name)
                            ))
                        })?;
                        if *role == Role::Face(k) {
                            if n != 3 {
                                return Err(not_triangle(
                                    path,
                                    format!("line {line_no}, face {item}"),
                                    i64::try_from(n).unwrap_or(i64::MAX),
                                ));
                            }
                            let mut tri = [0u32; 3];
                            for slot in &mut tri {
                                let word = next("the third vertex index")?;
                                let i = word.parse::<i64>().map_err(|_| {
                                    data_err(format!(
                                        "vertex index `{}` is not an integer",
                                        esc(word)
                                    ))
                                })?;
                                *slot = index(i, path, || format!("line {line_no}, face {item}"))?;
                            }
                            face = Some(tri);
                        } else {
                            for _ in 0..n {
                                next(&format!("the last item of `{}`", esc(name)))?;
                            }
                        }
                    }
                }
            }
            if words.next().is_some() {
                return Err(data_err(format!(
                    "more values than the {} properties of `{}`",
                    element.properties.len(),
                    esc(&element.name)
                )));
            }
            match role {
                Role::Vertex(_, colour) => {
                    mesh.vertices_mm.push(finite_vertex(xyz, path, || {
                        format!("line {line_no}, vertex {item}")
                    })?);
                    if colour.is_some() {
                        mesh.colors.push(rgb);
                    }
                }
                Role::Face(_) => {
                    if let Some(tri) = face {
                        mesh.faces.push(tri);
                    }
                }
                Role::Other => {}
            }
        }
    }
    Ok(mesh)
}
