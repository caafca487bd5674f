//! A relight worker: takes basis sets from the work queue, runs the [`super::StepProcessor`] into
//! an output buffer from the pool, and sends the outcome (image, failure, or a skip after a stop)
//! to the sink stage. On the 4:2:0 detail-form path the outcome is the step's encoded planes. Several run at once; the sink stage's reorder buffer restores step order.

use super::shared::{Msg, Outcome, Relit, Shared, SkipKind};
use super::{StepOutput, Ycc420Step};
use crate::demux::BasisSet;
use crate::source::BoxError;
use crossbeam_channel::Sender;
use std::time::Instant;
use tracing::info_span;

/// Steps a worker could not hand on (the sink stage was gone), and their fresh frames.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct WorkerTally {
    pub lost_steps: u64,
    pub lost_fresh: u64,
}

/// Runs worker `w` until the work queue closes.
pub(super) fn worker_stage(sh: &Shared, w: usize, results: Sender<Msg>) -> WorkerTally {
    let _span = info_span!("relight", worker = w).entered();
    let mut tally = WorkerTally::default();
    for job in sh.work_rx.iter() {
        let set = job.set;
        let (step, fresh) = (set.step, set.fresh);
        let outcome = if sh.stopped() {
            Outcome::Skip {
                fresh,
                kind: SkipKind::Stopped,
            }
        } else {
            let t = Instant::now();
            let r = relight(sh, &set);
            sh.metrics.relight.record(t.elapsed());
            match r {
                Ok((image, output)) => Outcome::Done {
                    timestamp: set.timestamp,
                    fresh,
                    entered: job.entered,
                    image,
                    output,
                },
                Err(error) => Outcome::Failed { fresh, error },
            }
        };
        drop(set); // release the frames before waiting on the results queue
        let msg = Msg {
            step,
            outcome,
            token: true,
        };
        if results.send(msg).is_err() {
            tally.lost_steps += 1;
            tally.lost_fresh += u64::from(fresh);
            continue;
        }
        sh.metrics.result_queue.observe(results.len());
    }
    tally
}

/// One step through the processor: the 4:2:0 detail-form path when the run takes it and every
/// frame of the set carries its form (unless the processor declines the step), else RGB into an
/// output buffer from the pool.
fn relight(sh: &Shared, set: &BasisSet) -> Result<(Relit, StepOutput), BoxError> {
    if let Some(y) = &sh.ycc {
        let why = if set.frames.iter().all(|f| f.detail().is_some()) {
            let mut planes = y.planes_pool.take(0);
            match sh.processor.process_ycc420(set, &y.enc, &mut planes)? {
                Ycc420Step::Encoded(out) => return Ok((Relit::Ycc420(planes), out)),
                Ycc420Step::NeedsRgb(why) => why,
            }
        } else {
            "a frame of the step has no detail form".into()
        };
        y.fell_back(set.step, &why);
    }
    let (ow, oh) = sh.out_size;
    let mut image = sh.out_pool.take(ow, oh, sh.out_layout);
    let out = sh.processor.process(set, &mut image)?;
    Ok((Relit::Rgb(image), out))
}
