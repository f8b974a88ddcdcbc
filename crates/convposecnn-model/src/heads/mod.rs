//! The three dense heads, each the same FCN pattern with its own widths and activations, and
//! PoseCNN's RoI quaternion head.
//!
//! conv4_3 → 1×1 (or k×k) embedding; conv5_3 → embedding → ×2 bilinear; sum; dropout;
//! ×8 bilinear; score conv. This is PoseCNN's `vgg16_convs.py` structure.

mod quaternion;
mod roi;
mod segmentation;
mod vertex;

pub use quaternion::{QUAT_KERNEL, QuaternionHead};
pub use roi::RoiQuaternionHead;
pub use segmentation::SegmentationHead;
pub use vertex::VertexHead;

pub use crate::ops::Activation;

use crate::backbone::BackboneFeatures;
use crate::loss::gather_class_channels;
use crate::ops::bias_act::bias_act;
use crate::ops::conv::SameConv2d;
use crate::ops::own_class::{conv3x3_of_label, upsample_of_label};
use crate::ops::upsample::upsample_bilinear;
use crate::seeded::{splitmix64, uniform};
use candle_core::{DType, Result, Tensor, bail};
use candle_nn::VarBuilder;
use std::sync::atomic::{AtomicU64, Ordering};

/// Names, widths and activations of one dense branch.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BranchSpec {
    pub(crate) conv4_name: &'static str,
    pub(crate) conv5_name: &'static str,
    pub(crate) score_name: &'static str,
    pub(crate) in_channels: usize,
    pub(crate) units: usize,
    pub(crate) out_channels: usize,
    pub(crate) kernel: usize,
    pub(crate) embed_activation: Activation,
    pub(crate) score_activation: Activation,
}

/// The shared FCN structure of the three heads.
#[derive(Debug, Clone)]
pub(crate) struct DenseBranch {
    conv4_embed: SameConv2d,
    conv5_embed: SameConv2d,
    score: SameConv2d,
    embed_activation: Activation,
    score_activation: Activation,
}

/// Stride of conv5_3 relative to conv4_3.
const CONV5_TO_CONV4: usize = 2;
/// Stride of conv4_3 relative to the input.
const CONV4_TO_INPUT: usize = 8;

impl DenseBranch {
    pub(crate) fn new(spec: BranchSpec, vb: &VarBuilder) -> Result<Self> {
        let conv = |c_in, c_out, name| SameConv2d::new(c_in, c_out, spec.kernel, vb.pp(name));
        Ok(Self {
            conv4_embed: conv(spec.in_channels, spec.units, spec.conv4_name)?,
            conv5_embed: conv(spec.in_channels, spec.units, spec.conv5_name)?,
            score: conv(spec.units, spec.out_channels, spec.score_name)?,
            embed_activation: spec.embed_activation,
            score_activation: spec.score_activation,
        })
    }

    pub(crate) fn forward_t(
        &self,
        features: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
    ) -> Result<Tensor> {
        let sum = self.embedding_sum(features)?;
        let sum = if train { dropout.apply(&sum)? } else { sum };
        if self.score.kernel() == 1 {
            // A 1×1 convolution's weights commute with the per-channel bilinear upsampling, its
            // bias does not (the upsampling attenuates the border, constants included): so the
            // weights apply before the ×8 upsampling, on 64× fewer pixels, and the bias after.
            // The same function as score(upsample(sum)), without the wide full-size input.
            let scores = self.score.forward_without_bias(&sum)?;
            let full = upsample_bilinear(&scores, CONV4_TO_INPUT)?;
            return bias_act(&full, self.score.bias(), self.score_activation);
        }
        let full = upsample_bilinear(&sum, CONV4_TO_INPUT)?;
        self.score.forward_act(&full, self.score_activation)
    }

    /// [`DenseBranch::forward_t`] at each pixel's own class only: the `k` channels of class
    /// `label` `[B, H, W]` at every pixel, `[B, k, H, W]` (`gather_class_channels` of the dense
    /// output, which is what runs off the CPU). Only for linear score layers, 1×1 or 3×3.
    pub(crate) fn forward_of_label(
        &self,
        features: &BackboneFeatures,
        dropout: &SeededDropout,
        train: bool,
        label: &Tensor,
        k: usize,
    ) -> Result<Tensor> {
        let on_cpu = features.conv4_3.device().is_cpu() && features.conv4_3.dtype() == DType::F32;
        if !on_cpu {
            let dense = self.forward_t(features, dropout, train)?;
            return gather_class_channels(&dense, label, k);
        }
        if self.score_activation != Activation::Linear {
            bail!("forward_of_label: the score layer is not linear")
        }
        let sum = self.embedding_sum(features)?;
        let sum = if train { dropout.apply(&sum)? } else { sum };
        match self.score.kernel() {
            // As in `forward_t`, the 1×1 weights apply before the ×8 upsampling.
            1 => {
                let scores = self.score.forward_without_bias(&sum)?;
                upsample_of_label(&scores, self.score.bias(), CONV4_TO_INPUT, k, label)
            }
            3 => {
                let full = upsample_bilinear(&sum, CONV4_TO_INPUT)?;
                conv3x3_of_label(&full, self.score.weight(), self.score.bias(), k, label)
            }
            other => bail!("forward_of_label: no own-class op for a {other}×{other} score layer"),
        }
    }

