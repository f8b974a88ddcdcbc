//! Per-instance error records, the multi-method evaluation report of the ConvPoseCNN tables, and the
//! method and class entries of the `report.json` schema.

use crate::auc::{AUC_MAX_DISTANCE_M, vocap_auc};
use crate::error::{Error, Result};
use crate::pose_error::{
    ModelPoints, add, add_rotation_only, add_s, add_s_rotation_only, rotation_error_deg,
    translation_error_m,
};
use crate::segmentation::SegmentationCounts;
use nalgebra::Isometry3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// All errors of one ground-truth object instance under one method, as `evaluate_poses_keyframe.m`
/// records them. `None` marks a missed detection, which every AUC counts as an infinite error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InstanceErrors {
    /// Object class (1..=21 for YCB-Video).
    pub class_id: u8,
    /// ADD in metres.
    pub add_m: Option<f64>,
    /// ADD-S in metres.
    pub add_s_m: Option<f64>,
    /// ADD without translation ("rotation only") in metres.
    pub rot_add_m: Option<f64>,
    /// ADD-S without translation ("rotation only") in metres.
    pub rot_add_s_m: Option<f64>,
    /// Rotation error in degrees.
    pub rotation_error_deg: Option<f64>,
    /// Translation error in metres.
    pub translation_error_m: Option<f64>,
}

impl InstanceErrors {
    /// A ground-truth instance that the method did not detect.
    pub fn missed(class_id: u8) -> Self {
        Self {
            class_id,
            add_m: None,
            add_s_m: None,
            rot_add_m: None,
            rot_add_s_m: None,
            rotation_error_deg: None,
            translation_error_m: None,
        }
    }

    /// All errors of the estimate `est` (`None` = missed) against `gt`, both `cam_from_obj`.
    pub fn from_poses(
        model: &ModelPoints,
        class_id: u8,
        est: Option<&Isometry3<f32>>,
        gt: &Isometry3<f32>,
    ) -> Self {
        let Some(est) = est else {
            return Self::missed(class_id);
        };
        Self {
            class_id,
            add_m: Some(f64::from(add(model, est, gt))),
            add_s_m: Some(f64::from(add_s(model, est, gt))),
            rot_add_m: Some(f64::from(add_rotation_only(model, est, gt))),
            rot_add_s_m: Some(f64::from(add_s_rotation_only(model, est, gt))),
            rotation_error_deg: Some(f64::from(rotation_error_deg(est, gt))),
            translation_error_m: Some(f64::from(translation_error_m(est, gt))),
        }
    }

    /// Whether the method produced a pose for this instance.
    pub fn is_detected(&self) -> bool {
        self.add_m.is_some()
    }
}

/// One instance to evaluate with [`instance_errors_batch`].
#[derive(Debug, Clone, Copy)]
pub struct InstanceJob<'a> {
    /// The instance's object model.
    pub model: &'a ModelPoints,
    /// Object class.
    pub class_id: u8,
    /// Estimated `cam_from_obj`, `None` when missed.
    pub est: Option<Isometry3<f32>>,
    /// Ground-truth `cam_from_obj`.
    pub gt: Isometry3<f32>,
}

/// [`InstanceErrors::from_poses`] for many instances in parallel (rayon); output order = input order.
pub fn instance_errors_batch(jobs: &[InstanceJob<'_>]) -> Vec<InstanceErrors> {
    jobs.par_iter()
        .map(|job| InstanceErrors::from_poses(job.model, job.class_id, job.est.as_ref(), &job.gt))
        .collect()
}

/// One method's instances: an aggregation method evaluated on every ground-truth instance, as
/// [`build_report`] and the accuracy–threshold curves take them.
#[derive(Debug, Clone, Copy)]
pub struct MethodInstances<'a> {
    /// The method's name as reports print it, e.g. `wransac(0.2)`.
    pub name: &'a str,
    /// One record per ground-truth instance of the test set.
    pub instances: &'a [InstanceErrors],
}

/// The evaluation of several methods on one test set, side by side as in the ConvPoseCNN tables.
///
/// Every AUC is the toolbox's VOCap at [`AUC_MAX_DISTANCE_M`], in percent. It holds more than
/// `report.json` does; that file's method entries are [`MethodReport`]s made from its `methods`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Frames evaluated.
    pub frames: usize,
    /// Ground-truth instances (the same for every method).
    pub instances: usize,
    /// Class-wise mean of the pooled segmentation IoU ([`SegmentationCounts::mean_iou`]); 0 when
    /// no object class occurred.
    pub segmentation_iou: f64,
    /// The AUC cap in metres.
    pub auc_max_distance_m: f64,
    /// The class ids treated as symmetric for `sym_auc_adds` and `nonsym_auc_add`.
    pub symmetric_class_ids: Vec<u8>,
    /// One entry per method, in input order.
    pub methods: Vec<MethodFigures>,
}

