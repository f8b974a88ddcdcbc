//! API tests of the orchestration crate: synthesis, the oracle on synthetic and real data, training and evaluation.

mod common;
mod oracle;
