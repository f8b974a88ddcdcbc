//! The BOP19 average recalls of a results file, as bop_toolkit's `scripts/eval_bop19_pose.py`
//! computes them, in one process and without OpenGL: what `convposecnn bop-eval` runs, and what
//! `convposecnn eval` runs on the CSV it writes for a BOP dataset.
//!
//! The files come through `bop_data`; the errors, the matching and the scores are
//! `adds_metrics::bop19`'s; VSD's depth renders are `mesh_raster::render_depth`'s. This module
//! only walks the targets as `eval_calc_errors.py` and `eval_calc_scores.py` do: per image and
//! target object, the `inst_count` best estimates against every ground truth of that object, then
//! per error type and threshold the greedy matching and the recall pooled over the dataset.

use crate::atomic::{prepare_output_dir, write_json_atomic};
use crate::error::{Error, Result};
use crate::progress::Progress;
use adds_metrics::bop19::vsd::{Misalignment, Visibility, VsdConfig, VsdDepths};
use adds_metrics::bop19::{
    self, ErrorJob, EvalModel, GtInstance, MAX_SYM_DISC_STEP, MatchEstimate, MatchGroup, PoseErrors,
};
use bop_data::{BopDataset, ResultRow};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

/// One of the three BOP19 pose errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum BopError {
    /// Visible Surface Discrepancy: needs the test images' depth.
    Vsd,
    /// Maximum Symmetry-aware Surface Distance.
    Mssd,
    /// Maximum Symmetry-aware Projection Distance.
    Mspd,
}

impl BopError {
    /// The name bop_toolkit gives it (`vsd`, `mssd`, `mspd`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Vsd => "vsd",
            Self::Mssd => "mssd",
            Self::Mspd => "mspd",
        }
    }

    /// Parses a comma-separated list (`vsd,mssd,mspd`), or `all`.
    pub fn parse_list(list: &str) -> Result<Vec<BopError>> {
        if list.trim() == "all" {
            return Ok(vec![Self::Vsd, Self::Mssd, Self::Mspd]);
        }
        let mut out: Vec<BopError> = list
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(str::parse)
            .collect::<Result<_>>()?;
        out.sort();
        out.dedup();
        if out.is_empty() {
            return Err(Error::invalid("error list", list, "names no error"));
        }
        Ok(out)
    }
}

impl FromStr for BopError {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "vsd" => Ok(Self::Vsd),
            "mssd" => Ok(Self::Mssd),
            "mspd" => Ok(Self::Mspd),
            _ => Err(Error::invalid(
                "BOP error",
                s,
                "expected `vsd`, `mssd`, `mspd` or `all`",
            )),
        }
    }
}

/// `convposecnn bop-eval`.
#[derive(Debug, Clone)]
pub struct BopEvalOptions {
    /// The dataset root in the BOP layout (`models_eval/`, `<split>/<scene>/`, `camera.json`).
    pub dataset: PathBuf,
    /// The results file (`METHOD_DATASET-SPLIT.csv`, BOP19's CSV format).
    pub results: PathBuf,
    /// The targets; `<dataset>/test_targets_bop19.json` when `None`.
    pub targets: Option<PathBuf>,
    /// The split folder holding the scenes (`test`).
    pub split: String,
    /// The errors to compute (BOP19's average recall needs all three).
    pub errors: Vec<BopError>,
    /// The folder for `scores_bop19.json` and the per-estimate errors.
    pub out: PathBuf,
}

/// The average recall and its parts for one error type.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorScores {
    /// `bop19_average_recall_<error>`: the mean of `recalls`, as `np.mean` sums.
    pub average_recall: f64,
    /// Recall per threshold (VSD: τ-major, thresholds inner).
    pub recalls: Vec<f64>,
    /// Matched ground truths per threshold.
    pub true_positives: Vec<usize>,
}

/// `scores_bop19.json`: bop_toolkit's keys, and the parts behind them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BopScores {
    /// The mean of the three average recalls; `None` unless all three were computed.
    pub bop19_average_recall: Option<f64>,
    /// AR_vsd, when computed.
    pub bop19_average_recall_vsd: Option<f64>,
    /// AR_mssd, when computed.
    pub bop19_average_recall_mssd: Option<f64>,
    /// AR_mspd, when computed.
    pub bop19_average_recall_mspd: Option<f64>,
    /// Mean of the per-image times of the results file in seconds; −1 when any is −1 (not measured).
    pub bop19_average_time_per_image: f64,
    /// The valid ground-truth instances: the recalls' denominator.
    pub targets: usize,
    /// Estimates in the results file.
    pub estimates: usize,
    /// Estimates evaluated (the `inst_count` best per target).
    pub estimates_evaluated: usize,
    /// Per error type, its recalls.
    pub per_error: BTreeMap<String, ErrorScores>,
    /// Wall time of this evaluation in seconds.
    pub seconds: f64,
}

