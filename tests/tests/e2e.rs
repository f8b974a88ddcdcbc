//! End-to-end tests: one binary, one module per boundary.

/// The sample locator itself.
mod sample;
