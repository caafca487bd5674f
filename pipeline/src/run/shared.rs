//! The state every stage of a run shares by `&Shared`: the queue ends that stay open for the
//! whole run (receivers, the dispatch-token queue), the stop and halt flags, the metrics, the
//! output-buffer pool and the processor; and the messages that travel between the stages.
//!
//! Senders are *not* shared: each stage owns the sending ends it feeds, so a stage's queue closes
//! when the stage upstream of it returns, and the stages end in order (source, dispatch, workers,
//! sink) without an extra end-of-stream message.

use super::{RunConfig, StepOutput, StepProcessor, StopFlag};
use crate::demux::{BasisSet, SkipReason};
use crate::frame::FrameMeta;
use crate::image::{BufferPool, Frame, Image, Layout, PooledVec};
use crate::metrics::Metrics;
use crate::source::BoxError;
use crossbeam_channel::{bounded, Receiver, Sender};
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// A frame as the source stage hands it on, with the time the source returned it.
pub(super) struct Arrival {
    pub meta: FrameMeta,
    pub frame: Frame,
    pub entered: Instant,
}

/// A basis set on its way to a worker, with the time its first (non-reused) frame entered.
pub(super) struct Job {
    pub set: BasisSet,
    pub entered: Instant,
}

/// Why a step reaches the sink stage without an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SkipKind {
    /// The demuxer skipped it.
    Demux(SkipReason),
    /// Dropped from a full work queue (live).
    LiveDrop,
    /// Dropped at a stop or after an error.
    Stopped,
    /// Written by an earlier run.
    Resumed,
}

/// What became of one step number.
pub(super) enum Outcome {
    Done {
        timestamp: f64,
        fresh: u32,
        entered: Instant,
        image: Relit,
        output: StepOutput,
    },
    Skip {
        fresh: u32,
        kind: SkipKind,
    },
    Failed {
        fresh: u32,
        error: BoxError,
    },
}

/// A finished step's frame: linear RGB, or 4:2:0 planes already encoded (the detail-form path).
pub(super) enum Relit {
    Rgb(Image<f32>),
    Ycc420(PooledVec<u8>),
}

/// One message to the sink stage: every step number arrives exactly once.
pub(super) struct Msg {
    pub step: u64,
    pub outcome: Outcome,
    /// Whether the step holds a dispatch token (returned when the step leaves the reorder
    /// buffer).
    pub token: bool,
}

/// Shared by every stage.
pub(super) struct Shared {
    /// Live (drop the oldest) or offline (block).
    pub live: bool,
    pub stop: StopFlag,
    /// Set by a stage that failed (source, processor, sink).
    halt: AtomicBool,
    pub metrics: Arc<Metrics>,
    /// source → dispatch (the source drops the oldest from it in live mode).
    pub frames_rx: Receiver<Arrival>,
    /// dispatch → workers (dispatch drops the oldest from it in live mode).
    pub work_rx: Receiver<Job>,
    /// Dispatch tokens: at most `window` steps between dispatch and the sink.
    pub tokens_tx: Sender<()>,
    pub tokens_rx: Receiver<()>,
    /// Steps already written (resume).
    pub completed: BTreeSet<u64>,
    pub processor: Arc<dyn StepProcessor>,
    pub out_pool: BufferPool<f32>,
    pub out_size: (usize, usize),
    pub out_layout: Layout,
    /// Schedule period in frames (sizes the entry-time table).
    pub period: usize,
    /// The 4:2:0 detail-form path, when the run takes it.
    pub ycc: Option<super::ycc::YccPath>,
}

/// The sending ends, handed to the stages that own them.
pub(super) struct Senders {
    pub frames: Sender<Arrival>,
    pub work: Sender<Job>,
    pub results: Sender<Msg>,
}

impl Shared {
    /// The shared state, the senders, and the result receiver (for the sink stage).
    pub fn new(
        config: &RunConfig,
        processor: Arc<dyn StepProcessor>,
        out_size: (usize, usize),
        completed: BTreeSet<u64>,
        period: usize,
        ycc: Option<super::ycc::YccPath>,
    ) -> (Self, Senders, Receiver<Msg>) {
        let cap = config.queue_capacity;
        // At most `window` steps are dispatched and not yet through the sink: this bounds the
        // reorder buffer (and output images alive) however unevenly the workers finish.
        let window = cap + config.workers;
        let (frames_tx, frames_rx) = bounded(cap);
        let (work_tx, work_rx) = bounded(cap);
        let (res_tx, res_rx) = bounded(cap);
        let (tokens_tx, tokens_rx) = bounded(window);
        for _ in 0..window {
            tokens_tx.send(()).expect("token queue has room");
        }
        let shared = Self {
            live: config.mode == super::RunMode::Live,
            stop: config.stop.clone(),
            halt: AtomicBool::new(false),
            metrics: Arc::new(Metrics::new(cap, cap, cap, window)),
            frames_rx,
            work_rx,
            tokens_tx,
            tokens_rx,
            completed,
            processor,
            out_pool: BufferPool::new(window + 2),
            out_size,
            out_layout: config.output_layout,
            period,
            ycc,
        };
        let senders = Senders {
            frames: frames_tx,
            work: work_tx,
            results: res_tx,
        };
        (shared, senders, res_rx)
    }

    /// Whether the run should wind down (a stop request, or a stage failed).
    pub fn stopped(&self) -> bool {
        self.stop.is_stopped() || self.halt.load(Ordering::SeqCst)
    }

    /// Makes every stage wind down after a failure.
    pub fn halt(&self) {
        self.halt.store(true, Ordering::SeqCst);
    }

    /// Gives a dispatch token back (a step left the pipeline). The token queue holds `window`
    /// tokens and at most `window` are out, so this never blocks.
    pub fn return_token(&self) {
        let _ = self.tokens_tx.try_send(());
    }
}
