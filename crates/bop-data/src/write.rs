//! Writers of the BOP files, each taking the structs its reader returns, and [`gt_info`], the
//! visibility facts of `scene_gt_info.json` computed from masks as bop_toolkit computes them.
//!
//! Every file is written atomically (`frames::files::write_atomic`: a reader sees the old file
//! or the whole new one). The JSON files have bop_toolkit's `inout.save_json` layout (one entry
//! per line, keys sorted, Python's `", "` and `": "` separators); numbers are written as the
//! shortest decimal that parses back to the same `f64`, so each reader returns exactly the values
//! written. A number that is not finite has no JSON spelling and is refused, naming the file and
//! the key.

use std::collections::BTreeMap;
use std::io;
use std::path::Path;

use nalgebra::{Matrix3, Matrix4};
use serde::Serialize;
use serde_json::Value;

use crate::camera::DatasetCamera;
use crate::error::{Error, Result};
use crate::models_info::ModelInfo;
use crate::ply::PlyMesh;
use crate::scene::{GtInfo, GtPose, SceneCamera};
use crate::targets::Target;

/// Writes `scene_gt.json`: each image's instances in the given order (the order of the mask
/// files' `GTID` and of `scene_gt_info.json`), translations in millimetres.
pub fn write_scene_gt(path: &Path, gt: &BTreeMap<u32, Vec<GtPose>>) -> Result<()> {
    let w = JsonWriter { path };
    let mut entries = Vec::with_capacity(gt.len());
    for (&im_id, poses) in gt {
        let mut list = Vec::with_capacity(poses.len());
        for (k, pose) in poses.iter().enumerate() {
            let at = |key: &str| format!("image {im_id}, annotation {k}, key `{key}`");
            list.push(object([
                ("cam_R_m2c", w.matrix3(&pose.r, &|| at("cam_R_m2c"))?),
                (
                    "cam_t_m2c",
                    w.numbers(pose.t_mm.iter(), &|| at("cam_t_m2c"))?,
                ),
                ("obj_id", Value::from(pose.obj_id)),
            ]));
        }
        entries.push((im_id.to_string(), Value::Array(list)));
    }
    w.write_dict(&entries)
}

/// Writes `scene_camera.json`: each image's `cam_K` (row-major) and `depth_scale`.
pub fn write_scene_camera(path: &Path, cameras: &BTreeMap<u32, SceneCamera>) -> Result<()> {
    let w = JsonWriter { path };
    let mut entries = Vec::with_capacity(cameras.len());
    for (&im_id, camera) in cameras {
        let at = |key: &str| format!("image {im_id}, key `{key}`");
        let entry = object([
            ("cam_K", w.matrix3(&camera.k, &|| at("cam_K"))?),
            (
                "depth_scale",
                w.number(camera.depth_scale, &|| at("depth_scale"))?,
            ),
        ]);
        entries.push((im_id.to_string(), entry));
    }
    w.write_dict(&entries)
}

/// Writes `scene_gt_info.json`: each image's visibility facts, in the order of `scene_gt.json`.
pub fn write_scene_gt_info(path: &Path, info: &BTreeMap<u32, Vec<GtInfo>>) -> Result<()> {
    let w = JsonWriter { path };
    let mut entries = Vec::with_capacity(info.len());
    for (&im_id, infos) in info {
        let mut list = Vec::with_capacity(infos.len());
        for (k, gt) in infos.iter().enumerate() {
            let at = || format!("image {im_id}, annotation {k}, key `visib_fract`");
            list.push(object([
                ("bbox_obj", Value::from(gt.bbox_obj.to_vec())),
                ("bbox_visib", Value::from(gt.bbox_visib.to_vec())),
                ("px_count_all", Value::from(gt.px_count_all)),
                ("px_count_valid", Value::from(gt.px_count_valid)),
                ("px_count_visib", Value::from(gt.px_count_visib)),
                ("visib_fract", w.number(gt.visib_fract, &at)?),
            ]));
        }
        entries.push((im_id.to_string(), Value::Array(list)));
    }
    w.write_dict(&entries)
}

/// Writes a dataset's `camera.json`.
pub fn write_camera(path: &Path, camera: &DatasetCamera) -> Result<()> {
    let w = JsonWriter { path };
    let [fx, fy, cx, cy] = camera.fx_fy_cx_cy;
    let number = |key: &'static str, x: f64| -> Result<(String, Value)> {
        Ok((key.to_string(), w.number(x, &|| format!("key `{key}`"))?))
    };
    let entries = [
        number("cx", cx)?,
        number("cy", cy)?,
        number("depth_scale", camera.depth_scale)?,
        number("fx", fx)?,
        number("fy", fy)?,
        ("height".to_string(), Value::from(camera.height)),
        ("width".to_string(), Value::from(camera.width)),
    ];
    w.write_dict(&entries)
}

