//! Readers and writers of the BOP dataset format (bop_toolkit's `docs/bop_datasets_format.md`;
//! Hodaň et al., BOP: Benchmark for 6D Object Pose Estimation, ECCV 2018), and readers of BOP19
//! result files.
//!
//! Each reader takes a path, reads the file up to a limit of its kind ([`files`]), and returns
//! plain structs; every error names the file and the key, line or byte at fault. The values
//! are the ones bop_toolkit's `inout` module gets from the same files, so that an evaluator
//! built on them can agree with bop_toolkit to the last bit:
//!
//! - lengths are millimetres, as in the files (`t_mm`, `diameter_mm`, `vertices_mm`), and
//!   matrices are row-major in the files;
//! - JSON numbers are parsed correctly rounded, as Python's `json` does;
//! - CSV numbers are parsed with `str::parse::<f64>`, correctly rounded as Python's `float()`;
//! - binary PLY `float` coordinates are the file's `f32` widened to `f64`, ASCII ones the text
//!   parsed to `f64` ([`ply`]);
//! - depth is `f32(d) · f32(depth_scale)` in `f32`, as NumPy computes it ([`read_depth_mm`]).
//!
//! The writers ([`mod@write`]) take the same structs and write files these readers read back to
//! the same values, in bop_toolkit's JSON layout; [`gt_info`] computes a `scene_gt_info.json`
//! entry from masks as bop_toolkit's `calc_gt_info.py` does.
//!
//! ```no_run
//! use bop_data::{BopDataset, read_scene_gt, read_ply, read_models_info};
//!
//! let data = BopDataset::open("lmo")?;
//! let info = read_models_info(&data.models_eval_info_path())?;
//! let scene = data.scene("test", 2);
//! let gt = read_scene_gt(&scene.scene_gt_path())?;
//! for pose in &gt[&3] {
//!     let mesh = read_ply(&data.model_eval_path(pose.obj_id))?;
//!     let diameter_mm = info[&pose.obj_id].diameter_mm;
//!     assert!(!mesh.vertices_mm.is_empty() && diameter_mm > 0.0);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![deny(missing_docs)]

pub mod camera;
pub mod dataset;
pub mod error;
pub mod files;
pub mod frames;
pub mod images;
mod json;
pub mod models_info;
pub mod ply;
pub mod results;
pub mod scene;
pub mod targets;
pub mod write;

pub use self::frames::{BOP_LAYOUT_MARKS, BopFrames, MM_PER_M, looks_like_bop};
pub use camera::{DatasetCamera, parse_camera, read_camera};
pub use dataset::{BopDataset, BopScene, model_file_name};
pub use error::{Error, Result};
pub use images::{DepthImage, read_depth_mm, read_mask};
pub use models_info::{ContinuousSymmetry, ModelInfo, parse_models_info, read_models_info};
pub use ply::{PlyMesh, parse_ply, read_ply};
pub use results::{
    BOP19_HEADER, ResultRow, TIME_TOLERANCE_S, check_results_against, parse_results_csv,
    read_results_csv,
};
pub use scene::{
    GtInfo, GtPose, SceneCamera, parse_scene_camera, parse_scene_gt, parse_scene_gt_info,
    read_scene_camera, read_scene_gt, read_scene_gt_info,
};
pub use targets::{Target, parse_targets, read_targets};
pub use write::{
    gt_info, write_camera, write_depth, write_mask, write_models_info, write_ply,
    write_scene_camera, write_scene_gt, write_scene_gt_info, write_targets,
};
