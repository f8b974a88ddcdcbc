//! The interval accumulator and the detections equal the brute-force reference on random fields.

use crate::reference::{self, Input};
use hough_vote::{
    CameraIntrinsics, Detection, HoughConfig, MaximaSelection, VoteField, accumulate, try_vote,
};
use proptest::prelude::*;

/// Direction components: mostly ordinary values, plus the special cases that stress the exact path.
fn direction_component() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -2.0f32..2.0,
        1 => prop::sample::select(vec![
            0.0f32, -0.0, 1.0, -1.0, 0.5, 0.9, 0.435_889_9, -0.435_889_9,
            f32::NAN, f32::INFINITY, 1e-25, -3e-22, 1e25, 1e-40,
        ]),
    ]
}

fn ln_depth() -> impl Strategy<Value = f32> {
    prop_oneof![
        9 => -3.0f32..1.5,
        1 => prop::sample::select(vec![f32::NAN, f32::NEG_INFINITY, 40.0, -40.0, -0.7]),
    ]
}

fn selection() -> impl Strategy<Value = MaximaSelection> {
    prop_oneof![
        Just(MaximaSelection::GlobalArgmax),
        (0.0f32..4.0, 0usize..4, 0.0f32..0.3).prop_map(
            |(vote_threshold, nms_radius_px, min_vote_fraction)| {
                MaximaSelection::LocalMaxima {
                    vote_threshold,
                    nms_radius_px,
                    min_vote_fraction,
                }
            }
        ),
    ]
}

fn config() -> impl Strategy<Value = HoughConfig> {
    (
        prop_oneof![2 => Just(0.9f32), 1 => 0.001f32..0.9999],
        0usize..6,
        1usize..4,
        prop_oneof![3 => Just(0.6f32), 1 => 0.0f32..3.0],
        selection(),
        0usize..6,
    )
        .prop_map(
            |(
                inlier_cosine,
                label_threshold,
                skip_pixels,
                window_factor,
                selection,
                max_detections,
            )| {
                HoughConfig {
                    inlier_cosine,
                    label_threshold,
                    skip_pixels,
                    window_factor,
                    selection,
                    max_detections,
                    ..HoughConfig::posecnn()
                }
            },
        )
}

#[derive(Debug, Clone)]
struct Case {
    width: usize,
    height: usize,
    num_classes: usize,
    labels: Vec<u8>,
    vertex: Vec<f32>,
    extents: Vec<[f32; 3]>,
    camera: CameraIntrinsics,
    cfg: HoughConfig,
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..22, 1usize..22, 1usize..4).prop_flat_map(|(width, height, num_classes)| {
        let area = width * height;
        (
            prop::collection::vec(0..num_classes as u8, area),
            prop::collection::vec(direction_component(), 2 * num_classes * area),
            prop::collection::vec(ln_depth(), num_classes * area),
            prop::collection::vec(prop::array::uniform3(0.0f32..0.4), num_classes),
            (1.0f32..60.0, 1.0f32..60.0, -5.0f32..25.0, -5.0f32..25.0),
            config(),
        )
            .prop_map(
                move |(labels, directions, depths, extents, (fx, fy, cx, cy), cfg)| {
                    // Planar layout: per class, the n_x plane, the n_y plane, then the ln z plane.
                    let mut vertex = Vec::with_capacity(3 * num_classes * area);
                    for class in 0..num_classes {
                        vertex.extend_from_slice(
                            &directions[2 * class * area..(2 * class + 1) * area],
                        );
                        vertex.extend_from_slice(
                            &directions[(2 * class + 1) * area..(2 * class + 2) * area],
                        );
                        vertex.extend_from_slice(&depths[class * area..(class + 1) * area]);
                    }
                    Case {
                        width,
                        height,
                        num_classes,
                        labels,
                        vertex,
                        extents,
                        camera: CameraIntrinsics { fx, fy, cx, cy },
                        cfg,
                    }
                },
            )
    })
}

