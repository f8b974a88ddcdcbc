//! Evaluation reports: the `report.json` contract, `report.md`, accuracy–threshold curves and the BOP19 CSV.

mod files;
mod font;
pub mod markdown;
pub mod plot;

pub use files::{
    MethodErrors, ROTATION_CURVE_MAX_DEG, ReportFiles, bop_file_name, write_png, write_report_files,
};

use serde::{Deserialize, Serialize};

/// The whole of `report.json`, the contract other tools read; AUCs are in percent, as in the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Report {
    /// Frames evaluated.
    pub frames: usize,
    /// Ground-truth object instances over all frames (every one counts; a miss has infinite error).
    pub instances: usize,
    /// Mean intersection over union of predicted and ground-truth masks over the classes present.
    pub segmentation_iou: f64,
    /// One entry per aggregation method, in the order requested.
    pub methods: Vec<MethodReport>,
}

/// The figures of one aggregation method.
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

/// One class's figures for one method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassReport {
    /// The class id (1..=21).
    pub class_id: u8,
    /// The class name from `classes.txt`.
    pub name: String,
    /// Ground-truth instances of this class.
    pub instances: usize,
    /// ADD AUC of this class.
    pub auc_add: f64,
    /// ADD-S AUC of this class.
    pub auc_adds: f64,
}
