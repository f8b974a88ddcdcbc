//! The tables a math crate keeps its own copy of, to stay free of the data crate, agree with the
//! data crate's, their one home.

use hough_vote::testing::{YCB_VIDEO_CAMERA, YCB_VIDEO_EXTENTS_M};
use ycb_data::{EXTENTS_M, YCB_FIRST_CAMERA};

#[test]
fn hough_votes_test_extents_are_ycb_videos() {
    assert_eq!(YCB_VIDEO_EXTENTS_M.len(), EXTENTS_M.len());
    for (class, (copy, home)) in YCB_VIDEO_EXTENTS_M.iter().zip(&EXTENTS_M).enumerate() {
        for (c, h) in copy.iter().zip(home) {
            // The copy is the same decimal literal in single precision.
            assert_eq!(*c, *h as f32, "class {class}: {copy:?} vs {home:?}");
        }
    }
}

#[test]
fn hough_votes_test_camera_is_ycb_videos_first() {
    let home = YCB_FIRST_CAMERA;
    let copy = YCB_VIDEO_CAMERA;
    assert_eq!(
        [copy.fx, copy.fy, copy.cx, copy.cy],
        [home.fx, home.fy, home.cx, home.cy].map(|v| v as f32)
    );
}