/// One method's figures; [`MethodReport`] is the part of them that `report.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodFigures {
    /// The method's name.
    pub name: String,
    /// "Total" ADD AUC: all instances pooled, as the toolbox's "All 21 objects".
    pub auc_add: f64,
    /// "Total" ADD-S AUC, all instances pooled.
    pub auc_adds: f64,
    /// Pooled ADD AUC without translation ("rotation only").
    pub rot_auc_add: f64,
    /// Pooled ADD-S AUC without translation ("rotation only").
    pub rot_auc_adds: f64,
    /// NonSymC: the mean of the per-class ADD AUCs over the non-symmetric classes present;
    /// `None` when no non-symmetric class is present.
    pub nonsym_auc_add: Option<f64>,
    /// SymC: the mean of the per-class ADD-S AUCs over the symmetric classes present; `None`
    /// when no symmetric class is present (so "none present" is not read as "all missed").
    pub sym_auc_adds: Option<f64>,
    /// Mean translation error in metres over the detected instances; 0 if none was detected.
    pub mean_translation_error_m: f64,
    /// The mean of the per-class ADD AUCs over all classes present.
    pub classwise_auc_add: f64,
    /// The mean of the per-class ADD-S AUCs over all classes present.
    pub classwise_auc_adds: f64,
    /// Instances with a pose.
    pub detected: usize,
    /// One entry per class present, by ascending class id.
    pub per_class: Vec<ClassFigures>,
}

/// One class's figures under one method; [`ClassReport`] is the part of them that `report.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassFigures {
    /// Object class.
    pub class_id: u8,
    /// Its name from the caller's class table.
    pub name: String,
    /// Ground-truth instances of this class.
    pub instances: usize,
    /// ADD AUC over this class's instances.
    pub auc_add: f64,
    /// ADD-S AUC over this class's instances.
    pub auc_adds: f64,
    /// Instances of this class with a pose.
    pub detected: usize,
}

/// One entry of `report.json`'s `methods`: the figures of one aggregation method that the contract
/// holds (see `docs/results.md`). AUCs are the toolbox's VOCap with a 0.1 m cap, in percent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodReport {
    /// The quat-agg spec, as it parses (`markley`, `pruned(0.75)`, `wransac(0.2)`, …).
    pub name: String,
    /// ADD AUC over all instances pooled (VOCap, 0.1 m cap).
    pub auc_add: f64,
    /// ADD-S AUC over all instances pooled.
    pub auc_adds: f64,
    /// ADD AUC with the translation error removed ("rotation only").
    pub rot_auc_add: f64,
    /// ADD-S AUC with the translation error removed.
    pub rot_auc_adds: f64,
    /// Mean of the per-class ADD AUCs over the non-symmetric classes present (NonSymC); `null`
    /// when none is present.
    pub nonsym_auc_add: Option<f64>,
    /// Mean of the per-class ADD-S AUCs over the symmetric classes present (SymC); `null` when
    /// none is present.
    pub sym_auc_adds: Option<f64>,
    /// Mean translation error over the detected instances, in metres; `null` when nothing was detected.
    pub mean_translation_error_m: Option<f64>,
    /// Per-class figures, by class id, for the classes present.
    pub per_class: Vec<ClassReport>,
}

impl From<&MethodFigures> for MethodReport {
    fn from(m: &MethodFigures) -> Self {
        Self {
            name: m.name.clone(),
            auc_add: m.auc_add,
            auc_adds: m.auc_adds,
            rot_auc_add: m.rot_auc_add,
            rot_auc_adds: m.rot_auc_adds,
            nonsym_auc_add: m.nonsym_auc_add,
            sym_auc_adds: m.sym_auc_adds,
            mean_translation_error_m: (m.detected > 0).then_some(m.mean_translation_error_m),
            per_class: m.per_class.iter().map(ClassReport::from).collect(),
        }
    }
}

/// One entry of a [`MethodReport`]'s `per_class`: one class's figures for one method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassReport {
    /// The class id (1..=21 for YCB-Video).
    pub class_id: u8,
    /// The class name from the caller's class table (YCB-Video's `classes.txt`).
    pub name: String,
    /// Ground-truth instances of this class.
    pub instances: usize,
    /// ADD AUC of this class.
    pub auc_add: f64,
    /// ADD-S AUC of this class.
    pub auc_adds: f64,
}

impl From<&ClassFigures> for ClassReport {
    fn from(c: &ClassFigures) -> Self {
        Self {
            class_id: c.class_id,
            name: c.name.clone(),
            instances: c.instances,
            auc_add: c.auc_add,
            auc_adds: c.auc_adds,
        }
    }
}

