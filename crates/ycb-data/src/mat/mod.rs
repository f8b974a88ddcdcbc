//! MAT v5 files: the `-meta.mat` reader and writer, and generic numeric arrays for result files.
//!
//! The reader is a small bounds-checked parser ([`parse_meta`] takes bytes, so it can be fuzzed).
//! It reads compressed (miCOMPRESSED) and uncompressed variables in either byte order, widens
//! MATLAB's compact integer storage of doubles (`cls_indexes` as uint8, `factor_depth` as uint16)
//! back to f64, and rejects v7.3 (HDF5) files with a clear error.
//! All arrays are column-major, as in MATLAB.

mod reader;
mod writer;

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4};

use frames::files::{read_limited, write_atomic};
use frames::{ClassId, FrameMeta};

use crate::error::{Error, Result};
use crate::meta::{MetaFile, Vertmap};

/// Values of a numeric MAT array, column-major.
#[derive(Clone, Debug, PartialEq)]
pub enum MatData {
    /// MATLAB class double (whatever the storage type in the file).
    Double(Vec<f64>),
    /// MATLAB class single.
    Single(Vec<f32>),
}

impl MatData {
    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            MatData::Double(v) => v.len(),
            MatData::Single(v) => v.len(),
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The values as f64 (exact for single).
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            MatData::Double(v) => v.clone(),
            MatData::Single(v) => v.iter().map(|x| f64::from(*x)).collect(),
        }
    }
}

/// One named numeric MAT variable.
#[derive(Clone, Debug, PartialEq)]
pub struct MatArray {
    /// Variable name.
    pub name: String,
    /// MATLAB dimensions (at least two).
    pub dims: Vec<usize>,
    /// Values, column-major; `data.len()` is the product of `dims`.
    pub data: MatData,
}

/// What [`parse_meta_with`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReadOptions {
    /// Decode `vertmap` (about 3.7 MB per 640×480 frame); when false it is skipped undecompressed.
    pub vertmap: bool,
}

impl ReadOptions {
    /// Every field, `vertmap` included.
    pub fn full() -> Self {
        Self { vertmap: true }
    }

    /// Everything the training targets need: no `vertmap`.
    pub fn for_training() -> Self {
        Self { vertmap: false }
    }
}

/// How [`write_meta_with`] encodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WriteOptions {
    /// zlib-compress each variable (as MATLAB's default `-v7` does).
    pub compress: bool,
}

impl WriteOptions {
    /// Compressed, as the dataset's own files are.
    pub fn compressed() -> Self {
        Self { compress: true }
    }

    /// Uncompressed (faster to write, larger).
    pub fn uncompressed() -> Self {
        Self { compress: false }
    }
}

/// The longest `-meta.mat` read, and the most its variables may decompress to, all together.
///
/// YCB-Video's meta files are about 2 KB without `vertmap` and under 2 MB with it, and
/// decompressed under 4 MB (a 640×480 float32 `vertmap` is 3.7 MB); even an uncompressed
/// full-HD float32 `vertmap` is 25 MB, so 64 MiB is reached only by the wrong file. A compressed
/// file may hold no more than the same file stored uncompressed, so one limit serves both: a
/// zip bomb of a few dozen KB stops at 64 MiB inflated.
pub const MAX_META_FILE_BYTES: u64 = 64 << 20;

/// The longest MAT file read by [`read_arrays`], and the most its variables may decompress to,
/// all together: a result file may hold many frames, so 1 GiB.
pub const MAX_ARRAYS_FILE_BYTES: u64 = 1 << 30;

/// The kind of file named in the errors of [`read_meta`] and [`parse_meta`].
const META_FILE: &str = "a meta file";
/// The kind of file named in the errors of [`read_arrays`] and [`parse_arrays`].
const MAT_FILE: &str = "a MAT file";

/// Reads a `-meta.mat` file with every field.
pub fn read_meta(path: &Path) -> Result<MetaFile> {
    read_meta_with(path, &ReadOptions::full())
}

/// Reads a `-meta.mat` file with the given options.
pub fn read_meta_with(path: &Path, options: &ReadOptions) -> Result<MetaFile> {
    parse_meta_with(
        &read_limited(path, MAX_META_FILE_BYTES, META_FILE)?,
        path,
        options,
    )
}

/// Parses the bytes of a `-meta.mat` file; `path` only names the file in errors.
pub fn parse_meta(bytes: &[u8], path: &Path) -> Result<MetaFile> {
    parse_meta_with(bytes, path, &ReadOptions::full())
}

