//! The im2col + gemm convolutions (the fused CPU op and the tensor-op form used on other devices)
//! against candle's conv2d, its autograd, and finite differences.

use crate::common::{max_fd_error, pseudo_random};
use candle_core::{DType, Result, Tensor, Var};
use convposecnn_model::conv::{conv2d_gemm, conv2d_im2col};

fn reference(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    let k = w.dims4()?.2;
    x.conv2d(w, k / 2, 1, 1, 1)?
        .broadcast_add(&b.reshape((1, (), 1, 1))?)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
    (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
}

type Conv = fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>;

#[test]
fn fused_op_forward_and_gradients_match_candle_conv2d() -> Result<()> {
    matches_candle_conv2d(conv2d_im2col)
}

#[test]
fn tensor_op_form_forward_and_gradients_match_candle_conv2d() -> Result<()> {
    matches_candle_conv2d(conv2d_gemm)
}

fn matches_candle_conv2d(conv: Conv) -> Result<()> {
    for (k, c_in, c_out, h, w) in [
        (3, 3, 5, 7, 9),
        (1, 4, 6, 5, 3),
        (3, 2, 3, 1, 4),
        (5, 2, 2, 6, 6),
    ] {
        let x = Var::from_tensor(&pseudo_random(&[2, c_in, h, w], 1, DType::F32)?)?;
        let wt = Var::from_tensor(&pseudo_random(&[c_out, c_in, k, k], 2, DType::F32)?)?;
        let b = Var::from_tensor(&pseudo_random(&[c_out], 3, DType::F32)?)?;
        let probe = pseudo_random(&[2, c_out, h, w], 4, DType::F32)?;
        let ours = conv(&x, &wt, &b)?;
        let theirs = reference(&x, &wt, &b)?;
        assert!(max_abs_diff(&ours, &theirs)? < 1e-5, "forward k={k}");
        let g_ours = (ours * &probe)?.sum_all()?.backward()?;
        let g_theirs = (theirs * &probe)?.sum_all()?.backward()?;
        for (name, v) in [("x", &x), ("w", &wt), ("b", &b)] {
            let a = g_ours.get(v).expect("gradient");
            let c = g_theirs.get(v).expect("gradient");
            assert!(
                max_abs_diff(a, c)? < 1e-4,
                "d{name} k={k} differs by {}",
                max_abs_diff(a, c)?
            );
        }
    }
    Ok(())
}

#[test]
fn gradients_match_finite_differences() -> Result<()> {
    let x = Var::from_tensor(&pseudo_random(&[1, 2, 5, 6], 11, DType::F32)?)?;
    let wt = Var::from_tensor(&pseudo_random(&[3, 2, 3, 3], 12, DType::F32)?)?;
    let b = pseudo_random(&[3], 13, DType::F32)?;
    let probe = pseudo_random(&[1, 3, 5, 6], 14, DType::F32)?;
    let probes: Vec<usize> = (0..60).step_by(7).collect();
    let w_fixed = wt.as_tensor().clone();
    let dx = max_fd_error(&x, &probes, 1e-2, 1e-2, &|x| {
        (conv2d_im2col(x, &w_fixed, &b)? * &probe)?.sum_all()
    })?;
    let x_fixed = x.as_tensor().clone();
    let probes_w: Vec<usize> = (0..54).step_by(5).collect();
    let dw = max_fd_error(&wt, &probes_w, 1e-2, 1e-2, &|w| {
        (conv2d_im2col(&x_fixed, w, &b)? * &probe)?.sum_all()
    })?;
    assert!(dx < 1e-2 && dw < 1e-2, "relative errors dx {dx}, dw {dw}");
    Ok(())
}
