//! Picking maxima from the accumulator and turning each into a detection with depth, box and inliers.

use crate::accumulate::{ClassVoters, Voter, class_voters, space_from_voters, validate_inputs};
use crate::config::{HoughConfig, Selection, SubpixelRefinement};
use crate::error::Result;
use crate::field::{CameraIntrinsics, VoteField};
use crate::geometry::{cosine_to_cell, window_half_size_px, window_reach};
use rayon::prelude::*;

/// One object instance found by voting.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The class voted for (network channel = class id; 0 is background and never detected).
    pub class_id: u8,
    /// The centre `(u, v)` in pixels: the integer accumulator maximum, or its sub-pixel refinement.
    pub center_px: [f32; 2],
    /// Mean of `exp(ln z)` over the inlier pixels, metres.
    pub depth_m: f32,
    /// `z·K⁻¹·[u, v, 1]ᵀ` at the centre, metres, in the camera frame.
    pub translation_m: [f32; 3],
    /// `[x1, y1, x2, y2]` in pixels: the integer centre ± the inliers' full box extent times
    /// `0.5 + roi_scale`. The extent is `2·max|Δ|` over the cone inliers inside the window at the
    /// mean depth; it is −2 along an axis where no inlier lies in that window, as in PoseCNN.
    pub bbox_px: [f32; 4],
    /// Number of sampled pixels that voted for the integer centre.
    pub votes: u32,
    /// Linear indices `v·W + u` of those pixels, in raster order; `votes` entries.
    pub inliers: Vec<u32>,
}

/// What the original layer stores for one candidate cell.
struct CellStatistics {
    votes: u32,
    depth_m: f32,
    /// Full box height and width in pixels (`2·max|Δv|`, `2·max|Δu|`).
    box_size_px: [f32; 2],
    inliers: Vec<u32>,
}

/// The voters on rows `cy − reach ..= cy + reach`; voters are sorted by row (raster order).
fn voters_near_row(voters: &[Voter], cy: i32, reach: i32) -> &[Voter] {
    let first = voters.partition_point(|v| v.y < cy - reach);
    let last = voters.partition_point(|v| v.y <= cy + reach);
    &voters[first..last.max(first)]
}

