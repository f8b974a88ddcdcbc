//! The guard for `--vgg16` `.pth` files: every claim of the zip and its pickle is checked against
//! the bytes the file holds before candle's reader, which allocates what a file claims, sees it.
//! It lives in the orchestration crate, not in `convposecnn-model`, because it opens and parses a
//! file, and the model knows tensors, never files (`cargo xtask tidy`).
//!
//! candle 0.11's `pickle::read_all` trusts the file. It allocates a `BINUNICODE` string's claimed
//! u32 length before reading it, deep-copies memoised objects on every `BINGET` (so a few bytes
//! can double an object again and again), takes `DICT` for `EMPTY_DICT`, panics on short tensor
//! records (`Vec::remove`) and on offsets or shapes whose byte counts overflow, and allocates
//! `elements × dtype size` from a tensor's claimed shape before reading its storage.
//! [`check_pth`] reads the file the way candle will, with every count checked first:
//!
//! 1. the zip: every entry is Stored and not encrypted (torch.save writes nothing else; a
//!    compressed entry could expand far beyond the file), and its data lies within the file;
//! 2. every `*data.pkl` entry, read bounded by its size, opcode by opcode with pickletools'
//!    table: each length-prefixed argument fits in the bytes that remain, each newline-terminated
//!    one ends within the data, and the objects candle's stack machine would build (copies
//!    included) fit a budget proportional to the pickle's length;
//! 3. the tensor records candle extracts, with candle's rules: each storage entry exists, and
//!    each tensor is contiguous and its offset and shape need no more bytes than its entry holds;
//!    all tensors together need no more bytes than the file holds.
//!
//! Opcodes candle does not know are refused here as candle would refuse them, but naming the file.
//! CRCs are not checked: candle does not check them either, and they bound no allocation.

use crate::error::{Error, Result};
use candle_core::DType;
use std::collections::HashMap;
use std::io::{BufReader, Read, Seek};
use std::path::Path;
use std::rc::Rc;
use zip::{CompressionMethod, ZipArchive};

/// One tensor that candle's `read_all` loads from a file [`check_pth`] accepted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PthTensor {
    /// The state-dict key (`features.0.weight`).
    pub name: String,
    /// The element type its storage class names.
    pub dtype: DType,
    /// The shape.
    pub dims: Vec<usize>,
    /// The strides, in elements.
    pub stride: Vec<usize>,
    /// The offset into the storage, in elements.
    pub offset: usize,
    /// The zip entry holding the storage (`archive/data/0`).
    pub entry: String,
}

impl PthTensor {
    /// Bytes candle reads for this tensor: its elements, after skipping `offset` elements.
    pub fn bytes(&self) -> usize {
        self.dims
            .iter()
            .fold(1usize, |n, &d| n.saturating_mul(d))
            .saturating_mul(self.dtype.size_in_bytes())
    }
}

/// Checks the `.pth` file at `path` as described in the module documentation; returns the
/// tensors candle will load from it.
pub fn check_pth(path: &Path) -> Result<Vec<PthTensor>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    check_pth_reader(path, BufReader::new(file), len)
}

/// [`check_pth`] over the `len` bytes of `reader`, named `path` in errors.
pub fn check_pth_reader<R: Read + Seek>(
    path: &Path,
    reader: R,
    len: u64,
) -> Result<Vec<PthTensor>> {
    let refuse = |reason: String| Error::PthFormat {
        path: path.to_path_buf(),
        reason,
    };
    let mut zip = ZipArchive::new(reader)
        .map_err(|e| refuse(format!("is not a zip archive as torch.save writes ({e})")))?;
    if zip.has_duplicate_names() {
        return Err(refuse(
            "holds two zip entries of one name, which torch.save never writes".into(),
        ));
    }
    // The bytes each entry holds, by index; the pickles, in the order candle reads them.
    let mut sizes: Vec<u64> = Vec::with_capacity(zip.len());
    let mut pickles: Vec<String> = Vec::new();
    for index in 0..zip.len() {
        // The central directory's record: nothing is read, decompressed or decrypted.
        let entry = zip
            .by_index_data(index)
            .map_err(|e| refuse(format!("zip entry {index} cannot be read ({e})")))?;
        let name = entry
            .name()
            .map_err(|e| refuse(format!("zip entry {index} has no readable name ({e})")))?
            .into_owned();
        if entry.compression() != CompressionMethod::Stored || entry.encrypted() {
            return Err(refuse(format!(
                "`{name}` is {}{}; torch.save stores every entry uncompressed, and a \
                 compressed one could expand far beyond the file",
                entry.compression(),
                if entry.encrypted() { ", encrypted" } else { "" }
            )));
        }
        let (size, stored) = (entry.size(), entry.compressed_size());
        let claim = |claim: String, available: String| Error::PthClaim {
            path: path.to_path_buf(),
            entry: name.clone(),
            claim,
            available,
        };
        if size != stored {
            return Err(claim(
                format!("claims {size} bytes"),
                format!("it is Stored in {stored}"),
            ));
        }
        // Its data follows its local header, which starts at `header_start`.
        let start = entry.header_start();
        if start.checked_add(size).is_none_or(|end| end > len) {
            return Err(claim(
                format!("claims {size} bytes after byte {start}"),
                format!("the file holds {len} bytes"),
            ));
        }
        if name.ends_with("data.pkl") {
            pickles.push(name.clone());
        }
        sizes.push(size);
    }
    // Entries may overlap; candle parses every pickle, so together they must fit in the file.
    let pickled: u128 = pickles
        .iter()
        .filter_map(|n| zip.index_for_name(n))
        .filter_map(|index| sizes.get(index))
        .map(|&size| u128::from(size))
        .sum();
    if pickled > u128::from(len) {
        return Err(Error::PthClaim {
            path: path.to_path_buf(),
            entry: pickles[0].clone(),
            claim: format!(
                "and the {} other `*data.pkl` entries claim {pickled} bytes in all",
                pickles.len() - 1
            ),
            available: format!("the file holds {len} bytes (its entries overlap)"),
        });
    }
    let mut located = Located {
        path,
        len,
        zip: &mut zip,
        sizes: &sizes,
        done: HashMap::new(),
    };

    let mut tensors = Vec::new();
    for name in &pickles {
        let (index, size) = located.locate(name)?;
        let entry = located
            .zip
            .by_index_raw(index)
            .map_err(|e| refuse(format!("`{name}` cannot be opened ({e})")))?;
        // `size` is within the file, so the file justifies the buffer.
        let mut data = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
        entry
            .take(size)
            .read_to_end(&mut data)
            .map_err(|e| refuse(format!("`{name}` cannot be read ({e})")))?;
        let top = Machine::new(path, name, &data).run()?;
        // candle names storages `<the pickle's name without .pkl>/<key>`.
        let dir = name.strip_suffix(".pkl").unwrap_or(name);
        let records = Records {
            path,
            entry: name,
            dir,
        };
        for record in records.extract(top)? {
            check_tensor(path, name, &record, &mut located)?;
            tensors.push(record.tensor);
        }
    }
    let total = tensors.iter().fold(0u128, |sum, t| sum + t.bytes() as u128);
    if total > u128::from(len) {
        return Err(Error::PthClaim {
            path: path.to_path_buf(),
            entry: pickles.first().cloned().unwrap_or_default(),
            claim: format!("gives {} tensors {total} bytes in all", tensors.len()),
            available: format!("the file holds {len} bytes"),
        });
    }
    log::debug!(
        "{}: {} tensors checked against the file's {len} bytes",
        path.display(),
        tensors.len()
    );
    Ok(tensors)
}

/// The zip entries candle opens, with their data located in the file.
struct Located<'a, R> {
    path: &'a Path,
    len: u64,
    zip: &'a mut ZipArchive<R>,
    /// The bytes each entry holds, by index.
    sizes: &'a [u64],
    /// Entries whose local header has been read and whose data lies within the file.
    done: HashMap<usize, u64>,
}

