//! The im2col + gemm convolutions (the fused CPU op and the tensor-op form used on other devices)
//! against candle's conv2d, its autograd, and finite differences.

use crate::common::{max_fd_error, pseudo_random};
use candle_core::{DType, Result, Tensor, Var};
use convposecnn_model::conv::{conv2d_gemm, conv2d_im2col, conv2d_winograd};

fn reference(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    let k = w.dims4()?.2;
    x.conv2d(w, k / 2, 1, 1, 1)?
        .broadcast_add(&b.reshape((1, (), 1, 1))?)
}

type Conv = fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>;

/// `probe · conv(x, w, b)` summed, and its gradients with respect to x, w and b.
fn value_and_gradients(
    conv: Conv,
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    probe: &Tensor,
) -> Result<[Tensor; 4]> {
    let (x, w, b) = (
        Var::from_tensor(x)?,
        Var::from_tensor(w)?,
        Var::from_tensor(b)?,
    );
    let y = conv(&x, &w, &b)?;
    let grads = (&y * probe)?.sum_all()?.backward()?;
    let grad = |v: &Var| grads.get(v).expect("gradient").clone();
    Ok([y, grad(&x), grad(&w), grad(&b)])
}

/// Checks `got` (f32) against `exact` (f64) element by element within `growth` times the rounding
/// bound of an f32 sum of `terms` products: |error| ≤ growth·(terms + 2)·u·Σ|products|, u = 2⁻²⁴
/// (Higham, §3.1). `magnitude` holds Σ|products| per element. With growth 1 the bound holds for
/// any summation order, so it holds for every gemm kernel a CPU may pick (AVX-512, AVX2, SSE), not
/// just the one this machine runs; Winograd's transforms need a larger growth.
fn assert_within_rounding(
    what: &str,
    got: &Tensor,
    exact: &Tensor,
    magnitude: &Tensor,
    terms: usize,
    growth: f64,
) -> Result<()> {
    let u = f64::from(f32::EPSILON) / 2.0;
    let got = got.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let exact = exact.flatten_all()?.to_vec1::<f64>()?;
    let magnitude = magnitude.flatten_all()?.to_vec1::<f64>()?;
    for (i, ((g, e), m)) in got.iter().zip(&exact).zip(&magnitude).enumerate() {
        let bound = growth * (terms as f64 + 2.0) * u * m + 1e-12;
        assert!(
            (g - e).abs() <= bound,
            "{what}[{i}]: {g} against {e}, error {:e} above the bound {bound:e} ({:.2} of it \
             with growth 1)",
            (g - e).abs(),
            (g - e).abs() / (bound / growth)
        );
    }
    Ok(())
}

/// Kernel, input and output channels, height and width of the im2col cases.
const IM2COL_CASES: [(usize, usize, usize, usize, usize); 4] = [
    (3, 3, 5, 7, 9),
    (1, 4, 6, 5, 3),
    (3, 2, 3, 1, 4),
    (5, 2, 2, 6, 6),
];

#[test]
fn fused_op_forward_and_gradients_match_candle_conv2d() -> Result<()> {
    matches_candle_conv2d(conv2d_im2col, &IM2COL_CASES, 1.0)
}

#[test]
fn tensor_op_form_forward_and_gradients_match_candle_conv2d() -> Result<()> {
    matches_candle_conv2d(conv2d_gemm, &IM2COL_CASES, 1.0)
}

/// Winograd F(4×4, 3×3): sizes that are and are not multiples of the 4×4 tile, images smaller
/// than one tile, and a band boundary is not reached at these sizes (the module's own tests
/// cover bands). The growth allows for the transforms' coefficients (up to 8 and 1/24).
#[test]
fn winograd_forward_and_gradients_match_candle_conv2d() -> Result<()> {
    let c = 8;
    let cases = [
        (3, 3, 4, 6, 7),
        (3, c, 5, 8, 12),
        (3, c + 3, 4, 7, 9),
        (3, 2 * c, 3, 2, 3),
        (3, c, 6, 13, 5),
        // 10 and 16 tiles per row: groups of 8 that overlap, and that do not.
        (3, c, 3, 5, 37),
        (3, c + 1, 2, 6, 64),
    ];
    matches_candle_conv2d(conv2d_winograd, &cases, WINOGRAD_GROWTH)
}

