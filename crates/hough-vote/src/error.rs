//! The crate's error type: every input the voting layer rejects, with the offending value.

/// Why a vote field, a camera, the extents or a configuration was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// The image is larger than the layer supports.
    #[error("image of {width}x{height} pixels exceeds the supported {max_side} pixels per side")]
    ImageTooLarge {
        /// Image width in pixels.
        width: usize,
        /// Image height in pixels.
        height: usize,
        /// Largest supported width or height.
        max_side: usize,
    },
    /// The number of classes is zero or does not fit a `u8` class id.
    #[error("num_classes = {num_classes} must be in 1..=256 (class 0 is background)")]
    NumClasses {
        /// The rejected class count.
        num_classes: usize,
    },
    /// The label map does not have `width · height` entries.
    #[error("label map has {actual} entries, expected width·height = {expected}")]
    LabelLength {
        /// `width · height`.
        expected: usize,
        /// Length of the given slice.
        actual: usize,
    },
    /// The vertex field does not have `3 · num_classes · width · height` entries.
    #[error("vertex field has {actual} entries, expected 3·num_classes·height·width = {expected}")]
    VertexLength {
        /// `3 · num_classes · width · height`.
        expected: usize,
        /// Length of the given slice.
        actual: usize,
    },
    /// A label is not a valid class id.
    #[error("label {class_id} at pixel {pixel} is not below num_classes = {num_classes}")]
    ClassOutOfRange {
        /// The offending label.
        class_id: u8,
        /// Linear pixel index `v·W + u` of the first offending label.
        pixel: usize,
        /// The number of classes of the field.
        num_classes: usize,
    },
    /// The extents table does not have one row per class.
    #[error("extents table has {actual} rows, expected one per class ({expected})")]
    ExtentsLength {
        /// `num_classes`.
        expected: usize,
        /// Rows given.
        actual: usize,
    },
    /// An extent is negative or not finite.
    #[error("extent {extent_m:?} m of class {class_id} must be finite and non-negative")]
    InvalidExtent {
        /// Class whose row is invalid.
        class_id: usize,
        /// The row, in metres.
        extent_m: [f32; 3],
    },
    /// Focal lengths must be finite and positive, the principal point finite.
    #[error(
        "camera intrinsics fx={fx} fy={fy} cx={cx} cy={cy} are not finite with positive focal lengths"
    )]
    InvalidIntrinsics {
        /// Focal length along u, pixels.
        fx: f32,
        /// Focal length along v, pixels.
        fy: f32,
        /// Principal point u, pixels.
        cx: f32,
        /// Principal point v, pixels.
        cy: f32,
    },
    /// A configuration field is out of its range.
    #[error("HoughConfig.{field} = {value} is out of range: {expected}")]
    InvalidConfig {
        /// Name of the field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The accepted range, in words.
        expected: &'static str,
    },
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
