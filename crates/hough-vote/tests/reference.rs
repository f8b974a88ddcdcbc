//! A literal, cell-by-cell port of the TF PoseCNN Hough kernel, used as the ground truth.

use hough_vote::{CameraIntrinsics, Detection, HoughConfig, MaximaSelection};

/// Raw inputs of one image, in the crate's planar vertex layout.
pub(crate) struct Input<'a> {
    pub width: usize,
    pub height: usize,
    pub num_classes: usize,
    pub labels: &'a [u8],
    pub vertex: &'a [f32],
    pub extents: &'a [[f32; 3]],
    pub camera: CameraIntrinsics,
    pub cfg: HoughConfig,
}

struct Sample {
    pixel: u32,
    x: i32,
    y: i32,
    u: f32,
    v: f32,
    depth: f32,
}

/// Per-cell output of the kernel: votes, mean depth and full box height/width.
#[derive(Clone, Copy, Default)]
struct CellData {
    votes: u32,
    depth: f32,
    box_h: f32,
    box_w: f32,
}

fn angle_distance(cx: i32, cy: i32, x: i32, y: i32, u: f32, v: f32) -> f32 {
    let dx = (cx - x) as f32;
    let dy = (cy - y) as f32;
    let n1 = (u * u + v * v).sqrt();
    let n2 = (dx * dx + dy * dy).sqrt();
    let dot = u * dx + v * dy;
    dot / (n1 * n2)
}

fn project_box(extent: [f32; 3], camera: &CameraIntrinsics, distance: f32, factor: f32) -> f32 {
    let (xh, yh, zh) = (extent[0] * 0.5, extent[1] * 0.5, extent[2] * 0.5);
    let corners = [
        [xh, yh, zh + distance],
        [-xh, yh, zh + distance],
        [xh, -yh, zh + distance],
        [-xh, -yh, zh + distance],
        [xh, yh, -zh + distance],
        [-xh, yh, -zh + distance],
        [xh, -yh, -zh + distance],
        [-xh, -yh, -zh + distance],
    ];
    let (mut min_x, mut max_x, mut min_y, mut max_y) = (1e8f32, -1e8f32, 1e8f32, -1e8f32);
    for [cx, cy, cz] in corners {
        let x = camera.fx * (cx / cz) + camera.cx;
        let y = camera.fy * (cy / cz) + camera.cy;
        min_x = min_x.min(x);
        min_y = min_y.min(y);
        max_x = max_x.max(x);
        max_y = max_y.max(y);
    }
    let width = max_x - min_x + 1.0;
    let height = max_y - min_y + 1.0;
    width.max(height) * factor
}

fn samples(input: &Input<'_>, class: usize) -> Vec<Sample> {
    let area = input.width * input.height;
    let list: Vec<usize> = (0..area)
        .filter(|&p| input.labels[p] as usize == class)
        .collect();
    list.iter()
        .step_by(input.cfg.skip_pixels)
        .map(|&p| Sample {
            pixel: p as u32,
            x: (p % input.width) as i32,
            y: (p / input.width) as i32,
            u: input.vertex[(3 * class) * area + p],
            v: input.vertex[(3 * class + 1) * area + p],
            depth: input.vertex[(3 * class + 2) * area + p].exp(),
        })
        .collect()
}

fn kept_classes(input: &Input<'_>) -> Vec<usize> {
    (1..input.num_classes)
        .filter(|&c| {
            input.labels.iter().filter(|&&l| l as usize == c).count() > input.cfg.label_threshold
        })
        .collect()
}

