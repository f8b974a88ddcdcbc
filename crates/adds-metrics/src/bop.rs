//! Rows of the BOP19 pose-results CSV (`scene_id,im_id,obj_id,score,R,t,time`); the caller writes the file.

use crate::error::{Error, Result};
use nalgebra::Isometry3;
use std::collections::HashMap;
use std::fmt::Write as _;

/// The header line of a BOP19 results file (bop_toolkit `inout.save_bop_results`).
pub const BOP19_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";

/// Times of one image's rows may differ by at most this much (bop_toolkit
/// `check_consistent_timings` uses 1 ms).
const TIME_TOLERANCE_S: f64 = 1e-3;

/// One pose estimate in BOP19 form.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BopRow {
    /// BOP scene id (YCB-Video video number, e.g. 48).
    pub scene_id: u32,
    /// BOP image id within the scene.
    pub im_id: u32,
    /// BOP object id (YCB-Video class id).
    pub obj_id: u32,
    /// Confidence; higher is matched first.
    pub score: f64,
    /// `cam_R_m2c`, row-major.
    pub r_row_major: [f32; 9],
    /// `cam_t_m2c` in millimetres.
    pub t_mm: [f32; 3],
    /// Wall time for the whole image in seconds, the same for all its rows; −1 if unknown.
    pub time_s: f64,
}

impl BopRow {
    /// A row from a `cam_from_obj` pose in metres; the translation is converted to millimetres.
    pub fn from_pose(
        scene_id: u32,
        im_id: u32,
        obj_id: u32,
        score: f64,
        cam_from_obj: &Isometry3<f32>,
        time_s: f64,
    ) -> Self {
        let r = cam_from_obj.rotation.to_rotation_matrix().into_inner();
        let t = cam_from_obj.translation.vector * 1000.0;
        Self {
            scene_id,
            im_id,
            obj_id,
            score,
            r_row_major: [
                r[(0, 0)],
                r[(0, 1)],
                r[(0, 2)],
                r[(1, 0)],
                r[(1, 1)],
                r[(1, 2)],
                r[(2, 0)],
                r[(2, 1)],
                r[(2, 2)],
            ],
            t_mm: [t.x, t.y, t.z],
            time_s,
        }
    }

    fn is_finite(&self) -> bool {
        self.score.is_finite()
            && self.time_s.is_finite()
            && self.r_row_major.iter().all(|v| v.is_finite())
            && self.t_mm.iter().all(|v| v.is_finite())
    }
}

/// One CSV line without its newline: seven comma-separated fields, R and t space-separated.
///
/// Numbers use Rust's shortest round-trip decimal form, which Python's `float` parses exactly.
pub fn bop19_line(row: &BopRow) -> String {
    let join = |values: &[f32]| {
        values
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "{},{},{},{},{},{},{}",
        row.scene_id,
        row.im_id,
        row.obj_id,
        row.score,
        join(&row.r_row_major),
        join(&row.t_mm),
        row.time_s
    )
}

/// The whole file's text: the header and one line per row, each ending in `\n`.
///
/// # Errors
/// [`Error::NonFiniteBopRow`] for a NaN or infinite value, [`Error::InconsistentImageTime`] when
/// two rows of one image differ in time by more than 1 ms.
pub fn bop19_csv(rows: &[BopRow]) -> Result<String> {
    let mut first_time: HashMap<(u32, u32), f64> = HashMap::new();
    let mut text = String::with_capacity(BOP19_HEADER.len() + 1 + rows.len() * 120);
    text.push_str(BOP19_HEADER);
    text.push('\n');
    for row in rows {
        if !row.is_finite() {
            return Err(Error::NonFiniteBopRow {
                scene_id: row.scene_id,
                im_id: row.im_id,
                obj_id: row.obj_id,
            });
        }
        let first_s = *first_time
            .entry((row.scene_id, row.im_id))
            .or_insert(row.time_s);
        if (first_s - row.time_s).abs() > TIME_TOLERANCE_S {
            return Err(Error::InconsistentImageTime {
                scene_id: row.scene_id,
                im_id: row.im_id,
                first_s,
                other_s: row.time_s,
            });
        }
        // Writing to a String cannot fail.
        let _ = writeln!(text, "{}", bop19_line(row));
    }
    Ok(text)
}