impl std::fmt::Display for BopScores {
    /// A table: per error its average recall and its recall at each threshold (for VSD the
    /// mean over τ at each threshold), then the BOP19 score and the time per image.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "BOP19 on {} targets ({} of {} estimates evaluated) in {:.2} s",
            self.targets, self.estimates_evaluated, self.estimates, self.seconds
        )?;
        writeln!(f, "error  AR      recall at thresholds 1..10")?;
        for (name, scores) in &self.per_error {
            let per_threshold: Vec<f64> = if name == "vsd" {
                let n = scores.recalls.len() / 10;
                (0..10)
                    .map(|th| {
                        (0..n).map(|tau| scores.recalls[tau * 10 + th]).sum::<f64>() / n as f64
                    })
                    .collect()
            } else {
                scores.recalls.clone()
            };
            let recalls: Vec<String> = per_threshold.iter().map(|r| format!("{r:.3}")).collect();
            writeln!(
                f,
                "{name:<6} {:.4}  {}{}",
                scores.average_recall,
                recalls.join(" "),
                if name == "vsd" {
                    "  (mean over τ)"
                } else {
                    ""
                }
            )?;
        }
        match self.bop19_average_recall {
            Some(ar) => write!(f, "BOP19 average recall {ar:.4}")?,
            None => write!(f, "BOP19 average recall needs vsd, mssd and mspd")?,
        }
        if self.bop19_average_time_per_image >= 0.0 {
            write!(
                f,
                "; {:.3} s per image (the results file's times)",
                self.bop19_average_time_per_image
            )?;
        }
        Ok(())
    }
}

/// One evaluated estimate of bop_toolkit's errors files (`errors_<scene>.json`): its errors
/// against each ground truth of its object (gt ids as strings, one value per τ for VSD).
#[derive(Debug, Clone, PartialEq, Serialize)]
struct EstimateErrors {
    scene_id: u32,
    im_id: u32,
    obj_id: u32,
    est_id: usize,
    score: f64,
    errors: BTreeMap<String, Vec<f64>>,
    gt_visib_fracts: BTreeMap<String, f64>,
}

/// The dataset's name in a BOP results file name (`METHOD_DATASET-SPLIT[_ID].csv`), as
/// `inout.parse_result_filename` reads it; it picks VSD's δ.
fn dataset_name(results: &Path) -> Result<String> {
    let name = results
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = name.split('.').next().unwrap_or_default();
    let dataset = stem
        .split('_')
        .nth(1)
        .and_then(|d| d.split('-').next())
        .filter(|d| !d.is_empty());
    dataset.map(str::to_string).ok_or_else(|| Error::Run {
        path: results.to_path_buf(),
        reason: "is not named as BOP results are, `METHOD_DATASET-SPLIT.csv` (for example \
                 `mymethod_lmo-test.csv`); the dataset's name decides VSD's tolerance"
            .into(),
    })
}

/// An image's evaluation inputs gathered from the scene files.
struct ImageGts {
    k: Matrix3<f64>,
    depth_scale: f64,
    gts: Vec<bop_data::GtPose>,
    visib: Vec<f64>,
}

/// The estimates of one (image, object) that are evaluated, best first, with their est ids.
struct Evaluated<'a> {
    rows: Vec<&'a ResultRow>,
    /// Indices into the image's ground truths of this object's instances.
    gt_ids: Vec<usize>,
}

/// The files [`score`] reads before it writes anything.
struct ScoreInputs {
    /// The dataset's name in the results file's name; it picks VSD's δ.
    dataset_kind: String,
    dataset: BopDataset,
    rows: Vec<ResultRow>,
    targets: Vec<bop_data::Target>,
    infos: BTreeMap<u32, bop_data::ModelInfo>,
    camera: bop_data::DatasetCamera,
}

/// Each target's `inst_count` by scene, image and object.
type TargetsByScene = BTreeMap<u32, BTreeMap<u32, BTreeMap<u32, usize>>>;

/// The estimates by (scene, image, object), in file order.
type EstimatesByTarget<'a> = BTreeMap<(u32, u32, u32), Vec<&'a ResultRow>>;

