//! BOP19 result files: `scene_id,im_id,obj_id,score,R,t,time`, one pose estimate a line.
//!
//! The checks are bop_toolkit's (`inout.load_bop_results` and `check_consistent_timings`, which
//! `scripts/check_results_bop19.py` runs), plus a refusal of repeated rows and of numbers that
//! are not finite. Numbers are parsed with Rust's correctly rounded `str::parse::<f64>`, which
//! gives the same `f64` as Python's `float()`.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::files::{MAX_RESULTS_CSV_BYTES, read_limited};

/// The header line of a BOP19 result file.
pub const BOP19_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";

/// The largest difference between two times of one image that bop_toolkit still takes for one
/// time, in seconds (`check_consistent_timings`).
pub const TIME_TOLERANCE_S: f64 = 0.001;

/// One pose estimate of a BOP19 result file.
#[derive(Debug, Clone, PartialEq)]
pub struct ResultRow {
    /// The scene.
    pub scene_id: u32,
    /// The image in the scene.
    pub im_id: u32,
    /// The object.
    pub obj_id: u32,
    /// The confidence; the BOP matching takes higher scores first.
    pub score: f64,
    /// `R`: the rotation from model to camera coordinates (row-major 9 numbers in the file).
    pub r: Matrix3<f64>,
    /// `t`: the model origin in camera coordinates, in millimetres.
    pub t_mm: Vector3<f64>,
    /// `time`: seconds the method took for the whole image, the same for all its rows;
    /// negative (`-1`) when unknown.
    pub time_s: f64,
    /// The row's 1-based line in its file, for errors found later.
    pub line: usize,
}

/// Reads a BOP19 result CSV, rows in file order.
///
/// The first line is the header [`BOP19_HEADER`]; a file without a header, whose first line is
/// already a row, is read as bop_toolkit reads it. Blank lines are skipped. Each row has 7
/// comma-separated fields: three ids (integers `0..=u32::MAX`), the score, 9 numbers of `R`
/// and 3 of `t` separated by spaces, and the time. Refused, naming the file and the line: any
/// other header or field count, a number that does not parse or is not finite, two times of
/// one image that differ by more than [`TIME_TOLERANCE_S`] (negative times, meaning unknown,
/// are not compared), and a row equal to an earlier one in ids, score, `R` and `t`.
///
/// A file with no rows is returned as an empty list; bop_toolkit's checker refuses it ("Empty
/// results"), which is for the caller to decide.
pub fn read_results_csv(path: &Path) -> Result<Vec<ResultRow>> {
    let bytes = read_limited(path, MAX_RESULTS_CSV_BYTES, "a BOP19 result file")?;
    parse_results_csv(&bytes, path)
}

/// [`read_results_csv`] on bytes already read; `path` names the file in errors.
pub fn parse_results_csv(bytes: &[u8], path: &Path) -> Result<Vec<ResultRow>> {
    let csv_err = |line: usize, reason: String| Error::Csv {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        csv_err(line, "is not UTF-8 text".to_string())
    })?;
    let mut rows = Vec::new();
    // (scene, image) → (first line with a known time, that time).
    let mut times = HashMap::<(u32, u32), (usize, f64)>::new();
    // Ids, score, R and t, bit for bit → the first line that gave them.
    let mut seen = HashMap::<[u64; 16], usize>::new();
    for (index, raw) in text.split('\n').enumerate() {
        let line = index + 1;
        let content = raw.strip_suffix('\r').unwrap_or(raw);
        let content = if line == 1 {
            content.strip_prefix('\u{feff}').unwrap_or(content)
        } else {
            content
        };
        if content.trim().is_empty() {
            continue;
        }
        if line == 1 && !starts_with_integer(content) {
            if content.trim() == BOP19_HEADER {
                continue;
            }
            return Err(csv_err(
                1,
                format!(
                    "the header is `{}`, expected `{BOP19_HEADER}`",
                    crate::json::escape(content.trim())
                ),
            ));
        }
        let row = parse_row(content, line).map_err(|reason| csv_err(line, reason))?;
        if row.time_s >= 0.0 {
            let (first_line, first_time_s) = *times
                .entry((row.scene_id, row.im_id))
                .or_insert((line, row.time_s));
            if (row.time_s - first_time_s).abs() > TIME_TOLERANCE_S {
                return Err(Error::InconsistentTime {
                    path: path.to_path_buf(),
                    line,
                    scene_id: row.scene_id,
                    im_id: row.im_id,
                    time_s: row.time_s,
                    first_line,
                    first_time_s,
                });
            }
        }
        if let Some(&first_line) = seen.get(&estimate_key(&row)) {
            return Err(Error::DuplicateRow {
                path: path.to_path_buf(),
                line,
                first_line,
            });
        }
        seen.insert(estimate_key(&row), line);
        rows.push(row);
    }
    Ok(rows)
}