/// How far Winograd's rounding error may exceed the direct sum's bound: the largest excess seen
/// in these cases is 1.38 (a dw element), forward and dx stay within the direct bound.
const WINOGRAD_GROWTH: f64 = 4.0;

/// The op in f32 against candle's conv2d in f64, forward and all three gradients, each within
/// `growth` times the rounding bound of its sums; Σ|products| is the same computation on |x|,
/// |w|, |b| and |probe|.
fn matches_candle_conv2d(
    conv: Conv,
    cases: &[(usize, usize, usize, usize, usize)],
    growth: f64,
) -> Result<()> {
    for &(k, c_in, c_out, h, w) in cases {
        let batch = 2;
        // f32 values, widened: the f64 reference sees exactly the numbers the f32 op sees.
        let input =
            |shape: &[usize], seed| pseudo_random(shape, seed, DType::F32)?.to_dtype(DType::F64);
        let x = input(&[batch, c_in, h, w], 1)?;
        let wt = input(&[c_out, c_in, k, k], 2)?;
        let b = input(&[c_out], 3)?;
        let probe = input(&[batch, c_out, h, w], 4)?;
        let f32_of = |t: &Tensor| t.to_dtype(DType::F32);
        let ours = value_and_gradients(
            conv,
            &f32_of(&x)?,
            &f32_of(&wt)?,
            &f32_of(&b)?,
            &f32_of(&probe)?,
        )?;
        let exact = value_and_gradients(reference, &x, &wt, &b, &probe)?;
        let magnitude =
            value_and_gradients(reference, &x.abs()?, &wt.abs()?, &b.abs()?, &probe.abs()?)?;
        // Terms per output: the receptive field and the bias; per dx: every output the pixel feeds;
        // per dw and db: every output position of the batch.
        let terms = [
            c_in * k * k + 1,
            c_out * k * k,
            batch * h * w,
            batch * h * w,
        ];
        for (((name, ours), (exact, magnitude)), terms) in ["y", "dx", "dw", "db"]
            .iter()
            .zip(&ours)
            .zip(exact.iter().zip(&magnitude))
            .zip(terms)
        {
            let what = format!("{name} k={k} c_in={c_in} {h}×{w}");
            assert_within_rounding(&what, ours, exact, magnitude, terms, growth)?;
        }
    }
    Ok(())
}

/// Output channels without gradient are left out of dx and dw: with the probe zero on all but
/// one channel (and on all channels), both algorithms still give candle's gradients.
#[test]
fn channels_without_gradient_change_nothing() -> Result<()> {
    let input = |shape: &[usize], seed| pseudo_random(shape, seed, DType::F32);
    let (c_in, c_out, h, w) = (8, 6, 9, 10);
    let x = input(&[2, c_in, h, w], 21)?;
    let wt = input(&[c_out, c_in, 3, 3], 22)?;
    let b = input(&[c_out], 23)?;
    let probe = input(&[2, c_out, h, w], 24)?;
    for keep in [vec![4f32], vec![]] {
        let mut mask = vec![0f32; c_out];
        for &k in &keep {
            mask[k as usize] = 1.0;
        }
        let mask = Tensor::from_vec(mask, (1, c_out, 1, 1), x.device())?;
        let probe = probe.broadcast_mul(&mask)?;
        let exact = value_and_gradients(reference, &x, &wt, &b, &probe)?;
        for conv in [conv2d_im2col as Conv, conv2d_winograd] {
            let ours = value_and_gradients(conv, &x, &wt, &b, &probe)?;
            for (name, (o, e)) in ["y", "dx", "dw", "db"].iter().zip(ours.iter().zip(&exact)) {
                let err = (o - e)?.abs()?.max_all()?.to_scalar::<f32>()?;
                let scale = e.abs()?.max_all()?.to_scalar::<f32>()?.max(1.0);
                assert!(err <= 1e-5 * scale, "{name} keeping {keep:?}: error {err}");
            }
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
