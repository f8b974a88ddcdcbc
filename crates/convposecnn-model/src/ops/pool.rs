//! 2×2, stride-2 max-pooling as one candle op whose backward routes each gradient to its window's
//! maximum (candle's own max-pool backward takes several full-size passes).

use crate::ops::conv::contiguous_f32;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

/// `[B, C, H, W]` → `[B, C, H/2, W/2]` (floor), the maximum of every 2×2 window.
#[derive(Debug, Clone, Copy)]
pub struct MaxPool2x2;

/// The offset in the `h×w` plane of the maximum of output window (oy, ox); the first maximum
/// wins ties, so exactly one input receives each gradient.
fn argmax_window(plane: &[f32], w: usize, oy: usize, ox: usize) -> usize {
    let top = 2 * oy * w + 2 * ox;
    [top, top + 1, top + w, top + w + 1]
        .into_iter()
        .fold(top, |best, i| if plane[i] > plane[best] { i } else { best })
}

impl CustomOp1 for MaxPool2x2 {
    fn name(&self) -> &'static str {
        "max-pool-2x2"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = layout.shape().dims4()?;
        let x = contiguous_f32(storage, layout, self.name())?;
        let (oh, ow) = (h / 2, w / 2);
        let mut y = vec![0f32; b * c * oh * ow];
        if oh * ow > 0 {
            y.par_chunks_mut(oh * ow)
                .zip(x.par_chunks(h * w))
                .for_each(|(out, plane)| {
                    for (oy, row) in out.chunks_mut(ow).enumerate() {
                        for (ox, v) in row.iter_mut().enumerate() {
                            *v = plane[argmax_window(plane, w, oy, ox)];
                        }
                    }
                });
        }
        Ok((CpuStorage::F32(y), Shape::from((b, c, oh, ow))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            grad_res
                .contiguous()?
                .apply_op2_no_bwd(&arg.contiguous()?, &MaxPool2x2Grad)?,
        ))
    }
}

/// Arguments: the pooled gradient `[B, C, H/2, W/2]` and the pool's input `[B, C, H, W]`.
struct MaxPool2x2Grad;

impl CustomOp2 for MaxPool2x2Grad {
    fn name(&self) -> &'static str {
        "max-pool-2x2-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l2.shape().dims4()?;
        let (oh, ow) = (h / 2, w / 2);
        if l1.shape().dims4()? != (b, c, oh, ow) {
            bail!("{}: {:?} vs {:?}", self.name(), l1.shape(), l2.shape())
        }
        let grad = contiguous_f32(s1, l1, self.name())?;
        let x = contiguous_f32(s2, l2, self.name())?;
        let mut dx = vec![0f32; b * c * h * w];
        if oh * ow > 0 {
            dx.par_chunks_mut(h * w)
                .zip(x.par_chunks(h * w).zip(grad.par_chunks(oh * ow)))
                .for_each(|(out, (plane, grad))| {
                    for (oy, row) in grad.chunks(ow).enumerate() {
                        for (ox, g) in row.iter().enumerate() {
                            out[argmax_window(plane, w, oy, ox)] = *g;
                        }
                    }
                });
        }
        Ok((CpuStorage::F32(dx), l2.shape().clone()))
    }
}

/// 2×2 max-pooling: the fused op on the CPU for f32, candle's `max_pool2d` elsewhere.
pub fn max_pool_2x2(x: &Tensor) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        x.contiguous()?.apply_op1(MaxPool2x2)
    } else {
        x.max_pool2d(2)
    }
}
