//! The whole network: backbone plus the three heads (or PoseCNN's RoI head in place of the dense
//! quaternions), and its input normalisations.

use crate::backbone::{BackboneFeatures, VGG16_CONVS, Vgg16Features, scaled_channels};
use crate::config::{Architecture, INPUT_MULTIPLE, InputNormalisation, ModelConfig};
use crate::heads::{
    QuaternionHead, RoiQuaternionHead, SeededDropout, SegmentationHead, VertexHead,
};
use crate::ops::roi_pool::Roi;
use candle_core::{DType, Result, Tensor, bail};
use candle_nn::VarBuilder;
use std::sync::atomic::{AtomicUsize, Ordering};

/// PoseCNN's `PIXEL_MEANS`, in BGR order, subtracted from 0..255 pixel values (PoseCNN
/// config.py:242; `posecnn-facts.md` §1.5).
pub const PIXEL_MEANS_BGR: [f32; 3] = [102.9801, 115.9465, 122.7717];

/// Pixel values are divided by this: PoseCNN-PyTorch divides image and means by 255
/// (ycb_video.py:455-459), torchvision's `ToTensor` maps u8 0..255 to 0..1 by dividing by 255.
pub const PIXEL_SCALE: f32 = 255.0;

/// torchvision's ImageNet mean, RGB, on the 0..1 scale: `transforms.Normalize(mean=…)` of
/// `VGG16_Weights.IMAGENET1K_V1.transforms` (torchvision `transforms/_presets.py`,
/// `ImageClassification`; pytorch.org/vision/stable/models/generated/torchvision.models.vgg16.html).
pub const TORCHVISION_MEAN_RGB: [f32; 3] = [0.485, 0.456, 0.406];

/// torchvision's ImageNet standard deviation, RGB, on the 0..1 scale (same sources as
/// [`TORCHVISION_MEAN_RGB`]).
pub const TORCHVISION_STD_RGB: [f32; 3] = [0.229, 0.224, 0.225];

/// Everything the network predicts for a batch.
#[derive(Debug, Clone)]
pub struct ModelOutput {
    /// `[B, num_classes, H, W]` class scores, after PoseCNN's ReLU unless the configuration's
    /// `seg_score` is linear (feed them to log-softmax).
    pub seg_logits: Tensor,
    /// `[B, 3·num_classes, H, W]`; channel `3c + k` is nx, ny, ln z (metres) of class c.
    pub vertex: Tensor,
    /// ConvPoseCNN: `[B, 4·num_classes, H, W]`; channel `4c + k` is w, x, y, z of class c, raw
    /// and un-normalised. `None` for PoseCNN, whose quaternions come per RoI.
    pub quaternion: Option<Tensor>,
    /// PoseCNN: the conv4_3 and conv5_3 features its RoI head pools
    /// ([`ConvPoseCnn::roi_quaternions`]); `None` for ConvPoseCNN.
    pub features: Option<BackboneFeatures>,
    /// PoseCNN: `[R, 4·num_classes]` raw quaternion outputs of the RoIs of a training step, set by the
    /// caller from [`ConvPoseCnn::roi_quaternions`] for the loss; `None` otherwise.
    pub roi_quaternion: Option<Tensor>,
    /// Which classes' channels `vertex` and `quaternion` hold.
    pub class_channels: ClassChannels,
}

/// Which classes' channels [`ModelOutput::vertex`] and [`ModelOutput::quaternion`] hold.
#[derive(Debug, Clone)]
pub enum ClassChannels {
    /// Every class's: `[B, 3·num_classes, H, W]` and `[B, 4·num_classes, H, W]` ([`ConvPoseCnn::forward_t`]).
    All,
    /// Only those of each pixel's class in this `[B, H, W]` u32 label map: `[B, 3, H, W]` and
    /// `[B, 4, H, W]` ([`ConvPoseCnn::forward_for_label`]), what the losses read of the dense
    /// outputs when this map is the ground truth.
    OfLabel(Tensor),
}

/// The rotation branch of [`ConvPoseCnn`], as its [`Architecture`] says.
#[derive(Debug)]
enum RotationHead {
    /// ConvPoseCNN's dense quaternions.
    Dense(QuaternionHead),
    /// PoseCNN's RoI head.
    Roi(RoiQuaternionHead),
}

