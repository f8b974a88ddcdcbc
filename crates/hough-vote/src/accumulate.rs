//! The vote accumulator: per kept class, the exact number of sampled pixels voting for every cell.

use rayon::prelude::*;

use crate::config::HoughConfig;
use crate::error::{Error, Result};
use crate::field::{CameraIntrinsics, VoteField};
use crate::geometry::{ConeRows, cosine_to_cell, window_half_size_px, window_reach};

/// Accumulator rows handled by one parallel task (80 KiB at 640 columns, within L2).
const BAND_ROWS: usize = 32;

/// The vote counts of one class over every candidate centre.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClassVotes {
    /// The class voted for.
    pub class_id: u8,
    /// `H·W` vote counts in raster order: `votes[v·W + u]` is the number of sampled pixels whose
    /// cone and window contain cell `(u, v)`.
    pub votes: Vec<u32>,
}

/// The Hough accumulator of one image: one [`ClassVotes`] per class with enough pixels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HoughSpace {
    /// Image width W in pixels.
    pub width: usize,
    /// Image height H in pixels.
    pub height: usize,
    /// The kept classes in ascending id order: ids `1..num_classes` with strictly more than
    /// `label_threshold` pixels.
    pub classes: Vec<ClassVotes>,
}

/// One sampled pixel of a class, with its prediction.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Voter {
    /// Linear pixel index `v·W + u`.
    pub pixel: u32,
    pub x: i32,
    pub y: i32,
    pub u: f32,
    pub v: f32,
    /// `exp(ln z)` of the pixel's prediction.
    pub depth_m: f32,
    /// Largest `|dx|` and `|dy|` inside the window at the pixel's own depth; `None` for an empty window.
    pub reach: Option<i32>,
}

impl Voter {
    /// The original layer's first-pass test: inside the cone and inside the pixel's own window.
    #[inline]
    pub(crate) fn votes_for(&self, cx: i32, cy: i32, inlier_cosine: f32) -> bool {
        let (dx, dy) = (cx - self.x, cy - self.y);
        match self.reach {
            Some(reach) => {
                dx.abs() <= reach
                    && dy.abs() <= reach
                    && cosine_to_cell(self.u, self.v, dx, dy) > inlier_cosine
            }
            None => false,
        }
    }
}

/// The sampled pixels of one kept class.
#[derive(Debug, Clone)]
pub(crate) struct ClassVoters {
    pub class_id: u8,
    pub voters: Vec<Voter>,
}

