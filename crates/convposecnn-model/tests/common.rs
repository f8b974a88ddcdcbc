//! Shared test helpers: model construction, synthetic frames, finite differences.

use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use convposecnn_model::{ConvPoseCnn, ModelConfig, TargetTensors, initialise_seeded};

/// A model with seeded weights on the CPU.
pub(crate) fn seeded_model(cfg: &ModelConfig, seed: u64) -> Result<(VarMap, ConvPoseCnn)> {
    seeded_model_on(cfg, seed, &Device::Cpu)
}

/// A model with seeded weights on `device`; the weights do not depend on the device.
pub(crate) fn seeded_model_on(
    cfg: &ModelConfig,
    seed: u64,
    device: &Device,
) -> Result<(VarMap, ConvPoseCnn)> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let model = ConvPoseCnn::new(cfg, vb)?;
    initialise_seeded(&varmap, seed).map_err(candle_core::Error::wrap)?;
    Ok((varmap, model))
}

/// A deterministic pseudo-random tensor in [-1, 1).
pub(crate) fn pseudo_random(shape: &[usize], seed: u64, dtype: DType) -> Result<Tensor> {
    let n: usize = shape.iter().product();
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let values: Vec<f64> = (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect();
    Tensor::from_vec(values, shape, &Device::Cpu)?.to_dtype(dtype)
}

/// Central finite differences of `f` at `x` for the flat indices in `probes`, against the
/// autograd gradient; returns the largest relative error `|fd − g| / max(|fd|, |g|, floor)`.
pub(crate) fn max_fd_error(
    x: &Var,
    probes: &[usize],
    eps: f64,
    floor: f64,
    f: &dyn Fn(&Tensor) -> Result<Tensor>,
) -> Result<f64> {
    let loss = f(x.as_tensor())?;
    let grads = loss.backward()?;
    let grad = grads
        .get(x.as_tensor())
        .expect("the loss depends on x")
        .flatten_all()?
        .to_dtype(DType::F64)?
        .to_vec1::<f64>()?;
    let base = x
        .as_tensor()
        .flatten_all()?
        .to_dtype(DType::F64)?
        .to_vec1::<f64>()?;
    let dims = x.as_tensor().dims().to_vec();
    let dtype = x.as_tensor().dtype();
    let eval = |values: &[f64]| -> Result<f64> {
        let t =
            Tensor::from_vec(values.to_vec(), dims.as_slice(), &Device::Cpu)?.to_dtype(dtype)?;
        f(&t)?.to_dtype(DType::F64)?.to_scalar::<f64>()
    };
    let mut worst: f64 = 0.0;
    for &i in probes {
        let mut plus = base.clone();
        plus[i] += eps;
        let mut minus = base.clone();
        minus[i] -= eps;
        let fd = (eval(&plus)? - eval(&minus)?) / (2.0 * eps);
        let err = (fd - grad[i]).abs() / fd.abs().max(grad[i].abs()).max(floor);
        worst = worst.max(err);
    }
    Ok(worst)
}

/// One synthetic object drawn into a frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SynthObject {
    pub(crate) class_id: u32,
    /// Centre (u, v) in pixels.
    pub(crate) centre: (f32, f32),
    /// Half sizes (u, v) in pixels; a disk when `disk`.
    pub(crate) half: (f32, f32),
    pub(crate) disk: bool,
    pub(crate) depth_m: f32,
    pub(crate) wxyz: [f32; 4],
    pub(crate) colour: [f32; 3],
}

/// Two frames with three textured objects each, as tensors.
pub(crate) struct SynthBatch {
    /// `[2, 3, H, W]` RGB 0..255.
    pub(crate) rgb: Tensor,
    pub(crate) targets: TargetTensors,
}

impl SynthBatch {
    /// The same batch on `device`.
    pub(crate) fn to_device(&self, device: &Device) -> Result<Self> {
        let t = &self.targets;
        Ok(Self {
            rgb: self.rgb.to_device(device)?,
            targets: TargetTensors {
                label: t.label.to_device(device)?,
                vertex: t.vertex.to_device(device)?,
                vertex_weight: t.vertex_weight.to_device(device)?,
                quaternion: t.quaternion.to_device(device)?,
            },
        })
    }
}

fn unit(q: [f32; 4]) -> [f32; 4] {
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    let q = q.map(|v| v / n);
    if q[0] < 0.0 { q.map(|v| -v) } else { q }
}

