//! The run: stages on threads joined by bounded channels, back-pressure, drops, shutdown, accounting.
//!
//! ```text
//! source ─[frames]→ dispatch ─[work]→ N relight workers ─[results]→ reorder (BTreeMap by step) → sink
//! thread   bounded  (demuxer)  bounded  (StepProcessor)    bounded   calling thread
//! ```
//!
//! One file per job: [`config`](RunConfig) (settings and their checks), `shared` (the `&Shared`
//! state every stage gets, and the messages), `queue` (blocking or drop-oldest sends),
//! `source_stage`, `dispatch`, `worker`, `sink_stage` (one function per stage), `reorder` (step
//! order restored in one place), `entry_times` (latency stamps) and `summary` (the accounting).
//!
//! * **Offline** ([`RunMode::Offline`]) blocks on full queues and never drops work: a slow sink
//!   slows the source. Memory is bounded by the queue capacities.
//! * **Live** ([`RunMode::Live`]) keeps latency bounded: when a queue is full the *oldest* item is
//!   dropped (a frame, or a whole basis set), counted and logged.
//! * Every step number the demuxer assigns reaches the reorder buffer exactly once, as a result or
//!   as a skip notice, so the buffer can emit in step order even when workers finish out of order.
//! * Shutdown: at the end of the stream; when the shared [`StopFlag`] is set (SIGINT/SIGTERM via
//!   [`StopFlag::install_signal_handlers`]): the source stops, queued work is dropped and counted,
//!   finished frames are written; on a sink error: the run stops with [`RunError::Sink`] naming
//!   the step, and every earlier step has been written.
//! * Accounting ([`RunSummary::check_accounting`]): `input = used + dropped + rejected` frames and
//!   `output = time steps - skipped` steps. Each stage counts what it did in its own tally and
//!   returns it when its thread ends; the summary is built from the joined tallies (and the
//!   demuxer's counters after `finish`), so no count is read while a thread can still change it.
//! * Latency ([`crate::metrics::LatencySummary`] in the summary's metrics): per written frame,
//!   from its step's first fresh frame leaving the source to the sink finishing the write.

mod config;
mod dispatch;
mod entry_times;
mod queue;
mod reorder;
mod shared;
mod sink_stage;
mod source_stage;
mod summary;
mod worker;
mod ycc;

pub use config::{RunConfig, RunConfigError, RunMode, StopFlag};
pub use summary::{AccountingError, FrameDrops, RunSummary, StepSkips};
pub use ycc::Ycc420Summary;

use crate::demux::{BasisSet, DemuxConfig, DemuxConfigError, Demuxer};
use crate::image::Image;
use crate::sink::{AttrValue, Encode8, Sink, SinkError};
use crate::source::{BoxError, Source, SourceError, SourceInfo};
use shared::Shared;
use sink_stage::Failure;
use std::sync::Arc;
use std::thread::ScopedJoinHandle;
use tracing::info;

/// Relights one basis set; supplied by the `relume` crate. Called from several worker threads.
pub trait StepProcessor: Send + Sync {
    /// Output size for a stream (default: the input size).
    fn output_size(&self, info: &SourceInfo) -> (usize, usize) {
        (info.width, info.height)
    }
    /// Writes the relit image into `out` (its previous contents are unspecified: write every
    /// sample) and returns per-frame attributes for the sink.
    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError>;
    /// Whether this processor can relight steps from the frames' 4:2:0 detail forms straight to
    /// 8-bit planes ([`StepProcessor::process_ycc420`]); `Err(reason)` (logged) when it cannot.
    /// Asked once, before the run. Default: it cannot.
    fn ycc420_support(&self) -> Result<(), String> {
        Err("the step processor relights RGB only".into())
    }
    /// Relights `set` from its frames' detail forms ([`Image::detail`]) and encodes the result
    /// with `enc` as full-range BT.709 Y'CbCr 4:2:0 planes into `out` (resized to fit), or
    /// declines this step (the run then calls [`StepProcessor::process`]).
    fn process_ycc420(
        &self,
        set: &BasisSet,
        enc: &Encode8,
        out: &mut Vec<u8>,
    ) -> Result<Ycc420Step, BoxError> {
        let _ = (set, enc, out);
        Ok(Ycc420Step::NeedsRgb("not supported".into()))
    }
}

/// What [`StepProcessor::process_ycc420`] did with a step.
#[derive(Debug, Clone, PartialEq)]
pub enum Ycc420Step {
    /// The planes are written.
    Encoded(StepOutput),
    /// This step needs the RGB path; why.
    NeedsRgb(String),
}

/// What a processor returns besides the image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepOutput {
    /// Attributes for the sink (e.g. `relume.weights` as `FloatVec`, `relume.emRotation`).
    pub attributes: Vec<(String, AttrValue)>,
}