impl<R: Read + Seek> Located<'_, R> {
    /// Index and size of the entry `name`, once its data is known to lie within the file; `None`
    /// if the file has no such entry.
    fn find(&mut self, name: &str) -> Result<Option<(usize, u64)>> {
        // The lookup candle's `by_name` makes: the raw name, else the first decoded match.
        let Some(index) = self.zip.index_for_name(name) else {
            return Ok(None);
        };
        if let Some(&size) = self.done.get(&index) {
            return Ok(Some((index, size)));
        }
        let Some(&size) = self.sizes.get(index) else {
            return Ok(None);
        };
        let entry = self.zip.by_index_raw(index).map_err(|e| Error::PthFormat {
            path: self.path.to_path_buf(),
            reason: format!("`{name}` cannot be opened ({e})"),
        })?;
        let start = entry.data_start().unwrap_or(self.len);
        if start.checked_add(size).is_none_or(|end| end > self.len) {
            return Err(Error::PthClaim {
                path: self.path.to_path_buf(),
                entry: name.to_string(),
                claim: format!("claims {size} bytes from byte {start}"),
                available: format!("the file holds {} bytes", self.len),
            });
        }
        self.done.insert(index, size);
        Ok(Some((index, size)))
    }

    /// [`Self::find`] for an entry that is known to exist.
    fn locate(&mut self, name: &str) -> Result<(usize, u64)> {
        self.find(name)?.ok_or_else(|| Error::PthFormat {
            path: self.path.to_path_buf(),
            reason: format!("has no zip entry `{name}`"),
        })
    }
}

/// The bytes a tensor record needs from its storage entry, against what the entry holds.
fn check_tensor<R: Read + Seek>(
    path: &Path,
    pickle: &str,
    record: &Record,
    located: &mut Located<'_, R>,
) -> Result<()> {
    let t = &record.tensor;
    let claim = |claim: String, available: String| Error::PthClaim {
        path: path.to_path_buf(),
        entry: pickle.to_string(),
        claim,
        available,
    };
    let Some((_, have)) = located.find(&t.entry)? else {
        return Err(Error::PthFormat {
            path: path.to_path_buf(),
            reason: format!(
                "`{pickle}` stores tensor `{}` in `{}`, which the file does not hold",
                t.name, t.entry
            ),
        });
    };
    let size = t.dtype.size_in_bytes() as u128;
    let holds = format!("`{}` holds {have} bytes", t.entry);
    if record.numel < 0 || record.numel as u128 * size > u128::from(have) {
        return Err(claim(
            format!(
                "gives storage `{}` of tensor `{}` {} elements of {:?}",
                t.entry, t.name, record.numel, t.dtype
            ),
            holds,
        ));
    }
    // candle multiplies every dimension (in both orders, for its contiguity tests), so the
    // product of the non-zero ones must fit; then no partial product overflows.
    let counted = t
        .dims
        .iter()
        .filter(|&&d| d != 0)
        .try_fold(1usize, |acc, &d| acc.checked_mul(d));
    let need = match (counted, u64::try_from(record.offset)) {
        (Some(nonzero), Ok(offset)) => {
            let elements = if t.dims.contains(&0) { 0 } else { nonzero };
            Ok((u128::from(offset) + elements as u128) * size)
        }
        (None, _) => Err("more elements than candle can count"),
        (_, Err(_)) => Err("a negative offset"),
    };
    if need.is_err() || need.is_ok_and(|n| n > u128::from(have)) {
        return Err(claim(
            format!(
                "gives tensor `{}` the shape {:?} of {:?} from element {} of `{}`, {}",
                t.name,
                t.dims,
                t.dtype,
                record.offset,
                t.entry,
                match need {
                    Ok(n) => format!("{n} bytes"),
                    Err(why) => why.to_string(),
                }
            ),
            holds,
        ));
    }
    if !contiguous(&t.dims, &t.stride, false) && !contiguous(&t.dims, &t.stride, true) {
        return Err(Error::PthFormat {
            path: path.to_path_buf(),
            reason: format!(
                "`{pickle}` gives tensor `{}` the strides {:?} for the shape {:?}, and candle \
                 reads only contiguous tensors",
                t.name, t.stride, t.dims
            ),
        });
    }
    Ok(())
}

/// candle's `Shape::is_contiguous` (C order) or `is_fortran_contiguous` (`fortran`); the caller
/// has checked that the product of the dimensions fits.
fn contiguous(dims: &[usize], stride: &[usize], fortran: bool) -> bool {
    if dims.len() != stride.len() {
        return false;
    }
    let mut acc = 1usize;
    let mut check = |(&s, &d): (&usize, &usize)| {
        let ok = d <= 1 || s == acc;
        acc = acc.saturating_mul(d);
        ok
    };
    if fortran {
        stride.iter().zip(dims).all(&mut check)
    } else {
        stride.iter().zip(dims).rev().all(&mut check)
    }
}

/// Bytes charged per object candle builds: twice its `Object`, for the vector slot or box that
/// holds it and for vectors grown by doubling.
const NODE: u64 = 2 * std::mem::size_of::<candle_core::pickle::Object>() as u64;
/// Objects candle may build for any pickle, in bytes, before the length-proportional share.
const BUDGET_BASE: u64 = 1 << 20;
/// Bytes of objects candle may build per byte of pickle, as charged here: a torch.save state
/// dict is charged about a quarter of this (123 bytes per byte for VGG16's 32 tensors, 73 for
/// the two of `tests/fixtures/seed-state-dict.pth`), as the memo copies each tensor record a few
/// times and shares a few classes and strings.
const BUDGET_PER_BYTE: u64 = 512;

/// A shadow of candle's `pickle::Object`: the same shapes, shared instead of copied, with the
/// bytes a copy costs candle.
#[derive(Debug, Clone)]
enum Obj {
    Class { module: String, name: String },
    Int(i32),
    Long(i64),
    Float,
    Unicode(String),
    Bool,
    None,
    Tuple(Vec<Rc<Node>>),
    List(Vec<Rc<Node>>),
    Mark,
    Dict(Vec<(Rc<Node>, Rc<Node>)>),
    Reduce(Rc<Node>, Rc<Node>),
    Build(Rc<Node>, Rc<Node>),
    PersistentLoad(Rc<Node>),
}

/// An object and the bytes candle allocates for a deep copy of it.
#[derive(Debug, Clone)]
struct Node {
    obj: Obj,
    cost: u64,
}

impl Node {
    fn new(obj: Obj) -> Rc<Self> {
        let heap = match &obj {
            Obj::Class { module, name } => (module.len() + name.len()) as u64,
            Obj::Unicode(s) => s.len() as u64,
            _ => 0,
        };
        let children = match &obj {
            Obj::Tuple(v) | Obj::List(v) => v.iter().fold(0u64, |s, c| s.saturating_add(c.cost)),
            Obj::Dict(v) => v.iter().fold(0u64, |s, (k, x)| {
                s.saturating_add(k.cost).saturating_add(x.cost)
            }),
            Obj::Reduce(a, b) | Obj::Build(a, b) => a.cost.saturating_add(b.cost),
            Obj::PersistentLoad(a) => a.cost,
            _ => 0,
        };
        Rc::new(Self {
            cost: NODE.saturating_add(heap).saturating_add(children),
            obj,
        })
    }

    /// Objects directly inside this one: the slots candle allocates when it builds it.
    fn slots(&self) -> u64 {
        match &self.obj {
            Obj::Tuple(v) | Obj::List(v) => v.len() as u64,
            Obj::Dict(v) => 2 * v.len() as u64,
            Obj::Reduce(..) | Obj::Build(..) => 2,
            Obj::PersistentLoad(_) => 1,
            _ => 0,
        }
    }

    fn is_class(&self, module: &str, name: &str) -> bool {
        matches!(&self.obj, Obj::Class { module: m, name: n } if m == module && n == name)
    }
}

/// How an opcode's argument is laid out (pickletools' argument descriptors).
#[derive(Debug, Clone, Copy)]
enum Arg {
    None,
    /// A fixed number of bytes.
    Fixed(u64),
    /// A u8 length, then that many bytes.
    Len1,
    /// A u32 length, then that many bytes.
    Len4,
    /// An i32 length (negative is invalid), then that many bytes.
    Len4Signed,
    /// A u64 length, then that many bytes.
    Len8,
    /// One newline-terminated line.
    Line,
    /// Two newline-terminated lines.
    Line2,
    /// `FRAME`: a u64 that claims that many bytes follow.
    Frame,
}