/// The kernel's two passes for one cell.
fn cell(
    input: &Input<'_>,
    class: usize,
    samples: &[Sample],
    cx: i32,
    cy: i32,
) -> (CellData, Vec<u32>) {
    let t = input.cfg.inlier_cosine;
    let factor = input.cfg.window_factor;
    let mut data = CellData::default();
    let mut inliers = Vec::new();
    let mut distance = 0f32;
    for s in samples {
        if angle_distance(cx, cy, s.x, s.y, s.u, s.v) > t {
            let threshold = project_box(input.extents[class], &input.camera, s.depth, factor);
            let dx = ((s.x - cx) as f32).abs();
            let dy = ((s.y - cy) as f32).abs();
            if dx < threshold && dy < threshold {
                data.votes += 1;
                distance += s.depth;
                inliers.push(s.pixel);
            }
        }
    }
    if data.votes > 0 {
        distance /= data.votes as f32;
        let (mut bb_w, mut bb_h) = (-1f32, -1f32);
        for s in samples {
            if angle_distance(cx, cy, s.x, s.y, s.u, s.v) > t {
                let threshold = project_box(input.extents[class], &input.camera, distance, factor);
                let dx = ((s.x - cx) as f32).abs();
                let dy = ((s.y - cy) as f32).abs();
                if dx > bb_w && dx < threshold && dy < threshold {
                    bb_w = dx;
                }
                if dy > bb_h && dx < threshold && dy < threshold {
                    bb_h = dy;
                }
            }
        }
        data.depth = distance;
        data.box_h = 2.0 * bb_h;
        data.box_w = 2.0 * bb_w;
    }
    (data, inliers)
}

/// Vote counts of every kept class, cell by cell.
pub(crate) fn accumulate(input: &Input<'_>) -> Vec<(u8, Vec<u32>)> {
    kept_classes(input)
        .into_iter()
        .map(|class| {
            let samples = samples(input, class);
            let mut votes = Vec::with_capacity(input.width * input.height);
            for cy in 0..input.height as i32 {
                for cx in 0..input.width as i32 {
                    votes.push(cell(input, class, &samples, cx, cy).0.votes);
                }
            }
            (class as u8, votes)
        })
        .collect()
}

/// Detections as the kernel and its launcher produce them, with no sub-pixel refinement.
pub(crate) fn detections(input: &Input<'_>) -> Vec<Detection> {
    let (w, h) = (input.width as i32, input.height as i32);
    let mut out = Vec::new();
    for class in kept_classes(input) {
        let samples = samples(input, class);
        let mut data = Vec::new();
        let mut inliers = Vec::new();
        for cy in 0..h {
            for cx in 0..w {
                let (d, i) = cell(input, class, &samples, cx, cy);
                data.push(d);
                inliers.push(i);
            }
        }
        let mut maxima = Vec::new();
        match input.cfg.selection {
            MaximaSelection::GlobalArgmax => {
                let mut best = 0;
                for (i, d) in data.iter().enumerate() {
                    if d.votes > data[best].votes {
                        best = i;
                    }
                }
                if data[best].votes > 0 {
                    maxima.push(best);
                }
            }
            MaximaSelection::LocalMaxima {
                vote_threshold,
                nms_radius_px,
                min_vote_fraction,
            } => {
                let k = nms_radius_px as i32;
                for (i, d) in data.iter().enumerate() {
                    let (cx, cy) = (i as i32 % w, i as i32 / w);
                    if !((d.votes as f32) > vote_threshold && d.box_h > 0.0 && d.box_w > 0.0) {
                        continue;
                    }
                    let mut suppressed = false;
                    for x in cx - k..=cx + k {
                        for y in cy - k..=cy + k {
                            if x >= 0
                                && x < w
                                && y >= 0
                                && y < h
                                && data[(y * w + x) as usize].votes > d.votes
                            {
                                suppressed = true;
                            }
                        }
                    }
                    if (d.votes as f32) / (d.box_h * d.box_w) < min_vote_fraction {
                        suppressed = true;
                    }
                    if !suppressed {
                        maxima.push(i);
                    }
                }
            }
        }
        for i in maxima {
            let d = data[i];
            let (x, y) = ((i as i32 % w) as f32, (i as i32 / w) as f32);
            let rx = (x - input.camera.cx) / input.camera.fx;
            let ry = (y - input.camera.cy) / input.camera.fy;
            let s = input.cfg.roi_scale;
            out.push(Detection {
                class_id: class as u8,
                center_px: [x, y],
                depth_m: d.depth,
                translation_m: [rx * d.depth, ry * d.depth, d.depth],
                bbox_px: [
                    x - d.box_w * (0.5 + s),
                    y - d.box_h * (0.5 + s),
                    x + d.box_w * (0.5 + s),
                    y + d.box_h * (0.5 + s),
                ],
                votes: d.votes,
                inliers: inliers[i].clone(),
            });
        }
    }
    out.truncate(input.cfg.max_detections);
    out
}
