//! A bounds-checked MAT v5 parser: numeric arrays, compressed or not, either byte order.

use std::io::Read;
use std::path::Path;

use flate2::read::ZlibDecoder;

use super::MatData;
use crate::error::{Error, Result};

const HEADER_LEN: usize = 128;
const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
pub(super) const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MX_SINGLE_CLASS: u8 = 7;
const COMPLEX_FLAG: u32 = 0x0800;
/// Decompressed bytes read before the variable's name is known, enough for its flags, dims and name.
const NAME_PEEK_BYTES: u64 = 256;

/// The most decompressed bytes one file may yield, all its variables together, and the kind of
/// file it is for the error (`a meta file`).
#[derive(Clone, Copy, Debug)]
pub(super) struct InflateLimit {
    pub bytes: u64,
    pub what: &'static str,
}

/// The decompressed bytes a parse may still produce. One budget serves every variable of the
/// file, so that many compressed variables cannot add up to more than the file may hold.
struct InflateBudget<'a> {
    path: &'a Path,
    limit: InflateLimit,
    left: u64,
}

impl InflateBudget<'_> {
    fn exceeded(&self) -> Error {
        Error::InflatedTooLarge {
            path: self.path.to_path_buf(),
            limit_bytes: self.limit.bytes,
            what: self.limit.what,
        }
    }

    /// Refuses a variable that claims more than is left, before any of it is decompressed.
    fn check_claim(&self, claimed_bytes: u64) -> Result<()> {
        if claimed_bytes > self.left {
            return Err(self.exceeded());
        }
        Ok(())
    }

    /// Inflates at most `want` more bytes onto `buf`. The buffer grows as data arrives, never by
    /// a claimed size, and decompression stops one byte past what is left, which is refused.
    fn inflate(
        &mut self,
        decoder: &mut impl Read,
        buf: &mut Vec<u8>,
        want: u64,
        inflate_error: impl Fn(std::io::Error) -> Error,
    ) -> Result<()> {
        let before = buf.len();
        decoder
            .take(want.min(self.left.saturating_add(1)))
            .read_to_end(buf)
            .map_err(inflate_error)?;
        let inflated = (buf.len() - before) as u64;
        if inflated > self.left {
            return Err(self.exceeded());
        }
        self.left -= inflated;
        Ok(())
    }
}

/// A top-level variable as found in the file.
pub(super) struct RawVar {
    pub name: String,
    pub dims: Vec<usize>,
    /// `None` for classes other than the numeric ones (struct, cell, char, sparse, object).
    pub data: Option<MatData>,
    /// MATLAB class number (6 = double, 7 = single, …).
    pub class: u8,
    pub complex: bool,
}

/// Byte order and error context of one parse.
#[derive(Clone, Copy)]
struct Ctx<'a> {
    path: &'a Path,
    big_endian: bool,
    /// Offset of the buffer being parsed within the file, for error messages.
    base: usize,
}

impl Ctx<'_> {
    fn corrupt(&self, offset: usize, reason: impl Into<String>) -> Error {
        Error::MatCorrupt {
            path: self.path.to_path_buf(),
            offset: self.base + offset,
            reason: reason.into(),
        }
    }

    fn u32_at(&self, buf: &[u8], at: usize) -> Result<u32> {
        let b: [u8; 4] = buf
            .get(at..at + 4)
            .and_then(|s| s.try_into().ok())
            .ok_or_else(|| self.corrupt(at, "truncated: expected 4 more bytes"))?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }
}

/// One data element: its type, payload range and the offset just past it (padding included).
struct Element {
    mi_type: u32,
    start: usize,
    end: usize,
    next: usize,
}

