//! `convposecnn eval`: one forward pass per frame feeds every requested aggregation; the metrics and
//! the report files follow the YCB-Video toolbox.

use crate::bop19::{BopEvalOptions, BopScores};
use crate::dataset::open_dataset;
use crate::distributed::{Collective, SingleProcess, collective_error, rank_slice};
use crate::error::{Error, Result};
use crate::estimate::{
    DenseFields, EstimateConfig, FramePoses, QuaternionSelection, ROI_METHOD, estimate_poses,
    estimate_roi_poses, hough_config_for,
};
use crate::frames::{camera_of, gt_pose, load_frame, oracle_fields};
use crate::network::fields_from_output;
use crate::options::{EvalOptions, EvalSource};
use crate::progress::Progress;
use crate::report::{
    Bop19Figures, Report, ReportFiles, bop_file_name, write_bop_csv, write_report_files,
};
use crate::run_folder::{LoadedRun, load_run};
use adds_metrics::{
    BopRow, ClassDenseSummary, DENSE_BOUNDARY_RADIUS_PX, DensePixel, DenseQuaternionStats,
    DenseSummary, InstanceErrors, InstanceJob, MethodInstances, ModelPoints, SegmentationCounts,
};
use convposecnn_model::{Architecture, ModelOutput};
use frames::{ClassId, Frame, FrameId, FrameSource, ObjectSet, TrainingTargets};
use hough_vote::HoughConfig;
use nalgebra::Isometry3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use std::sync::Arc;
use std::time::Instant;

/// The BOP19 `time` of an image whose time was not measured.
const BOP_TIME_NOT_MEASURED: f64 = -1.0;

/// The folder of an evaluation's report that holds the BOP19 scores and per-estimate errors.
pub const BOP19_FOLDER: &str = "bop19";

/// The BOP19 targets of the images evaluated, written as `targets_evaluated.json` into `out`.
fn evaluated_targets(
    path: &std::path::Path,
    ids: &[FrameId],
    out: &std::path::Path,
) -> Result<std::path::PathBuf> {
    let images: std::collections::BTreeSet<(u32, u32)> = ids.iter().map(bop_ids).collect();
    let kept: Vec<bop_data::Target> = bop_data::read_targets(path)?
        .into_iter()
        .filter(|t| images.contains(&(t.scene_id, t.im_id)))
        .collect();
    let written = out.join("targets_evaluated.json");
    bop_data::write_targets(&written, &kept)?;
    Ok(written)
}

/// The BOP errors asked for, without VSD when an evaluated image has no depth image: VSD
/// compares rendered with measured depth, and real photographs often come without (the other
/// two errors, and the BOP19 recalls of each, need none). The user is told.
fn errors_the_images_allow(opts: &EvalOptions, ids: &[FrameId]) -> Vec<crate::bop19::BopError> {
    use crate::bop19::BopError;
    if !opts.bop_errors.contains(&BopError::Vsd) {
        return opts.bop_errors.clone();
    }
    let Ok(dataset) = bop_data::BopDataset::open(&opts.data) else {
        return opts.bop_errors.clone();
    };
    let without_depth = ids
        .iter()
        .map(bop_ids)
        .filter(|&(scene, image)| {
            !dataset
                .scene(&opts.split, scene)
                .depth_path(image)
                .is_file()
        })
        .count();
    if without_depth == 0 {
        return opts.bop_errors.clone();
    }
    log::warn!(
        "{without_depth} of the {} evaluated images have no depth image: VSD, which needs it, is \
         not scored, and so neither is the BOP19 average recall (MSSD and MSPD are)",
        ids.len()
    );
    opts.bop_errors
        .iter()
        .copied()
        .filter(|e| *e != BopError::Vsd)
        .collect()
}

/// The report's view of the BOP19 scores.
fn bop19_figures(scores: &BopScores) -> Bop19Figures {
    Bop19Figures {
        average_recall: scores.bop19_average_recall,
        average_recall_vsd: scores.bop19_average_recall_vsd,
        average_recall_mssd: scores.bop19_average_recall_mssd,
        average_recall_mspd: scores.bop19_average_recall_mspd,
        targets: scores.targets,
    }
}

