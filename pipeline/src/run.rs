//! The run: stages on threads joined by bounded channels, back-pressure, drops, shutdown, accounting.
//!
//! ```text
//! source ─[frames]→ demux ─[work]→ N relight workers ─[results]→ reorder (BTreeMap by step) → sink
//! thread   bounded   thread bounded  (StepProcessor)    bounded   calling thread
//! ```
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
//!   `output = time steps - skipped` steps.

use crate::demux::{
    BasisSet, DemuxConfig, DemuxConfigError, DemuxEvent, DemuxStats, Demuxer, SkipReason,
};
use crate::image::{BufferPool, Image, Layout, PoolStats};
use crate::metrics::{Metrics, MetricsSummary};
use crate::sink::{AttrValue, OutputFrame, Sink, SinkError};
use crate::source::{BoxError, Source, SourceError, SourceInfo};
use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tracing::{debug, info, info_span, warn};

/// Relights one basis set; supplied by the `relume` crate. Called from several worker threads.
pub trait StepProcessor: Send + Sync {
    /// Output size for a stream (default: the input size).
    fn output_size(&self, info: &SourceInfo) -> (usize, usize) {
        (info.width, info.height)
    }
    /// Writes the relit image into `out` (its previous contents are unspecified: write every
    /// sample) and returns per-frame attributes for the sink.
    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError>;
}

/// What a processor returns besides the image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepOutput {
    /// Attributes for the sink (e.g. `relume.weights` as `FloatVec`, `relume.emRotation`).
    pub attributes: Vec<(String, AttrValue)>,
}

/// Offline or live scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum RunMode {
    /// Block on full queues; never drop.
    Offline,
    /// Drop the oldest item of a full queue; bounded latency.
    Live,
}

/// A shared stop request. Cloning shares the flag.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag that is not set.
    pub fn new() -> Self {
        Self::default()
    }
    /// Asks the run to stop.
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    /// Whether a stop was asked for.
    pub fn is_stopped(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
    /// Sets this flag on SIGINT and SIGTERM (a second signal of the same kind terminates at once).
    pub fn install_signal_handlers(&self) -> std::io::Result<()> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        for sig in [SIGINT, SIGTERM] {
            // Second signal: exit with status 1 even if the run is stuck.
            signal_hook::flag::register_conditional_shutdown(sig, 1, self.0.clone())?;
            signal_hook::flag::register(sig, self.0.clone())?;
        }
        Ok(())
    }
}

/// Run settings; [`RunConfig::validate`] checks them.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Offline or live.
    pub mode: RunMode,
    /// Relight worker threads, 1..=256.
    pub workers: usize,
    /// Capacity of each bounded queue, 1..=4096.
    pub queue_capacity: usize,
    /// Layout of output images handed to the processor.
    pub output_layout: Layout,
    /// Stop request.
    pub stop: StopFlag,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            mode: RunMode::Offline,
            workers: 2,
            queue_capacity: 4,
            output_layout: Layout::Planar,
            stop: StopFlag::new(),
        }
    }
}

/// A [`RunConfig`] field out of range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RunConfigError {
    /// `workers` out of range.
    #[error("run: `workers` = {value}, allowed 1..=256")]
    Workers {
        /// Value given.
        value: usize,
    },
    /// `queue_capacity` out of range.
    #[error("run: `queue_capacity` = {value}, allowed 1..=4096")]
    QueueCapacity {
        /// Value given.
        value: usize,
    },
    /// The source names a different number of conditions than the demuxer expects.
    #[error(
        "run: the source has {source_conditions} conditions, the demux config {demux_conditions}"
    )]
    ConditionsMismatch {
        /// From `SourceInfo::conditions`.
        source_conditions: usize,
        /// From `DemuxConfig::conditions`.
        demux_conditions: usize,
    },
    /// The source is unlabelled but the demuxer was told to trust labels.
    #[error("run: the source's frames are unlabelled; use PhaseSource::Tracking or ::Signature, not Labels")]
    UnlabelledSource,
    /// The processor asked for an empty output.
    #[error("run: output size {width}x{height} from the processor; both must be >= 1")]
    OutputSize {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
}

