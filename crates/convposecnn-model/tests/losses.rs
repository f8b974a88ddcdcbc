//! Loss gradients against central finite differences (in f64), and sign invariances.

use crate::common::{max_fd_error, pseudo_random};
use candle_core::{DType, Device, Result, Tensor, Var};
use convposecnn_model::loss::{
    ShapeMatchObject, TargetTensors, hard_pixel_segmentation_loss, l2_rotation_loss,
    posecnn_point_scale, qloss, segmentation_loss, shape_match_loss, vertex_loss,
};

const CLASSES: usize = 3;
const SIZE: usize = 4;

fn labels() -> Result<Tensor> {
    let l: Vec<u32> = (0..2 * SIZE * SIZE)
        .map(|i| ((i * 7 + i / 5) % CLASSES) as u32)
        .collect();
    Tensor::from_vec(l, (2, SIZE, SIZE), &Device::Cpu)
}

fn unit_targets(label: &Tensor) -> Result<TargetTensors> {
    let q = pseudo_random(&[2, 4, SIZE, SIZE], 21, DType::F64)?;
    let q = q.broadcast_div(&q.sqr()?.sum_keepdim(1)?.sqrt()?)?;
    // Put w ≥ 0, as the data pipeline does.
    let sign = q
        .narrow(1, 0, 1)?
        .ge(0.0)?
        .to_dtype(DType::F64)?
        .affine(2.0, -1.0)?;
    let q = q.broadcast_mul(&sign)?;
    let object = label.ne(0u32)?.to_dtype(DType::F64)?.unsqueeze(1)?;
    Ok(TargetTensors {
        label: label.clone(),
        vertex: pseudo_random(&[2, 3, SIZE, SIZE], 22, DType::F64)?.broadcast_mul(&object)?,
        vertex_weight: (object * 10.0)?,
        quaternion: q,
    })
}

fn probes(n: usize) -> Vec<usize> {
    (0..n).step_by(5).collect()
}

fn assert_fd(name: &str, x: &Var, f: &dyn Fn(&Tensor) -> Result<Tensor>) -> Result<()> {
    let n = x.as_tensor().elem_count();
    let err = max_fd_error(x, &probes(n), 1e-6, 1e-6, f)?;
    assert!(err < 1e-4, "{name}: relative gradient error {err}");
    Ok(())
}

#[test]
fn segmentation_and_vertex_gradients_match_finite_differences() -> Result<()> {
    let label = labels()?;
    let targets = unit_targets(&label)?;
    let logits = Var::from_tensor(&pseudo_random(&[2, CLASSES, SIZE, SIZE], 1, DType::F64)?)?;
    assert_fd("segmentation", &logits, &|x| segmentation_loss(x, &label))?;
    // Values of several units push some weighted differences past the smooth-L1 knee.
    let vertex =
        Var::from_tensor(&(pseudo_random(&[2, 3 * CLASSES, SIZE, SIZE], 2, DType::F64)? * 0.3)?)?;
    for depth_scale in [1.0, 100.0] {
        assert_fd("vertex", &vertex, &|x| {
            vertex_loss(x, &targets, depth_scale)
        })?;
    }
    Ok(())
}

#[test]
fn rotation_loss_gradients_match_finite_differences() -> Result<()> {
    let label = labels()?;
    let targets = unit_targets(&label)?;
    let quat = Var::from_tensor(&pseudo_random(
        &[2, 4 * CLASSES, SIZE, SIZE],
        3,
        DType::F64,
    )?)?;
    assert_fd("l2", &quat, &|x| l2_rotation_loss(x, &targets))?;
    assert_fd("qloss", &quat, &|x| qloss(x, &targets))?;
    let objects = shape_objects()?;
    assert_fd("shape match", &quat, &|x| {
        shape_match_loss(x, &label, &objects)
    })?;
    Ok(())
}

fn shape_objects() -> Result<Vec<ShapeMatchObject>> {
    let points = (pseudo_random(&[24, 3], 9, DType::F64)?
        * (0.05 * f64::from(posecnn_point_scale(0.1, false))))?;
    let sym_points = (pseudo_random(&[24, 3], 10, DType::F64)?
        * (0.05 * f64::from(posecnn_point_scale(0.1, true))))?;
    Ok(vec![
        ShapeMatchObject {
            batch_index: 0,
            class_id: 1,
            gt_wxyz: [0.9, 0.1, -0.3, 0.2],
            points,
            symmetric: false,
        },
        ShapeMatchObject {
            batch_index: 1,
            class_id: 2,
            gt_wxyz: [0.5, 0.5, 0.5, -0.5],
            points: sym_points,
            symmetric: true,
        },
    ])
}

fn scalar(t: Tensor) -> Result<f64> {
    t.to_dtype(DType::F64)?.to_scalar::<f64>()
}

