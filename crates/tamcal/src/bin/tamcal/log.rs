//! What the commands say on stderr: warnings, notes, detail and progress bars.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use tamcal::dataset::SkippedRows;

pub struct Log {
    pub quiet: bool,
    pub verbose: u8,
}

impl Log {
    pub fn warn(&self, msg: &str) {
        if !self.quiet {
            eprintln!("warning: {msg}");
        }
    }
    /// Advice that puts no result in doubt.
    pub fn note(&self, msg: &str) {
        if !self.quiet {
            eprintln!("note: {msg}");
        }
    }
    pub fn info(&self, msg: &str) {
        if !self.quiet {
            eprintln!("{msg}");
        }
    }
    pub fn detail(&self, msg: &str) {
        if !self.quiet && self.verbose > 0 {
            eprintln!("{msg}");
        }
    }
    /// A counter for work of unknown length (rows of a streamed file).
    pub fn spinner(&self, what: &str) -> ProgressBar {
        if self.quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{msg}: {pos} {elapsed}").expect("valid template"),
        );
        bar.set_message(what.to_string());
        bar
    }

    pub fn progress(&self, len: u64, what: &str) -> ProgressBar {
        if self.quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_message(what.to_string());
        bar
    }
}

/// Warns of the rows a read passed over, if any: how many, and the first errors.
pub fn warn_skipped(log: &Log, path: &str, skipped: &SkippedRows) {
    if skipped.count == 0 {
        return;
    }
    let more = if skipped.count > skipped.first.len() {
        "\n  …"
    } else {
        ""
    };
    log.warn(&format!(
        "--skip-bad-rows passed over {} row{} of {path} that could not be read:\n  {}{more}",
        skipped.count,
        if skipped.count == 1 { "" } else { "s" },
        skipped.first.join("\n  ")
    ));
}
