//! The dataset's `camera.json`: the image size and the nominal intrinsics of the sensor.

use std::path::Path;

use crate::error::Result;
use crate::files::{MAX_LIST_JSON_BYTES, read_limited};
use crate::json::{Loc, parse};

/// `camera.json` at a dataset's root.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetCamera {
    /// Image width in pixels (`width`): the width MSPD is normalised by (640 / width).
    pub width: u32,
    /// Image height in pixels (`height`).
    pub height: u32,
    /// Focal lengths and principal point in pixels (`fx`, `fy`, `cx`, `cy`).
    pub fx_fy_cx_cy: [f64; 4],
    /// A depth PNG's value times this is the depth in millimetres (`depth_scale`; 1 when absent).
    pub depth_scale: f64,
}

/// Reads `camera.json`.
pub fn read_camera(path: &Path) -> Result<DatasetCamera> {
    let bytes = read_limited(path, MAX_LIST_JSON_BYTES, "a camera.json file")?;
    parse_camera(&bytes, path)
}

/// Parses the bytes of `camera.json`; `path` names it in errors.
pub fn parse_camera(bytes: &[u8], path: &Path) -> Result<DatasetCamera> {
    let value: serde_json::Value = parse(bytes, path)?;
    let at = || "the camera".to_string();
    let loc = Loc { path, at: &at };
    let obj = loc.object(&value)?;
    let size = |key: &str| -> Result<u32> {
        let v = loc.f64(obj, key)?;
        if v.fract() != 0.0 || !(1.0..=f64::from(u32::MAX)).contains(&v) {
            return Err(loc.err(format!(
                "`{key}` is {v}, expected a positive whole number of pixels"
            )));
        }
        Ok(v as u32)
    };
    let depth_scale = if obj.contains_key("depth_scale") {
        loc.f64(obj, "depth_scale")?
    } else {
        1.0
    };
    Ok(DatasetCamera {
        width: size("width")?,
        height: size("height")?,
        fx_fy_cx_cy: [
            loc.f64(obj, "fx")?,
            loc.f64(obj, "fy")?,
            loc.f64(obj, "cx")?,
            loc.f64(obj, "cy")?,
        ],
        depth_scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_camera_gives_its_size_and_a_missing_key_is_named() {
        let path = Path::new("camera.json");
        let cam = parse_camera(
            br#"{"cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0, "fx": 572.4114,
                 "fy": 573.57043, "height": 480, "width": 640}"#,
            path,
        )
        .unwrap();
        assert_eq!((cam.width, cam.height), (640, 480));
        assert_eq!(cam.fx_fy_cx_cy, [572.4114, 573.57043, 325.2611, 242.04899]);
        let err = parse_camera(
            br#"{"cx": 1, "cy": 1, "fx": 1, "fy": 1, "height": 480}"#,
            path,
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("camera.json") && err.contains("width"),
            "{err}"
        );
        let err = parse_camera(
            br#"{"cx": 1, "cy": 1, "fx": 1, "fy": 1, "height": 480, "width": 64.5}"#,
            path,
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("64.5"), "{err}");
    }
}