/// Detections with every float as its bit pattern, so that NaN fields compare equal to themselves.
fn bits(detections: &[Detection]) -> Vec<(u8, Vec<u32>, u32, Vec<u32>)> {
    detections
        .iter()
        .map(|d| {
            let depth = [d.depth_m];
            let floats = d
                .center_px
                .iter()
                .chain(&depth)
                .chain(&d.translation_m)
                .chain(&d.bbox_px);
            (
                d.class_id,
                floats.map(|f| f.to_bits()).collect(),
                d.votes,
                d.inliers.clone(),
            )
        })
        .collect()
}

fn reference_input(case: &Case) -> Input<'_> {
    Input {
        width: case.width,
        height: case.height,
        num_classes: case.num_classes,
        labels: &case.labels,
        vertex: &case.vertex,
        extents: &case.extents,
        camera: case.camera,
        cfg: case.cfg,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn accumulator_equals_brute_force(case in case()) {
        let field = VoteField::new(case.width, case.height, case.num_classes, &case.labels, &case.vertex).unwrap();
        let space = accumulate(&field, &case.extents, &case.camera, &case.cfg).unwrap();
        let fast: Vec<(u8, Vec<u32>)> = space.classes.into_iter().map(|c| (c.class_id, c.votes)).collect();
        prop_assert_eq!(fast, reference::accumulate(&reference_input(&case)));
    }

    #[test]
    fn detections_equal_brute_force(case in case()) {
        let field = VoteField::new(case.width, case.height, case.num_classes, &case.labels, &case.vertex).unwrap();
        let fast = try_vote(&field, &case.extents, &case.camera, &case.cfg).unwrap();
        prop_assert_eq!(bits(&fast), bits(&reference::detections(&reference_input(&case))));
    }
}

/// Large windows and long rays: directions on a 60×50 field aimed at a few centres, many boundary cells.
#[test]
fn accumulator_equals_brute_force_on_a_structured_field() {
    let (width, height, num_classes) = (60usize, 50usize, 3usize);
    let area = width * height;
    let centres = [[17.3f32, 21.9f32], [44.0, 30.0]];
    let labels: Vec<u8> = (0..area)
        .map(|p| ((p % width) / 30 + (p / width) / 40) as u8 % num_classes as u8)
        .collect();
    let mut vertex = vec![0f32; 3 * num_classes * area];
    for (p, &label) in labels.iter().enumerate() {
        let class = label as usize;
        let centre = centres[class % 2];
        let (du, dv) = (
            centre[0] - (p % width) as f32,
            centre[1] - (p / width) as f32,
        );
        // Exact and slightly bent directions, so cone edges fall on every kind of row.
        let bend = if p % 3 == 0 {
            0.0
        } else {
            0.01 * (p % 17) as f32
        };
        vertex[3 * class * area + p] = du - bend * dv;
        vertex[(3 * class + 1) * area + p] = dv + bend * du;
        vertex[(3 * class + 2) * area + p] = -0.2 + 0.001 * (p % 13) as f32;
    }
    let extents = vec![[0.0; 3], [0.3, 0.2, 0.1], [0.5, 0.6, 0.2]];
    let camera = CameraIntrinsics {
        fx: 90.0,
        fy: 95.0,
        cx: 30.0,
        cy: 25.0,
    };
    for cfg in [
        HoughConfig {
            label_threshold: 10,
            skip_pixels: 1,
            ..HoughConfig::posecnn()
        },
        HoughConfig {
            label_threshold: 10,
            skip_pixels: 3,
            inlier_cosine: 0.99,
            ..HoughConfig::posecnn_multi_instance()
        },
    ] {
        let field = VoteField::new(width, height, num_classes, &labels, &vertex).unwrap();
        let input = Input {
            width,
            height,
            num_classes,
            labels: &labels,
            vertex: &vertex,
            extents: &extents,
            camera,
            cfg,
        };
        let space = accumulate(&field, &extents, &camera, &cfg).unwrap();
        let fast: Vec<(u8, Vec<u32>)> = space
            .classes
            .into_iter()
            .map(|c| (c.class_id, c.votes))
            .collect();
        assert_eq!(fast.len(), 2);
        assert!(
            fast.iter().all(|(_, v)| v.iter().any(|&n| n > 20)),
            "the field produces real peaks"
        );
        assert_eq!(fast, reference::accumulate(&input));
        assert_eq!(
            bits(&try_vote(&field, &extents, &camera, &cfg).unwrap()),
            bits(&reference::detections(&input))
        );
    }
}
