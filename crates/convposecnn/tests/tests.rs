//! API tests of the orchestration crate: synthesis, the oracle on synthetic and real data, training and evaluation.
#![allow(clippy::print_stderr, reason = "a test that skips says why")]

mod common;
mod oracle;
mod synth;