/// Match groups: each its image's index into [`Walk::validity`] and its estimates.
type Groups = Vec<(usize, Vec<MatchEstimate>)>;

/// What the evaluation of every image reads: the options, the dataset, the estimates and the
/// models.
struct ImageContext<'a> {
    opts: &'a BopEvalOptions,
    dataset: &'a BopDataset,
    estimates: &'a EstimatesByTarget<'a>,
    models: &'a BTreeMap<u32, EvalModel>,
    /// The meshes of VSD's renders; empty without VSD.
    meshes: &'a BTreeMap<u32, mesh_raster::Mesh>,
    vsd_config: VsdConfig<'a>,
    /// The camera's image width, which MSPD is normalised by.
    width_factor: f64,
}

/// What the walk over the targeted images gathers for the recalls and the errors files.
struct Walk {
    /// Per error type (MSSD, MSPD), its match groups.
    groups: BTreeMap<BopError, Groups>,
    /// VSD's match groups, per τ.
    vsd_groups: Vec<Groups>,
    /// Per image, which of its ground truths count.
    validity: Vec<Vec<bool>>,
    /// The errors files' entries, by error type and scene.
    files: BTreeMap<(BopError, u32), Vec<EstimateErrors>>,
    valid_targets: usize,
    evaluated_count: usize,
}

/// One image's errors of its evaluated estimates against the ground truths of their objects, in
/// job order (object, estimate, ground truth); `point` and `vsd` are empty when not computed.
struct ImageErrors<'a> {
    scene_id: u32,
    im_id: u32,
    /// The image's index into [`Walk::validity`].
    image_ix: usize,
    image: &'a ImageGts,
    point: Vec<PoseErrors>,
    vsd: Vec<Vec<f64>>,
}

/// Evaluates `opts.results` and writes `scores_bop19.json` and the per-estimate errors
/// (`errors/<error>_<scene>.json`, bop_toolkit's layout) into `opts.out`.
pub fn score(opts: &BopEvalOptions, progress: &mut dyn Progress) -> Result<BopScores> {
    let started = Instant::now();
    let inputs = read_inputs(opts)?;
    prepare_output_dir(&opts.out)?;
    let by_scene = targets_by_image(&inputs.targets);
    let estimates = estimates_by_target(&inputs.rows);
    let (models, meshes) = load_models(&inputs, opts.errors.contains(&BopError::Vsd))?;
    let taus = bop19::vsd_taus();
    let context = ImageContext {
        opts,
        dataset: &inputs.dataset,
        estimates: &estimates,
        models: &models,
        meshes: &meshes,
        vsd_config: VsdConfig {
            delta_mm: bop19::vsd::vsd_delta_mm(&inputs.dataset_kind),
            taus: &taus,
            misalignment: Misalignment::RelativeToDiameter(0.0),
            visibility: Visibility::Bop19,
        },
        width_factor: f64::from(inputs.camera.width),
    };
    let walk = walk_images(&context, &by_scene, progress)?;
    let per_error = per_error_scores(&opts.errors, &walk);
    write_error_files(&opts.out, &taus, &walk.files)?;
    let scores = bop_scores(per_error, &walk, &inputs.rows, started);
    write_json_atomic(&opts.out.join("scores_bop19.json"), &scores)?;
    Ok(scores)
}

/// Reads the results, the targets and the dataset's models info and camera, and checks that the
/// results and the targets name only the dataset's objects and the results only targeted images.
fn read_inputs(opts: &BopEvalOptions) -> Result<ScoreInputs> {
    let dataset_kind = dataset_name(&opts.results)?;
    let dataset = BopDataset::open(&opts.dataset)?;
    let rows = bop_data::read_results_csv(&opts.results)?;
    let targets_path = opts
        .targets
        .clone()
        .unwrap_or_else(|| dataset.targets_bop19_path());
    let targets = bop_data::read_targets(&targets_path)?;
    let infos = bop_data::read_models_info(&dataset.models_eval_info_path())?;
    let objects: BTreeSet<u32> = infos.keys().copied().collect();
    let images: BTreeSet<(u32, u32)> = targets.iter().map(|t| (t.scene_id, t.im_id)).collect();
    bop_data::check_results_against(&opts.results, &rows, &objects, &images)?;
    if let Some(t) = targets.iter().find(|t| !objects.contains(&t.obj_id)) {
        return Err(Error::Run {
            path: targets_path,
            reason: format!(
                "targets object {} of image {}/{}, which models_eval/models_info.json does not list",
                t.obj_id, t.scene_id, t.im_id
            ),
        });
    }
    let camera = bop_data::read_camera(&dataset.camera_path())?;
    Ok(ScoreInputs {
        dataset_kind,
        dataset,
        rows,
        targets,
        infos,
        camera,
    })
}

