//! The crate's one error type: every failure names the file or value it concerns.

use std::path::PathBuf;

/// Everything that can go wrong while estimating, training, evaluating or benchmarking.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// An output folder cannot be created or written to.
    #[error("cannot write to the output folder {path}: {source}")]
    OutputDir {
        /// The folder.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A JSON or JSONL file could not be parsed or written.
    #[error("{path}: {source}")]
    Json {
        /// The file concerned.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// An image could not be decoded or encoded.
    #[error("{path}: {source}")]
    Image {
        /// The image file concerned.
        path: PathBuf,
        /// The codec's error.
        source: image::ImageError,
    },
    /// A user-supplied value is malformed or out of range.
    #[error("invalid {what} `{value}`: {reason}")]
    InvalidValue {
        /// Which option or field the value belongs to.
        what: &'static str,
        /// The value as given.
        value: String,
        /// Why it is rejected, with the accepted forms where useful.
        reason: String,
    },
    /// The network failed: building, loading weights, a checkpoint or a forward pass.
    #[error("{context}: {source}")]
    Model {
        /// What was being done.
        context: String,
        /// The model crate's error.
        source: convposecnn_model::Error,
    },
    /// The dataset generator failed.
    #[error(transparent)]
    Synth(#[from] ycb_synth::SynthError),
    /// Reading a dataset, loading a frame or writing a file failed.
    #[error(transparent)]
    Frames(#[from] frames::Error),
    /// A file of a YCB-Video dataset is unreadable or malformed.
    #[error(transparent)]
    Data(#[from] ycb_data::Error),
    /// A metric or report could not be computed.
    #[error(transparent)]
    Metrics(#[from] adds_metrics::Error),
    /// An aggregation spec is malformed.
    #[error(transparent)]
    Agg(#[from] quat_agg::AggError),
    /// A file of a BOP dataset or a BOP results file is unreadable or malformed.
    #[error(transparent)]
    Bop(#[from] bop_data::Error),
    /// A `--vgg16` `.pth` file claims more than it holds: a length, a size or a shape that
    /// would make candle's reader allocate beyond what the file can back.
    #[error("reading VGG16 weights {path}: `{entry}` {claim}, but {available}")]
    PthClaim {
        /// The `.pth` file.
        path: PathBuf,
        /// The zip entry that makes the claim (`archive/data.pkl`).
        entry: String,
        /// What it claims, and where (`claims a 4294967295-byte string (BINUNICODE) at byte 812`).
        claim: String,
        /// What the file holds instead (`7000 bytes remain`).
        available: String,
    },
    /// A `--vgg16` `.pth` file is not laid out as torch.save writes, or holds what candle's
    /// reader would misread or panic on.
    #[error("reading VGG16 weights {path}: {reason}")]
    PthFormat {
        /// The `.pth` file.
        path: PathBuf,
        /// What is wrong, naming the zip entry and byte where there is one.
        reason: String,
    },
    /// A collective operation of a data-parallel run failed.
    #[error("distributed {operation}: {reason}")]
    Distributed {
        /// The operation (`MPI_Init`, `gather`).
        operation: String,
        /// What went wrong.
        reason: String,
    },
    /// A run folder or checkpoint is missing something the command needs.
    #[error("{path}: {reason}")]
    Run {
        /// The run folder or checkpoint file.
        path: PathBuf,
        /// What is missing or inconsistent.
        reason: String,
    },
}

/// The crate's result alias.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// A malformed user value.
    pub fn invalid(what: &'static str, value: impl ToString, reason: impl ToString) -> Self {
        Self::InvalidValue {
            what,
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }
}
