//! The source stage: reads frames until the end of the stream, a stop or a source error, stamps
//! each with the time it entered the run, and queues it for the dispatch stage (live: dropping the
//! oldest queued frame when the queue is full). It counts every frame it read and every frame it
//! dropped in its own [`SourceTally`], returned when the thread ends. When the run takes the 4:2:0
//! detail-form path it converts each frame to that form here, once, before queueing it.

use super::queue::{send_or_drop_oldest, Disconnected};
use super::shared::{Arrival, Shared};
use crate::source::{Source, SourceError};
use crossbeam_channel::Sender;
use std::time::Instant;
use tracing::{debug, info, info_span, warn};

/// What the source stage did.
#[derive(Debug, Default)]
pub(super) struct SourceTally {
    /// Frames the source returned.
    pub input: u64,
    /// Queued frames dropped to make room (live).
    pub live_queue: u64,
    /// Frames read that could not be queued (the dispatch stage was gone).
    pub unsent: u64,
    /// Whether the source reported the end of the stream.
    pub reached_end: bool,
    /// The source's failure, if any.
    pub error: Option<SourceError>,
    /// Frames converted to the 4:2:0 detail form, and the time that took.
    pub converted: u64,
    pub convert_time: std::time::Duration,
}

/// Runs the source stage; `frames` closes when this returns.
pub(super) fn source_stage(
    sh: &Shared,
    mut source: Box<dyn Source>,
    frames: Sender<Arrival>,
) -> SourceTally {
    let _span = info_span!("source").entered();
    let mut tally = SourceTally::default();
    loop {
        if sh.stopped() {
            debug!("source: stop requested");
            break;
        }
        let t = Instant::now();
        let next = source.next_frame();
        sh.metrics.source.record(t.elapsed());
        match next {
            Ok(Some((meta, mut frame))) => {
                tally.input += 1;
                // Once per frame, however many steps use it.
                if let Some(dt) = sh.ycc.as_ref().and_then(|y| y.convert(&mut frame)) {
                    tally.converted += 1;
                    tally.convert_time += dt;
                }
                let item = Arrival {
                    meta,
                    frame,
                    entered: Instant::now(),
                };
                let mut dropped = 0;
                let sent = send_or_drop_oldest(&frames, &sh.frames_rx, item, sh.live, |old| {
                    dropped += 1;
                    warn!(
                        frame = old.meta.index,
                        "live: frame queue full, oldest frame dropped"
                    );
                });
                tally.live_queue += dropped;
                if let Err(Disconnected(_)) = sent {
                    tally.unsent += 1;
                    break;
                }
                sh.metrics.frame_queue.observe(frames.len());
            }
            Ok(None) => {
                info!("source: end of stream");
                tally.reached_end = true;
                break;
            }
            Err(e) => {
                warn!(error = %e, "source failed");
                tally.error = Some(e);
                sh.halt();
                break;
            }
        }
    }
    tally
}
