//! Network hyper-parameters and the named presets.

use crate::error::Error;
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// The network size, the named configuration a [`ModelConfig`] was built from.
///
/// Spelt `small` and `full` wherever a person reads or writes it: [`Display`](std::fmt::Display),
/// [`FromStr`], serde (so a run's `run.json` stores `"small"` or `"full"`) and error messages.
/// Checkpoints keep the spellings they were first written with: the metadata's `preset` is
/// `small` or `ycb_video`, and [`ModelConfig::preset`] in their `config` JSON is `"Small"` or
/// `"YcbVideo"` (see [`crate::checkpoint`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// A quarter of the channels and no dropout, for CPU training ([`ModelConfig::small`]).
    Small,
    /// The paper's ConvPoseCNN: VGG16 widths, 64/128 head units ([`ModelConfig::full`]).
    Full,
}

impl Preset {
    /// The user-facing name, `small` or `full`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Small => "small",
            Preset::Full => "full",
        }
    }

    /// File format: the checkpoint metadata's `preset` value. The full network is stored as
    /// `ycb_video`, its name when checkpoints were first written, so that a checkpoint stays
    /// byte-identical across the rename; nothing reads it back.
    pub(crate) fn checkpoint_tag(self) -> &'static str {
        match self {
            Preset::Small => "small",
            Preset::Full => "ycb_video",
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "small" => Ok(Preset::Small),
            "full" => Ok(Preset::Full),
            _ => Err(Error::InvalidPreset {
                value: s.to_string(),
            }),
        }
    }
}

/// File format: [`ModelConfig::preset`] inside a checkpoint's `config` JSON keeps serde's
/// spelling of the enum in which checkpoints were first written (`"YcbVideo"`, `"Small"`), so
/// that old checkpoints load and new ones are byte-identical; [`Preset`]'s own serde spelling
/// is `full`/`small`.
mod checkpoint_config_tag {
    use super::Preset;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// The stored variants, named and ordered as `Preset`'s were.
    #[derive(Serialize, Deserialize)]
    #[serde(rename = "Preset")]
    enum Stored {
        YcbVideo,
        Small,
    }

    pub(super) fn serialize<S: Serializer>(
        preset: &Preset,
        serializer: S,
    ) -> Result<S::Ok, S::Error> {
        match preset {
            Preset::Full => Stored::YcbVideo,
            Preset::Small => Stored::Small,
        }
        .serialize(serializer)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(
        deserializer: D,
    ) -> Result<Preset, D::Error> {
        Ok(match Stored::deserialize(deserializer)? {
            Stored::YcbVideo => Preset::Full,
            Stored::Small => Preset::Small,
        })
    }
}

/// How RGB pixel values in 0..255 become the network's input ([`crate::normalise_rgb`]).
///
/// Part of [`ModelConfig`] and so of every checkpoint, because weights are only right for the
/// normalisation they were trained with; checkpoints written before the field existed read as
/// [`InputNormalisation::PoseCnn`], which was then the only one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum InputNormalisation {
    /// PoseCNN-PyTorch: BGR order, `x/255 − PIXEL_MEANS/255`, no division by a standard deviation
    /// (ycb_video.py:82, 455-459; `PIXEL_MEANS` from config.py:242; `posecnn-facts.md` §1.5). The
    /// presets use it: the small network trains from random weights.
    PoseCnn,
    /// torchvision's ImageNet preprocessing, which its VGG16 weights were trained with: RGB order,
    /// `(x/255 − μ)/σ` with μ = (0.485, 0.456, 0.406) and σ = (0.229, 0.224, 0.225)
    /// (`transforms.ToTensor` then `transforms.Normalize`; the values are those of
    /// `VGG16_Weights.IMAGENET1K_V1.transforms`, torchvision's `transforms/_presets.py`
    /// `ImageClassification`). Chosen when torchvision VGG16 weights are loaded.
    Torchvision,
}

impl InputNormalisation {
    /// Every normalisation, in declaration order.
    pub const ALL: [InputNormalisation; 2] =
        [InputNormalisation::PoseCnn, InputNormalisation::Torchvision];

    /// The name used in logs and error messages.
    pub fn name(self) -> &'static str {
        match self {
            InputNormalisation::PoseCnn => "posecnn",
            InputNormalisation::Torchvision => "torchvision",
        }
    }

    /// The normalisation of a checkpoint whose configuration has no `input_normalisation`: those
    /// were all written while [`InputNormalisation::PoseCnn`] was the only one.
    pub fn before_the_field() -> Self {
        InputNormalisation::PoseCnn
    }
}

