//! End-to-end tests: one binary, one module per boundary.

/// `convposecnn bop-eval` on the real LM-O sample against bop_toolkit's errors and recalls.
mod bop19;
/// `convposecnn bop-masks` on the real LM-O sample against bop_toolkit's masks.
mod bop_masks;
/// Two instances of one object through the BOP reader, multi-instance Hough and the matching.
mod bop_multi;
/// `eval --oracle` on the real LM-O sample through the BOP reader, in BOP units.
mod bop_oracle;
/// The copies of YCB-Video tables kept by math crates.
mod copies;
/// The fuzz seed corpus and the fuzzers' regression inputs.
mod fuzz_corpus;
/// Hough voting on the real sample frame's ground-truth fields.
mod hough_real;
/// `synth --models-of`: renders of the real LM-O models as a split the reader and loader take.
mod model_renders;
/// `convposecnn::synth` and `convposecnn::evaluate` called as a library.
mod orchestrator;
/// The sample locator itself.
mod sample;
/// VSD's renderer and arithmetic on the real LM-O sample against bop_toolkit's masks and per-pair errors.
mod vsd;
