//! `convposecnn infer`: poses of one image as JSON, and the pictures of the paper's qualitative figure.

use crate::atomic::{remove_if_present, write_json_atomic};
use crate::error::{Error, Result};
use crate::estimate::{
    DenseFields, EstimateConfig, PoseEstimate, ROI_METHOD, angle_to_deg, estimate_poses,
    estimate_roi_poses, hough_config_for,
};
use crate::network::fields_from_output;
use crate::options::{ImageSize, InferOptions, MAX_IMAGE_PIXELS};
use crate::report::plot::{ColourScale, segment, with_colour_scale, with_legend};
use crate::report::write_png;
use crate::run_folder::{LoadedRun, load_run};
use convposecnn_model::Architecture;
use frames::{ClassId, FrameMeta, Intrinsics, ObjectSet};
use hough_vote::CameraIntrinsics;
use image::{Rgb, RgbImage};
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The predicted boxes' colour.
const GREEN: Rgb<u8> = Rgb([0, 220, 0]);
/// The ground-truth boxes' colour.
const ORANGE: Rgb<u8> = Rgb([255, 140, 0]);
/// The width of the boxes' edges in pixels.
const BOX_THICKNESS_PX: i64 = 2;
/// The angular-error map saturates at this angle, in degrees.
const ERROR_MAP_MAX_DEG: f32 = 45.0;

/// One pose in `poses.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PoseJson {
    /// The network's class id (1..=N, the run's objects in order).
    pub class_id: u8,
    /// The dataset's id of the object (YCB-Video's class id, BOP's `obj_id`).
    pub object_id: u32,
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
    /// Its width and height in pixels.
    pub image_size_px: [u32; 2],
    /// The width and height the network saw it at (and the pictures' size): shrunk to fit
    /// [`InferOptions::max_input`] and downsampled by the run's factor.
    pub network_size_px: [u32; 2],
    /// The aggregation used.
    pub aggregation: String,
    /// The image's intrinsics, at its own size: fx, fy, cx, cy. The poses are in this camera.
    pub image_intrinsics: [f64; 4],
    /// Where they came from: `--intrinsics`, the image's `-meta.mat`, its BOP scene's
    /// `scene_camera.json`, the run's `camera.json`, or YCB-Video's first camera.
    pub intrinsics_from: String,
    /// The same intrinsics scaled to `network_size_px`, as Hough voting and the pictures use them.
    pub intrinsics: [f32; 4],
    /// One entry per detected object, in the image's camera.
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

/// The image's intrinsics at its own size, and where they came from, in this order: `--intrinsics`;
/// the `-meta.mat` beside a YCB-Video image; the `scene_camera.json` of the BOP scene an image
/// `SCENE/rgb/IMID.png` belongs to; the camera of the BOP dataset the run trained on (its
/// `camera.json`, scaled to the image's size); YCB-Video's first camera scaled to the image.
fn image_intrinsics(
    opts: &InferOptions,
    meta: Option<&FrameMeta>,
    run_camera: Option<&bop_data::DatasetCamera>,
    (w0, h0): (u32, u32),
) -> Result<([f64; 4], String)> {
    if let Some(k) = &opts.intrinsics {
        return Ok(([k.fx, k.fy, k.cx, k.cy], "--intrinsics".to_string()));
    }
    if let Some(m) = meta {
        return Ok((m.fx_fy_cx_cy(), "the image's -meta.mat".to_string()));
    }
    if let Some((path, k)) = bop_scene_camera(&opts.image)? {
        return Ok((k, path.display().to_string()));
    }
    if let Some(camera) = run_camera {
        let k = scaled_intrinsics(camera.fx_fy_cx_cy, (camera.width, camera.height), (w0, h0));
        return Ok((k, "the run's camera.json".to_string()));
    }
    let k = ycb_data::ycb_first_camera(w0 as usize, h0 as usize);
    Ok((
        [k.fx, k.fy, k.cx, k.cy],
        "YCB-Video's first camera (no camera given; pass --intrinsics)".to_string(),
    ))
}

