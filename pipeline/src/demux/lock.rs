//! The phase lock of an unlabelled source: finds the schedule's phase from the frames' mean
//! luminance (all-on slots brighter than every other frame, or correlation with a brightness
//! signature), holds frames until their phase is confirmed on both sides, and drops the lock on a
//! gap or a frame that contradicts it, re-locking on the frames that follow. Where indices are
//! frame-grid positions a gap neither drops the lock nor restarts the search: frames are placed
//! by their index.

use super::{DemuxEvent, Demuxer, Item, PhaseSource};
use crate::frame::Label;
use crate::recording::schedule_label;
use std::collections::VecDeque;
use tracing::{info, warn};

pub(super) enum LockState {
    /// `Labels`: no lock needed.
    Off,
    /// Collecting a contiguous window to lock on.
    Seeking(VecDeque<Item>),
    /// Locked: `origin` is the index of a frame at schedule offset 0; `pending` frames wait for
    /// confirmation.
    Locked {
        origin: u64,
        pending: Vec<Item>,
        /// Luminance of the last confirmed tracking frame (tracking lock).
        last_tracking: f32,
    },
}

impl Demuxer {
    pub(super) fn label_at(&self, origin: u64, index: u64) -> Label {
        let p = self.cfg.period() as u64;
        let off = (index + p * (1 + origin / p) - origin) % p;
        schedule_label(off, self.cfg.conditions, self.cfg.tracking_period)
    }

    /// Drops the lock. `suspect`: the pending frames may be mislabelled, so they go back into
    /// the seek window; otherwise (a gap after them) they are released.
    pub(super) fn lose_lock(&mut self, suspect: bool, out: &mut Vec<DemuxEvent>, why: &str) {
        match std::mem::replace(&mut self.lock, LockState::Seeking(VecDeque::new())) {
            LockState::Locked {
                origin, pending, ..
            } => {
                self.stats.lock_losses += 1;
                warn!(why, "demux: phase lock lost, re-locking");
                if suspect {
                    self.lock = LockState::Seeking(pending.into());
                } else {
                    for it in pending {
                        let label = self.label_at(origin, it.meta.index);
                        self.asm.push(&self.cfg, &mut self.stats, it, label, out);
                    }
                }
                self.asm.reset(&self.cfg, &mut self.stats, out);
            }
            // A gap while seeking: the window must be contiguous, so its frames are rejected and
            // counted as unlocked (replacing the window uncounted would lose them from the accounting).
            LockState::Seeking(w) => self.stats.unlocked += w.len() as u64,
            LockState::Off => self.lock = LockState::Off,
        }
    }

