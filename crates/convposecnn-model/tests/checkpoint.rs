//! Checkpoint round trips: weights, momentum and step come back bit-identical.

use crate::common::{pseudo_random, seeded_model, synth_batch, two_frame_objects};
use candle_core::{DType, Device, Result, Tensor};
use convposecnn_model::{
    Error, LossConfig, ModelConfig, RotationLoss, SgdConfig, SgdMomentum, checkpoint_from_bytes,
    checkpoint_to_bytes, compute_losses, normalise_rgb_u8, trainable_vars,
};
use std::collections::BTreeMap;

fn bits(t: &Tensor) -> Result<Vec<u32>> {
    Ok(t.flatten_all()?
        .to_vec1::<f32>()?
        .into_iter()
        .map(f32::to_bits)
        .collect())
}

fn all_bits(map: &BTreeMap<String, Tensor>) -> Result<BTreeMap<String, Vec<u32>>> {
    map.iter().map(|(n, t)| Ok((n.clone(), bits(t)?))).collect()
}

#[test]
fn round_trip_restores_weights_momentum_and_step_bit_identically() -> Result<()> {
    let cfg = ModelConfig::small();
    let (varmap, model) = seeded_model(&cfg, 3)?;
    let batch = synth_batch(&two_frame_objects(), 32)?;
    let images = normalise_rgb_u8(&batch.rgb)?;
    let mut sgd = SgdMomentum::new(
        trainable_vars(&varmap, &["features.0"]),
        SgdConfig::posecnn(),
    );
    for _ in 0..2 {
        let out = model.forward_t(&images, true)?;
        let loss = compute_losses(
            &out,
            &batch.targets,
            &[],
            &LossConfig::paper(RotationLoss::Qloss),
        )?;
        sgd.backward_step(&loss.total)?;
    }
    assert!(
        !sgd.velocity().contains_key("features.0.weight"),
        "frozen variables get no momentum"
    );
    assert!(sgd.velocity().contains_key("features.2.weight"));
    let bytes = checkpoint_to_bytes(&varmap, Some(&sgd), sgd.step_count(), &cfg)
        .map_err(candle_core::Error::wrap)?;
    let ckpt =
        checkpoint_from_bytes(&bytes, &cfg, &Device::Cpu).map_err(candle_core::Error::wrap)?;
    assert_eq!(ckpt.step, 2);

    let (fresh_map, _) = seeded_model(&cfg, 99)?;
    let mut fresh_sgd = SgdMomentum::new(
        trainable_vars(&fresh_map, &["features.0"]),
        SgdConfig::posecnn(),
    );
    ckpt.restore(&fresh_map, Some(&mut fresh_sgd))
        .map_err(candle_core::Error::wrap)?;
    let snapshot = |m: &candle_nn::VarMap| -> BTreeMap<String, Tensor> {
        let data = m.data().lock().expect("no poisoning in tests");
        data.iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect()
    };
    assert_eq!(
        all_bits(&snapshot(&varmap))?,
        all_bits(&snapshot(&fresh_map))?
    );
    assert_eq!(all_bits(sgd.velocity())?, all_bits(fresh_sgd.velocity())?);
    assert_eq!(fresh_sgd.step_count(), 2);
    Ok(())
}

#[test]
fn checkpoint_of_another_preset_is_refused() -> Result<()> {
    let cfg = ModelConfig::small();
    let (varmap, _) = seeded_model(&cfg, 3)?;
    let bytes = checkpoint_to_bytes(&varmap, None, 0, &cfg).map_err(candle_core::Error::wrap)?;
    match checkpoint_from_bytes(&bytes, &ModelConfig::full(), &Device::Cpu) {
        Err(e @ Error::PresetMismatch { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("`small`") && msg.contains("`full`"), "{msg}");
        }
        other => panic!("expected a preset mismatch, got {other:?}"),
    }
    let garbage = pseudo_random(&[16], 1, DType::F32)?.to_vec1::<f32>()?;
    let garbage: Vec<u8> = garbage.iter().flat_map(|v| v.to_le_bytes()).collect();
    assert!(matches!(
        checkpoint_from_bytes(&garbage, &cfg, &Device::Cpu),
        Err(Error::InvalidCheckpoint { .. })
    ));
    Ok(())
}

#[test]
fn one_state_serialises_to_one_byte_sequence_with_sorted_metadata() -> Result<()> {
    let cfg = ModelConfig::small();
    let (varmap, _) = seeded_model(&cfg, 3)?;
    let encode = || checkpoint_to_bytes(&varmap, None, 7, &cfg).map_err(candle_core::Error::wrap);
    let first = encode()?;
    // Each call builds a new metadata map with its own hash seed, so a few calls would show an
    // order that follows the hash.
    for _ in 0..8 {
        assert!(encode()? == first, "one state gave two byte sequences");
    }
    let header_len = u64::from_le_bytes(first[..8].try_into().expect("8 bytes")) as usize;
    assert_eq!(header_len % 8, 0);
    let header = std::str::from_utf8(&first[8..8 + header_len]).expect("a UTF-8 header");
    let at = |key: &str| header.find(&format!("\"{key}\":")).expect(key);
    assert!(
        at("config") < at("format") && at("format") < at("preset") && at("preset") < at("step")
    );
    let ckpt =
        checkpoint_from_bytes(&first, &cfg, &Device::Cpu).map_err(candle_core::Error::wrap)?;
    assert_eq!(ckpt.step, 7);
    Ok(())
}

