//! The vote accumulator: per kept class, the exact number of sampled pixels voting for every cell.

use rayon::prelude::*;

use crate::config::HoughConfig;
use crate::error::{Error, Result};
use crate::field::{CameraIntrinsics, VoteField};
use crate::geometry::{ConeRows, RowCells, cosine_to_cell, window_half_size_px, window_reach};

/// Accumulator rows handled by one parallel task (at most 40 KiB at 640 columns, within L2).
const BAND_ROWS: usize = 16;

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

/// A rectangle of image cells: columns `x0..x0 + width`, rows `y0..y0 + height`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct CellRect {
    pub x0: usize,
    pub y0: usize,
    pub width: usize,
    pub height: usize,
}

/// One class's vote counts on the cells its voters can reach; every other cell has no vote.
#[derive(Debug, Clone)]
pub(crate) struct VoteGrid {
    pub rect: CellRect,
    /// `rect.width · rect.height` counts in raster order of the rectangle.
    pub votes: Vec<u32>,
}

impl VoteGrid {
    /// The count of image cell `(x, y)`; 0 outside the rectangle.
    pub(crate) fn at(&self, x: usize, y: usize) -> u32 {
        let CellRect {
            x0,
            y0,
            width,
            height,
        } = self.rect;
        if x < x0 || y < y0 || x >= x0 + width || y >= y0 + height {
            return 0;
        }
        self.votes[(y - y0) * width + (x - x0)]
    }

    /// The image cell `(x, y)` of grid index `index`.
    pub(crate) fn cell(&self, index: usize) -> (usize, usize) {
        (
            self.rect.x0 + index % self.rect.width,
            self.rect.y0 + index / self.rect.width,
        )
    }

    /// The counts of every image cell, `width · height` in raster order.
    fn to_image(&self, width: usize, height: usize) -> Vec<u32> {
        let mut image = vec![0u32; width * height];
        if self.rect.width > 0 {
            for (row, counts) in self.votes.chunks_exact(self.rect.width).enumerate() {
                let start = (self.rect.y0 + row) * width + self.rect.x0;
                image[start..start + self.rect.width].copy_from_slice(counts);
            }
        }
        image
    }
}

/// A voter prepared for interval voting, with the image cells it may vote for.
#[derive(Debug, Clone, Copy)]
struct IntervalVoter {
    x: i32,
    y: i32,
    u: f32,
    v: f32,
    /// Image rows `rows.0..=rows.1` that can hold cells of the cone ∩ window.
    rows: (i32, i32),
    /// Image columns `cols.0..=cols.1` of the window.
    cols: (i32, i32),
    /// `None`: the cone edges are not known well enough, every window cell takes the exact test.
    cone: Option<ConeRows>,
}

/// The voters that can vote, and the bounding rectangle of the cells they may vote for.
fn interval_voters(
    width: usize,
    height: usize,
    voters: &[Voter],
    inlier_cosine: f32,
) -> (CellRect, Vec<IntervalVoter>) {
    // Sides are at most 2^15, so rows and columns fit i32.
    let (last_col, last_row) = (width as i32 - 1, height as i32 - 1);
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
            let cone = ConeRows::new(voter.u, voter.v, inlier_cosine, reach);
            let (dy_min, dy_max) = cone.map_or((-reach, reach), |c| c.dy_range);
            Some(IntervalVoter {
                x: voter.x,
                y: voter.y,
                u: voter.u,
                v: voter.v,
                rows: ((voter.y + dy_min).max(0), (voter.y + dy_max).min(last_row)),
                cols: ((voter.x - reach).max(0), (voter.x + reach).min(last_col)),
                cone,
            })
        })
        .collect();
    let rect = prepared
        .iter()
        .map(|p| (p.cols.0, p.rows.0, p.cols.1, p.rows.1))
        .reduce(|a, b| (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3)))
        .map_or(CellRect::default(), |(x0, y0, x1, y1)| CellRect {
            // Each voter's rows and columns lie in the image, so the corners are non-negative.
            x0: x0 as usize,
            y0: y0 as usize,
            width: (x1 - x0 + 1) as usize,
            height: (y1 - y0 + 1) as usize,
        });
    (rect, prepared)
}

