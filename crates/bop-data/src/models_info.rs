//! `models_info.json`: each object's diameter, bounding box and symmetries, in millimetres.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Matrix4;

use crate::error::Result;
use crate::files::{MAX_LIST_JSON_BYTES, read_limited};
use crate::json::{Loc, parse_id_map, tree};

/// One object's entry of `models_info.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// `diameter`: the largest distance between two model vertices, in millimetres.
    pub diameter_mm: f64,
    /// `min_x`, `min_y`, `min_z`: the bounding box's lowest corner, in millimetres.
    pub min_mm: [f64; 3],
    /// `size_x`, `size_y`, `size_z`: the bounding box's extent, in millimetres.
    pub size_mm: [f64; 3],
    /// `symmetries_discrete`: 4×4 transforms (row-major 16 numbers in the file) that leave the
    /// object's look unchanged, translation in millimetres; the identity is not listed.
    pub symmetries_discrete: Vec<Matrix4<f64>>,
    /// `symmetries_continuous`: axes of rotational symmetry.
    pub symmetries_continuous: Vec<ContinuousSymmetry>,
}

/// A continuous rotational symmetry: any rotation about `axis` through `offset_mm`.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousSymmetry {
    /// `axis`: the direction of the axis in model coordinates (as written; bop_toolkit
    /// normalises it when it builds rotations).
    pub axis: [f64; 3],
    /// `offset`: a point of the axis, in millimetres.
    pub offset_mm: [f64; 3],
}

/// Reads `models_info.json`, keyed by object id.
///
/// `diameter`, `min_*` and `size_*` are required; the symmetry lists are optional (absent means
/// none). A diameter that is not finite and positive is refused: the BOP errors divide by it.
pub fn read_models_info(path: &Path) -> Result<BTreeMap<u32, ModelInfo>> {
    let bytes = read_limited(path, MAX_LIST_JSON_BYTES, "a models_info.json file")?;
    parse_models_info(&bytes, path)
}

/// [`read_models_info`] on bytes already read; `path` names the file in errors.
pub fn parse_models_info(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, ModelInfo>> {
    let mut out = BTreeMap::new();
    for (obj_id, raw) in parse_id_map(bytes, path, "object")? {
        let value = tree(raw, path)?;
        let at = || format!("object {obj_id}");
        let loc = Loc { path, at: &at };
        let obj = loc.object(&value)?;
        let diameter_mm = loc.f64(obj, "diameter")?;
        if !(diameter_mm.is_finite() && diameter_mm > 0.0) {
            return Err(loc.err(format!(
                "`diameter` is {diameter_mm}, expected a finite positive number of millimetres"
            )));
        }
        let min_mm = [
            loc.f64(obj, "min_x")?,
            loc.f64(obj, "min_y")?,
            loc.f64(obj, "min_z")?,
        ];
        let size_mm = [
            loc.f64(obj, "size_x")?,
            loc.f64(obj, "size_y")?,
            loc.f64(obj, "size_z")?,
        ];
        let mut symmetries_discrete = Vec::new();
        if let Some(list) = obj.get("symmetries_discrete") {
            let at = || format!("object {obj_id}, key `symmetries_discrete`");
            for (k, sym) in (Loc { path, at: &at }).list(list)?.iter().enumerate() {
                let at = || format!("object {obj_id}, symmetry {k}");
                let m = Loc { path, at: &at }.f64s_of::<16>(sym, "symmetries_discrete")?;
                symmetries_discrete.push(Matrix4::from_row_slice(&m));
            }
        }
        let mut symmetries_continuous = Vec::new();
        if let Some(list) = obj.get("symmetries_continuous") {
            let at = || format!("object {obj_id}, key `symmetries_continuous`");
            for (k, sym) in (Loc { path, at: &at }).list(list)?.iter().enumerate() {
                let at = || format!("object {obj_id}, continuous symmetry {k}");
                let loc = Loc { path, at: &at };
                let sym = loc.object(sym)?;
                symmetries_continuous.push(ContinuousSymmetry {
                    axis: loc.f64s::<3>(sym, "axis")?,
                    offset_mm: loc.f64s::<3>(sym, "offset")?,
                });
            }
        }
        out.insert(
            obj_id,
            ModelInfo {
                diameter_mm,
                min_mm,
                size_mm,
                symmetries_discrete,
                symmetries_continuous,
            },
        );
    }
    Ok(out)
}
