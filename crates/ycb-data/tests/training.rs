//! Sampling, compositing, augmentation and the deterministic prefetching loader.

use frames::augment::{AugmentConfig, BackgroundSource};
use frames::{BatchSampler, FrameOptions, Loader, LoaderConfig};
use ycb_data::Dataset;

use crate::common::write_tiny_dataset;

fn tiny_sampler(
    real: usize,
    synthetic: usize,
    config: LoaderConfig,
) -> (tempfile::TempDir, BatchSampler) {
    let dir = tempfile::tempdir().expect("tempdir");
    write_tiny_dataset(dir.path(), real, synthetic);
    let sampler = BatchSampler::new(
        std::sync::Arc::new(Dataset::open(dir.path()).expect("open")),
        config,
    )
    .expect("sampler");
    (dir, sampler)
}

fn fingerprint(batch: &frames::Batch) -> Vec<(String, Vec<u8>)> {
    batch
        .samples
        .iter()
        .map(|s| (s.id.to_string(), s.image.as_raw().clone()))
        .collect()
}

#[test]
fn split_batches_draw_the_samples_of_the_whole_batch() {
    // Two processes' shares of a global batch of 4 are the whole batch, sample for sample.
    let mut config = LoaderConfig::posecnn(17);
    config.batch_size = 4;
    let (dir, whole) = tiny_sampler(3, 3, config.clone());
    for step in [0, 5] {
        let all = fingerprint(&whole.batch(step).expect("batch"));
        let mut parts = Vec::new();
        for first in [0, 2] {
            let share = LoaderConfig {
                batch_size: 2,
                first_position: first,
                ..config.clone()
            };
            let dataset = std::sync::Arc::new(Dataset::open(dir.path()).expect("open"));
            let part = BatchSampler::new(dataset, share).expect("sampler");
            parts.extend(fingerprint(&part.batch(step).expect("batch")));
        }
        assert_eq!(all, parts, "step {step}");
    }
}

#[test]
fn loader_sequence_depends_on_the_seed_only() {
    let mut config = LoaderConfig::posecnn(11);
    config.workers = 1;
    let (_dir, sampler) = tiny_sampler(3, 3, config.clone());
    let one: Vec<_> = Loader::start(sampler.clone())
        .expect("start")
        .take(6)
        .map(|b| fingerprint(&b.expect("batch")))
        .collect();
    let mut three_workers = sampler.config().clone();
    three_workers.workers = 3;
    three_workers.prefetch_per_worker = 1;
    let sampler3 = BatchSampler::new(
        std::sync::Arc::new(Dataset::open(_dir.path()).expect("open")),
        three_workers,
    )
    .expect("sampler");
    let three: Vec<_> = Loader::start(sampler3)
        .expect("start")
        .take(6)
        .map(|b| fingerprint(&b.expect("batch")))
        .collect();
    assert_eq!(one, three);
    let direct: Vec<_> = (0..6)
        .map(|i| fingerprint(&sampler.batch(i).expect("batch")))
        .collect();
    assert_eq!(one, direct);

    let mut other = sampler.config().clone();
    other.seed = 12;
    let sampler_other = BatchSampler::new(
        std::sync::Arc::new(Dataset::open(_dir.path()).expect("open")),
        other,
    )
    .expect("sampler");
    let different: Vec<_> = (0..6)
        .map(|i| fingerprint(&sampler_other.batch(i).expect("batch")))
        .collect();
    assert_ne!(one, different);
}

#[test]
fn synthetic_probability_selects_the_pool() {
    for (p, want_synthetic) in [(0.0, false), (1.0, true)] {
        let mut config = LoaderConfig::posecnn(5);
        config.synthetic_probability = p;
        let (_dir, sampler) = tiny_sampler(2, 2, config);
        for i in 0..5 {
            for s in sampler.batch(i).expect("batch").samples {
                assert_eq!(s.id.is_synthetic(), want_synthetic);
            }
        }
    }
}

