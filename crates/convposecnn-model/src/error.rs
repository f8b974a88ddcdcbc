//! The errors of the weight-loading and checkpoint boundaries, and of parsing a preset name.

/// What can go wrong when tensors, checkpoint bytes or a preset name enter the model.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A backbone tensor set lacks tensors or has tensors of the wrong shape.
    #[error("backbone weights do not fit the model: missing [{}]; mis-shaped [{}]", missing.join(", "), mismatched.join(", "))]
    BackboneWeights {
        /// Names that were expected and absent.
        missing: Vec<String>,
        /// `name: expected [..], got [..]` entries.
        mismatched: Vec<String>,
    },
    /// A checkpoint was written for a different network configuration.
    #[error(
        "checkpoint is for preset `{found}` ({found_config}), but the model is preset `{expected}` ({expected_config})"
    )]
    PresetMismatch {
        /// The model's preset name.
        expected: String,
        /// The checkpoint's preset name.
        found: String,
        /// The model's full configuration, as JSON.
        expected_config: String,
        /// The checkpoint's full configuration, as JSON.
        found_config: String,
    },
    /// A preset name other than `small` or `full`.
    #[error("invalid preset `{value}`: expected `small` or `full`")]
    InvalidPreset {
        /// The name as given.
        value: String,
    },
    /// An architecture name other than `convposecnn` or `posecnn`.
    #[error("invalid architecture `{value}`: expected `convposecnn` or `posecnn`")]
    InvalidArchitecture {
        /// The name as given.
        value: String,
    },
    /// A rotation loss other than `l2`, `qloss`, `shape` or `shape-posecnn`.
    #[error("invalid rotation loss `{value}`: expected `l2`, `qloss`, `shape` or `shape-posecnn`")]
    InvalidRotationLoss {
        /// The name as given.
        value: String,
    },
    /// A segmentation score activation other than `relu` or `linear`.
    #[error("unknown segmentation score `{value}`: `relu` (PoseCNN's) or `linear`")]
    InvalidSegmentationScore {
        /// The name as given.
        value: String,
    },
    /// A checkpoint of the other architecture.
    #[error(
        "checkpoint holds a {found} network, but the model is {expected}: a {found} checkpoint has no {expected} rotation branch"
    )]
    ArchitectureMismatch {
        /// The model's architecture.
        expected: String,
        /// The checkpoint's architecture.
        found: String,
    },
    /// The bytes are not a checkpoint of this crate.
    #[error("invalid checkpoint: {reason}")]
    InvalidCheckpoint {
        /// What is wrong.
        reason: String,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