/// Name and argument of every opcode of pickle protocols 0 to 5 (Python's `pickletools`).
fn opcode(code: u8) -> Option<(&'static str, Arg)> {
    use Arg::*;
    Some(match code {
        b'(' => ("MARK", None),
        b'.' => ("STOP", None),
        b'0' => ("POP", None),
        b'1' => ("POP_MARK", None),
        b'2' => ("DUP", None),
        b'F' => ("FLOAT", Line),
        b'I' => ("INT", Line),
        b'J' => ("BININT", Fixed(4)),
        b'K' => ("BININT1", Fixed(1)),
        b'L' => ("LONG", Line),
        b'M' => ("BININT2", Fixed(2)),
        b'N' => ("NONE", None),
        b'P' => ("PERSID", Line),
        b'Q' => ("BINPERSID", None),
        b'R' => ("REDUCE", None),
        b'S' => ("STRING", Line),
        b'T' => ("BINSTRING", Len4Signed),
        b'U' => ("SHORT_BINSTRING", Len1),
        b'V' => ("UNICODE", Line),
        b'X' => ("BINUNICODE", Len4),
        b'a' => ("APPEND", None),
        b'b' => ("BUILD", None),
        b'c' => ("GLOBAL", Line2),
        b'd' => ("DICT", None),
        b'}' => ("EMPTY_DICT", None),
        b'e' => ("APPENDS", None),
        b'g' => ("GET", Line),
        b'h' => ("BINGET", Fixed(1)),
        b'i' => ("INST", Line2),
        b'j' => ("LONG_BINGET", Fixed(4)),
        b'l' => ("LIST", None),
        b']' => ("EMPTY_LIST", None),
        b'o' => ("OBJ", None),
        b'p' => ("PUT", Line),
        b'q' => ("BINPUT", Fixed(1)),
        b'r' => ("LONG_BINPUT", Fixed(4)),
        b's' => ("SETITEM", None),
        b't' => ("TUPLE", None),
        b')' => ("EMPTY_TUPLE", None),
        b'u' => ("SETITEMS", None),
        b'G' => ("BINFLOAT", Fixed(8)),
        0x80 => ("PROTO", Fixed(1)),
        0x81 => ("NEWOBJ", None),
        0x82 => ("EXT1", Fixed(1)),
        0x83 => ("EXT2", Fixed(2)),
        0x84 => ("EXT4", Fixed(4)),
        0x85 => ("TUPLE1", None),
        0x86 => ("TUPLE2", None),
        0x87 => ("TUPLE3", None),
        0x88 => ("NEWTRUE", None),
        0x89 => ("NEWFALSE", None),
        0x8a => ("LONG1", Len1),
        0x8b => ("LONG4", Len4Signed),
        b'B' => ("BINBYTES", Len4),
        b'C' => ("SHORT_BINBYTES", Len1),
        0x8c => ("SHORT_BINUNICODE", Len1),
        0x8d => ("BINUNICODE8", Len8),
        0x8e => ("BINBYTES8", Len8),
        0x8f => ("EMPTY_SET", None),
        0x90 => ("ADDITEMS", None),
        0x91 => ("FROZENSET", None),
        0x92 => ("NEWOBJ_EX", None),
        0x93 => ("STACK_GLOBAL", None),
        0x94 => ("MEMOIZE", None),
        0x95 => ("FRAME", Frame),
        0x96 => ("BYTEARRAY8", Len8),
        0x97 => ("NEXT_BUFFER", None),
        0x98 => ("READONLY_BUFFER", None),
        _ => return Option::None,
    })
}

/// What an opcode's argument kind is called in a claim (`a 4294967295-byte string`).
fn arg_noun(name: &str) -> &'static str {
    match name {
        "LONG1" | "LONG4" => "integer",
        n if n.contains("UNICODE") || n.contains("STRING") => "string",
        _ => "byte string",
    }
}

/// candle 0.11.1's `pickle::Stack::read`, replayed over checked arguments.
struct Machine<'a> {
    path: &'a Path,
    entry: &'a str,
    data: &'a [u8],
    pos: usize,
    stack: Vec<Rc<Node>>,
    memo: HashMap<u32, Rc<Node>>,
    /// Bytes candle has allocated for objects so far, copies included.
    built: u64,
    budget: u64,
}

impl<'a> Machine<'a> {
    fn new(path: &'a Path, entry: &'a str, data: &'a [u8]) -> Self {
        Self {
            path,
            entry,
            data,
            pos: 0,
            stack: Vec::new(),
            memo: HashMap::new(),
            built: 0,
            budget: BUDGET_BASE.saturating_add(BUDGET_PER_BYTE.saturating_mul(data.len() as u64)),
        }
    }

    fn claim(&self, claim: String, available: String) -> Error {
        Error::PthClaim {
            path: self.path.to_path_buf(),
            entry: self.entry.to_string(),
            claim,
            available,
        }
    }

    fn refuse(&self, at: usize, name: &str, why: impl std::fmt::Display) -> Error {
        Error::PthFormat {
            path: self.path.to_path_buf(),
            reason: format!("`{}`: {name} at byte {at} {why}", self.entry),
        }
    }

    fn remaining(&self) -> u64 {
        (self.data.len() - self.pos) as u64
    }

