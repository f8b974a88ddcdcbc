//! Orchestration of ConvPoseCNN: the only crate that sees both tensors and dataset files.
//!
//! It turns frames into tensors, runs the network, moves its outputs to the CPU once, and calls
//! Hough voting, quaternion aggregation and the metrics: estimation, training, evaluation and benchmarks.

pub mod atomic;
pub mod bench;
pub mod bop19;
pub mod bop_eval;
pub mod dataset;
pub mod distributed;
pub mod error;
pub mod estimate;
pub mod eval;
pub mod frames;
pub mod infer;
pub mod network;
pub mod options;
pub mod progress;
pub mod report;
pub mod run_folder;
mod step;
pub mod synth;
pub mod train;
pub mod vgg16_file;

pub use bench::bench;
pub use bop_eval::bop_eval;
pub use error::{Error, Result};
pub use eval::evaluate;
pub use infer::infer;
pub use synth::synth;
pub use train::train;
/// The class subset `convposecnn synth --classes` takes.
pub use ycb_synth::ClassSubset;
