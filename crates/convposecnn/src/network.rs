//! The network as the pipeline uses it: building or loading it, and running it on RGB images into [`DenseFields`].

use crate::atomic::write_atomic;
use crate::error::{Error, Result};
use crate::estimate::DenseFields;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use convposecnn_model::ops::roi_pool::Roi;
use convposecnn_model::{
    ClassChannels, ConvPoseCnn, InputNormalisation, ModelConfig, ModelOutput, SgdMomentum,
};
use image::RgbImage;
use std::path::Path;
use std::str::FromStr;

/// The candle device of a [`DeviceKind`].
pub fn device(kind: DeviceKind) -> Result<Device> {
    match kind {
        DeviceKind::Cpu => Ok(Device::Cpu),
        DeviceKind::Cuda => Device::new_cuda(0).map_err(|e| Error::Model {
            context: if cfg!(feature = "cuda") {
                "opening CUDA device 0 (is an NVIDIA GPU and its driver present?)".into()
            } else {
                "opening CUDA device 0: this build has no CUDA support; rebuild with `--features cuda`"
                    .into()
            },
            source: e.into(),
        }),
    }
}

/// Wraps a model error with what was being done.
pub(crate) fn model_err(context: impl Into<String>) -> impl FnOnce(candle_core::Error) -> Error {
    let context = context.into();
    move |e| Error::Model {
        context,
        source: e.into(),
    }
}

/// The network with its variables, on one device.
///
/// Images of any size are zero-padded at the right and bottom to a multiple of 16, as PoseCNN does,
/// and the outputs are cropped back to the image.
pub struct Network {
    /// The layers.
    pub model: ConvPoseCnn,
    /// Every variable, by name.
    pub varmap: VarMap,
    /// Where the network runs.
    pub device: Device,
}

impl std::fmt::Debug for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Network")
            .field("config", self.model.config())
            .finish_non_exhaustive()
    }
}

impl Network {
    /// A freshly initialised network (He-normal weights from `seed`).
    pub fn new(config: &ModelConfig, device: &Device, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let model = ConvPoseCnn::new(config, vb).map_err(model_err("building the network"))?;
        convposecnn_model::initialise_seeded(&varmap, seed).map_err(|source| Error::Model {
            context: "initialising the weights".into(),
            source,
        })?;
        Ok(Self {
            model,
            varmap,
            device: device.clone(),
        })
    }

    /// The number of scalar parameters.
    pub fn parameter_count(&self) -> usize {
        let data = self.varmap.data().lock().unwrap_or_else(|p| p.into_inner());
        data.values().map(|v| v.elem_count()).sum()
    }