fn read_element(ctx: &Ctx<'_>, buf: &[u8], at: usize, padded: bool) -> Result<Element> {
    let word0 = ctx.u32_at(buf, at)?;
    let small_len = word0 >> 16;
    let (mi_type, start, len, next) = if small_len != 0 {
        // Small data element: type and length share the first word, payload in the second.
        if small_len > 4 {
            return Err(ctx.corrupt(
                at,
                format!("small data element claims {small_len} bytes (at most 4)"),
            ));
        }
        (word0 & 0xffff, at + 4, small_len as usize, at + 8)
    } else {
        let len = ctx.u32_at(buf, at + 4)? as usize;
        let start = at + 8;
        let pad = if padded { (8 - len % 8) % 8 } else { 0 };
        (
            word0,
            start,
            len,
            start.saturating_add(len).saturating_add(pad),
        )
    };
    let end = start
        .checked_add(len)
        .filter(|e| *e <= buf.len())
        .ok_or_else(|| {
            ctx.corrupt(
                at,
                format!(
                    "truncated: element of {len} bytes runs past the end ({} bytes)",
                    buf.len()
                ),
            )
        })?;
    Ok(Element {
        mi_type,
        start,
        end,
        next: next.min(buf.len().max(end)),
    })
}

/// Parses every top-level variable whose name passes `wanted`; the others are skipped, compressed
/// ones without being decompressed beyond their name. Everything decompressed, names included,
/// counts towards `limit`.
pub(super) fn parse_variables(
    bytes: &[u8],
    path: &Path,
    wanted: &dyn Fn(&str) -> bool,
    limit: InflateLimit,
) -> Result<Vec<RawVar>> {
    let big_endian = check_header(bytes, path)?;
    let ctx = Ctx {
        path,
        big_endian,
        base: 0,
    };
    let mut budget = InflateBudget {
        path,
        limit,
        left: limit.bytes,
    };
    let mut vars = Vec::new();
    let mut at = HEADER_LEN;
    while at < bytes.len() {
        if bytes.len() - at < 8 {
            // Trailing padding is allowed, anything else is a cut-off tag.
            if bytes[at..].iter().all(|b| *b == 0) {
                break;
            }
            return Err(ctx.corrupt(at, "truncated: incomplete data element tag"));
        }
        let element = read_element(&ctx, bytes, at, true)?;
        match element.mi_type {
            MI_MATRIX => {
                let payload = &bytes[element.start..element.end];
                let inner = Ctx {
                    base: element.start,
                    ..ctx
                };
                if let Some(var) = parse_matrix(&inner, payload, wanted)? {
                    vars.push(var);
                }
                at = element.next;
            }
            MI_COMPRESSED => {
                let payload = &bytes[element.start..element.end];
                if let Some(var) =
                    parse_compressed(&ctx, element.start, payload, wanted, &mut budget)?
                {
                    vars.push(var);
                }
                // Compressed elements are not padded to 8 bytes.
                at = element.end;
            }
            other => {
                log::debug!(
                    "{}: skipping top-level MAT element of type {other}",
                    path.display()
                );
                at = element.next;
            }
        }
    }
    Ok(vars)
}

/// Checks the 128-byte header; returns whether the file is big-endian.
fn check_header(bytes: &[u8], path: &Path) -> Result<bool> {
    let corrupt = |reason: &str| Error::MatCorrupt {
        path: path.to_path_buf(),
        offset: 0,
        reason: reason.to_string(),
    };
    if bytes.len() >= 520 && &bytes[512..520] == b"\x89HDF\r\n\x1a\n"
        || bytes.starts_with(b"\x89HDF")
    {
        return Err(Error::MatV73 {
            path: path.to_path_buf(),
        });
    }
    if bytes.len() < HEADER_LEN {
        return Err(corrupt(&format!(
            "truncated: {} bytes, shorter than the 128-byte header",
            bytes.len()
        )));
    }
    if !bytes.starts_with(b"MATLAB") {
        return Err(corrupt(
            "not a MAT file: the header does not start with `MATLAB`",
        ));
    }
    let big_endian = match &bytes[126..128] {
        b"IM" => false,
        b"MI" => true,
        _ => {
            return Err(corrupt(
                "bad endian indicator at byte 126 (expected `IM` or `MI`)",
            ));
        }
    };
    let version = if big_endian {
        u16::from_be_bytes([bytes[124], bytes[125]])
    } else {
        u16::from_le_bytes([bytes[124], bytes[125]])
    };
    if version == 0x0200 {
        return Err(Error::MatV73 {
            path: path.to_path_buf(),
        });
    }
    if version != 0x0100 {
        return Err(corrupt(&format!(
            "unknown MAT version 0x{version:04x} (expected 0x0100)"
        )));
    }
    Ok(big_endian)
}

