//! Bounded reads: every file of a dataset or a submission is read up to a limit of its kind.
//!
//! The limits are far above what the BOP datasets hold (the reasons are at each constant) and
//! keep a wrong file, or a link to an endless stream, from costing more than that limit.

use frames::files::{BoundedReadError, read_at_most};
use std::path::Path;

use crate::error::{Error, Result};

/// The longest per-scene JSON file read (`scene_gt.json`, `scene_camera.json`,
/// `scene_gt_info.json`): 256 MiB.
///
/// The largest in the BOP datasets are the `scene_gt_info.json` files of 1,000-image PBR training
/// scenes with a few dozen objects each, about 200 bytes an instance: under 10 MB.
pub const MAX_SCENE_JSON_BYTES: u64 = 256 << 20;

/// The longest `models_info.json`, `test_targets_*.json` or `camera.json` read: 64 MiB.
///
/// A `models_info.json` holds a few hundred bytes per object; the BOP19 target lists hold about
/// 60 bytes per target and a few thousand targets (LM-O's is 1,445 in 200 images).
pub const MAX_LIST_JSON_BYTES: u64 = 64 << 20;

/// The longest BOP19 result CSV read: 1 GiB.
///
/// A row takes about 300 bytes, so this is over three million estimates; the BOP evaluation
/// keeps at most 100 (200 for XYZ-IBD) per image, and the largest test sets have a few thousand
/// images.
pub const MAX_RESULTS_CSV_BYTES: u64 = 1 << 30;

/// The longest PLY mesh read: 1 GiB.
///
/// The BOP meshes are at most a few tens of MB (ASCII, with normals and colours); a binary mesh
/// of 20 million triangles fits.
pub const MAX_PLY_BYTES: u64 = 1 << 30;

/// Reads a whole file of at most `limit_bytes` (`frames::files::read_at_most`, which never
/// reads past the limit, so a link to an endless stream costs `limit_bytes` and no more); `what`
/// names the kind of file in the error (`a scene_gt.json file`).
pub(crate) fn read_limited(path: &Path, limit_bytes: u64, what: &'static str) -> Result<Vec<u8>> {
    read_at_most(path, limit_bytes).map_err(|e| match e {
        BoundedReadError::Io(e) => Error::io(path, e),
        BoundedReadError::TooLarge => Error::FileTooLarge {
            path: path.to_path_buf(),
            limit_bytes,
            what,
        },
    })
}
