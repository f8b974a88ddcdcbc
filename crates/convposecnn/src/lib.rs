//! Orchestration of ConvPoseCNN: the only crate that sees both tensors and dataset files.
//!
//! It turns frames into tensors, runs the network, moves its outputs to the CPU once, and calls
//! Hough voting, quaternion aggregation and the metrics: estimation, training, evaluation and benchmarks.
//!
//! # Many processes
//!
//! With the `mpi` feature, training and evaluation run data-parallel over the processes of an
//! MPI job ([`distributed`], [`train::train_with`], [`eval::evaluate_with`]):
//!
//! ```text
//! mpirun -np 4 convposecnn train --distributed mpi --data data/ycb --out runs/dp --batch 8
//! srun --nodes 8 --ntasks-per-node 2 --mpi=pmix convposecnn train --distributed mpi --data /shared/ycb --out /shared/runs/dp --batch 16
//! srun --ntasks 8 --gpus-per-task 1 --mpi=pmix convposecnn train --distributed mpi --device cuda …   # `nccl` feature
//! mpirun -np 4 convposecnn eval --distributed mpi --data data/ycb --checkpoint runs/dp --out runs/dp-eval
//! ```
//!
//! The CPU path over MPI is what has been checked (on one 2-core machine, with 2 processes); the
//! `nccl` variant for GPUs has not been built or run.

pub mod atomic;
pub mod bench;
pub mod bop19;
pub mod bop_eval;
pub mod bop_masks;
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
pub use bop_masks::bop_masks;
pub use error::{Error, Result};
pub use eval::evaluate;
pub use infer::infer;
pub use synth::{render_dataset_models, synth};
pub use train::train;
/// The class subset `convposecnn synth --classes` takes.
pub use ycb_synth::{ClassSubset, ModelRenderConfig};
