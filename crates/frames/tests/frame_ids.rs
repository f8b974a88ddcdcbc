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