    /// The conv4_3 embedding plus the ×2-upsampled conv5_3 embedding, at stride 8.
    fn embedding_sum(&self, features: &BackboneFeatures) -> Result<Tensor> {
        let act = self.embed_activation;
        let conv4 = self.conv4_embed.forward_act(&features.conv4_3, act)?;
        let conv5 = self.conv5_embed.forward_act(&features.conv5_3, act)?;
        upsample_bilinear(&conv5, CONV5_TO_CONV4)? + conv4
    }

    /// The branch as PoseCNN writes it, the score convolution after the ×8 upsampling; the
    /// reference for [`DenseBranch::forward_t`]'s reordering.
    #[cfg(test)]
    fn forward_reference(&self, features: &BackboneFeatures) -> Result<Tensor> {
        let full = upsample_bilinear(&self.embedding_sum(features)?, CONV4_TO_INPUT)?;
        self.score.forward_act(&full, self.score_activation)
    }
}

/// How [`SeededDropout`] keys its masks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropoutKeying {
    /// One stream per call over the whole tensor, so the masks depend on the batch's size
    /// (runs whose `run.json` predates per-image keying drew these).
    WholeBatch,
    /// One stream per call and per image (the first dimension's index plus `first_image`), so an
    /// image's mask depends on its position in the global batch and not on which process, or
    /// which part of the batch, computes it.
    PerImage {
        /// The global batch position of this batch's first image.
        first_image: u64,
    },
}

/// The stored form of [`DropoutKeying::WholeBatch`].
const WHOLE_BATCH: u64 = u64::MAX;

/// Inverted dropout with masks drawn from a seeded counter-based generator.
///
/// Each call uses a fresh counter value, so a run with the same seed and call order draws the
/// same masks; within a call, each image of the batch has a stream of its own keyed by its
/// global position ([`DropoutKeying::PerImage`], the default). Kept elements are scaled by `1/keep`.
#[derive(Debug)]
pub struct SeededDropout {
    keep: f32,
    seed: u64,
    calls: AtomicU64,
    /// The first image's global position, or [`WHOLE_BATCH`].
    first_image: AtomicU64,
}

impl SeededDropout {
    /// A dropout that keeps each element with probability `keep`, keyed per image from position 0.
    pub fn new(keep: f32, seed: u64) -> Self {
        Self {
            keep,
            seed,
            calls: AtomicU64::new(0),
            first_image: AtomicU64::new(0),
        }
    }

    /// How many masks have been drawn.
    pub fn calls(&self) -> u64 {
        self.calls.load(Ordering::Relaxed)
    }

    /// Sets the mask counter, e.g. to continue a run from a checkpoint.
    pub fn set_calls(&self, calls: u64) {
        self.calls.store(calls, Ordering::Relaxed);
    }

    /// Sets how the next masks are keyed.
    pub fn set_keying(&self, keying: DropoutKeying) {
        let stored = match keying {
            DropoutKeying::WholeBatch => WHOLE_BATCH,
            DropoutKeying::PerImage { first_image } => first_image.min(WHOLE_BATCH - 1),
        };
        self.first_image.store(stored, Ordering::Relaxed);
    }

    /// How the masks are keyed.
    pub fn keying(&self) -> DropoutKeying {
        match self.first_image.load(Ordering::Relaxed) {
            WHOLE_BATCH => DropoutKeying::WholeBatch,
            first_image => DropoutKeying::PerImage { first_image },
        }
    }

