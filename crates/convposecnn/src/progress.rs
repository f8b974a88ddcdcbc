//! Progress reporting through callbacks: libraries report, only the command-line program draws bars.

/// Receives progress of long stages (rendering, training, evaluation).
pub trait Progress {
    /// A stage of `total` steps begins.
    fn start(&mut self, stage: &str, total: u64);
    /// `done` steps of the current stage are finished; `message` says something about the latest (losses, …).
    fn update(&mut self, done: u64, message: &str);
    /// The current stage is over.
    fn finish(&mut self);
}

/// Ignores all progress.
#[derive(Debug, Default, Clone, Copy)]
pub struct Silent;

impl Progress for Silent {
    fn start(&mut self, _stage: &str, _total: u64) {}
    fn update(&mut self, _done: u64, _message: &str) {}
    fn finish(&mut self) {}
}
