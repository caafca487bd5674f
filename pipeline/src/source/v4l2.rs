//! V4L2 capture (YUYV), converted to linear planar f16 (sRGB transfer undone, BT.709 matrix,
//! limited range).
//!
//! A driver's buffer is `bytesperline` (the stride) bytes per row, which may exceed `2 * width`;
//! rows are read at the stride. A buffer whose `bytesused` is less than the frame needs, or that
//! the driver flags as corrupted, is rejected — counted in [`V4l2Stats`], logged, and skipped —
//! so a frame never carries stale pixels from an earlier fill of the buffer. Frame indices and
//! timestamps come from the driver (`sequence`, `timestamp`) and are made monotonic.

use super::{Source, SourceError, SourceInfo};
use crate::frame::{FrameMeta, Label};
use crate::image::{BufferPool, Frame, Layout};
use std::time::{Duration, Instant};
use v4l::buffer::{Flags, Metadata, Type};
use v4l::io::traits::CaptureStream;
use v4l::prelude::*;
use v4l::video::Capture;

/// The geometry of a YUYV buffer: `stride` bytes per row (at least `2 * width`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct YuyvLayout {
    /// Pixels per row (even).
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes per row in the buffer (`bytesperline`).
    pub stride: usize,
}

impl YuyvLayout {
    /// A layout, or why it cannot be one (odd width, stride shorter than a row).
    pub fn new(width: usize, height: usize, stride: usize) -> Result<Self, String> {
        if width % 2 == 1 {
            return Err(format!("YUYV needs an even width, got {width}"));
        }
        if stride < 2 * width {
            return Err(format!(
                "bytesperline {stride} is less than a {width}-pixel YUYV row ({} bytes)",
                2 * width
            ));
        }
        Ok(Self {
            width,
            height,
            stride,
        })
    }

    /// Tightly packed (`stride = 2 * width`).
    pub fn packed(width: usize, height: usize) -> Result<Self, String> {
        Self::new(width, height, 2 * width)
    }

    /// The fewest bytes that hold every pixel: full strides for all rows but the last.
    pub fn min_bytes(&self) -> usize {
        if self.height == 0 {
            0
        } else {
            self.stride * (self.height - 1) + 2 * self.width
        }
    }

    fn check(&self, got: usize) -> Result<(), YuyvError> {
        if got < self.min_bytes() {
            return Err(YuyvError::Short {
                got,
                need: self.min_bytes(),
                layout: *self,
            });
        }
        Ok(())
    }
}

/// Why a YUYV buffer cannot be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum YuyvError {
    /// The buffer holds fewer bytes than the frame needs.
    #[error(
        "short buffer: {got} bytes, a {}x{} YUYV frame with bytesperline {} needs {need}",
        layout.width, layout.height, layout.stride
    )]
    Short {
        /// Bytes the driver filled (`bytesused`).
        got: usize,
        /// Bytes the frame needs.
        need: usize,
        /// The frame's geometry.
        layout: YuyvLayout,
    },
    /// The output image's size is not the layout's.
    #[error("output is {found:?}, the frame is {expected:?}")]
    OutputSize {
        /// The layout's width and height.
        expected: (usize, usize),
        /// The output's.
        found: (usize, usize),
    },
}

/// Copies the pixels of a strided YUYV buffer into `out`, packed (`2 * width` bytes per row).
pub fn pack_yuyv(buf: &[u8], layout: YuyvLayout, out: &mut Vec<u8>) -> Result<(), YuyvError> {
    layout.check(buf.len())?;
    out.clear();
    out.reserve(2 * layout.width * layout.height);
    for y in 0..layout.height {
        let row = &buf[y * layout.stride..][..2 * layout.width];
        out.extend_from_slice(row);
    }
    Ok(())
}

fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

const LUT_STEPS: usize = 4096;