/// Checks the extents, the camera and the configuration against the field.
pub(crate) fn validate_inputs(
    field: &VoteField<'_>,
    extents_m: &[[f32; 3]],
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Result<()> {
    cfg.validate()?;
    camera.validate()?;
    if extents_m.len() != field.num_classes() {
        return Err(Error::ExtentsLength {
            expected: field.num_classes(),
            actual: extents_m.len(),
        });
    }
    for (class_id, extent) in extents_m.iter().enumerate().skip(1) {
        if !extent.iter().all(|e| e.is_finite() && *e >= 0.0) {
            return Err(Error::InvalidExtent {
                class_id,
                extent_m: *extent,
            });
        }
    }
    Ok(())
}

/// The kept classes and their sampled pixels (PoseCNN's step 1 with raster-ordered lists).
pub(crate) fn class_voters(
    field: &VoteField<'_>,
    extents_m: &[[f32; 3]],
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Vec<ClassVoters> {
    let width = field.width();
    let reach_cap = field.width().max(field.height()) as u32;
    (1..field.num_classes())
        .filter_map(|class| {
            // num_classes ≤ 256, so every class index fits a u8.
            let class_id = class as u8;
            let pixels = field.class_pixels(class_id);
            if pixels.len() <= cfg.label_threshold {
                return None;
            }
            let voters = pixels
                .iter()
                .step_by(cfg.skip_pixels)
                .map(|&pixel| {
                    let [u, v, ln_depth] = field.prediction(class, pixel as usize);
                    let depth_m = ln_depth.exp();
                    let half_size =
                        window_half_size_px(extents_m[class], camera, depth_m, cfg.window_factor);
                    Voter {
                        pixel,
                        x: (pixel as usize % width) as i32,
                        y: (pixel as usize / width) as i32,
                        u,
                        v,
                        depth_m,
                        reach: window_reach(half_size, reach_cap),
                    }
                })
                .collect();
            Some(ClassVoters { class_id, voters })
        })
        .collect()
}

/// A voter prepared for interval voting.
#[derive(Debug, Clone, Copy)]
struct IntervalVoter {
    x: i32,
    y: i32,
    u: f32,
    v: f32,
    reach: i32,
    /// `None`: the cone edges are not known well enough, every window cell takes the exact test.
    rows: Option<ConeRows>,
}

/// The vote counts of one class, equal to testing every (cell, voter) pair.
pub(crate) fn count_votes(
    width: usize,
    height: usize,
    voters: &[Voter],
    inlier_cosine: f32,
) -> Vec<u32> {
    let mut votes = vec![0u32; width * height];
    if votes.is_empty() {
        return votes;
    }
    let prepared: Vec<IntervalVoter> = voters
        .iter()
        .filter_map(|voter| {
            let reach = voter.reach?;
            // A zero direction makes the f32 cosine 0/0, an infinite or NaN squared norm makes it
            // 0 or NaN: such a pixel never votes.
            let squared = voter.u * voter.u + voter.v * voter.v;
            if (voter.u == 0.0 && voter.v == 0.0) || !squared.is_finite() {
                return None;
            }
            Some(IntervalVoter {
                x: voter.x,
                y: voter.y,
                u: voter.u,
                v: voter.v,
                reach,
                rows: ConeRows::new(voter.u, voter.v, inlier_cosine, reach),
            })
        })
        .collect();
    votes
        .par_chunks_mut(BAND_ROWS * width)
        .enumerate()
        .for_each(|(band, chunk)| {
            fill_band(&prepared, band * BAND_ROWS, width, chunk, inlier_cosine);
        });
    votes
}

/// Adds every voter's cells on rows `first_row..` of `chunk` (whole rows of width `width`).
fn fill_band(
    voters: &[IntervalVoter],
    first_row: usize,
    width: usize,
    chunk: &mut [u32],
    inlier_cosine: f32,
) {
    let band_rows = chunk.len() / width;
    // Sides are at most 2^15, so rows and columns fit i32.
    let (first_row, last_row) = (first_row as i32, (first_row + band_rows) as i32 - 1);
    let last_col = width as i32 - 1;
    // The chunk holds a difference array per row until the prefix sums at the end.
    for voter in voters {
        let (dy_min, dy_max) = match &voter.rows {
            Some(rows) => rows.dy_range,
            None => (-voter.reach, voter.reach),
        };
        let cy_min = (voter.y + dy_min).max(first_row);
        let cy_max = (voter.y + dy_max).min(last_row);
        let window = (
            (-voter.reach).max(-voter.x),
            voter.reach.min(last_col - voter.x),
        );
        for cy in cy_min..=cy_max {
            let dy = cy - voter.y;
            let start = (cy - first_row) as usize * width;
            let row = &mut chunk[start..start + width];
            let mut test = |dx_min: i32, dx_max: i32| {
                for dx in dx_min..=dx_max {
                    if cosine_to_cell(voter.u, voter.v, dx, dy) > inlier_cosine {
                        add_run(row, voter.x + dx, voter.x + dx);
                    }
                }
            };
            match &voter.rows {
                Some(rows) => {
                    let Some(cells) = rows.row(dy, window) else {
                        continue;
                    };
                    let (certain_min, certain_max) = cells.certain;
                    if certain_min <= certain_max {
                        test(cells.possible.0, certain_min - 1);
                        test(certain_max + 1, cells.possible.1);
                        add_run(row, voter.x + certain_min, voter.x + certain_max);
                    } else {
                        test(cells.possible.0, cells.possible.1);
                    }
                }
                None => test(window.0, window.1),
            }
        }
    }
    for row in chunk.chunks_exact_mut(width) {
        let mut running = 0u32;
        for cell in row {
            // Wrapping arithmetic: the −1 markers cancel, and every final count is a true count.
            running = running.wrapping_add(*cell);
            *cell = running;
        }
    }
}

/// Marks one vote for columns `first..=last` of a difference-array row.
#[inline]
fn add_run(row: &mut [u32], first: i32, last: i32) {
    // Callers clip to the window, which lies inside the row.
    row[first as usize] = row[first as usize].wrapping_add(1);
    if let Some(after) = row.get_mut(last as usize + 1) {
        *after = after.wrapping_sub(1);
    }
}

/// The accumulator of every kept class.
///
/// Returns an error for mismatched extents, invalid intrinsics or an invalid configuration.
pub fn accumulate(
    field: &VoteField<'_>,
    extents_m: &[[f32; 3]],
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Result<HoughSpace> {
    validate_inputs(field, extents_m, camera, cfg)?;
    let voters = class_voters(field, extents_m, camera, cfg);
    Ok(space_from_voters(field, &voters, cfg))
}

/// Counts the votes of every kept class, classes in parallel.
pub(crate) fn space_from_voters(
    field: &VoteField<'_>,
    voters: &[ClassVoters],
    cfg: &HoughConfig,
) -> HoughSpace {
    let (width, height) = (field.width(), field.height());
    let classes = voters
        .par_iter()
        .map(|class| ClassVotes {
            class_id: class.class_id,
            votes: count_votes(width, height, &class.voters, cfg.inlier_cosine),
        })
        .collect();
    HoughSpace {
        width,
        height,
        classes,
    }
}