    /// Loads weights (and, when given, optimiser state) from a checkpoint file, and takes on the
    /// input normalisation it records; returns its step.
    pub fn load_checkpoint(&self, path: &Path, optimizer: Option<&mut SgdMomentum>) -> Result<u64> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let checkpoint =
            convposecnn_model::checkpoint_from_bytes(&bytes, self.model.config(), &self.device)
                .map_err(|source| Error::Model {
                    context: format!("reading checkpoint {}", path.display()),
                    source,
                })?;
        let momentum = checkpoint.momentum.iter().map(|(n, t)| {
            (
                format!("{}{n}", convposecnn_model::checkpoint::MOMENTUM_PREFIX),
                t,
            )
        });
        let tensors = checkpoint
            .weights
            .iter()
            .map(|(n, t)| (n.clone(), t))
            .chain(momentum);
        if let Some(name) = first_non_finite(tensors)
            .map_err(model_err(format!("checking checkpoint {}", path.display())))?
        {
            return Err(Error::Run {
                path: path.to_path_buf(),
                reason: format!(
                    "holds non-finite weights (NaN or infinity) in `{name}`; the run diverged before \
                     this checkpoint, so use an earlier one"
                ),
            });
        }
        checkpoint
            .restore(&self.varmap, optimizer)
            .map_err(|source| Error::Model {
                context: format!("restoring checkpoint {}", path.display()),
                source,
            })?;
        // The weights are only right for the normalisation they were trained with.
        self.model
            .set_input_normalisation(checkpoint.config.input_normalisation);
        Ok(checkpoint.step)
    }

    /// Writes weights, optimiser state and step to `path` atomically; returns the file size in bytes.
    pub fn save_checkpoint(
        &self,
        path: &Path,
        optimizer: Option<&SgdMomentum>,
        step: u64,
    ) -> Result<u64> {
        let bytes = convposecnn_model::checkpoint_to_bytes(
            &self.varmap,
            optimizer,
            step,
            self.model.config(),
        )
        .map_err(|source| Error::Model {
            context: format!("serialising checkpoint {}", path.display()),
            source,
        })?;
        write_atomic(path, &bytes)?;
        Ok(bytes.len() as u64)
    }

    /// Loads torchvision VGG16 weights (`.pth` pickle or `.safetensors`) into the backbone and
    /// switches the input to torchvision's normalisation, which those weights were trained with
    /// ([`InputNormalisation::Torchvision`]); returns the number of tensors loaded.
    pub fn load_vgg16(&self, path: &Path) -> Result<usize> {
        let context = format!("reading VGG16 weights {}", path.display());
        if !path.is_file() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            ));
        }
        let tensors: Vec<(String, Tensor)> = if path.extension().is_some_and(|e| e == "safetensors")
        {
            candle_core::safetensors::load(path, &self.device)
                .map_err(model_err(context.clone()))?
                .into_iter()
                .collect()
        } else {
            // candle's pickle reader allocates what the file claims; check the claims first.
            crate::vgg16_file::check_pth(path)?;
            candle_core::pickle::read_all(path).map_err(model_err(context.clone()))?
        };
        let tensors = tensors
            .into_iter()
            .map(|(n, t)| Ok((n, t.to_dtype(DType::F32)?.to_device(&self.device)?)))
            .collect::<candle_core::Result<Vec<_>>>()
            .map_err(model_err(context.clone()))?;
        if let Some(name) = first_non_finite(tensors.iter().map(|(n, t)| (n.clone(), t)))
            .map_err(model_err(context.clone()))?
        {
            return Err(Error::Run {
                path: path.to_path_buf(),
                reason: format!("holds non-finite weights (NaN or infinity) in `{name}`"),
            });
        }
        // PoseCNN's fc6 and fc7 take VGG16's classifier where the shapes match.
        let classifier =
            convposecnn_model::load_classifier(&self.varmap, &tensors).map_err(|source| {
                Error::Model {
                    context: context.clone(),
                    source,
                }
            })?;
        if !classifier.is_empty() {
            log::info!(
                "loaded {} from VGG16's classifier in {}",
                classifier.join(", "),
                path.display()
            );
        } else if self.model.architecture() == convposecnn_model::Architecture::PoseCnn {
            log::info!(
                "fc6 and fc7 keep their initialisation: {} has no classifier of their shapes",
                path.display()
            );
        }
        let loaded = convposecnn_model::load_backbone(&self.varmap, tensors)
            .map_err(|source| Error::Model { context, source })?;
        self.model
            .set_input_normalisation(InputNormalisation::Torchvision);
        log::info!(
            "loaded {} VGG16 tensors from {}; the input is normalised as torchvision's ImageNet \
             transforms do",
            loaded.len(),
            path.display()
        );
        Ok(loaded.len() + classifier.len())
    }

    /// `[B, 3, H', W']` input from `B` RGB8 images of one size, normalised as the model's
    /// [`ConvPoseCnn::input_normalisation`] says and zero-padded to multiples of 16.
    pub fn input_tensor(&self, images: &[&RgbImage]) -> Result<Tensor> {
        let Some(first) = images.first() else {
            return Err(Error::invalid(
                "batch",
                0,
                "a batch needs at least one image",
            ));
        };
        let (w, h) = (first.width() as usize, first.height() as usize);
        let (pw, ph) = (padded(w), padded(h));
        let mut data = vec![0f32; images.len() * 3 * ph * pw];
        for (i, img) in images.iter().enumerate() {
            if (img.width() as usize, img.height() as usize) != (w, h) {
                return Err(Error::invalid(
                    "batch",
                    format!("{}x{}", img.width(), img.height()),
                    format!("every image of a batch must be {w}x{h}"),
                ));
            }
            let raw = img.as_raw();
            for c in 0..3 {
                let plane = &mut data[(i * 3 + c) * ph * pw..(i * 3 + c + 1) * ph * pw];
                for v in 0..h {
                    for u in 0..w {
                        plane[v * pw + u] = f32::from(raw[(v * w + u) * 3 + c]);
                    }
                }
            }
        }
        let rgb = Tensor::from_vec(data, (images.len(), 3, ph, pw), &self.device)
            .map_err(model_err("building the input"))?;
        let normalised = self
            .model
            .normalise(&rgb)
            .map_err(model_err("normalising the input"))?;
        // The padding is zero after normalisation, under either normalisation: PoseCNN pads the
        // mean-subtracted image, and torchvision's convolutions pad the normalised image with 0.
        let mask = padding_mask(w, h, &self.device)?;
        normalised
            .broadcast_mul(&mask)
            .map_err(model_err("padding the input"))
    }

    /// The network's raw outputs for RGB8 images (padded size); `train` enables dropout.
    pub fn forward(&self, images: &[&RgbImage], train: bool) -> Result<ModelOutput> {
        let input = self.input_tensor(images)?;
        self.model
            .forward_t(&input, train)
            .map_err(model_err("running the network"))
    }

    /// [`Network::forward`] with the vertex and quaternion heads at each pixel's class in `label`
    /// `[B, H, W]` only (`ConvPoseCnn::forward_for_label`), as the training losses read them.
    pub fn forward_for_label(
        &self,
        images: &[&RgbImage],
        label: &Tensor,
        train: bool,
    ) -> Result<ModelOutput> {
        let input = self.input_tensor(images)?;
        self.model
            .forward_for_label(&input, label, train)
            .map_err(model_err("running the network"))
    }

    /// PoseCNN: the raw quaternion of each detection, its class's four outputs of the RoI head
    /// on the detection's box (pixels of the image `out` came from, batch image 0), from `out`'s
    /// features.
    pub fn roi_quaternions(
        &self,
        out: &ModelOutput,
        detections: &[hough_vote::Detection],
    ) -> Result<Vec<[f32; 4]>> {
        let Some(features) = &out.features else {
            return Err(Error::invalid(
                "network output",
                "dense",
                "only a PoseCNN network has a RoI head",
            ));
        };
        let rois: Vec<Roi> = detections
            .iter()
            .map(|d| Roi {
                batch: 0,
                x1: d.bbox_px[0],
                y1: d.bbox_px[1],
                x2: d.bbox_px[2],
                y2: d.bbox_px[3],
            })
            .collect();
        let raw = self
            .model
            .roi_quaternions(features, &rois, false)
            .and_then(|t| t.to_device(&Device::Cpu))
            .and_then(|t| t.to_dtype(DType::F32))
            .and_then(|t| t.to_vec2::<f32>())
            .map_err(model_err("running the RoI head"))?;
        Ok(detections
            .iter()
            .zip(raw)
            .map(|(d, row)| {
                let c = 4 * usize::from(d.class_id);
                row.get(c..c + 4)
                    .map_or([0.0; 4], |q| [q[0], q[1], q[2], q[3]])
            })
            .collect())
    }

    /// Runs the network in inference mode and moves its outputs to the CPU once, one [`DenseFields`]
    /// per image, cropped to the image size.
    pub fn dense_fields(&self, images: &[&RgbImage]) -> Result<Vec<DenseFields>> {
        let out = self.forward(images, false)?;
        let (w, h) = images
            .first()
            .map_or((0, 0), |i| (i.width() as usize, i.height() as usize));
        fields_from_output(&out, w, h)
    }
}

