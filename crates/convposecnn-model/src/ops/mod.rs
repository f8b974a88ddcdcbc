//! The kernels: custom candle ops with their own backward passes (im2col and Winograd convolution, fused
//! bias + activation, bilinear upsampling, 2×2 max-pooling, PoseCNN's RoI max-pooling, the loss's
//! class gather and softmax cross-entropy), kept apart from the network that uses them, as candle
//! keeps its ops apart from its models and layers.

pub mod bias_act;
pub mod conv;
pub(crate) mod loss_ops;
pub(crate) mod own_class;
pub mod pool;
pub mod roi_pool;
pub mod upsample;
pub(crate) mod winograd;

/// What follows a convolution or a bias: the non-linearity the fused ops apply and whose
/// gradient their backward passes take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(0, x)`.
    Relu,
    /// No non-linearity.
    Linear,
}

impl Activation {
    pub(crate) fn is_relu(self) -> bool {
        self == Activation::Relu
    }
}
