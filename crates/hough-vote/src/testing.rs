//! Inputs for tests, benches and other harnesses: YCB-Video constants, ideal fields, synthetic frames.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};
use crate::field::{CameraIntrinsics, VoteField};

/// YCB-Video's colour camera for videos 0–59 and the synthetic data (toolbox `globals.m`).
pub const YCB_VIDEO_CAMERA: CameraIntrinsics = CameraIntrinsics {
    fx: 1066.778,
    fy: 1067.487,
    cx: 312.9869,
    cy: 241.3109,
};

/// YCB-Video's `extents.txt` (2·max|coordinate| per model axis, metres), indexed by class id;
/// row 0 is the background.
pub const YCB_VIDEO_EXTENTS_M: [[f32; 3]; 22] = [
    [0.0, 0.0, 0.0],
    [0.105098, 0.103336, 0.147140],
    [0.072948, 0.167432, 0.223122],
    [0.051228, 0.097062, 0.184740],
    [0.068346, 0.070898, 0.118506],
    [0.099712, 0.071530, 0.215002],
    [0.085656, 0.085848, 0.041788],
    [0.140458, 0.136312, 0.044982],
    [0.092226, 0.102030, 0.037278],
    [0.106770, 0.061462, 0.099400],
    [0.146328, 0.202874, 0.039542],
    [0.159810, 0.157306, 0.293620],
    [0.112422, 0.072590, 0.277178],
    [0.161696, 0.163252, 0.060978],
    [0.133400, 0.094318, 0.084588],
    [0.202122, 0.229442, 0.061552],
    [0.106668, 0.108480, 0.240242],
    [0.110210, 0.257878, 0.015808],
    [0.021110, 0.125212, 0.019532],
    [0.140818, 0.174792, 0.040068],
    [0.210450, 0.185262, 0.036514],
    [0.052900, 0.077960, 0.067918],
];

/// Where one object's origin projects and how far it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectCentre {
    /// The object's class id (its label in the label map).
    pub class_id: u8,
    /// The projection `(u, v)` of the object origin, pixels (YCB-Video meta `center`).
    pub center_px: [f32; 2],
    /// The origin's z in the camera frame, metres (`poses[2, 3, k]`).
    pub depth_m: f32,
}

/// The ideal vertex field in [`VoteField`]'s planar layout, as PoseCNN's training targets define it.
///
/// For each pixel `p = (u, v)` labelled with the class of an entry of `objects` (the first entry of
/// that class), the class's channels hold `(c − p) / (‖c − p‖ + 1e−10)` and `ln z`; every other value
/// is 0. Errors when `labels` is not `width·height` long or holds an id not below `num_classes`.
pub fn ground_truth_vertex(
    width: usize,
    height: usize,
    num_classes: usize,
    labels: &[u8],
    objects: &[ObjectCentre],
) -> Result<Vec<f32>> {
    let area = width * height;
    if labels.len() != area {
        return Err(Error::LabelLength {
            expected: area,
            actual: labels.len(),
        });
    }
    let mut vertex = vec![0f32; 3 * num_classes * area];
    for (pixel, &class_id) in labels.iter().enumerate() {
        let class = class_id as usize;
        if class >= num_classes {
            return Err(Error::ClassOutOfRange {
                class_id,
                pixel,
                num_classes,
            });
        }
        let Some(object) = objects
            .iter()
            .find(|o| o.class_id == class_id && class != 0)
        else {
            continue;
        };
        let du = object.center_px[0] - (pixel % width) as f32;
        let dv = object.center_px[1] - (pixel / width) as f32;
        let norm = (du * du + dv * dv).sqrt() + 1e-10;
        let base = 3 * class * area + pixel;
        vertex[base] = du / norm;
        vertex[base + area] = dv / norm;
        vertex[base + 2 * area] = object.depth_m.ln();
    }
    Ok(vertex)
}

/// A synthetic network output: label map, noisy vertex field and the objects that produced them.
#[derive(Debug, Clone)]
pub struct SyntheticFrame {
    /// Image width, 640.
    pub width: usize,
    /// Image height, 480.
    pub height: usize,
    /// 22: background plus the 21 YCB-Video objects.
    pub num_classes: usize,
    /// `H·W` class ids.
    pub labels: Vec<u8>,
    /// `3·num_classes·H·W` values in planar layout (see [`VoteField::new`]).
    pub vertex: Vec<f32>,
    /// [`YCB_VIDEO_EXTENTS_M`] as a vector.
    pub extents_m: Vec<[f32; 3]>,
    /// [`YCB_VIDEO_CAMERA`].
    pub camera: CameraIntrinsics,
    /// The objects drawn, far to near; each keeps well over 500 visible pixels.
    pub objects: Vec<ObjectCentre>,
}

impl SyntheticFrame {
    /// The frame as a checked [`VoteField`].
    pub fn field(&self) -> Result<VoteField<'_>> {
        VoteField::new(
            self.width,
            self.height,
            self.num_classes,
            &self.labels,
            &self.vertex,
        )
    }
}

/// Standard deviation of the angular noise on predicted directions, radians (about 8.6°).
const DIRECTION_NOISE_RAD: f32 = 0.15;
/// Standard deviation of the relative noise on the direction's length.
const LENGTH_NOISE: f32 = 0.1;
/// Fraction of object pixels whose direction is replaced by a random one.
const OUTLIER_FRACTION: f64 = 0.05;
/// Standard deviation of the noise on ln z.
const LN_DEPTH_NOISE: f32 = 0.02;

