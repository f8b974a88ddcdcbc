//! `convposecnn synth`: the ycb-synth generator behind the command line.

use crate::error::{Error, Result};
use crate::options::SynthOptions;
use crate::progress::Progress;
use std::path::PathBuf;

/// What a synthesis run wrote.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    /// The dataset root.
    pub root: PathBuf,
    /// The generator's counts.
    pub summary: ycb_synth::Summary,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
}

impl std::fmt::Display for SynthSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.summary;
        write!(
            f,
            "wrote {} at {}x{}: {} videos, {} train, {} val ({} keyframes) and {} data_syn frames",
            self.root.display(),
            self.width,
            self.height,
            s.videos,
            s.train_frames,
            s.val_frames,
            s.keyframes,
            s.syn_frames
        )
    }
}

/// Frames per video: YCB-Video's videos are long; small datasets still need several videos for a held-out split.
fn frames_per_video(frames: usize) -> usize {
    (frames / 8).clamp(1, 100)
}

/// Renders a dataset as [`SynthOptions`] describe it; `data_syn/` gets half as many frames as `data/`.
pub fn synth(opts: &SynthOptions, progress: &mut dyn Progress) -> Result<SynthSummary> {
    let cfg = ycb_synth::SynthConfig {
        frames: opts.frames,
        frames_per_video: frames_per_video(opts.frames),
        syn_frames: opts.frames / 2,
        seed: opts.seed,
        objects_per_frame: opts.objects_per_frame,
        classes: opts.classes,
        backgrounds: opts.backgrounds.clone(),
        ..ycb_synth::SynthConfig::small(&opts.out)
            .with_resolution(opts.width as usize, opts.height as usize)
    };
    let mut started = false;
    let summary = ycb_synth::generate(&cfg, &mut |done, total| {
        if !started {
            progress.start("synth", total as u64);
            started = true;
        }
        progress.update(done as u64, "");
    });
    progress.finish();
    let summary = summary?;
    if summary.keyframes == 0 {
        return Err(Error::invalid(
            "frames",
            opts.frames,
            "too few frames for a held-out keyframe set",
        ));
    }
    Ok(SynthSummary {
        root: opts.out.clone(),
        summary,
        width: opts.width,
        height: opts.height,
    })
}