#[test]
fn qloss_and_shape_match_are_invariant_to_quaternion_sign() -> Result<()> {
    let label = labels()?;
    let targets = unit_targets(&label)?;
    let quat = pseudo_random(&[2, 4 * CLASSES, SIZE, SIZE], 4, DType::F64)?;
    let objects = shape_objects()?;
    let q_pos = scalar(qloss(&quat, &targets)?)?;
    let q_neg = scalar(qloss(&quat.neg()?, &targets)?)?;
    assert!((q_pos - q_neg).abs() < 1e-12, "qloss {q_pos} vs {q_neg}");
    let s_pos = scalar(shape_match_loss(&quat, &label, &objects)?)?;
    let s_neg = scalar(shape_match_loss(&quat.neg()?, &label, &objects)?)?;
    assert!(
        s_pos > 0.0 && (s_pos - s_neg).abs() < 1e-12,
        "shape match {s_pos} vs {s_neg}"
    );
    // L2 is not sign-invariant; it relies on the w ≥ 0 targets.
    let l_pos = scalar(l2_rotation_loss(
        &targets.quaternion.repeat((1, CLASSES, 1, 1))?,
        &targets,
    )?)?;
    let l_neg = scalar(l2_rotation_loss(
        &targets.quaternion.repeat((1, CLASSES, 1, 1))?.neg()?,
        &targets,
    )?)?;
    assert!(
        l_pos < 1e-9 && (l_neg - 4.0).abs() < 1e-6,
        "l2 {l_pos} / {l_neg}"
    );
    Ok(())
}

#[test]
fn shape_match_vanishes_at_the_target_and_sloss_ignores_symmetries() -> Result<()> {
    // One object covering the whole 1×2 image, predicting exactly its GT rotation.
    let label = Tensor::from_vec(vec![1u32, 1], (1, 1, 2), &Device::Cpu)?;
    let gt = [0.8f64, 0.0, 0.6, 0.0];
    let mut q = vec![0f64; 8 * 2];
    for k in 0..4 {
        q[(4 + k) * 2] = gt[k];
        q[(4 + k) * 2 + 1] = gt[k] * 3.0;
    }
    let quat = Tensor::from_vec(q, (1, 8, 1, 2), &Device::Cpu)?;
    let points = pseudo_random(&[30, 3], 5, DType::F64)?;
    let object = |gt_wxyz, symmetric| ShapeMatchObject {
        batch_index: 0,
        class_id: 1,
        gt_wxyz,
        points: points.clone(),
        symmetric,
    };
    let at_target = scalar(shape_match_loss(
        &quat,
        &label,
        &[object(gt.map(|v| v as f32), false)],
    )?)?;
    assert!(at_target.abs() < 1e-9, "PLoss at the target is {at_target}");
    // A point set symmetric under a half turn about z: SLoss sees no error, PLoss does.
    let half_turn = [0f32, 0.0, 0.0, 1.0];
    let sym = with_half_turn_images(&points)?;
    let obj = |symmetric| ShapeMatchObject {
        batch_index: 0,
        class_id: 1,
        gt_wxyz: half_turn,
        points: sym.clone(),
        symmetric,
    };
    let identity = Tensor::from_vec(
        vec![
            0f64, 0., 0., 0., 0., 0., 0., 0., 1., 1., 0., 0., 0., 0., 0., 0.,
        ],
        (1, 8, 1, 2),
        &Device::Cpu,
    )?;
    let sloss = scalar(shape_match_loss(&identity, &label, &[obj(true)])?)?;
    let ploss = scalar(shape_match_loss(&identity, &label, &[obj(false)])?)?;
    assert!(
        sloss.abs() < 1e-9 && ploss > 0.1,
        "SLoss {sloss}, PLoss {ploss}"
    );
    Ok(())
}

/// `points` plus the half-turn-about-z image (−x, −y, z) of every point.
fn with_half_turn_images(points: &Tensor) -> Result<Tensor> {
    let flip = Tensor::new(&[-1f64, -1.0, 1.0], points.device())?.reshape((1, 3))?;
    Tensor::cat(&[points, &points.broadcast_mul(&flip)?], 0)
}

#[test]
fn hard_pixel_loss_averages_only_the_pixels_below_the_threshold() -> Result<()> {
    let logits = (pseudo_random(&[2, CLASSES, SIZE, SIZE], 31, DType::F64)? * 3.0)?;
    let label = labels()?;
    // Above every probability, every pixel counts: the plain mean cross-entropy.
    let all = hard_pixel_segmentation_loss(&logits, &label, 1.5)?.to_scalar::<f64>()?;
    let plain = segmentation_loss(&logits, &label)?.to_scalar::<f64>()?;
    assert!((all - plain).abs() < 1e-9, "{all} vs {plain}");

    // At a threshold between the pixels' GT probabilities, the mean is over the hard ones only.
    let log_prob = candle_nn::ops::log_softmax(&logits, 1)?;
    let lp: Vec<f64> = log_prob.flatten_all()?.to_vec1()?;
    let lb: Vec<u32> = label.flatten_all()?.to_vec1()?;
    let area = SIZE * SIZE;
    let picked: Vec<f64> = (0..lb.len())
        .map(|i| {
            let (b, p) = (i / area, i % area);
            lp[(b * CLASSES + lb[i] as usize) * area + p]
        })
        .collect();
    let mut probs: Vec<f64> = picked.iter().map(|l| l.exp()).collect();
    probs.sort_by(f64::total_cmp);
    let threshold = 0.5 * (probs[probs.len() / 2] + probs[probs.len() / 2 + 1]);
    let hard: Vec<f64> = picked
        .iter()
        .copied()
        .filter(|l| l.exp() < threshold)
        .collect();
    assert!(!hard.is_empty() && hard.len() < picked.len());
    let expected = -hard.iter().sum::<f64>() / hard.len() as f64;
    let got = hard_pixel_segmentation_loss(&logits, &label, threshold)?.to_scalar::<f64>()?;
    assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    Ok(())
}
