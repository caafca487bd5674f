//! Studio captures as [`Source`]s: a numbered image sequence ([`SequenceSource`]) and a video
//! file ([`VideoSource`]). Both decode to code values ([`RawFrame`]), run them through the
//! [`Camera`] into planar linear f16 frames from a buffer pool, and yield them unlabelled: the
//! demuxer's phase lock (`tracking` or `signature`) finds the lighting schedule, as for a camera.
//!
//! Capture indices are grid positions: frame number `start + k·step` of a sequence is index `k`,
//! and a video frame's index is its presentation time times the frame rate. A missing file, or a
//! frame that cannot be decoded, leaves a gap in the indices, which the demuxer counts as a
//! dropped frame; the file, the frame and the reason are logged at `warn` and kept in
//! [`IngestStats`], and the run goes on. Only a source whose first frame fails stops at open.

use crate::camera::Camera;
use crate::decode::{decode_still, RawFrame, StillFormat, StillOptions};
use crate::ffmpeg::{FfmpegFrames, StreamInfo};
use crate::pattern::FrameFiles;
use crate::IngestError;
use relume_pipeline::frame::{FrameMeta, Label};
use relume_pipeline::image::{BufferPool, Frame, Layout};
use relume_pipeline::source::{Source, SourceError, SourceInfo};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};

/// What a capture source met: decode failures (frames lost) and saturated pixels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IngestStats {
    /// What the first frame is: the file format or codec, the pixel type and the channels.
    pub format: String,
    /// Frames decoded and converted.
    pub decoded: u64,
    /// Frames lost because their file is missing (sequences) .
    pub missing: u64,
    /// Frames lost because they could not be decoded or had another size: `(index, file, why)`.
    pub failed: Vec<(u64, PathBuf, String)>,
    /// Frames with at least one saturated pixel.
    pub saturated_frames: u64,
    /// Saturated pixels over all frames.
    pub saturated_pixels: u64,
    /// Saturated pixels per frame index (frames with none are not listed).
    pub saturation: Vec<(u64, u64)>,
    /// A live camera's losses by kind (incomplete buffers, underruns, lost packets, …), in the
    /// camera's own terms; empty for files.
    pub dropped: Vec<(String, u64)>,
}

impl IngestStats {
    /// Saturated pixels of the frame with capture index `index` (0 if none or not seen).
    #[must_use]
    pub fn saturated_at(&self, index: u64) -> u64 {
        // Booked in index order (sequences and videos deliver frames in order).
        self.saturation
            .binary_search_by_key(&index, |&(i, _)| i)
            .map_or(0, |k| self.saturation[k].1)
    }
}

impl std::fmt::Display for IngestStats {
    /// One line: frames decoded, lost (missing, undecodable: the first named) and saturated.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} frames decoded, {} missing, {} undecodable",
            self.decoded,
            self.missing,
            self.failed.len()
        )?;
        if let Some((index, path, why)) = self.failed.first() {
            write!(f, " (first: frame {index}, {}: {why})", path.display())?;
        }
        if !self.dropped.is_empty() {
            let kinds: Vec<String> = self
                .dropped
                .iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect();
            write!(f, "; camera: {}", kinds.join(", "))?;
        }
        write!(
            f,
            "; {} frames with saturated pixels ({} pixels: flagged on the relit frames, not masked)",
            self.saturated_frames, self.saturated_pixels
        )
    }
}

/// A shared handle on a source's [`IngestStats`] (the run reads it after the source is gone).
pub type StatsHandle = Arc<Mutex<IngestStats>>;

/// The schedule a capture without a manifest is read with (from the run file).
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureSchedule {
    /// The capture's frame rate; for a video, overrides the container's (a high-speed camera's
    /// export often states its playback rate).
    pub fps: Option<f64>,
    /// Condition names, in order.
    pub conditions: Vec<String>,
    /// A tracking frame every T frames, if any.
    pub tracking_period: Option<u32>,
}

/// `what`, then the raw frame's pixel type and channels (`PNG, 16-bit, RGB`).
fn describe(what: &str, raw: &RawFrame) -> String {
    let depth = if raw.bits == 0 {
        "float".to_string()
    } else {
        format!("{}-bit", raw.bits)
    };
    let channels = match raw.channels {
        1 => "one channel (mono or a Bayer mosaic)",
        _ => "RGB",
    };
    format!("{what}, {depth}, {channels}, {}x{}", raw.width, raw.height)
}

