//! torchvision-named tensors load into the backbone; bad sets are refused with the offending names.

use crate::common::{pseudo_random, seeded_model};
use candle_core::{DType, Result, Tensor};
use convposecnn_model::{Error, ModelConfig, VGG16_CONVS, load_backbone, variable_listing};

/// The tensors a torchvision `vgg16()` state dict holds (as `candle_core::pickle` gives them),
/// at a given width divisor, including the classifier.
fn torchvision_like(divisor: usize) -> Result<Vec<(String, Tensor)>> {
    let mut out = Vec::new();
    for (i, conv) in VGG16_CONVS.iter().enumerate() {
        let c_in = if conv.index == 0 {
            3
        } else {
            conv.c_in / divisor
        };
        let c_out = conv.c_out / divisor;
        out.push((
            format!("features.{}.weight", conv.index),
            pseudo_random(&[c_out, c_in, 3, 3], i as u64, DType::F32)?,
        ));
        out.push((
            format!("features.{}.bias", conv.index),
            pseudo_random(&[c_out], 100 + i as u64, DType::F32)?,
        ));
    }
    out.push((
        "classifier.0.weight".to_string(),
        pseudo_random(&[8, 4], 7, DType::F32)?,
    ));
    out.push((
        "classifier.6.bias".to_string(),
        pseudo_random(&[10], 8, DType::F32)?,
    ));
    Ok(out)
}

#[test]
fn torchvision_named_tensors_load_into_the_backbone() -> Result<()> {
    let (varmap, _) = seeded_model(&ModelConfig::small(), 1)?;
    let tensors = torchvision_like(4)?;
    let loaded = load_backbone(&varmap, tensors.clone()).map_err(candle_core::Error::wrap)?;
    assert_eq!(loaded.len(), 26);
    let data = varmap.data().lock().expect("no poisoning in tests");
    for (name, t) in tensors.iter().filter(|(n, _)| n.starts_with("features.")) {
        let var = data[name].as_tensor();
        let diff = (var - t)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert_eq!(diff, 0.0, "{name} was not copied");
    }
    assert!(!data.keys().any(|k| k.starts_with("classifier")));
    Ok(())
}

#[test]
fn partial_or_mis_shaped_sets_name_the_offending_tensors() -> Result<()> {
    let (varmap, _) = seeded_model(&ModelConfig::small(), 1)?;
    let before = varmap.data().lock().expect("no poisoning in tests")["features.5.weight"]
        .as_tensor()
        .flatten_all()?
        .to_vec1::<f32>()?;
    let mut tensors = torchvision_like(4)?;
    tensors.retain(|(n, _)| n != "features.26.bias" && n != "features.0.weight");
    for (name, t) in tensors.iter_mut() {
        if name == "features.5.weight" {
            *t = pseudo_random(&[7, 16, 3, 3], 3, DType::F32)?;
        }
    }
    match load_backbone(&varmap, tensors) {
        Err(Error::BackboneWeights {
            missing,
            mismatched,
        }) => {
            assert_eq!(
                missing,
                vec![
                    "features.0.weight".to_string(),
                    "features.26.bias".to_string()
                ]
            );
            assert_eq!(mismatched.len(), 1);
            assert!(
                mismatched[0]
                    .starts_with("features.5.weight: expected [32, 16, 3, 3], got [7, 16, 3, 3]"),
                "{mismatched:?}"
            );
        }
        other => panic!("expected BackboneWeights, got {other:?}"),
    }
    let after = varmap.data().lock().expect("no poisoning in tests")["features.5.weight"]
        .as_tensor()
        .flatten_all()?
        .to_vec1::<f32>()?;
    assert_eq!(before, after, "a refused set must change nothing");
    // The full-width torchvision shapes do not fit the small preset either.
    let err = load_backbone(&varmap, torchvision_like(1)?).expect_err("wrong widths");
    assert!(
        err.to_string()
            .contains("features.28.weight: expected [128, 128, 3, 3], got [512, 512, 3, 3]"),
        "{err}"
    );
    Ok(())
}

#[test]
fn variable_names_and_shapes_match_the_snapshot() -> Result<()> {
    for (cfg, expected) in [
        (
            ModelConfig::small(),
            include_str!("snapshots/small_variables.txt"),
        ),
        (
            ModelConfig::full(),
            include_str!("snapshots/ycb_video_variables.txt"),
        ),
    ] {
        let varmap = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &candle_core::Device::Cpu);
        convposecnn_model::ConvPoseCnn::new(&cfg, vb)?;
        let actual = variable_listing(&varmap).join("\n");
        assert_eq!(
            actual.trim(),
            expected.trim(),
            "variable list of {:?} changed:\n{actual}",
            cfg.preset
        );
    }
    Ok(())
}