const META_FIELDS: [&str; 7] = [
    "cls_indexes",
    "poses",
    "center",
    "factor_depth",
    "intrinsic_matrix",
    "rotation_translation_matrix",
    "vertmap",
];

/// Parses the bytes of a `-meta.mat` file with the given options; `path` only names the file in errors.
pub fn parse_meta_with(bytes: &[u8], path: &Path, options: &ReadOptions) -> Result<MetaFile> {
    let wanted = |name: &str| META_FIELDS.contains(&name) && (options.vertmap || name != "vertmap");
    let limit = reader::InflateLimit {
        bytes: MAX_META_FILE_BYTES,
        what: META_FILE,
    };
    let vars = reader::parse_variables(bytes, path, &wanted, limit)?;
    let fields = Fields { path, vars: &vars };

    let cls = fields.required("cls_indexes")?;
    let n = cls.values.len();
    if n > 0 && !(cls.dims.len() == 2 && (cls.dims[0] == 1 || cls.dims[1] == 1)) {
        return Err(fields.shape(&cls, format!("N×1 (N = {n})")));
    }
    let cls_indexes = cls
        .values
        .iter()
        .map(|v| {
            (v.fract() == 0.0 && *v >= 1.0 && *v <= 21.0)
                .then_some(ClassId(*v as u8))
                .ok_or_else(|| {
                    fields.value("cls_indexes", format!("value {v} is not a class id 1..=21"))
                })
        })
        .collect::<Result<Vec<_>>>()?;

    let poses_field = fields.required("poses")?;
    let poses_ok = match poses_field.dims.as_slice() {
        _ if n == 0 => poses_field.values.is_empty(),
        [3, 4] => n == 1,
        [3, 4, k] => *k == n,
        _ => false,
    };
    if !poses_ok {
        return Err(fields.shape(
            &poses_field,
            format!("3×4×{n} (3×4 when N = 1), N from cls_indexes"),
        ));
    }
    fields.finite(&poses_field)?;
    let poses = poses_field
        .values
        .chunks_exact(12)
        .map(Matrix3x4::from_column_slice)
        .collect();

    let center_field = fields.required("center")?;
    let center_ok = match center_field.dims.as_slice() {
        _ if n == 0 => center_field.values.is_empty(),
        [rows, 2] => *rows == n,
        _ => false,
    };
    if !center_ok {
        return Err(fields.shape(&center_field, format!("{n}×2")));
    }
    fields.finite(&center_field)?;
    let center = (0..n)
        .map(|k| [center_field.values[k], center_field.values[n + k]])
        .collect();

    let factor = fields.required("factor_depth")?;
    if factor.values.len() != 1 {
        return Err(fields.shape(&factor, "1×1".to_string()));
    }
    let factor_depth = factor.values[0];
    if !(factor_depth.is_finite() && factor_depth > 0.0) {
        return Err(fields.value(
            "factor_depth",
            format!("{factor_depth} is not a positive number"),
        ));
    }

    let k = fields.required("intrinsic_matrix")?;
    if k.dims != [3, 3] {
        return Err(fields.shape(&k, "3×3".to_string()));
    }
    fields.finite(&k)?;
    let intrinsic_matrix = Matrix3::from_column_slice(&k.values);

    let rotation_translation_matrix = match fields.optional("rotation_translation_matrix")? {
        Some(rt) if rt.dims == [3, 4] => Some(Matrix3x4::from_column_slice(&rt.values)),
        Some(rt) => return Err(fields.shape(&rt, "3×4".to_string())),
        None => None,
    };

    let vertmap = if options.vertmap {
        fields.vertmap()?
    } else {
        None
    };

    Ok(MetaFile {
        frame: FrameMeta {
            cls_indexes,
            poses,
            center,
            intrinsic_matrix,
        },
        factor_depth,
        rotation_translation_matrix,
        vertmap,
    })
}

/// A real-valued field widened to f64.
struct Field {
    name: String,
    dims: Vec<usize>,
    values: Vec<f64>,
}

/// Looks fields up by name and reports errors against the file.
struct Fields<'a> {
    path: &'a Path,
    vars: &'a [reader::RawVar],
}

