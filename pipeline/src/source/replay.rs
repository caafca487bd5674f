//! Replay of a [`Recording`] as a [`Source`]: as fast as possible or paced by its timestamps, a
//! range of its positions, repeated passes that continue the capture indices and timestamps, and
//! labels stripped (to exercise the phase lock).

use super::{Source, SourceError, SourceInfo};
use crate::frame::{FrameMeta, Label};
use crate::image::{BufferPool, Frame};
use crate::recording::{Recording, ReplayForm};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Replays a [`Recording`], as fast as possible or paced by its timestamps (`realtime`).
pub struct ReplaySource {
    rec: Arc<Recording>,
    pos: usize,
    /// One past the last position replayed (the recording's length unless [`Self::range`]).
    end: usize,
    form: ReplayForm,
    realtime: bool,
    start: Option<(Instant, f64)>,
    pool: BufferPool<half::f16>,
    strip_labels: bool,
    /// The first position replayed (where each pass starts).
    first: usize,
    /// Passes over `first..end` (1 unless [`Self::repeat`]) and the current one.
    passes: u64,
    pass: u64,
}

impl ReplaySource {
    /// Replays `rec` from its first frame, reading buffers from `pool`.
    pub fn new(rec: Arc<Recording>, form: ReplayForm, pool: BufferPool<half::f16>) -> Self {
        Self {
            end: rec.len(),
            rec,
            pos: 0,
            form,
            realtime: false,
            start: None,
            pool,
            strip_labels: false,
            first: 0,
            passes: 1,
            pass: 0,
        }
    }
    /// Paces frames by their timestamps (first frame at once).
    pub fn realtime(mut self, on: bool) -> Self {
        self.realtime = on;
        self
    }
    /// Replays only the frames at positions `start..end` of the recording (one chunk of a
    /// sequence split across machines); positions past the end are clamped.
    pub fn range(mut self, start: usize, end: usize) -> Self {
        self.end = end.min(self.rec.len());
        self.pos = start.min(self.end);
        self.first = self.pos;
        self
    }
    /// Replays the frames `passes` times (at least once), each pass continuing the last one's
    /// capture indices and timestamps: pass `p` adds `p` times the span's index count
    /// (`last − first + 1`) and its duration (`last − first` timestamps plus one frame period),
    /// as a camera that kept running would. A recording of whole lighting cycles loops without
    /// a seam; any other length shows the demuxer a phase jump at each pass (a soak test of the
    /// phase lock). For long runs from a short recording: soak tests, latency percentiles.
    pub fn repeat(mut self, passes: u64) -> Self {
        self.passes = passes.max(1);
        self
    }
    /// Index and time offsets of pass `p`.
    fn pass_offset(&self, p: u64) -> (u64, f64) {
        if p == 0 || self.end <= self.first {
            return (0, 0.0);
        }
        let meta = |pos| self.rec.frame_meta(pos);
        match (meta(self.first), meta(self.end - 1)) {
            (Some(a), Some(b)) => {
                let fps = self.rec.manifest().fps;
                let period = if fps > 0.0 { 1.0 / fps } else { 0.0 };
                let count = b.index.saturating_sub(a.index) + 1;
                let duration = (b.timestamp - a.timestamp) + period;
                (p.saturating_mul(count), p as f64 * duration)
            }
            _ => (0, 0.0),
        }
    }
    /// Yields every frame as `Label::Unknown`, as a camera would (to exercise the phase lock).
    pub fn strip_labels(mut self, on: bool) -> Self {
        self.strip_labels = on;
        self
    }
}

impl Source for ReplaySource {
    fn info(&self) -> SourceInfo {
        let m = self.rec.manifest();
        SourceInfo {
            width: m.width as usize,
            height: m.height as usize,
            fps: m.fps,
            conditions: Some(m.conditions.iter().map(|c| c.name.clone()).collect()),
            tracking_period: m.tracking_period,
            // An empty recording is vacuously labelled (it has no frame whose label is unknown).
            labelled: !self.strip_labels
                && m.frames
                    .first()
                    .is_none_or(|f| f.condition != Label::Unknown),
        }
    }

    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        if self.pos >= self.end && self.pass + 1 < self.passes && self.end > self.first {
            self.pass += 1;
            self.pos = self.first;
        }
        if self.pos >= self.end {
            return Ok(None);
        }
        let (mut meta, frame) = self.rec.read_frame(self.pos, self.form, &self.pool)?;
        self.pos += 1;
        let (di, dt) = self.pass_offset(self.pass);
        // Saturating: a manifest's indices near u64::MAX must not wrap (or panic) on a repeat.
        meta.index = meta.index.saturating_add(di);
        meta.timestamp += dt;
        if self.realtime {
            let (t0, ts0) = *self.start.get_or_insert((Instant::now(), meta.timestamp));
            // A timestamp span beyond what a Duration or an Instant holds (a broken manifest)
            // is not waited for (`Duration::from_secs_f64` would panic on it).
            let due = Duration::try_from_secs_f64((meta.timestamp - ts0).max(0.0))
                .ok()
                .and_then(|d| t0.checked_add(d));
            if let Some(wait) = due.and_then(|due| due.checked_duration_since(Instant::now())) {
                std::thread::sleep(wait);
            }
        }
        if self.strip_labels {
            meta.label = Label::Unknown;
        }
        Ok(Some((meta, frame)))
    }
}
