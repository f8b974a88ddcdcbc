//! Generator of synthetic datasets in the exact YCB-Video layout.
//!
//! 21 procedural stand-ins for the YCB-Video objects are rendered by a small CPU rasterizer, so that
//! training, evaluation and the demo run on a fresh machine without the real dataset.
