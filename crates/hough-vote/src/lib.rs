//! PoseCNN's Hough voting layer on the CPU.
//!
//! From a predicted label map and per-class centre-direction and log-depth fields, finds each
//! object's 2D centre, its depth and its translation `t = z·K⁻¹·[cx, cy, 1]ᵀ`
//! (Xiang et al., PoseCNN, RSS 2018; ConvPoseCNN uses the same layer).
