//! Frame sources: replay of a recording, closures/iterators (the simulator in the loop), a V4L2
//! camera (feature `v4l2`), and a fault-injecting wrapper for tests.
//!
//! A [`Source`] yields `(FrameMeta, Frame)` until it returns `Ok(None)` at the end of the stream.
//! Frames are planar f16 and should come from a [`BufferPool`] so steady streaming reuses buffers.

use crate::frame::{FrameMeta, Label};
use crate::image::{BufferPool, Frame};
use crate::recording::{Recording, RecordingError, ReplayForm};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A boxed error from caller-supplied code.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What a source knows about its stream before the first frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceInfo {
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
    /// Nominal frame rate.
    pub fps: f64,
    /// Condition names if the source knows them (a recording does; a camera does not).
    pub conditions: Option<Vec<String>>,
    /// Tracking-frame period if known.
    pub tracking_period: Option<u32>,
    /// Whether frames carry labels (`Label::Condition`/`Tracking`) rather than `Label::Unknown`.
    pub labelled: bool,
}

/// Errors from a source.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SourceError {
    /// Reading a recording failed.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// A capture device failed.
    #[error("{device}: {message}")]
    Device {
        /// Device path.
        device: String,
        /// What went wrong and what to do.
        message: String,
    },
    /// A caller-supplied source failed.
    #[error("source: {0}")]
    Other(BoxError),
}

/// A stream of frames.
pub trait Source: Send {
    /// The stream's size, rate and labelling.
    fn info(&self) -> SourceInfo;
    /// The next frame, `Ok(None)` at the end of the stream.
    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError>;
}

impl<S: Source + ?Sized> Source for Box<S> {
    fn info(&self) -> SourceInfo {
        (**self).info()
    }
    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        (**self).next_frame()
    }
}

/// Replays a [`Recording`], as fast as possible or paced by its timestamps (`realtime`).
pub struct ReplaySource {
    rec: Arc<Recording>,
    pos: usize,
    form: ReplayForm,
    realtime: bool,
    start: Option<(Instant, f64)>,
    pool: BufferPool<half::f16>,
    strip_labels: bool,
}

impl ReplaySource {
    /// Replays `rec` from its first frame, reading buffers from `pool`.
    pub fn new(rec: Arc<Recording>, form: ReplayForm, pool: BufferPool<half::f16>) -> Self {
        Self {
            rec,
            pos: 0,
            form,
            realtime: false,
            start: None,
            pool,
            strip_labels: false,
        }
    }
    /// Paces frames by their timestamps (first frame at once).
    pub fn realtime(mut self, on: bool) -> Self {
        self.realtime = on;
        self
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
        if self.pos >= self.rec.len() {
            return Ok(None);
        }
        let (mut meta, frame) = self.rec.read_frame(self.pos, self.form, &self.pool)?;
        self.pos += 1;
        if self.realtime {
            let (t0, ts0) = *self.start.get_or_insert((Instant::now(), meta.timestamp));
            let due = t0 + Duration::from_secs_f64((meta.timestamp - ts0).max(0.0));
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        if self.strip_labels {
            meta.label = Label::Unknown;
        }
        Ok(Some((meta, frame)))
    }
}

/// A source driven by a closure (e.g. relume's simulator rendering each frame on demand).
pub struct FnSource<F> {
    info: SourceInfo,
    next: F,
}

impl<F> FnSource<F>
where
    F: FnMut() -> Result<Option<(FrameMeta, Frame)>, SourceError> + Send,
{
    /// `next` is called for every frame until it returns `Ok(None)`.
    pub fn new(info: SourceInfo, next: F) -> Self {
        Self { info, next }
    }
}

impl<F> Source for FnSource<F>
where
    F: FnMut() -> Result<Option<(FrameMeta, Frame)>, SourceError> + Send,
{
    fn info(&self) -> SourceInfo {
        self.info.clone()
    }
    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        (self.next)()
    }
}

/// A source over any iterator of frames.
pub fn from_iter<I>(
    info: SourceInfo,
    iter: I,
) -> FnSource<impl FnMut() -> Result<Option<(FrameMeta, Frame)>, SourceError> + Send>
where
    I: IntoIterator<Item = (FrameMeta, Frame)>,
    I::IntoIter: Send,
{
    let mut it = iter.into_iter();
    FnSource::new(info, move || Ok(it.next()))
}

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