impl Fields<'_> {
    fn raw(&self, name: &str) -> Result<Option<&reader::RawVar>> {
        let Some(var) = self.vars.iter().find(|v| v.name == name) else {
            return Ok(None);
        };
        if var.data.is_none() {
            return Err(self.value(name, format!("MATLAB class {} is not numeric", var.class)));
        }
        if var.complex {
            return Err(self.value(name, "complex values are not allowed".to_string()));
        }
        Ok(Some(var))
    }

    fn optional(&self, name: &str) -> Result<Option<Field>> {
        Ok(self.raw(name)?.map(|var| Field {
            name: name.to_string(),
            dims: var.dims.clone(),
            values: var.data.as_ref().map(MatData::to_f64).unwrap_or_default(),
        }))
    }

    fn required(&self, name: &str) -> Result<Field> {
        self.optional(name)?.ok_or_else(|| Error::MissingField {
            path: self.path.to_path_buf(),
            field: name.to_string(),
        })
    }

    fn vertmap(&self) -> Result<Option<Vertmap>> {
        let Some(var) = self.raw("vertmap")? else {
            return Ok(None);
        };
        let [height, width, 3] = var.dims.as_slice() else {
            return Err(Error::FieldShape {
                path: self.path.to_path_buf(),
                field: "vertmap".to_string(),
                found: var.dims.clone(),
                expected: "H×W×3".to_string(),
            });
        };
        let (height, width) = (*height, *width);
        let plane = height * width;
        let column_major: Vec<f32> = match &var.data {
            Some(MatData::Single(v)) => v.clone(),
            Some(MatData::Double(v)) => v.iter().map(|x| *x as f32).collect(),
            None => Vec::new(),
        };
        // The parser checked that the value count is the product of the dimensions.
        let mut data = vec![0f32; plane * 3];
        for axis in 0..3 {
            let src = &column_major[axis * plane..(axis + 1) * plane];
            for u in 0..width {
                let col = &src[u * height..(u + 1) * height];
                for (v, value) in col.iter().enumerate() {
                    data[(v * width + u) * 3 + axis] = *value;
                }
            }
        }
        Ok(Some(Vertmap {
            width,
            height,
            data,
        }))
    }

    /// Refuses a field holding NaN or an infinity, naming the first such value and its index.
    ///
    /// A non-finite pose, centre or camera matrix would not fail later: it turns into poses that
    /// score as misses and losses that diverge, far from the file that caused them.
    fn finite(&self, field: &Field) -> Result<()> {
        let Some(i) = field.values.iter().position(|v| !v.is_finite()) else {
            return Ok(());
        };
        Err(self.value(
            &field.name,
            format!(
                "value {} at {:?} is not finite",
                field.values[i],
                index_from_linear(i, &field.dims)
            ),
        ))
    }

    fn shape(&self, field: &Field, expected: String) -> Error {
        Error::FieldShape {
            path: self.path.to_path_buf(),
            field: field.name.clone(),
            found: field.dims.clone(),
            expected,
        }
    }

    fn value(&self, field: &str, reason: String) -> Error {
        Error::FieldValue {
            path: self.path.to_path_buf(),
            field: field.to_string(),
            reason,
        }
    }
}

/// The 0-based MATLAB subscripts of the column-major linear index `i` in an array of `dims`.
fn index_from_linear(mut i: usize, dims: &[usize]) -> Vec<usize> {
    dims.iter()
        .map(|d| {
            let d = (*d).max(1);
            let sub = i % d;
            i /= d;
            sub
        })
        .collect()
}

/// The variables of a meta file, in the layout of the dataset's own files.
pub fn meta_arrays(file: &MetaFile) -> Result<Vec<MatArray>> {
    let meta = &file.frame;
    let n = meta.cls_indexes.len();
    if meta.poses.len() != n || meta.center.len() != n {
        return Err(Error::FieldShape {
            path: Default::default(),
            field: "poses/center".to_string(),
            found: vec![meta.poses.len(), meta.center.len()],
            expected: format!("{n} poses and {n} centres, one per entry of cls_indexes"),
        });
    }
    let double = |name: &str, dims: Vec<usize>, values: Vec<f64>| MatArray {
        name: name.to_string(),
        dims,
        data: MatData::Double(values),
    };
    let mut arrays = vec![
        double(
            "cls_indexes",
            vec![n, 1],
            meta.cls_indexes.iter().map(|c| f64::from(c.0)).collect(),
        ),
        double("factor_depth", vec![1, 1], vec![file.factor_depth]),
        double(
            "intrinsic_matrix",
            vec![3, 3],
            meta.intrinsic_matrix.as_slice().to_vec(),
        ),
    ];
    if let Some(rt) = &file.rotation_translation_matrix {
        arrays.push(double(
            "rotation_translation_matrix",
            vec![3, 4],
            rt.as_slice().to_vec(),
        ));
    }
    // MATLAB drops a trailing singleton dimension, so one pose is stored as 3×4.
    let pose_dims = if n == 1 { vec![3, 4] } else { vec![3, 4, n] };
    arrays.push(double(
        "poses",
        pose_dims,
        meta.poses
            .iter()
            .flat_map(|p| p.as_slice().to_vec())
            .collect(),
    ));
    let center_cm = (0..2)
        .flat_map(|axis| meta.center.iter().map(move |c| c[axis]))
        .collect();
    arrays.push(double("center", vec![n, 2], center_cm));
    if let Some(vm) = &file.vertmap {
        let plane = vm.width * vm.height;
        if vm.data.len() != plane * 3 {
            return Err(Error::FieldShape {
                path: Default::default(),
                field: "vertmap".to_string(),
                found: vec![vm.data.len()],
                expected: format!("{} values for {}×{}×3", plane * 3, vm.height, vm.width),
            });
        }
        let mut cm = vec![0f32; plane * 3];
        for v in 0..vm.height {
            for u in 0..vm.width {
                for axis in 0..3 {
                    cm[axis * plane + u * vm.height + v] = vm.data[(v * vm.width + u) * 3 + axis];
                }
            }
        }
        arrays.push(MatArray {
            name: "vertmap".to_string(),
            dims: vec![vm.height, vm.width, 3],
            data: MatData::Single(cm),
        });
    }
    Ok(arrays)
}

