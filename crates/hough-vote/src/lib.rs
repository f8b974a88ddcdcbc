//! PoseCNN's Hough voting layer on the CPU.
//!
//! From a predicted label map and per-class centre-direction and log-depth fields, finds each
//! object's 2D centre, its depth and its translation `t = z·K⁻¹·[cx, cy, 1]ᵀ`
//! (Xiang et al., PoseCNN, RSS 2018; ConvPoseCNN uses the same layer).
//!
//! The semantics are those of the original TensorFlow layer (`hough_voting_gpu_op.cu.cc`):
//! every image cell is a candidate centre, and every `skip`-th pixel of a class (in raster order)
//! votes for each cell that lies inside its 25.8° cone around the predicted direction and inside a
//! square window of 0.6 × the projected size of the class's 3D box at the pixel's predicted depth.
//! The centre depth is the mean of `exp(ln z)` over the pixels that voted for the winning cell.
//!
//! The accumulator is built without visiting every (cell, pixel) pair: each voting pixel adds its
//! cone ∩ window row by row as intervals into a difference array, and the few cells on a cone edge
//! are decided with the same single-precision test as the original, so the vote counts are exact.
//!
//! ```
//! use hough_vote::{HoughConfig, VoteField, testing::synthetic_frame, vote};
//!
//! let frame = synthetic_frame(7);
//! let field = VoteField::new(frame.width, frame.height, frame.num_classes, &frame.labels, &frame.vertex)?;
//! let detections = vote(&field, &frame.extents_m, &frame.camera, &HoughConfig::posecnn());
//! assert_eq!(detections.len(), frame.objects.len());
//! # Ok::<(), hough_vote::Error>(())
//! ```
#![deny(missing_docs)]

mod accumulate;
mod config;
mod detect;
mod error;
mod field;
mod geometry;
pub mod testing;

pub use accumulate::{ClassVotes, HoughSpace, accumulate};
pub use config::{HoughConfig, MaximaSelection, SubpixelRefinement};
pub use detect::{Detection, try_vote, vote};
pub use error::{Error, Result};
pub use field::{CameraIntrinsics, MAX_IMAGE_SIDE, VoteField};
