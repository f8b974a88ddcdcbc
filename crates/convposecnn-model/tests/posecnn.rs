//! PoseCNN's RoI head: the small preset overfits two synthetic frames on ground-truth RoIs, and a
//! checkpoint of either architecture refuses to load as the other.

use crate::common::{pseudo_random, seeded_model, synth_batch, two_frame_objects};
use candle_core::{DType, Device, Result};
use convposecnn_model::ops::roi_pool::Roi;
use convposecnn_model::{
    Architecture, LossConfig, ModelConfig, Preset, RotationLoss, SgdConfig, SgdMomentum,
    ShapeMatchObject, checkpoint_from_bytes, checkpoint_to_bytes, compute_losses, normalise_rgb_u8,
    trainable_vars,
};

/// Training steps; bounded so that the test runs in well under a minute.
const STEPS: usize = 120;

/// The angle in degrees between two quaternions (w, x, y, z), sign-invariant.
fn angle_deg(a: &[f32], b: [f32; 4]) -> f64 {
    let norm = |q: &[f32]| q.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(y))
        .sum();
    2.0 * (dot.abs() / (norm(a) * norm(&b)).max(1e-12))
        .min(1.0)
        .acos()
        .to_degrees()
}

#[test]
fn small_posecnn_overfits_the_orientations_of_two_synthetic_frames() -> Result<()> {
    if !crate::common::run_slow_tests(
        "small_posecnn_overfits_the_orientations_of_two_synthetic_frames",
    ) {
        return Ok(());
    }
    let cfg = ModelConfig::for_architecture(Preset::Small, Architecture::PoseCnn);
    let (varmap, model) = seeded_model(&cfg, 11)?;
    let frames = two_frame_objects();
    let batch = synth_batch(&frames, 64)?;
    let images = normalise_rgb_u8(&batch.rgb)?;
    // Ground-truth RoIs (the objects' boxes) and ShapeMatch targets, one per object.
    let points = (pseudo_random(&[40, 3], 3, DType::F32)? * 0.05)?;
    let mut rois = Vec::new();
    let mut objects = Vec::new();
    for (i, frame) in frames.iter().enumerate() {
        for o in frame {
            rois.push(Roi {
                batch: i,
                x1: o.centre.0 - o.half.0,
                y1: o.centre.1 - o.half.1,
                x2: o.centre.0 + o.half.0,
                y2: o.centre.1 + o.half.1,
            });
            objects.push(ShapeMatchObject {
                batch_index: i,
                class_id: o.class_id,
                gt_wxyz: o.wxyz,
                points: points.clone(),
                max_extent_m: 0.1,
                symmetric: false,
                roi: Some(rois.len() - 1),
            });
        }
    }
    let mut sgd = SgdMomentum::new(
        trainable_vars(&varmap, &[]),
        SgdConfig {
            learning_rate: 1e-3,
            momentum: 0.9,
            weight_decay: 1e-4,
            lr_step: 1000,
            lr_gamma: 0.1,
        },
    );
    let loss_cfg = LossConfig::paper(RotationLoss::ShapeMatchPosecnn);
    let mut first_rotation = None;
    for _ in 0..STEPS {
        let mut out = model.forward_t(&images, true)?;
        assert!(out.quaternion.is_none(), "PoseCNN has no dense quaternions");
        let features = out.features.clone().expect("PoseCNN keeps its features");
        out.roi_quaternion = Some(model.roi_quaternions(&features, &rois, true)?);
        let loss = compute_losses(&out, &batch.targets, &objects, &loss_cfg)?;
        first_rotation.get_or_insert(loss.rotation.to_scalar::<f32>()?);
        sgd.backward_step(&loss.total)?;
    }
    let out = model.forward_t(&images, false)?;
    let features = out.features.expect("features");
    let q = model
        .roi_quaternions(&features, &rois, false)?
        .to_device(&Device::Cpu)?
        .to_vec2::<f32>()?;
    assert_eq!(q.len(), rois.len());
    assert_eq!(q[0].len(), 4 * cfg.num_classes);
    let errors: Vec<f64> = objects
        .iter()
        .map(|o| {
            let c = 4 * o.class_id as usize;
            angle_deg(&q[o.roi.expect("a RoI")][c..c + 4], o.gt_wxyz)
        })
        .collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    assert!(
        mean < 10.0,
        "mean orientation error {mean:.2}° ({errors:?})"
    );
    assert!(first_rotation.expect("a step") > 0.0);
    Ok(())
}

