//! Evaluation reports: the `report.json` contract, `report.md`, accuracy–threshold curves and the BOP19 CSV.

mod files;
pub(crate) mod font;
pub mod markdown;
pub mod plot;

pub use files::{
    ROTATION_CURVE_MAX_DEG, ReportFiles, bop_file_name, write_bop_csv, write_png,
    write_report_files,
};

use adds_metrics::{DenseSummary, EvalReport, MethodReport};
use serde::{Deserialize, Serialize};

/// The whole of `report.json`, the contract other tools read; AUCs are in percent, as in the paper.
///
/// Its method, class and dense entries are adds-metrics' [`MethodReport`], `ClassReport` and
/// [`DenseSummary`], the one definition of each; `docs/results.md` describes every field.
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
    /// near boundaries), pooled and per class, over the ground-truth object pixels; the same for
    /// every method.
    ///
    /// A pixel is measured when its ground-truth label is an object whose pose is annotated; its raw
    /// quaternion is the network's (or the oracle's) output in the channels of that ground-truth
    /// class, before any normalisation, so `--gt-seg` does not change these figures.
    pub dense: DenseSummary,
    /// On a BOP dataset with BOP19 targets: bop_toolkit's average recalls of the BOP19 CSV this
    /// evaluation wrote (`bop19/scores_bop19.json` holds the details); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bop19: Option<Bop19Figures>,
}

/// The BOP19 scores of an evaluation's results CSV, as `convposecnn bop-eval` computes them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bop19Figures {
    /// The mean of the three average recalls, when all three were computed.
    pub average_recall: Option<f64>,
    /// AR_vsd (needs the test images' depth).
    pub average_recall_vsd: Option<f64>,
    /// AR_mssd.
    pub average_recall_mssd: Option<f64>,
    /// AR_mspd.
    pub average_recall_mspd: Option<f64>,
    /// The valid ground-truth instances of the targets: the recalls' denominator.
    pub targets: usize,
}

impl Report {
    /// The `report.json` view of an [`EvalReport`] with the dense diagnostics (their `per_class`
    /// filled): the schema's fields only.
    pub fn from_eval(report: &EvalReport, dense: DenseSummary) -> Self {
        Self {
            frames: report.frames,
            instances: report.instances,
            segmentation_iou: report.segmentation_iou,
            methods: report.methods.iter().map(MethodReport::from).collect(),
            dense,
            bop19: None,
        }
    }
}