/// The targets by scene, image and object; a later entry for the same object wins, as the
/// script's dict does.
fn targets_by_image(targets: &[bop_data::Target]) -> TargetsByScene {
    let mut by_scene = TargetsByScene::new();
    for t in targets {
        by_scene
            .entry(t.scene_id)
            .or_default()
            .entry(t.im_id)
            .or_default()
            .insert(t.obj_id, t.inst_count as usize);
    }
    by_scene
}

/// The estimates of `rows` by (scene, image, object), in file order.
fn estimates_by_target(rows: &[ResultRow]) -> EstimatesByTarget<'_> {
    let mut estimates = EstimatesByTarget::new();
    for row in rows {
        estimates
            .entry((row.scene_id, row.im_id, row.obj_id))
            .or_default()
            .push(row);
    }
    estimates
}

/// The models of the targeted objects: models_eval points for MSSD/MSPD and, with `needs_vsd`,
/// its mesh for VSD's renders (bop_toolkit renders models_eval too).
fn load_models(
    inputs: &ScoreInputs,
    needs_vsd: bool,
) -> Result<(BTreeMap<u32, EvalModel>, BTreeMap<u32, mesh_raster::Mesh>)> {
    let target_objects: BTreeSet<u32> = inputs.targets.iter().map(|t| t.obj_id).collect();
    let mut models = BTreeMap::new();
    let mut meshes = BTreeMap::new();
    for &obj in &target_objects {
        let info = &inputs.infos[&obj];
        let path = inputs.dataset.model_eval_path(obj);
        let ply = bop_data::read_ply(&path)?;
        if needs_vsd {
            meshes.insert(obj, vsd_mesh(&ply, &path)?);
        }
        models.insert(obj, eval_model(info, ply.vertices_mm));
    }
    Ok((models, meshes))
}

