//! Assembly of labelled frames into steps: `Block` makes one step per cycle, `Sliding` one per new
//! frame from the newest frame of each condition; a condition missing from a step is handled by the
//! [`GapPolicy`] (skip the step, or reuse the condition's previous frame within
//! `max_reuse_cycles`). Tracking frames are kept for alignment, never put in a step.

use super::{
    BasisSet, DemuxConfig, DemuxEvent, DemuxMode, DemuxStats, GapPolicy, Item, SkipReason,
    TrackingFrame, TRACKING_HISTORY,
};
use crate::frame::Label;
use crate::image::Frame;
use std::sync::Arc;
use tracing::{debug, info};

#[derive(Clone)]
struct Entry {
    frame: Arc<Frame>,
    index: u64,
    ts: f64,
}

/// Makes steps from labelled frames.
pub(super) struct Assembler {
    n: usize,
    /// Block: the open cycle's key (`index - condition`) and slots.
    open: Option<(i64, Vec<Option<Entry>>, u32)>,
    /// Highest closed cycle key (block).
    closed_key: Option<i64>,
    /// Newest frame of each condition (sliding), or the last closed cycle's (block, for reuse).
    latest: Vec<Option<Entry>>,
    /// Sliding: accepted frames not yet assigned to a step.
    pending_fresh: u32,
    /// Sliding: newest index assembled.
    newest: Option<u64>,
    next_step: u64,
    /// The newest tracking frames, oldest first (the last is the newest).
    history: std::collections::VecDeque<TrackingFrame>,
}

impl Assembler {
    pub(super) fn new(cfg: &DemuxConfig) -> Self {
        Self {
            n: cfg.conditions,
            open: None,
            closed_key: None,
            latest: vec![None; cfg.conditions],
            pending_fresh: 0,
            newest: None,
            next_step: 0,
            history: std::collections::VecDeque::new(),
        }
    }

    /// Frames within one cycle of the newest: index distance below this.
    fn window(cfg: &DemuxConfig) -> u64 {
        cfg.conditions as u64 + u64::from(cfg.tracking_period.is_some())
    }

    pub(super) fn push(
        &mut self,
        cfg: &DemuxConfig,
        stats: &mut DemuxStats,
        item: Item,
        label: Label,
        out: &mut Vec<DemuxEvent>,
    ) {
        let i = item.meta.index;
        let c = match label {
            Label::Tracking => {
                stats.tracking += 1;
                if self.history.len() == TRACKING_HISTORY {
                    self.history.pop_front();
                }
                self.history.push_back(TrackingFrame {
                    index: i,
                    timestamp: item.meta.timestamp,
                    frame: item.frame,
                });
                return;
            }
            Label::Condition(c) => c as usize,
            Label::Unknown => unreachable!("assembler gets labelled frames"),
        };
        let entry = Entry {
            frame: item.frame,
            index: i,
            ts: item.meta.timestamp,
        };
        match cfg.mode {
            DemuxMode::Block => {
                let key = i as i64 - c as i64;
                if self.closed_key.is_some_and(|k| key <= k)
                    || self.open.as_ref().is_some_and(|(k, _, _)| key < *k)
                {
                    stats.late += 1;
                    info!(
                        frame = i,
                        "demux: frame arrived after its cycle was closed, rejected"
                    );
                    return;
                }
                if self.open.as_ref().is_some_and(|(k, _, _)| key > *k) {
                    self.close(cfg, stats, out);
                }
                let n = self.n;
                let (_, slots, fresh) = self.open.get_or_insert_with(|| (key, vec![None; n], 0));
                slots[c] = Some(entry);
                *fresh += 1;
                if item.late {
                    stats.reordered += 1;
                }
                if slots.iter().all(Option::is_some) {
                    self.close(cfg, stats, out);
                }
            }
            DemuxMode::Sliding => {
                if self.newest.is_some_and(|n| i < n) {
                    stats.late += 1;
                    info!(frame = i, "demux: late frame in sliding mode, rejected");
                    return;
                }
                self.newest = Some(i);
                self.latest[c] = Some(entry);
                self.pending_fresh += 1;
                if self.latest.iter().any(Option::is_none) {
                    return; // warm-up
                }
                let w = Self::window(cfg);
                let mut reused = vec![false; self.n];
                let mut reason = None;
                for (k, e) in self.latest.iter().enumerate() {
                    let age = i - e.as_ref().map_or(0, |e| e.index);
                    if age >= w {
                        match cfg.policy {
                            GapPolicy::SkipStep => reason = Some(SkipReason::Incomplete),
                            GapPolicy::ReuseLast if age < w * (1 + cfg.max_reuse_cycles as u64) => {
                                reused[k] = true
                            }
                            GapPolicy::ReuseLast => reason = Some(SkipReason::Stale),
                        }
                    }
                }
                let fresh = std::mem::take(&mut self.pending_fresh);
                let entries: Vec<Entry> = self.latest.iter().flatten().cloned().collect();
                self.emit(stats, entries, reused, fresh, reason, out);
            }
        }
    }