/// The `cam_K` of a BOP image `SCENE/rgb/IMID.png` (or `gray/`) from `SCENE/scene_camera.json`,
/// when the image sits in such a scene and the file lists it.
fn bop_scene_camera(image: &Path) -> Result<Option<(PathBuf, [f64; 4])>> {
    let folder = image.parent();
    let in_bop_scene = folder
        .and_then(|f| f.file_name())
        .is_some_and(|n| n == "rgb" || n == "gray");
    let im_id = image
        .file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.parse::<u32>().ok());
    let (Some(scene), Some(im_id), true) = (folder.and_then(Path::parent), im_id, in_bop_scene)
    else {
        return Ok(None);
    };
    let path = scene.join("scene_camera.json");
    if !path.is_file() {
        return Ok(None);
    }
    let cameras = bop_data::read_scene_camera(&path)?;
    Ok(cameras.get(&im_id).map(|c| {
        let k = c.k;
        (path.clone(), [k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]])
    }))
}

/// Estimates the poses in one image and writes `poses.json`, `boxes.png`, `segmentation.png`,
/// `angular_error.png` and `quat_norm.png`.
pub fn infer(opts: &InferOptions) -> Result<InferOutcome> {
    refuse_outputs_over_inputs(
        &opts.out,
        &OUTPUT_FILES,
        &[opts.image.as_path(), opts.checkpoint.as_path()],
    )?;
    let run = load_run(&opts.checkpoint, opts.device)?;
    let original = read_image(&opts.image)?;
    let (w0, h0) = original.dimensions();
    let (image, size) = network_input(opts, original, run.downsample.max(1))?;
    let meta = match sibling_meta(&opts.image) {
        Some(path) => Some(ycb_data::mat::read_meta(&path)?.frame),
        None => None,
    };
    let (full, intrinsics_from) =
        image_intrinsics(opts, meta.as_ref(), run.camera.as_ref(), (w0, h0))?;
    let camera = network_camera(full, (w0, h0), size)?;
    crate::atomic::prepare_output_dir(&opts.out)?;
    // The objects of the run's network: YCB-Video's, or those of the BOP dataset it trained on.
    let box_extents = run.objects.extents_by_class();
    let (fields, poses, method) = estimate_image_poses(opts, &run, &image, &box_extents, &camera)?;
    let gt: Vec<(u8, Isometry3<f32>)> = meta.as_ref().map(gt_poses).unwrap_or_default();

    let file = PosesFile {
        image: opts.image.clone(),
        image_size_px: [w0, h0],
        network_size_px: [size.0, size.1],
        aggregation: method,
        image_intrinsics: full,
        intrinsics_from,
        intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
        poses: poses.iter().map(|p| pose_json(p, &run.objects)).collect(),
    };
    let pictures = Pictures {
        image: &image,
        fields: &fields,
        poses: &poses,
        gt: &gt,
        camera: &camera,
        objects: &run.objects,
        box_extents: &box_extents,
    };
    let files = write_outputs(&opts.out, &file, &pictures)?;
    Ok(InferOutcome { poses: file, files })
}

/// The image as the network sees it, shrunk to fit `--max-size` and downsampled by the run's
/// `factor`, and that size; refuses an image that would lose a side.
fn network_input(
    opts: &InferOptions,
    original: RgbImage,
    factor: u32,
) -> Result<(RgbImage, (u32, u32))> {
    let (w0, h0) = original.dimensions();
    let size = network_size((w0, h0), opts.max_input, factor).ok_or_else(|| {
        Error::invalid(
            "image",
            opts.image.display(),
            format!(
                "is {w0}x{h0}: too small or too narrow for the network once shrunk to fit {} and \
                 downsampled by the run's factor {factor}",
                opts.max_input,
            ),
        )
    })?;
    let image = if size == (w0, h0) {
        original
    } else {
        image::imageops::resize(
            &original,
            size.0,
            size.1,
            image::imageops::FilterType::Triangle,
        )
    };
    Ok((image, size))
}