/// Adds every voter's cells on grid rows `first_row..` of `chunk` (whole rows of `rect.width`),
/// then turns each row's difference array into counts.
fn fill_band(
    voters: &[IntervalVoter],
    rect: CellRect,
    first_row: usize,
    chunk: &mut [u32],
    inlier_cosine: f32,
) {
    let grid_width = rect.width;
    let band_rows = chunk.len() / grid_width;
    // Image rows of the band; sides are at most 2^15, so they fit i32.
    let first_image_row = (rect.y0 + first_row) as i32;
    let last_image_row = first_image_row + band_rows as i32 - 1;
    let x0 = rect.x0 as i32;
    for voter in voters {
        let cy_min = voter.rows.0.max(first_image_row);
        let cy_max = voter.rows.1.min(last_image_row);
        if cy_min > cy_max {
            continue;
        }
        let window = (voter.cols.0 - voter.x, voter.cols.1 - voter.x);
        // Grid column of offset dx is dx + origin ≥ 0, since the window lies in the rectangle.
        let origin = voter.x - x0;
        let band_row = |cy: i32| (cy - first_image_row) as usize * grid_width;
        let Some(cone) = &voter.cone else {
            for cy in cy_min..=cy_max {
                let row = &mut chunk[band_row(cy)..][..grid_width];
                add_exact(row, voter, cy - voter.y, window, origin, inlier_cosine);
            }
            continue;
        };
        // Rows above the apex, the apex row, and rows below it.
        for cy in cy_min..=cy_max.min(voter.y - 1) {
            let dy = cy - voter.y;
            if let Some(cells) = cone.above.row(dy, window) {
                let row = &mut chunk[band_row(cy)..][..grid_width];
                add_cells(row, voter, dy, cells, origin, inlier_cosine);
            }
        }
        if (cy_min..=cy_max).contains(&voter.y)
            && let Some(cells) = cone.apex_row(window)
        {
            let row = &mut chunk[band_row(voter.y)..][..grid_width];
            add_cells(row, voter, 0, cells, origin, inlier_cosine);
        }
        for cy in cy_min.max(voter.y + 1)..=cy_max {
            let dy = cy - voter.y;
            if let Some(cells) = cone.below.row(dy, window) {
                let row = &mut chunk[band_row(cy)..][..grid_width];
                add_cells(row, voter, dy, cells, origin, inlier_cosine);
            }
        }
    }
    for row in chunk.chunks_exact_mut(grid_width) {
        let mut running = 0u32;
        for cell in row {
            // Wrapping arithmetic: the −1 markers cancel, and every final count is a true count.
            running = running.wrapping_add(*cell);
            *cell = running;
        }
    }
}

/// Adds one row's cells of a voter at offset `dy`: the certain run at once, the others by the
/// exact test. Grid column = `dx + origin`.
#[inline(always)]
fn add_cells(
    row: &mut [u32],
    voter: &IntervalVoter,
    dy: i32,
    RowCells { certain, possible }: RowCells,
    origin: i32,
    inlier_cosine: f32,
) {
    if certain.0 <= certain.1 {
        add_run(row, certain.0 + origin, certain.1 + origin);
        if possible.0 < certain.0 {
            add_exact(
                row,
                voter,
                dy,
                (possible.0, certain.0 - 1),
                origin,
                inlier_cosine,
            );
        }
        if certain.1 < possible.1 {
            add_exact(
                row,
                voter,
                dy,
                (certain.1 + 1, possible.1),
                origin,
                inlier_cosine,
            );
        }
    } else {
        add_exact(row, voter, dy, possible, origin, inlier_cosine);
    }
}

/// Adds the cells `dx_min..=dx_max` of a row that pass the original single-precision cone test.
#[inline(never)]
fn add_exact(
    row: &mut [u32],
    voter: &IntervalVoter,
    dy: i32,
    (dx_min, dx_max): (i32, i32),
    origin: i32,
    inlier_cosine: f32,
) {
    for dx in dx_min..=dx_max {
        if cosine_to_cell(voter.u, voter.v, dx, dy) > inlier_cosine {
            add_run(row, dx + origin, dx + origin);
        }
    }
}

/// Marks one vote for columns `first..=last` of a difference-array row.
#[inline]
fn add_run(row: &mut [u32], first: i32, last: i32) {
    // Callers pass columns of the window, which lies inside the row.
    row[first as usize] = row[first as usize].wrapping_add(1);
    if let Some(after) = row.get_mut(last as usize + 1) {
        *after = after.wrapping_sub(1);
    }
}

/// The vote counts of every class, equal to testing every (cell, voter) pair.
///
/// Each class's grid covers only the cells its voters can reach; the work is split into bands of
/// rows of every class, processed in parallel.
pub(crate) fn vote_grids(
    width: usize,
    height: usize,
    classes: &[ClassVoters],
    inlier_cosine: f32,
) -> Vec<VoteGrid> {
    let prepared: Vec<(CellRect, Vec<IntervalVoter>)> = classes
        .par_iter()
        .map(|class| interval_voters(width, height, &class.voters, inlier_cosine))
        .collect();
    let mut grids: Vec<VoteGrid> = prepared
        .iter()
        .map(|(rect, _)| VoteGrid {
            rect: *rect,
            votes: vec![0; rect.width * rect.height],
        })
        .collect();
    let mut bands = Vec::new();
    for (grid, (_, voters)) in grids.iter_mut().zip(&prepared) {
        let rect = grid.rect;
        if rect.width == 0 {
            continue;
        }
        for (band, chunk) in grid.votes.chunks_mut(BAND_ROWS * rect.width).enumerate() {
            bands.push((voters.as_slice(), rect, band * BAND_ROWS, chunk));
        }
    }
    bands
        .into_par_iter()
        .for_each(|(voters, rect, first_row, chunk)| {
            fill_band(voters, rect, first_row, chunk, inlier_cosine);
        });
    grids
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

/// The accumulator of every kept class over the whole image.
fn space_from_voters(
    field: &VoteField<'_>,
    voters: &[ClassVoters],
    cfg: &HoughConfig,
) -> HoughSpace {
    let (width, height) = (field.width(), field.height());
    let grids = vote_grids(width, height, voters, cfg.inlier_cosine);
    let classes = voters
        .iter()
        .zip(&grids)
        .map(|(class, grid)| ClassVotes {
            class_id: class.class_id,
            votes: grid.to_image(width, height),
        })
        .collect();
    HoughSpace {
        width,
        height,
        classes,
    }
}
