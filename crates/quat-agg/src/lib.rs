//! Aggregation of dense quaternion predictions into one orientation per object.
//!
//! ConvPoseCNN (Capellen, Schwarz and Behnke, VISAPP 2020, "Aggregation of Dense Orientation
//! Predictions") predicts one quaternion per pixel; this crate turns the samples that belong to one
//! object into a single rotation: naive and Markley weighted averages, pruning, and (weighted) RANSAC.
//! Quaternions are in w, x, y, z order at every boundary.