    /// Closes the open block cycle (policy applies).
    fn close(&mut self, cfg: &DemuxConfig, stats: &mut DemuxStats, out: &mut Vec<DemuxEvent>) {
        let Some((key, slots, fresh)) = self.open.take() else {
            return;
        };
        self.closed_key = Some(key);
        let p = cfg.period() as i64;
        let mut reused = vec![false; self.n];
        let mut reason = None;
        let mut entries = Vec::with_capacity(self.n);
        for (c, s) in slots.iter().enumerate() {
            match (s, &self.latest[c], cfg.policy) {
                (Some(e), _, _) => entries.push(e.clone()),
                (None, _, GapPolicy::SkipStep) => reason = Some(SkipReason::Incomplete),
                (None, Some(prev), GapPolicy::ReuseLast)
                    if key - (prev.index as i64 - c as i64) <= p * cfg.max_reuse_cycles as i64 =>
                {
                    reused[c] = true;
                    entries.push(prev.clone());
                }
                (None, _, GapPolicy::ReuseLast) => reason = Some(SkipReason::Stale),
            }
        }
        for (c, s) in slots.into_iter().enumerate() {
            if let Some(e) = s {
                self.latest[c] = Some(e);
            }
        }
        self.emit(stats, entries, reused, fresh, reason, out);
    }

    fn emit(
        &mut self,
        stats: &mut DemuxStats,
        entries: Vec<Entry>,
        reused: Vec<bool>,
        fresh: u32,
        reason: Option<SkipReason>,
        out: &mut Vec<DemuxEvent>,
    ) {
        let step = self.next_step;
        self.next_step += 1;
        stats.steps += 1;
        if let Some(reason) = reason {
            match reason {
                SkipReason::Incomplete => stats.skipped_incomplete += 1,
                SkipReason::Stale => stats.skipped_stale += 1,
            }
            stats.fresh_skipped += fresh as u64;
            info!(step, ?reason, "demux: step skipped");
            out.push(DemuxEvent::Skipped {
                step,
                fresh,
                reason,
            });
            return;
        }
        let (lo, hi) = entries.iter().fold((f64::MAX, f64::MIN), |(lo, hi), e| {
            (lo.min(e.ts), hi.max(e.ts))
        });
        let nre = reused.iter().filter(|r| **r).count() as u64;
        stats.reused += nre;
        if nre > 0 {
            debug!(step, reused = nre, "demux: step reuses earlier frames");
        }
        stats.steps_emitted += 1;
        stats.fresh_emitted += fresh as u64;
        out.push(DemuxEvent::Step(BasisSet {
            step,
            timestamp: 0.5 * (lo + hi),
            indices: entries.iter().map(|e| e.index).collect(),
            timestamps: entries.iter().map(|e| e.ts).collect(),
            frames: entries.into_iter().map(|e| e.frame).collect(),
            reused,
            fresh,
            tracking: self.history.back().map(|t| t.frame.clone()),
            tracking_frames: self.history.iter().cloned().collect(),
        }));
    }

    /// Closes what is open and forgets history (end of stream or a lost phase lock).
    pub(super) fn reset(
        &mut self,
        cfg: &DemuxConfig,
        stats: &mut DemuxStats,
        out: &mut Vec<DemuxEvent>,
    ) {
        self.close(cfg, stats, out);
        if self.pending_fresh > 0 {
            stats.never_stepped += self.pending_fresh as u64;
            info!(
                frames = self.pending_fresh,
                "demux: frames never reached a step"
            );
        }
        self.pending_fresh = 0;
        self.latest = vec![None; self.n];
        self.history.clear();
        // Keep `closed_key` and `newest`: later frames of closed cycles are still late.
    }
}
