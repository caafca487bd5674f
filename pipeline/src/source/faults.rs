//! Fault injection for tests of the demuxer and the runtime: [`FaultySource`] wraps a source and
//! drops (visibly or with the gap hidden), duplicates, swaps or stalls chosen frames, counting
//! what it did in [`FaultCounts`].

use super::{Source, SourceError, SourceInfo};
use crate::frame::FrameMeta;
use crate::image::Frame;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

/// A fault to inject, keyed by the index of the inner source's frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// The frame never arrives (its index is missing downstream: a visible drop).
    Drop(u64),
    /// The frame is lost *and* later indices and timestamps close the gap, as when the light stage
    /// advanced but the camera missed the trigger: only the lighting phase shows it.
    DropHidden(u64),
    /// The frame arrives twice.
    Duplicate(u64),
    /// The frame arrives after the next one.
    SwapWithNext(u64),
    /// The source stalls before yielding the frame.
    Stall(u64, Duration),
}

/// Counts of the faults actually injected.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultCounts {
    /// Frames dropped (visible).
    pub dropped: u64,
    /// Frames dropped with the gap hidden.
    pub dropped_hidden: u64,
    /// Extra copies sent.
    pub duplicated: u64,
    /// Swaps done.
    pub swapped: u64,
    /// Stalls done.
    pub stalled: u64,
}

/// Wraps a source and injects [`Fault`]s (for tests of the demuxer and the runtime).
pub struct FaultySource<S> {
    inner: S,
    faults: Vec<Fault>,
    out: VecDeque<(FrameMeta, Frame)>,
    held: Option<(FrameMeta, Frame)>,
    hidden_shift: u64,
    fps: f64,
    counts: Arc<std::sync::Mutex<FaultCounts>>,
}

impl<S: Source> FaultySource<S> {
    /// Wraps `inner`.
    pub fn new(inner: S, faults: Vec<Fault>) -> Self {
        let fps = inner.info().fps;
        Self {
            inner,
            faults,
            out: VecDeque::new(),
            held: None,
            hidden_shift: 0,
            fps,
            counts: Default::default(),
        }
    }

    /// A handle to the counts, readable after the source has moved into a run.
    pub fn counts(&self) -> Arc<std::sync::Mutex<FaultCounts>> {
        self.counts.clone()
    }

    fn has(&self, f: impl Fn(&Fault) -> bool) -> bool {
        self.faults.iter().any(f)
    }
}

impl<S: Source> Source for FaultySource<S> {
    fn info(&self) -> SourceInfo {
        self.inner.info()
    }

    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        loop {
            if let Some(f) = self.out.pop_front() {
                return Ok(Some(f));
            }
            let Some((mut meta, frame)) = self.inner.next_frame()? else {
                return Ok(self.held.take());
            };
            let i = meta.index;
            let mut c = self.counts.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(Fault::Stall(_, d)) = self
                .faults
                .iter()
                .find(|f| matches!(f, Fault::Stall(j, _) if *j == i))
            {
                c.stalled += 1;
                std::thread::sleep(*d);
            }
            if self.has(|f| *f == Fault::Drop(i)) {
                c.dropped += 1;
                continue;
            }
            if self.has(|f| *f == Fault::DropHidden(i)) {
                c.dropped_hidden += 1;
                self.hidden_shift += 1;
                continue;
            }
            meta.index -= self.hidden_shift;
            meta.timestamp -= self.hidden_shift as f64 / self.fps;
            let dup = self.has(|f| *f == Fault::Duplicate(i));
            let swap = self.has(|f| *f == Fault::SwapWithNext(i));
            if dup {
                c.duplicated += 1;
                self.out.push_back((meta, frame.clone()));
            }
            if swap {
                c.swapped += 1;
                self.held = Some((meta, frame));
                continue;
            }
            self.out.push_back((meta, frame));
            if let Some(h) = self.held.take() {
                self.out.push_back(h);
            }
        }
    }
}