/// The image's intrinsics `full` (at its size `from`) scaled to the network's size `to`, in the
/// single precision of Hough voting; refused unless its focal lengths and principal point stay usable.
fn network_camera(full: [f64; 4], from: (u32, u32), to: (u32, u32)) -> Result<CameraIntrinsics> {
    let scaled = scaled_intrinsics(full, from, to);
    let camera = CameraIntrinsics {
        fx: scaled[0] as f32,
        fy: scaled[1] as f32,
        cx: scaled[2] as f32,
        cy: scaled[3] as f32,
    };
    let usable = [camera.fx, camera.fy, camera.cx, camera.cy]
        .iter()
        .all(|v| v.is_finite())
        && camera.fx > 0.0
        && camera.fy > 0.0;
    if !usable {
        let [fx, fy, cx, cy] = full;
        return Err(Error::invalid(
            "intrinsics",
            format!("{fx},{fy},{cx},{cy}"),
            format!(
                "scaled to the network's {}x{} they are not finite positive focal lengths and a \
                 finite principal point in single precision",
                to.0, to.1
            ),
        ));
    }
    Ok(camera)
}

/// The network's dense fields of `image` and the poses estimated from them: by the RoI head in a
/// PoseCNN run (whose quaternions then fill the fields' quaternions, for the pictures), else by
/// `--agg` over the dense quaternions; and the method's name.
fn estimate_image_poses(
    opts: &InferOptions,
    run: &LoadedRun,
    image: &RgbImage,
    box_extents: &[[f64; 3]],
    camera: &CameraIntrinsics,
) -> Result<(DenseFields, Vec<PoseEstimate>, String)> {
    let extents: Vec<[f32; 3]> = box_extents.iter().map(|e| e.map(|v| v as f32)).collect();
    let out = run.network.forward(&[image], false)?;
    let (w, h) = (image.width() as usize, image.height() as usize);
    let mut fields = fields_from_output(&out, w, h)?.remove(0);
    let hough = hough_config_for(fields.width, fields.height, false);
    let (mut result, method) = if run.network.model.architecture() == Architecture::PoseCnn {
        let mut per_class: Vec<(u8, [f32; 4])> = Vec::new();
        let result = estimate_roi_poses(&fields, &extents, camera, &hough, |detections| {
            let q = run.network.roi_quaternions(&out, detections)?;
            per_class = detections
                .iter()
                .map(|d| d.class_id)
                .zip(q.clone())
                .collect();
            Ok(q)
        })?;
        // The pictures show each object's RoI quaternion on its pixels.
        fields.quaternion = roi_quaternion_field(&fields, &per_class);
        (result, ROI_METHOD.to_string())
    } else {
        let cfg = EstimateConfig {
            hough,
            selection: opts.selection,
            aggs: vec![opts.agg],
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        (
            estimate_poses(&fields, &extents, camera, &cfg, &mut rng),
            opts.agg.to_string(),
        )
    };
    let poses = result.methods.pop().map(|m| m.poses).unwrap_or_default();
    Ok((fields, poses, method))
}

/// Writes the pictures into `out`, then `poses.json`; returns the files in the order of
/// [`OUTPUT_FILES`].
fn write_outputs(out: &Path, file: &PosesFile, pictures: &Pictures) -> Result<Vec<PathBuf>> {
    let [
        poses_path,
        boxes_path,
        segmentation_path,
        error_path,
        norm_path,
    ] = OUTPUT_FILES.map(|name| out.join(name));
    // `poses.json` goes last, so its presence means the pictures beside it belong to it.
    remove_if_present(&poses_path)?;
    write_png(&boxes_path, &pictures.boxes())?;
    write_png(&segmentation_path, &pictures.segmentation())?;
    write_png(&error_path, &pictures.angular_error())?;
    write_png(&norm_path, &pictures.quat_norm())?;
    write_json_atomic(&poses_path, file)?;
    Ok(vec![
        poses_path,
        boxes_path,
        segmentation_path,
        error_path,
        norm_path,
    ])
}

/// What `infer`'s pictures show: the network's input and fields, the estimated poses and the
/// ground truth of a `-meta.mat`, in the network's camera.
struct Pictures<'a> {
    image: &'a RgbImage,
    fields: &'a DenseFields,
    poses: &'a [PoseEstimate],
    gt: &'a [(u8, Isometry3<f32>)],
    camera: &'a CameraIntrinsics,
    objects: &'a ObjectSet,
    /// The objects' box extents by class id, in metres.
    box_extents: &'a [[f64; 3]],
}