/// ConvPoseCNN: VGG16 features, segmentation, vertex and dense quaternion heads; or, with
/// [`Architecture::PoseCnn`], PoseCNN: the same backbone, segmentation and vertex heads and its
/// RoI quaternion head.
#[derive(Debug)]
pub struct ConvPoseCnn {
    backbone: Vgg16Features,
    segmentation: SegmentationHead,
    vertex: VertexHead,
    rotation: RotationHead,
    dropout: SeededDropout,
    /// The configuration under each [`InputNormalisation`], in the order of
    /// [`InputNormalisation::ALL`]; they differ in nothing else. Holding all of them lets
    /// [`ConvPoseCnn::config`] hand out a reference to the current one while
    /// [`ConvPoseCnn::set_input_normalisation`] takes `&self`.
    configs: [ModelConfig; 2],
    /// Index into `configs` of the current normalisation.
    normalisation: AtomicUsize,
}

/// The position of `n` in [`InputNormalisation::ALL`].
fn normalisation_index(n: InputNormalisation) -> usize {
    match n {
        InputNormalisation::PoseCnn => 0,
        InputNormalisation::Torchvision => 1,
    }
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
            rotation: match cfg.architecture {
                Architecture::ConvPoseCnn => {
                    RotationHead::Dense(QuaternionHead::new(cfg, feature_channels, &vb)?)
                }
                Architecture::PoseCnn => {
                    RotationHead::Roi(RoiQuaternionHead::new(cfg, feature_channels, &vb)?)
                }
            },
            dropout: SeededDropout::new(cfg.dropout_keep, cfg.dropout_seed),
            configs: InputNormalisation::ALL.map(|input_normalisation| ModelConfig {
                input_normalisation,
                ..cfg.clone()
            }),
            normalisation: AtomicUsize::new(normalisation_index(cfg.input_normalisation)),
        })
    }

    /// The configuration the network was built with, with the current input normalisation
    /// (what a checkpoint of it records).
    pub fn config(&self) -> &ModelConfig {
        let i = self.normalisation.load(Ordering::Relaxed);
        // `normalisation` only ever holds `normalisation_index` values, all < configs.len().
        &self.configs[i.min(self.configs.len() - 1)]
    }

    /// How [`ConvPoseCnn::normalise`] maps pixels to the network's input.
    pub fn input_normalisation(&self) -> InputNormalisation {
        self.config().input_normalisation
    }

    /// Switches the input normalisation, e.g. to [`InputNormalisation::Torchvision`] after loading
    /// torchvision VGG16 weights, or to the one a checkpoint records. The layers are unchanged;
    /// like the dropout counter it can be set through a shared reference.
    pub fn set_input_normalisation(&self, normalisation: InputNormalisation) {
        self.normalisation
            .store(normalisation_index(normalisation), Ordering::Relaxed);
    }

    /// `rgb` `[B, 3, H, W]` u8 or float in 0..255, RGB order → f32 `[B, 3, H, W]`, normalised as
    /// this network's [`ConvPoseCnn::input_normalisation`] says ([`normalise_rgb`]).
    pub fn normalise(&self, rgb: &Tensor) -> Result<Tensor> {
        normalise_rgb(rgb, self.input_normalisation())
    }

    /// The backbone, e.g. to run part of it ([`Vgg16Features::forward_through`]).
    pub fn backbone(&self) -> &Vgg16Features {
        &self.backbone
    }

    /// The dropout mask generator (its counter can be saved and restored with a run).
    pub fn dropout(&self) -> &SeededDropout {
        &self.dropout
    }

    /// `images` `[B, 3, H, W]` f32, normalised by [`ConvPoseCnn::normalise`]; H and W multiples
    /// of 16.
    /// `train` enables dropout.
    pub fn forward_t(&self, images: &Tensor, train: bool) -> Result<ModelOutput> {
        self.forward_selected(images, train, None)
    }

    /// [`ConvPoseCnn::forward_t`] with the vertex and quaternion heads computed at each pixel's
    /// class in `label` `[B, H, W]` (u32) only ([`ClassChannels::OfLabel`]): what the training
    /// losses read, for a fraction of the work (on the CPU the last layer of each head makes 3
    /// and 4 channels instead of 3·C and 4·C; elsewhere the dense outputs are gathered).
    /// The segmentation scores are dense as always.
    pub fn forward_for_label(
        &self,
        images: &Tensor,
        label: &Tensor,
        train: bool,
    ) -> Result<ModelOutput> {
        self.forward_selected(images, train, Some(label))
    }

    fn forward_selected(
        &self,
        images: &Tensor,
        train: bool,
        label: Option<&Tensor>,
    ) -> Result<ModelOutput> {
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
        let seg_logits = self
            .segmentation
            .forward_t(&features, &self.dropout, train)?;
        let dropout = &self.dropout;
        let vertex = match label {
            None => self.vertex.forward_t(&features, dropout, train)?,
            Some(l) => self.vertex.forward_of_label(&features, dropout, train, l)?,
        };
        let (quaternion, features) = match (&self.rotation, label) {
            (RotationHead::Dense(head), None) => {
                (Some(head.forward_t(&features, dropout, train)?), None)
            }
            (RotationHead::Dense(head), Some(l)) => (
                Some(head.forward_of_label(&features, dropout, train, l)?),
                None,
            ),
            (RotationHead::Roi(_), _) => (None, Some(features)),
        };
        Ok(ModelOutput {
            seg_logits,
            vertex,
            quaternion,
            features,
            roi_quaternion: None,
            class_channels: match label {
                None => ClassChannels::All,
                Some(l) => ClassChannels::OfLabel(l.clone()),
            },
        })
    }

    /// The architecture of the rotation branch.
    pub fn architecture(&self) -> Architecture {
        self.config().architecture
    }

    /// PoseCNN: `[R, 4·num_classes]` raw quaternions of `rois` (boxes in input pixels) from the
    /// `features` of [`ModelOutput::features`]; `train` enables dropout. Fails on ConvPoseCNN.
    pub fn roi_quaternions(
        &self,
        features: &BackboneFeatures,
        rois: &[Roi],
        train: bool,
    ) -> Result<Tensor> {
        match &self.rotation {
            RotationHead::Roi(head) => head.forward_t(features, rois, &self.dropout, train),
            RotationHead::Dense(_) => {
                bail!("roi_quaternions: ConvPoseCNN has no RoI head (its quaternions are dense)")
            }
        }
    }
}

