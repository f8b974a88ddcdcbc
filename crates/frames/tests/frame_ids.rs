//! Frame ids: every layout's spelling parses and prints back.

use frames::{FrameId, SplitName};

#[test]
fn frame_ids_parse_and_print() {
    let cases = [
        (
            "0048/000001",
            FrameId::Video {
                video: 48,
                frame: 1,
            },
            "0048/000001",
        ),
        (
            "data/0091/001234",
            FrameId::Video {
                video: 91,
                frame: 1234,
            },
            "0091/001234",
        ),
        (
            "data_syn/079999",
            FrameId::Synthetic { index: 79999 },
            "data_syn/079999",
        ),
        (
            "train_pbr/000049/000999",
            FrameId::Bop {
                split: SplitName::new("train_pbr").expect("split"),
                scene: 49,
                image: 999,
            },
            "train_pbr/000049/000999",
        ),
    ];
    for (text, id, printed) in cases {
        assert_eq!(text.parse::<FrameId>().expect("parses"), id);
        assert_eq!(id.to_string(), printed);
    }
    for bad in [
        "",
        "0048",
        "0048/",
        "x/000001",
        "data_syn/1/2",
        "0048/-1",
        "te st/1/2",
    ] {
        assert!(bad.parse::<FrameId>().is_err(), "{bad:?}");
    }
}

#[test]
fn held_out_frames_are_the_last_tenth_of_the_videos_or_scenes_or_of_a_single_ones_frames() {
    use frames::held_out_frames;
    let video = |video, frame| FrameId::Video { video, frame };
    // 20 videos of 3 frames: the last two videos, all their frames.
    let ids: Vec<FrameId> = (0..20)
        .flat_map(|v| (1..=3).map(move |f| video(v, f)))
        .collect();
    let held = held_out_frames(&ids, 0.1);
    assert_eq!(
        held,
        [18, 19]
            .iter()
            .flat_map(|&v| (1..=3).map(move |f| video(v, f)))
            .collect::<Vec<_>>()
    );
    // Three videos: at least one is held out.
    assert_eq!(
        held_out_frames(&ids[..9], 0.1),
        (1..=3).map(|f| video(2, f)).collect::<Vec<_>>()
    );
    // One BOP scene of 25 images: its last three, as one block.
    let split = SplitName::new("train_real").expect("a split name");
    let bop: Vec<FrameId> = (0..25)
        .map(|image| FrameId::Bop {
            split,
            scene: 2,
            image,
        })
        .collect();
    assert_eq!(held_out_frames(&bop, 0.1), bop[22..].to_vec());
    // Nothing to hold out of one frame or none.
    assert!(held_out_frames(&bop[..1], 0.1).is_empty());
    assert!(held_out_frames(&[], 0.1).is_empty());
}
