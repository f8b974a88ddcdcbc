//! The vertex head: per class, the unit direction to the object centre and its log depth.

use super::{Activation, BranchSpec, DenseBranch, SeededDropout};
use crate::backbone::BackboneFeatures;
use crate::config::ModelConfig;
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// `conv4_vertex_embed`, `conv5_vertex_embed` and `conv_vertex_score`, all 1×1 and linear.
#[derive(Debug, Clone)]
pub struct VertexHead {
    branch: DenseBranch,
}

impl VertexHead {
    /// Builds the head; `in_channels` is the backbone's conv4_3/conv5_3 width.
    pub fn new(cfg: &ModelConfig, in_channels: usize, vb: &VarBuilder) -> Result<Self> {
        let spec = BranchSpec {
            conv4_name: "conv4_vertex_embed",
            conv5_name: "conv5_vertex_embed",
            score_name: "conv_vertex_score",
            in_channels,
            units: cfg.vertex_units,
            out_channels: cfg.vertex_channels(),
            kernel: 1,
            embed_activation: Activation::Linear,
            score_activation: Activation::Linear,
        };
        Ok(Self {
            branch: DenseBranch::new(spec, vb)?,
        })
    }

    /// `[B, 3·num_classes, H, W]`; channel `3c + k` is component k of (nx, ny, ln z) of class c.
    pub fn forward_t(
        &self,
        f: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
    ) -> Result<Tensor> {
        self.branch.forward_t(f, dropout, train)
    }

    /// [`Self::forward_t`] at each pixel's own class in `label` `[B, H, W]`: `[B, 3, H, W]`, the
    /// (nx, ny, ln z) of that class.
    pub fn forward_of_label(
        &self,
        f: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
        label: &Tensor,
    ) -> Result<Tensor> {
        self.branch.forward_of_label(f, dropout, train, label, 3)
    }
}
