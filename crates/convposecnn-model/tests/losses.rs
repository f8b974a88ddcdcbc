//! Loss gradients against central finite differences (in f64), sign invariances, and the
//! orientation losses against values computed by hand.

use crate::common::{max_fd_error, pseudo_random};
use candle_core::{DType, Device, Result, Tensor, Var};
use convposecnn_model::loss::{
    LossConfig, RotationLoss, ShapeMatchObject, TargetTensors, hard_pixel_segmentation_loss,
    l2_rotation_loss, posecnn_shape_match_loss, qloss, segmentation_loss, shape_match_loss,
    vertex_loss,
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
    assert_fd("shape match (paper)", &quat, &|x| {
        shape_match_loss(x, &label, &objects)
    })?;
    assert_fd("shape match (PoseCNN)", &quat, &|x| {
        posecnn_shape_match_loss(x, &label, &objects)
    })?;
    Ok(())
}

/// Two objects with model points in metres (within ±5 cm) and a 10 cm max extent.
fn shape_objects() -> Result<Vec<ShapeMatchObject>> {
    let points = (pseudo_random(&[24, 3], 9, DType::F64)? * 0.05)?;
    let sym_points = (pseudo_random(&[24, 3], 10, DType::F64)? * 0.05)?;
    Ok(vec![
        ShapeMatchObject {
            batch_index: 0,
            class_id: 1,
            gt_wxyz: [0.9, 0.1, -0.3, 0.2],
            points,
            max_extent_m: 0.1,
            symmetric: false,
            roi: None,
        },
        ShapeMatchObject {
            batch_index: 1,
            class_id: 2,
            gt_wxyz: [0.5, 0.5, 0.5, -0.5],
            points: sym_points,
            max_extent_m: 0.1,
            symmetric: true,
            roi: None,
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
    for loss in [shape_match_loss, posecnn_shape_match_loss] {
        let s_pos = scalar(loss(&quat, &label, &objects)?)?;
        let s_neg = scalar(loss(&quat.neg()?, &label, &objects)?)?;
        assert!(
            s_pos > 0.0 && (s_pos - s_neg).abs() < 1e-12 * s_pos.max(1.0),
            "shape match {s_pos} vs {s_neg}"
        );
    }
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
        max_extent_m: 2.0,
        symmetric,
        roi: None,
    };
    for loss in [shape_match_loss, posecnn_shape_match_loss] {
        let at_target = scalar(loss(&quat, &label, &[object(gt.map(|v| v as f32), false)])?)?;
        assert!(at_target.abs() < 1e-9, "PLoss at the target is {at_target}");
    }
    // A point set symmetric under a half turn about z: SLoss sees no error, PLoss does.
    let half_turn = [0f32, 0.0, 0.0, 1.0];
    let sym = with_half_turn_images(&points)?;
    let obj = |symmetric| ShapeMatchObject {
        batch_index: 0,
        class_id: 1,
        gt_wxyz: half_turn,
        points: sym.clone(),
        max_extent_m: 2.0,
        symmetric,
        roi: None,
    };
    let identity = Tensor::from_vec(
        vec![
            0f64, 0., 0., 0., 0., 0., 0., 0., 1., 1., 0., 0., 0., 0., 0., 0.,
        ],
        (1, 8, 1, 2),
        &Device::Cpu,
    )?;
    for loss in [shape_match_loss, posecnn_shape_match_loss] {
        let sloss = scalar(loss(&identity, &label, &[obj(true)])?)?;
        let ploss = scalar(loss(&identity, &label, &[obj(false)])?)?;
        assert!(
            sloss.abs() < 1e-9 && ploss > 0.1,
            "SLoss {sloss}, PLoss {ploss}"
        );
    }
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

#[test]
fn raw_l2_penalises_the_norm_of_the_prediction() -> Result<()> {
    let label = labels()?;
    let targets = unit_targets(&label)?;
    let object = label.ne(0u32)?.to_dtype(DType::F64)?.unsqueeze(1)?;
    let background = object.affine(-1.0, 1.0)?;
    // Every class's channels predict `factor·g` on object pixels and 7 on background pixels, which
    // the loss must ignore.
    let predict = |factor: f64| -> Result<Tensor> {
        let q = (targets.quaternion.broadcast_mul(&object)? * factor)?
            .broadcast_add(&(background.clone() * 7.0)?)?;
        q.repeat((1, CLASSES, 1, 1))
    };
    // |0.5·g − g|² = 0.25·|g|² = 0.25 on every object pixel; a normalised loss would give 0.
    let short = scalar(l2_rotation_loss(&predict(0.5)?, &targets)?)?;
    assert!((short - 0.25).abs() < 1e-9, "L2 of 0.5·g is {short}");
    // |2g − g|² = 1.
    let long = scalar(l2_rotation_loss(&predict(2.0)?, &targets)?)?;
    assert!((long - 1.0).abs() < 1e-9, "L2 of 2·g is {long}");
    let exact = scalar(l2_rotation_loss(&predict(1.0)?, &targets)?)?;
    assert!(exact.abs() < 1e-12, "L2 of g is {exact}");
    Ok(())
}

/// `p` rotated by `angle_rad` about z, written out with cos and sin (no quaternion).
fn rot_z(angle_rad: f64, p: [f64; 3]) -> [f64; 3] {
    let (s, c) = angle_rad.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]
}

fn sq_dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// ShapeMatch by hand for rotations about z: points scaled by `scale`, then
/// `Σ max(0, d² − margin) / (2m)`, with d² the PLoss distance or the SLoss minimum over all GT points.
fn hand_shape_match(
    pred_rad: f64,
    gt_rad: f64,
    points: &[[f64; 3]],
    scale: f64,
    margin: f64,
    symmetric: bool,
) -> f64 {
    let scaled: Vec<[f64; 3]> = points.iter().map(|p| p.map(|v| v * scale)).collect();
    let sum: f64 = scaled
        .iter()
        .map(|&p| {
            let moved = rot_z(pred_rad, p);
            let d2 = if symmetric {
                scaled
                    .iter()
                    .map(|&x2| sq_dist(moved, rot_z(gt_rad, x2)))
                    .fold(f64::INFINITY, f64::min)
            } else {
                sq_dist(moved, rot_z(gt_rad, p))
            };
            (d2 - margin).max(0.0)
        })
        .sum();
    sum / (2.0 * points.len() as f64)
}

/// The unit quaternion (w, x, y, z) of a rotation by `angle_rad` about z.
fn wxyz_about_z(angle_rad: f64) -> [f64; 4] {
    let (s, c) = (0.5 * angle_rad).sin_cos();
    [c, 0.0, 0.0, s]
}

/// A `[1, 8, 1, n]` output (two classes) whose class-1 channels hold `pixels` raw, and a
/// `[1, 1, n]` label of class 1.
fn class_one_pixels(pixels: &[[f64; 4]]) -> Result<(Tensor, Tensor)> {
    let n = pixels.len();
    let mut q = vec![0f64; 8 * n];
    for (p, wxyz) in pixels.iter().enumerate() {
        for k in 0..4 {
            // Class 0's channels get a decoy that must not be read.
            q[k * n + p] = 0.3;
            q[(4 + k) * n + p] = wxyz[k];
        }
    }
    Ok((
        Tensor::from_vec(q, (1, 8, 1, n), &Device::Cpu)?,
        Tensor::from_vec(vec![1u32; n], (1, 1, n), &Device::Cpu)?,
    ))
}

fn points_tensor(points: &[[f64; 3]]) -> Result<Tensor> {
    let flat: Vec<f64> = points.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (points.len(), 3), &Device::Cpu)
}

/// A few points of a 20 cm object, in metres.
const METRE_POINTS: [[f64; 3]; 5] = [
    [0.05, 0.0, 0.01],
    [0.0, 0.1, -0.02],
    [0.03, -0.04, 0.1],
    [-0.07, 0.02, 0.0],
    [0.01, 0.0, 0.0],
];

fn object(
    gt_rad: f64,
    points: &[[f64; 3]],
    max_extent_m: f32,
    symmetric: bool,
) -> Result<ShapeMatchObject> {
    Ok(ShapeMatchObject {
        batch_index: 0,
        class_id: 1,
        gt_wxyz: wxyz_about_z(gt_rad).map(|v| v as f32),
        points: points_tensor(points)?,
        max_extent_m,
        symmetric,
        roi: None,
    })
}

#[test]
fn paper_shape_match_is_the_metre_scale_formula_without_margin() -> Result<()> {
    let (gt_rad, theta) = (0.4, 0.3);
    // One pixel predicting a rotation by gt + θ about z, with a raw norm of 2.5.
    let pred = wxyz_about_z(gt_rad + theta).map(|v| 2.5 * v);
    let (quat, label) = class_one_pixels(&[pred])?;
    // The gt quaternion is f32; rounding it moves the rotation by ~1e-8 rad, hence 1e-6 relative.
    for symmetric in [false, true] {
        let got = scalar(shape_match_loss(
            &quat,
            &label,
            &[object(gt_rad, &METRE_POINTS, 0.2, symmetric)?],
        )?)?;
        let expected = hand_shape_match(gt_rad + theta, gt_rad, &METRE_POINTS, 1.0, 0.0, symmetric);
        assert!(
            expected > 1e-5 && (got - expected).abs() < 1e-6 * expected,
            "symmetric {symmetric}: {got} vs {expected} by hand"
        );
    }
    // Every d² here is below PoseCNN's 0.01 margin: a hinge on metre-scale points would give 0.
    assert!(
        hand_shape_match(gt_rad + theta, gt_rad, &METRE_POINTS, 1.0, 0.01, false) == 0.0,
        "the test points are meant to sit under the margin"
    );
    // A quarter turn with SLoss: the nearest GT point is another point, not the same one.
    let quarter = std::f64::consts::FRAC_PI_2;
    let (quat, label) = class_one_pixels(&[wxyz_about_z(quarter)])?;
    let got = scalar(shape_match_loss(
        &quat,
        &label,
        &[object(0.0, &METRE_POINTS, 0.2, true)?],
    )?)?;
    let expected = hand_shape_match(quarter, 0.0, &METRE_POINTS, 1.0, 0.0, true);
    let ploss = hand_shape_match(quarter, 0.0, &METRE_POINTS, 1.0, 0.0, false);
    assert!(
        (got - expected).abs() < 1e-6 * expected && expected < 0.9 * ploss,
        "SLoss {got} vs {expected} by hand (PLoss {ploss})"
    );
    Ok(())
}

#[test]
fn posecnn_shape_match_rescales_the_points_and_applies_the_margin() -> Result<()> {
    let theta = 0.25;
    let (quat, label) = class_one_pixels(&[wxyz_about_z(theta)])?;
    // PoseCNN's scale for a 10 cm object: max(10, 2/0.1) = 20; ×4 = 80 when symmetric.
    for (symmetric, scale) in [(false, 20.0), (true, 80.0)] {
        let got = scalar(posecnn_shape_match_loss(
            &quat,
            &label,
            &[object(0.0, &METRE_POINTS, 0.1, symmetric)?],
        )?)?;
        let expected = hand_shape_match(theta, 0.0, &METRE_POINTS, scale, 0.01, symmetric);
        let no_margin = hand_shape_match(theta, 0.0, &METRE_POINTS, scale, 0.0, symmetric);
        assert!(
            (got - expected).abs() < 1e-6 * expected && expected < no_margin,
            "symmetric {symmetric}: {got} vs {expected} by hand (no margin {no_margin})"
        );
    }
    // For a 50 cm object 2/0.5 = 4 < 10, so the floor of 10 applies.
    let got = scalar(posecnn_shape_match_loss(
        &quat,
        &label,
        &[object(0.0, &METRE_POINTS, 0.5, false)?],
    )?)?;
    let expected = hand_shape_match(theta, 0.0, &METRE_POINTS, 10.0, 0.01, false);
    assert!(
        (got - expected).abs() < 1e-6 * expected,
        "{got} vs {expected} by hand"
    );
    // A non-positive extent is refused rather than scaling by infinity.
    assert!(
        posecnn_shape_match_loss(&quat, &label, &[object(0.0, &METRE_POINTS, 0.0, false)?])
            .is_err()
    );
    Ok(())
}

#[test]
fn shape_match_averages_the_raw_outputs_toward_the_longer_one() -> Result<()> {
    // Pixel a: 3 × the identity; pixel b: a unit quarter turn about z. GT: the identity.
    let quarter = std::f64::consts::FRAC_PI_2;
    let (quat, label) = class_one_pixels(&[[3.0, 0.0, 0.0, 0.0], wxyz_about_z(quarter)])?;
    let h = std::f64::consts::FRAC_1_SQRT_2;
    // The normalised raw sum (3 + h, 0, 0, h) is a rotation by 2·atan(h / (3 + h)) ≈ 21.6°;
    // normalising each pixel first gives (1 + h, 0, 0, h), the half-way 45°.
    let raw_sum_rad = 2.0 * h.atan2(3.0 + h);
    let per_pixel_rad = 2.0 * h.atan2(1.0 + h);
    assert!((per_pixel_rad - quarter / 2.0).abs() < 1e-12);
    let paper = scalar(shape_match_loss(
        &quat,
        &label,
        &[object(0.0, &METRE_POINTS, 0.1, false)?],
    )?)?;
    let expected = hand_shape_match(raw_sum_rad, 0.0, &METRE_POINTS, 1.0, 0.0, false);
    let per_pixel = hand_shape_match(per_pixel_rad, 0.0, &METRE_POINTS, 1.0, 0.0, false);
    assert!(
        (paper - expected).abs() < 1e-6 * expected && paper < 0.5 * per_pixel,
        "paper {paper} vs {expected} by hand (per-pixel normalisation: {per_pixel})"
    );
    let posecnn = scalar(posecnn_shape_match_loss(
        &quat,
        &label,
        &[object(0.0, &METRE_POINTS, 0.1, false)?],
    )?)?;
    let expected = hand_shape_match(raw_sum_rad, 0.0, &METRE_POINTS, 20.0, 0.01, false);
    let per_pixel = hand_shape_match(per_pixel_rad, 0.0, &METRE_POINTS, 20.0, 0.01, false);
    assert!(
        (posecnn - expected).abs() < 1e-6 * expected && posecnn < 0.5 * per_pixel,
        "PoseCNN {posecnn} vs {expected} by hand (per-pixel normalisation: {per_pixel})"
    );
    Ok(())
}

#[test]
fn paper_weights_follow_the_paper_and_posecnn() {
    let alpha = |r| LossConfig::paper(r).alpha_rot;
    assert_eq!(alpha(RotationLoss::L2), 1.0);
    assert_eq!(alpha(RotationLoss::Qloss), 1.0);
    assert_eq!(alpha(RotationLoss::ShapeMatch), 100.0);
    assert_eq!(alpha(RotationLoss::ShapeMatchPosecnn), 1.0);
}

/// The batch's images `start..start + len`, targets and outputs alike.
fn part(
    targets: &TargetTensors,
    out: &[&Tensor; 3],
    start: usize,
) -> Result<(TargetTensors, convposecnn_model::ModelOutput)> {
    let n = |t: &Tensor| t.narrow(0, start, 1);
    Ok((
        TargetTensors {
            label: n(&targets.label)?,
            vertex: n(&targets.vertex)?,
            vertex_weight: n(&targets.vertex_weight)?,
            quaternion: n(&targets.quaternion)?,
        },
        convposecnn_model::ModelOutput {
            seg_logits: n(out[0])?,
            vertex: n(out[1])?,
            quaternion: Some(n(out[2])?),
            features: None,
            roi_quaternion: None,
            class_channels: convposecnn_model::ClassChannels::All,
        },
    ))
}

#[test]
fn shares_over_the_global_counts_add_up_to_the_whole_batch() -> Result<()> {
    // Two halves of a batch of 2, each over the summed counts, against the whole batch: the
    // terms and the gradients of the data-parallel split.
    let label = labels()?;
    let targets = unit_targets(&label)?;
    let logits = Var::from_tensor(&pseudo_random(&[2, CLASSES, SIZE, SIZE], 1, DType::F64)?)?;
    let vertex = Var::from_tensor(&pseudo_random(
        &[2, 3 * CLASSES, SIZE, SIZE],
        2,
        DType::F64,
    )?)?;
    let quat = Var::from_tensor(&pseudo_random(
        &[2, 4 * CLASSES, SIZE, SIZE],
        3,
        DType::F64,
    )?)?;
    let vars = [&logits, &vertex, &quat];
    let tensors = [logits.as_tensor(), vertex.as_tensor(), quat.as_tensor()];
    let objects = shape_objects()?;
    for (rotation, hard) in [
        (RotationLoss::L2, None),
        (RotationLoss::Qloss, Some(0.6)),
        (RotationLoss::ShapeMatch, None),
        (RotationLoss::ShapeMatchPosecnn, Some(0.6)),
    ] {
        let cfg = LossConfig {
            hard_pixel_threshold: hard,
            ..LossConfig::paper(rotation)
        };
        let whole_out = convposecnn_model::ModelOutput {
            seg_logits: logits.as_tensor().clone(),
            vertex: vertex.as_tensor().clone(),
            quaternion: Some(quat.as_tensor().clone()),
            features: None,
            roi_quaternion: None,
            class_channels: convposecnn_model::ClassChannels::All,
        };
        let whole = convposecnn_model::compute_losses(&whole_out, &targets, &objects, &cfg)?;
        let whole_grads = whole.total.backward()?;
        let parts = (0..2)
            .map(|i| {
                let (t, o) = part(&targets, &tensors, i)?;
                // Image i's objects, at index 0 of its one-image batch.
                let own: Vec<ShapeMatchObject> = objects
                    .iter()
                    .filter(|o| o.batch_index == i)
                    .map(|o| ShapeMatchObject {
                        batch_index: 0,
                        ..o.clone()
                    })
                    .collect();
                convposecnn_model::partial_losses(&o, &t, &own, &cfg)
            })
            .collect::<Result<Vec<_>>>()?;
        let mut counts = [0.0; 3];
        for p in &parts {
            for (c, v) in counts.iter_mut().zip(p.counts().to_array()) {
                *c += v;
            }
        }
        let global = convposecnn_model::LossCounts::from_array(counts);
        let mut total = 0.0;
        let mut grads = vec![Vec::new(); 3];
        for p in parts {
            let terms = p.over(&global, &cfg)?;
            total += terms.total.to_scalar::<f64>()?;
            let g = terms.total.backward()?;
            for (k, var) in vars.iter().enumerate() {
                let gk = g.get(var.as_tensor()).expect("a gradient");
                grads[k].push(gk.flatten_all()?.to_vec1::<f64>()?);
            }
        }
        let expected = whole.total.to_scalar::<f64>()?;
        assert!(
            (total - expected).abs() <= 1e-12 * expected.abs(),
            "{rotation:?}: {total} vs {expected}"
        );
        for (k, var) in vars.iter().enumerate() {
            let want = whole_grads
                .get(var.as_tensor())
                .expect("a gradient")
                .flatten_all()?
                .to_vec1::<f64>()?;
            let got: Vec<f64> = grads[k][0]
                .iter()
                .zip(&grads[k][1])
                .map(|(a, b)| a + b)
                .collect();
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
                    "{rotation:?} var {k}: {g} vs {w}"
                );
            }
        }
    }
    Ok(())
}
