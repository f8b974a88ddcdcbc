//! YCB-Video's layout on disk (Xiang et al., PoseCNN, RSS 2018): MAT v5 meta files, PNG frames,
//! image sets and point models, read into the format-neutral types of the `frames` crate.
//!
//! This is the only crate that knows YCB-Video's layout; [`Dataset`] is its
//! [`FrameSource`](frames::FrameSource), beside the BOP reader (`bop-data`). It returns plain
//! structs and never tensors.
//! The layout itself is described in `docs/ycb-video-format.md`.

pub mod camera;
pub mod classes;
pub mod dataset;
pub mod error;
pub mod mat;
pub mod meta;

pub use camera::{YCB_FIRST_CAMERA, YCB_HEIGHT, YCB_WIDTH, ycb_first_camera};
pub use classes::{
    CLASS_NAMES, EXTENTS_M, NUM_CLASSES, NUM_OBJECTS, SYMMETRIC_CLASSES, class_extents_m,
    class_from_name, class_name, is_symmetric, object_class, object_classes, ycb_video_objects,
};
pub use dataset::{Dataset, YCB_LAYOUT_MARKS, frame_file, frame_stem, looks_like_ycb};
pub use error::{Error, Result};
pub use meta::{MetaFile, Vertmap};