/// Recomputes the original layer's per-cell data with its two passes; `None` without votes.
///
/// Only voters whose window can reach the cell's row are visited; the others add nothing, and
/// the visited ones keep their order, so the depth sum is the original one.
fn cell_statistics(
    voters: &[Voter],
    cell: (i32, i32),
    extent_m: [f32; 3],
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Option<CellStatistics> {
    let (cx, cy) = cell;
    let max_reach = voters.iter().filter_map(|v| v.reach).max()?;
    let mut inliers = Vec::new();
    let mut depth_sum = 0f32;
    for voter in voters_near_row(voters, cy, max_reach) {
        if voter.votes_for(cx, cy, cfg.inlier_cosine) {
            inliers.push(voter.pixel);
            depth_sum += voter.depth_m;
        }
    }
    if inliers.is_empty() {
        return None;
    }
    // Voter counts are far below 2^24, so the count is exact in f32.
    let depth_m = depth_sum / inliers.len() as f32;
    let half_size = window_half_size_px(extent_m, camera, depth_m, cfg.window_factor);
    let (mut max_dx, mut max_dy) = (-1f32, -1f32);
    let reach_cap = voters
        .iter()
        .map(|v| v.x.max(v.y))
        .max()
        .unwrap_or(0)
        .max(cx)
        .max(cy) as u32
        + 1;
    let Some(mean_reach) = window_reach(half_size, reach_cap) else {
        return Some(CellStatistics {
            votes: inliers.len() as u32,
            depth_m,
            box_size_px: [2.0 * max_dy, 2.0 * max_dx],
            inliers,
        });
    };
    for voter in voters_near_row(voters, cy, mean_reach) {
        if cosine_to_cell(voter.u, voter.v, cx - voter.x, cy - voter.y) > cfg.inlier_cosine {
            let dx = (voter.x - cx).abs() as f32;
            let dy = (voter.y - cy).abs() as f32;
            if dx < half_size && dy < half_size {
                max_dx = max_dx.max(dx);
                max_dy = max_dy.max(dy);
            }
        }
    }
    Some(CellStatistics {
        votes: inliers.len() as u32,
        depth_m,
        box_size_px: [2.0 * max_dy, 2.0 * max_dx],
        inliers,
    })
}

/// The maximum over the square of Chebyshev radius `radius` around every cell, clipped to the image.
fn neighbourhood_maxima(votes: &[u32], width: usize, height: usize, radius: usize) -> Vec<u32> {
    let mut along_rows = vec![0u32; votes.len()];
    for (row, out) in votes
        .chunks_exact(width)
        .zip(along_rows.chunks_exact_mut(width))
    {
        for (x, cell) in out.iter_mut().enumerate() {
            let cols = x.saturating_sub(radius)..=(x + radius).min(width - 1);
            *cell = row[cols].iter().copied().max().unwrap_or(0);
        }
    }
    let mut maxima = vec![0u32; votes.len()];
    for y in 0..height {
        let rows = y.saturating_sub(radius)..=(y + radius).min(height - 1);
        for x in 0..width {
            maxima[y * width + x] = rows
                .clone()
                .map(|r| along_rows[r * width + x])
                .max()
                .unwrap_or(0);
        }
    }
    maxima
}

/// The centroid of the cells within `radius` of `cell`, each weighted by its votes above the
/// neighbourhood's minimum, so that a flat plateau does not pull the centre to the integer maximum.
fn refined_center(
    votes: &[u32],
    width: usize,
    height: usize,
    cell: usize,
    radius: usize,
) -> [f32; 2] {
    let (cx, cy) = (cell % width, cell / width);
    let rows = cy.saturating_sub(radius)..=(cy + radius).min(height - 1);
    let cols = cx.saturating_sub(radius)..=(cx + radius).min(width - 1);
    let floor = rows
        .clone()
        .flat_map(|y| cols.clone().map(move |x| votes[y * width + x]))
        .min()
        .unwrap_or(0);
    let (mut sum, mut sum_u, mut sum_v) = (0f64, 0f64, 0f64);
    for y in rows {
        for x in cols.clone() {
            let weight = f64::from(votes[y * width + x] - floor);
            sum += weight;
            sum_u += weight * x as f64;
            sum_v += weight * y as f64;
        }
    }
    if sum > 0.0 {
        [(sum_u / sum) as f32, (sum_v / sum) as f32]
    } else {
        // A flat neighbourhood has no preferred point; keep the integer maximum.
        [cx as f32, cy as f32]
    }
}

/// Runs the layer and returns its detections, in class order then raster order of the centre.
///
/// Errors on extents that do not have one finite, non-negative row per class, on non-finite or
/// non-positive focal lengths, and on an out-of-range configuration. Classes with too few pixels,
/// or whose best cell has no vote, give no detection.
pub fn try_vote(
    field: &VoteField<'_>,
    extents_m: &[[f32; 3]],
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Result<Vec<Detection>> {
    validate_inputs(field, extents_m, camera, cfg)?;
    let voters = class_voters(field, extents_m, camera, cfg);
    let space = space_from_voters(field, &voters, cfg);
    let (width, height) = (field.width(), field.height());
    let mut detections = Vec::new();
    for (class, counts) in voters.iter().zip(&space.classes) {
        let ClassVoters { class_id, voters } = class;
        let extent_m = extents_m[*class_id as usize];
        let votes = &counts.votes;
        let statistics = |cell: usize| {
            cell_statistics(
                voters,
                ((cell % width) as i32, (cell / width) as i32),
                extent_m,
                camera,
                cfg,
            )
        };
        let mut found: Vec<(usize, CellStatistics)> = Vec::new();
        match cfg.selection {
            Selection::GlobalArgmax => {
                // The first index of the maximum, as thrust::max_element returns.
                let best =
                    votes
                        .iter()
                        .enumerate()
                        .fold(None, |best: Option<(usize, u32)>, (i, &v)| match best {
                            Some((_, b)) if b >= v => best,
                            _ => Some((i, v)),
                        });
                if let Some((cell, count)) = best
                    && count > 0
                    && let Some(stats) = statistics(cell)
                {
                    found.push((cell, stats));
                }
            }
            Selection::LocalMaxima {
                vote_threshold,
                nms_radius_px,
                min_vote_fraction,
            } => {
                let maxima = neighbourhood_maxima(votes, width, height, nms_radius_px);
                // Vote counts are exact in f32, as in the original float accumulator;
                // a cell survives suppression when no neighbour has strictly more votes.
                let candidates: Vec<usize> = (0..votes.len())
                    .filter(|&cell| {
                        votes[cell] as f32 > vote_threshold && votes[cell] >= maxima[cell]
                    })
                    .collect();
                found = candidates
                    .into_par_iter()
                    .filter_map(|cell| {
                        let stats = statistics(cell)?;
                        let [box_h, box_w] = stats.box_size_px;
                        let fraction = votes[cell] as f32 / (box_h * box_w);
                        (box_h > 0.0 && box_w > 0.0 && fraction >= min_vote_fraction)
                            .then_some((cell, stats))
                    })
                    .collect();
            }
        }
        for (cell, stats) in found {
            if detections.len() >= cfg.max_detections {
                return Ok(detections);
            }
            debug_assert_eq!(stats.votes, votes[cell], "interval and exact counts agree");
            detections.push(detection(*class_id, cell, stats, votes, field, camera, cfg));
        }
    }
    Ok(detections)
}

/// Assembles the public record of one maximum.
fn detection(
    class_id: u8,
    cell: usize,
    stats: CellStatistics,
    votes: &[u32],
    field: &VoteField<'_>,
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Detection {
    let (width, height) = (field.width(), field.height());
    let (cx, cy) = ((cell % width) as f32, (cell / width) as f32);
    let center_px = match cfg.subpixel {
        Some(SubpixelRefinement { radius_px }) => {
            refined_center(votes, width, height, cell, radius_px)
        }
        None => [cx, cy],
    };
    let z = stats.depth_m;
    let translation_m = [
        (center_px[0] - camera.cx) / camera.fx * z,
        (center_px[1] - camera.cy) / camera.fy * z,
        z,
    ];
    let [box_h, box_w] = stats.box_size_px;
    let grow = 0.5 + cfg.roi_scale;
    Detection {
        class_id,
        center_px,
        depth_m: z,
        translation_m,
        bbox_px: [
            cx - box_w * grow,
            cy - box_h * grow,
            cx + box_w * grow,
            cy + box_h * grow,
        ],
        votes: stats.votes,
        inliers: stats.inliers,
    }
}

/// Runs the layer like [`try_vote`], returning no detections where `try_vote` returns an error.
pub fn vote(
    field: &VoteField<'_>,
    extents_m: &[[f32; 3]],
    camera: &CameraIntrinsics,
    cfg: &HoughConfig,
) -> Vec<Detection> {
    try_vote(field, extents_m, camera, cfg).unwrap_or_else(|error| {
        log::warn!("Hough voting skipped: {error}");
        Vec::new()
    })
}
