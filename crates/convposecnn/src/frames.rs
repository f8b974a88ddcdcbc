//! Frames as the pipeline uses them: downsampled, with their camera, their ground-truth fields and batch targets.

use crate::error::{Error, Result};
use crate::estimate::DenseFields;
use candle_core::{Device, Tensor};
use convposecnn_model::TargetTensors;
use frames::{Frame, FrameId, FrameOptions, FrameSource, TrainingTargets};
use hough_vote::CameraIntrinsics;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Loads a frame and downsamples it by `factor` (1 keeps it).
pub fn load_frame(dataset: &dyn FrameSource, id: &FrameId, factor: u32) -> Result<Frame> {
    let frame = dataset.frame_with(id, &FrameOptions::for_training())?;
    if factor == 1 {
        return Ok(frame);
    }
    Ok(frames::downsample_frame(&frame, factor)?)
}

/// The frame's camera, from its meta's intrinsic matrix.
pub fn camera_of(frame: &Frame) -> CameraIntrinsics {
    let [fx, fy, cx, cy] = frame.meta.fx_fy_cx_cy();
    CameraIntrinsics {
        fx: fx as f32,
        fy: fy as f32,
        cx: cx as f32,
        cy: cy as f32,
    }
}

/// Ground-truth `cam_from_obj` of object `k` of the frame, in f32.
pub fn gt_pose(frame: &Frame, k: usize) -> Option<Isometry3<f32>> {
    frame.meta.cam_from_obj(k).map(|iso| iso.cast::<f32>())
}

/// The dense fields the network would ideally predict: ground-truth labels, centre directions, ln z and
/// quaternions, each in its class's channels of `num_classes` (background included); confidence 1.
///
/// With `noise_deg > 0`, every pixel's quaternion is rotated by a random rotation about a uniformly
/// random axis whose angle is normal with that standard deviation (degrees).
pub fn oracle_fields(
    targets: &TrainingTargets,
    num_classes: usize,
    noise_deg: f64,
    rng: &mut impl Rng,
) -> Result<DenseFields> {
    let area = targets.num_pixels();
    if let Some(bad) = targets
        .label
        .iter()
        .find(|c| usize::from(**c) >= num_classes)
    {
        return Err(Error::invalid(
            "ground-truth label",
            bad,
            format!("the dataset has {num_classes} classes, background included"),
        ));
    }
    let mut vertex = vec![0f32; 3 * num_classes * area];
    let mut quaternion = vec![0f32; 4 * num_classes * area];
    let noise = if noise_deg > 0.0 {
        Some(
            Normal::new(0.0, noise_deg.to_radians())
                .map_err(|e| Error::invalid("oracle noise", noise_deg, e))?,
        )
    } else {
        None
    };
    for p in 0..area {
        let class = usize::from(targets.label[p]);
        if class == 0 || targets.vertex_weight[p] <= 0.0 {
            continue;
        }
        for j in 0..3 {
            vertex[(3 * class + j) * area + p] = targets.vertex[j * area + p];
        }
        let mut q = [0f32; 4];
        for (j, v) in q.iter_mut().enumerate() {
            *v = targets.quaternion[j * area + p];
        }
        if let Some(dist) = &noise {
            q = perturb(q, dist.sample(rng), rng);
        }
        for (j, v) in q.iter().enumerate() {
            quaternion[(4 * class + j) * area + p] = *v;
        }
    }
    Ok(DenseFields {
        width: targets.width,
        height: targets.height,
        num_classes,
        labels: targets.label.clone(),
        confidence: vec![1.0; area],
        vertex,
        quaternion,
    })
}

/// `q` rotated by `angle_rad` about a uniformly random axis.
fn perturb(q: [f32; 4], angle_rad: f64, rng: &mut impl Rng) -> [f32; 4] {
    let Some(base) = quat_agg::unit_quat_from_wxyz(q) else {
        return q;
    };
    let normal = Normal::new(0.0f32, 1.0).expect("unit normal parameters are valid");
    let axis = Vector3::new(normal.sample(rng), normal.sample(rng), normal.sample(rng));
    let delta = nalgebra::Unit::try_new(axis, 1e-6).map_or_else(UnitQuaternion::identity, |a| {
        UnitQuaternion::from_axis_angle(&a, angle_rad as f32)
    });
    quat_agg::wxyz_from_unit_quat(&(delta * base))
}

/// Stacks per-frame targets into the model's [`TargetTensors`], zero-padded to `padded_w`×`padded_h`.
pub fn target_tensors(
    targets: &[&TrainingTargets],
    padded_w: usize,
    padded_h: usize,
    device: &Device,
) -> Result<TargetTensors> {
    let b = targets.len();
    let plane = padded_w * padded_h;
    let mut label = vec![0u32; b * plane];
    let mut vertex = vec![0f32; b * 3 * plane];
    let mut weight = vec![0f32; b * plane];
    let mut quat = vec![0f32; b * 4 * plane];
    for (i, t) in targets.iter().enumerate() {
        let (w, h) = (t.width, t.height);
        if w > padded_w || h > padded_h {
            return Err(Error::invalid(
                "frame size",
                format!("{w}x{h}"),
                format!("exceeds the batch's {padded_w}x{padded_h}"),
            ));
        }
        let area = w * h;
        for v in 0..h {
            for u in 0..w {
                let src = v * w + u;
                let dst = v * padded_w + u;
                label[i * plane + dst] = u32::from(t.label[src]);
                weight[i * plane + dst] = t.vertex_weight[src];
                for j in 0..3 {
                    vertex[(i * 3 + j) * plane + dst] = t.vertex[j * area + src];
                }
                for j in 0..4 {
                    quat[(i * 4 + j) * plane + dst] = t.quaternion[j * area + src];
                }
            }
        }
    }
    let err = crate::network::model_err("building the target tensors");
    let build = || -> candle_core::Result<TargetTensors> {
        Ok(TargetTensors {
            label: Tensor::from_vec(label, (b, padded_h, padded_w), device)?,
            vertex: Tensor::from_vec(vertex, (b, 3, padded_h, padded_w), device)?,
            vertex_weight: Tensor::from_vec(weight, (b, 1, padded_h, padded_w), device)?,
            quaternion: Tensor::from_vec(quat, (b, 4, padded_h, padded_w), device)?,
        })
    };
    build().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn perturbation_rotates_by_the_requested_angle() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let q = [0.5f32, 0.5, 0.5, 0.5];
        let p = perturb(q, 0.2, &mut rng);
        let a = quat_agg::unit_quat_from_wxyz(q).unwrap();
        let b = quat_agg::unit_quat_from_wxyz(p).unwrap();
        assert!((quat_agg::angle_between(&a, &b) - 0.2).abs() < 1e-4);
    }
}
