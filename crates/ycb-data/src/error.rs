//! The crate's error type: every variant names the file, field or value at fault. Errors of the
//! shared file helpers are `frames::Error`s, passed on as they are.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong reading or writing the YCB-Video layout.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An error of the shared file helpers and frame types (a file that cannot be read or
    /// written, an image, a frame id, a configuration value); its message names the file.
    #[error(transparent)]
    Frames(#[from] frames::Error),
    /// A MAT file whose compressed variables inflate, or claim to inflate, to more than any file
    /// of its kind holds: a zip bomb or the wrong file. Nothing beyond the limit is decompressed,
    /// and a claimed size is refused before any of it is.
    #[error("{path}: decompresses to more than {limit_mib} MiB, the most {what} may hold", limit_mib = limit_bytes >> 20)]
    InflatedTooLarge {
        /// The file.
        path: PathBuf,
        /// The limit on the decompressed bytes of the whole file, in bytes.
        limit_bytes: u64,
        /// The kind of file, as a noun phrase (`a meta file`).
        what: &'static str,
    },
    /// A MAT file written with `-v7.3`, which is HDF5 and not MAT v5.
    #[error(
        "{path}: MAT v7.3 (HDF5) files are not supported; save it with `-v7` or scipy.io.savemat"
    )]
    MatV73 {
        /// The file.
        path: PathBuf,
    },
    /// A MAT file whose bytes do not form a MAT v5 file.
    #[error("{path}: corrupt MAT v5 file at byte {offset}: {reason}")]
    MatCorrupt {
        /// The file.
        path: PathBuf,
        /// Byte offset of the problem (inside the decompressed element for compressed data).
        offset: usize,
        /// What was wrong.
        reason: String,
    },
    /// A required MAT variable is absent.
    #[error("{path}: MAT field `{field}` is missing")]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The variable name.
        field: String,
    },
    /// A MAT variable has a shape other than the one the layout defines.
    #[error("{path}: MAT field `{field}` has shape {found:?}, expected {expected}")]
    FieldShape {
        /// The file.
        path: PathBuf,
        /// The variable name.
        field: String,
        /// The dimensions found.
        found: Vec<usize>,
        /// The dimensions expected, in words.
        expected: String,
    },
    /// A MAT variable holds a value the layout does not allow.
    #[error("{path}: MAT field `{field}`: {reason}")]
    FieldValue {
        /// The file.
        path: PathBuf,
        /// The variable name.
        field: String,
        /// What was wrong.
        reason: String,
    },
    /// A label pixel outside the class range 0..=21.
    #[error("{path}: label id {value} at pixel (u {u}, v {v}) is outside 0..=21")]
    LabelOutOfRange {
        /// The label file.
        path: PathBuf,
        /// The id found.
        value: u8,
        /// Column of the first offending pixel.
        u: u32,
        /// Row of the first offending pixel.
        v: u32,
    },
    /// The label image shows a class that the meta's `cls_indexes` does not list.
    #[error(
        "{path}: label image shows class {class_id} ({pixels} pixels) but cls_indexes is {cls_indexes:?}"
    )]
    LabelMetaMismatch {
        /// The label file.
        path: PathBuf,
        /// The class in the label image.
        class_id: u8,
        /// How many pixels carry it.
        pixels: usize,
        /// The meta's class list.
        cls_indexes: Vec<u8>,
    },
    /// A text file (image set, classes, box, points) with a malformed line.
    #[error("{path}:{line}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// A point model (`points.xyz`) without a single point.
    #[error("{path}: holds no points; a point model has one `x y z` line per point")]
    NoPoints {
        /// The file.
        path: PathBuf,
    },
    /// A value that must be a class id 1..=21 but is not.
    #[error("{context}: class id {value} is outside 1..=21")]
    ClassOutOfRange {
        /// Where the value came from.
        context: String,
        /// The value.
        value: u32,
    },
}

impl Error {
    /// Wraps an I/O error with the path it concerns (the shared `frames::Error::Io`).
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Frames(frames::Error::io(path, source))
    }
}

impl From<Error> for frames::Error {
    /// The error as the readers' shared error, as [`FrameSource`](frames::FrameSource) returns
    /// it: a shared error is passed on as it is, a YCB-Video one travels in `Reader`.
    fn from(e: Error) -> Self {
        match e {
            Error::Frames(e) => e,
            other => frames::Error::Reader(Box::new(other)),
        }
    }
}