/// The mesh of a models_eval PLY (read from `path`) for VSD's renders.
fn vsd_mesh(ply: &bop_data::PlyMesh, path: &Path) -> Result<mesh_raster::Mesh> {
    let vertices = ply
        .vertices_mm
        .iter()
        .map(|p| nalgebra::Point3::new(p[0] as f32, p[1] as f32, p[2] as f32))
        .collect();
    mesh_raster::Mesh::new(vertices, ply.faces.clone()).map_err(|e| Error::Run {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// The MSSD/MSPD model of an object: its models_eval points and the symmetries of its info.
fn eval_model(info: &bop_data::ModelInfo, points: Vec<[f64; 3]>) -> EvalModel {
    let discrete: Vec<_> = info.symmetries_discrete.clone();
    let continuous: Vec<bop19::ContinuousSymmetry> = info
        .symmetries_continuous
        .iter()
        .map(|c| bop19::ContinuousSymmetry {
            axis: Vector3::from(c.axis),
            offset: Vector3::from(c.offset_mm),
        })
        .collect();
    EvalModel {
        points,
        symmetries: bop19::symmetry_transformations(&discrete, &continuous, MAX_SYM_DISC_STEP),
        diameter_mm: info.diameter_mm,
    }
}

/// Evaluates every targeted image, scene by scene, reporting each done image to `progress`.
fn walk_images(
    context: &ImageContext<'_>,
    by_scene: &TargetsByScene,
    progress: &mut dyn Progress,
) -> Result<Walk> {
    let mut walk = Walk {
        groups: BTreeMap::new(),
        vsd_groups: vec![Vec::new(); context.vsd_config.taus.len()],
        validity: Vec::new(),
        files: BTreeMap::new(),
        valid_targets: 0,
        evaluated_count: 0,
    };
    let total_images: usize = by_scene.values().map(BTreeMap::len).sum();
    progress.start("bop-eval", total_images as u64);
    let mut done = 0;
    for (&scene_id, scene_targets) in by_scene {
        let scene = context.dataset.scene(&context.opts.split, scene_id);
        let annotations = SceneAnnotations::read(&scene)?;
        for (&im_id, im_targets) in scene_targets {
            let image = annotations.image(&scene, im_id)?;
            walk.add_image(context, &scene, (scene_id, im_id), &image, im_targets)?;
            done += 1;
            progress.update(done, "");
        }
    }
    progress.finish();
    Ok(walk)
}

/// A scene's annotation files, by image.
struct SceneAnnotations {
    gt: BTreeMap<u32, Vec<bop_data::GtPose>>,
    camera: BTreeMap<u32, bop_data::SceneCamera>,
    info: BTreeMap<u32, Vec<bop_data::GtInfo>>,
}

impl SceneAnnotations {
    /// Reads the scene's `scene_gt.json`, `scene_camera.json` and `scene_gt_info.json`.
    fn read(scene: &bop_data::BopScene) -> Result<Self> {
        Ok(Self {
            gt: bop_data::read_scene_gt(&scene.scene_gt_path())?,
            camera: bop_data::read_scene_camera(&scene.scene_camera_path())?,
            info: bop_data::read_scene_gt_info(&scene.scene_gt_info_path())?,
        })
    }

    /// The evaluation inputs of targeted image `im_id`: an error when a file has no entry for it,
    /// or when `scene_gt_info.json` lists another number of instances than `scene_gt.json`.
    fn image(&self, scene: &bop_data::BopScene, im_id: u32) -> Result<ImageGts> {
        let missing = |what: &str, path: PathBuf| Error::Run {
            path,
            reason: format!("has no entry for image {im_id}, a target ({what})"),
        };
        let gts = self
            .gt
            .get(&im_id)
            .ok_or_else(|| missing("ground truth", scene.scene_gt_path()))?
            .clone();
        let cam = self
            .camera
            .get(&im_id)
            .ok_or_else(|| missing("camera", scene.scene_camera_path()))?;
        let info = self
            .info
            .get(&im_id)
            .ok_or_else(|| missing("visibility", scene.scene_gt_info_path()))?;
        if info.len() != gts.len() {
            return Err(Error::Run {
                path: scene.scene_gt_info_path(),
                reason: format!(
                    "lists {} instances for image {im_id}, scene_gt.json {}",
                    info.len(),
                    gts.len()
                ),
            });
        }
        Ok(ImageGts {
            k: cam.k,
            depth_scale: cam.depth_scale,
            visib: info.iter().map(|i| i.visib_fract).collect(),
            gts,
        })
    }
}

impl Walk {
    /// Evaluates one image: which of its ground truths count, the errors of its evaluated
    /// estimates (filed for the errors files) and its match groups.
    fn add_image(
        &mut self,
        context: &ImageContext<'_>,
        scene: &bop_data::BopScene,
        (scene_id, im_id): (u32, u32),
        image: &ImageGts,
        im_targets: &BTreeMap<u32, usize>,
    ) -> Result<()> {
        let valid = image_valid_gts(image, im_targets);
        self.valid_targets += valid.iter().filter(|v| **v).count();
        let image_ix = self.validity.len();
        self.validity.push(valid);

        let evaluated =
            evaluated_estimates(context.estimates, (scene_id, im_id), image, im_targets);
        self.evaluated_count += evaluated.iter().map(|(_, e)| e.rows.len()).sum::<usize>();
        let errors = &context.opts.errors;
        let point = if errors.contains(&BopError::Mssd) || errors.contains(&BopError::Mspd) {
            point_errors(image, &evaluated, context.models)
        } else {
            Vec::new()
        };
        let vsd = if errors.contains(&BopError::Vsd) {
            vsd_errors(
                scene,
                im_id,
                image,
                &evaluated,
                context.meshes,
                context.models,
                &context.vsd_config,
            )?
        } else {
            Vec::new()
        };
        let image_errors = ImageErrors {
            scene_id,
            im_id,
            image_ix,
            image,
            point,
            vsd,
        };
        let mut first_job = 0;
        for (obj, e) in &evaluated {
            self.add_object(context, &image_errors, *obj, e, first_job);
            first_job += e.rows.len() * e.gt_ids.len();
        }
        Ok(())
    }

    /// Files the errors of object `obj`'s evaluated estimates `e`, whose jobs start at
    /// `first_job`, and adds the object's match groups: one per error type, one per τ for VSD.
    fn add_object(
        &mut self,
        context: &ImageContext<'_>,
        image: &ImageErrors<'_>,
        obj: u32,
        e: &Evaluated<'_>,
        first_job: usize,
    ) {
        let diameter = context.models[&obj].diameter_mm;
        let mut per_error: BTreeMap<BopError, Vec<MatchEstimate>> = BTreeMap::new();
        let mut per_tau: Vec<Vec<MatchEstimate>> = vec![Vec::new(); context.vsd_config.taus.len()];
        for (est_id, row) in e.rows.iter().enumerate() {
            let first = first_job + est_id * e.gt_ids.len();
            let jobs = first..first + e.gt_ids.len();
            for &kind in &context.opts.errors {
                let raw = image.raw_errors(kind, jobs.clone());
                self.files
                    .entry((kind, image.scene_id))
                    .or_default()
                    .push(image.estimate_errors(obj, est_id, row, &e.gt_ids, &raw));
                match kind {
                    BopError::Vsd => {
                        for (t, tau_errors) in per_tau.iter_mut().enumerate() {
                            tau_errors.push(match_estimate(row, &e.gt_ids, &raw, |r| r[t]));
                        }
                    }
                    BopError::Mssd | BopError::Mspd => {
                        let normalise = |v: f64| match kind {
                            BopError::Mssd => bop19::normalise_mssd(v, diameter),
                            _ => bop19::normalise_mspd(v, context.width_factor),
                        };
                        per_error.entry(kind).or_default().push(match_estimate(
                            row,
                            &e.gt_ids,
                            &raw,
                            |r| normalise(r[0]),
                        ));
                    }
                }
            }
        }
        for (kind, ests) in per_error {
            self.groups
                .entry(kind)
                .or_default()
                .push((image.image_ix, ests));
        }
        if context.opts.errors.contains(&BopError::Vsd) {
            for (t, ests) in per_tau.into_iter().enumerate() {
                self.vsd_groups[t].push((image.image_ix, ests));
            }
        }
    }
}

/// Which ground truths of `image` count, for its targets `im_targets` (BOP19: no visibility
/// threshold).
fn image_valid_gts(image: &ImageGts, im_targets: &BTreeMap<u32, usize>) -> Vec<bool> {
    let instances: Vec<GtInstance> = image
        .gts
        .iter()
        .zip(&image.visib)
        .map(|(g, &v)| GtInstance {
            obj_id: g.obj_id,
            visib_fract: v,
        })
        .collect();
    let im_target_list: Vec<bop19::Target> = im_targets
        .iter()
        .map(|(&obj_id, &inst_count)| bop19::Target { obj_id, inst_count })
        .collect();
    bop19::valid_gts(&instances, &im_target_list, -1.0)
}

/// Per targeted object of the image, its `inst_count` best estimates and its ground truths.
fn evaluated_estimates<'a>(
    estimates: &EstimatesByTarget<'a>,
    (scene_id, im_id): (u32, u32),
    image: &ImageGts,
    im_targets: &BTreeMap<u32, usize>,
) -> Vec<(u32, Evaluated<'a>)> {
    im_targets
        .iter()
        .map(|(&obj, &inst_count)| {
            let all = estimates
                .get(&(scene_id, im_id, obj))
                .map_or(&[][..], Vec::as_slice);
            let scores: Vec<f64> = all.iter().map(|r| r.score).collect();
            let rows = bop19::top_estimates(&scores, Some(inst_count))
                .into_iter()
                .map(|i| all[i])
                .collect();
            let gt_ids = (0..image.gts.len())
                .filter(|&g| image.gts[g].obj_id == obj)
                .collect();
            (obj, Evaluated { rows, gt_ids })
        })
        .collect()
}

/// MSSD and MSPD of every evaluated estimate against every gt of its object, in job order.
fn point_errors(
    image: &ImageGts,
    evaluated: &[(u32, Evaluated<'_>)],
    models: &BTreeMap<u32, EvalModel>,
) -> Vec<PoseErrors> {
    let jobs: Vec<ErrorJob<'_>> = evaluated
        .iter()
        .flat_map(|(obj, e)| {
            let model = &models[obj];
            let gts = &image.gts;
            let k = image.k;
            e.rows.iter().flat_map(move |row| {
                e.gt_ids.iter().map(move |&g| ErrorJob {
                    model,
                    r_est: row.r,
                    t_est: row.t_mm,
                    r_gt: gts[g].r,
                    t_gt: gts[g].t_mm,
                    k,
                })
            })
        })
        .collect();
    bop19::pose_errors_batch(&jobs)
}

impl ImageErrors<'_> {
    /// The `kind` errors of `jobs`: one value each, one per τ for VSD.
    fn raw_errors(&self, kind: BopError, jobs: Range<usize>) -> Vec<Vec<f64>> {
        jobs.map(|j| match kind {
            BopError::Mssd => vec![self.point[j].mssd_mm],
            BopError::Mspd => vec![self.point[j].mspd_px],
            BopError::Vsd => self.vsd[j].clone(),
        })
        .collect()
    }

    /// The errors files' entry of estimate `est_id` of object `obj`, whose errors against the
    /// ground truths `gt_ids` are `raw`.
    fn estimate_errors(
        &self,
        obj: u32,
        est_id: usize,
        row: &ResultRow,
        gt_ids: &[usize],
        raw: &[Vec<f64>],
    ) -> EstimateErrors {
        let gt_keys = || gt_ids.iter().map(|g| g.to_string());
        EstimateErrors {
            scene_id: self.scene_id,
            im_id: self.im_id,
            obj_id: obj,
            est_id,
            score: row.score,
            errors: gt_keys().zip(raw.iter().cloned()).collect(),
            gt_visib_fracts: gt_keys()
                .zip(gt_ids.iter().map(|&g| self.image.visib[g]))
                .collect(),
        }
    }
}

/// The matching's view of an estimate: its score and, against each of `gt_ids`, `error` of its
/// raw errors there.
fn match_estimate(
    row: &ResultRow,
    gt_ids: &[usize],
    raw: &[Vec<f64>],
    error: impl Fn(&[f64]) -> f64,
) -> MatchEstimate {
    MatchEstimate {
        score: row.score,
        errors: gt_ids
            .iter()
            .zip(raw)
            .map(|(&g, r)| (g, error(r)))
            .collect(),
    }
}

/// Per error type, its true positives at each threshold pooled over the images, its recalls and
/// its average recall.
fn per_error_scores(errors: &[BopError], walk: &Walk) -> BTreeMap<String, ErrorScores> {
    let score = |groups: &[(usize, Vec<MatchEstimate>)], thresholds: &[f64]| {
        true_positives(groups, &walk.validity, thresholds)
    };
    let mut per_error = BTreeMap::new();
    for &kind in errors {
        let true_positives: Vec<usize> = match kind {
            BopError::Mssd => score(
                walk.groups.get(&kind).map_or(&[][..], Vec::as_slice),
                &bop19::mssd_thresholds(),
            ),
            BopError::Mspd => score(
                walk.groups.get(&kind).map_or(&[][..], Vec::as_slice),
                &bop19::mspd_thresholds(),
            ),
            BopError::Vsd => walk
                .vsd_groups
                .iter()
                .flat_map(|g| score(g, &bop19::vsd_thresholds()))
                .collect(),
        };
        let recalls = bop19::recalls(&true_positives, walk.valid_targets);
        per_error.insert(
            kind.name().to_string(),
            ErrorScores {
                average_recall: bop19::average_recall(&recalls),
                recalls,
                true_positives,
            },
        );
    }
    per_error
}

/// The ground truths matched in `groups` at each of `thresholds`.
fn true_positives(
    groups: &[(usize, Vec<MatchEstimate>)],
    validity: &[Vec<bool>],
    thresholds: &[f64],
) -> Vec<usize> {
    let match_groups: Vec<MatchGroup<'_>> = groups
        .iter()
        .map(|(image, ests)| MatchGroup {
            estimates: ests,
            gt_valid: &validity[*image],
        })
        .collect();
    thresholds
        .iter()
        .map(|&th| bop19::true_positives(&match_groups, th))
        .collect()
}

/// Writes the per-estimate errors into `out`: `errors/<error>_<scene>.json`, and for VSD one
/// file per τ, `errors/vsd_tau<τ>_<scene>.json`.
fn write_error_files(
    out: &Path,
    taus: &[f64],
    files: &BTreeMap<(BopError, u32), Vec<EstimateErrors>>,
) -> Result<()> {
    for ((kind, scene_id), list) in files {
        match kind {
            BopError::Vsd => {
                for (t, tau) in taus.iter().enumerate() {
                    write_json_atomic(
                        &out.join(format!("errors/vsd_tau{tau:.3}_{scene_id:06}.json")),
                        &errors_at_tau(list, t),
                    )?;
                }
            }
            _ => write_json_atomic(
                &out.join(format!("errors/{}_{scene_id:06}.json", kind.name())),
                list,
            )?,
        }
    }
    Ok(())
}

/// VSD's errors-file entries with only the errors at the `t`-th τ.
fn errors_at_tau(list: &[EstimateErrors], t: usize) -> Vec<EstimateErrors> {
    list.iter()
        .map(|e| EstimateErrors {
            errors: e
                .errors
                .iter()
                .map(|(g, v)| (g.clone(), vec![v[t]]))
                .collect(),
            ..e.clone()
        })
        .collect()
}

/// The scores: the average recalls of `per_error` and, when all three are there, BOP19's;
/// `seconds` is the time since `started`.
fn bop_scores(
    per_error: BTreeMap<String, ErrorScores>,
    walk: &Walk,
    rows: &[ResultRow],
    started: Instant,
) -> BopScores {
    let ar = |kind: BopError| {
        per_error
            .get(kind.name())
            .map(|s: &ErrorScores| s.average_recall)
    };
    let (vsd, mssd, mspd) = (ar(BopError::Vsd), ar(BopError::Mssd), ar(BopError::Mspd));
    let overall = match (vsd, mssd, mspd) {
        (Some(v), Some(s), Some(p)) => Some(bop19::bop19_average_recall(v, s, p)),
        _ => None,
    };
    BopScores {
        bop19_average_recall: overall,
        bop19_average_recall_vsd: vsd,
        bop19_average_recall_mssd: mssd,
        bop19_average_recall_mspd: mspd,
        bop19_average_time_per_image: average_time_per_image(rows),
        targets: walk.valid_targets,
        estimates: rows.len(),
        estimates_evaluated: walk.evaluated_count,
        per_error,
        seconds: started.elapsed().as_secs_f64(),
    }
}

/// The VSD errors (one per τ) of every evaluated estimate against every gt of its object, in
/// the order of the point-error jobs; `eval_calc_errors.py`'s bounding-sphere shortcut gives 1.0
/// for every τ without rendering.
fn vsd_errors(
    scene: &bop_data::BopScene,
    im_id: u32,
    image: &ImageGts,
    evaluated: &[(u32, Evaluated<'_>)],
    meshes: &BTreeMap<u32, mesh_raster::Mesh>,
    models: &BTreeMap<u32, EvalModel>,
    config: &VsdConfig<'_>,
) -> Result<Vec<Vec<f64>>> {
    let depth_path = scene.depth_path(im_id);
    let depth = bop_data::read_depth_mm(&depth_path, image.depth_scale)?;
    let (w, h) = (depth.width as usize, depth.height as usize);
    let camera = mesh_raster::Pinhole::from_matrix(&image.k);
    let mut est_render = mesh_raster::DepthMap::new(w, h);
    let mut gt_renders: BTreeMap<usize, mesh_raster::DepthMap> = BTreeMap::new();
    let mut out = Vec::new();
    for (obj, e) in evaluated {
        let mesh = &meshes[obj];
        let diameter = models[obj].diameter_mm;
        let config = VsdConfig {
            misalignment: Misalignment::RelativeToDiameter(diameter),
            ..*config
        };
        for row in &e.rows {
            let mut rendered = false;
            for &g in &e.gt_ids {
                let gt = &image.gts[g];
                if !bop19::vsd::sphere_projections_overlap(0.5 * diameter, &row.t_mm, &gt.t_mm) {
                    out.push(vec![1.0; config.taus.len()]);
                    continue;
                }
                if !rendered {
                    mesh_raster::render_depth(mesh, &row.r, &row.t_mm, &camera, &mut est_render);
                    rendered = true;
                }
                let gt_render = gt_renders.entry(g).or_insert_with(|| {
                    let mut map = mesh_raster::DepthMap::new(w, h);
                    mesh_raster::render_depth(mesh, &gt.r, &gt.t_mm, &camera, &mut map);
                    map
                });
                let depths = VsdDepths {
                    estimate: est_render.depth(),
                    ground_truth: gt_render.depth(),
                    test: &depth.mm,
                    width: w,
                    height: h,
                };
                let errors =
                    bop19::vsd::vsd(&depths, &image.k, &config).ok_or_else(|| Error::Run {
                        path: depth_path.clone(),
                        reason: format!("is {w}x{h}, unlike the renders"),
                    })?;
                out.push(errors);
            }
        }
    }
    Ok(out)
}

/// `eval_bop19_pose.py`'s average estimation time per image (`inout.check_consistent_timings`):
/// the mean (`np.mean`) of each image's first time in file order, or −1 when any row's time is
/// negative (not measured).
fn average_time_per_image(rows: &[ResultRow]) -> f64 {
    if rows.is_empty() || rows.iter().any(|r| r.time_s < 0.0) {
        return -1.0;
    }
    let mut seen = BTreeSet::new();
    let times: Vec<f64> = rows
        .iter()
        .filter(|r| seen.insert((r.scene_id, r.im_id)))
        .map(|r| r.time_s)
        .collect();
    bop19::numpy_mean(&times)
}
