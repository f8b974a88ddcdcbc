//! The readers' shared error type: every variant names the file or value at fault; a reader's
//! own errors (its formats' fields and lines) travel in [`Error::Reader`].

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong in the shared file helpers, the frame types and the loader, and what a
/// reader returns through [`FrameSource`](crate::FrameSource).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be opened, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A file longer than any file of its kind needs to be: the wrong file, or an endless stream
    /// such as a link to `/dev/zero`. Nothing beyond the limit is read.
    #[error("{path}: larger than {limit_mib} MiB, the most {what} may hold", limit_mib = limit_bytes >> 20)]
    FileTooLarge {
        /// The file.
        path: PathBuf,
        /// The limit in bytes.
        limit_bytes: u64,
        /// The kind of file, as a noun phrase (`a meta file`).
        what: &'static str,
    },
    /// Something other than a regular file where the layout has an optional file (a folder, a
    /// FIFO, a device such as `/dev/zero`, a link to nothing); it is not taken for an absent file.
    #[error("{path}: is not a regular file but {found}")]
    NotRegularFile {
        /// The path.
        path: PathBuf,
        /// What is there, as a noun phrase (`a character device`).
        found: &'static str,
    },
    /// An image that could not be decoded (truncated, corrupt, not a PNG or JPEG).
    #[error("{path}: cannot decode image: {reason}")]
    ImageDecode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// An image with an unexpected pixel format.
    #[error("{path}: image is {found}, expected {expected}")]
    ImageFormat {
        /// The file.
        path: PathBuf,
        /// The format found.
        found: String,
        /// The format expected.
        expected: String,
    },
    /// An image whose size differs from the frame's.
    #[error(
        "{path}: image is {found_width}x{found_height}, expected {expected_width}x{expected_height}"
    )]
    ImageSize {
        /// The file.
        path: PathBuf,
        /// Width found.
        found_width: u32,
        /// Height found.
        found_height: u32,
        /// Width expected.
        expected_width: u32,
        /// Height expected.
        expected_height: u32,
    },
    /// An image could not be encoded or written.
    #[error("{path}: cannot encode image: {reason}")]
    ImageEncode {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        reason: String,
    },
    /// A frame id that is neither `NNNN/NNNNNN` nor `data_syn/NNNNNN`.
    #[error(
        "invalid frame id `{text}`: expected `NNNN/NNNNNN`, `data/NNNN/NNNNNN` or `data_syn/NNNNNN`"
    )]
    FrameId {
        /// The text given.
        text: String,
    },
    /// A reader's own error behind [`FrameSource`](crate::FrameSource) (a YCB-Video MAT field, a
    /// BOP JSON key); its message names the file and the field.
    #[error(transparent)]
    Reader(Box<dyn std::error::Error + Send + Sync + 'static>),
    /// A configuration value outside its documented range.
    #[error("invalid configuration: {reason}")]
    Config {
        /// What was wrong.
        reason: String,
    },
    /// The loader's worker threads have stopped.
    #[error("the loader's worker threads stopped: {reason}")]
    LoaderStopped {
        /// Why.
        reason: String,
    },
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
