//! The semantic segmentation head: 22 class scores per pixel, ReLU'd as PoseCNN's unless the
//! configuration asks for linear ones ([`SegmentationScore`]).

use super::{Activation, BranchSpec, DenseBranch, SeededDropout};
use crate::backbone::BackboneFeatures;
use crate::config::{ModelConfig, SegmentationScore};
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// `conv4_embed`, `conv5_embed` (1×1, ReLU) and `conv_score` (1×1, ReLU as PoseCNN, or linear).
#[derive(Debug, Clone)]
pub struct SegmentationHead {
    branch: DenseBranch,
}

impl SegmentationHead {
    /// Builds the head; `in_channels` is the backbone's conv4_3/conv5_3 width.
    pub fn new(cfg: &ModelConfig, in_channels: usize, vb: &VarBuilder) -> Result<Self> {
        let spec = BranchSpec {
            conv4_name: "conv4_embed",
            conv5_name: "conv5_embed",
            score_name: "conv_score",
            in_channels,
            units: cfg.seg_units,
            out_channels: cfg.num_classes,
            kernel: 1,
            embed_activation: Activation::Relu,
            score_activation: match cfg.seg_score {
                SegmentationScore::Relu => Activation::Relu,
                SegmentationScore::Linear => Activation::Linear,
            },
        };
        Ok(Self {
            branch: DenseBranch::new(spec, vb)?,
        })
    }

    /// `[B, num_classes, H, W]` class scores (after the ReLU, if any).
    pub fn forward_t(
        &self,
        f: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
    ) -> Result<Tensor> {
        self.branch.forward_t(f, dropout, train)
    }
}
