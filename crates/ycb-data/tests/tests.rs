//! API tests of `ycb-data`: the real sample frame, MAT round trips and errors on bad files.

mod common;
mod mat;
mod sample;
