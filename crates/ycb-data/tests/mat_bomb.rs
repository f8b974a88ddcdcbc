//! Hostile MAT v5 files built in memory: zlib-compressed variables whose zeros are streamed into
//! the encoder, so that a zip bomb is made without ever holding what it inflates to.

use std::io::{Read, Write};

use flate2::Compression;
use flate2::write::ZlibEncoder;
use ycb_data::mat::{WriteOptions, encode_arrays};

const MI_INT8: u32 = 1;
const MI_UINT32: u32 = 6;
const MI_INT32: u32 = 5;
const MI_SINGLE: u32 = 7;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MX_SINGLE_CLASS: u32 = 7;

/// The 128-byte header of a little-endian MAT v5 file, from the crate's own writer.
pub(crate) fn header() -> Vec<u8> {
    encode_arrays(&[], &WriteOptions::compressed()).expect("a header")
}

/// A top-level compressed variable: a single-precision `values`×1 array `name`, all zeros, that
/// inflates to about `4 · values` bytes however small it is.
pub(crate) fn compressed_zeros(name: &str, values: u32) -> Vec<u8> {
    let data_len = 4 * values;
    compressed_matrix(
        name,
        values,
        matrix_len(name, data_len),
        u64::from(data_len),
    )
}

/// A top-level compressed variable whose matrix tag claims `claimed_len` bytes while its stream
/// holds only the array's flags, dimensions, name and data tag (a few dozen bytes).
pub(crate) fn compressed_claiming(name: &str, claimed_len: u32) -> Vec<u8> {
    compressed_matrix(name, 1, claimed_len, 0)
}

/// The length of the miMATRIX payload of a named array with `data_len` bytes of values.
fn matrix_len(name: &str, data_len: u32) -> u32 {
    let padded_name = name.len().div_ceil(8) * 8;
    16 + 16 + 8 + padded_name as u32 + 8 + data_len.div_ceil(8) * 8
}

fn compressed_matrix(name: &str, values: u32, claimed_len: u32, zeros: u64) -> Vec<u8> {
    let mut head = Vec::new();
    let mut word = |w: u32| head.extend_from_slice(&w.to_le_bytes());
    word(MI_MATRIX);
    word(claimed_len);
    word(MI_UINT32);
    word(8);
    word(MX_SINGLE_CLASS);
    word(0);
    word(MI_INT32);
    word(8);
    word(values);
    word(1);
    word(MI_INT8);
    word(name.len() as u32);
    head.extend_from_slice(name.as_bytes());
    head.resize(head.len().div_ceil(8) * 8, 0);
    head.extend_from_slice(&MI_SINGLE.to_le_bytes());
    head.extend_from_slice(&(4 * values).to_le_bytes());

    let mut encoder = ZlibEncoder::new(Vec::new(), Compression::best());
    encoder.write_all(&head).expect("compress");
    std::io::copy(&mut std::io::repeat(0).take(zeros), &mut encoder).expect("compress");
    let deflated = encoder.finish().expect("compress");
    let mut element = Vec::with_capacity(deflated.len() + 8);
    element.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
    element.extend_from_slice(&(deflated.len() as u32).to_le_bytes());
    element.extend_from_slice(&deflated);
    element
}
