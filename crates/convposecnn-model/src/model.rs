//! The whole network: backbone plus the three heads, and PoseCNN's input normalisation.

use crate::backbone::{BackboneFeatures, VGG16_CONVS, Vgg16Features, scaled_channels};
use crate::config::{INPUT_MULTIPLE, ModelConfig};
use crate::heads::{QuaternionHead, SeededDropout, SegmentationHead, VertexHead};
use candle_core::{DType, Result, Tensor, bail};
use candle_nn::VarBuilder;

/// PoseCNN's `PIXEL_MEANS`, in BGR order (config.py), subtracted from 0..255 pixel values.
pub const PIXEL_MEANS_BGR: [f32; 3] = [102.9801, 115.9465, 122.7717];

/// Pixel values and means are divided by this ([`normalise_rgb_u8`]).
pub const PIXEL_SCALE: f32 = 255.0;

/// Everything the network predicts for a batch.
#[derive(Debug, Clone)]
pub struct ModelOutput {
    /// `[B, num_classes, H, W]` class scores after PoseCNN's ReLU (feed them to log-softmax).
    pub seg_logits: Tensor,
    /// `[B, 3·num_classes, H, W]`; channel `3c + k` is nx, ny, ln z (metres) of class c.
    pub vertex: Tensor,
    /// `[B, 4·num_classes, H, W]`; channel `4c + k` is w, x, y, z of class c, raw and un-normalised.
    pub quaternion: Tensor,
}

/// ConvPoseCNN: VGG16 features, segmentation, vertex and dense quaternion heads.
#[derive(Debug)]
pub struct ConvPoseCnn {
    backbone: Vgg16Features,
    segmentation: SegmentationHead,
    vertex: VertexHead,
    quaternion: QuaternionHead,
    dropout: SeededDropout,
    config: ModelConfig,
}

impl ConvPoseCnn {
    /// Builds every layer under `vb` (backbone `features.N.*`, heads by PoseCNN-PyTorch names).
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let backbone = Vgg16Features::new(cfg, vb.clone())?;
        let last = VGG16_CONVS[VGG16_CONVS.len() - 1];
        let (_, feature_channels) = scaled_channels(&last, cfg);
        Ok(Self {
            backbone,
            segmentation: SegmentationHead::new(cfg, feature_channels, &vb)?,
            vertex: VertexHead::new(cfg, feature_channels, &vb)?,
            quaternion: QuaternionHead::new(cfg, feature_channels, &vb)?,
            dropout: SeededDropout::new(cfg.dropout_keep, cfg.dropout_seed),
            config: cfg.clone(),
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The dropout mask generator (its counter can be saved and restored with a run).
    pub fn dropout(&self) -> &SeededDropout {
        &self.dropout
    }

    /// `images` `[B, 3, H, W]` f32, normalised by [`normalise_rgb_u8`]; H and W multiples of 16.
    /// `train` enables dropout.
    pub fn forward_t(&self, images: &Tensor, train: bool) -> Result<ModelOutput> {
        let (_, c, h, w) = images.dims4()?;
        if c != 3
            || !h.is_multiple_of(INPUT_MULTIPLE)
            || !w.is_multiple_of(INPUT_MULTIPLE)
            || h == 0
            || w == 0
        {
            bail!(
                "ConvPoseCnn: images must be [B, 3, H, W] with H and W non-zero multiples of \
                 {INPUT_MULTIPLE}, got {:?}",
                images.shape()
            )
        }
        let features: BackboneFeatures = self.backbone.forward(images)?;
        Ok(ModelOutput {
            seg_logits: self
                .segmentation
                .forward_t(&features, &self.dropout, train)?,
            vertex: self.vertex.forward_t(&features, &self.dropout, train)?,
            quaternion: self.quaternion.forward_t(&features, &self.dropout, train)?,
        })
    }
}

/// PoseCNN-PyTorch's input normalisation for RGB images: BGR order, divided by 255, minus
/// [`PIXEL_MEANS_BGR`]` / 255`, with no division by a standard deviation.
///
/// `rgb` `[B, 3, H, W]`, u8 or float in 0..255, RGB order; returns f32 `[B, 3, H, W]` of roughly
/// unit scale. PoseCNN-TF fed the unscaled 0..255 values minus the means instead; with
/// He-initialised weights those make every activation ~100× larger, and from-scratch training
/// diverges at learning rates that the unit-scale inputs train with. Unit-scale inputs are also
/// the range torchvision's ImageNet VGG16 weights expect.
pub fn normalise_rgb_u8(rgb: &Tensor) -> Result<Tensor> {
    let (_, c, _, _) = rgb.dims4()?;
    if c != 3 {
        bail!(
            "normalise_rgb_u8: expected 3 channels, got {:?}",
            rgb.shape()
        )
    }
    let device = rgb.device();
    let bgr_order = Tensor::new(&[2u32, 1, 0], device)?;
    let bgr = rgb.to_dtype(DType::F32)?.index_select(&bgr_order, 1)?;
    let means = Tensor::new(&PIXEL_MEANS_BGR, device)?.reshape((1, 3, 1, 1))?;
    bgr.broadcast_sub(&means)? / f64::from(PIXEL_SCALE)
}
