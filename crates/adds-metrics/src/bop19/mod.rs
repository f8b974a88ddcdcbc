//! BOP19 pose evaluation as bop_toolkit computes it (`scripts/eval_bop19_pose.py`), to the last
//! digit of its average recalls.
//!
//! The layers follow bop_toolkit's modules, and each is usable alone:
//!
//! - [`symmetry`] (`misc.get_symmetry_transformations`): the symmetry set of a model.
//! - [`errors`] (`pose_error.mssd`, `pose_error.mspd`, and the rules of `eval_calc_errors.py`):
//!   per-estimate errors against one ground truth, singly or in parallel ([`pose_errors_batch`]),
//!   and their normalisation.
//! - [`matching`] (`pose_matching.match_poses` and how `eval_calc_scores.py` prepares it): the
//!   evaluated estimates, the valid ground truths and the greedy matching.
//! - [`score`] (`score.calc_localization_scores`, `eval_bop19_pose.py`): recalls, the threshold
//!   sequences, numpy's mean, and the average recalls.
//!
//! Everything is pure computation in f64: millimetres for lengths, pixels for projections.
//! Poses map model to camera (`x_cam = R·x + t`, `cam_R_m2c`, `cam_t_m2c`).
//!
//! ```
//! use adds_metrics::bop19::{
//!     MAX_SYM_DISC_STEP, MatchEstimate, average_recall, match_poses, mssd, mssd_thresholds,
//!     normalise_mssd, recall, symmetry_transformations,
//! };
//! use nalgebra::{Matrix3, Vector3};
//!
//! let pts = [[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0], [0.0, 20.0, 0.0]];
//! let syms = symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP);
//! let r = Matrix3::identity();
//! let t_gt = Vector3::new(0.0, 0.0, 500.0);
//! let e_mm = mssd(&r, &(t_gt + Vector3::new(3.0, 4.0, 0.0)), &r, &t_gt, &pts, &syms);
//! assert_eq!(e_mm, 5.0);
//!
//! // One estimate, one valid ground truth (diameter 40 mm): matched below 0.15.
//! let est = [MatchEstimate { score: 0.9, errors: vec![(0, normalise_mssd(e_mm, 40.0))] }];
//! let recalls: Vec<f64> = mssd_thresholds()
//!     .iter()
//!     .map(|&th| recall(match_poses(&est, &[true], th).iter().flatten().count(), 1))
//!     .collect();
//! assert_eq!(average_recall(&recalls), 0.8);
//! ```

pub mod errors;
pub mod matching;
pub mod score;
pub mod symmetry;
pub mod vsd;

pub use errors::{
    ErrorJob, EvalModel, MSPD_REFERENCE_WIDTH_PX, PoseErrors, mspd, mssd, mssd_bop19,
    normalise_mspd, normalise_mssd, pose_errors_batch, spheres_overlap,
};
pub use matching::{
    GtInstance, MatchEstimate, MatchGroup, Target, match_poses, top_estimates, true_positives,
    valid_gts,
};
pub use score::{
    average_recall, bop19_average_recall, mspd_thresholds, mssd_thresholds, numpy_arange,
    numpy_mean, numpy_sum, recall, recalls, vsd_taus, vsd_thresholds,
};
pub use symmetry::{
    ContinuousSymmetry, MAX_SYM_DISC_STEP, SymmetryTransform, continuous_step_count,
    symmetry_transformations,
};
