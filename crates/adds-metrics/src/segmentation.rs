//! Segmentation IoU of predicted label maps against ground truth, per frame and pooled over a test set.

use crate::error::{Error, Result};

/// Label values are `u8`, so 256 classes cover every map.
const LABEL_VALUES: usize = 256;

/// IoU of one class in one frame: |pred = c ∧ gt = c| / |pred = c ∨ gt = c|.
///
/// `None` when the class appears in neither map, or when the maps differ in length.
pub fn segmentation_iou(pred: &[u8], gt: &[u8], class_id: u8) -> Option<f32> {
    if pred.len() != gt.len() {
        return None;
    }
    let (mut intersection, mut union) = (0u64, 0u64);
    for (&p, &g) in pred.iter().zip(gt) {
        let in_pred = p == class_id;
        let in_gt = g == class_id;
        intersection += u64::from(in_pred && in_gt);
        union += u64::from(in_pred || in_gt);
    }
    (union > 0).then(|| (intersection as f64 / union as f64) as f32)
}

/// Mean IoU of one frame: the mean of [`segmentation_iou`] over the object classes (ids ≥ 1) that
/// appear in the prediction or the ground truth. Background (0) is left out.
///
/// `None` when no object class appears in either map, or when the maps differ in length.
pub fn frame_mean_iou(pred: &[u8], gt: &[u8]) -> Option<f32> {
    let mut counts = SegmentationCounts::new();
    counts.add_frame(pred, gt).ok()?;
    counts.mean_iou().map(|iou| iou as f32)
}

/// Intersection and union pixel counts per class, pooled over many frames.
///
/// This defines the single "Segmentation IoU" per model of the ConvPoseCNN tables: for each
/// object class, the pooled intersection over the pooled union across all frames, then the mean
/// over the object classes that occur (in prediction or ground truth) anywhere in the test set.
/// Background (0) is left out. Ground-truth segmentation gives exactly 1.
///
/// It serialises (serde) so that the processes of a distributed evaluation can send their counts
/// to one that merges them.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SegmentationCounts {
    intersection: Vec<u64>,
    union: Vec<u64>,
    frames: usize,
}

impl Default for SegmentationCounts {
    fn default() -> Self {
        Self::new()
    }
}

impl SegmentationCounts {
    /// No frames yet.
    pub fn new() -> Self {
        Self {
            intersection: vec![0; LABEL_VALUES],
            union: vec![0; LABEL_VALUES],
            frames: 0,
        }
    }

    /// Adds one frame's label maps (row-major, same size).
    ///
    /// # Errors
    /// [`Error::LabelLengthMismatch`] when the maps differ in length; nothing is added then.
    pub fn add_frame(&mut self, pred: &[u8], gt: &[u8]) -> Result<()> {
        if pred.len() != gt.len() {
            return Err(Error::LabelLengthMismatch {
                pred_len: pred.len(),
                gt_len: gt.len(),
            });
        }
        let mut pred_count = [0u64; LABEL_VALUES];
        let mut gt_count = [0u64; LABEL_VALUES];
        let mut both = [0u64; LABEL_VALUES];
        for (&p, &g) in pred.iter().zip(gt) {
            pred_count[usize::from(p)] += 1;
            gt_count[usize::from(g)] += 1;
            if p == g {
                both[usize::from(p)] += 1;
            }
        }
        for c in 0..LABEL_VALUES {
            self.intersection[c] += both[c];
            self.union[c] += pred_count[c] + gt_count[c] - both[c];
        }
        self.frames += 1;
        Ok(())
    }

    /// Adds another set of counts, e.g. from a parallel worker.
    pub fn merge(&mut self, other: &Self) {
        for c in 0..LABEL_VALUES {
            self.intersection[c] += other.intersection[c];
            self.union[c] += other.union[c];
        }
        self.frames += other.frames;
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Pooled IoU of one class; `None` when it never occurred.
    pub fn class_iou(&self, class_id: u8) -> Option<f64> {
        let c = usize::from(class_id);
        (self.union[c] > 0).then(|| self.intersection[c] as f64 / self.union[c] as f64)
    }

    /// The class-wise mean of [`Self::class_iou`] over the object classes that occurred.
    ///
    /// `None` when no object class occurred in any frame.
    pub fn mean_iou(&self) -> Option<f64> {
        let ious: Vec<f64> = (1..=u8::MAX).filter_map(|c| self.class_iou(c)).collect();
        (!ious.is_empty()).then(|| ious.iter().sum::<f64>() / ious.len() as f64)
    }
}
