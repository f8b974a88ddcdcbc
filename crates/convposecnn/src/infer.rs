//! `convposecnn infer`: poses of one image as JSON, and the pictures of the paper's qualitative figure.

use crate::atomic::{remove_if_present, write_json_atomic};
use crate::error::{Error, Result};
use crate::estimate::{
    DenseFields, EstimateConfig, PoseEstimate, angle_to_deg, estimate_poses, hough_config_for,
};
use crate::eval::{load_run, parse_aggs};
use crate::options::InferOptions;
use crate::report::plot::line;
use crate::report::write_png;
use hough_vote::CameraIntrinsics;
use image::{Rgb, RgbImage};
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use ycb_data::{CLASS_NAMES, EXTENTS_M, FrameMeta};

/// YCB-Video's first colour camera at 640×480 (fx, fy, cx, cy), used when an image comes without intrinsics.
const YCB_CAMERA: [f64; 4] = [1066.778, 1067.487, 312.9869, 241.3109];
/// The predicted boxes' colour.
const GREEN: Rgb<u8> = Rgb([0, 220, 0]);
/// The ground-truth boxes' colour.
const ORANGE: Rgb<u8> = Rgb([255, 140, 0]);
/// The angular-error map saturates at this angle, in degrees.
const ERROR_MAP_MAX_DEG: f32 = 45.0;

/// One pose in `poses.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PoseJson {
    /// Class id (1..=21).
    pub class_id: u8,
    /// Class name.
    pub name: String,
    /// Rotation as w, x, y, z.
    pub quaternion_wxyz: [f32; 4],
    /// Rotation matrix, row-major.
    pub rotation: [[f32; 3]; 3],
    /// Translation in metres.
    pub translation_m: [f32; 3],
    /// Mean segmentation confidence of the object's pixels.
    pub score: f32,
}

/// `poses.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PosesFile {
    /// The image read.
    pub image: PathBuf,
    /// The aggregation used.
    pub aggregation: String,
    /// The intrinsics used, at the network's resolution: fx, fy, cx, cy.
    pub intrinsics: [f32; 4],
    /// One entry per detected object.
    pub poses: Vec<PoseJson>,
}

/// What `infer` wrote.
#[derive(Debug, Clone)]
pub struct InferOutcome {
    /// The poses.
    pub poses: PosesFile,
    /// Files written.
    pub files: Vec<PathBuf>,
}

impl std::fmt::Display for InferOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for p in &self.poses.poses {
            let t = p.translation_m;
            writeln!(
                f,
                "{:<24} t = [{:.3}, {:.3}, {:.3}] m  q = [{:.3}, {:.3}, {:.3}, {:.3}]  score {:.2}",
                p.name,
                t[0],
                t[1],
                t[2],
                p.quaternion_wxyz[0],
                p.quaternion_wxyz[1],
                p.quaternion_wxyz[2],
                p.quaternion_wxyz[3],
                p.score
            )?;
        }
        let files: Vec<String> = self.files.iter().map(|p| p.display().to_string()).collect();
        write!(
            f,
            "{} objects; wrote {}",
            self.poses.poses.len(),
            files.join(", ")
        )
    }
}

/// The `-meta.mat` beside a dataset colour image (`NNNNNN-color.png`), when there is one.
fn sibling_meta(image: &Path) -> Option<PathBuf> {
    let name = image.file_name()?.to_str()?;
    let stem = name.strip_suffix("-color.png")?;
    let meta = image.with_file_name(format!("{stem}-meta.mat"));
    meta.is_file().then_some(meta)
}

