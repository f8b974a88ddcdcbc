//! The VGG16 backbone, conv1_1 … conv5_3, with torchvision's `features.N` weight names.
//!
//! | torchvision | VGG16   | torchvision | VGG16   | torchvision | VGG16   |
//! |-------------|---------|-------------|---------|-------------|---------|
//! | features.0  | conv1_1 | features.10 | conv3_1 | features.19 | conv4_2 |
//! | features.2  | conv1_2 | features.12 | conv3_2 | features.21 | conv4_3 |
//! | features.5  | conv2_1 | features.14 | conv3_3 | features.24 | conv5_1 |
//! | features.7  | conv2_2 | features.17 | conv4_1 | features.26 | conv5_2 |
//! |             |         |             |         | features.28 | conv5_3 |
//!
//! Every conv is 3×3, stride 1, padding 1, followed by ReLU. A 2×2 max-pool (stride 2) follows
//! conv1_2, conv2_2, conv3_3 and conv4_3; there is no pool5, as in PoseCNN's `features[:30]`.

use crate::config::ModelConfig;
use crate::ops::Activation;
use crate::ops::conv::SameConv2d;
use crate::ops::pool::max_pool_2x2;
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// One VGG16 conv layer at full width: torchvision index, input and output channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VggConv {
    /// Index in torchvision's `vgg16().features`.
    pub index: usize,
    /// Input channels at full width.
    pub c_in: usize,
    /// Output channels at full width.
    pub c_out: usize,
}

const fn vgg(index: usize, c_in: usize, c_out: usize) -> VggConv {
    VggConv { index, c_in, c_out }
}

/// The 13 convolutions of VGG16, in order, at torchvision's widths.
pub const VGG16_CONVS: [VggConv; 13] = [
    vgg(0, 3, 64),
    vgg(2, 64, 64),
    vgg(5, 64, 128),
    vgg(7, 128, 128),
    vgg(10, 128, 256),
    vgg(12, 256, 256),
    vgg(14, 256, 256),
    vgg(17, 256, 512),
    vgg(19, 512, 512),
    vgg(21, 512, 512),
    vgg(24, 512, 512),
    vgg(26, 512, 512),
    vgg(28, 512, 512),
];

/// torchvision indices of the convs followed by a 2×2 max-pool.
const POOLED_AFTER: [usize; 4] = [2, 7, 14, 21];
/// conv4_3, the stride-8 tap.
const CONV4_3: usize = 21;

/// The variable prefix of a backbone conv, e.g. `features.21`.
pub fn backbone_prefix(index: usize) -> String {
    format!("features.{index}")
}

/// The (c_in, c_out) of a table entry for a config's width divisor; the RGB input stays 3.
pub fn scaled_channels(conv: &VggConv, cfg: &ModelConfig) -> (usize, usize) {
    let d = cfg.backbone_width_divisor.max(1);
    let c_in = if conv.index == 0 {
        conv.c_in
    } else {
        conv.c_in / d
    };
    (c_in, conv.c_out / d)
}

/// The backbone's outputs, both after their ReLU.
#[derive(Debug, Clone)]
pub struct BackboneFeatures {
    /// conv4_3 `[B, 512/d, H/8, W/8]`.
    pub conv4_3: Tensor,
    /// conv5_3 `[B, 512/d, H/16, W/16]`.
    pub conv5_3: Tensor,
}

/// VGG16 conv1_1 … conv5_3.
#[derive(Debug, Clone)]
pub struct Vgg16Features {
    convs: Vec<(VggConv, SameConv2d)>,
}

impl Vgg16Features {
    /// Builds all 13 convs under `vb` (which is the model root: names are `features.N.*`).
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let convs = VGG16_CONVS
            .iter()
            .map(|conv| {
                let (c_in, c_out) = scaled_channels(conv, cfg);
                let layer = SameConv2d::new(c_in, c_out, 3, vb.pp(backbone_prefix(conv.index)))?;
                Ok((*conv, layer))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { convs })
    }

    /// The activation after conv `features.{index}` and its ReLU, before the pool that may follow
    /// it, e.g. `index` 2 for conv1_2: torchvision's `features[:index + 2](images)`.
    ///
    /// `images` `[B, 3, H, W]`, normalised (any H and W; only the pools need even sizes); returns
    /// `[B, c_out/d, H/s, W/s]` with s the stride of that conv's block. Fails when `index` is not a
    /// conv of [`VGG16_CONVS`].
    pub fn forward_through(&self, images: &Tensor, index: usize) -> Result<Tensor> {
        if !self.convs.iter().any(|(conv, _)| conv.index == index) {
            candle_core::bail!("features.{index} is not a VGG16 convolution")
        }
        let mut xs = images.clone();
        for (conv, layer) in &self.convs {
            xs = layer.forward_act(&xs, Activation::Relu)?;
            if conv.index == index {
                break;
            }
            if POOLED_AFTER.contains(&conv.index) {
                xs = max_pool_2x2(&xs)?;
            }
        }
        Ok(xs)
    }

    /// `images` `[B, 3, H, W]`, normalised, with H and W multiples of 16.
    pub fn forward(&self, images: &Tensor) -> Result<BackboneFeatures> {
        let mut xs = images.clone();
        let mut conv4_3 = None;
        for (conv, layer) in &self.convs {
            xs = layer.forward_act(&xs, Activation::Relu)?;
            if conv.index == CONV4_3 {
                conv4_3 = Some(xs.clone());
            }
            if POOLED_AFTER.contains(&conv.index) {
                xs = max_pool_2x2(&xs)?;
            }
        }
        match conv4_3 {
            Some(conv4_3) => Ok(BackboneFeatures {
                conv4_3,
                conv5_3: xs,
            }),
            None => candle_core::bail!("backbone table has no conv4_3 (features.{CONV4_3})"),
        }
    }
}