/// `srgb_to_linear` at `LUT_STEPS + 1` points of [0, 1] (plus one guard entry).
fn linear_lut() -> &'static [f32] {
    static LUT: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    LUT.get_or_init(|| {
        let mut t: Vec<f32> = (0..=LUT_STEPS)
            .map(|i| srgb_to_linear(i as f32 / LUT_STEPS as f32))
            .collect();
        t.push(1.0);
        t
    })
}

/// `srgb_to_linear(v.clamp(0, 1))` by linear interpolation in [`linear_lut`]: within 1e-6 of
/// the formula, far below f16 resolution, and several times faster than `powf` (which matters
/// at camera rates, and more in an emulated guest).
#[inline]
fn to_linear(lut: &[f32], v: f32) -> f32 {
    let x = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) } * LUT_STEPS as f32;
    let i = (x as usize).min(LUT_STEPS);
    let f = x - i as f32;
    lut[i] + f * (lut[i + 1] - lut[i])
}

/// Converts a strided YUYV buffer (BT.709, limited range, sRGB transfer) into `out`, linear
/// planar RGB of the layout's size. Every output pixel is written, or none (an error).
pub fn yuyv_to_linear(buf: &[u8], layout: YuyvLayout, out: &mut Frame) -> Result<(), YuyvError> {
    layout.check(buf.len())?;
    let (w, h) = (layout.width, layout.height);
    if (out.width(), out.height()) != (w, h) || out.layout() != Layout::Planar {
        return Err(YuyvError::OutputSize {
            expected: (w, h),
            found: (out.width(), out.height()),
        });
    }
    let n = w * h;
    let lut = linear_lut();
    let d = out.data_mut();
    for y in 0..h {
        let row = &buf[y * layout.stride..][..2 * w];
        for (p, px) in row.chunks_exact(4).enumerate() {
            let (y0, u, y1, v) = (px[0] as f32, px[1] as f32, px[2] as f32, px[3] as f32);
            let (cb, cr) = ((u - 128.0) / 224.0, (v - 128.0) / 224.0);
            for (k, luma) in [y0, y1].into_iter().enumerate() {
                let yy = (luma - 16.0) / 219.0;
                let r = yy + 1.5748 * cr;
                let g = yy - 0.1873 * cb - 0.4681 * cr;
                let b = yy + 1.8556 * cb;
                let i = y * w + 2 * p + k;
                d[i] = half::f16::from_f32(to_linear(lut, r));
                d[n + i] = half::f16::from_f32(to_linear(lut, g));
                d[2 * n + i] = half::f16::from_f32(to_linear(lut, b));
            }
        }
    }
    Ok(())
}

/// How to open a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Config {
    /// Requested width (the driver may choose another; [`V4l2Source::info`] tells).
    pub width: u32,
    /// Requested height.
    pub height: u32,
    /// Nominal frame rate (requested with `VIDIOC_S_PARM`, best effort).
    pub fps: f64,
    /// Driver buffers to request (`VIDIOC_REQBUFS`; the driver may grant fewer or more).
    pub buffers: u32,
    /// Give up when no frame arrives for this long (`None`: wait for ever).
    pub timeout: Option<Duration>,
    /// Give up after this many rejected buffers in a row (short or flagged as corrupted).
    pub max_consecutive_rejects: u32,
}

impl V4l2Config {
    /// `width`x`height` at `fps`, 4 buffers, no timeout.
    pub fn new(width: u32, height: u32, fps: f64) -> Self {
        Self {
            width,
            height,
            fps,
            buffers: 4,
            timeout: None,
            max_consecutive_rejects: 32,
        }
    }
}

