//! The live progress display of the long commands (`tandem run`'s
//! spinner, `eval` and `soak`, the long benches): an indicatif bar on
//! stderr with the ETA and what runs now. Log lines (the command's own
//! and, for `run`, its children's warnings) are written above it: while a
//! bar is shown it is the logger's terminal guard, which hides the bar for
//! the length of a line. When stderr is not a terminal no bar is drawn and
//! the log lines come out as they are.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::Duration;
use tandem_pipeline::logging;

pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar over `total` steps (runs, rounds) with the ETA.
    pub fn bar(total: u64) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total), draw_target());
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} ETA {eta} | {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        Self::shown(bar)
    }

    /// A bar over a wall-clock budget of `total` (soak), in seconds.
    pub fn timed(total: Duration) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total.as_secs().max(1)), draw_target());
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] ETA {eta} | {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        Self::shown(bar)
    }

    /// A spinner with a message and no total (`tandem run`).
    pub fn spinner() -> Self {
        let bar = ProgressBar::with_draw_target(None, draw_target());
        bar.set_style(ProgressStyle::default_spinner());
        Self::shown(bar)
    }

    fn shown(bar: ProgressBar) -> Self {
        if !bar.is_hidden() {
            bar.enable_steady_tick(Duration::from_millis(200));
            let b = bar.clone();
            logging::set_terminal_guard(Some(Box::new(move |f| b.suspend(f))));
        }
        Self { bar }
    }

    /// What runs now.
    pub fn set_message(&self, msg: impl Into<String>) {
        self.bar.set_message(msg.into());
    }

    pub fn inc(&self, n: u64) {
        self.bar.inc(n);
    }

    pub fn set_position(&self, pos: u64) {
        self.bar.set_position(pos);
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        logging::set_terminal_guard(None);
        self.bar.finish_and_clear();
    }
}

/// stderr when it is a terminal, else nothing (scripts and CI get the log
/// lines only).
fn draw_target() -> ProgressDrawTarget {
    if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    }
}
