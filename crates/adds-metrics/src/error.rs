//! The crate's error type: invalid inputs, each named with the offending value.

/// Everything that can go wrong in this crate; degenerate but valid input is never an error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A model was built from no points.
    #[error("model point set is empty")]
    EmptyModel,
    /// A model point has a NaN or infinite coordinate.
    #[error("model point {index} is not finite: {point:?}")]
    NonFinitePoint {
        /// Position of the point in the input slice.
        index: usize,
        /// Its coordinates in metres.
        point: [f32; 3],
    },
    /// Predicted and ground-truth label maps have different lengths.
    #[error("label maps differ in length: predicted {pred_len} pixels, ground truth {gt_len}")]
    LabelLengthMismatch {
        /// Pixels in the predicted map.
        pred_len: usize,
        /// Pixels in the ground-truth map.
        gt_len: usize,
    },
    /// A label map does not hold width·height values.
    #[error("label map holds {len} values, not the width·height of a {width}x{height} image")]
    LabelMapSize {
        /// Values in the map.
        len: usize,
        /// Image width in pixels.
        width: usize,
        /// Image height in pixels.
        height: usize,
    },
    /// A dense pixel lies outside its label map or on background.
    #[error("pixel {pixel} is not an object pixel of the {len}-pixel label map")]
    NotAnObjectPixel {
        /// The pixel's linear index.
        pixel: usize,
        /// Pixels in the label map.
        len: usize,
    },
    /// A class id is background or has no entry in the class-name table.
    #[error("class id {class_id} is not an object class of the {known}-entry class table")]
    UnknownClass {
        /// The offending id.
        class_id: u8,
        /// Entries in the class-name table, background included.
        known: usize,
    },
    /// Two methods of one report were evaluated on different numbers of instances.
    #[error("method {method:?} has {got} instances, but {first:?} has {expected}")]
    InstanceCountMismatch {
        /// The method with the differing count.
        method: String,
        /// Its instance count.
        got: usize,
        /// The first method of the report.
        first: String,
        /// The first method's instance count.
        expected: usize,
    },
    /// Two BOP rows of one image carry different times.
    #[error(
        "scene {scene_id} image {im_id}: rows carry times {first_s} s and {other_s} s; BOP19 requires one time per image"
    )]
    InconsistentImageTime {
        /// BOP scene id.
        scene_id: u32,
        /// BOP image id.
        im_id: u32,
        /// The time of the image's first row.
        first_s: f64,
        /// A different time found in a later row.
        other_s: f64,
    },
    /// A BOP row holds a NaN or infinite number.
    #[error("scene {scene_id} image {im_id} object {obj_id}: the row holds a non-finite value")]
    NonFiniteBopRow {
        /// BOP scene id.
        scene_id: u32,
        /// BOP image id.
        im_id: u32,
        /// BOP object id.
        obj_id: u32,
    },
}

/// This crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
