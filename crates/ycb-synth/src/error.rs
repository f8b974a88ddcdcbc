//! The crate's error type: every variant names the file, folder or value at fault.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = SynthError> = std::result::Result<T, E>;

/// Everything that can go wrong generating a dataset.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A configuration value outside its documented range.
    #[error("invalid synthesis configuration: {reason}")]
    Config {
        /// What was wrong.
        reason: String,
    },
    /// An `A..B` range that does not parse.
    #[error(
        "invalid objects-per-frame range `{text}`: expected `A..B` or `A` with 1 <= A <= B <= 21"
    )]
    ObjectsPerFrame {
        /// The text given.
        text: String,
    },
    /// A file or folder could not be created, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A background image that could not be decoded.
    #[error("{path}: cannot decode background image: {reason}")]
    Background {
        /// The image file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// The backgrounds folder holds no JPG or PNG file.
    #[error("{path}: no .jpg, .jpeg or .png background images in this folder")]
    NoBackgrounds {
        /// The folder.
        path: PathBuf,
    },
    /// No view of a scene showed every object with enough pixels.
    #[error(
        "{frame}: no view out of {attempts} showed every object with at least {min_pixels} pixels; \
         lower min_pixels or the number of objects per frame"
    )]
    NoValidView {
        /// The frame id, e.g. `data/0003/000012`.
        frame: String,
        /// Views tried.
        attempts: usize,
        /// The configured minimum.
        min_pixels: usize,
    },
    /// Writing a file in the YCB-Video layout failed.
    #[error(transparent)]
    Dataset(#[from] ycb_data::Error),
    /// Writing or reading a file failed, or a background image could not be decoded.
    #[error(transparent)]
    Frames(#[from] frames::Error),
    /// Writing a file of the BOP layout failed, or a value it cannot hold.
    #[error(transparent)]
    Bop(#[from] bop_data::Error),
}

impl SynthError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
