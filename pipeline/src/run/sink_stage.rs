//! The sink stage, on the calling thread: takes every step's outcome from the result queue, puts
//! it back in step order with the [`Reorder`] buffer, writes finished images to the sink, returns
//! dispatch tokens, records the latency of each written frame, and counts what became of every
//! step and its fresh frames in its [`SinkTally`]. After the first failure (sink or processor) it
//! writes nothing more and counts the remaining steps as stopped.

use super::reorder::Reorder;
use super::shared::{Msg, Outcome, Relit, Shared, SkipKind};
use super::summary::StepSkips;
use crate::demux::SkipReason;
use crate::sink::{EncodedFrame, OutputFrame, Sink, SinkError};
use crate::source::BoxError;
use crossbeam_channel::Receiver;
use std::time::Instant;
use tracing::{error, info_span, warn};

/// The first failure of a run's sink or processor.
#[derive(Debug)]
pub(super) enum Failure {
    Sink { step: u64, error: SinkError },
    Process { step: u64, error: BoxError },
}

/// What the sink stage saw.
#[derive(Debug, Default)]
pub(super) struct SinkTally {
    /// Frames written.
    pub written: u64,
    /// Fresh frames of written and resumed steps.
    pub used_fresh: u64,
    /// Steps not written, by why.
    pub skips: StepSkips,
    /// Fresh frames of steps the demuxer skipped.
    pub demux_skipped_fresh: u64,
    /// Fresh frames of steps dropped from a full work queue (live).
    pub live_work_fresh: u64,
    /// Fresh frames of steps dropped at a stop or after a failure.
    pub stopped_fresh: u64,
    pub failure: Option<Failure>,
    /// Of `written`, frames that came as 4:2:0 planes (the detail-form path).
    pub written_ycc420: u64,
}

/// A frame for the sink, in the form its step was relit in.
enum Written<'a> {
    Rgb(OutputFrame<'a>),
    Ycc420(EncodedFrame<'a>),
}

struct SinkStage<'a> {
    sh: &'a Shared,
    sink: &'a mut dyn Sink,
    reorder: Reorder<Msg>,
    /// Results with an image waiting in the buffer (skip notices hold none).
    images_waiting: usize,
    tally: SinkTally,
}

/// Runs the sink stage until every sender of `results` is gone.
pub(super) fn sink_stage(sh: &Shared, sink: &mut dyn Sink, results: Receiver<Msg>) -> SinkTally {
    let _span = info_span!("sink").entered();
    let mut st = SinkStage {
        sh,
        sink,
        reorder: Reorder::new(),
        images_waiting: 0,
        tally: SinkTally::default(),
    };
    for msg in results.iter() {
        st.accept(msg);
    }
    // Anything left has a hole before it (cannot happen when every step reports); hand it on in
    // order anyway, so it is counted.
    if st.reorder.waiting() > 0 {
        warn!(
            waiting = st.reorder.waiting(),
            next = st.reorder.next_step(),
            "run: reorder buffer had gaps at the end"
        );
    }
    for (step, msg) in st.reorder.drain_rest() {
        st.release(step, msg);
    }
    st.tally
}

impl SinkStage<'_> {
    fn accept(&mut self, msg: Msg) {
        let has_image = matches!(msg.outcome, Outcome::Done { .. });
        match self.reorder.insert(msg.step, msg) {
            Ok(()) => {
                if has_image {
                    self.images_waiting += 1;
                    self.sh.metrics.reorder.observe(self.images_waiting);
                }
            }
            Err(dup) => {
                // A runtime bug: count it as stopped rather than write a step twice.
                error!(step = dup.step, "run: step reported twice");
                self.count_stopped(Self::fresh_of(&dup.item.outcome));
                if dup.item.token {
                    self.sh.return_token();
                }
            }
        }
        while let Some((step, msg)) = self.reorder.pop_ready() {
            self.release(step, msg);
        }
    }

    fn fresh_of(o: &Outcome) -> u32 {
        match o {
            Outcome::Done { fresh, .. }
            | Outcome::Skip { fresh, .. }
            | Outcome::Failed { fresh, .. } => *fresh,
        }
    }

    fn count_stopped(&mut self, fresh: u32) {
        self.tally.skips.stopped += 1;
        self.tally.stopped_fresh += u64::from(fresh);
    }

    /// Handles the next step in order and gives its token back.
    fn release(&mut self, step: u64, msg: Msg) {
        if matches!(msg.outcome, Outcome::Done { .. }) {
            self.images_waiting -= 1;
        }
        match msg.outcome {
            Outcome::Done {
                timestamp,
                fresh,
                entered,
                image,
                output,
            } => {
                if self.tally.failure.is_some() {
                    self.count_stopped(fresh);
                } else {
                    let sequence = self.tally.written;
                    let attributes = &output.attributes;
                    let frame = match &image {
                        Relit::Rgb(image) => Written::Rgb(OutputFrame {
                            step,
                            sequence,
                            timestamp,
                            image,
                            attributes,
                        }),
                        Relit::Ycc420(planes) => Written::Ycc420(EncodedFrame {
                            step,
                            sequence,
                            timestamp,
                            width: self.sh.out_size.0,
                            height: self.sh.out_size.1,
                            planes,
                            attributes,
                        }),
                    };
                    self.write(&frame, fresh, entered);
                }
                // `image` (or the planes) returns to its pool here.
            }
            Outcome::Skip { fresh, kind } => self.skip(fresh, kind),
            Outcome::Failed { fresh, error } => {
                self.count_stopped(fresh);
                if self.tally.failure.is_none() {
                    warn!(step, error = %error, "relighting failed; stopping");
                    self.sh.halt();
                    self.tally.failure = Some(Failure::Process { step, error });
                }
            }
        }
        if msg.token {
            self.sh.return_token();
        }
    }

    fn write(&mut self, frame: &Written<'_>, fresh: u32, entered: Instant) {
        let t = Instant::now();
        let (r, step) = match frame {
            Written::Rgb(f) => (self.sink.write(f), f.step),
            Written::Ycc420(f) => {
                self.tally.written_ycc420 += 1;
                (self.sink.write_ycc420(f), f.step)
            }
        };
        self.sh.metrics.sink.record(t.elapsed());
        match r {
            Ok(()) => {
                self.sh.metrics.latency.record(entered.elapsed());
                self.tally.written += 1;
                self.tally.used_fresh += u64::from(fresh);
            }
            Err(e) => {
                if matches!(frame, Written::Ycc420(_)) {
                    self.tally.written_ycc420 -= 1;
                }
                warn!(step, error = %e, "sink failed; stopping");
                self.sh.halt();
                self.count_stopped(fresh);
                self.tally.failure = Some(Failure::Sink { step, error: e });
            }
        }
    }

    fn skip(&mut self, fresh: u32, kind: SkipKind) {
        let t = &mut self.tally;
        let fresh = u64::from(fresh);
        match kind {
            SkipKind::Demux(SkipReason::Incomplete) => {
                t.skips.incomplete += 1;
                t.demux_skipped_fresh += fresh;
            }
            SkipKind::Demux(SkipReason::Stale) => {
                t.skips.stale += 1;
                t.demux_skipped_fresh += fresh;
            }
            SkipKind::LiveDrop => {
                t.skips.live_dropped += 1;
                t.live_work_fresh += fresh;
            }
            SkipKind::Stopped => {
                t.skips.stopped += 1;
                t.stopped_fresh += fresh;
            }
            SkipKind::Resumed => {
                t.skips.resumed += 1;
                t.used_fresh += fresh;
            }
        }
    }
}