    /// `xs · mask / keep` with a Bernoulli(keep) mask; the identity when keep ≥ 1.
    pub fn apply(&self, xs: &Tensor) -> Result<Tensor> {
        if self.keep >= 1.0 {
            return Ok(xs.clone());
        }
        let call = self.calls.fetch_add(1, Ordering::Relaxed);
        let call_stream = splitmix64(self.seed ^ splitmix64(call));
        let scale = 1.0 / self.keep;
        let keep = self.keep;
        let bit = move |stream: u64, i: u64| {
            if uniform(stream, i) < keep {
                scale
            } else {
                0.0
            }
        };
        let count = xs.elem_count();
        let mask: Vec<f32> = match self.keying() {
            DropoutKeying::WholeBatch => (0..count as u64).map(|i| bit(call_stream, i)).collect(),
            DropoutKeying::PerImage { first_image } => {
                let images = xs.dims().first().copied().unwrap_or(1).max(1);
                let per_image = (count / images) as u64;
                (0..images as u64)
                    .flat_map(|b| {
                        let image = first_image.wrapping_add(b);
                        let stream = splitmix64(call_stream ^ splitmix64(!image));
                        (0..per_image).map(move |i| bit(stream, i))
                    })
                    .collect()
            }
        };
        let mask = Tensor::from_vec(mask, xs.shape(), xs.device())?.to_dtype(xs.dtype())?;
        xs * mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn features(seed: u64) -> Result<BackboneFeatures> {
        let dev = Device::Cpu;
        let conv4 = Tensor::randn(0f32, 1.0, (2, 16, 6, 4), &dev)?;
        let conv5 = Tensor::randn(0f32, 1.0, (2, 16, 3, 2), &dev)?;
        let shift = seed as f64 * 0.1;
        Ok(BackboneFeatures {
            conv4_3: (conv4 + shift)?,
            conv5_3: (conv5 - shift)?,
        })
    }

    #[test]
    fn per_image_masks_depend_on_the_global_position_only() -> Result<()> {
        let xs = Tensor::ones((4, 3, 5, 2), DType::F32, &Device::Cpu)?;
        let whole = SeededDropout::new(0.5, 9);
        whole.set_calls(7);
        let batch: Vec<f32> = whole.apply(&xs)?.flatten_all()?.to_vec1()?;
        // The same call as two halves, the second starting at global image 2.
        let mut halves = Vec::new();
        for first_image in [0, 2] {
            let part = SeededDropout::new(0.5, 9);
            part.set_calls(7);
            part.set_keying(DropoutKeying::PerImage { first_image });
            let half = part.apply(&xs.narrow(0, 0, 2)?)?;
            halves.extend(half.flatten_all()?.to_vec1::<f32>()?);
        }
        assert_eq!(batch, halves);
        let kept = batch.iter().filter(|&&v| v > 0.0).count();
        assert!((40..=80).contains(&kept), "{kept} of 120 kept");
        // The legacy keying draws one stream over the whole tensor.
        let legacy = SeededDropout::new(0.5, 9);
        legacy.set_calls(7);
        legacy.set_keying(DropoutKeying::WholeBatch);
        let old: Vec<f32> = legacy.apply(&xs)?.flatten_all()?.to_vec1()?;
        assert_ne!(old, batch);
        Ok(())
    }

    #[test]
    fn reordered_one_by_one_scores_equal_the_reference_and_its_gradients() -> Result<()> {
        for (score_activation, kernel) in [
            (Activation::Relu, 1),
            (Activation::Linear, 1),
            (Activation::Linear, 3),
        ] {
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
            let spec = BranchSpec {
                conv4_name: "c4",
                conv5_name: "c5",
                score_name: "s",
                in_channels: 16,
                units: 8,
                out_channels: 5,
                kernel,
                embed_activation: Activation::Relu,
                score_activation,
            };
            let branch = DenseBranch::new(spec, &vb)?;
            // A non-zero bias, so that its placement after the upsampling is exercised.
            for var in varmap.all_vars() {
                if var.dims().len() == 1 {
                    var.set(&Tensor::randn(0f32, 1.0, var.dims(), &Device::Cpu)?)?;
                }
            }
            let f = features(1)?;
            let dropout = SeededDropout::new(1.0, 0);
            let ours = branch.forward_t(&f, &dropout, false)?;
            let reference = branch.forward_reference(&f)?;
            let scale = reference.abs()?.max_all()?.to_scalar::<f32>()?.max(1e-6);
            let gap = (&ours - &reference)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(gap <= 1e-5 * scale, "k={kernel}: forward differs by {gap}");
            let probe = Tensor::randn(0f32, 1.0, ours.dims(), &Device::Cpu)?;
            let g_ours = (ours * &probe)?.sum_all()?.backward()?;
            let g_ref = (reference * &probe)?.sum_all()?.backward()?;
            for var in varmap.all_vars() {
                let var: &Var = &var;
                let a = g_ours.get(var).expect("gradient");
                let b = g_ref.get(var).expect("gradient");
                let scale = b.abs()?.max_all()?.to_scalar::<f32>()?.max(1e-6);
                let gap = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
                assert!(
                    gap <= 1e-4 * scale,
                    "k={kernel}: gradient {:?} differs by {gap}",
                    var.dims()
                );
            }
        }
        Ok(())
    }
}