/// What an evaluation produced.
#[derive(Debug, Clone)]
pub struct EvalOutcome {
    /// The `report.json` content.
    pub report: Report,
    /// The files written.
    pub files: ReportFiles,
    /// Mean seconds per frame of the forward pass (or the oracle's field construction).
    pub forward_s: f64,
    /// On a BOP dataset with targets: the BOP19 scores of the results CSV.
    pub bop_scores: Option<BopScores>,
}

impl std::fmt::Display for EvalOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = &self.report;
        writeln!(
            f,
            "{} frames, {} instances, segmentation IoU {:.3}",
            r.frames, r.instances, r.segmentation_iou
        )?;
        writeln!(
            f,
            "{:<16} {:>8} {:>8} {:>10} {:>10} {:>10}",
            "method", "ADD", "ADD-S", "rot ADD", "rot ADD-S", "t err [cm]"
        )?;
        for m in &r.methods {
            let t = m
                .mean_translation_error_m
                .map_or_else(|| "-".to_string(), |t| format!("{:.2}", t * 100.0));
            writeln!(
                f,
                "{:<16} {:>8.1} {:>8.1} {:>10.1} {:>10.1} {:>10}",
                m.name, m.auc_add, m.auc_adds, m.rot_auc_add, m.rot_auc_adds, t
            )?;
        }
        write!(
            f,
            "wrote {}, {}, {} curve pictures, {} and {}",
            self.files.json.display(),
            self.files.markdown.display(),
            self.files.curves_png.len(),
            self.files.curves_csv.display(),
            self.files.bop_csv.display()
        )?;
        if let Some(scores) = &self.bop_scores {
            write!(f, "\n{scores}")?;
        }
        Ok(())
    }
}

/// BOP scene and image ids of a frame: a BOP image's own, else the video and frame numbers
/// (synthetic frames: scene 0).
fn bop_ids(id: &FrameId) -> (u32, u32) {
    match *id {
        FrameId::Video { video, frame } => (video, frame),
        FrameId::Synthetic { index } => (0, index),
        FrameId::Bop { scene, image, .. } => (scene, image),
    }
}

/// Refuses a network trained for other objects than the dataset's: its class channels would mean
/// other objects. Ids and names are compared, so a run of YCB-Video's layout (ids 1..=21 named
/// `002_master_chef_can` …) is refused on YCB-V's BOP layout (the same ids named `obj_000001` …,
/// whose models are re-centred, so that the poses differ too).
fn check_same_objects(
    trained: &ObjectSet,
    data: &ObjectSet,
    checkpoint: &std::path::Path,
) -> Result<()> {
    let listed = |set: &ObjectSet| -> Vec<(u32, String)> {
        set.objects()
            .iter()
            .map(|o| (o.dataset_id, o.name.clone()))
            .collect()
    };
    if listed(trained) == listed(data) {
        return Ok(());
    }
    let show = |set: &ObjectSet| -> String {
        let names = set.class_names();
        let first: Vec<&str> = names.iter().skip(1).take(3).copied().collect();
        format!("{} objects ({}, …)", set.len(), first.join(", "))
    };
    Err(Error::Run {
        path: checkpoint.to_path_buf(),
        reason: format!(
            "was trained for {}, but the dataset has {}",
            show(trained),
            show(data)
        ),
    })
}

/// The ground-truth object pixels of one frame for the dense diagnostics: every pixel whose
/// ground-truth label is an object with an annotated pose (vertex weight > 0), with the raw quaternion
/// of `fields` in that ground-truth class's channels and the object's ground-truth rotation.
///
/// The predicted labels of `fields` play no part, so the figures are the same with `--gt-seg`.
/// A pixel whose class has no channels in `fields` is left out.
fn dense_pixels(fields: &DenseFields, targets: &TrainingTargets) -> Result<Vec<DensePixel>> {
    let area = targets.num_pixels();
    if (fields.width, fields.height) != (targets.width, targets.height)
        || fields.quaternion.len() != 4 * fields.num_classes * area
    {
        return Err(Error::invalid(
            "dense fields",
            format!(
                "{}x{} with {} quaternion values for {} classes",
                fields.width,
                fields.height,
                fields.quaternion.len(),
                fields.num_classes
            ),
            format!(
                "the frame is {}x{}; 4 values per class per pixel are needed",
                targets.width, targets.height
            ),
        ));
    }
    Ok((0..area)
        .filter(|&p| {
            let class = targets.label[p];
            class != 0 && usize::from(class) < fields.num_classes && targets.vertex_weight[p] > 0.0
        })
        .map(|p| DensePixel {
            pixel: p,
            predicted_wxyz: fields.quaternion_at(targets.label[p], p),
            gt_wxyz: std::array::from_fn(|j| targets.quaternion[j * area + p]),
        })
        .collect())
}

