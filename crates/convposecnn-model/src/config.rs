//! Network hyper-parameters and the named presets.

use serde::{Deserialize, Serialize};

/// The named configuration a [`ModelConfig`] was built from; recorded in checkpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Preset {
    /// The paper's widths ([`ModelConfig::ycb_video`]).
    YcbVideo,
    /// A quarter of the channels ([`ModelConfig::small`]).
    Small,
}

impl Preset {
    /// The name used in checkpoint metadata and error messages.
    pub fn name(self) -> &'static str {
        match self {
            Preset::YcbVideo => "ycb_video",
            Preset::Small => "small",
        }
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

/// The spatial size of an input image must be a multiple of this (four 2×2 poolings).
pub const INPUT_MULTIPLE: usize = 16;

/// Every width of the network; build one with a preset and adjust fields if needed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The preset these values started from.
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
}

impl ModelConfig {
    /// The paper's network: torchvision VGG16 widths, 64/128/64 head units, 22 classes.
    pub fn ycb_video() -> Self {
        Self {
            preset: Preset::YcbVideo,
            num_classes: 22,
            backbone_width_divisor: 1,
            seg_units: 64,
            vertex_units: 128,
            quat_units: 64,
            dropout_keep: 0.5,
            dropout_seed: 0x5eed,
            input_normalisation: InputNormalisation::PoseCnn,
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
            ..Self::ycb_video()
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
