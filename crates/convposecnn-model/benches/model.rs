//! Criterion benches of the ConvPoseCNN forward pass and training step.
fn main() {}
