//! A GenICam camera (GigE Vision or USB3 Vision) as a live [`Source`], through Aravis.
//!
//! Opening sets the pixel format, the image size and the run file's features (by their GenICam
//! names, in the order given), queues the stream's buffers and starts acquisition. Each buffer
//! is unpacked ([`PixelFormat::unpack`]), run through the same camera model as file captures
//! ([`relume_ingest::Camera`]: levels, transfer, matrix, demosaic for a Bayer format) into a
//! planar f16 frame, and yielded unlabelled for the demuxer's phase lock.
//!
//! **Indices and time.** A frame's capture index is its frame id (block id) counted from the
//! first frame, unwrapped across GigE Vision's 16-bit wrap (65535 → 1); its timestamp is the
//! camera's clock, in seconds from the first frame. A frame that never arrives complete leaves a
//! gap in the indices, which the demuxer counts as a drop. [`DropCounts`] says why: the buffer's
//! status (missing packets, timeout, other), the stream's underruns, or an id that no buffer
//! reported; the GigE Vision stream's missing and resent packets are counted beside them.

use crate::{DropCounts, FeatureValue, GenicamError, GenicamSettings, PixelFormat};
use aravis::glib::prelude::Cast;
use aravis::prelude::*;
use aravis::BufferStatus;
use relume_ingest::{Camera, CaptureSchedule, RawFrame, StatsHandle};
use relume_pipeline::frame::{FrameMeta, Label};
use relume_pipeline::image::{BufferPool, Layout};
use relume_pipeline::source::{Source, SourceError, SourceInfo};
use relume_pipeline::Frame;
use std::sync::{Arc, Mutex};

/// A shared handle on a camera's [`DropCounts`].
pub type DropsHandle = Arc<Mutex<DropCounts>>;

/// A machine-vision camera read through Aravis.
pub struct GenicamSource {
    camera: aravis::Camera,
    stream: aravis::Stream,
    settings: GenicamSettings,
    format: PixelFormat,
    size: (usize, usize),
    fps: f64,
    schedule: CaptureSchedule,
    model: Camera,
    raw: RawFrame,
    pool: BufferPool<half::f16>,
    stats: StatsHandle,
    drops: DropsHandle,
    /// The first frame's id and timestamp (ns), and the last id seen (raw) and its unwrapped
    /// count from the first.
    first: Option<(u64, u64)>,
    last_id: u64,
    position: u64,
    /// Frame ids skipped so far that no failed buffer accounts for.
    unseen: u64,
    /// Failed buffers since the last complete one.
    failed_since: u64,
    delivered: u64,
}

fn cam_err(camera: &str, what: &str, e: impl std::fmt::Display) -> GenicamError {
    GenicamError::Camera {
        camera: camera.to_string(),
        message: format!("{what}: {e}"),
    }
}