#[test]
fn a_checkpoint_refuses_to_load_as_the_other_architecture() -> Result<()> {
    let posecnn = ModelConfig::for_architecture(Preset::Small, Architecture::PoseCnn);
    let convposecnn = ModelConfig::small();
    for (written, read) in [(&posecnn, &convposecnn), (&convposecnn, &posecnn)] {
        let (varmap, _) = seeded_model(written, 1)?;
        let bytes =
            checkpoint_to_bytes(&varmap, None, 3, written).map_err(candle_core::Error::wrap)?;
        let message = checkpoint_from_bytes(&bytes, read, &Device::Cpu)
            .map(|_| ())
            .expect_err("the other architecture")
            .to_string();
        assert!(
            message.contains(written.architecture.name())
                && message.contains(read.architecture.name()),
            "{message}"
        );
        // Its own architecture takes it.
        assert!(checkpoint_from_bytes(&bytes, written, &Device::Cpu).is_ok());
    }
    // A ConvPoseCNN configuration writes no architecture field: its checkpoints are unchanged.
    let json = serde_json::to_string(&convposecnn).map_err(candle_core::Error::wrap)?;
    assert!(
        !json.contains("architecture") && !json.contains("roi_fc_units"),
        "{json}"
    );
    Ok(())
}

#[test]
fn vgg16s_classifier_fills_fc6_and_fc7_where_the_shapes_match() -> Result<()> {
    // A PoseCNN whose pooled width matches a made-up classifier: the small preset pools 7·7·128.
    let cfg = ModelConfig::for_architecture(Preset::Small, Architecture::PoseCnn);
    let (varmap, _) = seeded_model(&cfg, 2)?;
    let units = cfg.roi_fc_units.expect("PoseCNN has fc widths");
    let pooled = 7 * 7 * 128;
    let tensors = vec![
        (
            "classifier.0.weight".to_string(),
            pseudo_random(&[units, pooled], 1, DType::F32)?,
        ),
        (
            "classifier.0.bias".to_string(),
            pseudo_random(&[units], 2, DType::F32)?,
        ),
        // fc7's weight has the wrong shape: it keeps its initialisation.
        (
            "classifier.3.weight".to_string(),
            pseudo_random(&[units, 7], 3, DType::F32)?,
        ),
        (
            "classifier.3.bias".to_string(),
            pseudo_random(&[units], 4, DType::F32)?,
        ),
        (
            "classifier.6.bias".to_string(),
            pseudo_random(&[1000], 5, DType::F32)?,
        ),
    ];
    let before = varmap.data().lock().expect("no poisoning")["fc7.weight"]
        .as_tensor()
        .copy()?;
    let loaded =
        convposecnn_model::load_classifier(&varmap, &tensors).map_err(candle_core::Error::wrap)?;
    assert_eq!(loaded, ["fc6.weight", "fc6.bias", "fc7.bias"]);
    let data = varmap.data().lock().expect("no poisoning");
    let same = |a: &candle_core::Tensor, b: &candle_core::Tensor| -> Result<bool> {
        Ok((a - b)?.abs()?.max_all()?.to_scalar::<f32>()? == 0.0)
    };
    assert!(same(data["fc6.weight"].as_tensor(), &tensors[0].1)?);
    assert!(same(data["fc7.bias"].as_tensor(), &tensors[3].1)?);
    assert!(same(data["fc7.weight"].as_tensor(), &before)?);
    // A ConvPoseCNN has no fc layers: nothing is loaded.
    let (dense, _) = seeded_model(&ModelConfig::small(), 2)?;
    assert!(
        convposecnn_model::load_classifier(&dense, &tensors)
            .map_err(candle_core::Error::wrap)?
            .is_empty()
    );
    Ok(())
}