/// The errors of the ground-truth instances of `frame` under each method of `poses`: entry m
/// follows `poses.methods[m]` and holds one record per instance with an annotated pose and a model,
/// in annotation order.
///
/// Each instance is scored against the estimate of its class ([`adds_metrics::match_by_class`]),
/// or with `multi_instance` against the nearest unused estimate of its class
/// ([`adds_metrics::match_nearest_within_class`]); one left without an estimate is missed.
fn frame_instance_errors(
    frame: &Frame,
    points: &[ModelPoints],
    poses: &FramePoses,
    multi_instance: bool,
) -> Vec<Vec<InstanceErrors>> {
    let instances: Vec<(u8, Isometry3<f32>, &ModelPoints)> = frame
        .meta
        .cls_indexes
        .iter()
        .enumerate()
        .filter_map(|(k, class)| {
            let gt = gt_pose(frame, k)?;
            let model = points.get(class.index().wrapping_sub(1))?;
            Some((class.0, gt, model))
        })
        .collect();
    let gt_classes: Vec<u8> = instances.iter().map(|(class, ..)| *class).collect();
    let jobs: Vec<InstanceJob<'_>> = poses
        .methods
        .iter()
        .flat_map(|method| {
            let matches = if multi_instance {
                let estimates: Vec<(u8, [f32; 3])> = method
                    .poses
                    .iter()
                    .map(|p| (p.class_id, p.cam_from_obj.translation.vector.into()))
                    .collect();
                let gts: Vec<(u8, [f32; 3])> = instances
                    .iter()
                    .map(|(class, gt, _)| (*class, gt.translation.vector.into()))
                    .collect();
                adds_metrics::match_nearest_within_class(&estimates, &gts)
            } else {
                let estimate_classes: Vec<u8> = method.poses.iter().map(|p| p.class_id).collect();
                adds_metrics::match_by_class(&estimate_classes, &gt_classes)
            };
            matches
                .into_iter()
                .zip(&instances)
                .map(|(matched, &(class_id, gt, model))| InstanceJob {
                    model,
                    class_id,
                    est: matched.map(|i| method.poses[i].cam_from_obj),
                    gt,
                })
        })
        .collect();
    // One batch for all methods, so that rayon spreads the whole frame; jobs are method-major.
    let errors = adds_metrics::instance_errors_batch(&jobs);
    let n = instances.len();
    (0..poses.methods.len())
        .map(|m| errors[m * n..(m + 1) * n].to_vec())
        .collect()
}

/// What one frame adds to an evaluation; the report is the frames' results merged in frame
/// order, so that it is the same whether one process evaluates every frame or several processes
/// evaluate a slice each.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct FrameResult {
    /// Per method, the errors of the frame's ground-truth instances.
    per_method: Vec<Vec<InstanceErrors>>,
    segmentation: SegmentationCounts,
    dense: DenseQuaternionStats,
    dense_per_class: std::collections::BTreeMap<u8, DenseQuaternionStats>,
    bop_rows: Vec<BopRow>,
    forward_s: f64,
}

/// The generator of frame `index`'s RANSAC draws and oracle noise: keyed by the frame, so that a
/// frame's estimate does not depend on the frames evaluated before it (nor on which process
/// evaluates it).
fn frame_rng(seed: u64, index: usize) -> StdRng {
    StdRng::seed_from_u64(
        seed ^ (index as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15),
    )
}

