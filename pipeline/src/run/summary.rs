//! What a run did: [`RunSummary`] with its two balance equations and their breakdowns, built once
//! from the tallies each stage returned when its thread ended (no counter is read while another
//! thread can still change it), and printed (`Display`) from the same numbers the check uses.

use super::dispatch::DispatchTally;
use super::sink_stage::SinkTally;
use super::source_stage::SourceTally;
use super::worker::WorkerTally;
use crate::demux::DemuxStats;
use crate::image::PoolStats;
use crate::metrics::MetricsSummary;
use serde::Serialize;

/// Frames dropped, by where.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FrameDrops {
    /// Oldest frame dropped from a full frame queue (live).
    pub live_queue: u64,
    /// Read but discarded because the run was stopping.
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

impl FrameDrops {
    /// The sum of every bucket.
    pub fn total(&self) -> u64 {
        self.live_queue
            + self.at_stop
            + self.skipped_steps
            + self.never_stepped
            + self.live_work
            + self.stopped_steps
    }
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

impl StepSkips {
    /// The sum of every bucket.
    pub fn total(&self) -> u64 {
        self.incomplete + self.stale + self.live_dropped + self.stopped + self.resumed
    }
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
    /// Whether the run ended before the end of the stream or dropped work to stop (stop flag or
    /// error).
    pub stopped_early: bool,
    /// The demuxer's counters (after it finished).
    pub demux: DemuxStats,
    /// Timing, queue depths and latency.
    pub metrics: MetricsSummary,
    /// Output-buffer pool counters.
    pub output_pool: PoolStats,
    /// What the 4:2:0 detail-form path did.
    pub ycc420: super::Ycc420Summary,
}

/// The balance equations did not hold (a bug in the runtime).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("accounting: {what}")]
pub struct AccountingError {
    /// Which equation, with the numbers.
    pub what: String,
}

impl RunSummary {
    /// The frame balance line, `I in = U used + D dropped + R rejected` (Display and the check
    /// both print this).
    pub fn frame_balance(&self) -> String {
        format!(
            "{} in = {} used + {} dropped + {} rejected",
            self.input_frames, self.used_frames, self.dropped_frames, self.rejected_frames
        )
    }

    /// The step balance line, `O out = S time steps - K skipped`.
    pub fn step_balance(&self) -> String {
        format!(
            "{} out = {} time steps - {} skipped",
            self.output_frames, self.time_steps, self.skipped_steps
        )
    }