/// Sets one feature by name, by the value's type (an integer is also tried as a float), after
/// checking it against what the camera offers: an enumeration's entries, a number's range.
fn set_feature(
    device: &aravis::Device,
    camera: &str,
    name: &str,
    value: &FeatureValue,
) -> Result<(), GenicamError> {
    let refuse = |message: String| GenicamError::Feature {
        camera: camera.to_string(),
        feature: name.to_string(),
        message,
    };
    if !device.is_feature_available(name).unwrap_or(false) {
        return Err(refuse(format!(
            "the camera has no such feature, or it is not available now (`{name} = {value}`)"
        )));
    }
    match value {
        FeatureValue::Str(v) => {
            if let Ok(entries) = device.dup_available_enumeration_feature_values_as_strings(name) {
                let entries: Vec<String> = entries.iter().map(ToString::to_string).collect();
                if !entries.is_empty() && !entries.iter().any(|e| e == v) {
                    return Err(refuse(format!(
                        "\"{v}\" is not offered; the camera offers {}",
                        entries.join(", ")
                    )));
                }
            }
        }
        FeatureValue::Int(v) => {
            let range = device
                .integer_feature_bounds(name)
                .map(|(a, b)| (a as f64, b as f64))
                .or_else(|_| device.float_feature_bounds(name));
            if let Ok((lo, hi)) = range {
                if !((lo..=hi).contains(&(*v as f64))) {
                    return Err(refuse(format!(
                        "{v} is outside the camera's range {lo} ..= {hi}"
                    )));
                }
            }
        }
        FeatureValue::Float(v) => {
            if let Ok((lo, hi)) = device.float_feature_bounds(name) {
                if !((lo..=hi).contains(v)) {
                    return Err(refuse(format!(
                        "{v} is outside the camera's range {lo} ..= {hi}"
                    )));
                }
            }
        }
        FeatureValue::Bool(_) => {}
    }
    let r = match value {
        FeatureValue::Bool(v) => device.set_boolean_feature_value(name, *v),
        FeatureValue::Int(v) => device
            .set_integer_feature_value(name, *v)
            .or_else(|_| device.set_float_feature_value(name, *v as f64)),
        FeatureValue::Float(v) => device.set_float_feature_value(name, *v),
        FeatureValue::Str(v) => device.set_string_feature_value(name, v),
    };
    r.map_err(|e| refuse(format!("cannot set it to {value}: {e}")))
}

/// The frame rate must fit the link: `payload × AcquisitionFrameRate` against the link speed the
/// camera declares (GigE Vision `GevLinkSpeed`, Mbit/s; USB3 Vision `DeviceLinkSpeed`, bytes/s).
/// A camera that declares neither is not checked.
fn check_link(
    camera: &aravis::Camera,
    device: &aravis::Device,
    id: &str,
    payload: u32,
) -> Result<(), GenicamError> {
    let Ok(fps) = camera.frame_rate() else {
        return Ok(());
    };
    let available = |n: &str| device.is_feature_available(n).unwrap_or(false);
    let (name, link_bits) = if available("GevLinkSpeed") {
        let v = device.integer_feature_value("GevLinkSpeed").unwrap_or(0);
        ("GevLinkSpeed", v as f64 * 1e6)
    } else if available("DeviceLinkSpeed") {
        let v = device.integer_feature_value("DeviceLinkSpeed").unwrap_or(0);
        ("DeviceLinkSpeed", v as f64 * 8.0)
    } else {
        return Ok(());
    };
    let need = f64::from(payload) * 8.0 * fps;
    if link_bits > 0.0 && need > link_bits {
        return Err(GenicamError::Feature {
            camera: id.to_string(),
            feature: "AcquisitionFrameRate".into(),
            message: format!(
                "{fps} fps of {payload}-byte frames need {:.1} Mbit/s, more than the link's {:.1} Mbit/s ({name}); at most {:.1} fps at this size and pixel format",
                need / 1e6,
                link_bits / 1e6,
                link_bits / (f64::from(payload) * 8.0)
            ),
        });
    }
    Ok(())
}

/// A camera Aravis sees (`relume probe --cameras`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraInfo {
    /// The id to give `[source] genicam`.
    pub id: String,
    /// Vendor and model.
    pub vendor: String,
    /// Model name.
    pub model: String,
    /// `GigEVision`, `USB3Vision`, …
    pub protocol: String,
    /// The camera's address (an IP address for GigE Vision).
    pub address: String,
}

/// The cameras Aravis finds on every interface (GigE Vision discovery broadcasts; USB3 Vision
/// enumerates the bus).
#[must_use]
pub fn list_cameras() -> Vec<CameraInfo> {
    // SAFETY: Aravis's device list is global and unlocked; relume calls this once, from the
    // command line's thread (`relume probe --cameras`), before any camera is opened, so no other
    // thread touches it.
    let list = unsafe { aravis::get_device_list() };
    list.into_iter()
        .map(|d| CameraInfo {
            id: d.id.to_string_lossy().into_owned(),
            vendor: d.vendor.to_string_lossy().into_owned(),
            model: d.model.to_string_lossy().into_owned(),
            protocol: d.protocol.to_string_lossy().into_owned(),
            address: d.address.to_string_lossy().into_owned(),
        })
        .collect()
}

