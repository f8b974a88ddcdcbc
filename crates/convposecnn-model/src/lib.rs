//! The ConvPoseCNN network in Candle: a VGG16 backbone and three dense heads (segmentation, centre
//! direction and log-depth, one quaternion per class per pixel), its losses and its optimiser.
//!
//! Capellen, Schwarz and Behnke, "ConvPoseCNN: Dense Convolutional 6D Object Pose Estimation",
//! VISAPP 2020. The model takes tensors and knows nothing about files.
//!
//! ```text
//! images [B,3,H,W] ─ features.0 … features.28 (VGG16 conv1_1 … conv5_3)
//!   conv4_3 [B,512,H/8,W/8] ─┬ conv4_embed        ┐
//!   conv5_3 [B,512,H/16,..] ─┼ conv5_embed ─ ×2 ──┴ + ─ dropout ─ ×8 ─ conv_score        → seg_logits [B,22,H,W]
//!                            ├ conv{4,5}_vertex_embed … ─ ×8 ─ conv_vertex_score          → vertex     [B,66,H,W]
//!                            └ conv{4,5}_quat_embed (3×3) … ─ ×8 ─ conv_quat_score (3×3)  → quaternion [B,88,H,W]
//! ```
//!
//! Weight names: the backbone uses torchvision's `features.N.{weight,bias}` (see [`backbone`]);
//! the heads use PoseCNN-PyTorch's flat names (`conv4_embed`, `conv_vertex_score`, …) and
//! `conv4_quat_embed`, `conv5_quat_embed`, `conv_quat_score` for the quaternion branch.

pub mod backbone;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod heads;
pub mod loss;
pub mod model;
pub mod ops;
pub mod optim;
mod seeded;
pub mod weights;

// The kernels' modules under their paths from before `ops/`, which the tests and benches use.
pub use ops::{conv, pool, upsample};

pub use backbone::{BackboneFeatures, VGG16_CONVS, Vgg16Features};
pub use checkpoint::{Checkpoint, checkpoint_from_bytes, checkpoint_to_bytes};
pub use config::{Architecture, InputNormalisation, ModelConfig, Preset, SegmentationScore};
pub use error::{Error, Result};
pub use loss::{
    LossConfig, LossCounts, LossTerms, PartialLosses, RotationLoss, ShapeMatchObject,
    TargetTensors, compute_losses, partial_losses, roi_shape_match_loss,
};
pub use model::{ClassChannels, ConvPoseCnn, ModelOutput, normalise_rgb, normalise_rgb_u8};
pub use optim::{SgdConfig, SgdMomentum, trainable_vars};
pub use weights::{
    VGG16_CLASSIFIER, initialise_seeded, load_backbone, load_classifier, variable_listing,
};