/// Evaluates as `opts` says and writes the report files into `opts.out`.
pub fn evaluate(opts: &EvalOptions, progress: &mut dyn Progress) -> Result<EvalOutcome> {
    evaluate_with(opts, progress, &SingleProcess)?.ok_or_else(|| Error::Run {
        path: opts.out.clone(),
        reason: "a single-process evaluation wrote no report".to_string(),
    })
}

/// Evaluates as `opts` says as one of `comm`'s processes: each rank evaluates a contiguous slice
/// of the frames, rank 0 gathers every frame's results, merges them in frame order and writes the
/// report files into `opts.out`, the same files as one process writes. `None` on the other ranks.
pub fn evaluate_with(
    opts: &EvalOptions,
    progress: &mut dyn Progress,
    comm: &dyn Collective,
) -> Result<Option<EvalOutcome>> {
    let root = comm.is_root();
    let setup = prepare_evaluation(opts)?;
    if root {
        crate::atomic::prepare_output_dir(&opts.out)?;
    }
    let names = method_names(opts, setup.roi_head);
    let slice = rank_slice(setup.ids.len(), comm.rank(), comm.world_size());
    let results = evaluate_frames(opts, &setup, slice, progress)?;
    let Some(results) = gather_results(results, comm)? else {
        return Ok(None);
    };
    let merged = merge_results(&results, names.len());
    write_outcome(opts, &setup, &names, &merged, progress).map(Some)
}

/// The frames an evaluation covers and what it evaluates them with.
struct Setup {
    dataset: Arc<dyn FrameSource>,
    objects: ObjectSet,
    /// The frames to evaluate, in order.
    ids: Vec<FrameId>,
    /// The trained network; `None` for the oracle.
    run: Option<LoadedRun>,
    oracle_noise_deg: f64,
    /// The BOP19 targets file of the split, on a BOP dataset that has one.
    bop_targets: Option<std::path::PathBuf>,
    /// The factor the frames are downsampled by: the network's, 1 for the oracle.
    downsample: u32,
    points: Vec<ModelPoints>,
    /// Per class, background first, its model's extents in metres.
    extents: Vec<[f32; 3]>,
    /// PoseCNN's rotations come from its RoI head, one method in place of the aggregations.
    roi_head: bool,
}

/// Opens the dataset, lists the frames to evaluate, and loads the network (checking that it was
/// trained for the dataset's objects) and the models.
fn prepare_evaluation(opts: &EvalOptions) -> Result<Setup> {
    if let EvalSource::Oracle { noise_deg } = opts.source {
        // The one check of EvalSource::oracle, for options built by hand.
        EvalSource::oracle(noise_deg)?;
    }
    let dataset = open_dataset(&opts.data, opts.format)?;
    let objects = dataset.objects().clone();
    let ids = frames_to_evaluate(opts, dataset.as_ref())?;
    let (run, oracle_noise_deg) = match &opts.source {
        EvalSource::Oracle { noise_deg } => (None, *noise_deg),
        EvalSource::Network { checkpoint } => (Some(load_run(checkpoint, opts.device)?), 0.0),
    };
    if let Some(r) = &run {
        check_same_objects(&r.objects, &objects, &r.checkpoint)?;
    }
    let bop_targets = dataset.bop_targets(&opts.split, opts.targets.as_deref());
    let downsample = run.as_ref().map_or(1, |r| r.downsample);
    let models = dataset.models()?;
    let points: Vec<ModelPoints> = models
        .iter()
        .map(|m| ModelPoints::new(&m.points))
        .collect::<std::result::Result<_, _>>()?;
    let mut extents = vec![[0f32; 3]];
    extents.extend(models.iter().map(|m| m.extents_m));
    let roi_head = run
        .as_ref()
        .is_some_and(|r| r.network.model.architecture() == Architecture::PoseCnn);
    Ok(Setup {
        dataset,
        objects,
        ids,
        run,
        oracle_noise_deg,
        bop_targets,
        downsample,
        points,
        extents,
        roi_head,
    })
}