/// Builds the report of several methods evaluated on the same `frames` frames.
///
/// `class_names[k]` names class id k (entry 0 is background); `symmetric` lists the class ids
/// counted as symmetric (the PoseCNN set for YCB-Video is 13, 16, 19, 20, 21). Classes appear in
/// `per_class` and in the class-wise means only when they have at least one instance.
///
/// # Errors
/// [`Error::UnknownClass`] for an instance or symmetric id that is 0 or beyond `class_names`;
/// [`Error::InstanceCountMismatch`] when the methods have different numbers of instances.
pub fn build_report(
    frames: usize,
    segmentation: &SegmentationCounts,
    class_names: &[&str],
    symmetric: &[u8],
    methods: &[MethodInstances<'_>],
) -> Result<EvalReport> {
    let check_class = |class_id: u8| {
        if class_id == 0 || usize::from(class_id) >= class_names.len() {
            Err(Error::UnknownClass {
                class_id,
                known: class_names.len(),
            })
        } else {
            Ok(())
        }
    };
    for &class_id in symmetric {
        check_class(class_id)?;
    }
    if let Some(first) = methods.first() {
        for method in methods {
            if method.instances.len() != first.instances.len() {
                return Err(Error::InstanceCountMismatch {
                    method: method.name.to_string(),
                    got: method.instances.len(),
                    first: first.name.to_string(),
                    expected: first.instances.len(),
                });
            }
            for instance in method.instances {
                check_class(instance.class_id)?;
            }
        }
    }
    let mut symmetric_class_ids = symmetric.to_vec();
    symmetric_class_ids.sort_unstable();
    symmetric_class_ids.dedup();
    let reports = methods
        .par_iter()
        .map(|method| method_report(method, class_names, &symmetric_class_ids))
        .collect();
    Ok(EvalReport {
        frames,
        instances: methods.first().map_or(0, |m| m.instances.len()),
        segmentation_iou: segmentation.mean_iou().unwrap_or(0.0),
        auc_max_distance_m: AUC_MAX_DISTANCE_M,
        symmetric_class_ids,
        methods: reports,
    })
}

/// One method's figures; class ids were checked against `class_names` by the caller.
fn method_report(
    method: &MethodInstances<'_>,
    class_names: &[&str],
    symmetric: &[u8],
) -> MethodFigures {
    let instances = method.instances;
    let auc_of = |set: &[&InstanceErrors], metric: fn(&InstanceErrors) -> Option<f64>| {
        let errors: Vec<f64> = set
            .iter()
            .map(|i| metric(i).unwrap_or(f64::INFINITY))
            .collect();
        vocap_auc(&errors, AUC_MAX_DISTANCE_M)
    };
    let all: Vec<&InstanceErrors> = instances.iter().collect();
    let mut by_class: BTreeMap<u8, Vec<&InstanceErrors>> = BTreeMap::new();
    for instance in instances {
        by_class
            .entry(instance.class_id)
            .or_default()
            .push(instance);
    }
    let per_class: Vec<ClassFigures> = by_class
        .iter()
        .map(|(&class_id, set)| ClassFigures {
            class_id,
            name: class_names[usize::from(class_id)].to_string(),
            instances: set.len(),
            auc_add: auc_of(set, |i| i.add_m),
            auc_adds: auc_of(set, |i| i.add_s_m),
            detected: set.iter().filter(|i| i.is_detected()).count(),
        })
        .collect();
    let is_symmetric = |c: &ClassFigures| symmetric.binary_search(&c.class_id).is_ok();
    let translations: Vec<f64> = instances
        .iter()
        .filter_map(|i| i.translation_error_m)
        .collect();
    MethodFigures {
        name: method.name.to_string(),
        auc_add: auc_of(&all, |i| i.add_m),
        auc_adds: auc_of(&all, |i| i.add_s_m),
        rot_auc_add: auc_of(&all, |i| i.rot_add_m),
        rot_auc_adds: auc_of(&all, |i| i.rot_add_s_m),
        nonsym_auc_add: mean(
            per_class
                .iter()
                .filter(|c| !is_symmetric(c))
                .map(|c| c.auc_add),
        ),
        sym_auc_adds: mean(
            per_class
                .iter()
                .filter(|c| is_symmetric(c))
                .map(|c| c.auc_adds),
        ),
        mean_translation_error_m: mean_or_zero(translations.iter().copied()),
        classwise_auc_add: mean_or_zero(per_class.iter().map(|c| c.auc_add)),
        classwise_auc_adds: mean_or_zero(per_class.iter().map(|c| c.auc_adds)),
        detected: instances.iter().filter(|i| i.is_detected()).count(),
        per_class,
    }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, count) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (count > 0).then(|| sum / count as f64)
}

fn mean_or_zero(values: impl Iterator<Item = f64>) -> f64 {
    mean(values).unwrap_or(0.0)
}
