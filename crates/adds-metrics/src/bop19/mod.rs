//! BOP19 pose evaluation as bop_toolkit computes it (`eval_bop19_pose.py`).
//!
//! The layers follow bop_toolkit's modules: symmetry transformations (`misc.py`), pose errors
//! (`pose_error.py`), matching of estimates to ground truths (`pose_matching.py`) and recall
//! scores (`score.py`). Everything is pure computation in millimetres and pixels (f64).
