//! Training the small preset on two synthetic 64×64 frames with three textured objects each.

use crate::common::{seeded_model, synth_batch, two_frame_objects};
use candle_core::Result;
use convposecnn_model::{
    LossConfig, ModelConfig, RotationLoss, SgdConfig, SgdMomentum, compute_losses,
    normalise_rgb_u8, trainable_vars,
};

/// Training steps; bounded so that the test runs in well under a minute.
const STEPS: usize = 40;

#[test]
fn small_preset_training_reduces_every_loss_term() -> Result<()> {
    // Dropout off: the property is that the network and its gradients fit the frames.
    let cfg = ModelConfig {
        dropout_keep: 1.0,
        ..ModelConfig::small()
    };
    let (varmap, model) = seeded_model(&cfg, 7)?;
    let batch = synth_batch(&two_frame_objects(), 64)?;
    let images = normalise_rgb_u8(&batch.rgb)?;
    let sgd_cfg = SgdConfig {
        learning_rate: 1e-3,
        momentum: 0.9,
        weight_decay: 1e-4,
        lr_step: 1000,
        lr_gamma: 0.1,
    };
    let mut sgd = SgdMomentum::new(trainable_vars(&varmap, &[]), sgd_cfg);
    let loss_cfg = LossConfig::paper(RotationLoss::L2);
    let terms = |l: &convposecnn_model::LossTerms| -> Result<[f32; 3]> {
        Ok([
            l.segmentation.to_scalar()?,
            l.vertex.to_scalar()?,
            l.rotation.to_scalar()?,
        ])
    };
    let mut first = None;
    for _ in 0..STEPS {
        let out = model.forward_t(&images, true)?;
        let loss = compute_losses(&out, &batch.targets, &[], &loss_cfg)?;
        if first.is_none() {
            first = Some(terms(&loss)?);
        }
        sgd.backward_step(&loss.total)?;
    }
    let first = first.expect("STEPS > 0");
    let out = model.forward_t(&images, false)?;
    let last = terms(&compute_losses(&out, &batch.targets, &[], &loss_cfg)?)?;
    for (name, (a, b)) in ["segmentation", "vertex", "rotation"]
        .iter()
        .zip(first.iter().zip(last))
    {
        assert!(
            b.is_finite() && b < 0.8 * a,
            "{name} loss {a} -> {b} (all: {first:?} -> {last:?})"
        );
    }
    Ok(())
}
