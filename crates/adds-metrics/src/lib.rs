//! Pose evaluation as the YCB-Video toolbox computes it.
//!
//! ADD (Hinterstoisser et al., ACCV 2012), ADD-S and the area under the accuracy–threshold curve
//! capped at 0.1 m (PoseCNN, RSS 2018; the toolbox's `VOCap`), rotation and translation errors, and
//! rows of the BOP19 results CSV.
