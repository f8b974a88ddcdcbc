//! The per-scene annotation files: `scene_gt.json`, `scene_camera.json` and `scene_gt_info.json`.
//!
//! Each is an object keyed by image id. Values are taken as bop_toolkit's `inout.load_scene_gt`
//! and `load_scene_camera` take them: the 9 numbers of a matrix are row-major, and every number
//! is the `f64` that Python's `json` parses. Keys the format does not name (`cam_R_w2c`,
//! `view_level`, an old `obj_bb`) are ignored.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::error::Result;
use crate::files::{MAX_SCENE_JSON_BYTES, read_limited};
use crate::json::{Loc, parse_id_map, tree};

/// One ground-truth object instance of `scene_gt.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct GtPose {
    /// The object's id (`obj_id`), as in `models_info.json` and the PLY file names.
    pub obj_id: u32,
    /// `cam_R_m2c`: the rotation from model to camera coordinates (the file's row-major 9 numbers).
    pub r: Matrix3<f64>,
    /// `cam_t_m2c`: the model origin in camera coordinates, in millimetres.
    pub t_mm: Vector3<f64>,
}

/// One image's camera of `scene_camera.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCamera {
    /// `cam_K`: the 3×3 intrinsic matrix in pixels (the file's row-major 9 numbers).
    pub k: Matrix3<f64>,
    /// `depth_scale`: a depth PNG's value times this is the depth in millimetres.
    pub depth_scale: f64,
}

/// The visibility facts of one ground-truth instance of `scene_gt_info.json` (same order as the
/// image's instances in `scene_gt.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct GtInfo {
    /// `bbox_obj`: the silhouette's box `[x, y, width, height]` in pixels; `-1`s when the
    /// object projects outside the image.
    pub bbox_obj: [i64; 4],
    /// `bbox_visib`: the visible part's box `[x, y, width, height]` in pixels; `-1`s when no
    /// pixel is visible.
    pub bbox_visib: [i64; 4],
    /// `px_count_all`: pixels of the whole silhouette.
    pub px_count_all: u64,
    /// `px_count_valid`: silhouette pixels with a depth measurement.
    pub px_count_valid: u64,
    /// `px_count_visib`: visible silhouette pixels.
    pub px_count_visib: u64,
    /// `visib_fract`: `px_count_visib / px_count_all` (0 when nothing projects into the image).
    pub visib_fract: f64,
}

/// Reads `scene_gt.json`: each image's ground-truth instances, in file order (the order that
/// mask file names `IMID_GTID.png` and `scene_gt_info.json` follow).
pub fn read_scene_gt(path: &Path) -> Result<BTreeMap<u32, Vec<GtPose>>> {
    let bytes = read_limited(path, MAX_SCENE_JSON_BYTES, "a scene_gt.json file")?;
    parse_scene_gt(&bytes, path)
}

/// [`read_scene_gt`] on bytes already read; `path` names the file in errors.
pub fn parse_scene_gt(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Vec<GtPose>>> {
    per_image_lists(bytes, path, |loc, obj| {
        Ok(GtPose {
            obj_id: loc.u32(obj, "obj_id")?,
            r: Matrix3::from_row_slice(&loc.f64s::<9>(obj, "cam_R_m2c")?),
            t_mm: Vector3::from(loc.f64s::<3>(obj, "cam_t_m2c")?),
        })
    })
}

/// Reads `scene_gt_info.json`: each image's instances, in the order of `scene_gt.json`.
pub fn read_scene_gt_info(path: &Path) -> Result<BTreeMap<u32, Vec<GtInfo>>> {
    let bytes = read_limited(path, MAX_SCENE_JSON_BYTES, "a scene_gt_info.json file")?;
    parse_scene_gt_info(&bytes, path)
}

/// [`read_scene_gt_info`] on bytes already read; `path` names the file in errors.
pub fn parse_scene_gt_info(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Vec<GtInfo>>> {
    per_image_lists(bytes, path, |loc, obj| {
        Ok(GtInfo {
            bbox_obj: loc.i64s::<4>(obj, "bbox_obj")?,
            bbox_visib: loc.i64s::<4>(obj, "bbox_visib")?,
            px_count_all: loc.u64(obj, "px_count_all")?,
            px_count_valid: loc.u64(obj, "px_count_valid")?,
            px_count_visib: loc.u64(obj, "px_count_visib")?,
            visib_fract: loc.f64(obj, "visib_fract")?,
        })
    })
}

/// Reads `scene_camera.json`: each image's intrinsics and depth scale.
///
/// `cam_K` and `depth_scale` are required. A BOP24 `cam_model` (another camera model than the
/// pinhole) is refused by name, as is a `depth_scale` that is not finite and positive.
pub fn read_scene_camera(path: &Path) -> Result<BTreeMap<u32, SceneCamera>> {
    let bytes = read_limited(path, MAX_SCENE_JSON_BYTES, "a scene_camera.json file")?;
    parse_scene_camera(&bytes, path)
}

/// [`read_scene_camera`] on bytes already read; `path` names the file in errors.
pub fn parse_scene_camera(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, SceneCamera>> {
    let mut out = BTreeMap::new();
    for (im_id, raw) in parse_id_map(bytes, path, "image")? {
        let value = tree(raw, path)?;
        let at = || format!("image {im_id}");
        let loc = Loc { path, at: &at };
        let obj = loc.object(&value)?;
        if obj.contains_key("cam_model") && !obj.contains_key("cam_K") {
            return Err(loc.err(
                "has a BOP24 `cam_model` and no `cam_K`; only pinhole cameras given by `cam_K` are read",
            ));
        }
        let k = Matrix3::from_row_slice(&loc.f64s::<9>(obj, "cam_K")?);
        let depth_scale = loc.f64(obj, "depth_scale")?;
        if !(depth_scale.is_finite() && depth_scale > 0.0) {
            return Err(loc.err(format!(
                "`depth_scale` is {depth_scale}, expected a finite positive number"
            )));
        }
        out.insert(im_id, SceneCamera { k, depth_scale });
    }
    Ok(out)
}

/// An object keyed by image id whose values are lists of objects, each read by `item`.
fn per_image_lists<T>(
    bytes: &[u8],
    path: &Path,
    item: impl Fn(&Loc<'_>, &serde_json::Map<String, serde_json::Value>) -> Result<T>,
) -> Result<BTreeMap<u32, Vec<T>>> {
    let mut out = BTreeMap::new();
    for (im_id, raw) in parse_id_map(bytes, path, "image")? {
        let value = tree(raw, path)?;
        let at = || format!("image {im_id}");
        let list = Loc { path, at: &at }.list(&value)?;
        let mut items = Vec::with_capacity(list.len());
        for (k, v) in list.iter().enumerate() {
            let at = || format!("image {im_id}, annotation {k}");
            let loc = Loc { path, at: &at };
            items.push(item(&loc, loc.object(v)?)?);
        }
        out.insert(im_id, items);
    }
    Ok(out)
}
