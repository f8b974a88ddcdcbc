//! MAT v5 encoder: little-endian, one miMATRIX per variable, optionally zlib-compressed.

use std::io::Write;

use flate2::Compression;
use flate2::write::ZlibEncoder;

use super::reader::MI_MATRIX;
use super::{MatArray, MatData};

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_COMPRESSED: u32 = 15;
const MX_DOUBLE_CLASS: u32 = 6;
const MX_SINGLE_CLASS: u32 = 7;

/// The 128-byte header of a little-endian MAT v5 file.
pub(super) fn header() -> Vec<u8> {
    let mut h = b"MATLAB 5.0 MAT-file, Platform: rust ycb-data, Created by: ycb-data".to_vec();
    h.resize(116, b' ');
    h.extend_from_slice(&[0u8; 8]);
    h.extend_from_slice(&0x0100u16.to_le_bytes());
    h.extend_from_slice(b"IM");
    h
}

/// One variable as a complete top-level element.
pub(super) fn encode_array(array: &MatArray, compress: bool) -> std::io::Result<Vec<u8>> {
    let mut payload = Vec::new();
    let class = match array.data {
        MatData::Double(_) => MX_DOUBLE_CLASS,
        MatData::Single(_) => MX_SINGLE_CLASS,
    };
    let mut flags = Vec::with_capacity(8);
    flags.extend_from_slice(&class.to_le_bytes());
    flags.extend_from_slice(&0u32.to_le_bytes());
    push_element(&mut payload, MI_UINT32, &flags);
    let dims: Vec<u8> = array
        .dims
        .iter()
        .flat_map(|d| (*d as i32).to_le_bytes())
        .collect();
    push_element(&mut payload, MI_INT32, &dims);
    push_element(&mut payload, MI_INT8, array.name.as_bytes());
    match &array.data {
        MatData::Double(values) => {
            let (mi_type, bytes) = compact_doubles(values);
            push_element(&mut payload, mi_type, &bytes);
        }
        MatData::Single(values) => {
            let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            push_element(&mut payload, MI_SINGLE, &bytes);
        }
    }
    let mut matrix = Vec::with_capacity(payload.len() + 8);
    matrix.extend_from_slice(&MI_MATRIX.to_le_bytes());
    matrix.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    matrix.extend_from_slice(&payload);
    if !compress {
        return Ok(matrix);
    }
    let mut encoder = ZlibEncoder::new(Vec::new(), Compression::fast());
    encoder.write_all(&matrix)?;
    let deflated = encoder.finish()?;
    let mut out = Vec::with_capacity(deflated.len() + 8);
    out.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
    out.extend_from_slice(&(deflated.len() as u32).to_le_bytes());
    out.extend_from_slice(&deflated);
    Ok(out)
}

/// Appends a tagged, 8-byte padded element; payloads of at most 4 bytes use the small element form.
fn push_element(out: &mut Vec<u8>, mi_type: u32, bytes: &[u8]) {
    if !bytes.is_empty() && bytes.len() <= 4 {
        out.extend_from_slice(&(((bytes.len() as u32) << 16) | mi_type).to_le_bytes());
        out.extend_from_slice(bytes);
        out.resize(out.len() + 4 - bytes.len(), 0);
        return;
    }
    out.extend_from_slice(&mi_type.to_le_bytes());
    out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(bytes);
    out.resize(out.len() + (8 - bytes.len() % 8) % 8, 0);
}

/// MATLAB's compact storage of doubles: the narrowest integer type that holds every value exactly
/// (so `cls_indexes` lands as uint8 and `factor_depth` as uint16, as in the real files), else double.
fn compact_doubles(values: &[f64]) -> (u32, Vec<u8>) {
    let integral = values
        .iter()
        .all(|v| v.fract() == 0.0 && v.is_finite() && !(*v == 0.0 && v.is_sign_negative()));
    if integral && !values.is_empty() {
        let (lo, hi) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(*v), hi.max(*v))
            });
        // Each branch checks the range first, so the `as` casts below are exact.
        if lo >= 0.0 && hi <= f64::from(u8::MAX) {
            return (MI_UINT8, values.iter().map(|v| *v as u8).collect());
        }
        if lo >= f64::from(i8::MIN) && hi <= f64::from(i8::MAX) {
            return (MI_INT8, values.iter().map(|v| (*v as i8) as u8).collect());
        }
        if lo >= 0.0 && hi <= f64::from(u16::MAX) {
            return (
                MI_UINT16,
                values
                    .iter()
                    .flat_map(|v| (*v as u16).to_le_bytes())
                    .collect(),
            );
        }
        if lo >= f64::from(i16::MIN) && hi <= f64::from(i16::MAX) {
            return (
                MI_INT16,
                values
                    .iter()
                    .flat_map(|v| (*v as i16).to_le_bytes())
                    .collect(),
            );
        }
        if lo >= 0.0 && hi <= f64::from(u32::MAX) {
            return (
                MI_UINT32,
                values
                    .iter()
                    .flat_map(|v| (*v as u32).to_le_bytes())
                    .collect(),
            );
        }
        if lo >= f64::from(i32::MIN) && hi <= f64::from(i32::MAX) {
            return (
                MI_INT32,
                values
                    .iter()
                    .flat_map(|v| (*v as i32).to_le_bytes())
                    .collect(),
            );
        }
    }
    (
        MI_DOUBLE,
        values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    )
}
