//! The frame a reader loads and the names it goes by: [`Frame`], [`FrameId`], [`SplitName`],
//! [`BoxAnnotation`], [`ObjectModel`] and [`FrameOptions`].

use std::fmt;
use std::str::FromStr;

use image::RgbImage;
use nalgebra::Point3;

use crate::error::{Error, Result};
use crate::meta::FrameMeta;
use crate::objects::ClassId;

/// One frame of a dataset, named as its layout names it: a YCB-Video video frame, a YCB-Video
/// synthetic frame or a BOP image. Only the readers turn an id into file paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum FrameId {
    /// `data/VVVV/FFFFFF`.
    Video {
        /// Video number (0..=91 in the real dataset).
        video: u32,
        /// Frame number within the video (from 1 in the real dataset).
        frame: u32,
    },
    /// `data_syn/NNNNNN`.
    Synthetic {
        /// Image number (0..=79999 in the real dataset).
        index: u32,
    },
    /// A BOP image: `SPLIT/SCENE/rgb/IMAGE.png` (`test/000002/rgb/000003.png`).
    Bop {
        /// The split folder (`test`, `train_pbr`, …).
        split: SplitName,
        /// The scene folder's number.
        scene: u32,
        /// The image id within the scene.
        image: u32,
    },
}

/// A BOP split folder's name (`test`, `train_pbr`, `test_primesense`), kept inline so that a
/// [`FrameId`] stays `Copy`: 1..=24 bytes of ASCII letters, digits, `_` and `-`.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SplitName {
    len: u8,
    bytes: [u8; SplitName::MAX_LEN],
}

impl SplitName {
    /// The longest name kept.
    pub const MAX_LEN: usize = 24;

    /// The name, or an error naming it when it is empty, too long or has other characters.
    pub fn new(name: &str) -> Result<Self> {
        let ok = !name.is_empty()
            && name.len() <= Self::MAX_LEN
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !ok {
            return Err(Error::Config {
                reason: format!(
                    "split name `{name}`: expected 1..={} ASCII letters, digits, `_` or `-`",
                    Self::MAX_LEN
                ),
            });
        }
        let mut bytes = [0u8; Self::MAX_LEN];
        bytes[..name.len()].copy_from_slice(name.as_bytes());
        Ok(Self {
            len: name.len() as u8,
            bytes,
        })
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Built from a checked ASCII `&str`, so the bytes are valid UTF-8.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl fmt::Debug for SplitName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for SplitName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FrameId {
    /// Whether the frame comes from `data_syn/`.
    pub fn is_synthetic(&self) -> bool {
        matches!(self, FrameId::Synthetic { .. })
    }
}

impl fmt::Display for FrameId {
    /// `VVVV/FFFFFF` as in the image sets, or `data_syn/NNNNNN`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameId::Video { video, frame } => write!(f, "{video:04}/{frame:06}"),
            FrameId::Synthetic { index } => write!(f, "data_syn/{index:06}"),
            FrameId::Bop {
                split,
                scene,
                image,
            } => write!(f, "{split}/{scene:06}/{image:06}"),
        }
    }
}

impl FromStr for FrameId {
    type Err = Error;

    /// Accepts `VVVV/FFFFFF`, `data/VVVV/FFFFFF`, `data_syn/NNNNNN` and BOP's
    /// `SPLIT/SCENE/IMAGE` (`test/000002/000003`).
    fn from_str(text: &str) -> Result<Self> {
        let bad = || Error::FrameId {
            text: text.to_string(),
        };
        let number = |s: &str| -> Result<u32> {
            if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
                return Err(bad());
            }
            s.parse().map_err(|_| bad())
        };
        let parts: Vec<&str> = text.trim().split('/').collect();
        match parts.as_slice() {
            ["data_syn", index] => Ok(FrameId::Synthetic {
                index: number(index)?,
            }),
            ["data", video, frame] | [video, frame] => Ok(FrameId::Video {
                video: number(video)?,
                frame: number(frame)?,
            }),
            // YCB-Video's folder names are never BOP splits.
            [split, scene, image] if !matches!(*split, "data" | "data_syn") => Ok(FrameId::Bop {
                split: SplitName::new(split).map_err(|_| bad())?,
                scene: number(scene)?,
                image: number(image)?,
            }),
            _ => Err(bad()),
        }
    }
}

/// One object's annotated box (YCB-Video: a `-box.txt` line): the class and its box
/// `[x1, y1, x2, y2]` in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxAnnotation {
    /// The object class.
    pub class_id: ClassId,
    /// `[x1, y1, x2, y2]` in pixels.
    pub box_px: [f32; 4],
}

/// A loaded frame: plain owned data.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Which frame.
    pub id: FrameId,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Colour, 8-bit RGB, row-major.
    pub color: RgbImage,
    /// The colour image's alpha plane when it has one (YCB-Video's `data_syn/`: 0 =
    /// background), H·W row-major.
    pub alpha: Option<Vec<u8>>,
    /// Depth in metres (0 = no reading), H·W row-major.
    pub depth_m: Vec<f32>,
    /// Class id per pixel (0 = background, each below the dataset's class count, checked),
    /// H·W row-major.
    pub label: Vec<u8>,
    /// Which annotated instance each pixel shows, where the dataset says (BOP's `mask_visib`):
    /// 0 = none, k = `meta`'s object k−1; H·W row-major. `None` for YCB-Video, whose label map
    /// names classes only (each class appears once per frame there).
    pub instance: Option<Vec<u8>>,
    /// The annotations every format has: classes, poses, centres and the camera matrix.
    pub meta: FrameMeta,
    /// The annotated boxes, where the dataset has them (YCB-Video's `-box.txt`; empty
    /// elsewhere).
    pub boxes: Vec<BoxAnnotation>,
}

impl Frame {
    /// Per pixel, whether it shows the background: alpha 0 where there is alpha, else label 0.
    pub fn background_mask(&self) -> Vec<bool> {
        match &self.alpha {
            Some(alpha) => alpha.iter().map(|a| *a == 0).collect(),
            None => self.label.iter().map(|l| *l == 0).collect(),
        }
    }
}

/// An object's point model, in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectModel {
    /// The object class.
    pub class_id: ClassId,
    /// The object's name (YCB-Video's folder name `002_master_chef_can`, BOP's `obj_000005`).
    pub name: String,
    /// Model-frame points in metres.
    pub points: Vec<Point3<f32>>,
    /// 2·max|coordinate| per axis, in metres (the dataset's `extents.txt` convention).
    pub extents_m: [f32; 3],
}

/// What [`FrameSource::frame_with`](crate::FrameSource::frame_with) loads and checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameOptions {
    /// Decode and check every annotation the files hold, also those no frame carries (YCB-Video's
    /// `vertmap`, about 3.7 MB a frame); when false they are skipped undecoded.
    pub all_annotations: bool,
    /// Fail when the label image shows a class that `cls_indexes` does not list.
    pub check_label_classes: bool,
}

impl FrameOptions {
    /// Everything, checked.
    pub fn full() -> Self {
        Self {
            all_annotations: true,
            check_label_classes: true,
        }
    }

    /// What training needs (no `vertmap`), checked.
    pub fn for_training() -> Self {
        Self {
            all_annotations: false,
            check_label_classes: true,
        }
    }
}