impl RunConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), RunConfigError> {
        if !(1..=256).contains(&self.workers) {
            return Err(RunConfigError::Workers {
                value: self.workers,
            });
        }
        if !(1..=4096).contains(&self.queue_capacity) {
            return Err(RunConfigError::QueueCapacity {
                value: self.queue_capacity,
            });
        }
        Ok(())
    }
}

/// Frames dropped, by where.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FrameDrops {
    /// Oldest frame dropped from a full frame queue (live).
    pub live_queue: u64,
    /// Still queued when the run stopped.
    pub at_stop: u64,
    /// In steps the demuxer skipped.
    pub skipped_steps: u64,
    /// Accepted but never in a step (warm-up at a lock loss or the end).
    pub never_stepped: u64,
    /// In steps dropped from a full work queue (live).
    pub live_work: u64,
    /// In steps dropped at a stop, or after a sink/processor error.
    pub stopped_steps: u64,
}

/// Steps skipped, by why.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct StepSkips {
    /// Demuxer: a condition missing (`SkipStep`).
    pub incomplete: u64,
    /// Demuxer: reuse too old (`ReuseLast`).
    pub stale: u64,
    /// Dropped from a full work queue (live).
    pub live_dropped: u64,
    /// Dropped at a stop or after an error.
    pub stopped: u64,
    /// Already written by an earlier run (resume).
    pub resumed: u64,
}

/// What a run did. `check_accounting` verifies the two balance equations.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Frames read from the source.
    pub input_frames: u64,
    /// Frames in written (or resumed) steps, plus tracking frames.
    pub used_frames: u64,
    /// Frames that were valid but lost (see `frame_drops`).
    pub dropped_frames: u64,
    /// Frames the demuxer rejected (duplicates, late, bad label, unlocked).
    pub rejected_frames: u64,
    /// Step numbers assigned by the demuxer.
    pub time_steps: u64,
    /// Frames written to the sink.
    pub output_frames: u64,
    /// Steps not written (see `step_skips`).
    pub skipped_steps: u64,
    /// Breakdown of `dropped_frames`.
    pub frame_drops: FrameDrops,
    /// Breakdown of `skipped_steps`.
    pub step_skips: StepSkips,
    /// Whether the run ended before the end of the stream (stop flag or error).
    pub stopped_early: bool,
    /// The demuxer's counters.
    pub demux: DemuxStats,
    /// Timing and queue depths.
    pub metrics: MetricsSummary,
    /// Output-buffer pool counters.
    pub output_pool: PoolStats,
}

/// The balance equations did not hold (a bug in the runtime).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("accounting: {what}")]
pub struct AccountingError {
    /// Which equation, with the numbers.
    pub what: String,
}

impl RunSummary {
    /// Checks `input = used + dropped + rejected` and `output = time steps - skipped`, and that the
    /// breakdowns add up.
    pub fn check_accounting(&self) -> Result<(), AccountingError> {
        let d = &self.frame_drops;
        let s = &self.step_skips;
        let checks = [
            (
                self.input_frames == self.used_frames + self.dropped_frames + self.rejected_frames,
                format!(
                    "input frames {} != used {} + dropped {} + rejected {}",
                    self.input_frames, self.used_frames, self.dropped_frames, self.rejected_frames
                ),
            ),
            (
                self.output_frames + self.skipped_steps == self.time_steps,
                format!(
                    "output frames {} != time steps {} - skipped {}",
                    self.output_frames, self.time_steps, self.skipped_steps
                ),
            ),
            (
                self.dropped_frames
                    == d.live_queue
                        + d.at_stop
                        + d.skipped_steps
                        + d.never_stepped
                        + d.live_work
                        + d.stopped_steps,
                format!("dropped frames {} != sum of {d:?}", self.dropped_frames),
            ),
            (
                self.skipped_steps
                    == s.incomplete + s.stale + s.live_dropped + s.stopped + s.resumed,
                format!("skipped steps {} != sum of {s:?}", self.skipped_steps),
            ),
        ];
        match checks.into_iter().find(|(ok, _)| !ok) {
            Some((_, what)) => Err(AccountingError { what }),
            None => Ok(()),
        }
    }
}

