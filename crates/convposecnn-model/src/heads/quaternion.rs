//! The dense quaternion head of ConvPoseCNN: one raw (w, x, y, z) per class per pixel.

use super::{Activation, BranchSpec, DenseBranch, SeededDropout};
use crate::backbone::BackboneFeatures;
use crate::config::ModelConfig;
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// Filter size of every quaternion-branch conv ("filter size 3×3" in the paper's Method).
pub const QUAT_KERNEL: usize = 3;

/// `conv4_quat_embed`, `conv5_quat_embed` (3×3, ReLU, like the segmentation embeddings) and
/// `conv_quat_score` (3×3, linear: quaternions are regressed directly).
#[derive(Debug, Clone)]
pub struct QuaternionHead {
    branch: DenseBranch,
}

impl QuaternionHead {
    /// Builds the head; `in_channels` is the backbone's conv4_3/conv5_3 width.
    pub fn new(cfg: &ModelConfig, in_channels: usize, vb: &VarBuilder) -> Result<Self> {
        let spec = BranchSpec {
            conv4_name: "conv4_quat_embed",
            conv5_name: "conv5_quat_embed",
            score_name: "conv_quat_score",
            in_channels,
            units: cfg.quat_units,
            out_channels: cfg.quaternion_channels(),
            kernel: QUAT_KERNEL,
            embed_activation: Activation::Relu,
            score_activation: Activation::Linear,
        };
        Ok(Self {
            branch: DenseBranch::new(spec, vb)?,
        })
    }

    /// `[B, 4·num_classes, H, W]`; channel `4c + k` is component k of (w, x, y, z) of class c, un-normalised.
    pub fn forward_t(
        &self,
        f: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
    ) -> Result<Tensor> {
        self.branch.forward_t(f, dropout, train)
    }

    /// [`Self::forward_t`] at each pixel's own class in `label` `[B, H, W]`: `[B, 4, H, W]`, the
    /// (w, x, y, z) of that class.
    pub fn forward_of_label(
        &self,
        f: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
        label: &Tensor,
    ) -> Result<Tensor> {
        self.branch.forward_of_label(f, dropout, train, label, 4)
    }
}
