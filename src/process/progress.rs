//! The progress bar of an offline `relume process`: input frames read out of the
//! recording's total, with the output frames written, the output rate and an ETA, drawn from the
//! run's live metrics ([`relume_pipeline::metrics::MetricsHandle`]) five times a second on its own
//! thread. It is drawn only when stderr is a terminal (`indicatif` hides it otherwise, so logs and
//! CI output stay clean), and never for live runs or runs with a control server.

use relume_pipeline::metrics::MetricsHandle;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// A running progress bar; [`RunProgress::finish`] (or drop) stops and clears it.
pub struct RunProgress {
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RunProgress {
    /// Starts a bar over `total` input frames (a spinner when unknown) that follows `handle`;
    /// `None` when stderr is not a terminal.
    #[must_use]
    pub fn start(handle: MetricsHandle, total: Option<u64>) -> Option<Self> {
        if !std::io::stderr().is_terminal() {
            return None;
        }
        let bar = match total {
            Some(n) => indicatif::ProgressBar::new(n),
            None => indicatif::ProgressBar::new_spinner(),
        };
        let style = indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} frames in, {msg}, ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        let done = Arc::new(AtomicBool::new(false));
        let thread = {
            let done = done.clone();
            std::thread::spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    if let Some(s) = handle.summary() {
                        let read = s.stage("source").map_or(0, |st| st.items);
                        let written = s.stage("sink").map_or(0, |st| st.items);
                        bar.set_position(read);
                        let fps = handle.latest().map_or(s.output_fps, |l| l.output_fps);
                        bar.set_message(format!("{written} written, {fps:.1} fps"));
                    }
                    std::thread::sleep(Duration::from_millis(200));
                }
                bar.finish_and_clear();
            })
        };
        Some(Self {
            done,
            thread: Some(thread),
        })
    }

    /// Stops and clears the bar.
    pub fn finish(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for RunProgress {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Input frames of an offline run that replays a recording (`None` for other sources or when the
/// recording cannot be opened; the run itself reports that error).
#[must_use]
pub fn total_frames(run: &super::RunFile) -> Option<u64> {
    let dir = run.source.recording.as_ref()?;
    relume_pipeline::recording::Recording::open(dir)
        .ok()
        .map(|r| r.len() as u64)
}
