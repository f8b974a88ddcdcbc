//! End-to-end tests of the `convposecnn` binary on tiny synthetic datasets: every subcommand, its files and its errors.

mod bad_input;
mod bop_dataset;
mod bop_eval;
mod checkpoints;
mod command_line;
mod common;
mod damaged_data;
mod determinism;
mod distributed;
mod kill;
mod limits;
mod output;
mod pipeline;
mod posecnn;
mod real_model;
mod run_folder;
mod untrusted_weights;