fn parse_compressed(
    ctx: &Ctx<'_>,
    start: usize,
    payload: &[u8],
    wanted: &dyn Fn(&str) -> bool,
    budget: &mut InflateBudget<'_>,
) -> Result<Option<RawVar>> {
    let inflate_error =
        |e: std::io::Error| ctx.corrupt(start, format!("corrupt compressed data: {e}"));
    let mut decoder = ZlibDecoder::new(payload);
    let mut buf = Vec::new();
    budget.inflate(&mut decoder, &mut buf, NAME_PEEK_BYTES, inflate_error)?;
    // The decompressed stream is one miMATRIX element; its offsets are reported within that stream.
    let inner = Ctx {
        base: 0,
        big_endian: ctx.big_endian,
        path: ctx.path,
    };
    if buf.len() < 8 {
        return Err(ctx.corrupt(start, "compressed element holds fewer than 8 bytes"));
    }
    let mi_type = inner.u32_at(&buf, 0)?;
    if mi_type != MI_MATRIX {
        log::debug!(
            "{}: skipping compressed MAT element of type {mi_type}",
            ctx.path.display()
        );
        return Ok(None);
    }
    // The element's tag claims its length; nothing is reserved for the claim, which is only
    // checked against the budget, so a few bytes claiming 4 GiB cost nothing.
    let total = (inner.u32_at(&buf, 4)? as usize).saturating_add(8);
    if let Some(name) = peek_name(&inner, &buf)
        && !wanted(&name)
    {
        return Ok(None);
    }
    if buf.len() < total {
        let missing = (total - buf.len()) as u64;
        budget.check_claim(missing)?;
        budget.inflate(&mut decoder, &mut buf, missing, inflate_error)?;
    }
    if buf.len() < total {
        return Err(ctx.corrupt(
            start,
            format!("truncated compressed data: {} of {total} bytes", buf.len()),
        ));
    }
    let element = read_element(&inner, &buf, 0, false)?;
    parse_matrix(
        &Ctx {
            base: element.start,
            ..inner
        },
        &buf[element.start..element.end],
        wanted,
    )
}

/// The name of a matrix whose first bytes are in `buf` (tag included), if those bytes reach it.
fn peek_name(ctx: &Ctx<'_>, buf: &[u8]) -> Option<String> {
    let flags = read_element(ctx, buf, 8, true).ok()?;
    let dims = read_element(ctx, buf, flags.next, true).ok()?;
    let name = read_element(ctx, buf, dims.next, true).ok()?;
    Some(String::from_utf8_lossy(&buf[name.start..name.end]).into_owned())
}

/// Parses an miMATRIX payload (without its tag); `None` when the name is not wanted.
fn parse_matrix(
    ctx: &Ctx<'_>,
    buf: &[u8],
    wanted: &dyn Fn(&str) -> bool,
) -> Result<Option<RawVar>> {
    if buf.is_empty() {
        return Ok(None);
    }
    let flags = read_element(ctx, buf, 0, true)?;
    if flags.mi_type != MI_UINT32 || flags.end - flags.start != 8 {
        return Err(ctx.corrupt(0, "array flags are not 8 bytes of uint32"));
    }
    let flag_word = ctx.u32_at(buf, flags.start)?;
    let class = (flag_word & 0xff) as u8;
    let complex = flag_word & COMPLEX_FLAG != 0;

    let dims_el = read_element(ctx, buf, flags.next, true)?;
    if dims_el.mi_type != MI_INT32 || (dims_el.end - dims_el.start) % 4 != 0 {
        return Err(ctx.corrupt(flags.next, "dimensions are not int32"));
    }
    let mut dims = Vec::new();
    for at in (dims_el.start..dims_el.end).step_by(4) {
        let d = ctx.u32_at(buf, at)? as i32;
        let d =
            usize::try_from(d).map_err(|_| ctx.corrupt(at, format!("negative dimension {d}")))?;
        dims.push(d);
    }
    if dims.len() < 2 {
        return Err(ctx.corrupt(
            dims_el.start,
            format!("{} dimensions (at least 2)", dims.len()),
        ));
    }

    let name_el = read_element(ctx, buf, dims_el.next, true)?;
    if name_el.mi_type != MI_INT8 && name_el.mi_type != MI_UINT8 {
        return Err(ctx.corrupt(dims_el.next, "array name is not int8 text"));
    }
    let name = String::from_utf8_lossy(&buf[name_el.start..name_el.end]).into_owned();
    if !wanted(&name) {
        return Ok(None);
    }
    let numel = dims
        .iter()
        .try_fold(1usize, |acc, d| acc.checked_mul(*d))
        .ok_or_else(|| ctx.corrupt(dims_el.start, format!("dimensions {dims:?} overflow")))?;
    let data = if (6..=15).contains(&class) {
        let real = read_element(ctx, buf, name_el.next, true)?;
        Some(decode_numeric(
            ctx,
            &buf[real.start..real.end],
            real.mi_type,
            numel,
            class,
            real.start,
            &name,
        )?)
    } else {
        None
    };
    Ok(Some(RawVar {
        name,
        dims,
        data,
        class,
        complex,
    }))
}