impl std::fmt::Display for RunSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "frames: {} in = {} used + {} dropped + {} rejected",
            self.input_frames, self.used_frames, self.dropped_frames, self.rejected_frames
        )?;
        writeln!(
            f,
            "steps:  {} out = {} time steps - {} skipped{}",
            self.output_frames,
            self.time_steps,
            self.skipped_steps,
            if self.stopped_early {
                " (stopped early)"
            } else {
                ""
            }
        )?;
        write!(f, "{}", self.metrics)
    }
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

enum SkipKind {
    Demux(SkipReason),
    LiveDrop,
    Stopped,
    Resumed,
}

enum Outcome {
    Done {
        step: u64,
        timestamp: f64,
        fresh: u32,
        image: Image<f32>,
        output: StepOutput,
    },
    Skip {
        step: u64,
        fresh: u32,
        kind: SkipKind,
    },
    Failed {
        step: u64,
        fresh: u32,
        error: BoxError,
    },
}

impl Outcome {
    fn step(&self) -> u64 {
        match self {
            Outcome::Done { step, .. }
            | Outcome::Skip { step, .. }
            | Outcome::Failed { step, .. } => *step,
        }
    }
}

#[derive(Default)]
struct Counters {
    input: AtomicU64,
    live_queue: AtomicU64,
    at_stop: AtomicU64,
}