    /// The next `n` bytes, which the opcode at `at` claims.
    fn take(&mut self, n: u64, what: impl FnOnce() -> String, at: usize) -> Result<&'a [u8]> {
        if n > self.remaining() {
            return Err(self.claim(
                format!("claims {} at byte {at}", what()),
                format!("{} bytes remain", self.remaining()),
            ));
        }
        let start = self.pos;
        self.pos += n as usize;
        Ok(&self.data[start..self.pos])
    }

    /// A newline-terminated argument, without the newline (and a `\r` before it, as candle).
    fn line(&mut self, name: &str, at: usize) -> Result<&'a [u8]> {
        let rest = &self.data[self.pos..];
        let Some(end) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.claim(
                format!("claims a newline-terminated argument for {name} at byte {at}"),
                format!("the {} bytes that remain hold no newline", rest.len()),
            ));
        };
        self.pos += end + 1;
        let line = &rest[..end];
        Ok(line.strip_suffix(b"\r").unwrap_or(line))
    }

    /// The argument of opcode `name` at `at`, every length checked against what remains.
    fn argument(&mut self, name: &'static str, arg: Arg, at: usize) -> Result<Vec<&'a [u8]>> {
        let fixed = |m: &mut Self, n: u64| m.take(n, || format!("{name}'s {n}-byte argument"), at);
        let counted = |m: &mut Self, n: u64| {
            m.take(n, || format!("a {n}-byte {} ({name})", arg_noun(name)), at)
        };
        Ok(match arg {
            Arg::None => vec![],
            Arg::Fixed(n) => vec![fixed(self, n)?],
            Arg::Len1 => {
                let n = fixed(self, 1)?[0];
                vec![counted(self, u64::from(n))?]
            }
            Arg::Len4 => {
                let n = u32::from_le_bytes(fixed(self, 4)?.try_into().unwrap_or_default());
                vec![counted(self, u64::from(n))?]
            }
            Arg::Len4Signed => {
                let n = i32::from_le_bytes(fixed(self, 4)?.try_into().unwrap_or_default());
                let Ok(n) = u64::try_from(n) else {
                    return Err(self.refuse(at, name, format_args!("claims the length {n}")));
                };
                vec![counted(self, n)?]
            }
            Arg::Len8 => {
                let n = u64::from_le_bytes(fixed(self, 8)?.try_into().unwrap_or_default());
                vec![counted(self, n)?]
            }
            Arg::Frame => {
                let n = u64::from_le_bytes(fixed(self, 8)?.try_into().unwrap_or_default());
                if n > self.remaining() {
                    return Err(self.claim(
                        format!("claims a {n}-byte frame at byte {at}"),
                        format!("{} bytes remain", self.remaining()),
                    ));
                }
                vec![]
            }
            Arg::Line => vec![self.line(name, at)?],
            Arg::Line2 => vec![self.line(name, at)?, self.line(name, at)?],
        })
    }

    /// Charges `bytes` of objects to the budget.
    fn charge(&mut self, bytes: u64, at: usize, name: &str) -> Result<()> {
        self.built = self.built.saturating_add(bytes);
        if self.built > self.budget {
            return Err(self.claim(
                format!(
                    "would make candle's reader build more than {} bytes of objects (copies \
                     through the memo included) by {name} at byte {at}",
                    self.budget
                ),
                format!(
                    "its {} bytes justify {BUDGET_BASE} + {BUDGET_PER_BYTE} per byte",
                    self.data.len()
                ),
            ));
        }
        Ok(())
    }

    /// Pushes a newly built object, charging it and the slots of the objects moved into it.
    fn push_new(&mut self, obj: Obj, at: usize, name: &str) -> Result<()> {
        let node = Node::new(obj);
        self.charge(NODE.saturating_mul(1 + node.slots()), at, name)?;
        if let Obj::Unicode(_) | Obj::Class { .. } = node.obj {
            self.charge(node.cost - NODE, at, name)?;
        }
        self.stack.push(node);
        Ok(())
    }

    fn pop(&mut self, at: usize, name: &str) -> Result<Rc<Node>> {
        self.stack
            .pop()
            .ok_or_else(|| self.refuse(at, name, "pops an empty stack"))
    }

    /// candle's `pop_to_marker`: the objects above the topmost `MARK`, which is removed.
    fn pop_to_mark(&mut self, at: usize, name: &str) -> Result<Vec<Rc<Node>>> {
        let Some(mark) = self.stack.iter().rposition(|n| matches!(n.obj, Obj::Mark)) else {
            return Err(self.refuse(at, name, "finds no MARK on the stack"));
        };
        let objs = self.stack.split_off(mark + 1);
        self.stack.pop();
        Ok(objs)
    }

    /// The topmost object, to be changed in place (copied first if the memo shares it, as
    /// candle's memo holds a copy).
    fn top_mut(&mut self, at: usize, name: &str) -> Result<&mut Node> {
        if self.stack.is_empty() {
            return Err(self.refuse(at, name, "finds an empty stack"));
        }
        let last = self.stack.len() - 1;
        Ok(Rc::make_mut(&mut self.stack[last]))
    }

    /// Runs to `STOP`; returns the object candle's `finalize` pops.
    fn run(mut self) -> Result<Rc<Node>> {
        loop {
            let at = self.pos;
            let Some(&code) = self.data.get(at) else {
                return Err(self.claim(
                    "claims a pickle, which ends with STOP".into(),
                    format!("its {} bytes end without one", self.data.len()),
                ));
            };
            self.pos += 1;
            let Some((name, arg)) = opcode(code) else {
                return Err(Error::PthFormat {
                    path: self.path.to_path_buf(),
                    reason: format!(
                        "`{}`: byte {at} holds 0x{code:02x}, which is no pickle opcode",
                        self.entry
                    ),
                });
            };
            let args = self.argument(name, arg, at)?;
            if self.step(code, name, &args, at)? {
                // candle's `finalize`.
                return self.pop(at, name);
            }
        }
    }

    /// One opcode as candle executes it; true at `STOP`.
    fn step(&mut self, code: u8, name: &'static str, args: &[&'a [u8]], at: usize) -> Result<bool> {
        let arg = |i: usize| args.get(i).copied().unwrap_or_default();
        let le = |b: &[u8]| b.iter().rev().fold(0u64, |v, &x| (v << 8) | u64::from(x));
        match code {
            0x80 => {}
            b'c' => {
                let module = String::from_utf8_lossy(arg(0)).into_owned();
                let class = String::from_utf8_lossy(arg(1)).into_owned();
                self.push_new(
                    Obj::Class {
                        module,
                        name: class,
                    },
                    at,
                    name,
                )?;
            }
            b'K' | b'M' => self.push_new(Obj::Int(le(arg(0)) as i32), at, name)?,
            b'J' => self.push_new(Obj::Int(le(arg(0)) as u32 as i32), at, name)?,
            b'G' => self.push_new(Obj::Float, at, name)?,
            b'X' => {
                let Ok(text) = std::str::from_utf8(arg(0)) else {
                    return Err(self.refuse(at, name, "is not UTF-8, which candle refuses"));
                };
                self.push_new(Obj::Unicode(text.to_string()), at, name)?;
            }
            b'Q' => {
                let id = self.pop(at, name)?;
                self.push_new(Obj::PersistentLoad(id), at, name)?;
            }
            b't' => {
                let objs = self.pop_to_mark(at, name)?;
                self.push_new(Obj::Tuple(objs), at, name)?;
            }
            0x85..=0x87 => {
                let n = usize::from(code - 0x84);
                if self.stack.len() < n {
                    return Err(self.refuse(at, name, "pops an empty stack"));
                }
                let objs = self.stack.split_off(self.stack.len() - n);
                self.push_new(Obj::Tuple(objs), at, name)?;
            }
            0x88 | 0x89 => self.push_new(Obj::Bool, at, name)?,
            b'N' => self.push_new(Obj::None, at, name)?,
            b'a' | b'e' => {
                let objs = if code == b'a' {
                    vec![self.pop(at, name)?]
                } else {
                    self.pop_to_mark(at, name)?
                };
                self.charge(NODE.saturating_mul(objs.len() as u64), at, name)?;
                let this = self.path;
                let entry = self.entry;
                let top = self.top_mut(at, name)?;
                let Obj::List(list) = &mut top.obj else {
                    return Err(refuse_at(this, entry, at, name, "finds no list to extend"));
                };
                top.cost = objs.iter().fold(top.cost, |c, o| c.saturating_add(o.cost));
                list.extend(objs);
            }
            b's' | b'u' => {
                let objs = if code == b's' {
                    let value = self.pop(at, name)?;
                    let key = self.pop(at, name)?;
                    vec![key, value]
                } else {
                    self.pop_to_mark(at, name)?
                };
                self.charge(NODE.saturating_mul(objs.len() as u64), at, name)?;
                let this = self.path;
                let entry = self.entry;
                let top = self.top_mut(at, name)?;
                let Obj::Dict(dict) = &mut top.obj else {
                    return Err(refuse_at(this, entry, at, name, "finds no dict to fill"));
                };
                if objs.len() % 2 != 0 {
                    return Err(refuse_at(
                        this,
                        entry,
                        at,
                        name,
                        "finds an odd number of items",
                    ));
                }
                top.cost = objs.iter().fold(top.cost, |c, o| c.saturating_add(o.cost));
                // candle pairs them from the end.
                let mut objs = objs;
                while let (Some(value), Some(key)) = (objs.pop(), objs.pop()) {
                    dict.push((key, value));
                }
            }
            b'.' => return Ok(true),
            b'b' => {
                let args = self.pop(at, name)?;
                let mut obj = self.pop(at, name)?;
                match (&obj.obj, &args.obj) {
                    (Obj::Dict(_), Obj::Dict(more)) => {
                        // candle appends the items in place.
                        self.charge(NODE.saturating_mul(2 * more.len() as u64), at, name)?;
                        let node = Rc::make_mut(&mut obj);
                        if let Obj::Dict(items) = &mut node.obj {
                            items.extend(more.iter().cloned());
                        }
                        node.cost = node.cost.saturating_add(args.cost - NODE);
                        self.stack.push(obj);
                    }
                    _ => self.push_new(Obj::Build(obj, args), at, name)?,
                }
            }
            b'}' => self.push_new(Obj::Dict(Vec::new()), at, name)?,
            b'd' => {
                return Err(self.refuse(
                    at,
                    name,
                    "would be misread: candle takes DICT for EMPTY_DICT and leaves its items on \
                     the stack",
                ));
            }
            b'(' => self.push_new(Obj::Mark, at, name)?,
            b'R' | 0x81 => {
                let args = self.pop(at, name)?;
                let callable = self.pop(at, name)?;
                let ordered = code == b'R'
                    && (callable.is_class("collections", "OrderedDict")
                        || callable.is_class("collections", "defaultdict"));
                if ordered {
                    self.push_new(Obj::Dict(Vec::new()), at, name)?;
                } else {
                    self.push_new(Obj::Reduce(callable, args), at, name)?;
                }
            }
            b')' => self.push_new(Obj::Tuple(Vec::new()), at, name)?,
            b']' => self.push_new(Obj::List(Vec::new()), at, name)?,
            b'h' | b'j' => {
                let id = le(arg(0)) as u32;
                let Some(obj) = self.memo.get(&id).cloned() else {
                    return Err(self.refuse(at, name, format_args!("gets memo {id}, never put")));
                };
                self.charge(obj.cost, at, name)?;
                self.stack.push(obj);
            }
            b'q' | b'r' => {
                let id = le(arg(0)) as u32;
                let Some(obj) = self.stack.last().cloned() else {
                    return Err(self.refuse(at, name, "finds an empty stack"));
                };
                self.charge(obj.cost, at, name)?;
                self.memo.insert(id, obj);
            }
            0x8a => {
                let bytes = arg(0);
                if bytes.len() > 8 {
                    return Err(self.refuse(
                        at,
                        name,
                        format_args!(
                            "holds a {}-byte integer, which overflows candle's 64-bit decoding",
                            bytes.len()
                        ),
                    ));
                }
                if bytes.len() < 8 && bytes.last().is_some_and(|&b| b & 0x80 != 0) {
                    return Err(self.refuse(
                        at,
                        name,
                        "holds a negative integer, which candle reads as positive",
                    ));
                }
                self.push_new(Obj::Long(le(bytes) as i64), at, name)?;
            }
            _ => {
                return Err(self.refuse(
                    at,
                    name,
                    format_args!(
                        "(0x{code:02x}) is an opcode candle's reader does not know; torch.save \
                         writes protocol 2"
                    ),
                ));
            }
        }
        Ok(false)
    }
}

