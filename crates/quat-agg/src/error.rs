//! The error type of the crate: invalid aggregation names and parameters.

/// Everything that can go wrong in this crate; degenerate samples are not errors but `None`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AggError {
    /// An aggregation name that does not parse.
    #[error(
        "invalid aggregation `{spec}`: {reason}; valid forms are naive, markley, markley-norm, \
         markley-segm, pruned(λ) with 0 ≤ λ < 1, single, ransac(t) and wransac(t) with 0 < t ≤ π radians"
    )]
    InvalidSpec {
        /// The text that was parsed.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A comma-separated list of aggregations that names none.
    #[error("invalid aggregation list `{list}`: names no aggregation")]
    EmptyList {
        /// The text that was parsed.
        list: String,
    },
    /// A pruning fraction outside [0, 1).
    #[error("drop fraction {value} is outside [0, 1)")]
    InvalidDropFraction {
        /// The rejected fraction.
        value: f32,
    },
    /// A RANSAC inlier threshold outside (0, π].
    #[error("inlier threshold {value_rad} rad is outside (0, π]")]
    InvalidInlierThreshold {
        /// The rejected threshold in radians.
        value_rad: f32,
    },
}

/// The result type of the crate.
pub type Result<T, E = AggError> = std::result::Result<T, E>;