impl Pictures<'_> {
    /// `boxes.png`: the input with the ground-truth boxes and the estimated ones, each estimate
    /// labelled with its object's number, and a legend.
    fn boxes(&self) -> RgbImage {
        let mut boxes = self.image.clone();
        for (class, pose) in self.gt {
            draw_box(
                &mut boxes,
                self.box_extents,
                *class,
                pose,
                self.camera,
                ORANGE,
            );
        }
        for p in self.poses {
            draw_box(
                &mut boxes,
                self.box_extents,
                p.class_id,
                &p.cam_from_obj,
                self.camera,
                GREEN,
            );
        }
        // Each box is labelled with its object's number; the legend names the numbers.
        let mut labelled: Vec<(Rgb<u8>, String)> = Vec::new();
        for p in self.poses {
            let class = ClassId(p.class_id);
            let number = self
                .objects
                .get(class)
                .map_or(u32::from(p.class_id), |o| o.dataset_id)
                .to_string();
            draw_label(
                &mut boxes,
                &number,
                class_colour(p.class_id),
                p,
                self.camera,
            );
            labelled.push((
                class_colour(p.class_id),
                format!("{number}: {}", self.objects.name(class)),
            ));
        }
        let mut legend: Vec<(Rgb<u8>, &str)> = if self.gt.is_empty() {
            vec![(GREEN, "estimated pose (the object's 3d box)")]
        } else {
            vec![
                (GREEN, "estimated pose (the object's 3d box)"),
                (ORANGE, "ground truth (the image's -meta.mat)"),
            ]
        };
        legend.extend(labelled.iter().map(|(c, n)| (*c, n.as_str())));
        with_legend(&boxes, &legend)
    }

    /// `segmentation.png`: the segmentation overlay, with the present objects named below.
    fn segmentation(&self) -> RgbImage {
        let (overlay, present) = segmentation_overlay(self.image, self.fields);
        let mut names: Vec<(Rgb<u8>, String)> = present
            .iter()
            .map(|&c| (class_colour(c), self.objects.name(ClassId(c)).to_string()))
            .collect();
        if names.is_empty() {
            names.push((Rgb([0, 0, 0]), "no object pixel".to_string()));
        }
        let entries: Vec<(Rgb<u8>, &str)> = names.iter().map(|(c, n)| (*c, n.as_str())).collect();
        with_legend(&overlay, &entries)
    }

    /// `angular_error.png`: the angular-error map with its colour scale.
    fn angular_error(&self) -> RgbImage {
        let scale = ColourScale {
            title: if self.gt.is_empty() {
                "angle to the object's estimated rotation [deg]".to_string()
            } else {
                "angle to the object's ground-truth rotation [deg]".to_string()
            },
            min: 0.0,
            max: f64::from(ERROR_MAP_MAX_DEG),
            black: "black: background, or no rotation to compare".to_string(),
        };
        let map = angular_error_map(self.fields, self.poses, self.gt);
        with_colour_scale(&map, ramp, &scale)
    }

    /// `quat_norm.png`: the quaternion-norm map with its colour scale.
    fn quat_norm(&self) -> RgbImage {
        let (picture, max_norm) = norm_map(self.fields);
        let scale = ColourScale {
            title: "norm of the raw quaternion (no unit)".to_string(),
            min: 0.0,
            max: f64::from(max_norm),
            black: "black: background".to_string(),
        };
        with_colour_scale(&picture, ramp, &scale)
    }
}

