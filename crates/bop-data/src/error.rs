//! The crate's error type: every variant names the file and the key, line or byte at fault.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong reading a BOP dataset or a BOP19 result file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be opened, read or listed.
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
        /// The kind of file, as a noun phrase (`a scene_gt.json file`).
        what: &'static str,
    },
    /// A JSON file that is not JSON (or not UTF-8): serde_json's message with its line and column.
    #[error("{path}:{line}:{column}: invalid JSON: {reason}")]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line of the problem.
        line: usize,
        /// 1-based column of the problem.
        column: usize,
        /// The parser's message.
        reason: String,
    },
    /// A JSON value where the format wants another: a key that is not an id, a missing key, a
    /// number of the wrong kind, a list of the wrong length.
    #[error("{path}: {at}: {reason}")]
    JsonField {
        /// The file.
        path: PathBuf,
        /// Where in the file, in the format's words (`image 3, annotation 2, key \`cam_R_m2c\``).
        at: String,
        /// What was wrong.
        reason: String,
    },
    /// A PLY header line the reader cannot take.
    #[error("{path}:{line}: PLY header: {reason}")]
    PlyHeader {
        /// The file.
        path: PathBuf,
        /// 1-based line of the header.
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// PLY body data that do not match the header: a bad number, a cut file, a non-triangle.
    #[error("{path}: PLY {at}: {reason}")]
    PlyData {
        /// The file.
        path: PathBuf,
        /// Where: `line N` in an ASCII file, `byte N` in a binary one, and the element and item.
        at: String,
        /// What was wrong.
        reason: String,
    },
    /// A PLY mesh without a single vertex (no `element vertex`, or a count of 0).
    #[error("{path}: PLY holds no vertices; a mesh needs `element vertex N` with N > 0")]
    PlyNoVertices {
        /// The file.
        path: PathBuf,
    },
    /// A line of a BOP19 result CSV that is not `scene_id,im_id,obj_id,score,R,t,time`.
    #[error("{path}:{line}: {reason}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What was wrong.
        reason: String,
    },
    /// Two estimates of one image whose times differ by more than bop_toolkit's 1 ms.
    #[error(
        "{path}:{line}: time {time_s} s for scene {scene_id} image {im_id} differs from {first_time_s} s on line {first_line}; all estimates of an image share its time"
    )]
    InconsistentTime {
        /// The file.
        path: PathBuf,
        /// 1-based line of the differing row.
        line: usize,
        /// The scene.
        scene_id: u32,
        /// The image.
        im_id: u32,
        /// The time on this line, in seconds.
        time_s: f64,
        /// The first line that gave this image a time.
        first_line: usize,
        /// The time given there, in seconds.
        first_time_s: f64,
    },
    /// A result row equal to an earlier one (same ids, score, R and t).
    #[error("{path}:{line}: repeats the estimate on line {first_line}")]
    DuplicateRow {
        /// The file.
        path: PathBuf,
        /// 1-based line of the repeat.
        line: usize,
        /// 1-based line of the first occurrence.
        first_line: usize,
    },
    /// A result row whose object or image the dataset does not have.
    #[error("{path}:{line}: {reason}")]
    NotInDataset {
        /// The result file.
        path: PathBuf,
        /// 1-based line of the row.
        line: usize,
        /// What is unknown.
        reason: String,
    },
    /// A depth image or mask that could not be read (the message names the file).
    #[error("{source}")]
    Image {
        /// The bounded PNG reader's error.
        #[from]
        source: frames::Error,
    },
    /// A file that could not be written (the message names it).
    #[error("{source}")]
    Write {
        /// The atomic writer's or the PNG encoder's error.
        source: frames::Error,
    },
    /// A value the format cannot hold: a number that is not finite, a mesh without vertices, a
    /// face index outside the vertices.
    #[error("{path}: {at}: {reason}")]
    Unwritable {
        /// The file that was to be written.
        path: PathBuf,
        /// Where in the file, in the format's words (`image 3, annotation 2, key \`cam_t_m2c\``).
        at: String,
        /// What was wrong.
        reason: String,
    },
    /// A folder that does not have the BOP layout.
    #[error("{path}: {reason}")]
    Layout {
        /// The folder or the file missing.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
