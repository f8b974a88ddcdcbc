//! Training the small preset from scratch on two synthetic 64×64 frames with three textured
//! objects each, until it segments every object class and regresses its orientation.

use crate::common::{SynthBatch, SynthObject, seeded_model_on, synth_batch, two_frame_objects};
use candle_core::{DType, Device, Result, Tensor};
use convposecnn_model::loss::gather_class_channels;
use convposecnn_model::{
    LossConfig, ModelConfig, RotationLoss, SgdConfig, SgdMomentum, TargetTensors, compute_losses,
    normalise_rgb_u8, trainable_vars,
};
use std::collections::BTreeMap;

/// Training steps; bounded so that the test runs in well under a minute.
const STEPS: usize = 250;

/// Intersection over union of prediction and ground truth, per class present in the ground truth.
fn iou_per_class(pred: &[u32], truth: &[u32]) -> BTreeMap<u32, f64> {
    let mut counts: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
    for &t in truth.iter().filter(|&&t| t > 0) {
        counts.entry(t).or_default();
    }
    for (&p, &t) in pred.iter().zip(truth) {
        for (&class, (inter, union)) in counts.iter_mut() {
            let (in_p, in_t) = (p == class, t == class);
            *inter += usize::from(in_p && in_t);
            *union += usize::from(in_p || in_t);
        }
    }
    counts
        .into_iter()
        .map(|(c, (i, u))| (c, i as f64 / u.max(1) as f64))
        .collect()
}

/// Mean angle in degrees between the ground-truth class's predicted quaternion and the target,
/// over object pixels, sign-invariant.
fn mean_angular_error_deg(quaternion: &Tensor, targets: &TargetTensors) -> Result<f64> {
    let pred = gather_class_channels(quaternion, &targets.label, 4)?;
    let (b, _, h, w) = pred.dims4()?;
    let pred = pred.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let gt = targets
        .quaternion
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1::<f64>()?;
    let label = targets.label.flatten_all()?.to_vec1::<u32>()?;
    let n = h * w;
    let (mut sum, mut count) = (0.0, 0usize);
    for bi in 0..b {
        for p in 0..n {
            if label[bi * n + p] == 0 {
                continue;
            }
            let at = |v: &[f64], k: usize| v[(bi * 4 + k) * n + p];
            let norm = (0..4).map(|k| at(&pred, k).powi(2)).sum::<f64>().sqrt();
            let dot = (0..4).map(|k| at(&pred, k) * at(&gt, k)).sum::<f64>() / norm.max(1e-12);
            sum += 2.0 * dot.abs().min(1.0).acos().to_degrees();
            count += 1;
        }
    }
    Ok(sum / count.max(1) as f64)
}

/// [`STEPS`] steps of momentum SGD (lr 0.005) with the paper's losses and the raw L2 on `batch`;
/// returns the trained network's inference-mode outputs on it.
fn train_with_l2(
    varmap: &candle_nn::VarMap,
    model: &convposecnn_model::ConvPoseCnn,
    batch: &SynthBatch,
) -> Result<convposecnn_model::ModelOutput> {
    let images = normalise_rgb_u8(&batch.rgb)?;
    let sgd_cfg = SgdConfig {
        learning_rate: 5e-3,
        momentum: 0.9,
        weight_decay: 1e-4,
        lr_step: 1000,
        lr_gamma: 0.1,
    };
    let mut sgd = SgdMomentum::new(trainable_vars(varmap, &[]), sgd_cfg);
    let loss_cfg = LossConfig::paper(RotationLoss::L2);
    for _ in 0..STEPS {
        let out = model.forward_t(&images, true)?;
        let loss = compute_losses(&out, &batch.targets, &[], &loss_cfg)?;
        sgd.backward_step(&loss.total)?;
    }
    model.forward_t(&images, false)
}

#[test]
fn small_preset_overfits_two_synthetic_frames() -> Result<()> {
    if !crate::common::run_slow_tests("small_preset_overfits_two_synthetic_frames") {
        return Ok(());
    }
    overfits_on(&Device::Cpu)
}