    pub(super) fn push_locking(&mut self, item: Item, out: &mut Vec<DemuxEvent>) {
        let p = self.cfg.period() as u64;
        match std::mem::replace(&mut self.lock, LockState::Off) {
            LockState::Off => unreachable!("push_locking without a lock"),
            LockState::Seeking(mut w) => {
                w.push_back(item);
                self.lock = LockState::Seeking(w);
                self.try_lock(out);
            }
            LockState::Locked {
                origin,
                mut pending,
                mut last_tracking,
            } => {
                let offset = |index: u64| ((index + p * (1 + origin / p) - origin) % p) as usize;
                let exposure: Vec<f32> = (0..p as usize).map(|k| self.cfg.exposure_at(k)).collect();
                // Brightness at exposure 1 (the slot's exposure undone), for the signature lock.
                let luma = |it: &Item| it.luma / exposure[offset(it.meta.index)];
                let mut release = false;
                let mut lost = None;
                match &self.cfg.phase {
                    PhaseSource::Tracking { min_ratio, .. } => {
                        let bright = self.cfg.all_on_mask();
                        if bright[offset(item.meta.index)] {
                            let max_cond = pending
                                .iter()
                                .filter(|it| !bright[offset(it.meta.index)])
                                .map(|it| it.luma)
                                .fold(0.0f32, f32::max);
                            if item.luma >= min_ratio * max_cond {
                                last_tracking = item.luma;
                                release = true;
                            } else {
                                lost = Some("all-on frame not where the lock expects it");
                            }
                        } else if item.luma * min_ratio > last_tracking {
                            lost = Some("bright frame where the lock expects a condition");
                        }
                        pending.push(item);
                    }
                    PhaseSource::Signature {
                        brightness,
                        min_correlation,
                    } => {
                        let end_of_period = offset(item.meta.index) == p as usize - 1;
                        pending.push(item);
                        if end_of_period {
                            let lum: Vec<f32> = pending.iter().map(luma).collect();
                            let sig: Vec<f32> = pending
                                .iter()
                                .map(|it| brightness[offset(it.meta.index)])
                                .collect();
                            // A short tail right after locking is confirmed by the lock window.
                            if lum.len() < 3 || pearson(&lum, &sig) >= *min_correlation {
                                release = true;
                            } else {
                                lost = Some("cycle brightness no longer matches the signature");
                            }
                        }
                    }
                    PhaseSource::Labels => unreachable!("labels need no lock"),
                }
                if release {
                    for it in std::mem::take(&mut pending) {
                        let l = self.label_at(origin, it.meta.index);
                        self.asm.push(&self.cfg, &mut self.stats, it, l, out);
                    }
                }
                self.lock = LockState::Locked {
                    origin,
                    pending,
                    last_tracking,
                };
                if let Some(why) = lost {
                    self.lose_lock(true, out, why);
                    self.try_lock(out);
                }
            }
        }
    }

    /// Tries to lock on the seek window; on success releases the confirmed frames.
    fn try_lock(&mut self, out: &mut Vec<DemuxEvent>) {
        let p = self.cfg.period();
        let need = 2 * p;
        let LockState::Seeking(w) = &mut self.lock else {
            return;
        };
        if w.len() < need {
            return;
        }
        while w.len() > need {
            w.pop_front();
            self.stats.unlocked += 1;
        }
        let raw: Vec<f32> = w.iter().map(|it| it.luma).collect();
        // Each frame's place in the window by its index: its position, unless the window holds
        // a gap (only where indices are frame-grid positions, see `indices_are_positions`).
        let rel: Vec<usize> = w
            .iter()
            .map(|it| (it.meta.index - w[0].meta.index) as usize)
            .collect();
        let found = self.find_phase(&raw, &rel);
        let Some(ph) = found else {
            // No lock yet: drop the oldest frame and wait for more.
            if let LockState::Seeking(w) = &mut self.lock {
                w.pop_front();
                self.stats.unlocked += 1;
            }
            return;
        };
        let LockState::Seeking(w) = std::mem::replace(&mut self.lock, LockState::Off) else {
            unreachable!()
        };
        let origin = w[0].meta.index + ph as u64;
        self.stats.locks += 1;
        info!(origin, "demux: phase locked");
        let mut last_tracking = 0.0;
        let tracking_lock = matches!(self.cfg.phase, PhaseSource::Tracking { .. });
        // With a tracking lock, frames before the first all-on frame in the window are only
        // confirmed on one side: reject them. Frames after the last one wait for the next.
        let bright = self.cfg.all_on_mask();
        let on_slot = |j: usize| bright[(rel[j] + p - ph) % p];
        let first_on = (0..w.len()).find(|&j| on_slot(j)).unwrap_or(0);
        let last_on = (0..w.len())
            .rev()
            .find(|&j| on_slot(j))
            .unwrap_or(w.len() - 1);
        let mut pending = Vec::new();
        for (j, it) in w.into_iter().enumerate() {
            if tracking_lock && j < first_on {
                self.stats.unlocked += 1;
                continue;
            }
            if tracking_lock && j > last_on {
                pending.push(it);
                continue;
            }
            if tracking_lock && on_slot(j) {
                last_tracking = it.luma;
            }
            let label = self.label_at(origin, it.meta.index);
            self.asm.push(&self.cfg, &mut self.stats, it, label, out);
        }
        self.lock = LockState::Locked {
            origin,
            pending,
            last_tracking,
        };
    }