/// The files `infer` writes into `--out`, in the order of [`InferOutcome::files`].
pub const OUTPUT_FILES: [&str; 5] = [
    "poses.json",
    "boxes.png",
    "segmentation.png",
    "angular_error.png",
    "quat_norm.png",
];

/// Refuses to run when one of the `outputs` in `out` is one of the `inputs` (the same file, by
/// its canonical path), so that `infer` never writes its pictures over what it reads.
fn refuse_outputs_over_inputs(out: &Path, outputs: &[&str], inputs: &[&Path]) -> Result<()> {
    let inputs: Vec<PathBuf> = inputs
        .iter()
        .filter_map(|p| std::fs::canonicalize(p).ok())
        .collect();
    for name in outputs {
        let path = out.join(name);
        if let Ok(canonical) = std::fs::canonicalize(&path)
            && inputs.contains(&canonical)
        {
            return Err(Error::invalid(
                "output",
                path.display(),
                "is one of infer's inputs; choose another --out so that it is not overwritten",
            ));
        }
    }
    Ok(())
}

/// Decodes a colour image as RGB8, after checking the size its header states against
/// [`MAX_IMAGE_PIXELS`], so that a huge image is refused before its pixels are allocated.
fn read_image(path: &Path) -> Result<RgbImage> {
    let image_err = |source| Error::Image {
        path: path.to_path_buf(),
        source,
    };
    let open = || {
        image::ImageReader::open(path)
            .and_then(image::ImageReader::with_guessed_format)
            .map_err(|e| Error::io(path, e))
    };
    // The header alone, without the decoder's allocation limit, so that the size is ours to judge.
    let mut probe = open()?;
    probe.no_limits();
    let (w, h) = probe.into_dimensions().map_err(image_err)?;
    let pixels = u64::from(w) * u64::from(h);
    if pixels > MAX_IMAGE_PIXELS {
        return Err(Error::invalid(
            "image",
            path.display(),
            format!(
                "is {w}x{h}, {:.1} megapixels; images above {} megapixels are refused",
                pixels as f64 / 1e6,
                MAX_IMAGE_PIXELS / 1_000_000
            ),
        ));
    }
    let mut reader = open()?;
    // The header was checked above; these limits hold the decoder to it.
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(w);
    limits.max_image_height = Some(h);
    reader.limits(limits);
    Ok(reader.decode().map_err(image_err)?.into_rgb8())
}

/// The size the network sees a `w`×`h` image at: shrunk, keeping the aspect ratio, until the long
/// side is at most `max`'s longer side and the short side at most its shorter one (never enlarged),
/// then divided by the run's downsampling `factor` (rounding down, as the training frames were).
/// `None` when a side would be 0 pixels.
fn network_size((w, h): (u32, u32), max: ImageSize, factor: u32) -> Option<(u32, u32)> {
    let (long, short) = (w.max(h), w.min(h));
    let (max_long, max_short) = (max.width.max(max.height), max.width.min(max.height));
    let shrink = (f64::from(max_long) / f64::from(long))
        .min(f64::from(max_short) / f64::from(short))
        .min(1.0);
    let side = |n: u32, bound: u32| {
        if shrink < 1.0 {
            // Rounded to the nearest pixel, but never beyond the bound.
            ((f64::from(n) * shrink).round() as u32).min(bound)
        } else {
            n
        }
    };
    let (fit_w, fit_h) = if w >= h {
        (side(w, max_long), side(h, max_short))
    } else {
        (side(w, max_short), side(h, max_long))
    };
    let (nw, nh) = (fit_w / factor.max(1), fit_h / factor.max(1));
    (nw > 0 && nh > 0).then_some((nw, nh))
}