/// The frames of `opts.split` to evaluate, at most `opts.max_frames`; an error when there are
/// none.
fn frames_to_evaluate(opts: &EvalOptions, dataset: &dyn FrameSource) -> Result<Vec<FrameId>> {
    let mut ids = dataset.evaluation_frames(&opts.split, opts.targets.as_deref())?;
    if let Some(n) = opts.max_frames {
        ids.truncate(n);
    }
    if ids.is_empty() {
        return Err(Error::invalid("split", &opts.split, "lists no frames"));
    }
    Ok(ids)
}

/// The names of the report's methods: PoseCNN's RoI head, or the aggregations.
fn method_names(opts: &EvalOptions, roi_head: bool) -> Vec<String> {
    if roi_head {
        vec![ROI_METHOD.to_string()]
    } else {
        opts.aggs.iter().map(ToString::to_string).collect()
    }
}

/// Evaluates the frames `slice` of `setup.ids`, reporting each to `progress`.
fn evaluate_frames(
    opts: &EvalOptions,
    setup: &Setup,
    slice: std::ops::Range<usize>,
    progress: &mut dyn Progress,
) -> Result<Vec<FrameResult>> {
    let mut results = Vec::with_capacity(slice.len());
    progress.start("eval", slice.len() as u64);
    for (n, id) in setup.ids[slice.clone()].iter().enumerate() {
        results.push(evaluate_frame(opts, setup, id, slice.start + n)?);
        progress.update(n as u64 + 1, "");
    }
    progress.finish();
    Ok(results)
}

/// Evaluates frame `id`, the `index`-th of the evaluation: its fields, their statistics, its
/// poses, its rows of the results CSV and its instances' errors.
fn evaluate_frame(
    opts: &EvalOptions,
    setup: &Setup,
    id: &FrameId,
    index: usize,
) -> Result<FrameResult> {
    let mut rng = frame_rng(opts.seed, index);
    let frame = load_frame(setup.dataset.as_ref(), id, setup.downsample)?;
    let targets = frame.targets()?;
    let started = Instant::now();
    let (mut fields, output) = frame_fields(setup, &frame, &targets, &mut rng)?;
    let forward_s = started.elapsed().as_secs_f64();
    let FrameStatistics {
        segmentation,
        dense,
        dense_per_class,
    } = frame_statistics(setup.roi_head, &fields, &frame, &targets)?;
    if opts.gt_seg {
        fields.labels = frame.label.clone();
        fields.confidence = vec![1.0; fields.labels.len()];
    }
    let poses = frame_poses(opts, setup, &fields, output.as_ref(), &frame, &mut rng)?;
    let bop_rows = frame_bop_rows(opts, &setup.objects, id, &poses, forward_s);
    Ok(FrameResult {
        per_method: frame_instance_errors(&frame, &setup.points, &poses, opts.multi_instance),
        segmentation,
        dense,
        dense_per_class,
        bop_rows,
        forward_s,
    })
}

/// The dense fields of `frame`: the network's, with its output for PoseCNN's RoI head, or the
/// oracle's from the ground truth `targets`.
fn frame_fields(
    setup: &Setup,
    frame: &Frame,
    targets: &TrainingTargets,
    rng: &mut StdRng,
) -> Result<(DenseFields, Option<ModelOutput>)> {
    match &setup.run {
        None => Ok((
            oracle_fields(
                targets,
                setup.objects.num_classes(),
                setup.oracle_noise_deg,
                rng,
            )?,
            None,
        )),
        Some(r) => {
            let out = r.network.forward(&[&frame.color], false)?;
            let fields = fields_from_output(&out, targets.width, targets.height)?.remove(0);
            Ok((fields, Some(out)))
        }
    }
}

/// One frame's segmentation counts and dense quaternion statistics.
struct FrameStatistics {
    segmentation: SegmentationCounts,
    dense: DenseQuaternionStats,
    dense_per_class: std::collections::BTreeMap<u8, DenseQuaternionStats>,
}