    /// Checks `input = used + dropped + rejected` and `output = time steps - skipped`, that the
    /// breakdowns add up, and that they agree with the demuxer's own counters.
    pub fn check_accounting(&self) -> Result<(), AccountingError> {
        let (d, s, ds) = (&self.frame_drops, &self.step_skips, &self.demux);
        let checks = [
            (
                ds.unaccounted() == 0,
                format!(
                    "demuxer: {} of the {} frames pushed into it are in none of its buckets \
                     (a demuxer bug)",
                    ds.unaccounted(),
                    ds.frames_in
                ),
            ),
            (
                ds.frames_in + d.live_queue + d.at_stop == self.input_frames,
                format!(
                    "demuxer saw {} frames and {} were dropped before it, of {} read",
                    ds.frames_in,
                    d.live_queue + d.at_stop,
                    self.input_frames
                ),
            ),
            (
                self.input_frames == self.used_frames + self.dropped_frames + self.rejected_frames,
                format!("frames: {} does not balance", self.frame_balance()),
            ),
            (
                self.output_frames + self.skipped_steps == self.time_steps,
                format!("steps: {} does not balance", self.step_balance()),
            ),
            (
                self.dropped_frames == d.total(),
                format!("dropped frames {} != sum of {d:?}", self.dropped_frames),
            ),
            (
                self.skipped_steps == s.total(),
                format!("skipped steps {} != sum of {s:?}", self.skipped_steps),
            ),
            (
                d.skipped_steps == ds.fresh_skipped
                    && s.incomplete + s.stale == ds.skipped_incomplete + ds.skipped_stale,
                format!("demuxer skips {s:?}/{d:?} disagree with its counters {ds:?}"),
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
        writeln!(f, "frames: {}", self.frame_balance())?;
        let d = &self.frame_drops;
        if d.total() > 0 {
            writeln!(
                f,
                "        dropped: {} live queue, {} at stop, {} in skipped steps, {} never in a \
                 step, {} live work, {} in stopped steps",
                d.live_queue,
                d.at_stop,
                d.skipped_steps,
                d.never_stepped,
                d.live_work,
                d.stopped_steps
            )?;
        }
        writeln!(
            f,
            "steps:  {}{}",
            self.step_balance(),
            if self.stopped_early {
                " (stopped early)"
            } else {
                ""
            }
        )?;
        let y = &self.ycc420;
        if y.enabled {
            writeln!(
                f,
                "4:2:0 detail form: {} frames converted ({:.1} ms each), {} steps encoded from \
                 it, {} on the RGB path",
                y.frames_converted, y.convert_mean_ms, y.steps_encoded, y.steps_rgb
            )?;
        }
        write!(f, "{}", self.metrics)
    }
}

/// The tallies the stages returned, joined.
pub(super) struct Tallies<'a> {
    pub source: &'a SourceTally,
    pub dispatch: &'a DispatchTally,
    pub workers: WorkerTally,
    pub sink: &'a SinkTally,
}

/// Builds the summary; every number comes from exactly one stage's tally.
pub(super) fn assemble(t: Tallies<'_>, metrics: MetricsSummary, pool: PoolStats) -> RunSummary {
    let (src, disp, snk) = (t.source, t.dispatch, t.sink);
    let ds = disp.demux;
    let frame_drops = FrameDrops {
        live_queue: src.live_queue,
        at_stop: src.unsent + disp.at_stop,
        skipped_steps: snk.demux_skipped_fresh,
        never_stepped: ds.never_stepped,
        live_work: snk.live_work_fresh,
        stopped_steps: snk.stopped_fresh + disp.lost_fresh + t.workers.lost_fresh,
    };
    let mut step_skips = snk.skips;
    step_skips.stopped += disp.lost_steps + t.workers.lost_steps;
    let stopped_early = !src.reached_end
        || snk.failure.is_some()
        || step_skips.stopped > 0
        || frame_drops.at_stop > 0;
    RunSummary {
        input_frames: src.input,
        used_frames: snk.used_fresh + ds.tracking,
        dropped_frames: frame_drops.total(),
        rejected_frames: ds.rejected(),
        time_steps: ds.steps,
        output_frames: snk.written,
        skipped_steps: step_skips.total(),
        frame_drops,
        step_skips,
        stopped_early,
        demux: ds,
        metrics,
        output_pool: pool,
        ycc420: super::Ycc420Summary {
            enabled: src.converted > 0 || snk.written_ycc420 > 0,
            off_reason: None,
            frames_converted: src.converted,
            convert_mean_ms: if src.converted == 0 {
                0.0
            } else {
                src.convert_time.as_secs_f64() * 1e3 / src.converted as f64
            },
            steps_encoded: snk.written_ycc420,
            steps_rgb: 0,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Metrics;

    /// 10 frames read: 1 dropped from the live frame queue, 9 into the demuxer (1 duplicate, 1
    /// tracking, 7 in 4 steps: 2 written with 4 fresh frames, 1 live-dropped with 1, 1 skipped
    /// incomplete with 2).
    fn summary() -> RunSummary {
        let source = SourceTally {
            input: 10,
            live_queue: 1,
            reached_end: true,
            ..Default::default()
        };
        let dispatch = DispatchTally {
            demux: DemuxStats {
                frames_in: 9,
                tracking: 1,
                duplicates: 1,
                steps: 4,
                steps_emitted: 3,
                skipped_incomplete: 1,
                fresh_emitted: 5,
                fresh_skipped: 2,
                ..Default::default()
            },
            ..Default::default()
        };
        let sink = SinkTally {
            written: 2,
            used_fresh: 4,
            skips: StepSkips {
                incomplete: 1,
                live_dropped: 1,
                ..Default::default()
            },
            demux_skipped_fresh: 2,
            live_work_fresh: 1,
            ..Default::default()
        };
        let t = Tallies {
            source: &source,
            dispatch: &dispatch,
            workers: WorkerTally::default(),
            sink: &sink,
        };
        assemble(t, Metrics::new(1, 1, 1, 1).summary(1), PoolStats::default())
    }

    #[test]
    fn assembled_tallies_balance_and_display_the_checked_numbers() {
        let s = summary();
        s.check_accounting().unwrap();
        assert!(!s.stopped_early);
        let text = s.to_string();
        assert!(
            text.contains("frames: 10 in = 5 used + 4 dropped + 1 rejected"),
            "{text}"
        );
        assert!(
            text.contains("steps:  2 out = 4 time steps - 2 skipped"),
            "{text}"
        );
        assert!(
            text.contains("1 live queue, 0 at stop, 2 in skipped steps"),
            "{text}"
        );
    }

    #[test]
    fn each_broken_equation_is_reported_with_its_numbers() {
        let mut s = summary();
        s.demux.unlocked += 3; // the demuxer counted frames it never saw
        let e = s.check_accounting().unwrap_err();
        assert!(e.what.contains("none of its buckets"), "{e}");

        let mut s = summary();
        s.used_frames += 1;
        let e = s.check_accounting().unwrap_err();
        assert!(e.what.contains(&s.frame_balance()), "{e}");

        let mut s = summary();
        s.output_frames -= 1;
        let e = s.check_accounting().unwrap_err();
        assert!(e.what.contains(&s.step_balance()), "{e}");

        // A frame read and dropped at a stop, counted in every place it shows: still balanced.
        let mut s = summary();
        s.frame_drops.at_stop += 1;
        s.input_frames += 1;
        s.dropped_frames += 1;
        s.check_accounting().unwrap();
        s.frame_drops.at_stop += 1; // counted as dropped but never read
        s.dropped_frames += 1;
        assert!(s.check_accounting().is_err());
    }
}
