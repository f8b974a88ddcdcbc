//! Segmentation IoU per class, per frame and pooled.

use adds_metrics::{Error, SegmentationCounts, frame_mean_iou, segmentation_iou};

#[test]
fn class_iou_counts_pixels() {
    let gt = [0, 1, 1, 1, 2, 2, 0, 0];
    let pred = [0, 1, 1, 0, 2, 1, 2, 0];
    // Class 1: intersection 2, union 4. Class 2: intersection 1, union 3.
    assert_eq!(segmentation_iou(&pred, &gt, 1), Some(0.5));
    assert!((segmentation_iou(&pred, &gt, 2).unwrap() - 1.0 / 3.0).abs() < 1e-7);
    assert_eq!(segmentation_iou(&pred, &gt, 3), None);
    assert_eq!(segmentation_iou(&pred[..3], &gt, 1), None);
    let mean = frame_mean_iou(&pred, &gt).unwrap();
    assert!((mean - (0.5 + 1.0 / 3.0) / 2.0).abs() < 1e-7);
    assert_eq!(frame_mean_iou(&[0, 0], &[0, 0]), None);
    assert_eq!(frame_mean_iou(&gt, &gt), Some(1.0));
}

#[test]
fn pooled_counts_weight_pixels_not_frames() {
    let mut counts = SegmentationCounts::new();
    // Frame A: class 1 perfect over 3 pixels; frame B: class 1 predicted on 1 of 1 + 1 false pixel.
    counts.add_frame(&[1, 1, 1, 0], &[1, 1, 1, 0]).unwrap();
    let mut other = SegmentationCounts::new();
    other.add_frame(&[1, 1, 0, 0], &[1, 0, 0, 0]).unwrap();
    counts.merge(&other);
    assert_eq!(counts.frames(), 2);
    // Pooled: intersection 4, union 5.
    assert!((counts.class_iou(1).unwrap() - 0.8).abs() < 1e-12);
    assert_eq!(counts.class_iou(0), Some(1.0 - 1.0 / 4.0));
    assert!((counts.mean_iou().unwrap() - 0.8).abs() < 1e-12);
    assert_eq!(
        counts.add_frame(&[1], &[1, 1]),
        Err(Error::LabelLengthMismatch {
            pred_len: 1,
            gt_len: 2
        })
    );
    assert_eq!(counts.frames(), 2);
    assert_eq!(SegmentationCounts::new().mean_iou(), None);
}