/// Writes `models_info.json`, keyed by object id. `symmetries_discrete` (each transform's 16
/// numbers row-major) and `symmetries_continuous` are written only when not empty, as in the
/// BOP datasets.
pub fn write_models_info(path: &Path, info: &BTreeMap<u32, ModelInfo>) -> Result<()> {
    let w = JsonWriter { path };
    let mut entries = Vec::with_capacity(info.len());
    for (&obj_id, model) in info {
        let at = |key: &str| format!("object {obj_id}, key `{key}`");
        let mut fields = vec![
            ("diameter", w.number(model.diameter_mm, &|| at("diameter"))?),
            ("min_x", w.number(model.min_mm[0], &|| at("min_x"))?),
            ("min_y", w.number(model.min_mm[1], &|| at("min_y"))?),
            ("min_z", w.number(model.min_mm[2], &|| at("min_z"))?),
            ("size_x", w.number(model.size_mm[0], &|| at("size_x"))?),
            ("size_y", w.number(model.size_mm[1], &|| at("size_y"))?),
            ("size_z", w.number(model.size_mm[2], &|| at("size_z"))?),
        ];
        if !model.symmetries_continuous.is_empty() {
            let mut list = Vec::with_capacity(model.symmetries_continuous.len());
            for (k, sym) in model.symmetries_continuous.iter().enumerate() {
                let at = |key: &str| format!("object {obj_id}, continuous symmetry {k}, `{key}`");
                list.push(object([
                    ("axis", w.numbers(sym.axis.iter(), &|| at("axis"))?),
                    ("offset", w.numbers(sym.offset_mm.iter(), &|| at("offset"))?),
                ]));
            }
            fields.push(("symmetries_continuous", Value::Array(list)));
        }
        if !model.symmetries_discrete.is_empty() {
            let mut list = Vec::with_capacity(model.symmetries_discrete.len());
            for (k, m) in model.symmetries_discrete.iter().enumerate() {
                let at = || format!("object {obj_id}, symmetry {k}");
                list.push(w.matrix4(m, &at)?);
            }
            fields.push(("symmetries_discrete", Value::Array(list)));
        }
        entries.push((obj_id.to_string(), object(fields)));
    }
    w.write_dict(&entries)
}

/// Writes a BOP19 target list (`test_targets_bop19.json`) in the given order.
pub fn write_targets(path: &Path, targets: &[Target]) -> Result<()> {
    let items: Vec<Value> = targets
        .iter()
        .map(|t| {
            object([
                ("im_id", Value::from(t.im_id)),
                ("inst_count", Value::from(t.inst_count)),
                ("obj_id", Value::from(t.obj_id)),
                ("scene_id", Value::from(t.scene_id)),
            ])
        })
        .collect();
    let mut text = String::from("[\n");
    for (k, item) in items.iter().enumerate() {
        text.push_str("  ");
        text.push_str(&dumps(item));
        if k + 1 != items.len() {
            text.push(',');
        }
        text.push('\n');
    }
    text.push(']');
    write_file(path, text.as_bytes())
}

/// Writes a triangle mesh as binary little-endian PLY: `float` x, y, z per vertex and
/// `list uchar int vertex_indices` per face, the layout [`crate::read_ply`] and bop_toolkit's
/// `inout.load_ply` read.
///
/// Coordinates are stored as `f32`, rounded to nearest: [`crate::read_ply`] returns a
/// coordinate unchanged when it is an `f32` value, and its `f32` rounding otherwise. A mesh
/// without vertices (which the reader refuses), a coordinate that is not finite or beyond
/// `f32`'s range, and an index beyond `int` or outside the vertices are refused.
pub fn write_ply(path: &Path, mesh: &PlyMesh) -> Result<()> {
    let bad = |at: String, reason: String| Error::Unwritable {
        path: path.to_path_buf(),
        at,
        reason,
    };
    if mesh.vertices_mm.is_empty() {
        return Err(bad(
            "the mesh".to_string(),
            "has no vertices; a PLY mesh needs at least one".to_string(),
        ));
    }
    let n = mesh.vertices_mm.len();
    let header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\n\
         property float y\nproperty float z\nelement face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        mesh.faces.len()
    );
    let mut bytes = Vec::with_capacity(header.len() + 12 * n + 13 * mesh.faces.len());
    bytes.extend_from_slice(header.as_bytes());
    for (k, v) in mesh.vertices_mm.iter().enumerate() {
        for (axis, &x) in v.iter().enumerate() {
            let single = x as f32;
            if !single.is_finite() {
                return Err(bad(
                    format!("vertex {k}, coordinate {axis}"),
                    format!("is {x}, which has no finite f32 value"),
                ));
            }
            bytes.extend_from_slice(&single.to_le_bytes());
        }
    }
    for (k, face) in mesh.faces.iter().enumerate() {
        bytes.push(3);
        for &index in face {
            let index = i32::try_from(index)
                .ok()
                .filter(|&i| (i as usize) < n)
                .ok_or_else(|| {
                    bad(
                        format!("face {k}"),
                        format!("index {index} is not one of the {n} vertices"),
                    )
                })?;
            bytes.extend_from_slice(&index.to_le_bytes());
        }
    }
    write_file(path, &bytes)
}