impl GenicamSource {
    /// Opens the camera, configures it and starts acquisition.
    ///
    /// `schedule.fps` is the lighting schedule's rate; without it the camera's
    /// `AcquisitionFrameRate` is used. `model` is the camera model (`[camera]`); for a Bayer
    /// pixel format its pattern comes from the format.
    ///
    /// # Errors
    /// The camera cannot be found or opened, refuses a setting, or sends a pixel format relume
    /// does not read; `[camera] bayer` disagrees with a Bayer format.
    pub fn open(
        settings: GenicamSettings,
        schedule: CaptureSchedule,
        mut model: relume_ingest::CameraSettings,
        pool: BufferPool<half::f16>,
    ) -> Result<Self, GenicamError> {
        let id = settings.camera.clone();
        let camera = aravis::Camera::new(Some(&id)).map_err(|e| {
            cam_err(
                &id,
                "cannot open",
                format!("{e} (`relume probe --cameras` lists the cameras Aravis sees)"),
            )
        })?;
        if let Some(f) = settings.pixel_format {
            camera
                .set_pixel_format(aravis::PixelFormat::from_raw(f.code))
                .map_err(|e| cam_err(&id, &format!("PixelFormat = {f}"), e))?;
        }
        if let Some((w, h)) = settings.size {
            camera
                .set_region(0, 0, w as i32, h as i32)
                .map_err(|e| cam_err(&id, &format!("region {w}x{h}"), e))?;
        }
        let device = camera
            .device()
            .ok_or_else(|| cam_err(&id, "no device", "Aravis gave none"))?;
        for (name, value) in &settings.features {
            set_feature(&device, &id, name, value)?;
        }
        let code = camera
            .pixel_format()
            .map_err(|e| cam_err(&id, "PixelFormat", e))?;
        let code: u32 = code.raw();
        let format = PixelFormat::from_code(code).ok_or_else(|| {
            GenicamError::Unsupported(format!(
                "0x{code:08x} on camera `{id}` (relume reads {})",
                PixelFormat::names()
            ))
        })?;
        match (format.cfa, model.bayer) {
            (Some(p), Some(q)) if p != q => {
                return Err(cam_err(
                    &id,
                    "[camera] bayer",
                    format!("`{q}` disagrees with the pixel format {format} ({p}); remove it"),
                ))
            }
            (Some(p), _) => model.bayer = Some(p),
            (None, Some(q)) => {
                return Err(cam_err(
                    &id,
                    "[camera] bayer",
                    format!("`{q}` is set, and {format} is not a mosaic; remove it"),
                ))
            }
            (None, None) => {}
        }
        let (_, _, w, h) = camera.region().map_err(|e| cam_err(&id, "region", e))?;
        let size = (w as usize, h as usize);
        let fps = match schedule.fps {
            Some(f) => f,
            None => camera
                .frame_rate()
                .map_err(|e| cam_err(&id, "AcquisitionFrameRate (set [source] fps)", e))?,
        };
        let payload = camera.payload().map_err(|e| cam_err(&id, "payload", e))?;
        check_link(&camera, &device, &id, payload)?;
        let stream = camera
            .create_stream()
            .map_err(|e| cam_err(&id, "stream", e))?;
        if !settings.packet_resend {
            if let Some(gv) = stream.downcast_ref::<aravis::GvStream>() {
                gv.set_packet_resend(aravis::GvStreamPacketResend::Never);
            }
        }
        for _ in 0..settings.buffers.max(2) {
            stream.push_buffer(aravis::Buffer::new_allocate(payload as usize));
        }
        camera
            .set_acquisition_mode(aravis::AcquisitionMode::Continuous)
            .map_err(|e| cam_err(&id, "AcquisitionMode", e))?;
        let mut model = Camera::new(model).map_err(|e| cam_err(&id, "[camera]", e))?;
        let mut probe = RawFrame {
            width: size.0,
            height: size.1,
            channels: 1,
            bits: format.bits,
            code: Vec::new(),
            planar: false,
        };
        probe.code.resize(4, 0.0);
        let path = std::path::PathBuf::from(format!("genicam:{id}"));
        model
            .fit_format(&path, &probe)
            .map_err(|e| cam_err(&id, "[camera]", e))?;
        let stats = StatsHandle::default();
        stats.lock().expect("a new lock").format = format!(
            "GenICam {format}, {} bits, {}x{}",
            format.bits, size.0, size.1
        );
        camera
            .start_acquisition()
            .map_err(|e| cam_err(&id, "AcquisitionStart", e))?;
        tracing::info!(
            "camera `{id}`: {format} {}x{} at {fps} fps, {} buffers",
            size.0,
            size.1,
            settings.buffers
        );
        Ok(Self {
            camera,
            stream,
            settings,
            format,
            size,
            fps,
            schedule,
            model,
            raw: RawFrame::default(),
            pool,
            stats,
            drops: DropsHandle::default(),
            first: None,
            last_id: 0,
            position: 0,
            unseen: 0,
            failed_since: 0,
            delivered: 0,
        })
    }

