//! Colour augmentation, backgrounds and the HLS conversion, on images built in memory.

use frames::augment::{
    AugmentConfig, BackgroundSource, ProceduralKind, augment, hls_from_rgb, motion_blur,
    procedural_background_of, rgb_from_hls,
};
use image::RgbImage;
use rand::SeedableRng;
use rand::rngs::StdRng;

#[test]
fn background_folder_images_are_resized_and_used() {
    let dir = tempfile::tempdir().expect("tempdir");
    let img = RgbImage::from_pixel(5, 3, image::Rgb([10, 250, 30]));
    img.save(dir.path().join("wall.png")).expect("save");
    std::fs::write(dir.path().join("notes.txt"), "not an image").expect("txt");
    let source = BackgroundSource::from_folder(dir.path()).expect("folder");
    let bg = source
        .draw(16, 12, &mut StdRng::seed_from_u64(1))
        .expect("draw");
    assert_eq!(bg.dimensions(), (16, 12));
    assert!(bg.pixels().all(|p| p.0 == [10, 250, 30]));
    assert!(BackgroundSource::from_folder(&dir.path().join("missing")).is_err());
}

#[test]
fn hls_conversion_round_trips() {
    for r in (0..=255u8).step_by(15) {
        for g in (0..=255u8).step_by(17) {
            for b in (0..=255u8).step_by(51) {
                let back = rgb_from_hls(hls_from_rgb([r, g, b]));
                for c in 0..3 {
                    assert!(
                        (i16::from(back[c]) - i16::from([r, g, b][c])).abs() <= 1,
                        "{:?} -> {back:?}",
                        [r, g, b]
                    );
                }
            }
        }
    }
    // Pure red is hue 0, green 60 and blue 120 in OpenCV's 8-bit units.
    assert_eq!(hls_from_rgb([255, 0, 0])[0], 0.0);
    assert_eq!(hls_from_rgb([0, 255, 0])[0], 60.0);
    assert_eq!(hls_from_rgb([0, 0, 255])[0], 120.0);
}

#[test]
fn augmentation_is_bounded_and_seeded() {
    let img = RgbImage::from_fn(32, 24, |u, v| {
        image::Rgb([(u * 8) as u8, (v * 10) as u8, 128])
    });
    let config = AugmentConfig::posecnn();
    let run = |seed| {
        let mut out = img.clone();
        augment(&mut out, &mut StdRng::seed_from_u64(seed), &config);
        out
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4), run(5));
    let no_op = AugmentConfig {
        hue_shift_max: 0.0,
        lightness_shift_max: 0.0,
        saturation_shift_max: 0.0,
        noise_probability: 1.0,
        max_noise_variance: 0.0,
        blur_sizes: vec![],
    };
    let mut same = img.clone();
    augment(&mut same, &mut StdRng::seed_from_u64(1), &no_op);
    for (a, b) in same.as_raw().iter().zip(img.as_raw()) {
        assert!((i16::from(*a) - i16::from(*b)).abs() <= 1);
    }
    let flat = RgbImage::from_pixel(9, 7, image::Rgb([77, 88, 99]));
    let mut blurred = flat.clone();
    motion_blur(&mut blurred, 5, false);
    assert_eq!(blurred, flat);
}

#[test]
fn every_procedural_background_kind_is_textured_and_seeded() {
    for kind in ProceduralKind::ALL {
        let draw = |seed| procedural_background_of(kind, 64, 48, &mut StdRng::seed_from_u64(seed));
        let img = draw(3);
        assert_eq!(img.dimensions(), (64, 48));
        assert_eq!(img, draw(3), "{kind:?} is not seeded");
        assert_ne!(img, draw(4), "{kind:?} ignores its seed");
        // Not a flat colour: over many seeds, the mean per-pixel spread of luminance is well above 0.
        let spread: f64 = (0..8)
            .map(|seed| {
                let l: Vec<f64> = draw(seed)
                    .pixels()
                    .map(|p| p.0.iter().map(|&c| f64::from(c)).sum::<f64>() / 3.0)
                    .collect();
                let mean = l.iter().sum::<f64>() / l.len() as f64;
                (l.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / l.len() as f64).sqrt()
            })
            .sum::<f64>()
            / 8.0;
        assert!(spread > 10.0, "{kind:?}: luminance spread {spread}");
    }
}
