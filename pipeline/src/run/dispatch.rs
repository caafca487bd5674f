//! The dispatch stage: feeds frames to the demuxer and hands each step it makes on — a basis set
//! to the workers (under a dispatch token), or a skip notice straight to the sink stage (demuxer
//! skips, steps already written, steps made after a stop). Live, a full work queue loses its
//! oldest step, which becomes a skip notice too, so every step number reaches the sink stage once;
//! and a live dispatcher never waits on the stages after it (no token: the new step is dropped; a
//! full results queue: the notice waits in a local queue), so it keeps draining the frame queue.
//!
//! Frames arriving after a stop are counted (`at_stop`) and discarded, so the source never blocks.
//! The demuxer's counters are returned with the stage's own tally once the demuxer has finished,
//! so the summary never sees a demuxer still holding frames.

use super::entry_times::EntryTimes;
use super::queue::{send_or_drop_oldest, Disconnected};
use super::shared::{Job, Msg, Outcome, Shared, SkipKind};
use crate::demux::{BasisSet, DemuxEvent, DemuxStats, Demuxer};
use crossbeam_channel::{RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing::{info_span, warn};

/// How often a live dispatcher with skip notices pending retries them while no frame arrives.
const PENDING_RETRY: Duration = Duration::from_millis(2);

/// What the dispatch stage did.
#[derive(Debug, Default)]
pub(super) struct DispatchTally {
    /// Frames discarded because the run was stopping.
    pub at_stop: u64,
    /// Steps (and their fresh frames) that could not be handed on (the sink stage was gone).
    pub lost_steps: u64,
    pub lost_fresh: u64,
    /// The demuxer's counters after `finish`.
    pub demux: DemuxStats,
}

struct Dispatcher<'a> {
    sh: &'a Shared,
    work: Sender<Job>,
    results: Sender<Msg>,
    times: EntryTimes,
    tally: DispatchTally,
    /// Live: skip notices the results queue had no room for, oldest first. A live dispatcher
    /// never waits on the sink stage (a blocked send stopped it draining the frame queue for a
    /// whole sink write); they go out as room appears, before anything new, and all of them
    /// before the stage ends. The reorder buffer takes notices in any order.
    pending: std::collections::VecDeque<Msg>,
}