/// Encodes a meta as MAT v5 bytes.
pub fn encode_meta(meta: &MetaFile, options: &WriteOptions) -> Result<Vec<u8>> {
    encode_arrays(&meta_arrays(meta)?, options)
}

/// Writes a `-meta.mat` file, compressed, atomically (temporary file, then rename).
pub fn write_meta(path: &Path, meta: &MetaFile) -> Result<()> {
    write_meta_with(path, meta, &WriteOptions::compressed())
}

/// Writes a `-meta.mat` file with the given options, atomically.
pub fn write_meta_with(path: &Path, meta: &MetaFile, options: &WriteOptions) -> Result<()> {
    let bytes = encode_meta(meta, options).map_err(|e| with_path(e, path))?;
    Ok(write_atomic(path, &bytes)?)
}

fn with_path(error: Error, path: &Path) -> Error {
    match error {
        Error::FieldShape {
            field,
            found,
            expected,
            ..
        } => Error::FieldShape {
            path: path.to_path_buf(),
            field,
            found,
            expected,
        },
        other => other,
    }
}

/// Encodes numeric arrays as MAT v5 bytes; each array's value count must match its dimensions.
pub fn encode_arrays(arrays: &[MatArray], options: &WriteOptions) -> Result<Vec<u8>> {
    let mut out = writer::header();
    for array in arrays {
        let numel: usize = array.dims.iter().product();
        if array.dims.len() < 2 || numel != array.data.len() || array.name.is_empty() {
            return Err(Error::FieldShape {
                path: Default::default(),
                field: array.name.clone(),
                found: array.dims.clone(),
                expected: format!(
                    "at least two dimensions whose product is {}, and a name",
                    array.data.len()
                ),
            });
        }
        let element =
            writer::encode_array(array, options.compress).map_err(|e| Error::io("<memory>", e))?;
        out.extend_from_slice(&element);
    }
    Ok(out)
}

/// Writes numeric arrays to a MAT v5 file atomically (for result files).
pub fn write_arrays(path: &Path, arrays: &[MatArray], options: &WriteOptions) -> Result<()> {
    let bytes = encode_arrays(arrays, options).map_err(|e| with_path(e, path))?;
    Ok(write_atomic(path, &bytes)?)
}

/// Parses every numeric variable of MAT v5 bytes; other classes (struct, cell, char) are skipped.
pub fn parse_arrays(bytes: &[u8], path: &Path) -> Result<Vec<MatArray>> {
    let limit = reader::InflateLimit {
        bytes: MAX_ARRAYS_FILE_BYTES,
        what: MAT_FILE,
    };
    let vars = reader::parse_variables(bytes, path, &|_| true, limit)?;
    Ok(vars
        .into_iter()
        .filter(|v| !v.complex)
        .filter_map(|v| {
            v.data.map(|data| MatArray {
                name: v.name,
                dims: v.dims,
                data,
            })
        })
        .collect())
}

/// Reads every numeric variable of a MAT v5 file.
pub fn read_arrays(path: &Path) -> Result<Vec<MatArray>> {
    parse_arrays(&read_limited(path, MAX_ARRAYS_FILE_BYTES, MAT_FILE)?, path)
}
