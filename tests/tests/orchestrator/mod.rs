//! The orchestration crate's API, called directly: synthesis with a class subset, and the oracle on
//! synthetic and real data.

mod fixtures;
mod oracle;
mod synth;
