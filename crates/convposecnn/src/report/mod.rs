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
    /// The dense quaternion diagnostics of the paper's "Final Results" (raw norm against error and
    /// near boundaries), over the ground-truth object pixels; the same for every method.
    pub dense: DenseReport,
}

/// Raw quaternion norms against per-pixel angular errors and object boundaries, pooled over the
/// ground-truth object pixels of all frames (see `adds_metrics::DenseQuaternionStats`).
///
/// A pixel is measured when its ground-truth label is an object whose pose is annotated; its raw
/// quaternion is the network's (or the oracle's) output in the channels of that ground-truth class,
/// before any normalisation, so `--gt-seg` does not change these figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenseReport {
    /// Ground-truth object pixels measured.
    pub pixels: usize,
    /// Spearman's rank correlation (average ranks for ties) between a pixel's raw norm and the
    /// angle in degrees, 2·acos(|q̂·g|), between its quaternion and its object's ground-truth
    /// rotation; `null` when fewer than two pixels count or either side is constant (the oracle).
    pub norm_error_spearman: Option<f64>,
    /// Pixels behind the correlation: a finite, nonzero raw norm and an annotated rotation.
    pub spearman_pixels: usize,
    /// Mean raw norm of the pixels within `boundary_radius_px` of a boundary; `null` when none.
    pub norm_boundary: Option<f64>,
    /// Pixels behind `norm_boundary`.
    pub boundary_pixels: usize,
    /// Mean raw norm of the other measured pixels; `null` when none.
    pub norm_interior: Option<f64>,
    /// Pixels behind `norm_interior`.
    pub interior_pixels: usize,
    /// A pixel is a boundary pixel when the square of this half-width around it (Chebyshev
    /// distance) holds another ground-truth label (background or another object) or leaves the image.
    pub boundary_radius_px: usize,
    /// The same figures within each class present, by class id: the pooled correlation mixes
    /// differences between classes with the effect within an object, which these separate.
    pub per_class: Vec<ClassDenseReport>,
}

/// The dense diagnostics of one class's pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassDenseReport {
    /// The class id (1..=21).
    pub class_id: u8,
    /// The class name from `classes.txt`.
    pub name: String,
    /// Ground-truth pixels of this class measured.
    pub pixels: usize,
    /// Spearman's correlation of raw norm and angular error over this class's pixels, or `null`.
    pub norm_error_spearman: Option<f64>,
    /// Mean raw norm of this class's boundary pixels, or `null` when none.
    pub norm_boundary: Option<f64>,
    /// Mean raw norm of this class's other pixels, or `null` when none.
    pub norm_interior: Option<f64>,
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