/// A 640×480 frame with 5 distinct YCB-Video objects at 0.7–1.3 m and noisy directions and depths.
///
/// Each object is an ellipse of its projected x/y extents, centred near one of 5 spread-out
/// positions and drawn far to near. Object pixels predict the direction to the centre with
/// Gaussian angular noise (σ = 0.15 rad), length noise (σ = 10 %) and 5 % random outliers, and
/// ln z with noise σ = 0.02; all other channels hold uniform noise in [−1, 1].
/// The same seed gives the same frame.
pub fn synthetic_frame(seed: u64) -> SyntheticFrame {
    const WIDTH: usize = 640;
    const HEIGHT: usize = 480;
    const NUM_CLASSES: usize = YCB_VIDEO_EXTENTS_M.len();
    const SLOTS: [[f32; 2]; 5] = [
        [130.0, 150.0],
        [320.0, 120.0],
        [510.0, 150.0],
        [210.0, 350.0],
        [440.0, 340.0],
    ];
    let mut rng = StdRng::seed_from_u64(seed);
    let camera = YCB_VIDEO_CAMERA;
    let area = WIDTH * HEIGHT;

    let mut class_ids: Vec<u8> = (1..NUM_CLASSES as u8).collect();
    let mut objects: Vec<(ObjectCentre, [f32; 2], f32)> = SLOTS
        .iter()
        .map(|slot| {
            let pick = rng.random_range(0..class_ids.len());
            let class_id = class_ids.swap_remove(pick);
            let depth_m = rng.random_range(0.7f32..1.3);
            let center_px = [
                slot[0] + rng.random_range(-25.0f32..25.0),
                slot[1] + rng.random_range(-25.0f32..25.0),
            ];
            let extent = YCB_VIDEO_EXTENTS_M[class_id as usize];
            let semi_axes = [
                camera.fx * extent[0] / (2.0 * depth_m),
                camera.fy * extent[1] / (2.0 * depth_m),
            ];
            let angle = rng.random_range(0.0f32..std::f32::consts::PI);
            let object = ObjectCentre {
                class_id,
                center_px,
                depth_m,
            };
            (object, semi_axes, angle)
        })
        .collect();
    objects.sort_by(|a, b| b.0.depth_m.total_cmp(&a.0.depth_m));

    let mut labels = vec![0u8; area];
    for (object, [a, b], angle) in &objects {
        let (sin, cos) = angle.sin_cos();
        let reach = a.max(*b).ceil() as i64 + 1;
        let (cu, cv) = (object.center_px[0], object.center_px[1]);
        for v in (cv as i64 - reach).max(0)..=(cv as i64 + reach).min(HEIGHT as i64 - 1) {
            for u in (cu as i64 - reach).max(0)..=(cu as i64 + reach).min(WIDTH as i64 - 1) {
                let (du, dv) = (u as f32 - cu, v as f32 - cv);
                let (along, across) = (cos * du + sin * dv, -sin * du + cos * dv);
                if (along / a).powi(2) + (across / b).powi(2) <= 1.0 {
                    labels[v as usize * WIDTH + u as usize] = object.class_id;
                }
            }
        }
    }

    let objects: Vec<ObjectCentre> = objects.into_iter().map(|(o, _, _)| o).collect();
    let mut vertex: Vec<f32> = (0..3 * NUM_CLASSES * area)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let ideal = ground_truth_vertex(WIDTH, HEIGHT, NUM_CLASSES, &labels, &objects)
        .unwrap_or_else(|_| unreachable!("labels are built with ids below NUM_CLASSES"));
    // The constant σ values are positive and finite, so the distributions always build.
    let angle_noise = Normal::new(0.0f32, DIRECTION_NOISE_RAD).unwrap_or_else(|_| unreachable!());
    let length_noise = Normal::new(1.0f32, LENGTH_NOISE).unwrap_or_else(|_| unreachable!());
    let depth_noise = Normal::new(0.0f32, LN_DEPTH_NOISE).unwrap_or_else(|_| unreachable!());
    for (pixel, &class_id) in labels.iter().enumerate() {
        if class_id == 0 {
            continue;
        }
        let base = 3 * class_id as usize * area + pixel;
        let (nx, ny) = (ideal[base], ideal[base + area]);
        let angle = if rng.random_bool(OUTLIER_FRACTION) {
            rng.random_range(-std::f32::consts::PI..std::f32::consts::PI)
        } else {
            angle_noise.sample(&mut rng)
        };
        let length = length_noise.sample(&mut rng);
        let (sin, cos) = angle.sin_cos();
        vertex[base] = length * (cos * nx - sin * ny);
        vertex[base + area] = length * (sin * nx + cos * ny);
        vertex[base + 2 * area] = ideal[base + 2 * area] + depth_noise.sample(&mut rng);
    }

    SyntheticFrame {
        width: WIDTH,
        height: HEIGHT,
        num_classes: NUM_CLASSES,
        labels,
        vertex,
        extents_m: YCB_VIDEO_EXTENTS_M.to_vec(),
        camera,
        objects,
    }
}
