//! Per-instance pose errors of the YCB-Video toolbox: ADD, ADD-S, rotation and translation error.

use crate::error::{Error, Result};
use crate::kdtree::{KdTree, dist_sq};
use nalgebra::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};

/// One object model's evaluation points (the toolbox uses all of `points.xyz`, in metres) and
/// the k-d tree over them, built once per model.
///
/// The tree lives in the model frame: ADD-S queries it with each ground-truth-posed point mapped
/// back through the estimated pose, so no posed copy of the model is ever built.
#[derive(Debug, Clone)]
pub struct ModelPoints {
    points: Vec<Point3<f32>>,
    tree: KdTree,
}

impl ModelPoints {
    /// Builds the model from its points in metres, in the model frame.
    ///
    /// # Errors
    /// [`Error::EmptyModel`] for no points, [`Error::NonFinitePoint`] for a NaN or infinite coordinate.
    pub fn new(points: &[Point3<f32>]) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::EmptyModel);
        }
        if let Some((index, p)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(Error::NonFinitePoint {
                index,
                point: [p.x, p.y, p.z],
            });
        }
        Ok(Self {
            points: points.to_vec(),
            tree: KdTree::new(points),
        })
    }

    /// The points in their input order.
    pub fn points(&self) -> &[Point3<f32>] {
        &self.points
    }

    /// Number of points (never zero).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always `false`: a model has at least one point. Present for API symmetry with `len`.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// ADD (Hinterstoisser et al., ACCV 2012; toolbox `add`): the mean over all model points x of
/// ‖(R̂x + t̂) − (Rx + t)‖, in metres.
///
/// Identical poses give exactly 0.
pub fn add(model: &ModelPoints, est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    // (R̂ − R)x + (t̂ − t) is the per-point offset; it is exactly zero when the poses are equal.
    let rot_diff = est.rotation.to_rotation_matrix().into_inner()
        - gt.rotation.to_rotation_matrix().into_inner();
    let t_diff = est.translation.vector - gt.translation.vector;
    let sum: f64 = model
        .points
        .iter()
        .map(|x| f64::from((rot_diff * x.coords + t_diff).norm()))
        .sum();
    (sum / model.points.len() as f64) as f32
}

/// ADD-S (PoseCNN, RSS 2018; toolbox `adi`): for each ground-truth-posed point, the distance to the
/// nearest estimated-posed point, averaged over the model, in metres.
///
/// The direction is ground truth → estimate, as in the toolbox and bop_toolkit. The nearest
/// neighbour is exact (k-d tree); [`add_s_brute_force`] gives the same value.
pub fn add_s(model: &ModelPoints, est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    let query = QueryMap::new(est, gt);
    let tree_points = model.tree.points();
    let mut sum = 0.0f64;
    let mut start = KdTree::FIRST_LEAF;
    for x in tree_points {
        // Tree-ordered queries are spatially coherent: the previous answer's leaf is usually at
        // or next to this one's, so the search stops after a few levels.
        let nearest = model.tree.nearest(query.apply(*x), start);
        start = nearest.leaf;
        sum += f64::from(nearest.dist_sq.sqrt());
    }
    (sum / tree_points.len() as f64) as f32
}

/// ADD-S by exhaustive search over all point pairs: the reference for [`add_s`], O(n²).
pub fn add_s_brute_force(model: &ModelPoints, est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    let query = QueryMap::new(est, gt);
    let tree_points = model.tree.points();
    let sum: f64 = tree_points
        .iter()
        .map(|x| {
            let q = query.apply(*x);
            let nearest = tree_points
                .iter()
                .map(|&p| dist_sq(q, p))
                .fold(f32::INFINITY, f32::min);
            f64::from(nearest.sqrt())
        })
        .sum();
    (sum / tree_points.len() as f64) as f32
}

/// ADD with the translations left out ("rotation only" in the ConvPoseCNN tables): compares R̂x with Rx.
pub fn add_rotation_only(model: &ModelPoints, est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    add(model, &rotation_part(est), &rotation_part(gt))
}

/// ADD-S with the translations left out ("rotation only"): nearest R̂x for each Rx.
pub fn add_s_rotation_only(model: &ModelPoints, est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    add_s(model, &rotation_part(est), &rotation_part(gt))
}

/// Rotation error (toolbox `re`): acos(clip((trace(R̂·Rᵀ) − 1) / 2, −1, 1)) in degrees, in [0, 180].
///
/// Computed in double precision, as MATLAB does: near 0° the arccosine magnifies any deviation
/// from orthonormality, so the matrices are built from the renormalised quaternions in f64.
pub fn rotation_error_deg(est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    let r_est = rotation_matrix_f64(&est.rotation);
    let r_gt = rotation_matrix_f64(&gt.rotation);
    let cos = (((r_est * r_gt.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees() as f32
}

/// Translation error (toolbox `te`): ‖t − t̂‖ in metres.
pub fn translation_error_m(est: &Isometry3<f32>, gt: &Isometry3<f32>) -> f32 {
    (gt.translation.vector - est.translation.vector).norm()
}

/// The map x ↦ R̂ᵀ(Rx + t − t̂) taking a model point to its ground-truth-posed position,
/// expressed in the estimate's model frame, where the k-d tree lives.
struct QueryMap {
    rotation: Matrix3<f32>,
    offset: Vector3<f32>,
}

impl QueryMap {
    fn new(est: &Isometry3<f32>, gt: &Isometry3<f32>) -> Self {
        let est_rot_inv = est.rotation.inverse();
        Self {
            rotation: (est_rot_inv * gt.rotation)
                .to_rotation_matrix()
                .into_inner(),
            offset: est_rot_inv * (gt.translation.vector - est.translation.vector),
        }
    }

    fn apply(&self, x: [f32; 3]) -> [f32; 3] {
        let q = self.rotation * Vector3::new(x[0], x[1], x[2]) + self.offset;
        [q.x, q.y, q.z]
    }
}

fn rotation_matrix_f64(rotation: &UnitQuaternion<f32>) -> Matrix3<f64> {
    UnitQuaternion::new_normalize(rotation.into_inner().cast::<f64>())
        .to_rotation_matrix()
        .into_inner()
}

fn rotation_part(pose: &Isometry3<f32>) -> Isometry3<f32> {
    Isometry3::from_parts(Vector3::zeros().into(), pose.rotation)
}
