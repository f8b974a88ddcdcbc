//! The YCB-Video dataset on disk: MAT v5 meta files, PNG frames, image sets, point models,
//! training targets and a prefetching batch loader.
//!
//! This is the only crate that knows the dataset's layout; it returns plain structs and never tensors.
