//! The format-neutral types every dataset reader produces and every command consumes: the
//! [`Frame`] and its [`FrameId`], the open dataset's [`ObjectSet`], the [`FrameSource`] interface
//! a reader implements, the training targets, augmentation and the prefetching batch [`Loader`]
//! over any source, and the bounded and atomic file helpers the readers share.
//!
//! It knows no dataset layout: YCB-Video's reader (`ycb-data`) and BOP's (`bop-data`) sit above
//! it side by side, and each converts its own files into these plain structs, in metres. It
//! never sees a tensor.

pub mod augment;
pub mod camera;
pub mod error;
pub mod files;
pub mod frame;
pub mod loader;
pub mod meta;
pub mod objects;
pub mod resize;
pub mod source;
pub mod targets;

pub use camera::Intrinsics;
pub use error::{Error, Result};
pub use frame::{BoxAnnotation, Frame, FrameId, FrameOptions, ObjectModel, SplitName};
pub use loader::{
    BadFramePolicy, Batch, BatchSampler, Loader, LoaderConfig, Sample, held_out_frames,
};
pub use meta::FrameMeta;
pub use objects::{ClassId, MAX_OBJECTS, ObjectInfo, ObjectSet};
pub use resize::downsample_frame;
pub use source::FrameSource;
pub use targets::{ObjectTarget, TrainingTargets, build_targets};