/// Converts a raw frame through the camera into a pooled frame; returns it with its saturated
/// pixels.
fn convert_frame(
    camera: &mut Camera,
    raw: &RawFrame,
    pool: &BufferPool<half::f16>,
) -> Result<(Frame, usize), IngestError> {
    let mut frame = pool.take(raw.width, raw.height, Layout::Planar);
    let saturated = camera.convert(raw, frame.data_mut())?;
    Ok((frame, saturated))
}

/// Books a converted frame and its saturation (in index order, which
/// [`IngestStats::saturated_at`] relies on). Every capture source calls it, a camera's too.
pub fn book(stats: &StatsHandle, index: u64, saturated: usize) {
    let mut s = stats.lock().unwrap_or_else(|e| e.into_inner());
    s.decoded += 1;
    if saturated > 0 {
        s.saturated_frames += 1;
        s.saturated_pixels += saturated as u64;
        s.saturation.push((index, saturated as u64));
    }
}

/// Converts a raw frame through the camera into a pooled frame and books its saturation.
fn convert(
    camera: &mut Camera,
    raw: &RawFrame,
    pool: &BufferPool<half::f16>,
    index: u64,
    stats: &StatsHandle,
) -> Result<Frame, IngestError> {
    let (frame, saturated) = convert_frame(camera, raw, pool)?;
    book(stats, index, saturated);
    Ok(frame)
}

/// A numbered image sequence (EXR, TIFF, PNG or DPX).
pub struct SequenceSource {
    files: FrameFiles,
    format: StillFormat,
    options: StillOptions,
    next: usize,
    fps: f64,
    schedule: CaptureSchedule,
    /// The camera fitted to the first frame; decode jobs convert with clones of it.
    camera: Camera,
    /// The first frame, decoded at open (for its size), yielded first.
    first: Option<(FrameMeta, Frame)>,
    size: (usize, usize),
    pool: BufferPool<half::f16>,
    stats: StatsHandle,
    /// Frames being decoded and converted ahead on rayon's pool, in order: (file position,
    /// result).
    ahead: VecDeque<(usize, Receiver<Job>)>,
    /// Decode buffers and fitted cameras (their scratch), returned by finished jobs for reuse.
    spare: Vec<(RawFrame, Camera)>,
}

/// A decode job: its result (the frame and its saturated pixels), and the buffer and camera it
/// used, returned for reuse.
struct Job {
    result: Result<(Frame, usize), IngestError>,
    raw: RawFrame,
    camera: Camera,
}

impl SequenceSource {
    /// Opens the sequence `files` and decodes its first frame (which fixes the frame size and the
    /// camera's code range).
    ///
    /// # Errors
    /// An unsupported format, a first frame that cannot be decoded, a camera that does not fit
    /// it (a Bayer pattern for an RGB file), or no frame rate.
    pub fn open(
        files: FrameFiles,
        options: StillOptions,
        schedule: CaptureSchedule,
        mut camera: Camera,
        pool: BufferPool<half::f16>,
    ) -> Result<Self, IngestError> {
        let first = files
            .files
            .first()
            .expect("resolve() returns at least one file")
            .clone();
        let format = StillFormat::of(&first.path)?;
        let fps = schedule.fps.ok_or_else(|| IngestError::Schedule {
            message: format!(
                "{}: an image sequence has no frame rate; set `[source] fps`",
                files.pattern
            ),
        })?;
        let mut raw = RawFrame::default();
        decode_still(&first.path, format, &options, &mut raw)?;
        camera.fit_format(&first.path, &raw)?;
        let stats = StatsHandle::default();
        stats.lock().expect("a new lock").format =
            describe(&format!("{format:?}").to_uppercase(), &raw);
        let index = files.position(first.number);
        if index > 0 {
            // Frame numbers from `start` up to the first file: dropped before the stream began.
            stats.lock().expect("a new lock").missing += index;
            tracing::warn!(
                "{}: the first {index} frame numbers from the start have no file (counted as dropped)",
                files.pattern
            );
        }
        let frame = convert(&mut camera, &raw, &pool, index, &stats)?;
        let meta = FrameMeta {
            index,
            timestamp: index as f64 / fps,
            label: Label::Unknown,
        };
        let camera_for_reuse = camera.clone();
        Ok(Self {
            size: (raw.width, raw.height),
            files,
            format,
            options,
            next: 1,
            fps,
            schedule,
            camera,
            first: Some((meta, frame)),
            pool,
            stats,
            ahead: VecDeque::new(),
            spare: vec![(raw, camera_for_reuse)],
        })
    }

