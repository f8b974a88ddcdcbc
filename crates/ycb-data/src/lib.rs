//! The YCB-Video dataset on disk: MAT v5 meta files, PNG frames, image sets, point models,
//! training targets and a prefetching batch loader.
//!
//! This is the only crate that knows the dataset's layout (Xiang et al., PoseCNN, RSS 2018);
//! it returns plain structs and never tensors.
//! The layout itself is described in `docs/ycb-video-format.md`.

pub mod augment;
pub mod camera;
pub mod classes;
pub mod dataset;
pub mod error;
pub mod files;
pub mod loader;
pub mod mat;
pub mod meta;
pub mod resize;
pub mod targets;

pub use camera::Intrinsics;
pub use classes::{CLASS_NAMES, ClassId, EXTENTS_M, NUM_CLASSES, NUM_OBJECTS, SYMMETRIC_CLASSES};
pub use dataset::{BoxAnnotation, Dataset, Frame, FrameId, FrameOptions, ObjectModel};
pub use error::{Error, Result};
pub use loader::{BadFramePolicy, Batch, BatchSampler, Loader, LoaderConfig, Sample};
pub use meta::{FrameMeta, Vertmap};
pub use resize::downsample_frame;
pub use targets::{ObjectTarget, TrainingTargets, build_targets};