/// The name of the first tensor that holds a NaN or an infinity.
fn first_non_finite<'a>(
    tensors: impl Iterator<Item = (String, &'a Tensor)>,
) -> candle_core::Result<Option<String>> {
    for (name, t) in tensors {
        // 0·x is 0 for every finite x and NaN for NaN and ±∞, so the sum is NaN exactly when
        // some value is not finite (it cannot overflow, unlike a sum of the values).
        let zeros = t.affine(0.0, 0.0)?.to_dtype(DType::F32)?.sum_all()?;
        if !zeros.to_scalar::<f32>()?.is_finite() {
            return Ok(Some(name));
        }
    }
    Ok(None)
}

/// The next multiple of 16 (the network's total stride).
pub fn padded(n: usize) -> usize {
    n.div_ceil(16) * 16
}

/// `[1, 1, H', W']`: 1 inside the `w`×`h` image, 0 in the padding.
fn padding_mask(w: usize, h: usize, device: &Device) -> Result<Tensor> {
    let (pw, ph) = (padded(w), padded(h));
    let mask: Vec<f32> = (0..ph * pw)
        .map(|i| if i / pw < h && i % pw < w { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(mask, (1, 1, ph, pw), device).map_err(model_err("building the padding mask"))
}

/// `[B, C, H, W]` sizes.
type Dims4 = (usize, usize, usize, usize);

/// Moves the outputs to the CPU (one copy per head) and splits them per image, cropped to `width`×`height`,
/// with softmax and argmax labels. A PoseCNN output has no dense quaternions, so its fields'
/// `quaternion` is empty.
pub fn fields_from_output(
    out: &ModelOutput,
    width: usize,
    height: usize,
) -> Result<Vec<DenseFields>> {
    let to_cpu = |t: &Tensor, what: &str| -> Result<(Vec<f32>, Dims4)> {
        let dims = t.dims4().map_err(model_err(format!("reading {what}")))?;
        let v = t
            .to_device(&Device::Cpu)
            .and_then(|t| t.to_dtype(DType::F32))
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(model_err(format!("moving {what} to the CPU")))?;
        Ok((v, dims))
    };
    if let ClassChannels::OfLabel(_) = out.class_channels {
        return Err(Error::invalid(
            "network output",
            "own-class channels",
            "dense fields need every class's channels (a training forward pass has only the \
             ground-truth class's)",
        ));
    }
    let (seg, (b, c, ph, pw)) = to_cpu(&out.seg_logits, "the segmentation")?;
    let (vertex, _) = to_cpu(&out.vertex, "the vertex field")?;
    // PoseCNN has no dense quaternions: its fields carry none, and its quaternions come per RoI.
    let quat = match &out.quaternion {
        Some(q) => Some(to_cpu(q, "the quaternion field")?.0),
        None => None,
    };
    if width > pw || height > ph {
        return Err(Error::invalid(
            "crop",
            format!("{width}x{height}"),
            format!("larger than the output {pw}x{ph}"),
        ));
    }
    // Planar [B·K, H', W'] → [K, height, width] of image i.
    let crop = |data: &[f32], i: usize, k: usize| -> Vec<f32> {
        let mut out = Vec::with_capacity(k * width * height);
        for ch in 0..k {
            let plane = &data[(i * k + ch) * ph * pw..(i * k + ch + 1) * ph * pw];
            for v in 0..height {
                out.extend_from_slice(&plane[v * pw..v * pw + width]);
            }
        }
        out
    };
    let empty = Vec::new();
    let non_finite = [&seg, &vertex, quat.as_ref().unwrap_or(&empty)]
        .iter()
        .map(|v| v.iter().filter(|x| !x.is_finite()).count())
        .sum::<usize>();
    if non_finite > 0 {
        log::warn!(
            "the network's outputs hold {non_finite} NaN or infinite values (a diverged \
             checkpoint?); they give no poses, and pixels whose class scores are not finite \
             count as background"
        );
    }
    Ok((0..b)
        .map(|i| {
            let logits = crop(&seg, i, c);
            let (labels, confidence) = softmax_argmax(&logits, c, width * height);
            DenseFields {
                width,
                height,
                num_classes: c,
                labels,
                confidence,
                vertex: crop(&vertex, i, 3 * c),
                quaternion: quat.as_ref().map_or_else(Vec::new, |q| crop(q, i, 4 * c)),
            }
        })
        .collect())
}

/// Per pixel of planar `[C, area]` logits: the argmax class and its softmax probability.
///
/// A pixel with a NaN or infinite logit is background with confidence 0: its class is unknown.
pub fn softmax_argmax(logits: &[f32], classes: usize, area: usize) -> (Vec<u8>, Vec<f32>) {
    let mut labels = vec![0u8; area];
    let mut confidence = vec![0f32; area];
    for p in 0..area {
        let mut best = 0;
        let mut max = f32::NEG_INFINITY;
        let mut finite = true;
        for k in 0..classes {
            let v = logits[k * area + p];
            finite &= v.is_finite();
            if v > max {
                max = v;
                best = k;
            }
        }
        if !finite {
            continue;
        }
        let sum: f32 = (0..classes)
            .map(|k| (logits[k * area + p] - max).exp())
            .sum();
        // classes ≤ 256 (checked by the Hough layer's VoteField), so the id fits a u8.
        labels[p] = best as u8;
        confidence[p] = 1.0 / sum;
    }
    (labels, confidence)
}

/// Where the network runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceKind {
    /// The CPU (always available).
    Cpu,
    /// The first CUDA GPU (needs the `cuda` build).
    Cuda,
}

impl FromStr for DeviceKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            _ => Err(Error::invalid("device", s, "expected `cpu` or `cuda`")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_folder::CHECKPOINT_FILE;

    #[test]
    fn softmax_argmax_picks_the_largest_logit_and_its_probability() {
        // Two classes, three pixels, planar.
        let logits = [0.0, 2.0, 1.0, 0.0, 0.0, 1.0];
        let (labels, conf) = softmax_argmax(&logits, 2, 3);
        assert_eq!(labels, vec![0, 0, 0]);
        let expected = 1.0 / (1.0 + (-2.0f32).exp());
        assert!((conf[1] - expected).abs() < 1e-6);
        assert!((conf[0] - 0.5).abs() < 1e-6);
        let (labels, _) = softmax_argmax(&[0.0, 0.0, 0.0, 1.0, 1.0, 1.0], 2, 3);
        assert_eq!(labels, vec![1, 1, 1]);
    }

    #[test]
    fn a_pixel_with_a_non_finite_logit_is_background_with_no_confidence() {
        // Pixel 0: NaN in class 1; pixel 1: +inf in class 1; pixel 2: finite, class 1.
        let logits = [0.0, 0.0, 0.0, f32::NAN, f32::INFINITY, 3.0];
        let (labels, conf) = softmax_argmax(&logits, 2, 3);
        assert_eq!(labels, vec![0, 0, 1]);
        assert_eq!(&conf[..2], &[0.0, 0.0]);
        assert!(conf[2].is_finite() && conf[2] > 0.9);
    }

    #[test]
    fn non_finite_tensors_are_found_by_name() {
        let ok = Tensor::new(&[1.0f32, -3e38, 0.0], &Device::Cpu).unwrap();
        let nan = Tensor::new(&[1.0f32, f32::NAN], &Device::Cpu).unwrap();
        let inf = Tensor::new(&[f32::NEG_INFINITY], &Device::Cpu).unwrap();
        let named = |ts: Vec<(&str, &Tensor)>| {
            first_non_finite(ts.into_iter().map(|(n, t)| (n.to_string(), t))).unwrap()
        };
        assert_eq!(named(vec![("a", &ok)]), None);
        assert_eq!(named(vec![("a", &ok), ("b", &nan)]).as_deref(), Some("b"));
        assert_eq!(named(vec![("c", &inf), ("b", &nan)]).as_deref(), Some("c"));
    }

    #[test]
    fn vgg16_weights_switch_the_input_to_torchvision_normalisation_which_checkpoints_keep() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = ModelConfig::small();
        let net = Network::new(&cfg, &Device::Cpu, 1).unwrap();
        assert_eq!(net.model.input_normalisation(), InputNormalisation::PoseCnn);
        // A VGG16 file with the small preset's backbone shapes under torchvision's names.
        let backbone: std::collections::HashMap<String, Tensor> = {
            let data = net.varmap.data().lock().unwrap();
            data.iter()
                .filter(|(name, _)| name.starts_with("features."))
                .map(|(name, var)| (name.clone(), var.as_tensor().copy().unwrap()))
                .collect()
        };
        let vgg16 = dir.path().join("vgg16.safetensors");
        candle_core::safetensors::save(&backbone, &vgg16).unwrap();
        assert_eq!(net.load_vgg16(&vgg16).unwrap(), 26);
        assert_eq!(
            net.model.input_normalisation(),
            InputNormalisation::Torchvision
        );

        // 20×18 is padded to 32×32: the image normalised as torchvision does, zeros around it.
        let image = RgbImage::from_fn(20, 18, |u, v| {
            image::Rgb([(u * 12) as u8, (v * 14) as u8, (u * v * 3 % 256) as u8])
        });
        let input = net.input_tensor(&[&image]).unwrap();
        assert_eq!(input.dims(), &[1, 3, 32, 32]);
        let planar: Vec<f32> = (0..3)
            .flat_map(|c| image.pixels().map(move |p| f32::from(p.0[c])))
            .collect();
        let rgb = Tensor::from_vec(planar, (1, 3, 18, 20), &Device::Cpu).unwrap();
        let expected =
            convposecnn_model::normalise_rgb(&rgb, InputNormalisation::Torchvision).unwrap();
        let inside = input.narrow(2, 0, 18).unwrap().narrow(3, 0, 20).unwrap();
        let diff = (inside - &expected).unwrap().abs().unwrap();
        assert_eq!(diff.max_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
        let largest = |t: Tensor| {
            t.abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        assert_eq!(
            largest(input.narrow(2, 18, 14).unwrap()),
            0.0,
            "bottom padding"
        );
        assert_eq!(
            largest(input.narrow(3, 20, 12).unwrap()),
            0.0,
            "right padding"
        );

        // A checkpoint records it, and a network built from the preset takes it on.
        let checkpoint = dir.path().join(CHECKPOINT_FILE);
        net.save_checkpoint(&checkpoint, None, 3).unwrap();
        let fresh = Network::new(&cfg, &Device::Cpu, 2).unwrap();
        assert_eq!(fresh.load_checkpoint(&checkpoint, None).unwrap(), 3);
        assert_eq!(
            fresh.model.input_normalisation(),
            InputNormalisation::Torchvision
        );
    }
}
