//! Progress bars of the long offline commands: `relume capture` (frames rendered and
//! written), `relume simulate` (OLAT rows rendered, then files written) and `relume report`
//! (sections). Each is an `indicatif` bar with an ETA, drawn only when stderr is a terminal, so
//! logs, pipes and CI output stay clean; [`Progress::hidden`] draws nothing. `relume process` has
//! its own bar, driven by the run's live metrics (`process/progress.rs`).

use std::io::IsTerminal;

/// A progress bar over a known number of items, or nothing when stderr is not a terminal.
/// Cheap to clone and safe to advance from several threads.
#[derive(Clone, Default)]
pub struct Progress(Option<indicatif::ProgressBar>);

impl Progress {
    /// A bar over `total` items of `what` ("frames written", "OLAT rows", …, the message until
    /// [`Progress::restart`] or [`Progress::message`] changes it), titled `title`; hidden when
    /// stderr is not a terminal.
    #[must_use]
    pub fn new(total: u64, title: &str, what: &str) -> Self {
        if !std::io::stderr().is_terminal() {
            return Self::hidden();
        }
        let bar = indicatif::ProgressBar::new(total);
        let template = format!(
            "{title} {{spinner}} [{{elapsed_precise}}] {{wide_bar}} {{pos}}/{{len}} {{msg}}, ETA {{eta}}"
        );
        if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
            bar.set_style(style);
        }
        bar.set_message(what.to_string());
        Self(Some(bar))
    }

    /// A bar that draws nothing.
    #[must_use]
    pub fn hidden() -> Self {
        Self(None)
    }

    /// Whether the bar is drawn.
    #[must_use]
    pub fn is_drawn(&self) -> bool {
        self.0.is_some()
    }

    /// Advances by `n` items.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.0 {
            b.inc(n);
        }
    }

    /// Starts over at 0 of `total` items of a new phase, with `message`.
    pub fn restart(&self, total: u64, message: &str) {
        if let Some(b) = &self.0 {
            b.set_position(0);
            b.set_length(total);
            b.set_message(message.to_string());
        }
    }

    /// Sets the message shown after the count.
    pub fn message(&self, message: &str) {
        if let Some(b) = &self.0 {
            b.set_message(message.to_string());
        }
    }

    /// Clears the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.0 {
            b.finish_and_clear();
        }
    }
}
