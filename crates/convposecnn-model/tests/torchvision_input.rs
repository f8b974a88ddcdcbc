//! Input normalisations: torchvision's reproduces torchvision's preprocessing and VGG16 conv1
//! features, PoseCNN's is unchanged, and checkpoints keep the one the weights were trained with.

use crate::common::{pseudo_random, seeded_model};
use candle_core::{DType, Device, Result, Tensor};
use convposecnn_model::{
    ConvPoseCnn, InputNormalisation, ModelConfig, checkpoint_from_bytes, checkpoint_to_bytes,
    load_backbone, normalise_rgb, normalise_rgb_u8,
};
use std::collections::{BTreeMap, HashMap};

/// Written by `tests/fixtures/make_torchvision_fixture.py` (torchvision's `ToTensor`, `Normalize`
/// with the ImageNet mean and std, and `vgg16().features[:4]` with seeded weights).
const FIXTURE: &[u8] = include_bytes!("fixtures/torchvision_vgg16_conv1.safetensors");

/// |ours − torchvision's| allowed on the conv1_2 features, absolute; their largest value is 1.58.
const FEATURE_TOLERANCE: f32 = 1e-4;
/// |ours − torchvision's| allowed on the normalised input, absolute (values within ±2.7).
const INPUT_TOLERANCE: f32 = 1e-6;

fn fixture() -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load_buffer(FIXTURE, &Device::Cpu)
}