/// Estimates the poses in one image and writes `poses.json`, `boxes.png`, `angular_error.png` and `quat_norm.png`.
pub fn infer(opts: &InferOptions) -> Result<InferOutcome> {
    let spec = parse_aggs(&opts.agg)?;
    let [spec] = spec[..] else {
        return Err(Error::invalid(
            "aggregation",
            &opts.agg,
            "infer takes exactly one aggregation",
        ));
    };
    let run = load_run(&opts.checkpoint, opts.device)?;
    let decoded = image::open(&opts.image).map_err(|source| Error::Image {
        path: opts.image.clone(),
        source,
    })?;
    let original = decoded.to_rgb8();
    let factor = run.downsample.max(1);
    let (w, h) = (original.width() / factor, original.height() / factor);
    if w == 0 || h == 0 {
        return Err(Error::invalid(
            "image",
            opts.image.display(),
            "is smaller than the network's downsampling factor",
        ));
    }
    let image = if factor == 1 {
        original
    } else {
        image::imageops::resize(&original, w, h, image::imageops::FilterType::Triangle)
    };
    let meta = match sibling_meta(&opts.image) {
        Some(path) => Some(ycb_data::mat::read_meta(&path)?),
        None => None,
    };
    let full = match (&opts.intrinsics, &meta) {
        (Some(k), _) => [k.fx, k.fy, k.cx, k.cy],
        (None, Some(m)) => m.fx_fy_cx_cy(),
        (None, None) => {
            let sx = f64::from(w * factor) / 640.0;
            let sy = f64::from(h * factor) / 480.0;
            [
                YCB_CAMERA[0] * sx,
                YCB_CAMERA[1] * sy,
                (YCB_CAMERA[2] + 0.5) * sx - 0.5,
                (YCB_CAMERA[3] + 0.5) * sy - 0.5,
            ]
        }
    };
    let camera = scaled_camera(full, factor);
    crate::atomic::prepare_output_dir(&opts.out)?;
    let fields = run.network.dense_fields(&[&image])?.remove(0);
    let mut extents = vec![[0f32; 3]];
    extents.extend(EXTENTS_M.iter().skip(1).map(|e| e.map(|v| v as f32)));
    let cfg = EstimateConfig {
        hough: hough_config_for(fields.width, fields.height),
        selection: opts.selection,
        aggs: vec![spec],
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let mut result = estimate_poses(&fields, &extents, &camera, &cfg, &mut rng);
    let poses = result.poses.pop().unwrap_or_default();
    let gt: Vec<(u8, Isometry3<f32>)> = meta.as_ref().map(gt_poses).unwrap_or_default();

    let file = PosesFile {
        image: opts.image.clone(),
        aggregation: spec.to_string(),
        intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
        poses: poses.iter().map(pose_json).collect(),
    };
    let out = &opts.out;
    // `poses.json` goes last, so its presence means the pictures beside it belong to it.
    let poses_path = out.join("poses.json");
    remove_if_present(&poses_path)?;
    let mut boxes = image.clone();
    for (class, pose) in &gt {
        draw_box(&mut boxes, *class, pose, &camera, ORANGE);
    }
    for p in &poses {
        draw_box(&mut boxes, p.class_id, &p.cam_from_obj, &camera, GREEN);
    }
    let boxes_path = out.join("boxes.png");
    write_png(&boxes_path, &boxes)?;
    let error_path = out.join("angular_error.png");
    write_png(&error_path, &angular_error_map(&fields, &poses, &gt))?;
    let norm_path = out.join("quat_norm.png");
    write_png(&norm_path, &norm_map(&fields))?;
    write_json_atomic(&poses_path, &file)?;
    Ok(InferOutcome {
        poses: file,
        files: vec![poses_path, boxes_path, error_path, norm_path],
    })
}

/// Intrinsics of the full-size image mapped to one downsampled by `factor` (pixel centres at integers).
fn scaled_camera(k: [f64; 4], factor: u32) -> CameraIntrinsics {
    let f = f64::from(factor);
    let c = |x: f64| ((x + 0.5) / f - 0.5) as f32;
    CameraIntrinsics {
        fx: (k[0] / f) as f32,
        fy: (k[1] / f) as f32,
        cx: c(k[2]),
        cy: c(k[3]),
    }
}

fn gt_poses(meta: &FrameMeta) -> Vec<(u8, Isometry3<f32>)> {
    meta.cls_indexes
        .iter()
        .enumerate()
        .filter_map(|(k, c)| meta.cam_from_obj(k).map(|iso| (c.0, iso.cast::<f32>())))
        .collect()
}

fn pose_json(p: &PoseEstimate) -> PoseJson {
    let r = p.cam_from_obj.rotation.to_rotation_matrix().into_inner();
    let t = p.cam_from_obj.translation.vector;
    PoseJson {
        class_id: p.class_id,
        name: CLASS_NAMES
            .get(usize::from(p.class_id))
            .copied()
            .unwrap_or("unknown")
            .to_string(),
        quaternion_wxyz: quat_agg::wxyz_from_unit_quat(&p.cam_from_obj.rotation),
        rotation: [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
        ],
        translation_m: [t.x, t.y, t.z],
        score: p.score,
    }
}

/// Draws the 12 edges of the class's 3D box (from the dataset's extents) posed by `pose`.
fn draw_box(
    img: &mut RgbImage,
    class: u8,
    pose: &Isometry3<f32>,
    k: &CameraIntrinsics,
    color: Rgb<u8>,
) {
    let Some(ext) = EXTENTS_M.get(usize::from(class)) else {
        return;
    };
    let half = ext.map(|e| e as f32 / 2.0);
    let corners: Vec<Option<(i64, i64)>> = (0..8)
        .map(|i| {
            let p = Point3::new(
                if i & 1 == 0 { -half[0] } else { half[0] },
                if i & 2 == 0 { -half[1] } else { half[1] },
                if i & 4 == 0 { -half[2] } else { half[2] },
            );
            let c = pose * p;
            (c.z > 1e-3).then(|| {
                (
                    (k.fx * c.x / c.z + k.cx).round() as i64,
                    (k.fy * c.y / c.z + k.cy).round() as i64,
                )
            })
        })
        .collect();
    for a in 0..8usize {
        for bit in [1, 2, 4] {
            let b = a | bit;
            if let (true, Some(pa), Some(pb)) = (b != a, corners[a], corners[b]) {
                line(img, pa, pb, color, 2);
            }
        }
    }
}

/// A blue → green → yellow → red ramp for t in 0..=1.
fn ramp(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.33 {
        let s = t / 0.33;
        (0.0, s, 1.0 - s)
    } else if t < 0.66 {
        let s = (t - 0.33) / 0.33;
        (s, 1.0, 0.0)
    } else {
        let s = (t - 0.66) / 0.34;
        (1.0, 1.0 - s, 0.0)
    };
    Rgb([(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8])
}

/// Per labelled pixel: the angle between its dense quaternion and its object's rotation (the ground truth
/// when known, else the aggregate), 0°..45° as blue..red; black where there is no object or no reference.
fn angular_error_map(
    fields: &DenseFields,
    poses: &[PoseEstimate],
    gt: &[(u8, Isometry3<f32>)],
) -> RgbImage {
    let reference = |class: u8| {
        gt.iter()
            .find(|(c, _)| *c == class)
            .map(|(_, p)| p.rotation)
            .or_else(|| {
                poses
                    .iter()
                    .find(|p| p.class_id == class)
                    .map(|p| p.cam_from_obj.rotation)
            })
    };
    let refs: Vec<_> = (0..fields.num_classes as u8).map(reference).collect();
    RgbImage::from_fn(fields.width as u32, fields.height as u32, |u, v| {
        let p = v as usize * fields.width + u as usize;
        let class = fields.labels[p];
        match (class, refs.get(usize::from(class)).and_then(Option::as_ref)) {
            (0, _) | (_, None) => Rgb([0, 0, 0]),
            (_, Some(r)) => angle_to_deg(fields.quaternion_at(class, p), r)
                .map_or(Rgb([0, 0, 0]), |a| ramp(a / ERROR_MAP_MAX_DEG)),
        }
    })
}

/// Per labelled pixel: the norm of its class's raw quaternion, 0..max as blue..red; black on background.
fn norm_map(fields: &DenseFields) -> RgbImage {
    let norm = |p: usize| {
        let q = fields.quaternion_at(fields.labels[p], p);
        q.iter().map(|v| v * v).sum::<f32>().sqrt()
    };
    let max = (0..fields.labels.len())
        .filter(|&p| fields.labels[p] != 0)
        .map(norm)
        .fold(0.0f32, f32::max)
        .max(f32::MIN_POSITIVE);
    RgbImage::from_fn(fields.width as u32, fields.height as u32, |u, v| {
        let p = v as usize * fields.width + u as usize;
        if fields.labels[p] == 0 {
            Rgb([0, 0, 0])
        } else {
            ramp(norm(p) / max)
        }
    })
}
