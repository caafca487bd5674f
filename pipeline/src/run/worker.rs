//! A relight worker: takes basis sets from the work queue, runs the [`super::StepProcessor`] into
//! an output buffer from the pool, and sends the outcome (image, failure, or a skip after a stop)
//! to the sink stage. Several run at once; the sink stage's reorder buffer restores step order.

use super::shared::{Msg, Outcome, Shared, SkipKind};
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
            let (ow, oh) = sh.out_size;
            let mut image = sh.out_pool.take(ow, oh, sh.out_layout);
            let t = Instant::now();
            let r = sh.processor.process(&set, &mut image);
            sh.metrics.relight.record(t.elapsed());
            match r {
                Ok(output) => Outcome::Done {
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