#[test]
fn a_checkpoint_with_a_flipped_data_byte_is_refused_as_damaged() -> Result<()> {
    let cfg = ModelConfig::small();
    let (varmap, _) = seeded_model(&cfg, 3)?;
    let bytes = checkpoint_to_bytes(&varmap, None, 7, &cfg).map_err(candle_core::Error::wrap)?;
    let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let data_len = bytes.len() - 8 - header_len;
    // One bit in the first, a middle and the last byte of the data section, each on its own.
    for offset in [0, data_len / 2, data_len - 1] {
        let mut damaged = bytes.clone();
        damaged[8 + header_len + offset] ^= 0x10;
        match checkpoint_from_bytes(&damaged, &cfg, &Device::Cpu) {
            Err(e @ Error::InvalidCheckpoint { .. }) => {
                assert!(e.to_string().contains("damaged"), "{e}");
            }
            other => panic!("byte {offset} flipped: expected a damaged checkpoint, got {other:?}"),
        }
    }
    // The checksum is over the bytes, so it tells every single-word change apart.
    use convposecnn_model::checkpoint::data_checksum;
    assert_ne!(data_checksum(&[1, 0, 0]), data_checksum(&[1, 0]));
    assert_ne!(data_checksum(&[0; 9]), data_checksum(&[0; 8]));
    assert!(checkpoint_from_bytes(&bytes, &cfg, &Device::Cpu).is_ok());
    Ok(())
}

#[test]
fn presets_are_spelt_small_and_full_but_checkpoints_keep_their_stored_tags() -> Result<()> {
    use convposecnn_model::Preset;
    for (preset, name) in [(Preset::Small, "small"), (Preset::Full, "full")] {
        assert_eq!(preset.to_string(), name);
        assert_eq!(name.parse::<Preset>().ok(), Some(preset));
        assert_eq!(
            serde_json::to_string(&preset).map_err(candle_core::Error::wrap)?,
            format!("\"{name}\"")
        );
        assert_eq!(ModelConfig::for_preset(preset).preset, preset);
    }
    match "ycb_video".parse::<Preset>() {
        Err(e @ Error::InvalidPreset { .. }) => {
            assert!(e.to_string().contains("expected `small` or `full`"), "{e}");
        }
        other => panic!("expected an invalid preset, got {other:?}"),
    }
    // The file format: metadata `preset` and the config JSON's `preset` as first written. The
    // varmap is empty: only the header matters here, and an empty one loads into an empty one.
    for (cfg, tag, config_tag) in [
        (ModelConfig::small(), "small", "\"preset\":\"Small\""),
        (ModelConfig::full(), "ycb_video", "\"preset\":\"YcbVideo\""),
    ] {
        let varmap = candle_nn::VarMap::new();
        let bytes =
            checkpoint_to_bytes(&varmap, None, 0, &cfg).map_err(candle_core::Error::wrap)?;
        let (_, header) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(candle_core::Error::wrap)?;
        let metadata = header.metadata().clone().unwrap_or_default();
        assert_eq!(metadata.get("preset").map(String::as_str), Some(tag));
        let config = metadata.get("config").cloned().unwrap_or_default();
        assert!(config.starts_with(&format!("{{{config_tag},")), "{config}");
        let back =
            checkpoint_from_bytes(&bytes, &cfg, &Device::Cpu).map_err(candle_core::Error::wrap)?;
        assert_eq!(back.config, cfg);
    }
    Ok(())
}

#[test]
fn the_segmentation_score_is_recorded_only_when_linear() -> Result<()> {
    use convposecnn_model::SegmentationScore;
    let relu = ModelConfig::small();
    let linear = ModelConfig {
        seg_score: SegmentationScore::Linear,
        ..ModelConfig::small()
    };
    // PoseCNN's ReLU leaves the checkpoint configuration as it was before the choice existed.
    let relu_json = serde_json::to_string(&relu).map_err(candle_core::Error::wrap)?;
    assert!(!relu_json.contains("seg_score"), "{relu_json}");
    let linear_json = serde_json::to_string(&linear).map_err(candle_core::Error::wrap)?;
    assert!(
        linear_json.contains("\"seg_score\":\"linear\""),
        "{linear_json}"
    );
    let back: ModelConfig = serde_json::from_str(&linear_json).map_err(candle_core::Error::wrap)?;
    assert_eq!(back.seg_score, SegmentationScore::Linear);
    assert_eq!(
        "linear".parse::<SegmentationScore>().ok(),
        Some(SegmentationScore::Linear)
    );
    assert!("tanh".parse::<SegmentationScore>().is_err());

    Ok(())
}