/// Writes a mask (`mask/IMID_GTID.png`, `mask_visib/IMID_GTID.png`) as an 8-bit greyscale PNG,
/// 255 where `mask` is `true` and 0 elsewhere, row-major.
pub fn write_mask(path: &Path, width: u32, height: u32, mask: &[bool]) -> Result<()> {
    let grey: Vec<u8> = mask.iter().map(|&m| if m { 255 } else { 0 }).collect();
    frames::files::write_label_png(path, &grey, width, height)
        .map_err(|source| Error::Write { source })
}

/// Writes a depth image (`depth/IMID.png`) as a 16-bit greyscale PNG, row-major; a value times
/// the image's `depth_scale` is the depth in millimetres, 0 means no depth.
pub fn write_depth(path: &Path, width: u32, height: u32, depth: &[u16]) -> Result<()> {
    frames::files::write_depth_png(path, depth, width, height)
        .map_err(|source| Error::Write { source })
}

/// The `scene_gt_info.json` entry of one instance, from its masks and the image's depth, as
/// bop_toolkit's `scripts/calc_gt_info.py` computes it:
///
/// - `px_count_all`: pixels of `full_mask` (the object's silhouette, rendered alone);
/// - `px_count_valid`: silhouette pixels where `depth` is not 0;
/// - `px_count_visib`: pixels of `visible_mask`;
/// - `visib_fract`: `px_count_visib / px_count_all`, 0 when `px_count_all` is 0;
/// - `bbox_obj`, `bbox_visib`: the boxes of `full_mask` and `visible_mask` as
///   `[x_min, y_min, x_max − x_min, y_max − y_min]` (bop_toolkit's `misc.calc_2d_bbox`, whose
///   width and height are the spans between the extreme pixels, one less than the pixel counts
///   across), and `-1`s when no pixel is visible: calc_gt_info.py computes both boxes only when
///   `px_count_visib > 0`.
///
/// One departure: calc_gt_info.py renders the silhouette on a canvas three times the image's
/// size, so that `px_count_all` and `bbox_obj` include the parts outside the image; here the
/// silhouette is the image's pixels only, so for an object cut by the image border
/// `px_count_all` counts the pixels inside (and `visib_fract` is larger), and `bbox_obj` is the
/// box clipped to the image.
///
/// # Panics
///
/// When a slice does not hold `width · height` values.
pub fn gt_info(
    full_mask: &[bool],
    visible_mask: &[bool],
    depth: &[u16],
    width: u32,
    height: u32,
) -> GtInfo {
    let n = width as usize * height as usize;
    assert!(
        full_mask.len() == n && visible_mask.len() == n && depth.len() == n,
        "gt_info: masks of {} and {} pixels and a depth of {} for a {width}x{height} image",
        full_mask.len(),
        visible_mask.len(),
        depth.len()
    );
    let px_count_all = full_mask.iter().filter(|&&m| m).count() as u64;
    let px_count_valid = full_mask
        .iter()
        .zip(depth)
        .filter(|&(&m, &d)| m && d > 0)
        .count() as u64;
    let px_count_visib = visible_mask.iter().filter(|&&m| m).count() as u64;
    let visib_fract = if px_count_all > 0 {
        px_count_visib as f64 / px_count_all as f64
    } else {
        0.0
    };
    let none = [-1; 4];
    let (bbox_obj, bbox_visib) = if px_count_visib > 0 {
        (
            bbox(full_mask, width).unwrap_or(none),
            bbox(visible_mask, width).unwrap_or(none),
        )
    } else {
        (none, none)
    };
    GtInfo {
        bbox_obj,
        bbox_visib,
        px_count_all,
        px_count_valid,
        px_count_visib,
        visib_fract,
    }
}