pub(crate) fn two_frame_objects() -> Vec<Vec<SynthObject>> {
    let o = |class_id, centre, half, disk, depth_m, wxyz, colour| SynthObject {
        class_id,
        centre,
        half,
        disk,
        depth_m,
        wxyz: unit(wxyz),
        colour,
    };
    vec![
        vec![
            o(
                1,
                (18.0, 18.0),
                (11.0, 11.0),
                true,
                0.8,
                [0.9, 0.3, 0.1, 0.2],
                [220.0, 40.0, 40.0],
            ),
            o(
                5,
                (46.0, 22.0),
                (12.0, 8.0),
                false,
                1.1,
                [0.5, -0.5, 0.5, 0.5],
                [40.0, 200.0, 60.0],
            ),
            o(
                16,
                (30.0, 48.0),
                (16.0, 9.0),
                false,
                0.6,
                [0.2, 0.9, -0.3, 0.1],
                [50.0, 70.0, 230.0],
            ),
        ],
        vec![
            o(
                5,
                (20.0, 44.0),
                (10.0, 12.0),
                false,
                0.9,
                [0.7, 0.1, 0.7, -0.1],
                [40.0, 200.0, 60.0],
            ),
            o(
                1,
                (46.0, 46.0),
                (10.0, 10.0),
                true,
                1.3,
                [0.3, 0.2, 0.4, 0.85],
                [220.0, 40.0, 40.0],
            ),
            o(
                21,
                (36.0, 14.0),
                (14.0, 7.0),
                false,
                0.7,
                [0.6, -0.6, -0.2, 0.4],
                [230.0, 200.0, 40.0],
            ),
        ],
    ]
}

fn inside(o: &SynthObject, u: f32, v: f32) -> bool {
    let (du, dv) = ((u - o.centre.0) / o.half.0, (v - o.centre.1) / o.half.1);
    if o.disk {
        du * du + dv * dv <= 1.0
    } else {
        du.abs() <= 1.0 && dv.abs() <= 1.0
    }
}

/// Renders `objects` (later ones on top) into `size`×`size` frames with consistent targets.
pub(crate) fn synth_batch(objects: &[Vec<SynthObject>], size: usize) -> Result<SynthBatch> {
    let b = objects.len();
    let hw = size * size;
    let mut rgb = vec![0f32; b * 3 * hw];
    let mut label = vec![0u32; b * hw];
    let mut vertex = vec![0f32; b * 3 * hw];
    let mut weight = vec![0f32; b * hw];
    let mut quat = vec![0f32; b * 4 * hw];
    for (bi, frame) in objects.iter().enumerate() {
        for v in 0..size {
            for u in 0..size {
                let p = v * size + u;
                // A checkerboard background texture.
                let bg = if (u / 4 + v / 4) % 2 == 0 {
                    90.0
                } else {
                    140.0
                };
                let mut colour = [bg, bg, bg];
                let (uf, vf) = (u as f32, v as f32);
                if let Some(o) = frame.iter().rev().find(|o| inside(o, uf, vf)) {
                    // Stripes whose direction depends on the class, so texture carries identity.
                    let stripe = if (u + o.class_id as usize * v) % 6 < 3 {
                        1.0
                    } else {
                        0.6
                    };
                    colour = o.colour.map(|c| c * stripe);
                    label[bi * hw + p] = o.class_id;
                    let (dx, dy) = (o.centre.0 - uf, o.centre.1 - vf);
                    let norm = (dx * dx + dy * dy).sqrt() + 1e-10;
                    vertex[(bi * 3) * hw + p] = dx / norm;
                    vertex[(bi * 3 + 1) * hw + p] = dy / norm;
                    vertex[(bi * 3 + 2) * hw + p] = o.depth_m.ln();
                    weight[bi * hw + p] = 10.0;
                    for k in 0..4 {
                        quat[(bi * 4 + k) * hw + p] = o.wxyz[k];
                    }
                }
                for c in 0..3 {
                    rgb[(bi * 3 + c) * hw + p] = colour[c];
                }
            }
        }
    }
    let dev = Device::Cpu;
    Ok(SynthBatch {
        rgb: Tensor::from_vec(rgb, (b, 3, size, size), &dev)?,
        targets: TargetTensors {
            label: Tensor::from_vec(label, (b, size, size), &dev)?,
            vertex: Tensor::from_vec(vertex, (b, 3, size, size), &dev)?,
            vertex_weight: Tensor::from_vec(weight, (b, 1, size, size), &dev)?,
            quaternion: Tensor::from_vec(quat, (b, 4, size, size), &dev)?,
        },
    })
}

/// Whether the slow tests run: with `RUN_SLOW_TESTS=1` (CI sets it); otherwise says that `test` skips.
pub(crate) fn run_slow_tests(test: &str) -> bool {
    let on = std::env::var("RUN_SLOW_TESTS").is_ok_and(|v| !v.is_empty() && v != "0");
    if !on {
        #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
        {
            eprintln!("{test}: skipped, a slow test (set RUN_SLOW_TESTS=1 to run it)");
        }
    }
    on
}