    /// The shared statistics (decode failures, saturation).
    #[must_use]
    pub fn stats(&self) -> StatsHandle {
        self.stats.clone()
    }

    /// The resolved files.
    #[must_use]
    pub fn files(&self) -> &FrameFiles {
        &self.files
    }
}

impl Source for SequenceSource {
    fn info(&self) -> SourceInfo {
        SourceInfo {
            width: self.size.0,
            height: self.size.1,
            fps: self.fps,
            conditions: Some(self.schedule.conditions.clone()),
            tracking_period: self.schedule.tracking_period,
            labelled: false,
        }
    }

    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        if let Some(f) = self.first.take() {
            return Ok(Some(f));
        }
        self.decode_ahead();
        while let Some((pos, job)) = self.ahead.pop_front() {
            let file = self.files.files[pos].clone();
            let index = self.files.position(file.number);
            let prev = self.files.files[pos - 1].number;
            let gap = (file.number - prev) / self.files.step - 1;
            if gap > 0 {
                self.stats.lock().unwrap_or_else(|e| e.into_inner()).missing += gap;
                tracing::warn!(
                    "{}: frames {}..{} missing (counted as dropped)",
                    self.files.pattern,
                    prev + self.files.step,
                    file.number - self.files.step
                );
            }
            let job = job.recv().map_err(|_| IngestError::Invalid {
                path: file.path.clone(),
                message: "the decoder thread panicked".into(),
            });
            let decoded = match job {
                Ok(Job {
                    result,
                    raw,
                    camera,
                }) => {
                    self.spare.push((raw, camera));
                    result
                }
                Err(e) => Err(e),
            };
            self.decode_ahead();
            match decoded {
                Ok((frame, saturated)) => {
                    book(&self.stats, index, saturated);
                    let meta = FrameMeta {
                        index,
                        timestamp: index as f64 / self.fps,
                        label: Label::Unknown,
                    };
                    return Ok(Some((meta, frame)));
                }
                Err(e) => {
                    tracing::warn!(
                        "frame {} ({}): {e}; counted as dropped",
                        file.number,
                        file.path.display()
                    );
                    let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
                    s.failed.push((index, file.path.clone(), e.to_string()));
                }
            }
        }
        Ok(None)
    }
}

impl SequenceSource {
    /// Keeps one decode in flight per pool thread, plus one, ahead of the frame being delivered.
    /// A job decodes one file, checks its size and converts it through a clone of the camera,
    /// so decoding and conversion are both parallel; delivery and accounting stay in order.
    fn decode_ahead(&mut self) {
        let depth = rayon::current_num_threads() + 1;
        while self.ahead.len() < depth && self.next < self.files.files.len() {
            let pos = self.next;
            self.next += 1;
            let path = self.files.files[pos].path.clone();
            let (format, options, size) = (self.format, self.options.clone(), self.size);
            let (mut raw, mut camera) = self
                .spare
                .pop()
                .unwrap_or_else(|| (RawFrame::default(), self.camera.clone()));
            let pool = self.pool.clone();
            let (tx, rx) = std::sync::mpsc::channel();
            rayon::spawn(move || {
                let result = decode_still(&path, format, &options, &mut raw)
                    .and_then(|()| check_size(&raw, size, &path))
                    .and_then(|()| convert_frame(&mut camera, &raw, &pool));
                let _ = tx.send(Job {
                    result,
                    raw,
                    camera,
                });
            });
            self.ahead.push_back((pos, rx));
        }
    }
}

/// A sequence frame must have the first frame's size.
fn check_size(raw: &RawFrame, (w, h): (usize, usize), path: &Path) -> Result<(), IngestError> {
    if (raw.width, raw.height) != (w, h) {
        return Err(IngestError::Invalid {
            path: path.into(),
            message: format!(
                "{}x{} pixels, the sequence's first frame has {w}x{h}",
                raw.width, raw.height
            ),
        });
    }
    Ok(())
}

/// A video file, decoded by FFmpeg at its own bit depth; timestamps from the container.
pub struct VideoSource {
    frames: FfmpegFrames,
    fps: f64,
    /// Container time × `time_scale` = capture time (1 unless the run file's fps overrides the
    /// container's).
    time_scale: f64,
    k: usize,
    schedule: CaptureSchedule,
    camera: Camera,
    raw: RawFrame,
    first: Option<(FrameMeta, Frame)>,
    pool: BufferPool<half::f16>,
    stats: StatsHandle,
    t0: f64,
    /// The file.
    path: PathBuf,
}