/// [`Machine::refuse`] while the machine's stack is borrowed.
fn refuse_at(path: &Path, entry: &str, at: usize, name: &str, why: &str) -> Error {
    Error::PthFormat {
        path: path.to_path_buf(),
        reason: format!("`{entry}`: {name} at byte {at} {why}"),
    }
}

/// A tensor record as candle's `into_tensor_info` and `rebuild_args` read it.
struct Record {
    tensor: PthTensor,
    /// The storage offset in elements as the pickle gives it (candle casts it to usize and
    /// multiplies it by the element size).
    offset: i64,
    /// The storage's element count as the pickle gives it.
    numel: i64,
}

/// Tensor records of one pickle, extracted with candle's rules.
struct Records<'a> {
    path: &'a Path,
    entry: &'a str,
    dir: &'a str,
}

impl Records<'_> {
    fn refuse(&self, tensor: &str, why: &str) -> Error {
        Error::PthFormat {
            path: self.path.to_path_buf(),
            reason: format!(
                "`{}` gives tensor `{tensor}` a record candle cannot read: {why}",
                self.entry
            ),
        }
    }

    /// candle's `read_pth_tensor_info` (without a key) on the pickle's object.
    fn extract(&self, top: Rc<Node>) -> Result<Vec<Record>> {
        let obj = match &top.obj {
            Obj::Build(callable, args) => match &callable.obj {
                Obj::Reduce(class, _) if class.is_class("__torch__", "Module") => args.clone(),
                _ => return Ok(Vec::new()),
            },
            _ => top.clone(),
        };
        let Obj::Dict(items) = &obj.obj else {
            return Ok(Vec::new());
        };
        let mut records = Vec::new();
        for (key, value) in items {
            if let Some(record) = self.record(key, value)? {
                records.push(record);
            }
        }
        Ok(records)
    }

    /// candle's `Object::into_tensor_info`: `None` where candle skips the item.
    fn record(&self, key: &Node, value: &Node) -> Result<Option<Record>> {
        let Obj::Unicode(name) = &key.obj else {
            return Ok(None);
        };
        let Obj::Reduce(callable, args) = &value.obj else {
            return Ok(None);
        };
        let (callable, args) = if callable.is_class("torch._tensor", "_rebuild_from_type_v2") {
            let Obj::Tuple(t) = &args.obj else {
                return Err(self.refuse(name, "_rebuild_from_type_v2 takes no tuple"));
            };
            if t.len() < 3 {
                return Err(self.refuse(name, "_rebuild_from_type_v2 takes fewer than 3 arguments"));
            }
            (t[0].clone(), t[2].clone())
        } else if callable.is_class("torch._utils", "_rebuild_parameter") {
            let Obj::Tuple(t) = &args.obj else {
                return Err(self.refuse(name, "_rebuild_parameter takes no tuple"));
            };
            let Some(Obj::Reduce(c, a)) = t.first().map(|n| &n.obj) else {
                return Err(self.refuse(name, "_rebuild_parameter takes no tensor"));
            };
            (c.clone(), a.clone())
        } else {
            (callable.clone(), args.clone())
        };
        if !callable.is_class("torch._utils", "_rebuild_tensor_v2") {
            return Ok(None);
        }
        // rebuild_args: (storage, storage_offset, size, stride, …)
        let Obj::Tuple(t) = &args.obj else {
            return Err(self.refuse(name, "_rebuild_tensor_v2 takes no tuple"));
        };
        if t.len() < 4 {
            return Err(self.refuse(name, "_rebuild_tensor_v2 takes fewer than 4 arguments"));
        }
        let usizes = |n: &Node, what: &str| -> Result<Vec<usize>> {
            let Obj::Tuple(items) = &n.obj else {
                return Err(self.refuse(name, &format!("its {what} is no tuple")));
            };
            items
                .iter()
                .map(|i| match i.obj {
                    Obj::Int(v) if v >= 0 => Ok(v as usize),
                    _ => Err(self.refuse(name, &format!("its {what} holds no non-negative int"))),
                })
                .collect()
        };
        let int_or_long = |n: &Node, what: &str| match n.obj {
            Obj::Int(v) => Ok(i64::from(v)),
            Obj::Long(v) => Ok(v),
            _ => Err(self.refuse(name, &format!("its {what} is no integer"))),
        };
        let stride = usizes(&t[3], "stride")?;
        let dims = usizes(&t[2], "size")?;
        let offset = int_or_long(&t[1], "storage offset")?;
        let Obj::PersistentLoad(storage) = &t[0].obj else {
            return Err(self.refuse(name, "its storage is no persistent id"));
        };
        let Obj::Tuple(s) = &storage.obj else {
            return Err(self.refuse(name, "its storage id is no tuple"));
        };
        if s.len() < 5 {
            return Err(self.refuse(name, "its storage id has fewer than 5 items"));
        }
        let numel = int_or_long(&s[4], "storage size")?;
        let Obj::Unicode(key) = &s[2].obj else {
            return Err(self.refuse(name, "its storage key is no string"));
        };
        let Obj::Class { name: class, .. } = &s[1].obj else {
            return Err(self.refuse(name, "its storage class is no class"));
        };
        let dtype = match class.as_str() {
            "FloatStorage" => DType::F32,
            "DoubleStorage" => DType::F64,
            "HalfStorage" => DType::F16,
            "BFloat16Storage" => DType::BF16,
            "ByteStorage" => DType::U8,
            "LongStorage" => DType::I64,
            // candle skips the tensor, saying so, and reads nothing of it.
            _ => return Ok(None),
        };
        Ok(Some(Record {
            tensor: PthTensor {
                name: name.clone(),
                dtype,
                dims,
                stride,
                offset: usize::try_from(offset).unwrap_or(0),
                entry: format!("{}/{key}", self.dir),
            },
            offset,
            numel,
        }))
    }
}

