//! `synth` with a class subset: every frame shows only the chosen objects.

use convposecnn::ClassSubset;
use convposecnn::options::{ObjectsPerFrame, SynthOptions};
use convposecnn::progress::Silent;
use std::collections::BTreeSet;
use ycb_data::Dataset;

#[test]
fn a_class_subset_limits_every_frame_to_its_classes() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let root = dir.path().join("two-classes");
    let subset: ClassSubset = "003_cracker_box,13".parse().expect("a valid subset");
    let opts = SynthOptions {
        out: root.clone(),
        frames: 16,
        seed: 11,
        width: 80,
        height: 64,
        objects_per_frame: ObjectsPerFrame::new(1, 2).expect("a valid range"),
        classes: subset,
        backgrounds: None,
        format: convposecnn::options::DatasetFormat::Ycb,
    };
    convposecnn::synth(&opts, &mut Silent).expect("synthesis with a class subset");
    let dataset = Dataset::open(&root).expect("the dataset opens");
    let mut ids = dataset.image_set("trainval").expect("trainval.txt");
    ids.extend(dataset.synthetic_frames().expect("data_syn/"));
    assert_eq!(ids.len(), 16 + 8, "every data/ and data_syn/ frame listed");
    let mut annotated = BTreeSet::new();
    for id in &ids {
        let frame = dataset.frame(id).expect("every frame loads");
        let labels: BTreeSet<u8> = frame.label.iter().copied().collect();
        assert!(
            labels.is_subset(&BTreeSet::from([0, 2, 13])),
            "{id}: label values {labels:?}"
        );
        annotated.extend(frame.meta.cls_indexes.iter().map(|c| c.0));
    }
    assert_eq!(annotated, BTreeSet::from([2, 13]), "both classes are drawn");
    // The models folder keeps all 21 objects, so the dataset stays in the YCB-Video layout.
    assert_eq!(dataset.models().expect("models/").len(), 21);
}