/// Runs the dispatch stage until the frame queue closes; `work` closes when this returns.
pub(super) fn dispatch_stage(
    sh: &Shared,
    mut demuxer: Demuxer,
    work: Sender<Job>,
    results: Sender<Msg>,
) -> DispatchTally {
    let _span = info_span!("demux").entered();
    let mut d = Dispatcher {
        sh,
        work,
        results,
        times: EntryTimes::new(sh.period),
        tally: DispatchTally::default(),
        pending: std::collections::VecDeque::new(),
    };
    let mut events = Vec::new();
    loop {
        // With notices pending, wake up every few ms to send them even when no frame comes (a
        // stalled camera), so the reorder buffer is not left waiting for a skipped step.
        let a = if d.pending.is_empty() {
            match sh.frames_rx.recv() {
                Ok(a) => a,
                Err(_) => break,
            }
        } else {
            match sh.frames_rx.recv_timeout(PENDING_RETRY) {
                Ok(a) => a,
                Err(RecvTimeoutError::Timeout) => {
                    d.flush_pending();
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        };
        d.flush_pending();
        if sh.stopped() {
            d.tally.at_stop += 1;
            continue; // drain, so the source never blocks
        }
        d.times.note(a.meta.index, a.entered);
        let t = Instant::now();
        demuxer.push(a.meta, Arc::new(a.frame), &mut events);
        sh.metrics.demux.record(t.elapsed());
        d.forward(&mut events);
    }
    demuxer.finish(&mut events);
    d.forward(&mut events);
    // The last notices wait for room: the sink stage is still draining.
    while let Some(msg) = d.pending.pop_front() {
        d.send_notice(msg);
    }
    d.tally.demux = *demuxer.stats();
    d.tally
}

impl Dispatcher<'_> {
    fn forward(&mut self, events: &mut Vec<DemuxEvent>) {
        for ev in events.drain(..) {
            match ev {
                DemuxEvent::Skipped {
                    step,
                    fresh,
                    reason,
                } => self.notify(step, fresh, SkipKind::Demux(reason)),
                DemuxEvent::Step(set) if self.sh.completed.contains(&set.step) => {
                    self.notify(set.step, set.fresh, SkipKind::Resumed)
                }
                DemuxEvent::Step(set) if self.sh.stopped() => {
                    self.notify(set.step, set.fresh, SkipKind::Stopped)
                }
                DemuxEvent::Step(set) => self.dispatch(set),
            }
        }
    }

    /// A skip notice for the sink stage (holds no token). Live, it never waits: a full results
    /// queue keeps it in `pending`.
    fn notify(&mut self, step: u64, fresh: u32, kind: SkipKind) {
        let msg = Msg {
            step,
            outcome: Outcome::Skip { fresh, kind },
            token: false,
        };
        if !self.sh.live {
            self.send_notice(msg);
            return;
        }
        self.flush_pending();
        if self.pending.is_empty() {
            match self.results.try_send(msg) {
                Ok(()) => self.sh.metrics.result_queue.observe(self.results.len()),
                Err(crossbeam_channel::TrySendError::Full(msg)) => self.pending.push_back(msg),
                Err(crossbeam_channel::TrySendError::Disconnected(msg)) => self.lost(&msg),
            }
        } else {
            self.pending.push_back(msg);
        }
    }

    /// Sends the pending notices the results queue has room for, oldest first (live).
    fn flush_pending(&mut self) {
        while let Some(msg) = self.pending.pop_front() {
            match self.results.try_send(msg) {
                Ok(()) => self.sh.metrics.result_queue.observe(self.results.len()),
                Err(crossbeam_channel::TrySendError::Full(msg)) => {
                    self.pending.push_front(msg);
                    return;
                }
                Err(crossbeam_channel::TrySendError::Disconnected(msg)) => self.lost(&msg),
            }
        }
    }

    /// A blocking send of a notice (offline, and live at the end of the stream).
    fn send_notice(&mut self, msg: Msg) {
        if let Err(e) = self.results.send(msg) {
            self.lost(&e.0);
        }
        self.sh.metrics.result_queue.observe(self.results.len());
    }

    /// A notice the sink stage was gone for: counted as lost.
    fn lost(&mut self, msg: &Msg) {
        if let Outcome::Skip { fresh, .. } = msg.outcome {
            self.tally.lost_steps += 1;
            self.tally.lost_fresh += u64::from(fresh);
        }
    }

    fn live_drop(&mut self, old: Job, why: &str) {
        warn!(
            step = old.set.step,
            "live: {why}, oldest queued step dropped"
        );
        self.notify(old.set.step, old.set.fresh, SkipKind::LiveDrop);
    }

    /// Takes a dispatch token: blocks while `window` steps are in flight (offline). Live: rather
    /// than wait, drops the oldest queued step and takes over its token; when every step in
    /// flight is past the work queue (in a worker, the reorder buffer or the sink) there is none
    /// to take over, and the new step is the one dropped (`false`). A live dispatcher that waited
    /// there stopped draining the frame queue for up to a relight, so a camera's next frames
    /// overflowed it and broke the following cycles too: at 1080p with both cores loaded, 6 of 240
    /// steps were written (README, live latency).
    fn take_token(&mut self) -> bool {
        let sh = self.sh;
        if sh.tokens_rx.try_recv().is_ok() {
            return true;
        }
        if sh.live {
            if let Ok(old) = sh.work_rx.try_recv() {
                self.live_drop(old, "falling behind");
                return true;
            }
            return false;
        }
        // `Shared` holds a token sender, so this cannot disconnect.
        let _ = sh.tokens_rx.recv();
        true
    }

    fn dispatch(&mut self, set: BasisSet) {
        let entered = self.times.step_entered(&set, Instant::now());
        if !self.take_token() {
            warn!(
                step = set.step,
                "live: every step in flight is past the work queue, new step dropped"
            );
            self.notify(set.step, set.fresh, SkipKind::LiveDrop);
            return;
        }
        let sh = self.sh;
        let mut dropped = Vec::new();
        let job = Job { set, entered };
        match send_or_drop_oldest(&self.work, &sh.work_rx, job, sh.live, |old| {
            dropped.push(old)
        }) {
            Ok(()) => sh.metrics.work_queue.observe(self.work.len()),
            Err(Disconnected(job)) => {
                sh.return_token();
                self.notify(job.set.step, job.set.fresh, SkipKind::Stopped);
            }
        }
        for old in dropped {
            // A dropped step never reaches a worker: its token goes back now.
            sh.return_token();
            self.live_drop(old, "work queue full");
        }
    }
}