/// The segmentation counts of the labels of `fields`, and the statistics of its dense
/// quaternions over the frame and per ground-truth class.
fn frame_statistics(
    roi_head: bool,
    fields: &DenseFields,
    frame: &Frame,
    targets: &TrainingTargets,
) -> Result<FrameStatistics> {
    let mut segmentation = SegmentationCounts::new();
    let mut dense = DenseQuaternionStats::new(DENSE_BOUNDARY_RADIUS_PX);
    let mut dense_per_class: std::collections::BTreeMap<u8, DenseQuaternionStats> =
        std::collections::BTreeMap::new();
    segmentation.add_frame(&fields.labels, &frame.label)?;
    // PoseCNN has no dense quaternions to diagnose.
    let pixels = if roi_head {
        Vec::new()
    } else {
        dense_pixels(fields, targets)?
    };
    dense.add_frame(&targets.label, targets.width, targets.height, &pixels)?;
    let mut by_class: std::collections::BTreeMap<u8, Vec<DensePixel>> = Default::default();
    for p in &pixels {
        by_class.entry(targets.label[p.pixel]).or_default().push(*p);
    }
    for (class, class_pixels) in by_class {
        dense_per_class
            .entry(class)
            .or_insert_with(|| DenseQuaternionStats::new(DENSE_BOUNDARY_RADIUS_PX))
            .add_frame(&targets.label, targets.width, targets.height, &class_pixels)?;
    }
    Ok(FrameStatistics {
        segmentation,
        dense,
        dense_per_class,
    })
}

/// The poses of `frame`: PoseCNN's from its RoI head on the network's `output`, else those of
/// the aggregations of `fields`.
fn frame_poses(
    opts: &EvalOptions,
    setup: &Setup,
    fields: &DenseFields,
    output: Option<&ModelOutput>,
    frame: &Frame,
    rng: &mut StdRng,
) -> Result<FramePoses> {
    let cfg = estimate_config(opts, fields);
    match (&setup.run, output) {
        (Some(r), Some(out)) if setup.roi_head => estimate_roi_poses(
            fields,
            &setup.extents,
            &camera_of(frame),
            &cfg.hough,
            |detections| r.network.roi_quaternions(out, detections),
        ),
        _ => Ok(estimate_poses(
            fields,
            &setup.extents,
            &camera_of(frame),
            &cfg,
            rng,
        )),
    }
}

/// How `opts` estimates poses from `fields`: the Hough layer sized for the fields, and the
/// quaternion selection and the aggregations.
fn estimate_config(opts: &EvalOptions, fields: &DenseFields) -> EstimateConfig {
    let base_hough = hough_config_for(fields.width, fields.height, opts.multi_instance);
    EstimateConfig {
        hough: HoughConfig {
            label_threshold: opts.min_pixels.unwrap_or(base_hough.label_threshold),
            subpixel: opts.refine_centre,
            ..base_hough
        },
        // The segmentation does not tell instances of one class apart; their Hough inliers do.
        selection: if opts.multi_instance {
            QuaternionSelection::HoughInliers
        } else {
            opts.selection
        },
        aggs: opts.aggs.clone(),
    }
}

/// The results-CSV rows of frame `id`: the poses of the first method, timed (forward pass, Hough
/// voting and that method) with `opts.timings`.
fn frame_bop_rows(
    opts: &EvalOptions,
    objects: &ObjectSet,
    id: &FrameId,
    poses: &FramePoses,
    forward_s: f64,
) -> Vec<BopRow> {
    let (scene, image) = bop_ids(id);
    let time_s = if opts.timings {
        forward_s
            + poses.hough_time.as_secs_f64()
            + poses.methods.first().map_or(0.0, |m| m.time.as_secs_f64())
    } else {
        BOP_TIME_NOT_MEASURED
    };
    let mut bop_rows = Vec::new();
    if let Some(first) = poses.methods.first() {
        for p in &first.poses {
            // The dataset's own object id (BOP's obj_id; YCB-Video's class id).
            let Some(object) = objects.get(ClassId(p.class_id)) else {
                continue;
            };
            bop_rows.push(BopRow::from_pose(
                scene,
                image,
                object.dataset_id,
                f64::from(p.score),
                &p.cam_from_obj,
                time_s,
            ));
        }
    }
    bop_rows
}