/// Whether a line starts like a row (its first field is an integer), not like a header.
fn starts_with_integer(content: &str) -> bool {
    let first = content.split(',').next().unwrap_or("").trim();
    !first.is_empty() && first.parse::<u64>().is_ok()
}

/// The values that make two rows the same estimate, bit for bit.
fn estimate_key(row: &ResultRow) -> [u64; 16] {
    let mut key = [0; 16];
    key[0] = u64::from(row.scene_id);
    key[1] = u64::from(row.im_id);
    key[2] = u64::from(row.obj_id);
    key[3] = row.score.to_bits();
    // Row-major, as in the file.
    for (slot, v) in key[4..13].iter_mut().zip(row.r.transpose().iter()) {
        *slot = v.to_bits();
    }
    for (slot, v) in key[13..16].iter_mut().zip(row.t_mm.iter()) {
        *slot = v.to_bits();
    }
    key
}

fn parse_row(content: &str, line: usize) -> std::result::Result<ResultRow, String> {
    let fields: Vec<&str> = content.split(',').collect();
    if fields.len() != 7 {
        return Err(format!(
            "has {} comma-separated fields, expected 7 ({BOP19_HEADER})",
            fields.len()
        ));
    }
    let id = |k: usize, name: &str| {
        let text = fields[k].trim();
        text.parse::<u32>().map_err(|_| {
            format!(
                "{name} `{}` is not an integer 0..={}",
                crate::json::escape(text),
                u32::MAX
            )
        })
    };
    let scene_id = id(0, "scene_id")?;
    let im_id = id(1, "im_id")?;
    let obj_id = id(2, "obj_id")?;
    let score = finite(fields[3].trim(), "score")?;
    let r = numbers::<9>(fields[4], "R")?;
    let t = numbers::<3>(fields[5], "t")?;
    let time_s = finite(fields[6].trim(), "time")?;
    Ok(ResultRow {
        scene_id,
        im_id,
        obj_id,
        score,
        r: Matrix3::from_row_slice(&r),
        t_mm: Vector3::from(t),
        time_s,
        line,
    })
}

fn finite(text: &str, name: &str) -> std::result::Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{name} is {v}, expected a finite number")),
        Err(_) => Err(format!(
            "{name} `{}` is not a number",
            crate::json::escape(text)
        )),
    }
}

/// `N` space-separated finite numbers.
fn numbers<const N: usize>(field: &str, name: &str) -> std::result::Result<[f64; N], String> {
    let parts: Vec<&str> = field.split_whitespace().collect();
    if parts.len() != N {
        return Err(format!(
            "{name} holds {} numbers, expected {N}",
            parts.len()
        ));
    }
    let mut out = [0.0; N];
    for (k, (slot, text)) in out.iter_mut().zip(&parts).enumerate() {
        *slot = finite(text, &format!("{name} value {k}"))?;
    }
    Ok(out)
}

/// Checks rows against a dataset: every object must be in `objects` (the ids of
/// `models_info.json`) and every `(scene_id, im_id)` in `images` (those of the dataset's
/// `scene_gt.json` files or target list). The first row that is not is an error naming
/// `path`, the row's line and the unknown id.
pub fn check_results_against(
    path: &Path,
    rows: &[ResultRow],
    objects: &BTreeSet<u32>,
    images: &BTreeSet<(u32, u32)>,
) -> Result<()> {
    for row in rows {
        let reason = if !objects.contains(&row.obj_id) {
            format!(
                "object {} is not one of the dataset's {} objects",
                row.obj_id,
                objects.len()
            )
        } else if !images.contains(&(row.scene_id, row.im_id)) {
            format!(
                "scene {} image {} is not one of the dataset's {} images",
                row.scene_id,
                row.im_id,
                images.len()
            )
        } else {
            continue;
        };
        return Err(Error::NotInDataset {
            path: path.to_path_buf(),
            line: row.line,
            reason,
        });
    }
    Ok(())
}
