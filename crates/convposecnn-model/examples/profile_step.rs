//! Times the forward pass, the losses, the backward pass and the update of one training step.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use convposecnn_model::{
    ConvPoseCnn, LossConfig, ModelConfig, RotationLoss, SgdConfig, SgdMomentum, TargetTensors,
    compute_losses, initialise_seeded, trainable_vars,
};
use std::time::Instant;

fn main() -> candle_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let full = args.get(1).is_some_and(|a| a == "full");
    let (cfg, b, h, w) = if full {
        (ModelConfig::ycb_video(), 1usize, 480usize, 640usize)
    } else {
        (ModelConfig::small(), 2, 192, 256)
    };
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let model = ConvPoseCnn::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    initialise_seeded(&varmap, 1).map_err(candle_core::Error::wrap)?;
    let x = (Tensor::rand(0f32, 1f32, (b, 3, h, w), &dev)? * 100.0)?;
    let mut label = vec![0u32; b * h * w];
    for bi in 0..b {
        for y in h / 4..3 * h / 4 {
            for xx in w / 4..3 * w / 4 {
                label[bi * h * w + y * w + xx] = 1;
            }
        }
    }
    let label = Tensor::from_vec(label, (b, h, w), &dev)?;
    let object = label.ne(0u32)?.to_dtype(DType::F32)?.unsqueeze(1)?;
    let t = TargetTensors {
        vertex: Tensor::zeros((b, 3, h, w), DType::F32, &dev)?,
        vertex_weight: (&object * 10.0)?,
        quaternion: Tensor::new(&[1f32, 0.0, 0.0, 0.0], &dev)?
            .reshape((1, 4, 1, 1))?
            .broadcast_mul(&object)?,
        label,
    };
    let mut sgd = SgdMomentum::new(trainable_vars(&varmap, &[]), SgdConfig::posecnn());
    let loss_cfg = LossConfig::paper(RotationLoss::L2);
    for _ in 0..reps {
        let t0 = Instant::now();
        let out = model.forward_t(&x, false)?;
        let t_inf = t0.elapsed();
        let t0 = Instant::now();
        let out2 = model.forward_t(&x, true)?;
        drop(out);
        let t1 = Instant::now();
        let loss = compute_losses(&out2, &t, &[], &loss_cfg)?;
        let t2 = Instant::now();
        let grads = loss.total.backward()?;
        let t3 = Instant::now();
        sgd.step(&grads)?;
        let t4 = Instant::now();
        eprintln!(
            "infer {:?} | fwd {:?} loss {:?} bwd {:?} update {:?} total step {:?}",
            t_inf,
            t1 - t0,
            t2 - t1,
            t3 - t2,
            t4 - t3,
            t4 - t0
        );
    }
    Ok(())
}