fn decode_numeric(
    ctx: &Ctx<'_>,
    bytes: &[u8],
    mi_type: u32,
    numel: usize,
    class: u8,
    at: usize,
    name: &str,
) -> Result<MatData> {
    let width = match mi_type {
        MI_INT8 | MI_UINT8 => 1,
        MI_INT16 | MI_UINT16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
        MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
        other => {
            return Err(ctx.corrupt(
                at,
                format!("`{name}` stores its values as unknown type {other}"),
            ));
        }
    };
    if bytes.len() != numel.saturating_mul(width) {
        return Err(ctx.corrupt(
            at,
            format!(
                "`{name}` holds {} bytes, but {numel} values of {width} bytes need {}",
                bytes.len(),
                numel.saturating_mul(width)
            ),
        ));
    }
    let be = ctx.big_endian;
    if class == MX_SINGLE_CLASS {
        let values: Vec<f32> = if mi_type == MI_SINGLE {
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_be_bytes(be_order(c, be)))
                .collect()
        } else {
            widen_to_f64(mi_type, bytes, be)
                .into_iter()
                .map(|v| v as f32)
                .collect()
        };
        return Ok(MatData::Single(values));
    }
    Ok(MatData::Double(widen_to_f64(mi_type, bytes, be)))
}

/// The bytes of one value in big-endian order.
fn be_order<const N: usize>(chunk: &[u8], big_endian: bool) -> [u8; N] {
    let mut b = [0u8; N];
    // Callers pass chunks of exactly N bytes from `chunks_exact(N)`.
    b.copy_from_slice(&chunk[..N]);
    if !big_endian {
        b.reverse();
    }
    b
}

/// Any numeric storage widened to f64 (exact for every type but 64-bit integers beyond 2^53).
fn widen_to_f64(mi_type: u32, bytes: &[u8], be: bool) -> Vec<f64> {
    match mi_type {
        MI_INT8 => bytes.iter().map(|b| f64::from(*b as i8)).collect(),
        MI_UINT8 => bytes.iter().map(|b| f64::from(*b)).collect(),
        MI_INT16 => bytes
            .chunks_exact(2)
            .map(|c| f64::from(i16::from_be_bytes(be_order(c, be))))
            .collect(),
        MI_UINT16 => bytes
            .chunks_exact(2)
            .map(|c| f64::from(u16::from_be_bytes(be_order(c, be))))
            .collect(),
        MI_INT32 => bytes
            .chunks_exact(4)
            .map(|c| f64::from(i32::from_be_bytes(be_order(c, be))))
            .collect(),
        MI_UINT32 => bytes
            .chunks_exact(4)
            .map(|c| f64::from(u32::from_be_bytes(be_order(c, be))))
            .collect(),
        MI_SINGLE => bytes
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_be_bytes(be_order(c, be))))
            .collect(),
        MI_DOUBLE => bytes
            .chunks_exact(8)
            .map(|c| f64::from_be_bytes(be_order(c, be)))
            .collect(),
        MI_INT64 => bytes
            .chunks_exact(8)
            .map(|c| i64::from_be_bytes(be_order(c, be)) as f64)
            .collect(),
        MI_UINT64 => bytes
            .chunks_exact(8)
            .map(|c| u64::from_be_bytes(be_order(c, be)) as f64)
            .collect(),
        _ => Vec::new(),
    }
}