/// What the source has seen so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct V4l2Stats {
    /// Frames delivered.
    pub frames: u64,
    /// Buffers rejected because `bytesused` was less than the frame needs.
    pub short_buffers: u64,
    /// Buffers rejected because the driver flagged them as corrupted (`V4L2_BUF_FLAG_ERROR`).
    pub error_buffers: u64,
    /// Frames whose driver timestamp went backwards (their timestamp was held at the last one).
    pub timestamp_regressions: u64,
    /// Frames whose driver sequence number did not advance (their index was advanced by one).
    pub sequence_regressions: u64,
    /// Frames the driver's sequence numbers say were skipped.
    pub sequence_gaps: u64,
}

/// The driver's own numbers for one delivered frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawFrameMeta {
    /// `v4l2_buffer.sequence`.
    pub sequence: u32,
    /// `v4l2_buffer.timestamp`, seconds (the driver's clock, usually `CLOCK_MONOTONIC`).
    pub driver_timestamp: f64,
    /// `v4l2_buffer.bytesused`.
    pub bytesused: u32,
    /// `v4l2_buffer.flags`.
    pub flags: u32,
    /// The monotonic metadata the source gives the pipeline for this frame.
    pub meta: FrameMeta,
}

/// A V4L2 camera delivering YUYV frames. Frames are unlabelled; the demuxer locks the phase.
pub struct V4l2Source {
    device: String,
    stream: MmapStream<'static>,
    layout: YuyvLayout,
    fps: f64,
    buffers: u32,
    max_rejects: u32,
    pool: BufferPool<half::f16>,
    clock: Clock,
    stats: V4l2Stats,
}

/// Makes driver indices and timestamps monotonic.
#[derive(Debug, Default)]
struct Clock {
    /// First driver timestamp (or host time when the driver gives none) and its host instant.
    t0: Option<(f64, Instant)>,
    last: Option<(u32, u64, f64)>,
}

impl Clock {
    /// (index, timestamp) for a frame with driver `seq` and driver time `ts` (0 = none).
    fn stamp(&mut self, seq: u32, ts: f64, stats: &mut V4l2Stats) -> (u64, f64) {
        let now = Instant::now();
        let (ts0, i0) = *self.t0.get_or_insert((ts, now));
        // A driver that fills no timestamp: time since the first frame on the host's clock.
        let t = if ts0 == 0.0 {
            now.duration_since(i0).as_secs_f64()
        } else {
            ts - ts0
        };
        let (index, t) = match self.last {
            None => (0, t.max(0.0)),
            Some((last_seq, last_index, last_t)) => {
                // Sequence numbers are u32 and wrap; a step of 2^31 or more is backwards.
                let step = seq.wrapping_sub(last_seq);
                let index = if step == 0 || step >= 1 << 31 {
                    stats.sequence_regressions += 1;
                    last_index + 1
                } else {
                    stats.sequence_gaps += u64::from(step - 1);
                    last_index + u64::from(step)
                };
                let t = if t < last_t {
                    stats.timestamp_regressions += 1;
                    last_t
                } else {
                    t
                };
                (index, t)
            }
        };
        self.last = Some((seq, index, t));
        (index, t)
    }
}

impl V4l2Source {
    /// Opens `device` (e.g. `/dev/video0`) at `width`x`height`, YUYV, 4 buffers, no timeout.
    pub fn open(
        device: &str,
        width: u32,
        height: u32,
        fps: f64,
        pool: BufferPool<half::f16>,
    ) -> Result<Self, SourceError> {
        Self::open_with(device, &V4l2Config::new(width, height, fps), pool)
    }