    /// The decode statistics (frames converted, saturation, and the losses by kind).
    #[must_use]
    pub fn stats(&self) -> StatsHandle {
        self.stats.clone()
    }

    /// The losses by kind, live.
    #[must_use]
    pub fn drops(&self) -> DropsHandle {
        self.drops.clone()
    }

    /// The code values of the frame delivered last, as unpacked from the camera's buffer
    /// (before the camera model).
    #[must_use]
    pub fn last_codes(&self) -> &RawFrame {
        &self.raw
    }

    /// The pixel format the camera sends.
    #[must_use]
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// Advances the unwrapped frame position to `id`; returns the frames skipped.
    fn advance(&mut self, id: u64) -> u64 {
        let delta = if self.last_id <= 0xFFFF && id <= 0xFFFF {
            // GigE Vision 1.x block ids: 1..=65535, then 1 again (0 is never used).
            (id + 0xFFFF - self.last_id) % 0xFFFF
        } else {
            id.wrapping_sub(self.last_id)
        };
        self.last_id = id;
        self.position += delta;
        delta.saturating_sub(1)
    }

    /// Books the stream's counters into the drop counts and the run's statistics.
    fn book_stream(&self) {
        let (_, _, underruns) = self.stream.statistics();
        let mut d = self.drops.lock().unwrap_or_else(|e| e.into_inner());
        d.underruns = underruns;
        d.id_gaps = self.unseen.saturating_sub(underruns);
        d.missing_packets = self.stream.info_uint64_by_name("n_missing_packets");
        d.resent_packets = self.stream.info_uint64_by_name("n_resent_packets");
        let kinds = d
            .by_kind()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        drop(d);
        self.stats.lock().unwrap_or_else(|e| e.into_inner()).dropped = kinds;
    }