impl VideoSource {
    /// Opens `path` (probing it with ffprobe) and decodes its first frame.
    ///
    /// # Errors
    /// FFmpeg is missing, the file is not a video FFmpeg decodes, it has no frame rate and none
    /// is given, or its first frame cannot be decoded or converted.
    pub fn open(
        path: &std::path::Path,
        schedule: CaptureSchedule,
        mut camera: Camera,
        pool: BufferPool<half::f16>,
    ) -> Result<Self, IngestError> {
        let info: StreamInfo = crate::ffmpeg::probe(path, true)?;
        let fps = match (schedule.fps, info.fps) {
            (Some(f), _) | (None, Some(f)) => f,
            (None, None) => {
                return Err(IngestError::Schedule {
                    message: format!(
                        "{}: the container states no frame rate; set `[source] fps`",
                        path.display()
                    ),
                })
            }
        };
        let time_scale = match (schedule.fps, info.fps) {
            (Some(run), Some(container)) if (run - container).abs() > 1e-9 * run => {
                tracing::warn!("{}: the container's {container} fps is taken as its playback rate; timestamps are rescaled to the capture's {run} fps", path.display());
                container / run
            }
            _ => 1.0,
        };
        let mut frames = FfmpegFrames::open(path, info)?;
        let mut raw = RawFrame::default();
        if !frames.next(&mut raw)? {
            return Err(IngestError::Invalid {
                path: path.into(),
                message: "the video has no frames".into(),
            });
        }
        camera.fit_format(path, &raw)?;
        let stats = StatsHandle::default();
        stats.lock().expect("a new lock").format = describe(
            &format!("{} {}", frames.info().codec, frames.info().pix_fmt),
            &raw,
        );
        let t0 = frames.info().timestamps.first().copied().unwrap_or(0.0);
        let mut s = Self {
            path: path.to_path_buf(),
            frames,
            fps,
            time_scale,
            k: 0,
            schedule,
            camera,
            raw: RawFrame::default(),
            first: None,
            pool,
            stats,
            t0,
        };
        let meta = s.meta(0);
        let frame = convert(&mut s.camera, &raw, &s.pool, meta.index, &s.stats)?;
        s.first = Some((meta, frame));
        s.raw = raw;
        s.k = 1;
        Ok(s)
    }

    /// The shared statistics (saturation).
    #[must_use]
    pub fn stats(&self) -> StatsHandle {
        self.stats.clone()
    }

    /// The stream as ffprobe described it.
    #[must_use]
    pub fn stream(&self) -> &StreamInfo {
        self.frames.info()
    }

    /// Index and timestamp of the `k`-th decoded frame.
    fn meta(&self, k: usize) -> FrameMeta {
        let t = match self.frames.info().timestamps.get(k) {
            Some(&t) => (t - self.t0) * self.time_scale,
            None => k as f64 / self.fps,
        };
        FrameMeta {
            index: (t * self.fps).round().max(0.0) as u64,
            timestamp: t,
            label: Label::Unknown,
        }
    }
}

impl Source for VideoSource {
    fn info(&self) -> SourceInfo {
        SourceInfo {
            width: self.frames.info().width,
            height: self.frames.info().height,
            fps: self.fps,
            conditions: Some(self.schedule.conditions.clone()),
            tracking_period: self.schedule.tracking_period,
            labelled: false,
        }
    }

    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        if let Some(f) = self.first.take() {
            return Ok(Some(f));
        }
        loop {
            if !self.frames.next(&mut self.raw).map_err(boxed)? {
                let packets = self.frames.info().timestamps.len();
                if packets > 0 && packets != self.k {
                    tracing::warn!(
                        "{}: FFmpeg decoded {} frames of {packets} packets; the indices after a lost packet may be off by the frames lost",
                        self.path.display(),
                        self.k
                    );
                }
                return Ok(None);
            }
            let meta = self.meta(self.k);
            self.k += 1;
            match convert(
                &mut self.camera,
                &self.raw,
                &self.pool,
                meta.index,
                &self.stats,
            ) {
                Ok(frame) => return Ok(Some((meta, frame))),
                Err(e) => {
                    tracing::warn!(
                        "frame {} of {}: {e}; counted as dropped",
                        meta.index,
                        self.path.display()
                    );
                    let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
                    s.failed
                        .push((meta.index, self.path.clone(), e.to_string()));
                }
            }
        }
    }
}

/// An ingest error as a source error.
fn boxed(e: IngestError) -> SourceError {
    SourceError::Other(Box::new(e))
}
