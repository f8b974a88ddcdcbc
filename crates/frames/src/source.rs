//! `FrameSource`: what every dataset reader offers the pipeline, whatever its file layout.
//!
//! YCB-Video's reader (`ycb_data::Dataset`) and the BOP reader (`bop_data::BopFrames`) both
//! implement it, so training, evaluation and inference above the readers are format-blind:
//! they see [`Frame`]s in metres, [`ObjectModel`]s in metres and the [`ObjectSet`].

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::frame::{Frame, FrameId, FrameOptions, ObjectModel};
use crate::objects::ObjectSet;

/// A dataset the pipeline can train on, evaluate on and take objects from.
pub trait FrameSource: Send + Sync + std::fmt::Debug {
    /// The dataset's root folder.
    fn root(&self) -> &Path;

    /// The dataset's objects, in network class order.
    fn objects(&self) -> &ObjectSet;

    /// The frames of a named split: a YCB-Video image set (`train`, `keyframe`), or a BOP split
    /// folder (`train_pbr`, `test`), all of whose images are listed.
    fn image_set(&self, name: &str) -> Result<Vec<FrameId>>;

    /// The frames an evaluation of `split` scores: YCB-Video's image set, or for BOP the images
    /// of the BOP19 targets (`targets`, else the dataset's `test_targets_bop19.json`, else every
    /// image of the split).
    fn evaluation_frames(&self, split: &str, targets: Option<&Path>) -> Result<Vec<FrameId>>;

    /// Rendered frames with an alpha plane, composited onto backgrounds in training
    /// (YCB-Video's `data_syn/`); empty where the dataset has none.
    fn synthetic_frames(&self) -> Result<Vec<FrameId>>;

    /// Loads one frame, checked.
    fn frame_with(&self, id: &FrameId, options: &FrameOptions) -> Result<Frame>;

    /// The point models of every object, in class order, in metres.
    fn models(&self) -> Result<Vec<ObjectModel>>;

    /// The BOP19 targets file an evaluation of `split` follows, when the dataset is in the BOP
    /// format and has one (or `targets` names one); `None` for YCB-Video.
    fn bop_targets(&self, split: &str, targets: Option<&Path>) -> Option<PathBuf>;
}
