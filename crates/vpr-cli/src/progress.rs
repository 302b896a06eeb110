//! Progress bars on stderr for work longer than a second, hidden under `--quiet`.

use std::sync::Mutex;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use vpr_project::download::Progress;

/// A bar of `len` steps labelled `what`; hidden when `quiet` or when stderr is not a terminal.
pub fn bar(len: u64, what: &str, quiet: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(
        Some(len),
        if quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        },
    );
    let style = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    bar.set_style(style);
    bar.set_message(what.to_owned());
    bar
}

/// The pipeline's observer on the command line: a bar per stage and summary lines on stderr,
/// neither under `--quiet`.
pub struct Bars {
    /// Show nothing.
    pub quiet: bool,
}

/// One stage's bar.
struct StageBar(ProgressBar);

impl vpr_pipeline::Progress for StageBar {
    fn inc(&self) {
        self.0.inc(1);
    }

    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl vpr_pipeline::Observer for Bars {
    fn start(&self, len: u64, label: &str) -> Box<dyn vpr_pipeline::Progress> {
        Box::new(StageBar(bar(len, label, self.quiet)))
    }

    fn say(&self, line: &str) {
        if !self.quiet {
            eprintln!("{line}");
        }
    }
}

/// A byte-counting bar per download, shown while an archive arrives.
pub struct Downloads {
    quiet: bool,
    current: Mutex<Option<(String, ProgressBar)>>,
}

impl Downloads {
    /// No bar yet; `quiet` hides every bar.
    pub fn new(quiet: bool) -> Self {
        Downloads {
            quiet,
            current: Mutex::new(None),
        }
    }

    /// Shows that `file` has `p.done` of `p.total` bytes, starting its bar when it is new.
    pub fn update(&self, file: &str, p: Progress) {
        let mut current = self.current.lock().unwrap_or_else(|e| e.into_inner());
        if current.as_ref().is_none_or(|(f, _)| f != file) {
            if let Some((_, old)) = current.take() {
                old.finish_and_clear();
            }
            let target = if self.quiet {
                ProgressDrawTarget::hidden()
            } else {
                ProgressDrawTarget::stderr()
            };
            let bar = ProgressBar::with_draw_target(p.total, target);
            let style = ProgressStyle::with_template(
                "{msg} [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec} {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_message(format!("downloading {file}"));
            *current = Some((file.to_owned(), bar));
        }
        if let Some((_, bar)) = current.as_ref() {
            if let Some(total) = p.total {
                bar.set_length(total);
            }
            bar.set_position(p.done);
        }
    }

    /// Clears the bar of the last download.
    pub fn finish(&self) {
        let mut current = self.current.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, bar)) = current.take() {
            bar.finish_and_clear();
        }
    }
}
