//! API tests of `ycb-data`: the real sample frame, MAT round trips and errors on bad files.

mod common;
mod errors;
mod frames;
mod mat;
mod mat_bomb;
mod sample;
mod targets;
mod training;