#[test]
fn synthetic_frames_get_a_new_background_and_keep_their_objects() {
    let mut config = LoaderConfig::posecnn(9);
    config.synthetic_probability = 1.0;
    config.augment = None;
    config.background = BackgroundSource::Procedural;
    let (dir, sampler) = tiny_sampler(1, 1, config);
    let dataset = Dataset::open(dir.path()).expect("open");
    let sample = sampler.batch(0).expect("batch").samples.remove(0);
    let frame = dataset
        .frame_with(&sample.id, &FrameOptions::for_training())
        .expect("frame");
    let mut changed = 0;
    for (i, is_bg) in frame.background_mask().iter().enumerate() {
        let (a, b) = (
            &frame.color.as_raw()[3 * i..3 * i + 3],
            &sample.image.as_raw()[3 * i..3 * i + 3],
        );
        if *is_bg {
            changed += usize::from(a != b);
        } else {
            assert_eq!(a, b, "object pixel {i} must be kept");
        }
    }
    // The tiny frame's background is blue 200; a random procedural background differs almost everywhere.
    assert!(
        changed > frame.background_mask().iter().filter(|b| **b).count() / 2,
        "{changed}"
    );
}

#[test]
fn a_loader_started_at_a_batch_continues_the_sequence_exactly() {
    let mut config = LoaderConfig::posecnn(21);
    config.workers = 2;
    let (_dir, sampler) = tiny_sampler(3, 3, config);
    let from_zero: Vec<_> = Loader::start(sampler.clone())
        .expect("start")
        .take(7)
        .map(|b| fingerprint(&b.expect("batch")))
        .collect();
    let resumed: Vec<_> = Loader::start_at(sampler, 4)
        .expect("start")
        .take(3)
        .map(|b| {
            let b = b.expect("batch");
            (b.index, fingerprint(&b))
        })
        .collect();
    assert_eq!(
        resumed.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
        [4, 5, 6]
    );
    for (k, (_, f)) in resumed.iter().enumerate() {
        assert_eq!(f, &from_zero[4 + k], "batch {}", 4 + k);
    }
}

#[test]
fn augmentation_changes_the_pixels_but_not_the_frames_or_their_targets() {
    let mut plain = LoaderConfig::posecnn(33);
    plain.augment = None;
    let mut augmented = plain.clone();
    augmented.augment = Some(AugmentConfig::posecnn());
    let (dir, plain) = tiny_sampler(3, 3, plain);
    let augmented = BatchSampler::new(
        std::sync::Arc::new(Dataset::open(dir.path()).expect("open")),
        augmented,
    )
    .expect("sampler");
    let mut changed_pixels = 0;
    for i in 0..6 {
        let (a, b) = (
            plain.batch(i).expect("batch"),
            augmented.batch(i).expect("batch"),
        );
        for (p, q) in a.samples.iter().zip(&b.samples) {
            assert_eq!(p.id, q.id, "batch {i} drew another frame");
            assert_eq!(p.targets, q.targets, "batch {i}: targets changed");
            assert_eq!(p.intrinsic_matrix, q.intrinsic_matrix);
            changed_pixels += p
                .image
                .pixels()
                .zip(q.image.pixels())
                .filter(|(x, y)| x != y)
                .count();
        }
        // Seeded: the same batch twice is the same batch.
        assert_eq!(
            fingerprint(&b),
            fingerprint(&augmented.batch(i).expect("batch"))
        );
    }
    let total: usize = (0..6)
        .map(|i| {
            plain
                .batch(i)
                .expect("batch")
                .samples
                .iter()
                .map(|s| s.image.len() / 3)
                .sum::<usize>()
        })
        .sum();
    assert!(
        changed_pixels > total / 4,
        "augmentation changed only {changed_pixels} of {total} pixels"
    );
}

#[test]
fn frames_held_out_for_validation_are_never_drawn() {
    let mut config = LoaderConfig::posecnn(11);
    config.synthetic_probability = 0.0;
    let (dir, whole) = tiny_sampler(6, 0, config.clone());
    let dataset = std::sync::Arc::new(Dataset::open(dir.path()).expect("open"));
    let train = frames::FrameSource::image_set(dataset.as_ref(), "train").expect("train");
    let held_out = frames::held_out_frames(&train, 0.1);
    assert!(!held_out.is_empty() && held_out.len() < train.len());
    let drawn = |sampler: &BatchSampler| -> std::collections::BTreeSet<String> {
        (0..40)
            .flat_map(|step| sampler.batch(step).expect("batch").samples)
            .map(|s| s.id.to_string())
            .collect()
    };
    // Without holding out, 80 draws reach the held-out frames; with it, never.
    let all = drawn(&whole);
    assert!(held_out.iter().any(|id| all.contains(&id.to_string())));
    config.held_out = held_out.clone();
    let sampler = BatchSampler::new(dataset, config).expect("sampler");
    let kept = drawn(&sampler);
    assert!(
        held_out.iter().all(|id| !kept.contains(&id.to_string())),
        "{kept:?}"
    );
    assert!(kept.len() > 1);
}
