//! `convposecnn synth`: the ycb-synth generators behind the command line, in either layout.

use crate::error::{Error, Result};
use crate::options::{DatasetFormat, SynthOptions};
use crate::progress::Progress;
use std::path::PathBuf;

/// What a synthesis run wrote.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    /// The dataset root.
    pub root: PathBuf,
    /// The generator's counts, in the layout written.
    pub written: SynthWritten,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
}

/// The counts of the layout a synthesis run wrote.
#[derive(Debug, Clone)]
pub enum SynthWritten {
    /// YCB-Video's layout (`ycb_synth::generate`).
    Ycb(ycb_synth::Summary),
    /// The BOP layout (`ycb_synth::generate_bop`).
    Bop(ycb_synth::BopSummary),
}

impl std::fmt::Display for SynthSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (root, w, h) = (self.root.display(), self.width, self.height);
        match &self.written {
            SynthWritten::Ycb(s) => write!(
                f,
                "wrote {root} at {w}x{h}: {} videos, {} train, {} val ({} keyframes) and {} data_syn frames",
                s.videos, s.train_frames, s.val_frames, s.keyframes, s.syn_frames
            ),
            SynthWritten::Bop(s) => write!(
                f,
                "wrote {root} in the BOP layout at {w}x{h}: {train}/ ({} scenes, {} images), \
                 {test}/ ({} scenes, {} images, {} BOP19 targets), models/ and models_eval/ \
                 ({} objects), camera.json, test_targets_bop19.json",
                s.train_scenes,
                s.train_images,
                s.test_scenes,
                s.test_images,
                s.targets,
                s.objects,
                train = ycb_synth::BOP_TRAIN_SPLIT,
                test = ycb_synth::BOP_TEST_SPLIT,
            ),
        }
    }
}

/// Frames per video: YCB-Video's videos are long; small datasets still need several videos for a held-out split.
fn frames_per_video(frames: usize) -> usize {
    (frames / 8).clamp(1, 100)
}

/// Renders a dataset as [`SynthOptions`] describe it, in `opts.format`'s layout. In YCB-Video's,
/// `data_syn/` gets half as many frames as `data/`; the BOP layout has no such frames, and its
/// `train_pbr/` and `test/` scenes are the YCB layout's training and held-out videos.
pub fn synth(opts: &SynthOptions, progress: &mut dyn Progress) -> Result<SynthSummary> {
    let cfg = ycb_synth::SynthConfig {
        frames: opts.frames,
        frames_per_video: frames_per_video(opts.frames),
        syn_frames: match opts.format {
            DatasetFormat::Ycb => opts.frames / 2,
            DatasetFormat::Bop => 0,
        },
        seed: opts.seed,
        objects_per_frame: opts.objects_per_frame,
        classes: opts.classes,
        backgrounds: opts.backgrounds.clone(),
        ..ycb_synth::SynthConfig::small(&opts.out)
            .with_resolution(opts.width as usize, opts.height as usize)
    };
    let mut report = reporter(progress, "synth");
    let written = match opts.format {
        DatasetFormat::Ycb => ycb_synth::generate(&cfg, &mut report).map(SynthWritten::Ycb),
        DatasetFormat::Bop => ycb_synth::generate_bop(&cfg, &mut report).map(SynthWritten::Bop),
    };
    drop(report);
    progress.finish();
    let written = written?;
    if let SynthWritten::Ycb(summary) = &written
        && summary.keyframes == 0
    {
        return Err(Error::invalid(
            "frames",
            opts.frames,
            "too few frames for a held-out keyframe set",
        ));
    }
    Ok(SynthSummary {
        root: opts.out.clone(),
        written,
        width: opts.width,
        height: opts.height,
    })
}

/// `synth --models-of DATASET`: renders of a BOP dataset's own models, written as a new split of
/// that dataset (`ycb_synth::render_models`).
pub fn render_dataset_models(
    cfg: &ycb_synth::ModelRenderConfig,
    progress: &mut dyn Progress,
) -> Result<ycb_synth::ModelRenderSummary> {
    let mut report = reporter(progress, "render");
    let summary = ycb_synth::render_models(cfg, &mut report);
    drop(report);
    progress.finish();
    Ok(summary?)
}

/// A generator's `progress(done, total)` callback on `progress`: started, as `what`, at the first call.
fn reporter<'a>(progress: &'a mut dyn Progress, what: &'a str) -> impl FnMut(usize, usize) + 'a {
    let mut started = false;
    move |done, total| {
        if !started {
            progress.start(what, total as u64);
            started = true;
        }
        progress.update(done as u64, "");
    }
}
