//! The fused CPU f32 ops against candle's generic path (the f64 tensors take it): values and
//! gradients of upsampling, the class gather and the cross-entropy; max-pooling against
//! candle's forward and finite differences.

use crate::common::{max_fd_error, pseudo_random};
use candle_core::{DType, Device, Result, Tensor, Var};
use convposecnn_model::loss::{gather_class_channels, segmentation_loss};
use convposecnn_model::pool::max_pool_2x2;
use convposecnn_model::upsample::upsample_bilinear;

fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f64> {
    (a.to_dtype(DType::F64)? - b.to_dtype(DType::F64)?)?
        .abs()?
        .flatten_all()?
        .max(0)?
        .to_scalar::<f64>()
}

/// Runs `f` on `x` in f32 (fused) and f64 (generic), with `probe` weighting the outputs, and
/// returns the largest differences of the values and of the input gradients.
fn compare(
    x: &Tensor,
    probe: Option<&Tensor>,
    f: &dyn Fn(&Tensor) -> Result<Tensor>,
) -> Result<(f64, f64)> {
    let mut values = Vec::new();
    let mut grads = Vec::new();
    for dtype in [DType::F32, DType::F64] {
        let v = Var::from_tensor(&x.to_dtype(dtype)?)?;
        let y = f(v.as_tensor())?;
        let scalar = match probe {
            Some(p) => (&y * p.to_dtype(dtype)?)?.sum_all()?,
            None => y.sum_all()?,
        };
        let g = scalar.backward()?;
        grads.push(g.get(v.as_tensor()).expect("x has a gradient").clone());
        values.push(y);
    }
    Ok((
        max_abs_diff(&values[0], &values[1])?,
        max_abs_diff(&grads[0], &grads[1])?,
    ))
}

#[test]
fn upsampling_matches_the_dense_matrix_form() -> Result<()> {
    for (factor, h, w) in [(2, 3, 5), (8, 2, 3)] {
        let x = pseudo_random(&[2, 3, h, w], 21, DType::F64)?;
        let probe = pseudo_random(&[2, 3, h * factor, w * factor], 22, DType::F64)?;
        let (dv, dg) = compare(&x, Some(&probe), &|x| upsample_bilinear(x, factor))?;
        assert!(
            dv < 1e-5 && dg < 1e-4,
            "factor {factor}: value {dv}, grad {dg}"
        );
    }
    Ok(())
}

#[test]
fn max_pooling_matches_candle_forward_and_finite_differences() -> Result<()> {
    let x = Var::from_tensor(&pseudo_random(&[2, 3, 6, 8], 31, DType::F32)?)?;
    let ours = max_pool_2x2(x.as_tensor())?;
    let theirs = x.as_tensor().max_pool2d(2)?;
    assert!(max_abs_diff(&ours, &theirs)? < 1e-7);
    // Candle's own max-pool backward scales the gradient of a unique maximum by 1/4, so the
    // gradient is checked against finite differences instead.
    let probe = pseudo_random(&[2, 3, 3, 4], 32, DType::F32)?;
    let probes: Vec<usize> = (0..288).step_by(5).collect();
    let err = max_fd_error(&x, &probes, 1e-3, 1e-2, &|x| {
        (max_pool_2x2(x)? * &probe)?.sum_all()
    })?;
    assert!(err < 1e-2, "relative error {err}");
    Ok(())
}

fn labels(b: usize, h: usize, w: usize, classes: u32) -> Result<Tensor> {
    let values: Vec<u32> = (0..(b * h * w) as u32)
        .map(|i| (i * 7 + 3) % classes)
        .collect();
    Tensor::from_vec(values, (b, h, w), &Device::Cpu)
}

#[test]
fn class_gather_matches_candle_gather() -> Result<()> {
    let label = labels(2, 3, 4, 5)?;
    for k in [1, 3, 4] {
        let x = pseudo_random(&[2, 5 * k, 3, 4], 41, DType::F64)?;
        let probe = pseudo_random(&[2, k, 3, 4], 42, DType::F64)?;
        let (dv, dg) = compare(&x, Some(&probe), &|x| gather_class_channels(x, &label, k))?;
        assert!(dv < 1e-6 && dg < 1e-6, "k {k}: value {dv}, grad {dg}");
    }
    Ok(())
}

#[test]
fn cross_entropy_matches_log_softmax() -> Result<()> {
    let label = labels(2, 4, 3, 6)?;
    let x = (pseudo_random(&[2, 6, 4, 3], 51, DType::F64)? * 4.0)?;
    let (dv, dg) = compare(&x, None, &|x| segmentation_loss(x, &label))?;
    assert!(dv < 1e-5 && dg < 1e-6, "value {dv}, grad {dg}");
    Ok(())
}