/// Trains on `device` and checks the fit; the CUDA tests call it with the GPU.
pub(crate) fn overfits_on(device: &Device) -> Result<()> {
    // Dropout off: the property is that the network and its gradients fit the frames. From
    // scratch (He init, unit-scale inputs) lr 0.005 with momentum 0.9 converges in 250 steps.
    // The raw L2 on the quaternions is not scale-invariant, so its gradients into the shared
    // backbone do not fade as the norms grow: at lr 0.01 its loss oscillates and segmentation
    // lags (0.02 diverges), at 0.004 to 0.006 every class passes with the smallest IoU 0.90-0.92.
    // The smallest object (class 21) oscillates around 0.9 from step to step, and rounding moves
    // where it stops: after 250 steps its IoU was 0.925 with im2col everywhere, 0.911 with
    // Winograd on every 3×3 layer and 0.880 with the default mix (0.872 after 300 steps with
    // im2col), so the bound is 0.85; a wrong gradient leaves it far below.
    let cfg = ModelConfig {
        dropout_keep: 1.0,
        ..ModelConfig::small()
    };
    let (varmap, model) = seeded_model_on(&cfg, 7, device)?;
    let batch = synth_batch(&two_frame_objects(), 64)?.to_device(device)?;
    let out = train_with_l2(&varmap, &model, &batch)?;
    let pred = out.seg_logits.argmax(1)?.flatten_all()?.to_vec1::<u32>()?;
    let truth = batch.targets.label.flatten_all()?.to_vec1::<u32>()?;
    let ious = iou_per_class(&pred, &truth);
    let angle = mean_angular_error_deg(
        out.quaternion.as_ref().expect("dense quaternions"),
        &batch.targets,
    )?;
    assert_eq!(ious.keys().copied().collect::<Vec<_>>(), [1, 5, 16, 21]);
    for (class, iou) in &ious {
        assert!(*iou > 0.85, "class {class}: IoU {iou:.3} (all: {ious:?})");
    }
    assert!(
        angle < 10.0,
        "mean angular error {angle:.2}° on object pixels"
    );
    Ok(())
}

/// Mean raw norm of class `class`'s predicted quaternions over its ground-truth pixels.
fn mean_raw_norm(quaternion: &Tensor, targets: &TargetTensors, class: u32) -> Result<f64> {
    let pred = gather_class_channels(quaternion, &targets.label, 4)?;
    let (b, _, h, w) = pred.dims4()?;
    let pred = pred.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let label = targets.label.flatten_all()?.to_vec1::<u32>()?;
    let n = h * w;
    let (mut sum, mut count) = (0.0, 0usize);
    for bi in 0..b {
        for p in (0..n).filter(|&p| label[bi * n + p] == class) {
            let norm2: f64 = (0..4).map(|k| pred[(bi * 4 + k) * n + p].powi(2)).sum();
            sum += norm2.sqrt();
            count += 1;
        }
    }
    Ok(sum / count.max(1) as f64)
}

/// The paper's mechanism for norm weighting ("Final Results"): where the network cannot tell two
/// targets apart, the raw-output L2 pulls it to their mean, whose norm is below 1. Two identical
/// images (so identical outputs) disagree on the orientation of class 1 by 180° (orthogonal
/// quaternions, whose mean has norm √½) and agree on class 5; after training, class 1's raw norm
/// is near √½ and class 5's near 1. An L2 on the normalised output would leave the norm free.
#[test]
fn raw_l2_gives_ambiguous_pixels_a_short_quaternion() -> Result<()> {
    if !crate::common::run_slow_tests("raw_l2_gives_ambiguous_pixels_a_short_quaternion") {
        return Ok(());
    }
    let cfg = ModelConfig {
        dropout_keep: 1.0,
        ..ModelConfig::small()
    };
    let (varmap, model) = seeded_model_on(&cfg, 11, &Device::Cpu)?;
    let frame = |class_1_wxyz: [f32; 4]| {
        vec![
            SynthObject {
                class_id: 1,
                centre: (20.0, 20.0),
                half: (12.0, 12.0),
                disk: true,
                depth_m: 0.8,
                wxyz: class_1_wxyz,
                colour: [220.0, 40.0, 40.0],
            },
            SynthObject {
                class_id: 5,
                centre: (44.0, 44.0),
                half: (12.0, 10.0),
                disk: false,
                depth_m: 1.0,
                wxyz: [0.5, -0.5, 0.5, 0.5],
                colour: [40.0, 200.0, 60.0],
            },
        ]
    };
    let batch = synth_batch(
        &[frame([1.0, 0.0, 0.0, 0.0]), frame([0.0, 1.0, 0.0, 0.0])],
        64,
    )?;
    let out = train_with_l2(&varmap, &model, &batch)?;
    let ambiguous = mean_raw_norm(
        out.quaternion.as_ref().expect("dense quaternions"),
        &batch.targets,
        1,
    )?;
    let consistent = mean_raw_norm(
        out.quaternion.as_ref().expect("dense quaternions"),
        &batch.targets,
        5,
    )?;
    let half = std::f64::consts::FRAC_1_SQRT_2;
    assert!(
        (ambiguous - half).abs() < 0.1,
        "class 1 (targets 180° apart): mean raw norm {ambiguous:.3}, expected about {half:.3}"
    );
    assert!(
        (consistent - 1.0).abs() < 0.1,
        "class 5 (one target): mean raw norm {consistent:.3}, expected about 1"
    );
    Ok(())
}