/// The fixture's `image` `[H, W, 3]` u8 as `[1, 3, H, W]`, the layout the normaliser takes.
fn fixture_image(fixture: &HashMap<String, Tensor>) -> Result<Tensor> {
    fixture["image"]
        .permute((2, 0, 1))?
        .unsqueeze(0)?
        .contiguous()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
    assert_eq!(a.dims(), b.dims());
    (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
}

/// The full-width network with the fixture's conv1_1 and conv1_2 loaded through
/// `load_backbone`, the path `Network::load_vgg16` takes; every other backbone tensor is the
/// model's own seeded value, which conv1_2's output does not depend on.
fn model_with_fixture_conv1(fixture: &HashMap<String, Tensor>) -> Result<ConvPoseCnn> {
    let (varmap, model) = seeded_model(&ModelConfig::full(), 1)?;
    let mut tensors: BTreeMap<String, Tensor> = {
        let data = varmap.data().lock().expect("no poisoning in tests");
        data.iter()
            .filter(|(name, _)| name.starts_with("features."))
            .map(|(name, var)| Ok((name.clone(), var.as_tensor().copy()?)))
            .collect::<Result<_>>()?
    };
    for name in [
        "features.0.weight",
        "features.0.bias",
        "features.2.weight",
        "features.2.bias",
    ] {
        tensors.insert(name.to_string(), fixture[name].clone());
    }
    load_backbone(&varmap, tensors).map_err(candle_core::Error::wrap)?;
    Ok(model)
}

#[test]
fn torchvision_normalisation_matches_torchvision_transforms() -> Result<()> {
    let fixture = fixture()?;
    let image = fixture_image(&fixture)?;
    assert_eq!(image.dtype(), DType::U8);
    let ours = normalise_rgb(&image, InputNormalisation::Torchvision)?;
    let diff = max_abs_diff(&ours, &fixture["input"])?;
    assert!(
        diff <= INPUT_TOLERANCE,
        "normalised input differs by {diff}"
    );
    // Float pixel values in 0..255 normalise as the same u8 values do.
    let from_f32 = normalise_rgb(
        &image.to_dtype(DType::F32)?,
        InputNormalisation::Torchvision,
    )?;
    assert_eq!(max_abs_diff(&from_f32, &ours)?, 0.0);
    Ok(())
}

#[test]
fn conv1_2_features_match_torchvision_vgg16_on_torchvision_normalised_input() -> Result<()> {
    let fixture = fixture()?;
    let model = model_with_fixture_conv1(&fixture)?;
    let image = fixture_image(&fixture)?;
    let expected = &fixture["output"];

    // What `Network::load_vgg16` does after `load_backbone`.
    model.set_input_normalisation(InputNormalisation::Torchvision);
    let ours = model
        .backbone()
        .forward_through(&model.normalise(&image)?, 2)?;
    let diff = max_abs_diff(&ours, expected)?;
    assert!(
        diff <= FEATURE_TOLERANCE,
        "conv1_2 features differ from torchvision's by {diff}"
    );

    // The fixture tells the normalisations apart: PoseCNN's (BGR, no std) is far off.
    model.set_input_normalisation(InputNormalisation::PoseCnn);
    let posecnn = model
        .backbone()
        .forward_through(&model.normalise(&image)?, 2)?;
    let diff = max_abs_diff(&posecnn, expected)?;
    assert!(
        diff > 100.0 * FEATURE_TOLERANCE,
        "PoseCNN's normalisation should not reproduce torchvision's features (differs by {diff})"
    );
    Ok(())
}

#[test]
fn posecnn_normalisation_is_bgr_minus_pixel_means_over_255() -> Result<()> {
    let rgb = pseudo_random(&[2, 3, 5, 7], 11, DType::F32)?
        .affine(127.5, 127.5)?
        .round()?;
    // The normalisation as it was before torchvision's was added, written out.
    let bgr = rgb.index_select(&Tensor::new(&[2u32, 1, 0], &Device::Cpu)?, 1)?;
    let means =
        Tensor::new(&[102.9801f32, 115.9465, 122.7717], &Device::Cpu)?.reshape((1, 3, 1, 1))?;
    let before = (bgr.broadcast_sub(&means)? / 255.0)?;
    let bits = |t: &Tensor| -> Result<Vec<u32>> {
        Ok(t.flatten_all()?
            .to_vec1::<f32>()?
            .into_iter()
            .map(f32::to_bits)
            .collect())
    };
    let (_, model) = seeded_model(&ModelConfig::small(), 1)?;
    assert_eq!(
        model.input_normalisation(),
        InputNormalisation::PoseCnn,
        "the presets keep PoseCNN's normalisation"
    );
    assert_eq!(
        ModelConfig::full().input_normalisation,
        InputNormalisation::PoseCnn
    );
    assert_eq!(bits(&normalise_rgb_u8(&rgb)?)?, bits(&before)?);
    assert_eq!(
        bits(&normalise_rgb(&rgb, InputNormalisation::PoseCnn)?)?,
        bits(&before)?
    );
    assert_eq!(bits(&model.normalise(&rgb)?)?, bits(&before)?);
    Ok(())
}

#[test]
fn a_checkpoint_keeps_the_input_normalisation_and_old_ones_read_as_posecnn() -> Result<()> {
    let preset = ModelConfig::small();
    let (varmap, model) = seeded_model(&preset, 4)?;
    model.set_input_normalisation(InputNormalisation::Torchvision);
    assert_eq!(
        model.config(),
        &ModelConfig {
            input_normalisation: InputNormalisation::Torchvision,
            ..preset.clone()
        }
    );
    let bytes =
        checkpoint_to_bytes(&varmap, None, 5, model.config()).map_err(candle_core::Error::wrap)?;

    // A network built from the preset (as eval and infer build it) takes the weights and learns
    // their normalisation from the checkpoint.
    let ckpt =
        checkpoint_from_bytes(&bytes, &preset, &Device::Cpu).map_err(candle_core::Error::wrap)?;
    assert_eq!(
        ckpt.config.input_normalisation,
        InputNormalisation::Torchvision
    );
    let (fresh_map, fresh) = seeded_model(&preset, 9)?;
    ckpt.restore(&fresh_map, None)
        .map_err(candle_core::Error::wrap)?;
    fresh.set_input_normalisation(ckpt.config.input_normalisation);
    assert_eq!(fresh.config(), model.config());
    let rgb = pseudo_random(&[1, 3, 4, 4], 2, DType::F32)?.affine(127.5, 127.5)?;
    assert_eq!(
        max_abs_diff(&fresh.normalise(&rgb)?, &model.normalise(&rgb)?)?,
        0.0
    );

    // A checkpoint written before the field existed: the same config JSON without it.
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).expect("a valid header");
    let mut metadata = header
        .metadata()
        .clone()
        .expect("checkpoints carry metadata");
    let mut config: serde_json::Value =
        serde_json::from_str(&metadata["config"]).expect("config JSON");
    let removed = config
        .as_object_mut()
        .and_then(|c| c.remove("input_normalisation"));
    assert_eq!(removed, Some(serde_json::json!("Torchvision")));
    metadata.insert("config".to_string(), config.to_string());
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    let old = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(metadata))
        .expect("serialising");
    let old =
        checkpoint_from_bytes(&old, &preset, &Device::Cpu).map_err(candle_core::Error::wrap)?;
    assert_eq!(old.config.input_normalisation, InputNormalisation::PoseCnn);
    assert_eq!(old.config, preset);
    assert_eq!(old.step, 5);
    Ok(())
}