    /// The phase of a seek window (`raw` brightness, `rel` each frame's index from the first):
    /// the offset from the window's first index of a frame at schedule offset 0, if exactly one
    /// phase fits.
    fn find_phase(&self, raw: &[f32], rel: &[usize]) -> Option<usize> {
        let p = self.cfg.period();
        // The window's brightness at exposure 1 if frame 0 of the window has schedule offset
        // `(p - ph) % p` (the slots' exposures undone under phase `ph`).
        let exposure: Vec<f32> = (0..p).map(|k| self.cfg.exposure_at(k)).collect();
        let lum_at = |ph: usize| -> Vec<f32> {
            raw.iter()
                .zip(rel)
                .map(|(&l, &r)| l / exposure[(r + p - ph) % p])
                .collect()
        };
        // Returns the offset from the window's first index of a frame at schedule offset 0.
        match &self.cfg.phase {
            PhaseSource::Tracking { min_ratio, .. } => {
                // Window frame j has schedule offset (rel[j] + p - ph) % p. The lock needs exactly
                // one phase to fit (validation excludes schedules where two always would).
                let bright = self.cfg.all_on_mask();
                let fits: Vec<usize> = (0..p)
                    .filter(|&ph| {
                        // Raw brightness: an all-on frame must be the brightest as captured.
                        // (Undoing the exposures per candidate phase would let a wrong phase
                        // hide bright frames in long-exposure slots.)
                        let lum = raw;
                        let on_slot = |j: usize| bright[(rel[j] + p - ph) % p];
                        let on = (0..lum.len())
                            .filter(|&j| on_slot(j))
                            .map(|j| lum[j])
                            .fold(f32::MAX, f32::min);
                        let off = (0..lum.len())
                            .filter(|&j| !on_slot(j))
                            .map(|j| lum[j])
                            .fold(0.0f32, f32::max);
                        // A window with a gap may miss every all-on slot of a phase: that phase
                        // is not confirmed by anything, so it does not fit.
                        on < f32::MAX && on >= min_ratio * off
                    })
                    .collect();
                (fits.len() == 1).then(|| fits[0])
            }
            PhaseSource::Signature {
                brightness,
                min_correlation,
            } => {
                let mut scores: Vec<(f32, usize)> = (0..p)
                    .map(|ph| {
                        // Window frame j has schedule offset (rel[j] + p - ph) % p.
                        let lum = lum_at(ph);
                        let sig: Vec<f32> = (0..lum.len())
                            .map(|j| brightness[(rel[j] + p - ph) % p])
                            .collect();
                        (pearson(&lum, &sig), ph)
                    })
                    .collect();
                scores.sort_by(|a, b| b.0.total_cmp(&a.0));
                let margin = scores.get(1).map_or(1.0, |s| scores[0].0 - s.0);
                let ph = scores[0].1;
                let lum = lum_at(ph);
                // Each half of the window must match on its own: a window that straddles a
                // phase slip matches worse in one half, and is not locked on.
                let halves_ok = (0..2).all(|h| {
                    let r = h * p..(h + 1) * p;
                    let sig: Vec<f32> = r
                        .clone()
                        .map(|j| brightness[(rel[j] + p - ph) % p])
                        .collect();
                    pearson(&lum[r], &sig) >= *min_correlation
                });
                (scores[0].0 >= *min_correlation && margin >= 0.05 && halves_ok).then_some(ph)
            }
            PhaseSource::Labels => None,
        }
    }
}

fn pearson(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len() as f64;
    let ma = a.iter().map(|&v| v as f64).sum::<f64>() / n;
    let mb = b.iter().map(|&v| v as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (x as f64 - ma, y as f64 - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        (sab / (saa * sbb).sqrt()) as f32
    }
}
