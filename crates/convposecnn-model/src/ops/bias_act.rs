//! `act(x + bias[c])` over `[B, C, H, W]` as one op: the full-resolution end of the 1×1 score
//! heads, where candle's broadcast add, ReLU and their backward would be several passes over
//! tensors of up to 66 × H × W floats per image.

use crate::ops::Activation;
use crate::ops::conv::{activation_grad, bias_grad, contiguous_f32};
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

/// `max(0, x + bias[c])` for [`Activation::Relu`], `x + bias[c]` for [`Activation::Linear`];
/// `x` `[B, C, H, W]`, `bias` `[C]`.
/// One fused op for f32 on the CPU, candle's ops elsewhere.
pub fn bias_act(x: &Tensor, bias: &Tensor, activation: Activation) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        return x
            .contiguous()?
            .apply_op2(&bias.contiguous()?, BiasAct { activation });
    }
    let y = x.broadcast_add(&bias.reshape((1, (), 1, 1))?)?;
    match activation {
        Activation::Relu => y.relu(),
        Activation::Linear => Ok(y),
    }
}

struct BiasAct {
    activation: Activation,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, channels, h, w) = l1.shape().dims4()?;
        let x = contiguous_f32(s1, l1, self.name())?;
        let bias = contiguous_f32(s2, l2, self.name())?;
        if bias.len() != channels {
            bail!(
                "{}: bias {:?} for input {:?}",
                self.name(),
                l2.shape(),
                l1.shape()
            )
        }
        let plane = h * w;
        let mut y = vec![0f32; x.len()];
        let relu = self.activation.is_relu();
        y.par_chunks_mut(plane)
            .zip(x.par_chunks(plane))
            .enumerate()
            .for_each(|(i, (out, x))| {
                let b = bias[i % channels];
                for (o, v) in out.iter_mut().zip(x) {
                    let s = v + b;
                    *o = if relu { s.max(0.0) } else { s };
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = activation_grad(grad_res, res, self.activation)?;
        let db = bias_grad(&grad)?;
        Ok((Some(grad), Some(db)))
    }
}