/// Every frame's results merged in frame order.
struct MergedResults {
    /// Per method, the errors of every ground-truth instance.
    per_method: Vec<Vec<InstanceErrors>>,
    segmentation: SegmentationCounts,
    dense: DenseQuaternionStats,
    dense_per_class: std::collections::BTreeMap<u8, DenseQuaternionStats>,
    bop_rows: Vec<BopRow>,
    /// The sum of the frames' forward times in seconds.
    forward_total: f64,
}

/// Merges the frames' `results` in their order, for `methods` methods.
fn merge_results(results: &[FrameResult], methods: usize) -> MergedResults {
    let mut merged = MergedResults {
        per_method: vec![Vec::new(); methods],
        segmentation: SegmentationCounts::new(),
        dense: DenseQuaternionStats::new(DENSE_BOUNDARY_RADIUS_PX),
        dense_per_class: std::collections::BTreeMap::new(),
        bop_rows: Vec::new(),
        forward_total: 0.0,
    };
    for r in results {
        for (all, errors) in merged.per_method.iter_mut().zip(&r.per_method) {
            all.extend_from_slice(errors);
        }
        merged.segmentation.merge(&r.segmentation);
        merged.dense.merge(&r.dense);
        for (class, stats) in &r.dense_per_class {
            merged
                .dense_per_class
                .entry(*class)
                .or_insert_with(|| DenseQuaternionStats::new(DENSE_BOUNDARY_RADIUS_PX))
                .merge(stats);
        }
        merged.bop_rows.extend_from_slice(&r.bop_rows);
        merged.forward_total += r.forward_s;
    }
    merged
}

