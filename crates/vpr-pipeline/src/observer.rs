//! How a long stage tells its caller what it does: a progress count per stage and summary lines.
//! The library draws nothing itself; the command line shows bars and lines on stderr.

pub use vpr_descriptors::learn::Progress;

/// Receives what the pipeline reports while it runs.
pub trait Observer: Send + Sync {
    /// A stage of `len` steps called `label` starts.
    fn start(&self, len: u64, label: &str) -> Box<dyn Progress>;
    /// A line worth telling the user (what was learned, from how much).
    fn say(&self, line: &str);
}

/// An observer that shows nothing and logs the summary lines at `info` level.
#[derive(Debug, Default, Clone, Copy)]
pub struct Silent;

impl Progress for Silent {
    fn inc(&self) {}
    fn finish(&self) {}
}

impl Observer for Silent {
    fn start(&self, _len: u64, _label: &str) -> Box<dyn Progress> {
        Box::new(Silent)
    }

    fn say(&self, line: &str) {
        tracing::info!("{line}");
    }
}
