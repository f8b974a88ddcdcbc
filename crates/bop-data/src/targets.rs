//! `test_targets_bop19.json`: the instances the BOP19 localisation evaluation counts.

use std::path::Path;

use crate::error::Result;
use crate::files::{MAX_LIST_JSON_BYTES, read_limited};
use crate::json::{Items, Loc, parse, tree};

/// One BOP19 target: `inst_count` instances of object `obj_id` in one image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Target {
    /// The scene (the folder `test/SCENE_ID`).
    pub scene_id: u32,
    /// The image in the scene.
    pub im_id: u32,
    /// The object.
    pub obj_id: u32,
    /// How many instances of the object the image holds that the evaluation counts.
    pub inst_count: u32,
}

/// Reads a BOP19 target list (`test_targets_bop19.json`), in file order.
///
/// Every entry needs `scene_id`, `im_id`, `obj_id` and `inst_count` (the BOP24 lists, which have
/// no `inst_count`, are refused naming the key); other keys are ignored.
pub fn read_targets(path: &Path) -> Result<Vec<Target>> {
    let bytes = read_limited(path, MAX_LIST_JSON_BYTES, "a targets file")?;
    parse_targets(&bytes, path)
}

/// [`read_targets`] on bytes already read; `path` names the file in errors.
pub fn parse_targets(bytes: &[u8], path: &Path) -> Result<Vec<Target>> {
    let Items(items) = parse(bytes, path)?;
    let mut out = Vec::with_capacity(items.len());
    for (k, raw) in items.iter().enumerate() {
        let value = &tree(raw, path)?;
        let at = || format!("target {k}");
        let loc = Loc { path, at: &at };
        let obj = loc.object(value)?;
        out.push(Target {
            scene_id: loc.u32(obj, "scene_id")?,
            im_id: loc.u32(obj, "im_id")?,
            obj_id: loc.u32(obj, "obj_id")?,
            inst_count: loc.u32(obj, "inst_count")?,
        });
    }
    Ok(out)
}
