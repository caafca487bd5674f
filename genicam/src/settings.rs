//! What a run file sets on a machine-vision camera, and what the stream lost.

use crate::PixelFormat;
use std::time::Duration;

/// A GenICam feature's value, as the run file gives it (`[source.features]`): the feature's
/// type on the camera decides how it is set (an enumeration takes a string).
#[derive(Clone, Debug, PartialEq)]
pub enum FeatureValue {
    /// `Boolean` features (`ReverseX = true`).
    Bool(bool),
    /// `Integer` features (`GevSCPSPacketSize = 8192`).
    Int(i64),
    /// `Float` features (`ExposureTime = 800.0`, `AcquisitionFrameRate = 1000.0`).
    Float(f64),
    /// `Enumeration` and `String` features (`TriggerMode = "On"`, `TriggerSource = "Line0"`).
    Str(String),
}

impl std::fmt::Display for FeatureValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Bool(v) => write!(f, "{v}"),
            Self::Int(v) => write!(f, "{v}"),
            Self::Float(v) => write!(f, "{v}"),
            Self::Str(v) => write!(f, "\"{v}\""),
        }
    }
}

/// A camera and how to run it.
#[derive(Clone, Debug, PartialEq)]
pub struct GenicamSettings {
    /// Aravis's camera id (`relume probe --cameras` lists them), or the camera's IP address.
    pub camera: String,
    /// The pixel format to set; `None` keeps the camera's.
    pub pixel_format: Option<PixelFormat>,
    /// Image size to set (`Width`, `Height`); `None` keeps the camera's.
    pub size: Option<(u32, u32)>,
    /// GenICam features set by name, in the order given, after the pixel format and size.
    pub features: Vec<(String, FeatureValue)>,
    /// Stream buffers queued to the camera.
    pub buffers: usize,
    /// A wait this long without a frame ends the stream.
    pub timeout: Duration,
    /// GigE Vision: ask the camera to resend lost packets (Aravis's default). Without it a lost
    /// packet loses its frame, counted as incomplete.
    pub packet_resend: bool,
    /// Stop after this many frames of the camera's clock, delivered or lost: the stream ends
    /// after frame index `frames − 1` (`None`: until the camera stops or times out).
    pub frames: Option<u64>,
}

impl GenicamSettings {
    /// Settings for `camera` with the defaults: the camera's own format and size, no features,
    /// 16 buffers, a 2 s timeout, no frame limit.
    #[must_use]
    pub fn new(camera: &str) -> Self {
        Self {
            camera: camera.to_string(),
            pixel_format: None,
            size: None,
            features: Vec::new(),
            buffers: 16,
            packet_resend: true,
            timeout: Duration::from_secs(2),
            frames: None,
        }
    }
}

/// What a camera's stream lost, by kind. Every lost frame is counted once, under the reason its
/// buffer gave; `missing_packets` and `resent_packets` count packets, not frames.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DropCounts {
    /// Buffers that arrived with packets missing (`ARV_BUFFER_STATUS_MISSING_PACKETS`).
    pub incomplete: u64,
    /// Buffers whose frame timed out in the stream (`ARV_BUFFER_STATUS_TIMEOUT`).
    pub timed_out: u64,
    /// Buffers with another failure status (size mismatch, wrong packet, aborted, …).
    pub failed: u64,
    /// Frames the camera sent while no buffer was free (the stream's underruns).
    pub underruns: u64,
    /// Frame ids that never arrived in any buffer (a gap in the ids that no status explains).
    pub id_gaps: u64,
    /// Packets the stream never received (the GigE Vision stream's `n_missing_packets`).
    pub missing_packets: u64,
    /// Packets the camera resent on request (`n_resent_packets`).
    pub resent_packets: u64,
}

impl DropCounts {
    /// Frames lost, of every kind.
    #[must_use]
    pub fn frames_lost(&self) -> u64 {
        self.incomplete + self.timed_out + self.failed + self.underruns + self.id_gaps
    }

    /// The counts as `(kind, count)` pairs, in a fixed order (for the run summary).
    #[must_use]
    pub fn by_kind(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("incomplete", self.incomplete),
            ("timed out", self.timed_out),
            ("failed", self.failed),
            ("underruns", self.underruns),
            ("id gaps", self.id_gaps),
            ("missing packets", self.missing_packets),
            ("resent packets", self.resent_packets),
        ]
    }
}

impl std::fmt::Display for DropCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} frames lost (", self.frames_lost())?;
        let kinds: Vec<String> = self
            .by_kind()
            .into_iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        write!(f, "{})", kinds.join(", "))
    }
}