/// Which rotation branch the network has: ConvPoseCNN's dense quaternions or PoseCNN's RoI head.
///
/// Part of [`ModelConfig`] and so of every checkpoint; spelt `convposecnn` and `posecnn`. A
/// ConvPoseCNN configuration does not write the field, so its checkpoints stay byte-identical
/// to those written before PoseCNN existed here, and those read back as ConvPoseCNN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Architecture {
    /// ConvPoseCNN (Capellen et al. 2020): one quaternion per class per pixel.
    #[default]
    ConvPoseCnn,
    /// PoseCNN (Xiang et al. 2018): RoI max-pooling on conv4_3 and conv5_3, fc6, fc7 and a
    /// quaternion per class per RoI (`posecnn-facts.md` §1.4; linear, as PoseCNN-PyTorch, see `heads::RoiQuaternionHead`).
    PoseCnn,
}

impl Architecture {
    /// The user-facing name, `convposecnn` or `posecnn`.
    pub fn name(self) -> &'static str {
        match self {
            Architecture::ConvPoseCnn => "convposecnn",
            Architecture::PoseCnn => "posecnn",
        }
    }

    fn is_convposecnn(&self) -> bool {
        *self == Architecture::ConvPoseCnn
    }
}

impl std::fmt::Display for Architecture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Architecture {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "convposecnn" => Ok(Architecture::ConvPoseCnn),
            "posecnn" => Ok(Architecture::PoseCnn),
            _ => Err(Error::InvalidArchitecture {
                value: s.to_string(),
            }),
        }
    }
}

/// The activation of the segmentation branch's class scores before the softmax.
///
/// PoseCNN puts a ReLU there, in TF (`vgg16_convs.py:140-141`: `relu` is not disabled) and in
/// PyTorch (`PoseCNN.py:85`); the presets keep it (`posecnn-facts.md` §1.2). `Linear` is this
/// project's departure for networks trained from random weights: a class whose scores fall
/// below zero at every pixel gets no gradient through the ReLU and is never predicted again,
/// which was measured on the real LM-O photographs (`docs/real-images.md`). Part of
/// [`ModelConfig`]; a ReLU configuration does not write the field, so its checkpoints stay
/// byte-identical to those written before the choice existed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SegmentationScore {
    /// PoseCNN's ReLU'd class scores.
    #[default]
    Relu,
    /// Linear class scores, which may be negative.
    Linear,
}

impl SegmentationScore {
    /// The user-facing name, `relu` or `linear`.
    pub fn name(self) -> &'static str {
        match self {
            SegmentationScore::Relu => "relu",
            SegmentationScore::Linear => "linear",
        }
    }

    /// Whether this is PoseCNN's ReLU (what checkpoints leave unwritten).
    pub fn is_relu(&self) -> bool {
        *self == SegmentationScore::Relu
    }
}

impl std::fmt::Display for SegmentationScore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SegmentationScore {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "relu" => Ok(SegmentationScore::Relu),
            "linear" => Ok(SegmentationScore::Linear),
            _ => Err(Error::InvalidSegmentationScore {
                value: s.to_string(),
            }),
        }
    }
}

/// Width of PoseCNN's fc6 and fc7 in the full network (TF vgg16_convs.py:175-200; VGG16's
/// classifier widths, so that its ImageNet fc6/fc7 weights fit).
pub const POSECNN_FC_UNITS: usize = 4096;

/// Width of fc6 and fc7 in the small preset: the pooled input is a quarter as wide (7·7·128),
/// and 512 units keep the head at about 3.5 M parameters against the full head's 120 M, so that
/// it trains on the CPU. Not PoseCNN's: a CPU-sized choice.
pub const SMALL_POSECNN_FC_UNITS: usize = 512;

/// PoseCNN's RoI pooling output size, 7×7 (`pool5`, `pool4`; `posecnn-facts.md` §1.4).
pub const ROI_POOLED: (usize, usize) = (7, 7);

/// The spatial size of an input image must be a multiple of this (four 2×2 poolings).
pub const INPUT_MULTIPLE: usize = 16;