/// PoseCNN-PyTorch's input normalisation for RGB images, [`InputNormalisation::PoseCnn`]: BGR
/// order, divided by 255, minus [`PIXEL_MEANS_BGR`]` / 255`, with no division by a standard
/// deviation.
///
/// `rgb` `[B, 3, H, W]`, u8 or float in 0..255, RGB order; returns f32 `[B, 3, H, W]` of roughly
/// unit scale. PoseCNN-TF fed the unscaled 0..255 values minus the means instead; with
/// He-initialised weights those make every activation ~100× larger, and from-scratch training
/// diverges at learning rates that the unit-scale inputs train with. torchvision's ImageNet
/// VGG16 weights expect [`InputNormalisation::Torchvision`] instead ([`normalise_rgb`]).
pub fn normalise_rgb_u8(rgb: &Tensor) -> Result<Tensor> {
    normalise_rgb(rgb, InputNormalisation::PoseCnn)
}

/// The network input for `rgb` `[B, 3, H, W]` (u8 or float in 0..255, RGB order) under
/// `normalisation`; returns f32 `[B, 3, H, W]`.
///
/// - [`InputNormalisation::PoseCnn`]: channels reordered to BGR, then `(x − PIXEL_MEANS_BGR) / 255`.
/// - [`InputNormalisation::Torchvision`]: RGB kept, `(x / 255 − TORCHVISION_MEAN_RGB) /
///   TORCHVISION_STD_RGB`, in the order `ToTensor` and `Normalize` compute it.
///
/// A zero pixel of the result is the mean colour of that normalisation, so padding added after
/// this call (zeros) is what both PoseCNN and torchvision's zero-padded convolutions see.
pub fn normalise_rgb(rgb: &Tensor, normalisation: InputNormalisation) -> Result<Tensor> {
    let (_, c, _, _) = rgb.dims4()?;
    if c != 3 {
        bail!(
            "normalise_rgb ({}): expected 3 channels, got {:?}",
            normalisation.name(),
            rgb.shape()
        )
    }
    let device = rgb.device();
    let per_channel = |values: &[f32; 3]| Tensor::new(values, device)?.reshape((1, 3, 1, 1));
    let rgb = rgb.to_dtype(DType::F32)?;
    match normalisation {
        InputNormalisation::PoseCnn => {
            let bgr_order = Tensor::new(&[2u32, 1, 0], device)?;
            let bgr = rgb.index_select(&bgr_order, 1)?;
            bgr.broadcast_sub(&per_channel(&PIXEL_MEANS_BGR)?)? / f64::from(PIXEL_SCALE)
        }
        InputNormalisation::Torchvision => {
            // Divisions, not multiplications by reciprocals, as torchvision rounds.
            let scale = Tensor::new(&[PIXEL_SCALE], device)?.reshape((1, 1, 1, 1))?;
            rgb.broadcast_div(&scale)?
                .broadcast_sub(&per_channel(&TORCHVISION_MEAN_RGB)?)?
                .broadcast_div(&per_channel(&TORCHVISION_STD_RGB)?)
        }
    }
}