/// Sends, blocking (offline) or dropping the oldest queued item (live). Returns the dropped item.
fn send_or_drop_oldest<T>(
    tx: &Sender<T>,
    rx: &Receiver<T>,
    mut item: T,
    live: bool,
) -> Result<Option<T>, ()> {
    if !live {
        return tx.send(item).map(|_| None).map_err(|_| ());
    }
    let mut dropped = None;
    loop {
        match tx.try_send(item) {
            Ok(()) => return Ok(dropped),
            Err(TrySendError::Disconnected(_)) => return Err(()),
            Err(TrySendError::Full(back)) => {
                item = back;
                if let Ok(old) = rx.try_recv() {
                    // At most one item per send is reported; further races drop silently
                    // only in theory: the single consumer keeps the queue from refilling.
                    if dropped.is_none() {
                        dropped = Some(old);
                    }
                }
            }
        }
    }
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
    let info = source.info();
    if let Some(names) = &info.conditions {
        if names.len() != demux.conditions {
            return Err(RunConfigError::ConditionsMismatch {
                source_conditions: names.len(),
                demux_conditions: demux.conditions,
            }
            .into());
        }
    }
    if !info.labelled && demux.phase == crate::demux::PhaseSource::Labels {
        return Err(RunConfigError::UnlabelledSource.into());
    }
    let mut demuxer = Demuxer::new(demux)?;
    let (ow, oh) = processor.output_size(&info);
    if ow == 0 || oh == 0 {
        return Err(RunConfigError::OutputSize {
            width: ow,
            height: oh,
        }
        .into());
    }
    let cap = config.queue_capacity;
    let workers = config.workers;
    let live = config.mode == RunMode::Live;
    // At most `window` steps are dispatched and not yet through the sink: this bounds the
    // reorder buffer (and output images alive) however unevenly the workers finish.
    let window = cap + workers;
    let metrics = Arc::new(Metrics::new(cap, cap, cap, window));
    let out_pool = BufferPool::<f32>::new(window + 2);
    let (tok_tx, tok_rx) = bounded::<()>(window);
    for _ in 0..window {
        tok_tx.send(()).expect("token queue has room");
    }
    let halt = Arc::new(AtomicBool::new(false));
    let counters = Counters::default();
    let completed = sink.completed_steps();
    if !completed.is_empty() {
        info!(
            steps = completed.len(),
            "run: resuming, skipping steps already written"
        );
    }
    let source_error: Mutex<Option<SourceError>> = Mutex::new(None);
    let demux_stats: Mutex<DemuxStats> = Mutex::new(DemuxStats::default());

    let (frame_tx, frame_rx) = bounded::<(crate::FrameMeta, crate::Frame)>(cap);
    let (work_tx, work_rx) = bounded::<BasisSet>(cap);
    let (res_tx, res_rx) = bounded::<(Outcome, bool)>(cap);
    let stopped = || config.stop.is_stopped() || halt.load(Ordering::SeqCst);

    let mut written = 0u64;
    let mut used_fresh = 0u64;
    let mut skips = StepSkips::default();
    let mut drops = FrameDrops::default();
    let mut failure: Option<(u64, Result<SinkError, BoxError>)> = None;

    std::thread::scope(|scope| {
        // Source.
        {
            let frame_rx = frame_rx.clone();
            let metrics = &metrics;
            let counters = &counters;
            let source_error = &source_error;
            let stopped = &stopped;
            let halt = &halt;
            let mut source = source;
            scope.spawn(move || {
                let _span = info_span!("source").entered();
                loop {
                    if stopped() {
                        debug!("source: stop requested");
                        break;
                    }
                    let t = Instant::now();
                    let next = source.next_frame();
                    metrics.source.record(t.elapsed());
                    match next {
                        Ok(Some(item)) => {
                            counters.input.fetch_add(1, Ordering::Relaxed);
                            match send_or_drop_oldest(&frame_tx, &frame_rx, item, live) {
                                Ok(Some((m, _))) => {
                                    counters.live_queue.fetch_add(1, Ordering::Relaxed);
                                    warn!(
                                        frame = m.index,
                                        "live: frame queue full, oldest frame dropped"
                                    );
                                }
                                Ok(None) => {}
                                Err(()) => break,
                            }
                            metrics.frame_queue.observe(frame_tx.len());
                        }
                        Ok(None) => {
                            info!("source: end of stream");
                            break;
                        }
                        Err(e) => {
                            warn!(error = %e, "source failed");
                            *source_error.lock().unwrap_or_else(|e| e.into_inner()) = Some(e);
                            halt.store(true, Ordering::SeqCst);
                            break;
                        }
                    }
                }
            });
        }
        // Demux.
        {
            let work_rx = work_rx.clone();
            let res_tx = res_tx.clone();
            let metrics = &metrics;
            let counters = &counters;
            let stopped = &stopped;
            let completed = &completed;
            let demux_stats = &demux_stats;
            let demuxer = &mut demuxer;
            let frame_rx = frame_rx.clone();
            let tok_tx = tok_tx.clone();
            let tok_rx = tok_rx.clone();
            scope.spawn(move || {
                let _span = info_span!("demux").entered();
                let mut events = Vec::new();
                let forward = |events: &mut Vec<DemuxEvent>| -> Result<(), ()> {
                    for ev in events.drain(..) {
                        let msg = match ev {
                            DemuxEvent::Skipped {
                                step,
                                fresh,
                                reason,
                            } => Outcome::Skip {
                                step,
                                fresh,
                                kind: SkipKind::Demux(reason),
                            },
                            DemuxEvent::Step(set) if completed.contains(&set.step) => {
                                Outcome::Skip {
                                    step: set.step,
                                    fresh: set.fresh,
                                    kind: SkipKind::Resumed,
                                }
                            }
                            DemuxEvent::Step(set) if stopped() => Outcome::Skip {
                                step: set.step,
                                fresh: set.fresh,
                                kind: SkipKind::Stopped,
                            },
                            DemuxEvent::Step(set) => {
                                // A dispatch token: blocks while `window` steps are in flight.
                                // Live: rather than wait, drop the oldest queued step and take
                                // over its token (waits only if every step is being relit).
                                if tok_rx.try_recv().is_err() {
                                    match if live { work_rx.try_recv().ok() } else { None } {
                                        Some(old) => {
                                            warn!(
                                                step = old.step,
                                                "live: falling behind, oldest queued step dropped"
                                            );
                                            res_tx
                                                .send((
                                                    Outcome::Skip {
                                                        step: old.step,
                                                        fresh: old.fresh,
                                                        kind: SkipKind::LiveDrop,
                                                    },
                                                    false,
                                                ))
                                                .map_err(|_| ())?;
                                        }
                                        None => tok_rx.recv().map_err(|_| ())?,
                                    }
                                }
                                match send_or_drop_oldest(&work_tx, &work_rx, set, live)? {
                                    Some(old) => {
                                        // The dropped step never reaches a worker: its token
                                        // goes back now.
                                        let _ = tok_tx.send(());
                                        warn!(
                                            step = old.step,
                                            "live: work queue full, oldest step dropped"
                                        );
                                        Outcome::Skip {
                                            step: old.step,
                                            fresh: old.fresh,
                                            kind: SkipKind::LiveDrop,
                                        }
                                    }
                                    None => {
                                        metrics.work_queue.observe(work_tx.len());
                                        continue;
                                    }
                                }
                            }
                        };
                        res_tx.send((msg, false)).map_err(|_| ())?;
                        metrics.result_queue.observe(res_tx.len());
                    }
                    Ok(())
                };
                for (meta, frame) in frame_rx.iter() {
                    if stopped() {
                        counters.at_stop.fetch_add(1, Ordering::Relaxed);
                        continue; // drain, so the source never blocks
                    }
                    let t = Instant::now();
                    demuxer.push(meta, Arc::new(frame), &mut events);
                    metrics.demux.record(t.elapsed());
                    if forward(&mut events).is_err() {
                        break;
                    }
                }
                demuxer.finish(&mut events);
                let _ = forward(&mut events);
                *demux_stats.lock().unwrap_or_else(|e| e.into_inner()) = *demuxer.stats();
                // Dropping work_tx ends the workers.
            });
        }
        drop(frame_rx);
        // Workers.
        for w in 0..workers {
            let work_rx = work_rx.clone();
            let res_tx = res_tx.clone();
            let metrics = &metrics;
            let stopped = &stopped;
            let processor = processor.clone();
            let out_pool = out_pool.clone();
            let layout = config.output_layout;
            scope.spawn(move || {
                let _span = info_span!("relight", worker = w).entered();
                for set in work_rx.iter() {
                    let msg = if stopped() {
                        Outcome::Skip {
                            step: set.step,
                            fresh: set.fresh,
                            kind: SkipKind::Stopped,
                        }
                    } else {
                        let mut image = out_pool.take(ow, oh, layout);
                        let t = Instant::now();
                        let r = processor.process(&set, &mut image);
                        metrics.relight.record(t.elapsed());
                        match r {
                            Ok(output) => Outcome::Done {
                                step: set.step,
                                timestamp: set.timestamp,
                                fresh: set.fresh,
                                image,
                                output,
                            },
                            Err(error) => Outcome::Failed {
                                step: set.step,
                                fresh: set.fresh,
                                error,
                            },
                        }
                    };
                    drop(set); // release the frames before waiting on the results queue
                    if res_tx.send((msg, true)).is_err() {
                        break;
                    }
                    metrics.result_queue.observe(res_tx.len());
                }
            });
        }
        drop(work_rx);
        drop(res_tx);
        drop(tok_rx);

        // Reorder buffer + sink, on this thread.
        let _span = info_span!("sink").entered();
        let mut pending: BTreeMap<u64, (Outcome, bool)> = BTreeMap::new();
        let mut next = 0u64;
        let mut handle =
            |o: Outcome, failure: &mut Option<(u64, Result<SinkError, BoxError>)>| match o {
                Outcome::Done {
                    step,
                    timestamp,
                    fresh,
                    image,
                    output,
                } => {
                    if failure.is_some() {
                        skips.stopped += 1;
                        drops.stopped_steps += fresh as u64;
                        return;
                    }
                    let frame = OutputFrame {
                        step,
                        sequence: written,
                        timestamp,
                        image: &image,
                        attributes: &output.attributes,
                    };
                    let t = Instant::now();
                    let r = sink.write(&frame);
                    metrics.sink.record(t.elapsed());
                    match r {
                        Ok(()) => {
                            written += 1;
                            used_fresh += fresh as u64;
                        }
                        Err(e) => {
                            warn!(step, error = %e, "sink failed; stopping");
                            halt.store(true, Ordering::SeqCst);
                            skips.stopped += 1;
                            drops.stopped_steps += fresh as u64;
                            *failure = Some((step, Ok(e)));
                        }
                    }
                }
                Outcome::Skip { fresh, kind, .. } => match kind {
                    SkipKind::Demux(SkipReason::Incomplete) => skips.incomplete += 1,
                    SkipKind::Demux(SkipReason::Stale) => skips.stale += 1,
                    SkipKind::LiveDrop => {
                        skips.live_dropped += 1;
                        drops.live_work += fresh as u64;
                    }
                    SkipKind::Stopped => {
                        skips.stopped += 1;
                        drops.stopped_steps += fresh as u64;
                    }
                    SkipKind::Resumed => {
                        skips.resumed += 1;
                        used_fresh += fresh as u64;
                    }
                },
                Outcome::Failed { step, fresh, error } => {
                    skips.stopped += 1;
                    drops.stopped_steps += fresh as u64;
                    if failure.is_none() {
                        warn!(step, error = %error, "relighting failed; stopping");
                        halt.store(true, Ordering::SeqCst);
                        *failure = Some((step, Err(error)));
                    }
                }
            };
        // Results with an image waiting in the buffer (skip notices are not counted: they
        // hold no image, and only live mode can queue many of them).
        let mut images_waiting = 0usize;
        for (o, token) in res_rx.iter() {
            let step = o.step();
            if matches!(o, Outcome::Done { .. }) {
                images_waiting += 1;
                metrics.reorder.observe(images_waiting);
            }
            pending.insert(step, (o, token));
            while let Some((o, token)) = pending.remove(&next) {
                if matches!(o, Outcome::Done { .. }) {
                    images_waiting -= 1;
                }
                handle(o, &mut failure);
                if token {
                    let _ = tok_tx.send(());
                }
                next += 1;
            }
        }
        // All senders gone: anything left has a hole before it (cannot happen when every step
        // reports); hand it on in order anyway.
        if !pending.is_empty() {
            warn!(
                waiting = pending.len(),
                next, "run: reorder buffer had gaps at the end"
            );
        }
        for (_, (o, _)) in std::mem::take(&mut pending) {
            handle(o, &mut failure);
        }
    });

    // Skips of the demuxer are counted from its own stats as a cross-check of the messages.
    let ds = *demux_stats.lock().unwrap_or_else(|e| e.into_inner());
    drops.skipped_steps = ds.fresh_skipped;
    drops.never_stepped = ds.never_stepped;
    drops.live_queue = counters.live_queue.load(Ordering::Relaxed);
    drops.at_stop = counters.at_stop.load(Ordering::Relaxed);
    let source_error = source_error.into_inner().unwrap_or_else(|e| e.into_inner());
    let stopped_early = config.stop.is_stopped() || failure.is_some() || source_error.is_some();
    let dropped_frames = drops.live_queue
        + drops.at_stop
        + drops.skipped_steps
        + drops.never_stepped
        + drops.live_work
        + drops.stopped_steps;
    let skipped_steps =
        skips.incomplete + skips.stale + skips.live_dropped + skips.stopped + skips.resumed;
    let mut summary = RunSummary {
        input_frames: counters.input.load(Ordering::Relaxed),
        used_frames: used_fresh + ds.tracking,
        dropped_frames,
        rejected_frames: ds.rejected(),
        time_steps: ds.steps,
        output_frames: written,
        skipped_steps,
        frame_drops: drops,
        step_skips: skips,
        stopped_early,
        demux: ds,
        metrics: metrics.summary(workers),
        output_pool: out_pool.stats(),
    };
    if failure.is_none() && source_error.is_none() {
        if let Err(e) = sink.finish() {
            failure = Some((next_step_for_finish(&summary), Ok(e)));
        }
    }
    summary.metrics = metrics.summary(workers);
    info!(
        input = summary.input_frames,
        used = summary.used_frames,
        dropped = summary.dropped_frames,
        rejected = summary.rejected_frames,
        steps = summary.time_steps,
        output = summary.output_frames,
        skipped = summary.skipped_steps,
        "run finished"
    );
    if let Some(e) = source_error {
        return Err(RunError::Source {
            frames_read: summary.input_frames,
            source: e,
            summary: Box::new(summary),
        });
    }
    match failure {
        None => Ok(summary),
        Some((step, Ok(source))) => Err(RunError::Sink {
            step,
            source,
            summary: Box::new(summary),
        }),
        Some((step, Err(source))) => Err(RunError::Process {
            step,
            source,
            summary: Box::new(summary),
        }),
    }
}

fn next_step_for_finish(s: &RunSummary) -> u64 {
    s.time_steps
}