/// Why a run failed. Runtime variants carry the summary up to the failure.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// Bad run settings.
    #[error(transparent)]
    Config(#[from] RunConfigError),
    /// Bad demux settings.
    #[error(transparent)]
    Demux(#[from] DemuxConfigError),
    /// The source failed after `frames_read` frames.
    #[error("source failed after {frames_read} frames: {source}")]
    Source {
        /// Frames read before the failure.
        frames_read: u64,
        /// Cause.
        source: SourceError,
        /// Summary so far.
        summary: Box<RunSummary>,
    },
    /// The processor failed on a step.
    #[error("relighting step {step} failed: {source}")]
    Process {
        /// Step.
        step: u64,
        /// Cause.
        source: BoxError,
        /// Summary so far.
        summary: Box<RunSummary>,
    },
    /// The sink failed writing a step; every earlier step was written.
    #[error("writing step {step} failed: {source}")]
    Sink {
        /// Step.
        step: u64,
        /// Cause.
        source: SinkError,
        /// Summary so far.
        summary: Box<RunSummary>,
    },
}

impl RunError {
    /// The run summary, for runtime failures.
    pub fn summary(&self) -> Option<&RunSummary> {
        match self {
            RunError::Source { summary, .. }
            | RunError::Process { summary, .. }
            | RunError::Sink { summary, .. } => Some(summary),
            _ => None,
        }
    }
}

fn join<T>(h: ScopedJoinHandle<'_, T>) -> T {
    h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))
}

/// Runs a source through demux, relighting and a sink until the end of the stream, a stop, or an
/// error. Blocks the calling thread (which runs the reorder buffer and the sink).
pub fn run(
    source: Box<dyn Source>,
    demux: DemuxConfig,
    processor: Arc<dyn StepProcessor>,
    mut sink: Box<dyn Sink>,
    config: RunConfig,
) -> Result<RunSummary, RunError> {
    config.validate()?;
    let out_size = config::check_inputs(&source.info(), &demux, processor.as_ref())?;
    let period = demux.period();
    let demuxer = Demuxer::new(demux)?;
    let completed = sink.completed_steps();
    if !completed.is_empty() {
        info!(
            steps = completed.len(),
            "run: resuming, skipping steps already written"
        );
    }
    let ycc = ycc::decide(
        &source.info(),
        out_size,
        sink.as_ref(),
        processor.as_ref(),
        config.queue_capacity,
    );
    let ycc_off = ycc.as_ref().err().cloned();
    let (sh, tx, results) = Shared::new(&config, processor, out_size, completed, period, ycc.ok());
    config.metrics.attach(sh.metrics.clone(), config.workers);
    let (src, disp, workers, mut snk) = std::thread::scope(|scope| {
        let sh = &sh;
        // Live metrics once a second until the sink stage is done.
        let (live_done, live_rx) = crossbeam_channel::bounded::<()>(0);
        let (handle, n) = (&config.metrics, config.workers);
        let live = scope.spawn(move || {
            crate::metrics::report_every(
                std::time::Duration::from_secs(1),
                &sh.metrics,
                n,
                handle,
                &live_rx,
            )
        });
        let frames = tx.frames;
        let src = scope.spawn(move || source_stage::source_stage(sh, source, frames));
        let (work, res) = (tx.work, tx.results.clone());
        let disp = scope.spawn(move || dispatch::dispatch_stage(sh, demuxer, work, res));
        let workers: Vec<_> = (0..config.workers)
            .map(|w| {
                let res = tx.results.clone();
                scope.spawn(move || worker::worker_stage(sh, w, res))
            })
            .collect();
        drop(tx.results);
        let snk = sink_stage::sink_stage(sh, sink.as_mut(), results);
        drop(live_done);
        join(live);
        let workers = workers
            .into_iter()
            .map(join)
            .fold(worker::WorkerTally::default(), |a, b| worker::WorkerTally {
                lost_steps: a.lost_steps + b.lost_steps,
                lost_fresh: a.lost_fresh + b.lost_fresh,
            });
        (join(src), join(disp), workers, snk)
    });
    if snk.failure.is_none() && src.error.is_none() {
        if let Err(error) = sink.finish() {
            snk.failure = Some(Failure::Sink {
                step: disp.demux.steps,
                error,
            });
        }
    }
    let tallies = summary::Tallies {
        source: &src,
        dispatch: &disp,
        workers,
        sink: &snk,
    };
    let mut summary = summary::assemble(
        tallies,
        sh.metrics.summary(config.workers),
        sh.out_pool.stats(),
    );
    summary.ycc420.off_reason = ycc_off;
    summary.ycc420.steps_rgb = sh.ycc.as_ref().map_or(0, |y| {
        y.rgb_steps.load(std::sync::atomic::Ordering::Relaxed)
    });
    conclude(summary, src.error, snk.failure)
}

/// Logs the summary and turns the first failure into the run's error.
fn conclude(
    summary: RunSummary,
    source_error: Option<SourceError>,
    failure: Option<Failure>,
) -> Result<RunSummary, RunError> {
    info!(
        input = summary.input_frames,
        used = summary.used_frames,
        dropped = summary.dropped_frames,
        rejected = summary.rejected_frames,
        steps = summary.time_steps,
        output = summary.output_frames,
        skipped = summary.skipped_steps,
        latency_p99_ms = summary.metrics.latency.p99_ms,
        "run finished"
    );
    let summary = Box::new(summary);
    if let Some(source) = source_error {
        return Err(RunError::Source {
            frames_read: summary.input_frames,
            source,
            summary,
        });
    }
    match failure {
        None => Ok(*summary),
        Some(Failure::Sink { step, error }) => Err(RunError::Sink {
            step,
            source: error,
            summary,
        }),
        Some(Failure::Process { step, error }) => Err(RunError::Process {
            step,
            source: error,
            summary,
        }),
    }
}