    fn frame_of(&mut self, buffer: &aravis::Buffer) -> Result<(FrameMeta, Frame), GenicamError> {
        let (w, h) = (
            buffer.image_width() as usize,
            buffer.image_height() as usize,
        );
        if (w, h) != self.size {
            return Err(cam_err(
                &self.settings.camera,
                "frame size",
                format!(
                    "{w}x{h}, the stream started at {}x{}",
                    self.size.0, self.size.1
                ),
            ));
        }
        let (ptr, len) = buffer.data();
        // SAFETY: Aravis owns the buffer's `len` bytes at `ptr` for the buffer's lifetime, and
        // the stream does not write into a buffer popped from it until it is pushed back, which
        // happens after this borrow ends.
        let data = unsafe { std::slice::from_raw_parts(ptr.cast_const(), len) };
        self.format.unpack(data, w, h, &mut self.raw)?;
        let mut frame = self.pool.take(w, h, Layout::Planar);
        let saturated = self
            .model
            .convert(&self.raw, frame.data_mut())
            .map_err(|e| cam_err(&self.settings.camera, "[camera]", e))?;
        let (_, t0) = self.first.expect("set before the first frame");
        let index = self.position;
        let timestamp = buffer.timestamp().saturating_sub(t0) as f64 * 1e-9;
        relume_ingest::source::book(&self.stats, index, saturated);
        Ok((
            FrameMeta {
                index,
                timestamp,
                label: Label::Unknown,
            },
            frame,
        ))
    }
}

impl Source for GenicamSource {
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
        loop {
            if self
                .settings
                .frames
                .is_some_and(|n| self.first.is_some() && self.position + 1 >= n)
            {
                self.book_stream();
                return Ok(None);
            }
            let timeout = self.settings.timeout.as_micros() as u64;
            let Some(buffer) = self.stream.timeout_pop_buffer(timeout) else {
                self.book_stream();
                // A camera that still answers has stopped sending (the performance is over);
                // one that does not is gone (unplugged, powered off): the run fails.
                let answers = self
                    .camera
                    .device()
                    .is_some_and(|d| d.integer_feature_value("Width").is_ok());
                if !answers {
                    return Err(SourceError::Device {
                        device: format!("genicam:{}", self.settings.camera),
                        message: format!(
                            "the camera stopped answering after {} frames (unplugged, powered off, or its network link is down)",
                            self.delivered
                        ),
                    });
                }
                tracing::info!(
                    "camera `{}`: no frame for {:?}, end of stream",
                    self.settings.camera,
                    self.settings.timeout
                );
                return Ok(None);
            };
            let id = buffer.frame_id();
            let status = buffer.status();
            // Only a complete buffer's frame id is trusted (an incomplete one may have lost the
            // leader that carries it); the frames between two complete ones are the lost ones.
            if status == BufferStatus::Success {
                if self.first.is_none() {
                    self.first = Some((id, buffer.timestamp()));
                    self.last_id = id;
                } else {
                    let skipped = self.advance(id);
                    self.unseen += skipped.saturating_sub(self.failed_since);
                }
                self.failed_since = 0;
                if self.settings.frames.is_some_and(|n| self.position >= n) {
                    // Past the last frame asked for (the frames before it were lost).
                    self.stream.push_buffer(buffer);
                    self.book_stream();
                    return Ok(None);
                }
            } else if self.first.is_some() {
                self.failed_since += 1;
            }
            let result = match status {
                BufferStatus::Success => Some(self.frame_of(&buffer)),
                other => {
                    let mut d = self.drops.lock().unwrap_or_else(|e| e.into_inner());
                    match other {
                        BufferStatus::MissingPackets => d.incomplete += 1,
                        BufferStatus::Timeout => d.timed_out += 1,
                        _ => d.failed += 1,
                    }
                    tracing::debug!("camera frame {id}: {other:?}, counted as dropped");
                    None
                }
            };
            self.stream.push_buffer(buffer);
            if self.delivered.is_multiple_of(64) {
                self.book_stream();
            }
            match result {
                Some(Ok(frame)) => {
                    self.delivered += 1;
                    return Ok(Some(frame));
                }
                Some(Err(e)) => {
                    tracing::warn!("camera frame {id}: {e}; counted as dropped");
                    self.drops.lock().unwrap_or_else(|e| e.into_inner()).failed += 1;
                }
                None => {}
            }
        }
    }
}

impl Drop for GenicamSource {
    fn drop(&mut self) {
        self.book_stream();
        if let Err(e) = self.camera.stop_acquisition() {
            tracing::warn!("camera `{}`: AcquisitionStop: {e}", self.settings.camera);
        }
    }
}
