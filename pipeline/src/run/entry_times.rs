//! When each frame entered the run (the source returned it), by capture index, so the dispatch
//! stage can stamp each basis set with the entry time of its first frame for the latency metric
//! (the demuxer's `BasisSet` carries indices, not times).
//!
//! A step's entry time is the earliest entry time of its *fresh* frames (frames carried over by
//! `ReuseLast` are excluded: they entered a cycle or more earlier and would measure the reuse, not
//! the pipeline). The table forgets indices below the oldest fresh frame of each step handed on
//! (later steps never use them) and is capped, so a stream that never locks stays bounded.

use crate::demux::BasisSet;
use std::collections::BTreeMap;
use std::time::Instant;

#[derive(Debug)]
pub(super) struct EntryTimes {
    times: BTreeMap<u64, Instant>,
    cap: usize,
}

impl EntryTimes {
    /// A table for a schedule of `period` frames.
    pub fn new(period: usize) -> Self {
        Self {
            times: BTreeMap::new(),
            cap: 16 * period + 256,
        }
    }

    /// Notes frame `index` entering at `t` (a duplicate keeps the first arrival).
    pub fn note(&mut self, index: u64, t: Instant) {
        self.times.entry(index).or_insert(t);
        while self.times.len() > self.cap {
            self.times.pop_first();
        }
    }

    /// The entry time of `set` (its earliest fresh frame; `fallback` if none is known), and
    /// forgets the indices before its oldest fresh frame.
    pub fn step_entered(&mut self, set: &BasisSet, fallback: Instant) -> Instant {
        let fresh = || {
            set.indices
                .iter()
                .zip(&set.reused)
                .filter(|(_, r)| !**r)
                .map(|(i, _)| *i)
        };
        let entered = fresh()
            .filter_map(|i| self.times.get(&i).copied())
            .min()
            .unwrap_or(fallback);
        if let Some(oldest) = fresh().min() {
            self.times = self.times.split_off(&oldest);
        }
        entered
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.times.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn set(indices: &[u64], reused: &[bool]) -> BasisSet {
        BasisSet {
            step: 0,
            timestamp: 0.0,
            frames: Vec::new(),
            indices: indices.to_vec(),
            timestamps: vec![0.0; indices.len()],
            reused: reused.to_vec(),
            fresh: 0,
            tracking: None,
            tracking_frames: Vec::new(),
        }
    }

    #[test]
    fn a_step_enters_with_its_earliest_fresh_frame_and_older_indices_are_forgotten() {
        let t0 = Instant::now();
        let at = |ms| t0 + Duration::from_millis(ms);
        let mut e = EntryTimes::new(3);
        for i in 0..6 {
            e.note(i, at(10 * i));
        }
        e.note(4, at(999)); // a duplicate keeps the first arrival
                            // Frames 3..6, frame 0 reused: the step entered with frame 3.
        assert_eq!(
            e.step_entered(&set(&[0, 4, 5, 3], &[true, false, false, false]), t0),
            at(30)
        );
        assert_eq!(e.len(), 3, "indices below 3 forgotten");
        // Nothing known: the fallback.
        assert_eq!(e.step_entered(&set(&[100], &[false]), at(7)), at(7));
    }

    #[test]
    fn the_table_is_capped() {
        let mut e = EntryTimes::new(1);
        let t = Instant::now();
        for i in 0..10_000 {
            e.note(i, t);
        }
        assert_eq!(e.len(), 16 + 256);
    }
}
