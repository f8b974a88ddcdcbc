//! API tests of `frames`: frame ids, training targets and augmentation, on data built in memory
//! (the loader over a real source is tested by the readers, on files of their layouts).

// Background, colour augmentation and the HLS conversion.
mod augment;
mod common;
// Spellings of frame ids.
mod frame_ids;
// Training targets from annotations and label and instance maps.
mod targets;
