//! Bad input gives typed errors or no detection, never a panic.

use hough_vote::testing::{YCB_VIDEO_CAMERA, YCB_VIDEO_EXTENTS_M};
use hough_vote::{CameraIntrinsics, Error, HoughConfig, VoteField, try_vote, vote};

const W: usize = 8;
const H: usize = 6;
const C: usize = 3;

fn labels() -> Vec<u8> {
    (0..W * H).map(|p| (p % C) as u8).collect()
}

#[test]
fn field_lengths_and_class_ids_are_checked() {
    let vertex = vec![0.5f32; 3 * C * W * H];
    assert_eq!(
        VoteField::new(W, H, C, &labels()[1..], &vertex).unwrap_err(),
        Error::LabelLength {
            expected: W * H,
            actual: W * H - 1
        }
    );
    assert_eq!(
        VoteField::new(W, H, C, &labels(), &vertex[1..]).unwrap_err(),
        Error::VertexLength {
            expected: 3 * C * W * H,
            actual: 3 * C * W * H - 1
        }
    );
    let mut bad = labels();
    bad[13] = C as u8;
    assert_eq!(
        VoteField::new(W, H, C, &bad, &vertex).unwrap_err(),
        Error::ClassOutOfRange {
            class_id: C as u8,
            pixel: 13,
            num_classes: C
        }
    );
    assert_eq!(
        VoteField::new(W, H, 0, &[], &[]).unwrap_err(),
        Error::NumClasses { num_classes: 0 }
    );
    assert!(matches!(
        VoteField::new(1 << 16, 1, C, &[], &[]),
        Err(Error::ImageTooLarge { .. })
    ));
    let field = VoteField::new(W, H, C, &labels(), &vertex).unwrap();
    assert_eq!(
        (field.width(), field.height(), field.num_classes()),
        (W, H, C)
    );
    assert_eq!(field.class_pixels(0), &[] as &[u32]);
    assert_eq!(field.class_pixels(1).len(), W * H / C);
    assert_eq!(field.class_pixels(200), &[] as &[u32]);
}

#[test]
fn empty_images_give_no_detection() {
    let field = VoteField::new(0, 0, C, &[], &[]).unwrap();
    let cfg = HoughConfig {
        label_threshold: 0,
        ..HoughConfig::posecnn()
    };
    assert_eq!(
        try_vote(&field, &YCB_VIDEO_EXTENTS_M[..C], &YCB_VIDEO_CAMERA, &cfg).unwrap(),
        vec![]
    );
}

#[test]
fn bad_camera_extents_and_config_are_errors() {
    let vertex = vec![0.5f32; 3 * C * W * H];
    let field = VoteField::new(W, H, C, &labels(), &vertex).unwrap();
    let cfg = HoughConfig {
        label_threshold: 0,
        skip_pixels: 1,
        ..HoughConfig::posecnn()
    };
    let extents = &YCB_VIDEO_EXTENTS_M[..C];
    assert!(
        !vote(&field, extents, &YCB_VIDEO_CAMERA, &cfg).is_empty(),
        "the valid input votes"
    );

    for camera in [
        CameraIntrinsics {
            fx: 0.0,
            ..YCB_VIDEO_CAMERA
        },
        CameraIntrinsics {
            fy: f32::NAN,
            ..YCB_VIDEO_CAMERA
        },
        CameraIntrinsics {
            cx: f32::INFINITY,
            ..YCB_VIDEO_CAMERA
        },
        CameraIntrinsics {
            fx: -100.0,
            ..YCB_VIDEO_CAMERA
        },
    ] {
        assert!(matches!(
            try_vote(&field, extents, &camera, &cfg),
            Err(Error::InvalidIntrinsics { .. })
        ));
        assert!(vote(&field, extents, &camera, &cfg).is_empty());
    }
    assert_eq!(
        try_vote(&field, &extents[..2], &YCB_VIDEO_CAMERA, &cfg).unwrap_err(),
        Error::ExtentsLength {
            expected: C,
            actual: 2
        }
    );
    let mut nan_extents = extents.to_vec();
    nan_extents[2][1] = f32::NAN;
    assert!(matches!(
        try_vote(&field, &nan_extents, &YCB_VIDEO_CAMERA, &cfg),
        Err(Error::InvalidExtent { class_id: 2, .. })
    ));
    for bad in [
        HoughConfig {
            inlier_cosine: 1.0,
            ..cfg
        },
        HoughConfig {
            inlier_cosine: 0.0,
            ..cfg
        },
        HoughConfig {
            inlier_cosine: f32::NAN,
            ..cfg
        },
        HoughConfig {
            skip_pixels: 0,
            ..cfg
        },
        HoughConfig {
            window_factor: f32::INFINITY,
            ..cfg
        },
        HoughConfig {
            window_factor: -0.6,
            ..cfg
        },
        HoughConfig {
            roi_scale: f32::NAN,
            ..cfg
        },
    ] {
        assert!(matches!(
            try_vote(&field, extents, &YCB_VIDEO_CAMERA, &bad),
            Err(Error::InvalidConfig { .. })
        ));
        assert!(vote(&field, extents, &YCB_VIDEO_CAMERA, &bad).is_empty());
    }
}

#[test]
fn nan_and_degenerate_predictions_give_no_votes() {
    let cfg = HoughConfig {
        label_threshold: 0,
        skip_pixels: 1,
        ..HoughConfig::posecnn()
    };
    let extents = &YCB_VIDEO_EXTENTS_M[..C];
    let multi = HoughConfig {
        label_threshold: 0,
        skip_pixels: 1,
        ..HoughConfig::posecnn_multi_instance()
    };
    for value in [f32::NAN, 0.0, f32::INFINITY] {
        let vertex = vec![value; 3 * C * W * H];
        let field = VoteField::new(W, H, C, &labels(), &vertex).unwrap();
        for cfg in [cfg, multi] {
            assert!(
                try_vote(&field, extents, &YCB_VIDEO_CAMERA, &cfg)
                    .unwrap()
                    .is_empty(),
                "all {value}, {:?}",
                cfg.selection
            );
        }
    }
}
