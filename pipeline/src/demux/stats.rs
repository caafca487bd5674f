//! The demuxer's counters ([`DemuxStats`]): every decision of the order check, the phase lock
//! and the assembly, and the buckets that together account for every frame pushed.

use serde::Serialize;

/// Counts of every demuxer decision.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DemuxStats {
    /// Frames pushed.
    pub frames_in: u64,
    /// Tracking frames accepted (used for lock/alignment, not in a step).
    pub tracking: u64,
    /// Frames rejected as duplicates (index seen before).
    pub duplicates: u64,
    /// Frames rejected because they arrived after their step was made (out of order).
    pub late: u64,
    /// Frames that arrived out of order but still in time (accepted).
    pub reordered: u64,
    /// Frames rejected for a missing or out-of-range label.
    pub bad_label: u64,
    /// Frames rejected while the phase was not locked (or not confirmed).
    pub unlocked: u64,
    /// Index or timestamp jumps seen (a reordered frame makes one too).
    pub gaps: u64,
    /// Frames missing according to the gaps (less those that turned up late).
    pub missing_frames: u64,
    /// Timestamps that disagree with the indices by more than half a frame.
    pub timestamp_anomalies: u64,
    /// Phase locks acquired.
    pub locks: u64,
    /// Phase locks lost.
    pub lock_losses: u64,
    /// Steps numbered (emitted + skipped).
    pub steps: u64,
    /// Steps emitted.
    pub steps_emitted: u64,
    /// Steps skipped, missing frame (`SkipStep`).
    pub skipped_incomplete: u64,
    /// Steps skipped, reuse too old (`ReuseLast`).
    pub skipped_stale: u64,
    /// Frames carried over (`ReuseLast`), summed over steps.
    pub reused: u64,
    /// Frames first used by emitted steps.
    pub fresh_emitted: u64,
    /// Frames first used by skipped steps.
    pub fresh_skipped: u64,
    /// Accepted frames that never reached a step (warm-up at a lock loss or the end).
    pub never_stepped: u64,
}

impl DemuxStats {
    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.duplicates + self.late + self.bad_label + self.unlocked
    }
    /// Frames accepted into a step or as tracking.
    pub fn used(&self) -> u64 {
        self.fresh_emitted + self.tracking
    }
    /// Accepted frames that did not make it into an emitted step.
    pub fn dropped(&self) -> u64 {
        self.fresh_skipped + self.never_stepped
    }
    /// Frames pushed but in no bucket yet (held for phase confirmation or in an open cycle);
    /// zero after [`Demuxer::finish`](super::Demuxer::finish).
    pub fn unaccounted(&self) -> i64 {
        self.frames_in as i64 - (self.used() + self.dropped() + self.rejected()) as i64
    }
}