/// Intrinsics `k` (fx, fy, cx, cy) of a `from`-sized image mapped to the same image resized to `to`,
/// with pixel centres at integers: a point seen at (u, v) in the original is seen at
/// ((u + ½)·sx − ½, (v + ½)·sy − ½) in the resized image, sx = to.w / from.w, sy = to.h / from.h.
/// So a pose estimated from the resized image with these intrinsics is the pose in the original
/// image's camera.
fn scaled_intrinsics(k: [f64; 4], from: (u32, u32), to: (u32, u32)) -> [f64; 4] {
    let [fx, fy, cx, cy] = k;
    let size = |(w, h): (u32, u32)| (w as usize, h as usize);
    let s = Intrinsics { fx, fy, cx, cy }.scaled(size(from), size(to));
    [s.fx, s.fy, s.cx, s.cy]
}

fn gt_poses(meta: &FrameMeta) -> Vec<(u8, Isometry3<f32>)> {
    meta.cls_indexes
        .iter()
        .enumerate()
        .filter_map(|(k, c)| meta.cam_from_obj(k).map(|iso| (c.0, iso.cast::<f32>())))
        .collect()
}

fn pose_json(p: &PoseEstimate, objects: &ObjectSet) -> PoseJson {
    let r = p.cam_from_obj.rotation.to_rotation_matrix().into_inner();
    let t = p.cam_from_obj.translation.vector;
    PoseJson {
        class_id: p.class_id,
        object_id: objects.get(ClassId(p.class_id)).map_or(0, |o| o.dataset_id),
        name: objects.name(ClassId(p.class_id)).to_string(),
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

/// Draws the 12 edges of the class's 3D box (`extents` by class id, the dataset's) posed by `pose`.
fn draw_box(
    img: &mut RgbImage,
    extents: &[[f64; 3]],
    class: u8,
    pose: &Isometry3<f32>,
    k: &CameraIntrinsics,
    color: Rgb<u8>,
) {
    let Some(ext) = extents.get(usize::from(class)) else {
        return;
    };
    let half = ext.map(|e| e as f32 / 2.0);
    let corners: Vec<Option<(f64, f64)>> = (0..8)
        .map(|i| {
            let p = Point3::new(
                if i & 1 == 0 { -half[0] } else { half[0] },
                if i & 2 == 0 { -half[1] } else { half[1] },
                if i & 4 == 0 { -half[2] } else { half[2] },
            );
            let c = (pose * p).cast::<f64>();
            // Projected in f64, where a far-off pose or a huge focal length stays finite; the
            // segments are clipped to the picture, and any endpoint that is not finite is skipped.
            (c.z > 1e-3).then(|| {
                (
                    f64::from(k.fx) * c.x / c.z + f64::from(k.cx),
                    f64::from(k.fy) * c.y / c.z + f64::from(k.cy),
                )
            })
        })
        .collect();
    for a in 0..8usize {
        for bit in [1, 2, 4] {
            let b = a | bit;
            if let (true, Some(pa), Some(pb)) = (b != a, corners[a], corners[b]) {
                segment(img, pa, pb, color, BOX_THICKNESS_PX);
            }
        }
    }
}

/// `text` at the projection of the object's origin, in `colour` on a dark backing.
fn draw_label(
    img: &mut RgbImage,
    text: &str,
    colour: Rgb<u8>,
    pose: &PoseEstimate,
    k: &CameraIntrinsics,
) {
    let t = pose.cam_from_obj.translation.vector.cast::<f64>();
    if t.z <= 1e-3 {
        return;
    }
    let u = f64::from(k.fx) * t.x / t.z + f64::from(k.cx);
    let v = f64::from(k.fy) * t.y / t.z + f64::from(k.cy);
    if !(u.is_finite() && v.is_finite()) {
        return;
    }
    let (x, y) = (u.round() as i64 - 2, v.round() as i64 - 3);
    crate::report::font::draw_text(img, x + 1, y + 1, text, 1, Rgb([0, 0, 0]));
    crate::report::font::draw_text(img, x, y, text, 1, colour);
}

/// Distinct colours for the object classes, class 1 first; more classes cycle through them.
const CLASS_COLOURS: [Rgb<u8>; 10] = [
    Rgb([230, 25, 75]),
    Rgb([60, 180, 75]),
    Rgb([255, 225, 25]),
    Rgb([0, 130, 200]),
    Rgb([245, 130, 48]),
    Rgb([145, 30, 180]),
    Rgb([70, 240, 240]),
    Rgb([240, 50, 230]),
    Rgb([210, 245, 60]),
    Rgb([250, 190, 212]),
];

/// The colour of an object class (1 and up) in `segmentation.png`.
fn class_colour(class: u8) -> Rgb<u8> {
    CLASS_COLOURS[usize::from(class.max(1) - 1) % CLASS_COLOURS.len()]
}

/// The network's input, dimmed, with each pixel the network gives an object mixed half and half
/// with that object's colour; and the classes that have a pixel, in id order.
fn segmentation_overlay(image: &RgbImage, fields: &DenseFields) -> (RgbImage, Vec<u8>) {
    let mut present = std::collections::BTreeSet::new();
    let picture = RgbImage::from_fn(image.width(), image.height(), |u, v| {
        let Rgb(px) = *image.get_pixel(u, v);
        let (fu, fv) = (u as usize, v as usize);
        let label = if fu < fields.width && fv < fields.height {
            fields.labels[fv * fields.width + fu]
        } else {
            0
        };
        if label == 0 {
            return Rgb(px.map(|c| c / 2));
        }
        present.insert(label);
        let Rgb(colour) = class_colour(label);
        Rgb(std::array::from_fn(|i| {
            ((u16::from(px[i]) + u16::from(colour[i])) / 2) as u8
        }))
    });
    (picture, present.into_iter().collect())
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

/// A dense quaternion field (planar `[4·C, H, W]`) holding, on each pixel labelled with a class
/// of `per_class`, that class's RoI quaternion: so the pictures of a PoseCNN run show its one
/// quaternion per object where the segmentation puts the object.
fn roi_quaternion_field(fields: &DenseFields, per_class: &[(u8, [f32; 4])]) -> Vec<f32> {
    let area = fields.width * fields.height;
    let mut field = vec![0f32; 4 * fields.num_classes * area];
    for (p, &class) in fields.labels.iter().enumerate() {
        if let Some((_, q)) = per_class.iter().find(|(c, _)| *c == class) {
            for (k, v) in q.iter().enumerate() {
                field[(4 * usize::from(class) + k) * area + p] = *v;
            }
        }
    }
    field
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

/// Per labelled pixel: the norm of its class's raw quaternion, 0..max as blue..red; black on
/// background. Returns the picture and the max.
fn norm_map(fields: &DenseFields) -> (RgbImage, f32) {
    let norm = |p: usize| {
        let q = fields.quaternion_at(fields.labels[p], p);
        q.iter().map(|v| v * v).sum::<f32>().sqrt()
    };
    let max = (0..fields.labels.len())
        .filter(|&p| fields.labels[p] != 0)
        .map(norm)
        .fold(0.0f32, f32::max)
        .max(f32::MIN_POSITIVE);
    let picture = RgbImage::from_fn(fields.width as u32, fields.height as u32, |u, v| {
        let p = v as usize * fields.width + u as usize;
        if fields.labels[p] == 0 {
            Rgb([0, 0, 0])
        } else {
            ramp(norm(p) / max)
        }
    });
    (picture, max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    const VGA: ImageSize = ImageSize {
        width: 640,
        height: 480,
    };

    #[test]
    fn images_are_shrunk_to_fit_the_network_input_and_never_enlarged() {
        assert_eq!(network_size((1280, 960), VGA, 1), Some((640, 480)));
        assert_eq!(network_size((8000, 6000), VGA, 1), Some((640, 480)));
        assert_eq!(network_size((4000, 3000), VGA, 2), Some((320, 240)));
        // Portrait images fit the long side to the longer bound.
        assert_eq!(network_size((3000, 4000), VGA, 1), Some((480, 640)));
        // Wider than 4:3: the long side decides.
        assert_eq!(network_size((1920, 1080), VGA, 1), Some((640, 360)));
        // Small images keep their size; the run's factor still applies, rounding down as training does.
        assert_eq!(network_size((160, 128), VGA, 1), Some((160, 128)));
        assert_eq!(network_size((161, 129), VGA, 2), Some((80, 64)));
        assert_eq!(network_size((1, 1), VGA, 2), None);
        assert_eq!(network_size((100_000, 1), VGA, 1), None);
        for (w, h) in [(641, 481), (7999, 5997), (12345, 678), (3, 9000)] {
            if let Some((nw, nh)) = network_size((w, h), VGA, 1) {
                assert!(
                    nw.max(nh) <= 640 && nw.min(nh) <= 480,
                    "{w}x{h} → {nw}x{nh}"
                );
            }
        }
    }

    #[test]
    fn a_pose_projects_into_the_resized_image_where_the_original_shows_it() {
        // The poses come out in the original image's camera: with the scaled intrinsics, every
        // point of the scene lands in the resized image where the resize moves its original pixel.
        let k = [1066.778, 1067.487, 1900.2, 1410.7];
        let (from, to) = ((4000, 3000), (640, 480));
        let s = scaled_intrinsics(k, from, to);
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.05, 0.9),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.5)),
        );
        let (sx, sy) = (640.0 / 4000.0, 480.0 / 3000.0);
        for corner in [[0.05, 0.02, -0.03], [-0.04, 0.06, 0.01], [0.0, 0.0, 0.0]] {
            let c = pose * Point3::new(corner[0], corner[1], corner[2]);
            let (u, v) = (k[0] * c.x / c.z + k[2], k[1] * c.y / c.z + k[3]);
            let (u2, v2) = (s[0] * c.x / c.z + s[2], s[1] * c.y / c.z + s[3]);
            assert!((u2 - ((u + 0.5) * sx - 0.5)).abs() < 1e-9, "{u2} vs {u}");
            assert!((v2 - ((v + 0.5) * sy - 0.5)).abs() < 1e-9, "{v2} vs {v}");
        }
        // No resize, no change.
        assert_eq!(scaled_intrinsics(k, from, from), k);
    }

    #[test]
    fn a_box_with_huge_intrinsics_or_a_far_off_pose_is_drawn_at_once() {
        // Before the drawer clipped, the first of these stepped through about 10³⁰ pixels (a hang).
        let mut img = RgbImage::new(160, 128);
        // Lifted by half its height, the box's lower edges along x lie in the plane y = 0 and
        // project onto row cy = 64, from u = −10³⁰ to u = +10³⁰.
        let extents = ycb_data::ycb_video_objects().extents_by_class();
        let lift = extents[2][1] as f32 / 2.0;
        for (k, t) in [
            ([1e30f32, 1e30, 80.0, 64.0], [0.0, lift, 1.0]),
            ([f32::MAX, f32::MAX, 80.0, 64.0], [0.1, -0.1, 1.0]),
            ([100.0, 100.0, 80.0, 64.0], [1e30, 0.0, 1.0]),
            ([100.0, 100.0, 80.0, 64.0], [f32::INFINITY, 0.0, 1.0]),
            ([100.0, 100.0, 80.0, 64.0], [f32::NAN, 0.0, 1.0]),
        ] {
            let camera = CameraIntrinsics {
                fx: k[0],
                fy: k[1],
                cx: k[2],
                cy: k[3],
            };
            let pose = Isometry3::translation(t[0], t[1], t[2]);
            draw_box(&mut img, &extents, 2, &pose, &camera, GREEN);
        }
        // Clipped to the picture, those edges colour row 64 from end to end.
        assert!((0..160).all(|u| *img.get_pixel(u, 64) == GREEN));
    }
}
