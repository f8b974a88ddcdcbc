//! The training forward pass at the ground-truth classes only (`forward_for_label`) gives the
//! losses and every weight's gradient of the dense forward pass.

use crate::common::{pseudo_random, seeded_model, synth_batch, two_frame_objects};
use candle_core::{DType, Result, Tensor};
use convposecnn_model::{
    ClassChannels, LossConfig, ModelConfig, RotationLoss, ShapeMatchObject, compute_losses,
    normalise_rgb_u8, trainable_vars,
};

/// Relative tolerance on each loss term and each gradient tensor's largest element: the two
/// passes sum the same products in different orders, in f32.
const TOLERANCE: f64 = 1e-4;

fn largest_difference(a: &Tensor, b: &Tensor) -> Result<(f64, f64)> {
    let a: Vec<f64> = a.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let b: Vec<f64> = b.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let scale = b.iter().fold(0f64, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(&b)
        .fold(0f64, |m, (x, y)| m.max((x - y).abs()));
    Ok((diff, scale))
}

#[test]
fn own_class_heads_give_the_dense_losses_and_gradients() -> Result<()> {
    // Dropout on, so that both passes must draw the same masks in the same order.
    let cfg = ModelConfig {
        dropout_keep: 0.5,
        ..ModelConfig::small()
    };
    let frames = two_frame_objects();
    let batch = synth_batch(&frames, 48)?;
    let images = normalise_rgb_u8(&batch.rgb)?;
    let points = (pseudo_random(&[30, 3], 5, DType::F32)? * 0.05)?;
    let objects: Vec<ShapeMatchObject> = frames
        .iter()
        .enumerate()
        .flat_map(|(i, frame)| {
            let points = points.clone();
            frame.iter().map(move |o| ShapeMatchObject {
                batch_index: i,
                class_id: o.class_id,
                gt_wxyz: o.wxyz,
                points: points.clone(),
                max_extent_m: 0.1,
                symmetric: o.class_id % 2 == 0,
                roi: None,
            })
        })
        .collect();
    for rotation in [
        RotationLoss::L2,
        RotationLoss::Qloss,
        RotationLoss::ShapeMatch,
        RotationLoss::ShapeMatchPosecnn,
    ] {
        let (varmap, model) = seeded_model(&cfg, 21)?;
        let loss_cfg = LossConfig::paper(rotation);
        let vars = trainable_vars(&varmap, &[]);
        let calls = model.dropout().calls();
        let dense = model.forward_t(&images, true)?;
        model.dropout().set_calls(calls);
        let own = model.forward_for_label(&images, &batch.targets.label, true)?;
        assert!(matches!(own.class_channels, ClassChannels::OfLabel(_)));
        assert_eq!(own.quaternion.as_ref().map(|q| q.dims()[1]), Some(4));
        assert_eq!(own.vertex.dims()[1], 3);

        let want = compute_losses(&dense, &batch.targets, &objects, &loss_cfg)?;
        let got = compute_losses(&own, &batch.targets, &objects, &loss_cfg)?;
        for (g, w, term) in [
            (&got.total, &want.total, "total"),
            (&got.segmentation, &want.segmentation, "segmentation"),
            (&got.vertex, &want.vertex, "vertex"),
            (&got.rotation, &want.rotation, "rotation"),
        ] {
            let (g, w) = (g.to_scalar::<f32>()?, w.to_scalar::<f32>()?);
            assert!(
                (f64::from(g) - f64::from(w)).abs() <= TOLERANCE * f64::from(w.abs()).max(1e-6),
                "{rotation:?} {term}: {g} against {w}"
            );
        }
        let (got_grads, want_grads) = (got.total.backward()?, want.total.backward()?);
        for (name, var) in &vars {
            let t = var.as_tensor();
            let (g, w) = (got_grads.get(t), want_grads.get(t));
            let (Some(g), Some(w)) = (g, w) else {
                assert!(
                    g.is_none() && w.is_none(),
                    "{rotation:?}: a gradient on one side only"
                );
                continue;
            };
            let (diff, scale) = largest_difference(g, w)?;
            assert!(
                diff <= TOLERANCE * scale,
                "{rotation:?} {name}: gradients differ by {diff} (largest {scale})",
            );
        }
    }
    Ok(())
}

#[test]
fn own_class_output_of_another_label_map_is_refused() -> Result<()> {
    let cfg = ModelConfig::small();
    let (_, model) = seeded_model(&cfg, 2)?;
    let batch = synth_batch(&two_frame_objects(), 32)?;
    let images = normalise_rgb_u8(&batch.rgb)?;
    let other = batch.targets.label.zeros_like()?;
    let own = model.forward_for_label(&images, &other, true)?;
    let err = compute_losses(
        &own,
        &batch.targets,
        &[],
        &LossConfig::paper(RotationLoss::L2),
    )
    .expect_err("the output's label map is not the targets'");
    assert!(err.to_string().contains("another label map"), "{err}");
    Ok(())
}
