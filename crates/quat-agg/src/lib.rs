//! Aggregation of dense quaternion predictions into one orientation per object.
//!
//! ConvPoseCNN (Capellen, Schwarz and Behnke, VISAPP 2020, "Aggregation of Dense Orientation
//! Predictions") predicts one quaternion per pixel; this crate turns the samples that belong to one
//! object into a single rotation: naive and Markley weighted averages, pruning, and (weighted) RANSAC.
//! Quaternions are in w, x, y, z order at every boundary.
//!
//! Every aggregation takes raw [`DenseSample`]s, normalises them itself, skips samples that are zero,
//! NaN or infinite, and returns `None` when nothing usable is left. Results lie in the hemisphere w ≥ 0.
//! [`AggSpec`] names each method as the paper's tables do, and [`aggregate`] runs one by name.
#![deny(missing_docs)]

mod average;
#[cfg(target_arch = "x86_64")]
mod avx2;
mod error;
mod moments;
mod ransac;
mod sample;
mod spec;

use nalgebra::UnitQuaternion;
use rand::Rng;

pub use average::{
    Hemisphere, markley_average, most_confident, most_confident_index, naive_average, pruned,
};
pub use error::{AggError, Result};
pub use ransac::{RansacConfig, RansacOutcome, RansacVariant, ransac};
pub use sample::{DenseSample, Weighting, angle_between, unit_quat_from_wxyz, wxyz_from_unit_quat};
pub use spec::{AggSpec, DropFraction, InlierThreshold};

/// Runs the aggregation named by `spec` over the samples of one object.
///
/// The weights follow the paper: `pruned` and `single` rank by norm weights ("Prediction Averaging"),
/// W-RANSAC weights by norm (Table 3 note), and `naive` aligns every sample to the hemisphere of the most
/// confident one before summing. RANSAC variants run 50 iterations and return the winning hypothesis.
/// `rng` is used by the RANSAC variants only. `None` for empty input, when every sample is unusable,
/// or when every weight is zero.
pub fn aggregate(
    spec: &AggSpec,
    samples: &[DenseSample],
    rng: &mut impl Rng,
) -> Option<UnitQuaternion<f32>> {
    match *spec {
        AggSpec::Naive => {
            let reference = most_confident(samples)?;
            naive_average(samples, Hemisphere::AlignedTo(reference))
        }
        AggSpec::Markley(weighting) => markley_average(samples, weighting),
        AggSpec::Pruned(drop_fraction) => pruned(samples, drop_fraction),
        AggSpec::Single => most_confident(samples),
        AggSpec::Ransac(threshold) => {
            let config = RansacConfig::convposecnn(RansacVariant::Uniform, threshold);
            ransac(samples, &config, rng).map(|outcome| outcome.rotation)
        }
        AggSpec::WeightedRansac(threshold) => {
            let config =
                RansacConfig::convposecnn(RansacVariant::Weighted(Weighting::Norm), threshold);
            ransac(samples, &config, rng).map(|outcome| outcome.rotation)
        }
    }
}