#[cfg(feature = "v4l2")]
pub use v4l2_capture::V4l2Source;

#[cfg(feature = "v4l2")]
mod v4l2_capture {
    //! V4L2 capture (YUYV), converted to linear planar f16 (sRGB transfer undone, BT.709 matrix).
    use super::*;
    use crate::image::Layout;
    use v4l::buffer::Type;
    use v4l::io::traits::CaptureStream;
    use v4l::prelude::*;
    use v4l::video::Capture;

    /// A V4L2 camera delivering YUYV frames. Frames are unlabelled; the demuxer locks the phase.
    pub struct V4l2Source {
        device: String,
        stream: MmapStream<'static>,
        width: usize,
        height: usize,
        fps: f64,
        pool: BufferPool<half::f16>,
        t0: Option<f64>,
    }

    impl V4l2Source {
        /// Opens `device` (e.g. `/dev/video0`) at `width`x`height`, YUYV.
        pub fn open(
            device: &str,
            width: u32,
            height: u32,
            fps: f64,
            pool: BufferPool<half::f16>,
        ) -> Result<Self, SourceError> {
            let err = |message: String| SourceError::Device {
                device: device.to_string(),
                message,
            };
            let dev = Device::with_path(device)
                .map_err(|e| err(format!("cannot open: {e} (is the camera connected?)")))?;
            let mut fmt = dev
                .format()
                .map_err(|e| err(format!("cannot get format: {e}")))?;
            fmt.width = width;
            fmt.height = height;
            fmt.fourcc = v4l::FourCC::new(b"YUYV");
            let fmt = dev
                .set_format(&fmt)
                .map_err(|e| err(format!("cannot set format: {e}")))?;
            if fmt.fourcc != v4l::FourCC::new(b"YUYV") {
                return Err(err(format!(
                    "camera offers {} instead of YUYV; choose a YUYV mode",
                    fmt.fourcc
                )));
            }
            // The stream borrows the device; keep the device alive for the program's lifetime.
            let dev: &'static Device = Box::leak(Box::new(dev));
            let stream = MmapStream::with_buffers(dev, Type::VideoCapture, 4)
                .map_err(|e| err(format!("cannot start streaming: {e}")))?;
            Ok(Self {
                device: device.to_string(),
                stream,
                width: fmt.width as usize,
                height: fmt.height as usize,
                fps,
                pool,
                t0: None,
            })
        }
    }

    fn srgb_to_linear(v: f32) -> f32 {
        if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        }
    }

    impl Source for V4l2Source {
        fn info(&self) -> SourceInfo {
            SourceInfo {
                width: self.width,
                height: self.height,
                fps: self.fps,
                conditions: None,
                tracking_period: None,
                labelled: false,
            }
        }

        fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
            let (buf, meta) = self.stream.next().map_err(|e| SourceError::Device {
                device: self.device.clone(),
                message: format!("capture failed: {e}"),
            })?;
            let (w, h) = (self.width, self.height);
            let mut img = self.pool.take(w, h, Layout::Planar);
            let n = w * h;
            let d = img.data_mut();
            for (p, px) in buf.chunks_exact(4).take(n / 2).enumerate() {
                let (y0, u, y1, v) = (px[0] as f32, px[1] as f32, px[2] as f32, px[3] as f32);
                for (k, y) in [y0, y1].into_iter().enumerate() {
                    let yy = (y - 16.0) / 219.0;
                    let (cb, cr) = ((u - 128.0) / 224.0, (v - 128.0) / 224.0);
                    let r = yy + 1.5748 * cr;
                    let g = yy - 0.1873 * cb - 0.4681 * cr;
                    let b = yy + 1.8556 * cb;
                    let i = 2 * p + k;
                    d[i] = half::f16::from_f32(srgb_to_linear(r.clamp(0.0, 1.0)));
                    d[n + i] = half::f16::from_f32(srgb_to_linear(g.clamp(0.0, 1.0)));
                    d[2 * n + i] = half::f16::from_f32(srgb_to_linear(b.clamp(0.0, 1.0)));
                }
            }
            let ts = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
            let t0 = *self.t0.get_or_insert(ts);
            Ok(Some((
                FrameMeta {
                    index: meta.sequence as u64,
                    timestamp: ts - t0,
                    label: Label::Unknown,
                },
                img,
            )))
        }
    }
}