/// Writes the report files of the merged results into `opts.out`: the results CSV, its BOP19
/// scores where the dataset has targets, and the report.
fn write_outcome(
    opts: &EvalOptions,
    setup: &Setup,
    names: &[String],
    merged: &MergedResults,
    progress: &mut dyn Progress,
) -> Result<EvalOutcome> {
    let methods: Vec<MethodInstances<'_>> = names
        .iter()
        .zip(&merged.per_method)
        .map(|(name, instances)| MethodInstances { name, instances })
        .collect();
    let mut report = build_report(&setup.objects, setup.ids.len(), merged, &methods)?;
    let dataset_name = opts.data.file_name().map_or_else(
        || "dataset".to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let title = report_title(opts, &dataset_name);
    let bop_csv = write_bop_csv(
        &opts.out,
        &merged.bop_rows,
        &bop_file_name(&dataset_name, &opts.split),
    )?;
    let bop_scores = score_bop_csv(opts, setup, &bop_csv, progress)?;
    if let Some(scores) = &bop_scores {
        report.bop19 = Some(bop19_figures(scores));
    }
    let files = write_report_files(&opts.out, &title, &report, &methods, bop_csv)?;
    Ok(EvalOutcome {
        report,
        files,
        forward_s: merged.forward_total / setup.ids.len() as f64,
        bop_scores,
    })
}

/// The report of `frames` frames' merged results under `methods`, with the dense diagnostics of
/// each class.
fn build_report(
    objects: &ObjectSet,
    frames: usize,
    merged: &MergedResults,
    methods: &[MethodInstances<'_>],
) -> Result<Report> {
    // ADD-S for the dataset's own symmetric objects (BOP: those with symmetries in models_info.json).
    let symmetric = objects.symmetric_classes();
    let class_names = objects.class_names();
    let eval = adds_metrics::build_report(
        frames,
        &merged.segmentation,
        &class_names,
        &symmetric,
        methods,
    )?;
    let dense = DenseSummary {
        per_class: merged
            .dense_per_class
            .iter()
            .map(|(class, stats)| {
                let name = objects.name(ClassId(*class));
                ClassDenseSummary::new(*class, name, &stats.summary())
            })
            .collect(),
        ..merged.dense.summary()
    };
    Ok(Report::from_eval(&eval, dense))
}

/// The report's title: the dataset's folder name, the split and the mode (oracle, GT
/// segmentation).
fn report_title(opts: &EvalOptions, dataset_name: &str) -> String {
    let mode = if matches!(opts.source, EvalSource::Oracle { .. }) {
        " (oracle)"
    } else if opts.gt_seg {
        " (GT segm.)"
    } else {
        ""
    };
    format!("ConvPoseCNN on {dataset_name}, split {}{mode}", opts.split)
}

/// The BOP19 scores of the results CSV `bop_csv`, written into `opts.out`'s [`BOP19_FOLDER`];
/// `None` without targets or with no BOP error asked for.
fn score_bop_csv(
    opts: &EvalOptions,
    setup: &Setup,
    bop_csv: &std::path::Path,
    progress: &mut dyn Progress,
) -> Result<Option<BopScores>> {
    // With --max-frames the targets of the frames left out would count as misses.
    let bop_targets = match (&setup.bop_targets, opts.max_frames) {
        (Some(path), Some(_)) => Some(evaluated_targets(path, &setup.ids, &opts.out)?),
        (targets, _) => targets.clone(),
    };
    let Some(targets) = bop_targets.filter(|_| !opts.bop_errors.is_empty()) else {
        return Ok(None);
    };
    let errors = errors_the_images_allow(opts, &setup.ids);
    let scores = crate::bop19::score(
        &BopEvalOptions {
            dataset: opts.data.clone(),
            results: bop_csv.to_path_buf(),
            targets: Some(targets),
            split: opts.split.clone(),
            errors,
            out: opts.out.join(BOP19_FOLDER),
        },
        progress,
    )?;
    Ok(Some(scores))
}

/// Every rank's frame results, in rank order (which is frame order), at rank 0; `None` on the
/// other ranks. One process keeps its own.
fn gather_results(
    results: Vec<FrameResult>,
    comm: &dyn Collective,
) -> Result<Option<Vec<FrameResult>>> {
    if comm.world_size() == 1 {
        return Ok(Some(results));
    }
    let bytes =
        serde_json::to_vec(&results).map_err(|e| collective_error("gather", e.to_string()))?;
    let Some(all) = comm.gather_bytes(&bytes)? else {
        return Ok(None);
    };
    let mut merged = Vec::new();
    for (rank, bytes) in all.iter().enumerate() {
        let part: Vec<FrameResult> = serde_json::from_slice(bytes).map_err(|e| {
            collective_error(
                "gather",
                format!("rank {rank} sent unreadable results: {e}"),
            )
        })?;
        merged.extend(part);
    }
    Ok(Some(merged))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_pixels_take_the_ground_truth_class_channels() {
        // A 3×1 frame: background, an object of class 2 with a pose, an object of class 1 without one.
        let (w, h, classes) = (3, 1, 4);
        let mut quaternion = vec![0f32; 4 * classes * w * h];
        let mut set = |class: usize, p: usize, q: [f32; 4]| {
            for (j, v) in q.iter().enumerate() {
                quaternion[(4 * class + j) * w * h + p] = *v;
            }
        };
        set(2, 1, [0.0, 2.0, 0.0, 0.0]);
        set(3, 1, [9.0, 9.0, 9.0, 9.0]);
        let fields = DenseFields {
            width: w,
            height: h,
            num_classes: classes,
            // The predicted label of pixel 1 is 3; its ground truth, 2, decides the channels.
            labels: vec![0, 3, 1],
            confidence: vec![1.0; 3],
            vertex: vec![0.0; 3 * classes * w * h],
            quaternion,
        };
        let targets = TrainingTargets {
            width: w,
            height: h,
            label: vec![0, 2, 1],
            vertex: vec![0.0; 3 * w * h],
            vertex_weight: vec![0.0, 10.0, 0.0],
            quaternion: vec![0.0, 0.6, 0.0, 0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            objects: Vec::new(),
        };
        let pixels = dense_pixels(&fields, &targets).unwrap();
        assert_eq!(
            pixels,
            [DensePixel {
                pixel: 1,
                predicted_wxyz: [0.0, 2.0, 0.0, 0.0],
                gt_wxyz: [0.6, 0.8, 0.0, 0.0],
            }]
        );
        let small = DenseFields { width: 2, ..fields };
        assert!(dense_pixels(&small, &targets).is_err());
    }
}