/// Writers of small `.pth` files laid out as torch.save lays them out, with claims that need not
/// be true, for tests and fuzzing seeds; nothing here needs PyTorch.
pub mod testing {
    /// One tensor record of a state dict: its claims, which the storage need not back.
    #[derive(Debug, Clone)]
    pub struct Record<'a> {
        /// The state-dict key.
        pub name: &'a str,
        /// torch's storage class (`FloatStorage`, `HalfStorage`, …).
        pub class: &'a str,
        /// The storage key, the name of its entry below `<archive>/data/`.
        pub key: &'a str,
        /// The storage's element count.
        pub numel: u64,
        /// The offset into the storage, in elements.
        pub offset: u64,
        /// The shape.
        pub dims: &'a [u64],
        /// The strides, in elements.
        pub stride: &'a [u64],
    }

    /// The `data.pkl` torch.save writes (protocol 2) for an `OrderedDict` of `records`.
    pub fn state_dict_pickle(records: &[Record<'_>]) -> Vec<u8> {
        let mut p = Pickler::default();
        p.out.extend_from_slice(&[0x80, 2]);
        p.global("collections", "OrderedDict");
        p.out.push(b')');
        p.out.push(b'R');
        p.put();
        for batch in records.chunks(1000) {
            p.out.push(b'(');
            for r in batch {
                p.unicode(r.name, false);
                p.global("torch._utils", "_rebuild_tensor_v2");
                p.out.extend_from_slice(b"((");
                p.unicode("storage", true);
                p.global("torch", r.class);
                p.unicode(r.key, false);
                p.unicode("cpu", true);
                p.int(r.numel);
                p.out.push(b't');
                p.put();
                p.out.push(b'Q');
                p.int(r.offset);
                p.tuple(r.dims);
                p.tuple(r.stride);
                p.out.push(0x89);
                p.global("collections", "OrderedDict");
                p.out.push(b')');
                p.out.push(b'R');
                p.put();
                p.out.push(b't');
                p.put();
                p.out.push(b'R');
                p.put();
            }
            p.out.push(b'u');
        }
        p.out.push(b'.');
        p.out
    }

    /// A pickler that memoises as Python's does: every object put, globals and shared strings
    /// fetched again with `BINGET`.
    #[derive(Default)]
    struct Pickler {
        out: Vec<u8>,
        memo: std::collections::HashMap<String, u32>,
        next: u32,
    }

    impl Pickler {
        fn put(&mut self) -> u32 {
            let id = self.next;
            self.next += 1;
            match u8::try_from(id) {
                Ok(small) => self.out.extend_from_slice(&[b'q', small]),
                Err(_) => {
                    self.out.push(b'r');
                    self.out.extend_from_slice(&id.to_le_bytes());
                }
            }
            id
        }

        fn get_or(&mut self, key: String, write: impl FnOnce(&mut Self)) {
            if let Some(&id) = self.memo.get(&key) {
                match u8::try_from(id) {
                    Ok(small) => self.out.extend_from_slice(&[b'h', small]),
                    Err(_) => {
                        self.out.push(b'j');
                        self.out.extend_from_slice(&id.to_le_bytes());
                    }
                }
            } else {
                write(self);
                let id = self.put();
                self.memo.insert(key, id);
            }
        }

        fn global(&mut self, module: &str, name: &str) {
            self.get_or(format!("c{module}\n{name}"), |p| {
                p.out.push(b'c');
                p.out
                    .extend_from_slice(format!("{module}\n{name}\n").as_bytes());
            });
        }

        /// A string; `shared` ones are memoised (the interned `storage` and `cpu`).
        fn unicode(&mut self, s: &str, shared: bool) {
            let write = |p: &mut Self| {
                p.out.push(b'X');
                p.out.extend_from_slice(&(s.len() as u32).to_le_bytes());
                p.out.extend_from_slice(s.as_bytes());
            };
            if shared {
                self.get_or(format!("X{s}"), write);
            } else {
                write(self);
                self.put();
            }
        }

        fn int(&mut self, v: u64) {
            if let Ok(b) = u8::try_from(v) {
                self.out.extend_from_slice(&[b'K', b]);
            } else if let Ok(h) = u16::try_from(v) {
                self.out.push(b'M');
                self.out.extend_from_slice(&h.to_le_bytes());
            } else if v < 1 << 31 {
                self.out.push(b'J');
                self.out.extend_from_slice(&(v as u32).to_le_bytes());
            } else {
                // LONG1: the shortest two's-complement little-endian bytes.
                let mut bytes = v.to_le_bytes().to_vec();
                while bytes.len() > 1
                    && bytes[bytes.len() - 1] == 0
                    && bytes[bytes.len() - 2] < 0x80
                {
                    bytes.pop();
                }
                if bytes[bytes.len() - 1] >= 0x80 {
                    bytes.push(0);
                }
                self.out.extend_from_slice(&[0x8a, bytes.len() as u8]);
                self.out.extend_from_slice(&bytes);
            }
        }

        fn tuple(&mut self, items: &[u64]) {
            if items.is_empty() {
                self.out.push(b')');
                return;
            }
            if items.len() > 3 {
                self.out.push(b'(');
            }
            for &i in items {
                self.int(i);
            }
            self.out.push(match items.len() {
                1 => 0x85,
                2 => 0x86,
                3 => 0x87,
                _ => b't',
            });
            self.put();
        }
    }

    /// A zip of Stored entries, as torch.save writes them (without its 64-byte alignment).
    pub fn stored_zip(entries: &[(&str, &[u8])]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut central = Vec::new();
        for (name, data) in entries {
            let offset = out.len() as u32;
            let crc = crc32(data);
            let fields = |sig: u32, central: bool| {
                let mut h = sig.to_le_bytes().to_vec();
                if central {
                    h.extend_from_slice(&20u16.to_le_bytes()); // made by
                }
                h.extend_from_slice(&20u16.to_le_bytes()); // needed
                h.extend_from_slice(&0u16.to_le_bytes()); // flags
                h.extend_from_slice(&0u16.to_le_bytes()); // Stored
                h.extend_from_slice(&0u32.to_le_bytes()); // time, date
                h.extend_from_slice(&crc.to_le_bytes());
                h.extend_from_slice(&(data.len() as u32).to_le_bytes());
                h.extend_from_slice(&(data.len() as u32).to_le_bytes());
                h.extend_from_slice(&(name.len() as u16).to_le_bytes());
                h.extend_from_slice(&0u16.to_le_bytes()); // extra
                if central {
                    h.extend_from_slice(&[0; 6]); // comment length, disk, internal attributes
                    h.extend_from_slice(&0u32.to_le_bytes()); // external attributes
                    h.extend_from_slice(&offset.to_le_bytes());
                }
                h.extend_from_slice(name.as_bytes());
                h
            };
            out.extend(fields(0x0403_4b50, false));
            out.extend_from_slice(data);
            central.extend(fields(0x0201_4b50, true));
        }
        let start = out.len() as u32;
        out.extend_from_slice(&central);
        out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        out.extend_from_slice(&[0; 4]); // disks
        out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        out.extend_from_slice(&(central.len() as u32).to_le_bytes());
        out.extend_from_slice(&start.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes()); // comment
        out
    }

    /// The zip's CRC-32 (IEEE, reflected).
    fn crc32(data: &[u8]) -> u32 {
        !data.iter().fold(!0u32, |mut crc, &b| {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = (crc >> 1) ^ (0xedb8_8320 & (crc & 1).wrapping_neg());
            }
            crc
        })
    }

    /// A `.pth` file in torch.save's layout (archive `archive`) holding `records`, with the
    /// storages `storages` (key, bytes).
    pub fn pth(archive: &str, records: &[Record<'_>], storages: &[(&str, &[u8])]) -> Vec<u8> {
        let pickle = state_dict_pickle(records);
        let names: Vec<String> = storages
            .iter()
            .map(|(key, _)| format!("{archive}/data/{key}"))
            .collect();
        let mut entries: Vec<(String, &[u8])> = vec![
            (format!("{archive}/data.pkl"), &pickle),
            (format!("{archive}/.format_version"), b"1"),
            (format!("{archive}/.storage_alignment"), b"64"),
            (format!("{archive}/byteorder"), b"little"),
        ];
        entries.extend(names.into_iter().zip(storages.iter().map(|(_, d)| *d)));
        entries.push((format!("{archive}/version"), b"3\n"));
        let refs: Vec<(&str, &[u8])> = entries.iter().map(|(n, d)| (n.as_str(), *d)).collect();
        stored_zip(&refs)
    }

    /// A well-formed `.pth` of contiguous f32 tensors, one storage each (keys `0`, `1`, …).
    pub fn pth_f32(archive: &str, tensors: &[(&str, &[u64], &[f32])]) -> Vec<u8> {
        let keys: Vec<String> = (0..tensors.len()).map(|i| i.to_string()).collect();
        let strides: Vec<Vec<u64>> = tensors
            .iter()
            .map(|(_, dims, _)| {
                let mut stride = vec![1u64; dims.len()];
                for i in (0..dims.len().saturating_sub(1)).rev() {
                    stride[i] = stride[i + 1] * dims[i + 1];
                }
                stride
            })
            .collect();
        let records: Vec<Record<'_>> = tensors
            .iter()
            .zip(&keys)
            .zip(&strides)
            .map(|(((name, dims, data), key), stride)| Record {
                name,
                class: "FloatStorage",
                key,
                numel: data.len() as u64,
                offset: 0,
                dims,
                stride,
            })
            .collect();
        let bytes: Vec<Vec<u8>> = tensors
            .iter()
            .map(|(_, _, data)| data.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let storages: Vec<(&str, &[u8])> = keys
            .iter()
            .zip(&bytes)
            .map(|(k, b)| (k.as_str(), b.as_slice()))
            .collect();
        pth(archive, &records, &storages)
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{Record, pth, pth_f32, state_dict_pickle, stored_zip};
    use super::*;
    use std::io::Cursor;
    use std::path::PathBuf;
    use std::time::{Duration, Instant};

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(name)
    }

    /// The input the fuzzer kept: a BINUNICODE in `data.pkl` claims 796,156,777 bytes of 257.
    fn known_oom_input() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/known/vgg16_pth-oom-binunicode.pth")
    }

    fn check_bytes(bytes: &[u8]) -> Result<Vec<PthTensor>> {
        check_pth_reader(Path::new("w.pth"), Cursor::new(bytes), bytes.len() as u64)
    }

    fn refusal(bytes: &[u8]) -> String {
        match check_bytes(bytes) {
            Ok(t) => panic!("accepted: {t:?}"),
            Err(e) => e.to_string(),
        }
    }

    /// candle's own tensor records for `path`, in the guard's terms, sorted by name.
    fn candle_records(path: &Path) -> Vec<PthTensor> {
        let mut infos: Vec<PthTensor> =
            candle_core::pickle::read_pth_tensor_info(path, false, None)
                .unwrap()
                .into_iter()
                .map(|i| PthTensor {
                    name: i.name,
                    dtype: i.dtype,
                    dims: i.layout.dims().to_vec(),
                    stride: i.layout.stride().to_vec(),
                    offset: i.layout.start_offset() / i.dtype.size_in_bytes(),
                    entry: i.path,
                })
                .collect();
        infos.sort_by(|a, b| a.name.cmp(&b.name));
        infos
    }

    fn sorted(mut t: Vec<PthTensor>) -> Vec<PthTensor> {
        t.sort_by(|a, b| a.name.cmp(&b.name));
        t
    }

    #[test]
    fn the_fuzzers_huge_string_claim_is_refused_at_once_naming_the_file() {
        let path = known_oom_input();
        let started = Instant::now();
        let err = check_pth(&path).unwrap_err().to_string();
        assert!(
            started.elapsed() < Duration::from_secs(1),
            "{:?}",
            started.elapsed()
        );
        assert!(err.contains(&path.display().to_string()), "{err}");
        assert!(
            err.contains(
                "`seed-state-dict/data.pkl` claims a 796156777-byte string (BINUNICODE) at byte \
                 34, but 218 bytes remain"
            ),
            "{err}"
        );
    }

    #[test]
    fn torch_save_files_pass_with_the_records_candle_reads() {
        for (name, count) in [("seed-state-dict.pth", 2), ("seed-f16.pth", 1)] {
            let path = fixture(name);
            let checked = sorted(check_pth(&path).unwrap());
            assert_eq!(checked.len(), count, "{name}");
            assert_eq!(checked, candle_records(&path), "{name}");
            candle_core::pickle::read_all(&path).unwrap();
        }
        let checked = sorted(check_pth(&fixture("seed-state-dict.pth")).unwrap());
        assert_eq!(checked[1].name, "features.0.weight");
        assert_eq!(checked[1].dims, [2, 3]);
        assert_eq!(checked[1].entry, "seed-state-dict/data/0");
    }

    #[test]
    fn the_writer_reproduces_torch_saves_pickle_byte_for_byte() {
        let torch = {
            let file = std::fs::File::open(fixture("seed-state-dict.pth")).unwrap();
            let mut zip = ZipArchive::new(file).unwrap();
            let mut data = Vec::new();
            zip.by_name("seed-state-dict/data.pkl")
                .unwrap()
                .read_to_end(&mut data)
                .unwrap();
            data
        };
        let ours = state_dict_pickle(&[
            Record {
                name: "features.0.weight",
                class: "FloatStorage",
                key: "0",
                numel: 6,
                offset: 0,
                dims: &[2, 3],
                stride: &[3, 1],
            },
            Record {
                name: "features.0.bias",
                class: "FloatStorage",
                key: "1",
                numel: 2,
                offset: 0,
                dims: &[2],
                stride: &[1],
            },
        ]);
        assert_eq!(ours, torch);
    }

    #[test]
    fn a_small_well_formed_file_passes_and_candle_loads_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("small.pth");
        let weight: Vec<f32> = (0..24).map(|i| i as f32).collect();
        let many: Vec<String> = (0..300).map(|i| format!("extra.{i}")).collect();
        let mut tensors: Vec<(&str, &[u64], &[f32])> = vec![
            ("features.0.weight", &[2, 3, 2, 2], &weight),
            ("features.0.bias", &[2], &[0.5, -0.5]),
            ("scalar", &[], &[7.0]),
            ("empty", &[0, 3], &[]),
        ];
        // More than 256 memo entries, so LONG_BINPUT and LONG_BINGET appear.
        tensors.extend(
            many.iter()
                .map(|n| (n.as_str(), &[1u64][..], &[1.0f32][..])),
        );
        std::fs::write(&path, pth_f32("small", &tensors)).unwrap();
        let checked = sorted(check_pth(&path).unwrap());
        assert_eq!(checked.len(), tensors.len());
        assert_eq!(checked, candle_records(&path));
        let loaded: HashMap<String, candle_core::Tensor> = candle_core::pickle::read_all(&path)
            .unwrap()
            .into_iter()
            .collect();
        let w = &loaded["features.0.weight"];
        assert_eq!(w.dims(), [2, 3, 2, 2]);
        assert_eq!(w.flatten_all().unwrap().to_vec1::<f32>().unwrap(), weight);
    }

    #[test]
    fn a_shape_far_larger_than_its_storage_is_refused_before_candle_allocates_it() {
        let record = Record {
            name: "features.0.weight",
            class: "FloatStorage",
            key: "0",
            numel: 6,
            offset: 0,
            dims: &[100_000, 100_000],
            stride: &[100_000, 1],
        };
        let bytes = pth("huge", std::slice::from_ref(&record), &[("0", &[0u8; 24])]);
        let err = refusal(&bytes);
        assert!(
            err.contains(
                "w.pth: `huge/data.pkl` gives tensor `features.0.weight` the shape [100000, \
                 100000] of F32 from element 0 of `huge/data/0`, 40000000000 bytes, but \
                 `huge/data/0` holds 24 bytes"
            ),
            "{err}"
        );
        // An offset beyond the storage, a storage that claims more than its entry, a shape whose
        // element count overflows, and a missing storage.
        for (r, needle) in [
            (
                Record {
                    offset: 7,
                    dims: &[1],
                    stride: &[1],
                    ..record.clone()
                },
                "from element 7 of `huge/data/0`, 32 bytes",
            ),
            (
                Record {
                    numel: 7,
                    dims: &[6],
                    stride: &[1],
                    ..record.clone()
                },
                "gives storage `huge/data/0` of tensor `features.0.weight` 7 elements",
            ),
            (
                Record {
                    dims: &[1 << 30, 1 << 30, 1 << 30, 0],
                    stride: &[0, 0, 0, 1],
                    ..record.clone()
                },
                "the shape [1073741824, 1073741824, 1073741824, 0] of F32 from element 0 of \
                 `huge/data/0`, more elements than candle can count",
            ),
            (
                Record {
                    key: "9",
                    dims: &[1],
                    stride: &[1],
                    ..record.clone()
                },
                "in `huge/data/9`, which the file does not hold",
            ),
            (
                Record {
                    dims: &[2, 3],
                    stride: &[1, 2],
                    ..record.clone()
                },
                "",
            ),
            (
                Record {
                    dims: &[2, 3],
                    stride: &[1, 3],
                    ..record.clone()
                },
                "candle reads only contiguous tensors",
            ),
        ] {
            let bytes = pth("huge", &[r], &[("0", &[0u8; 24])]);
            if needle.is_empty() {
                // Fortran order is contiguous for candle.
                check_bytes(&bytes).unwrap();
            } else {
                let err = refusal(&bytes);
                assert!(err.contains(needle), "{err}");
            }
        }
    }

    #[test]
    fn tensors_sharing_one_storage_may_not_read_more_than_the_file_holds() {
        let names: Vec<String> = (0..64).map(|i| format!("w{i}")).collect();
        let records: Vec<Record<'_>> = names
            .iter()
            .map(|name| Record {
                name,
                class: "ByteStorage",
                key: "0",
                numel: 4096,
                offset: 0,
                dims: &[4096],
                stride: &[1],
            })
            .collect();
        let err = refusal(&pth("shared", &records, &[("0", &[0u8; 4096])]));
        assert!(
            err.contains("gives 64 tensors 262144 bytes in all"),
            "{err}"
        );
    }

    /// A `.pth` whose `data.pkl` is `pickle`.
    fn with_pickle(pickle: &[u8]) -> Vec<u8> {
        stored_zip(&[("a/data.pkl", pickle), ("a/data/0", &[0u8; 8])])
    }

    #[test]
    fn every_length_claim_is_checked_against_the_bytes_that_remain() {
        for (pickle, needle) in [
            (
                &b"\x80\x02X\xff\xff\xff\xff"[..],
                "claims a 4294967295-byte string (BINUNICODE) at byte 2, but 0 bytes remain",
            ),
            (
                b"\x80\x02\x8a\x09",
                "claims a 9-byte integer (LONG1) at byte 2",
            ),
            (
                b"\x80\x02T\xff\xff\xff\x7f",
                "claims a 2147483647-byte string (BINSTRING)",
            ),
            (
                b"\x80\x02T\xff\xff\xff\xff",
                "BINSTRING at byte 2 claims the length -1",
            ),
            (
                b"\x80\x02\x8d\xff\xff\xff\xff\xff\xff\xff\xff",
                "claims a 18446744073709551615-byte string (BINUNICODE8)",
            ),
            (
                b"\x80\x02\x96\x00\x00\x00\x00\x01\x00\x00\x00",
                "claims a 4294967296-byte byte string (BYTEARRAY8)",
            ),
            (
                b"\x80\x04\x95\x00\x00\x00\x00\x01\x00\x00\x00",
                "claims a 4294967296-byte frame at byte 2",
            ),
            (
                b"\x80\x02ctorch\nFloatStorage",
                "claims a newline-terminated argument for GLOBAL at byte 2",
            ),
            (
                b"\x80\x02J\x01\x02",
                "claims BININT's 4-byte argument at byte 2, but 2 bytes remain",
            ),
            (
                b"\x80\x02K\x01",
                "claims a pickle, which ends with STOP, but its 4 bytes end without one",
            ),
            (
                b"\x80\x02\xff",
                "byte 2 holds 0xff, which is no pickle opcode",
            ),
            (
                b"\x80\x04\x8c\x01a.",
                "SHORT_BINUNICODE at byte 2 (0x8c) is an opcode candle's reader does not know",
            ),
            (b"\x80\x02(K\x01K\x02d.", "DICT at byte 7 would be misread"),
            (
                b"\x80\x02\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x00\x01.",
                "holds a 9-byte integer, which overflows",
            ),
            (b"\x80\x02\x8a\x01\xff.", "holds a negative integer"),
            (b"\x80\x02h\x05.", "BINGET at byte 2 gets memo 5, never put"),
            (b"\x80\x02t.", "TUPLE at byte 2 finds no MARK"),
            (
                b"\x80\x02K\x01K\x02a.",
                "APPEND at byte 6 finds no list to extend",
            ),
            (
                b"\x80\x02}K\x01s.",
                "SETITEM at byte 5 finds an empty stack",
            ),
            (b"\x80\x02.", "STOP at byte 2 pops an empty stack"),
            (
                b"\x80\x02X\x01\x00\x00\x00\xff.",
                "BINUNICODE at byte 2 is not UTF-8",
            ),
        ] {
            let err = refusal(&with_pickle(pickle));
            assert!(err.contains(needle), "{pickle:?}: {err}");
            assert!(err.starts_with("reading VGG16 weights w.pth: "), "{err}");
        }
    }

    #[test]
    fn copies_through_the_memo_are_charged_so_a_doubling_pickle_is_refused() {
        // ] q0 then (h0 h0 TUPLE2 q0) 40 times: each round doubles the object candle copies.
        let mut pickle = b"\x80\x02]q\x00".to_vec();
        for _ in 0..40 {
            pickle.extend_from_slice(b"h\x00h\x00\x86q\x00");
        }
        pickle.push(b'.');
        let started = Instant::now();
        let err = refusal(&with_pickle(&pickle));
        assert!(started.elapsed() < Duration::from_secs(1));
        let budget = BUDGET_BASE + BUDGET_PER_BYTE * pickle.len() as u64;
        assert!(
            err.contains(&format!(
                "would make candle's reader build more than {budget} bytes of objects"
            )),
            "{err}"
        );
    }

    #[test]
    fn tensor_records_candle_would_panic_on_are_refused() {
        // _rebuild_tensor_v2 with a 3-tuple: candle's `Vec::remove(3)` panics.
        let pickle =
            b"\x80\x02}X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n(K\x00K\x00K\x00tRs.";
        let err = refusal(&with_pickle(pickle));
        assert!(
            err.contains("gives tensor `w` a record candle cannot read"),
            "{err}"
        );
        assert!(err.contains("fewer than 4 arguments"), "{err}");
        // A negative storage offset: candle's usize cast and multiply overflow.
        let record = Record {
            name: "w",
            class: "FloatStorage",
            key: "0",
            numel: 2,
            offset: 0,
            dims: &[1],
            stride: &[1],
        };
        let mut pickle = state_dict_pickle(&[record]);
        // The offset K\x00 follows BINPERSID `Q`; make it BININT -1.
        let q = pickle.iter().position(|&b| b == b'Q').unwrap();
        pickle.splice(q + 1..q + 3, *b"J\xff\xff\xff\xff");
        let err = refusal(&with_pickle(&pickle));
        assert!(err.contains("a negative offset"), "{err}");
    }

    #[test]
    fn pickle_entries_that_overlap_may_not_claim_more_than_the_file_holds() {
        // One 1000-byte pickle, and two more central-directory records that point at it.
        let mut pickle = b"\x80\x02N".to_vec();
        pickle.resize(999, b'N');
        pickle.push(b'.');
        let mut bytes = stored_zip(&[("a/data.pkl", &pickle)]);
        check_bytes(&bytes).unwrap();
        let eocd = bytes.len() - 22;
        let start = u32::from_le_bytes(bytes[eocd + 16..eocd + 20].try_into().unwrap()) as usize;
        let record = bytes[start..eocd].to_vec();
        let mut central = record.clone();
        for other in [b'b', b'c'] {
            let mut copy = record.clone();
            copy[46] = other;
            central.extend(copy);
        }
        let mut end = bytes[eocd..].to_vec();
        end[8..12].copy_from_slice(&[3, 0, 3, 0]);
        end[12..16].copy_from_slice(&(central.len() as u32).to_le_bytes());
        bytes.truncate(start);
        bytes.extend(central);
        bytes.extend(end);
        let err = refusal(&bytes);
        assert!(
            err.contains(
                "`a/data.pkl` and the 2 other `*data.pkl` entries claim 3000 bytes in all, but \
                 the file holds"
            ),
            "{err}"
        );
    }

    #[test]
    fn compressed_or_oversized_zip_entries_are_refused() {
        let good = pth_f32("z", &[("w", &[2], &[1.0, 2.0])]);
        check_bytes(&good).unwrap();
        // The method field of the first central header (offset 10 from its signature).
        let central = good
            .windows(4)
            .position(|w| w == 0x0201_4b50u32.to_le_bytes())
            .unwrap();
        let mut deflated = good.clone();
        deflated[central + 10] = 8;
        let err = refusal(&deflated);
        assert!(err.contains("`z/data.pkl` is Deflated"), "{err}");
        // Sizes (offsets 20 and 24) beyond the file.
        let mut huge = good.clone();
        huge[central + 20..central + 28].copy_from_slice(&[0xff; 8]);
        let err = refusal(&huge);
        assert!(
            err.contains("`z/data.pkl` claims 4294967295 bytes"),
            "{err}"
        );
        let err = refusal(&[0x9e; 4096]);
        assert!(
            err.contains("is not a zip archive as torch.save writes"),
            "{err}"
        );
    }
}
