//! Integer downsampling of a whole frame, with intrinsics, centres and boxes scaled to match.
//!
//! Output pixel (u', v') covers input pixels u'·f .. u'·f + f − 1. With pixel centres at integer
//! coordinates this maps a coordinate x to x' = (x + 0.5)/f − 0.5, which is applied to the
//! principal point, the object centres and the boxes; focal lengths are divided by f.

use image::RgbImage;

use crate::error::{Error, Result};
use crate::frame::{BoxAnnotation, Frame};

/// A coordinate in the downsampled image.
fn scale_coordinate(x: f64, factor: f64) -> f64 {
    (x + 0.5) / factor - 0.5
}

/// Downsamples a frame by an integer factor: colour by the block mean (box filter); label,
/// instance map, depth and alpha by the block's centre sample (nearest, so no class or depth is invented).
/// A trailing partial block is dropped. `factor` 1 returns a copy.
pub fn downsample_frame(frame: &Frame, factor: u32) -> Result<Frame> {
    if factor == 0 || factor > frame.width || factor > frame.height {
        return Err(Error::Config {
            reason: format!(
                "downsampling factor {factor} for a {}x{} frame",
                frame.width, frame.height
            ),
        });
    }
    if factor == 1 {
        return Ok(frame.clone());
    }
    let f = factor as usize;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (nw, nh) = (w / f, h / f);
    let centre = f / 2;
    let nearest = |src: &[u8]| -> Vec<u8> {
        (0..nh)
            .flat_map(|v| (0..nw).map(move |u| (v * f + centre) * w + u * f + centre))
            .map(|i| src[i])
            .collect()
    };
    let label = nearest(&frame.label);
    let alpha = frame.alpha.as_deref().map(nearest);
    let instance = frame.instance.as_deref().map(nearest);
    let depth_m = (0..nh)
        .flat_map(|v| (0..nw).map(move |u| (v * f + centre) * w + u * f + centre))
        .map(|i| frame.depth_m[i])
        .collect();

    let src = frame.color.as_raw();
    let mut rgb = vec![0u8; nw * nh * 3];
    let area = (f * f) as u32;
    for v in 0..nh {
        for u in 0..nw {
            let mut sum = [0u32; 3];
            for dv in 0..f {
                let row = ((v * f + dv) * w + u * f) * 3;
                for px in src[row..row + 3 * f].chunks_exact(3) {
                    sum[0] += u32::from(px[0]);
                    sum[1] += u32::from(px[1]);
                    sum[2] += u32::from(px[2]);
                }
            }
            let o = (v * nw + u) * 3;
            for c in 0..3 {
                rgb[o + c] = ((sum[c] + area / 2) / area) as u8;
            }
        }
    }
    // The buffer has exactly nw·nh·3 bytes, so `from_raw` cannot fail.
    let color = RgbImage::from_raw(nw as u32, nh as u32, rgb).ok_or_else(|| Error::Config {
        reason: "downsampled colour buffer size".to_string(),
    })?;

    let fs = f64::from(factor);
    let mut meta = frame.meta.clone();
    let k = &mut meta.intrinsic_matrix;
    k[(0, 0)] /= fs;
    k[(1, 1)] /= fs;
    k[(0, 1)] /= fs;
    k[(0, 2)] = scale_coordinate(k[(0, 2)], fs);
    k[(1, 2)] = scale_coordinate(k[(1, 2)], fs);
    for c in &mut meta.center {
        *c = c.map(|x| scale_coordinate(x, fs));
    }
    let boxes = frame
        .boxes
        .iter()
        .map(|b| BoxAnnotation {
            class_id: b.class_id,
            box_px: b.box_px.map(|x| scale_coordinate(f64::from(x), fs) as f32),
        })
        .collect();
    Ok(Frame {
        id: frame.id,
        width: nw as u32,
        height: nh as u32,
        color,
        alpha,
        depth_m,
        label,
        instance,
        meta,
        boxes,
    })
}