    /// Opens `device` with `config`.
    pub fn open_with(
        device: &str,
        config: &V4l2Config,
        pool: BufferPool<half::f16>,
    ) -> Result<Self, SourceError> {
        let err = |message: String| SourceError::Device {
            device: device.to_string(),
            message,
        };
        if config.buffers == 0 {
            return Err(err("buffers must be at least 1".into()));
        }
        let dev = Device::with_path(device)
            .map_err(|e| err(format!("cannot open: {e} (is the camera connected?)")))?;
        let mut fmt = dev
            .format()
            .map_err(|e| err(format!("cannot get format: {e}")))?;
        fmt.width = config.width;
        fmt.height = config.height;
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
        // bytesperline 0 means "packed" for some drivers.
        let stride = if fmt.stride == 0 {
            2 * fmt.width as usize
        } else {
            fmt.stride as usize
        };
        let layout = YuyvLayout::new(fmt.width as usize, fmt.height as usize, stride)
            .map_err(|m| err(format!("unusable format {}x{}: {m}", fmt.width, fmt.height)))?;
        if config.fps.is_finite() && config.fps > 0.0 {
            let (num, den) = crate::recording::fps_rational(config.fps);
            let interval = v4l::fraction::Fraction::new(den, num.max(1) as u32);
            if let Err(e) = dev.set_params(&v4l::video::capture::Parameters::new(interval)) {
                tracing::debug!(device, "cannot request {} fps: {e}", config.fps);
            }
        }
        // The stream keeps its own handle on the device; the device itself may go.
        let mut stream = MmapStream::with_buffers(&dev, Type::VideoCapture, config.buffers)
            .map_err(|e| err(format!("cannot map {} buffers: {e}", config.buffers)))?;
        if let Some(t) = config.timeout {
            stream.set_timeout(t);
        }
        Ok(Self {
            device: device.to_string(),
            stream,
            layout,
            fps: config.fps,
            buffers: config.buffers,
            max_rejects: config.max_consecutive_rejects.max(1),
            pool,
            clock: Clock::default(),
            stats: V4l2Stats::default(),
        })
    }

    /// The negotiated geometry (width, height, bytesperline).
    pub fn layout(&self) -> YuyvLayout {
        self.layout
    }

    /// The buffer count requested.
    pub fn buffers(&self) -> u32 {
        self.buffers
    }

    /// Changes how long [`Source::next_frame`] waits for a frame (`None`: for ever).
    pub fn set_timeout(&mut self, timeout: Option<Duration>) {
        match timeout {
            Some(t) => self.stream.set_timeout(t),
            None => self.stream.clear_timeout(),
        }
    }

    /// Counts of delivered and rejected frames.
    pub fn stats(&self) -> V4l2Stats {
        self.stats
    }

    /// Waits for the next good buffer and hands its bytes to `f`; rejects short and corrupted
    /// buffers (counted and logged).
    fn next_with<R>(
        &mut self,
        mut f: impl FnMut(&[u8]) -> Result<R, YuyvError>,
    ) -> Result<(R, RawFrameMeta), SourceError> {
        let mut rejected = 0u32;
        loop {
            let (buf, meta): (&[u8], &Metadata) =
                self.stream.next().map_err(|e| SourceError::Device {
                    device: self.device.clone(),
                    message: if e.kind() == std::io::ErrorKind::TimedOut {
                        "no frame within the timeout (is the camera streaming?)".into()
                    } else {
                        format!("capture failed: {e}")
                    },
                })?;
            let meta = *meta;
            // bytesused 0 from a driver that does not fill it: the whole buffer is the frame.
            let used = if meta.bytesused == 0 {
                buf.len()
            } else {
                (meta.bytesused as usize).min(buf.len())
            };
            let reject = if meta.flags.contains(Flags::ERROR) {
                self.stats.error_buffers += 1;
                Some("the driver flagged the buffer as corrupted".to_string())
            } else {
                match f(&buf[..used]) {
                    Ok(r) => {
                        let ts = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
                        let (index, timestamp) =
                            self.clock.stamp(meta.sequence, ts, &mut self.stats);
                        self.stats.frames += 1;
                        return Ok((
                            r,
                            RawFrameMeta {
                                sequence: meta.sequence,
                                driver_timestamp: ts,
                                bytesused: meta.bytesused,
                                flags: meta.flags.bits(),
                                meta: FrameMeta {
                                    index,
                                    timestamp,
                                    label: Label::Unknown,
                                },
                            },
                        ));
                    }
                    Err(e) => {
                        if matches!(e, YuyvError::Short { .. }) {
                            self.stats.short_buffers += 1;
                        }
                        Some(e.to_string())
                    }
                }
            };
            if let Some(why) = reject {
                rejected += 1;
                tracing::warn!(
                    device = %self.device,
                    sequence = meta.sequence,
                    "frame rejected: {why}"
                );
                if rejected >= self.max_rejects {
                    return Err(SourceError::Device {
                        device: self.device.clone(),
                        message: format!("{rejected} buffers in a row rejected; last: {why}"),
                    });
                }
            }
        }
    }

