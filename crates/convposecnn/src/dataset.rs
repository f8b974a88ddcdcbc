//! Opening a dataset in any known layout as the readers' [`FrameSource`]; everything above this is
//! format-blind.

use std::path::Path;
use std::sync::Arc;

use frames::FrameSource;

use crate::error::{Error, Result};
use std::str::FromStr;

/// How a root folder in one format's layout is recognised.
struct Recognition {
    /// Its `--format` name.
    format: DatasetFormat,
    /// Whether a root folder has the layout's marks.
    looks_like: fn(&Path) -> bool,
    /// What `looks_like` looks for, for error messages.
    marks: &'static str,
    /// The dataset, in the messages of a folder with no layout (`a BOP dataset`).
    dataset: &'static str,
    /// The layout, in the messages of a folder with several (`the BOP layout`).
    layout: &'static str,
}

/// The one place where dataset formats are recognised, in the order messages name them: a new
/// format (a crate above `frames` implementing [`FrameSource`], with its [`DatasetFormat`] name,
/// which [`open_dataset`] must then open) is one more entry.
const FORMATS: [Recognition; 2] = [
    Recognition {
        format: DatasetFormat::Bop,
        looks_like: bop_data::looks_like_bop,
        marks: bop_data::BOP_LAYOUT_MARKS,
        dataset: "a BOP dataset",
        layout: "the BOP layout",
    },
    Recognition {
        format: DatasetFormat::Ycb,
        looks_like: ycb_data::looks_like_ycb,
        marks: ycb_data::YCB_LAYOUT_MARKS,
        dataset: "a YCB-Video dataset",
        layout: "YCB-Video's",
    },
];

/// Opens `root` as `format` says, or recognises its layout when `format` is `None`: the BOP
/// layout by a `models_info.json`, YCB-Video's by `data/`, `data_syn/` or `image_sets/`. A
/// folder with neither is refused, saying what was looked for.
pub fn open_dataset(root: &Path, format: Option<DatasetFormat>) -> Result<Arc<dyn FrameSource>> {
    let format = match format {
        Some(f) => f,
        None => detect_format(root)?,
    };
    Ok(match format {
        DatasetFormat::Ycb => Arc::new(ycb_data::Dataset::open(root)?),
        DatasetFormat::Bop => Arc::new(bop_data::BopFrames::open(root)?),
    })
}

/// The layout of the dataset at `root`.
pub fn detect_format(root: &Path) -> Result<DatasetFormat> {
    if !root.is_dir() {
        return Err(Error::Run {
            path: root.to_path_buf(),
            reason: "is not a folder; a dataset is a folder in the YCB-Video or the BOP layout"
                .to_string(),
        });
    }
    let found: Vec<&Recognition> = FORMATS.iter().filter(|r| (r.looks_like)(root)).collect();
    let list = |formats: &[&Recognition], part: fn(&Recognition) -> String, and: &str| {
        formats
            .iter()
            .map(|r| part(r))
            .collect::<Vec<_>>()
            .join(and)
    };
    match found.as_slice() {
        [one] => Ok(one.format),
        [] => Err(Error::Run {
            path: root.to_path_buf(),
            reason: format!(
                "is neither {}",
                list(
                    &FORMATS.iter().collect::<Vec<_>>(),
                    |r| format!("{} (no {})", r.dataset, r.marks),
                    " nor "
                )
            ),
        }),
        several => Err(Error::Run {
            path: root.to_path_buf(),
            reason: format!(
                "has both {}; say which with --format {}",
                list(several, |r| format!("{} ({})", r.layout, r.marks), " and "),
                list(several, |r| r.format.to_string(), "|")
            ),
        }),
    }
}

/// A dataset's file layout: YCB-Video's own (`data/`, `image_sets/`, `-meta.mat`) or the BOP
/// format (`camera.json`, `models/models_info.json`, scene folders of `scene_gt.json`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetFormat {
    /// YCB-Video's original layout.
    Ycb,
    /// The BOP layout (bop_toolkit's `docs/bop_datasets_format.md`).
    Bop,
}

impl FromStr for DatasetFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "ycb" => Ok(Self::Ycb),
            "bop" => Ok(Self::Bop),
            _ => Err(Error::invalid(
                "dataset format",
                s,
                "expected `ycb` or `bop`",
            )),
        }
    }
}

/// What a split is used for, to pick its default name in each layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitPurpose {
    /// The frames trained on.
    Train,
    /// The frames validated on during training.
    Validate,
    /// The frames evaluated.
    Test,
}

/// `--val-split held-out`: validate on the last tenth of the training split's videos or scenes
/// (a split of one video or scene: its last tenth of frames), which training then never draws.
pub const HELD_OUT_SPLIT: &str = "held-out";

/// The share of the training split's videos or scenes that [`HELD_OUT_SPLIT`] keeps back.
pub const HELD_OUT_SHARE: f64 = 0.1;

impl DatasetFormat {
    /// The split a command uses when none is given: YCB-Video's image sets `train` and
    /// `keyframe` (its test set), BOP's `train_pbr` and `test`; validation, in both, on
    /// [`HELD_OUT_SPLIT`]: frames held out of the training split, which no evaluation scores
    /// (YCB-Video's `val` set is every frame of the test videos whose keyframes `eval` scores).
    pub fn default_split(self, purpose: SplitPurpose) -> &'static str {
        match (self, purpose) {
            (Self::Ycb, SplitPurpose::Train) => "train",
            (Self::Ycb | Self::Bop, SplitPurpose::Validate) => HELD_OUT_SPLIT,
            (Self::Ycb, SplitPurpose::Test) => "keyframe",
            (Self::Bop, SplitPurpose::Train) => "train_pbr",
            (Self::Bop, SplitPurpose::Test) => "test",
        }
    }
}

impl std::fmt::Display for DatasetFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Ycb => "ycb",
            Self::Bop => "bop",
        })
    }
}