/// Every width of the network; build one with a preset and adjust fields if needed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The preset these values started from; serialised as `"YcbVideo"` or `"Small"`, the
    /// checkpoint format's spelling.
    #[serde(with = "checkpoint_config_tag")]
    pub preset: Preset,
    /// Number of classes including background (YCB-Video: 21 objects + background = 22).
    pub num_classes: usize,
    /// Every VGG16 width is divided by this (1 = torchvision's VGG16, 4 = the small preset).
    pub backbone_width_divisor: usize,
    /// Embedding width of the segmentation branch (PoseCNN `TRAIN.NUM_UNITS` = 64).
    pub seg_units: usize,
    /// Embedding width of the vertex branch (PoseCNN: 2·NUM_UNITS = 128).
    pub vertex_units: usize,
    /// Embedding width of the dense quaternion branch; the paper gives it the segmentation
    /// branch's parameters with 3×3 filters, so the preset uses the segmentation width.
    pub quat_units: usize,
    /// Dropout keep probability after the stride-8 sum in training (PoseCNN: 0.5).
    pub dropout_keep: f32,
    /// Seed of the dropout masks, so that training is reproducible.
    pub dropout_seed: u64,
    /// How images are normalised before the backbone; the presets use
    /// [`InputNormalisation::PoseCnn`], and loading torchvision VGG16 weights switches to
    /// [`InputNormalisation::Torchvision`] (see `ConvPoseCnn::set_input_normalisation`).
    #[serde(default = "InputNormalisation::before_the_field")]
    pub input_normalisation: InputNormalisation,
    /// The rotation branch ([`Architecture`]); absent from ConvPoseCNN checkpoints.
    #[serde(default, skip_serializing_if = "Architecture::is_convposecnn")]
    pub architecture: Architecture,
    /// Width of PoseCNN's fc6 and fc7 ([`POSECNN_FC_UNITS`], [`SMALL_POSECNN_FC_UNITS`]);
    /// `None` for ConvPoseCNN.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roi_fc_units: Option<usize>,
    /// The activation of the segmentation scores ([`SegmentationScore`]); absent when ReLU.
    #[serde(default, skip_serializing_if = "SegmentationScore::is_relu")]
    pub seg_score: SegmentationScore,
}

impl ModelConfig {
    /// The configuration of `preset`: [`ModelConfig::small`] or [`ModelConfig::full`].
    pub fn for_preset(preset: Preset) -> Self {
        match preset {
            Preset::Small => Self::small(),
            Preset::Full => Self::full(),
        }
    }

    /// The paper's network: torchvision VGG16 widths, 64/128/64 head units, 22 classes.
    pub fn full() -> Self {
        Self {
            preset: Preset::Full,
            num_classes: 22,
            backbone_width_divisor: 1,
            seg_units: 64,
            vertex_units: 128,
            quat_units: 64,
            dropout_keep: 0.5,
            dropout_seed: 0x5eed,
            input_normalisation: InputNormalisation::PoseCnn,
            architecture: Architecture::ConvPoseCnn,
            roi_fc_units: None,
            seg_score: SegmentationScore::Relu,
        }
    }

    /// The configuration of `preset` with `architecture`'s rotation branch; PoseCNN's fc widths
    /// are [`POSECNN_FC_UNITS`] (full) or [`SMALL_POSECNN_FC_UNITS`] (small).
    pub fn for_architecture(preset: Preset, architecture: Architecture) -> Self {
        let base = Self::for_preset(preset);
        match architecture {
            Architecture::ConvPoseCnn => base,
            Architecture::PoseCnn => Self {
                architecture,
                roi_fc_units: Some(match preset {
                    Preset::Small => SMALL_POSECNN_FC_UNITS,
                    Preset::Full => POSECNN_FC_UNITS,
                }),
                ..base
            },
        }
    }

    /// A quarter of every width, for CPU training at reduced resolution (e.g. 256×192), and no
    /// dropout: the small network starts from random weights, and halving its 16-channel
    /// embeddings kept it from segmenting within CPU-sized runs.
    pub fn small() -> Self {
        Self {
            preset: Preset::Small,
            backbone_width_divisor: 4,
            seg_units: 16,
            vertex_units: 32,
            quat_units: 16,
            dropout_keep: 1.0,
            ..Self::full()
        }
    }

    /// Output channels of the vertex branch: (nx, ny, ln z) per class.
    pub fn vertex_channels(&self) -> usize {
        3 * self.num_classes
    }

    /// Output channels of the quaternion branch: (w, x, y, z) per class.
    pub fn quaternion_channels(&self) -> usize {
        4 * self.num_classes
    }
}