    /// The next frame's pixels as packed YUYV (`2 * width` bytes per row) in `out`, with the
    /// driver's numbers.
    pub fn next_raw(&mut self, out: &mut Vec<u8>) -> Result<RawFrameMeta, SourceError> {
        let layout = self.layout;
        let ((), m) = self.next_with(|buf| pack_yuyv(buf, layout, out))?;
        Ok(m)
    }
}

impl Source for V4l2Source {
    fn info(&self) -> SourceInfo {
        SourceInfo {
            width: self.layout.width,
            height: self.layout.height,
            fps: self.fps,
            conditions: None,
            tracking_period: None,
            labelled: false,
        }
    }

    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        let layout = self.layout;
        let pool = self.pool.clone();
        let (img, m) = self.next_with(|buf| {
            let mut img = pool.take(layout.width, layout.height, Layout::Planar);
            yuyv_to_linear(buf, layout, &mut img)?;
            Ok(img)
        })?;
        Ok(Some((m.meta, img)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4x2 frame: pixel (x, y) has luma 16 + 10 * (x + 4 * y), chroma neutral.
    fn frame_bytes(stride: usize, fill: u8) -> Vec<u8> {
        let mut b = vec![fill; stride * 2];
        for y in 0..2 {
            for x in 0..4 {
                b[y * stride + 2 * x] = 16 + 10 * (x + 4 * y) as u8;
                b[y * stride + 2 * x + 1] = 128;
            }
        }
        b
    }

    fn convert(buf: &[u8], layout: YuyvLayout) -> Result<Frame, YuyvError> {
        let mut out = Frame::new(layout.width, layout.height, Layout::Planar);
        yuyv_to_linear(buf, layout, &mut out).map(|()| out)
    }

    #[test]
    fn stride_padding_is_skipped() {
        let packed = convert(&frame_bytes(8, 0), YuyvLayout::packed(4, 2).unwrap()).unwrap();
        // 6 bytes of padding per row, filled with a bright value that must not show.
        let padded = convert(&frame_bytes(14, 235), YuyvLayout::new(4, 2, 14).unwrap()).unwrap();
        assert_eq!(packed, padded);
        // And the rows are the right ones: luma grows along x and then y.
        let g: Vec<f32> = (0..8).map(|i| padded.get(i % 4, i / 4)[1]).collect();
        assert!(g.windows(2).all(|w| w[1] > w[0]), "{g:?}");
        assert_eq!(g[0], 0.0);
    }

    #[test]
    fn pack_removes_the_stride() {
        let mut out = Vec::new();
        pack_yuyv(
            &frame_bytes(14, 7),
            YuyvLayout::new(4, 2, 14).unwrap(),
            &mut out,
        )
        .unwrap();
        assert_eq!(out, frame_bytes(8, 0));
        // The last row needs no padding after it.
        let b = frame_bytes(14, 7);
        pack_yuyv(&b[..14 + 8], YuyvLayout::new(4, 2, 14).unwrap(), &mut out).unwrap();
        assert_eq!(out, frame_bytes(8, 0));
    }

    #[test]
    fn a_short_buffer_is_an_error_and_leaves_no_partial_frame() {
        let l = YuyvLayout::new(4, 2, 14).unwrap();
        let b = frame_bytes(14, 0);
        let mut out = Frame::new(4, 2, Layout::Planar);
        out.fill(half::f16::from_f32(0.25));
        let e = yuyv_to_linear(&b[..14 + 7], l, &mut out).unwrap_err();
        assert_eq!(
            e,
            YuyvError::Short {
                got: 21,
                need: 22,
                layout: l
            }
        );
        assert!(e.to_string().contains("21 bytes"), "{e}");
        assert!(out.data().iter().all(|v| v.to_f32() == 0.25), "untouched");
        let mut packed = vec![1, 2, 3];
        assert!(pack_yuyv(&[], l, &mut packed).is_err());
    }

    #[test]
    fn bad_layouts_are_refused() {
        assert!(YuyvLayout::new(3, 2, 6).is_err());
        assert!(YuyvLayout::new(4, 2, 7).is_err());
        assert_eq!(YuyvLayout::new(4, 0, 8).unwrap().min_bytes(), 0);
        let mut small = Frame::new(2, 2, Layout::Planar);
        assert!(matches!(
            yuyv_to_linear(
                &frame_bytes(8, 0),
                YuyvLayout::packed(4, 2).unwrap(),
                &mut small
            ),
            Err(YuyvError::OutputSize { .. })
        ));
    }

    #[test]
    fn colours_follow_bt709_limited_range() {
        // White, black, and a saturated red pixel pair.
        let l = YuyvLayout::packed(2, 1).unwrap();
        let white = convert(&[235, 128, 235, 128], l).unwrap();
        assert!(white.get(0, 0).iter().all(|&v| (v - 1.0).abs() < 1e-3));
        let black = convert(&[16, 128, 16, 128], l).unwrap();
        assert_eq!(black.get(1, 0), [0.0; 3]);
        // BT.709 red: Y' = 63, Cb = 102, Cr = 240.
        let red = convert(&[63, 102, 63, 240], l).unwrap().get(0, 0);
        assert!(red[0] > 0.95 && red[1] < 0.01 && red[2] < 0.01, "{red:?}");
    }

    #[test]
    fn the_linear_table_matches_the_formula() {
        let lut = linear_lut();
        let mut worst = 0.0f32;
        for k in 0..=100_000 {
            let v = k as f32 / 100_000.0;
            worst = worst.max((to_linear(lut, v) - srgb_to_linear(v)).abs());
        }
        assert!(worst < 1e-6, "{worst}");
        assert_eq!(to_linear(lut, -0.5), 0.0);
        assert_eq!(to_linear(lut, 1.5), 1.0);
        assert_eq!(to_linear(lut, f32::NAN), 0.0);
    }

    #[test]
    fn clock_is_monotonic_and_counts_gaps() {
        let mut s = V4l2Stats::default();
        let mut c = Clock::default();
        assert_eq!(c.stamp(10, 100.0, &mut s), (0, 0.0));
        assert_eq!(c.stamp(11, 100.01, &mut s).0, 1);
        // Two frames lost.
        assert_eq!(c.stamp(14, 100.04, &mut s).0, 4);
        assert_eq!(s.sequence_gaps, 2);
        // Timestamp and sequence going backwards: held and advanced.
        let (i, t) = c.stamp(13, 99.0, &mut s);
        assert_eq!(i, 5);
        assert!((t - 0.04).abs() < 1e-9, "{t}");
        assert_eq!((s.sequence_regressions, s.timestamp_regressions), (1, 1));
        // u32 wrap-around is forward.
        let mut c = Clock::default();
        c.stamp(u32::MAX, 1.0, &mut s);
        assert_eq!(c.stamp(0, 1.01, &mut s).0, 1);
        // No driver timestamps: host time, still monotonic.
        let mut c = Clock::default();
        let a = c.stamp(0, 0.0, &mut s).1;
        let b = c.stamp(1, 0.0, &mut s).1;
        assert!(b >= a);
    }
}