/// `[x_min, y_min, x_max − x_min, y_max − y_min]` of a row-major mask, `None` when it is empty.
fn bbox(mask: &[bool], width: u32) -> Option<[i64; 4]> {
    let width = width as usize;
    let (mut lo, mut hi) = ([usize::MAX; 2], [0usize; 2]);
    for (i, _) in mask.iter().enumerate().filter(|&(_, &m)| m) {
        let (x, y) = (i % width, i / width);
        lo = [lo[0].min(x), lo[1].min(y)];
        hi = [hi[0].max(x), hi[1].max(y)];
    }
    (lo[0] != usize::MAX).then(|| {
        [
            lo[0] as i64,
            lo[1] as i64,
            (hi[0] - lo[0]) as i64,
            (hi[1] - lo[1]) as i64,
        ]
    })
}

/// A JSON object with the given keys (which the callers list sorted, as `json.dumps(…,
/// sort_keys=True)` writes them, whatever order serde_json's map keeps).
fn object<'a>(fields: impl IntoIterator<Item = (&'a str, Value)>) -> Value {
    Value::Object(
        fields
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    )
}

/// The JSON layer of the writers: numbers checked to be finite, and bop_toolkit's layout.
struct JsonWriter<'a> {
    path: &'a Path,
}

impl JsonWriter<'_> {
    /// `x` as a JSON number; `at` names the key when `x` is not finite.
    fn number(&self, x: f64, at: &dyn Fn() -> String) -> Result<Value> {
        if x.is_finite() {
            Ok(Value::from(x))
        } else {
            Err(Error::Unwritable {
                path: self.path.to_path_buf(),
                at: at(),
                reason: format!("is {x}; JSON numbers are finite"),
            })
        }
    }

    fn numbers<'v>(
        &self,
        xs: impl Iterator<Item = &'v f64>,
        at: &dyn Fn() -> String,
    ) -> Result<Value> {
        xs.map(|&x| self.number(x, at))
            .collect::<Result<Vec<_>>>()
            .map(Value::Array)
    }

    /// The 9 numbers of `m`, row by row.
    fn matrix3(&self, m: &Matrix3<f64>, at: &dyn Fn() -> String) -> Result<Value> {
        // nalgebra stores columns; the transpose's storage is the rows.
        self.numbers(m.transpose().iter(), at)
    }

    /// The 16 numbers of `m`, row by row.
    fn matrix4(&self, m: &Matrix4<f64>, at: &dyn Fn() -> String) -> Result<Value> {
        self.numbers(m.transpose().iter(), at)
    }

    /// bop_toolkit's `save_json` layout of a dict: `{`, one `  "key": value` line per entry
    /// (in the order given), `}`.
    fn write_dict(&self, entries: &[(String, Value)]) -> Result<()> {
        let mut text = String::from("{\n");
        for (k, (key, value)) in entries.iter().enumerate() {
            text.push_str("  ");
            text.push_str(&dumps(&Value::String(key.clone())));
            text.push_str(": ");
            text.push_str(&dumps(value));
            if k + 1 != entries.len() {
                text.push(',');
            }
            text.push('\n');
        }
        text.push('}');
        write_file(self.path, text.as_bytes())
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    frames::files::write_atomic(path, bytes).map_err(|source| Error::Write { source })
}

/// `value` as Python's `json.dumps` spells it: `", "` between items, `": "` after keys.
fn dumps(value: &Value) -> String {
    let mut bytes = Vec::new();
    let mut serializer = serde_json::Serializer::with_formatter(&mut bytes, PythonFormatter);
    // Serialising a `Value` into memory cannot fail: its numbers are finite (checked when
    // built), its keys are strings, and a `Vec` takes every write.
    if value.serialize(&mut serializer).is_err() {
        unreachable!("serialising a JSON value into memory failed");
    }
    // serde_json writes UTF-8 only.
    String::from_utf8(bytes).unwrap_or_default()
}

/// serde_json's compact output with Python's separators.
struct PythonFormatter;

impl serde_json::ser::Formatter for PythonFormatter {
    fn begin_array_value<W: ?Sized + io::Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> io::Result<()> {
        if first {
            Ok(())
        } else {
            writer.write_all(b", ")
        }
    }

    fn begin_object_key<W: ?Sized + io::Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> io::Result<()> {
        if first {
            Ok(())
        } else {
            writer.write_all(b", ")
        }
    }

    fn begin_object_value<W: ?Sized + io::Write>(&mut self, writer: &mut W) -> io::Result<()> {
        writer.write_all(b": ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_spelled_as_python_dumps_them() {
        let v = object([
            ("a", Value::from(vec![1.0, 0.1, -2.5e-7])),
            ("b", Value::from(3u32)),
        ]);
        assert_eq!(dumps(&v), r#"{"a": [1.0, 0.1, -2.5e-7], "b": 3}"#);
    }
}
