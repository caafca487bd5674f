//! The run file (`configs/runs/*.toml`): typed settings for `relume process`, read and validated in
//! one place ([`RunFile::load`]) before any work starts.
//!
//! Every closed choice is an enum that serde parses where the file is read, so a typo fails with the
//! key, the value and the allowed values, and the file's line ([`RunFileError`]). Nothing downstream
//! matches strings. The same enums derive clap's `ValueEnum`, so the command line takes the same
//! names with the same rules.

use crate::envmap::io as emio;
use crate::factor::Space;
use crate::rotation::RotationKey;
use relume_pipeline::demux::{DemuxMode, GapPolicy};
use relume_pipeline::recording::ReplayForm;
use relume_pipeline::run::RunMode;
use relume_pipeline::sink::{SinkSpec, ToneMap};
use serde::{Deserialize, Deserializer, Serialize};
use std::path::{Path, PathBuf};

/// Parses a field through its `FromStr` (the error text names the allowed forms).
fn from_str<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
{
    let s = String::deserialize(d)?;
    s.parse().map_err(serde::de::Error::custom)
}

macro_rules! choice {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $v:ident),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize, Serialize, clap::ValueEnum)]
        #[serde(rename_all = "kebab-case")]
        pub enum $name {
            $($(#[$vm])* $v,)+
        }
    };
}

choice!(
    /// `[demux] mode`: how frames become time steps.
    Assembly {
        /// Every cycle of N frames → one step.
        #[default]
        Block,
        /// Every new frame → one step from the newest frame of each condition.
        Sliding,
    }
);

choice!(
    /// `[demux] policy`: what a step with a missing condition does.
    GapCfg {
        /// Skip the step (counted).
        #[default]
        Skip,
        /// Reuse the condition's last good frame (at most `max_reuse_cycles` old).
        Reuse,
    }
);

choice!(
    /// `[demux] phase`: where frame labels come from.
    PhaseCfg {
        /// The recording's manifest.
        #[default]
        Labels,
        /// Lock on the schedule's all-on frames (tracking frames and every other all-on condition).
        Tracking,
        /// Lock by correlating each frame's brightness with the schedule's predicted brightness.
        Signature,
    }
);

choice!(
    /// `[fit] temporal`: regularisation of the weights in time.
    Temporal {
        /// Every step fitted on its own.
        None,
        /// `‖A x − y‖² + λ‖x − x_prev‖²`, per step (live).
        #[default]
        Causal,
        /// The whole sequence at once (offline; needs a source of known length).
        Smoother,
    }
);

choice!(
    /// `[fit] method`: how an EM becomes photograph coefficients.
    FitMethod {
        /// Every photograph's coefficient at once, in a response metric calibrated on the
        /// capture's own photographs (`relume eval`'s default too). Linear in the EM, so it
        /// changes only as fast as the EM does: `temporal` and `lambda` do not apply.
        #[default]
        Joint,
        /// The paper's 12 weights (one for the SH, one per light), fitted on the EM alone and
        /// regularised in time by `temporal` (for reproduction).
        Paper,
    }
);

choice!(
    /// `[output] mode`: scheduling.
    RunModeCfg {
        /// Block on full queues, never drop.
        #[default]
        Offline,
        /// Bounded latency: the oldest work is dropped (counted) when behind.
        Live,
    }
);

choice!(
    /// `[demux] gaps`: what reveals a lost frame.
    GapsCfg {
        /// An index jump, or a timestamp jump larger than the indices explain (a camera with a
        /// hardware clock, a recording).
        #[default]
        IndexAndTime,
        /// Only an index jump (the driver's sequence number): for sources whose timestamps are
        /// taken when a frame is written, such as a v4l2loopback device fed by software.
        Index,
    }
);

choice!(
    /// `[source] form`: which copy of a recording to replay.
    FormCfg {
        /// The fast file when present, else the EXR frames.
        #[default]
        Auto,
        /// The fast f16 file.
        Fast,
        /// The per-frame EXRs.
        Exr,
    }
);

choice!(
    /// `[source] pixel_format`: what a V4L2 camera delivers.
    PixelFormat {
        /// Packed 4:2:2 Y'CbCr, 8 bits (BT.709, limited range, sRGB transfer); also `"YUYV"`.
        #[default]
        #[serde(alias = "YUYV")]
        Yuyv,
    }
);

impl From<Assembly> for DemuxMode {
    fn from(a: Assembly) -> Self {
        match a {
            Assembly::Block => DemuxMode::Block,
            Assembly::Sliding => DemuxMode::Sliding,
        }
    }
}
impl From<GapCfg> for GapPolicy {
    fn from(g: GapCfg) -> Self {
        match g {
            GapCfg::Skip => GapPolicy::SkipStep,
            GapCfg::Reuse => GapPolicy::ReuseLast,
        }
    }
}
impl From<RunModeCfg> for RunMode {
    fn from(m: RunModeCfg) -> Self {
        match m {
            RunModeCfg::Offline => RunMode::Offline,
            RunModeCfg::Live => RunMode::Live,
        }
    }
}
impl From<FormCfg> for ReplayForm {
    fn from(f: FormCfg) -> Self {
        match f {
            FormCfg::Auto => ReplayForm::Auto,
            FormCfg::Fast => ReplayForm::Fast,
            FormCfg::Exr => ReplayForm::Exr,
        }
    }
}

choice!(
    /// `[motion] compensate`: whether basis photographs are aligned to the output instant.
    Compensate {
        /// Relight the photographs as captured (a moving subject ghosts).
        #[default]
        None,
        /// Optical flow between consecutive tracking frames, each photograph warped to the step's
        /// timestamp (needs a capture with tracking frames).
        Tracking,
    }
);

choice!(
    /// `[motion] flow_resolution`: the grid the optical flow is computed on (then upsampled).
    FlowResolution {
        /// The coarsest of half, quarter and eighth whose grid is still at least
        /// [`FlowResolution::AUTO_MIN_WIDTH`] points wide, and half below that
        /// ([`FlowResolution::scale_for`]): at 1080p an eighth, at 960 wide a quarter.
        #[default]
        Auto,
        /// The photographs' resolution.
        Full,
        /// Half in each direction (a quarter of the work).
        Half,
        /// A quarter in each direction.
        Quarter,
        /// An eighth in each direction (at 1080p a 240 × 135 grid: what the flow needs is
        /// enough grid points across the subject's features, not a fraction of the frame).
        Eighth,
    }
);

impl FlowResolution {
    /// The narrowest grid `auto` picks above half resolution. At 1080p this is an eighth
    /// (240 × 135), where the motion bench measures the 10 ms cost goal. The accuracy evidence
    /// is the 256² head study (README, motion section): a 32-point-wide grid across the head
    /// (an eighth there) still cut the 120 °/s error by 57%, against 56% at full resolution,
    /// and a 1080p frame's head spans more grid points than that at 240 across the frame.
    pub const AUTO_MIN_WIDTH: usize = 240;

    /// The divisor of the photographs' resolution for `width`-pixel-wide photographs.
    #[must_use]
    pub fn scale_for(self, width: usize) -> usize {
        match self {
            Self::Auto => [8, 4]
                .into_iter()
                .find(|&d| width / d >= Self::AUTO_MIN_WIDTH)
                .unwrap_or(2),
            Self::Full => 1,
            Self::Half => 2,
            Self::Quarter => 4,
            Self::Eighth => 8,
        }
    }
}

choice!(
    /// `[motion] warp`: how the photographs are brought to the step's instant.
    WarpMode {
        /// Each photograph is warped once to the newest tracking frame's instant (and reused by
        /// every step that uses it), the aligned photographs are relit, and the relit frame is
        /// warped to the step's instant: about three image warps a step in sliding demux,
        /// two bilinear resamplings per sample.
        #[default]
        Reference,
        /// Every photograph is sampled along the flow for every step (N warps a step, one
        /// resampling per sample).
        Direct,
    }
);

/// `[motion]`: motion compensation of a moving subject (see `relume::flow`).
#[derive(Clone, Copy, Debug, Deserialize, Default, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct MotionCfg {
    #[serde(default)]
    pub compensate: Compensate,
    #[serde(default)]
    pub flow_resolution: FlowResolution,
    #[serde(default)]
    pub warp: WarpMode,
}

/// A run file. Unknown keys are errors with their location.
#[derive(Clone, Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RunFile {
    pub source: SourceCfg,
    #[serde(default)]
    pub demux: DemuxCfg,
    pub basis: BasisCfg,
    #[serde(default)]
    pub env: EnvCfg,
    #[serde(default)]
    pub fit: FitCfg,
    #[serde(default)]
    pub output: OutputCfg,
    #[serde(default)]
    pub motion: MotionCfg,
    /// The camera model of a sequence or video source (levels, transfer, colour, Bayer).
    #[serde(default)]
    pub camera: Option<CameraCfg>,
    /// Lighting edits, optionally keyframed (`t = seconds`), see `relume::edits`.
    #[serde(default)]
    pub edits: Vec<crate::edits::EditToml>,
    /// A saved edit file whose `[[edits]]` are added to these.
    #[serde(default)]
    pub edit_file: Option<PathBuf>,
}

/// Where frames come from: a recorded capture (`recording`, written by `relume capture` or a
/// recorder), a numbered image sequence (`sequence`), a video file (`video`), or a V4L2 camera
/// (`device`). Only a recording has a manifest; for the others the schedule (condition order
/// from `[basis]`, `tracking_period`, `fps`) is given here.
#[derive(Clone, Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SourceCfg {
    /// A recorded capture directory.
    pub recording: Option<PathBuf>,
    /// A numbered image sequence: `take3/cam.%06d.exr`, `take3/cam.####.png` or a glob
    /// (`take3/cam.*.tif`); EXR, TIFF, PNG or DPX.
    pub sequence: Option<String>,
    /// Sequence: the first frame number (default: the lowest found).
    pub start: Option<u64>,
    /// Sequence: the frame-number step (default 1).
    pub step: Option<u64>,
    /// Sequence of EXRs: the part (layer) to read (default: the first with RGB or Y).
    pub part: Option<String>,
    /// A video file FFmpeg decodes (FFV1, ProRes, H.264/HEVC, MJPEG, Phantom .cine, …).
    pub video: Option<PathBuf>,
    /// Recording: pace at the capture rate instead of as fast as possible.
    #[serde(default)]
    pub realtime: bool,
    /// Recording: which copy to replay.
    #[serde(default)]
    pub form: Option<FormCfg>,
    /// Recording: ignore the manifest's labels (test the demuxer's phase lock).
    #[serde(default)]
    pub strip_labels: bool,
    /// Recording: replay it this many times, indices and timestamps continuing (a long run from
    /// a short recording of whole cycles: soak tests, latency percentiles). 1..=1000000.
    #[serde(default)]
    pub repeat: Option<u64>,
    /// A V4L2 capture device, e.g. `/dev/video0`.
    pub device: Option<String>,
    /// A GenICam camera (GigE Vision, USB3 Vision) through Aravis: its Aravis id
    /// (`relume probe --cameras` lists them) or IP address. Needs relume built with `--features genicam`.
    pub genicam: Option<String>,
    /// GenICam: features set on the camera by their GenICam names, in the order written
    /// (`PixelFormat = "Mono12Packed"`, `Width = 1920`, `ExposureTime = 800.0`,
    /// `AcquisitionFrameRate = 1000.0`, `TriggerMode = "On"`, …) (`[source.features]`).
    /// GenICam over GigE Vision: request resends of lost packets (default true).
    pub packet_resend: Option<bool>,
    #[serde(default, deserialize_with = "ordered_features")]
    pub features: Vec<(String, relume_genicam::FeatureValue)>,
    /// Device: pixel format.
    #[serde(default)]
    pub pixel_format: Option<PixelFormat>,
    /// Device: frame size.
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// Device, sequence, video: the camera's frame rate (the lighting schedule's rate); a
    /// video's container rate otherwise.
    pub fps: Option<f64>,
    /// Device: driver buffers (2..=32); GenICam: stream buffers (2..=256, default 16).
    pub buffers: Option<u32>,
    /// Device, sequence, video: a tracking (all-on) frame every T frames, or none.
    pub tracking_period: Option<u32>,
    /// Device, GenICam: stop after this many frames (default: until stopped).
    pub frames: Option<u64>,
    /// Device, GenICam: a camera that delivers no frame for this many seconds ends the stream, and
    /// the run finishes normally (default: wait for ever; stop with Ctrl-C; GenICam: 2 s).
    pub timeout_s: Option<f64>,
    /// Recording: faults injected into the replay, to test a setup's phase lock and drop
    /// handling (`[source.faults]`).
    #[serde(default)]
    pub faults: Option<FaultsCfg>,
}

/// `[source.faults]`: frames of a replayed recording to drop, duplicate, swap with the next, or
/// stall before (by frame index).
#[derive(Clone, Debug, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FaultsCfg {
    /// The frame never arrives (a visible gap).
    #[serde(default)]
    pub drop: Vec<u64>,
    /// The frame is lost and later indices close the gap (only the lighting shows it).
    #[serde(default)]
    pub drop_hidden: Vec<u64>,
    /// The frame arrives twice.
    #[serde(default)]
    pub duplicate: Vec<u64>,
    /// The frame arrives after the next one.
    #[serde(default)]
    pub swap: Vec<u64>,
    /// `[index, milliseconds]`: the source stalls before the frame (a stalled camera).
    #[serde(default)]
    pub stall: Vec<(u64, u64)>,
}

impl FaultsCfg {
    /// The faults as the pipeline's [`relume_pipeline::source::Fault`]s.
    #[must_use]
    pub fn faults(&self) -> Vec<relume_pipeline::source::Fault> {
        use relume_pipeline::source::Fault;
        let ms = std::time::Duration::from_millis;
        self.drop
            .iter()
            .map(|&i| Fault::Drop(i))
            .chain(self.drop_hidden.iter().map(|&i| Fault::DropHidden(i)))
            .chain(self.duplicate.iter().map(|&i| Fault::Duplicate(i)))
            .chain(self.swap.iter().map(|&i| Fault::SwapWithNext(i)))
            .chain(self.stall.iter().map(|&(i, t)| Fault::Stall(i, ms(t))))
            .collect()
    }
}

/// A validated source ([`SourceCfg`] with its exclusive choices resolved).
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    Recording {
        dir: PathBuf,
        realtime: bool,
        form: ReplayForm,
        strip_labels: bool,
        faults: Vec<relume_pipeline::source::Fault>,
        /// Passes over the recording (`[source] repeat`, 1 by default).
        repeat: u64,
    },
    Device(DeviceSpec),
    /// A numbered image sequence.
    Sequence(CaptureSpec),
    /// A video file.
    Video(CaptureSpec),
    /// A GenICam camera.
    Genicam(GenicamSpec),
}

/// A GenICam camera, its settings and the camera model (`[camera]`).
#[derive(Clone, Debug, PartialEq)]
pub struct GenicamSpec {
    pub settings: relume_genicam::GenicamSettings,
    pub fps: Option<f64>,
    pub tracking_period: Option<u32>,
    pub camera: relume_ingest::CameraSettings,
}

/// `[source.features]` in document order: the order a camera's features are set in matters
/// (a trigger's source after its mode; an exposure before the frame rate it limits).
fn ordered_features<'de, D>(d: D) -> Result<Vec<(String, relume_genicam::FeatureValue)>, D::Error>
where
    D: Deserializer<'de>,
{
    use relume_genicam::FeatureValue;
    struct Features;
    impl<'de> serde::de::Visitor<'de> for Features {
        type Value = Vec<(String, FeatureValue)>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str(
                "a table of GenICam feature names and values (boolean, integer, float or string)",
            )
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut map: A,
        ) -> Result<Self::Value, A::Error> {
            let mut out = Vec::new();
            while let Some((k, v)) = map.next_entry::<String, toml::Value>()? {
                let value = match v {
                    toml::Value::Boolean(b) => FeatureValue::Bool(b),
                    toml::Value::Integer(i) => FeatureValue::Int(i),
                    toml::Value::Float(x) => FeatureValue::Float(x),
                    toml::Value::String(s) => FeatureValue::Str(s),
                    other => {
                        return Err(serde::de::Error::custom(format!(
                            "feature `{k}`: {} is not a boolean, integer, float or string",
                            other.type_str()
                        )))
                    }
                };
                out.push((k, value));
            }
            Ok(out)
        }
    }
    d.deserialize_map(Features)
}

/// A studio capture without a manifest (an image sequence or a video file) and its schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureSpec {
    /// The sequence pattern or the video file.
    pub path: String,
    pub start: Option<u64>,
    pub step: u64,
    pub part: Option<String>,
    pub fps: Option<f64>,
    pub tracking_period: Option<u32>,
    pub camera: relume_ingest::CameraSettings,
}

/// `[camera]`: how a sequence's or a video's code values become scene-linear Rec.709.
#[derive(Clone, Debug, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraCfg {
    /// Code value of black (default 0).
    pub black_level: Option<f32>,
    /// Code value of the sensor's clip (default: the format's maximum code); codes at or above it
    /// are counted as saturated.
    pub white_level: Option<f32>,
    /// Linear multiplier into the units of the user's choice (default 1).
    pub scale: Option<f32>,
    /// `linear` (default), `srgb`, `rec709`, or a 1D LUT file (`.cube`, `.spi1d`).
    pub transfer: Option<String>,
    /// Camera RGB to linear Rec.709, three rows.
    pub matrix: Option<[[f32; 3]; 3]>,
    /// White-balance gains (R, G, B), instead of a matrix.
    pub white_balance: Option<[f32; 3]>,
    /// A raw Bayer mosaic's pattern: `rggb`, `bggr`, `grbg` or `gbrg`.
    #[serde(default, deserialize_with = "opt_from_str")]
    pub bayer: Option<relume_color::demosaic::CfaPattern>,
    /// The relative exposure of each condition's frames (one per condition of `[basis]`; the
    /// tracking frames are at 1): a frame's values are divided by its condition's exposure.
    pub exposure: Option<Vec<f32>>,
}

/// Parses an optional field through its `FromStr`.
fn opt_from_str<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
{
    from_str(d).map(Some)
}

/// A V4L2 camera and its lighting schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceSpec {
    pub device: String,
    pub pixel_format: PixelFormat,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub buffers: u32,
    pub tracking_period: Option<u32>,
    pub frames: Option<u64>,
    pub timeout: Option<std::time::Duration>,
}

/// How frames become time steps.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemuxCfg {
    #[serde(default)]
    pub mode: Assembly,
    #[serde(default)]
    pub policy: GapCfg,
    #[serde(default)]
    pub phase: PhaseCfg,
    #[serde(default = "one")]
    pub max_reuse_cycles: u32,
    #[serde(default)]
    pub gaps: GapsCfg,
}

fn one() -> u32 {
    1
}

impl Default for DemuxCfg {
    fn default() -> Self {
        Self {
            mode: Assembly::default(),
            policy: GapCfg::default(),
            phase: PhaseCfg::default(),
            max_reuse_cycles: 1,
            gaps: GapsCfg::default(),
        }
    }
}

/// The stage and the condition set the capture used (built-in names or files).
#[derive(Clone, Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct BasisCfg {
    pub stage: String,
    pub conditions: String,
}

/// The EM over time.
#[derive(Clone, Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct EnvCfg {
    /// An EM file; absent: the built-in procedural EM.
    pub file: Option<PathBuf>,
    /// A fixed yaw applied to the EM (degrees about +Y; positive turns the panorama right).
    #[serde(default)]
    pub yaw_deg: f64,
    /// A constant spin about +Y, degrees per second.
    #[serde(default)]
    pub spin_deg_per_s: Option<f64>,
    /// Keyframed orientations (slerp between keys).
    #[serde(default)]
    pub rotation: Vec<RotationKey>,
    /// A time-varying EM: files with timestamps (sample and hold).
    #[serde(default)]
    pub sequence: Vec<SequenceEntry>,
    /// NaN/Inf pixels in EM files.
    #[serde(default)]
    pub non_finite: emio::NonFinitePolicy,
}

/// One EM of a sequence.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceEntry {
    pub t: f64,
    pub file: PathBuf,
}

/// Fit settings of a run.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitCfg {
    #[serde(default = "default_objective")]
    pub objective: Space,
    #[serde(default = "default_wmax")]
    pub w_max: f64,
    #[serde(default = "default_work")]
    pub work_width: usize,
    #[serde(default)]
    pub temporal: Temporal,
    /// Dimensionless regularisation weight (see `temporal`).
    #[serde(default = "default_lambda")]
    pub lambda: f64,
    /// Paper's weights or the joint fit.
    #[serde(default)]
    pub method: FitMethod,
}

fn default_objective() -> Space {
    crate::method::DEFAULT_OBJECTIVE
}
fn default_wmax() -> f64 {
    crate::method::DEFAULT_W_MAX
}
fn default_work() -> usize {
    crate::method::DEFAULT_WORK_WIDTH
}
fn default_lambda() -> f64 {
    1.0
}

impl Default for FitCfg {
    fn default() -> Self {
        Self {
            objective: default_objective(),
            w_max: default_wmax(),
            work_width: default_work(),
            temporal: Temporal::default(),
            lambda: default_lambda(),
            method: FitMethod::default(),
        }
    }
}

/// Where relit frames go and how the run is scheduled.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputCfg {
    /// `exr:DIR`, `exr-piz:DIR`, `png:DIR`, `y4m:FILE|-`, `y4m420:FILE|-`, `v4l2:DEVICE`.
    #[serde(default = "default_sink", deserialize_with = "from_str")]
    pub sink: SinkSpec,
    #[serde(default)]
    pub mode: RunModeCfg,
    #[serde(default = "two")]
    pub workers: usize,
    #[serde(default = "four")]
    pub queue: usize,
    /// 8-bit sinks: `clamp` or `reinhard` (default clamp).
    #[serde(default)]
    pub tone_map: Option<ToneMap>,
    /// 8-bit sinks: exposure in stops.
    #[serde(default)]
    pub exposure: f32,
    /// Skip frames an earlier run already wrote (EXR sink).
    #[serde(default)]
    pub resume: bool,
    /// `y4m420:` sinks: relight the 4:2:0 detail form (luma + 2×2 chroma means, converted once
    /// per frame) fused with the 8-bit encode, instead of RGB then encode. On by default since
    /// the SIMD conversion and matrix: at 1080p on 2 cores it measured 1.2–1.4× the RGB path's
    /// frame rate (README, throughput); `false` takes the RGB path (exact chroma detail).
    #[serde(default = "yes")]
    pub detail_form: bool,
}

fn default_sink() -> SinkSpec {
    "exr:out".parse().expect("the default sink spec parses")
}
fn two() -> usize {
    2
}
fn yes() -> bool {
    true
}
fn four() -> usize {
    4
}

impl Default for OutputCfg {
    fn default() -> Self {
        Self {
            sink: default_sink(),
            mode: RunModeCfg::default(),
            workers: 2,
            queue: 4,
            tone_map: None,
            exposure: 0.0,
            resume: false,
            detail_form: true,
        }
    }
}

/// Errors of a run file, each naming the file, the key, the bad value and what is allowed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunFileError {
    /// The file cannot be read.
    #[error("{path}: cannot read the run file: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key, a wrong type or a value outside a closed set. `key` is the
    /// dotted key the error sits at, when it can be told; `message` carries the line and column.
    #[error("{path}: {}{message}", key.as_ref().map(|k| format!("`{k}`: ")).unwrap_or_default())]
    Parse {
        path: PathBuf,
        key: Option<String>,
        message: String,
    },
    /// A value out of range, or inconsistent with another key.
    #[error("{path}: `{key}` = {value}; allowed: {allowed}")]
    Value {
        path: PathBuf,
        key: &'static str,
        value: String,
        allowed: String,
    },
}

/// The dotted key at byte `offset` of a TOML document: the enclosing `[table]` plus the `key =` of
/// the line (best effort; `None` when the offset is not on a key's line).
fn key_at(text: &str, offset: usize) -> Option<String> {
    let mut table = String::new();
    let mut pos = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim();
        if let Some(h) = t.strip_prefix('[') {
            table = h
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string();
        }
        if offset < pos + line.len() {
            let key = t.split_once('=').map(|(k, _)| k.trim().trim_matches('"'))?;
            if key.is_empty() || key.starts_with('[') {
                return None;
            }
            return Some(if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            });
        }
        pos += line.len();
    }
    None
}

/// The error for a value out of range or inconsistent with another key.
fn value_err(
    path: &Path,
    key: &'static str,
    value: String,
    allowed: &str,
) -> Result<(), RunFileError> {
    Err(RunFileError::Value {
        path: path.into(),
        key,
        value,
        allowed: allowed.into(),
    })
}

/// Makes a relative path relative to `base` (the run file's directory).
fn resolve(base: &Path, p: &mut PathBuf) {
    if p.is_relative() {
        *p = base.join(&*p);
    }
}

/// The `source.*` key of a kind's name (for the error on a second kind).
fn kind_key(k: &str) -> &'static str {
    match k {
        "source.recording" => "source.recording",
        "source.sequence" => "source.sequence",
        "source.video" => "source.video",
        "source.genicam" => "source.genicam",
        _ => "source.device",
    }
}

/// Resolves a sink's relative file or directory against the run file's directory (not stdout, not
/// a device).
fn resolve_sink(s: &mut SinkSpec, base: &Path) {
    let fix = |p: &mut PathBuf| resolve(base, p);
    match s {
        SinkSpec::Exr { dir, .. } | SinkSpec::Png { dir, .. } => fix(dir),
        SinkSpec::Y4m { path, .. } if path.as_os_str() != "-" => fix(path),
        _ => {}
    }
}

impl RunFile {
    /// Reads and validates a run file; relative paths are resolved against its directory.
    ///
    /// # Errors
    /// I/O, TOML syntax, unknown keys or values (with location), out-of-range values.
    pub fn load(path: &Path) -> Result<Self, RunFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| RunFileError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates the text of a run file at `path` (for relative paths and messages).
    ///
    /// # Errors
    /// See [`RunFile::load`].
    pub fn parse(text: &str, path: &Path) -> Result<Self, RunFileError> {
        let mut r: RunFile = toml::from_str(text).map_err(|e| RunFileError::Parse {
            path: path.into(),
            key: e.span().and_then(|s| key_at(text, s.start)),
            message: e.to_string().trim_end().to_string(),
        })?;
        r.resolve_paths(path.parent().unwrap_or(Path::new(".")));
        r.validate(path)?;
        Ok(r)
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| resolve(base, p);
        if let Some(p) = &mut self.source.recording {
            fix(p);
        }
        if let Some(p) = &mut self.source.video {
            fix(p);
        }
        if let Some(p) = &mut self.source.sequence {
            let mut pb = PathBuf::from(&*p);
            fix(&mut pb);
            *p = pb.display().to_string();
        }
        if let Some(t) = self.camera.as_mut().and_then(|c| c.transfer.as_mut()) {
            if t.ends_with(".cube") || t.ends_with(".spi1d") {
                let mut pb = PathBuf::from(&*t);
                fix(&mut pb);
                *t = pb.display().to_string();
            }
        }
        if let Some(p) = &mut self.env.file {
            fix(p);
        }
        if let Some(p) = &mut self.edit_file {
            fix(p);
        }
        for e in &mut self.env.sequence {
            fix(&mut e.file);
        }
        resolve_sink(&mut self.output.sink, base);
        for s in [&mut self.basis.stage, &mut self.basis.conditions] {
            if s.ends_with(".toml") || s.ends_with(".txt") {
                let p = Path::new(s.as_str());
                if p.is_relative() {
                    *s = base.join(p).display().to_string();
                }
            }
        }
    }

    /// Applies command-line overrides, then validates again (an override can make the run
    /// inconsistent, e.g. `--mode live` with the smoother).
    ///
    /// # Errors
    /// See [`RunFile::validate`].
    pub fn apply(&mut self, ov: &super::Overrides, path: &Path) -> Result<(), RunFileError> {
        if let Some(s) = &ov.sink {
            self.output.sink = s.clone();
        }
        if ov.realtime {
            self.source.realtime = true;
        }
        if ov.resume {
            self.output.resume = true;
        }
        if let Some(m) = ov.mode {
            self.output.mode = m;
        }
        if let Some(l) = ov.lambda {
            self.fit.lambda = l;
        }
        if let Some(t) = ov.temporal {
            self.fit.temporal = t;
        }
        self.validate(path)
    }

    /// The source with its exclusive choices resolved.
    ///
    /// # Panics
    /// On a run file that [`RunFile::validate`] did not accept.
    #[must_use]
    pub fn source_spec(&self) -> SourceSpec {
        let s = &self.source;
        if let Some(id) = &s.genicam {
            let mut settings = relume_genicam::GenicamSettings::new(id);
            settings.features = s.features.clone();
            if let Some(b) = s.buffers {
                settings.buffers = b as usize;
            }
            settings.frames = s.frames;
            settings.packet_resend = s.packet_resend.unwrap_or(true);
            if let Some(t) = s.timeout_s {
                settings.timeout = std::time::Duration::from_secs_f64(t);
            }
            return SourceSpec::Genicam(GenicamSpec {
                settings,
                fps: s.fps,
                tracking_period: s.tracking_period,
                camera: self.camera_settings(),
            });
        }
        match (&s.recording, &s.device) {
            (Some(dir), None) => SourceSpec::Recording {
                dir: dir.clone(),
                realtime: s.realtime,
                form: s.form.unwrap_or_default().into(),
                strip_labels: s.strip_labels,
                faults: s.faults.as_ref().map(FaultsCfg::faults).unwrap_or_default(),
                repeat: s.repeat.unwrap_or(1),
            },
            (None, Some(dev)) => SourceSpec::Device(DeviceSpec {
                device: dev.clone(),
                pixel_format: s.pixel_format.unwrap_or_default(),
                width: s.width.expect("validated"),
                height: s.height.expect("validated"),
                fps: s.fps.expect("validated"),
                buffers: s.buffers.unwrap_or(4),
                tracking_period: s.tracking_period,
                frames: s.frames,
                timeout: s.timeout_s.map(std::time::Duration::from_secs_f64),
            }),
            (None, None) if s.sequence.is_some() || s.video.is_some() => {
                let capture = CaptureSpec {
                    path: s.sequence.clone().unwrap_or_else(|| {
                        s.video.as_ref().expect("validated").display().to_string()
                    }),
                    start: s.start,
                    step: s.step.unwrap_or(1),
                    part: s.part.clone(),
                    fps: s.fps,
                    tracking_period: s.tracking_period,
                    camera: self.camera_settings(),
                };
                if s.sequence.is_some() {
                    SourceSpec::Sequence(capture)
                } else {
                    SourceSpec::Video(capture)
                }
            }
            _ => panic!("source_spec on an unvalidated run file"),
        }
    }

    /// The camera settings of a sequence or video source (`[camera]`, defaults where absent).
    ///
    /// # Panics
    /// On a run file that [`RunFile::validate`] did not accept.
    #[must_use]
    pub fn camera_settings(&self) -> relume_ingest::CameraSettings {
        use relume_ingest::camera::{ColorSetting, TransferSetting};
        let c = self.camera.clone().unwrap_or_default();
        relume_ingest::CameraSettings {
            black_level: c.black_level,
            white_level: c.white_level,
            scale: c.scale.unwrap_or(1.0),
            transfer: c
                .transfer
                .as_deref()
                .map(|t| TransferSetting::parse(t).expect("validated"))
                .unwrap_or_default(),
            color: match (c.matrix, c.white_balance) {
                (Some(m), _) => ColorSetting::Matrix(m),
                (None, Some(g)) => ColorSetting::Gains(g),
                (None, None) => ColorSetting::Identity,
            },
            bayer: c.bayer,
        }
    }

    /// `[camera] exposure`, checked against the condition count `n`.
    ///
    /// # Errors
    /// Another number of exposures than conditions, naming the key and both counts.
    pub fn camera_exposure(&self, path: &Path, n: usize) -> Result<Option<Vec<f32>>, RunFileError> {
        let Some(e) = self.camera.as_ref().and_then(|c| c.exposure.clone()) else {
            return Ok(None);
        };
        if e.len() != n {
            return value_err(
                path,
                "camera.exposure",
                format!("{} exposures", e.len()),
                &format!("one per condition of `{}` ({n})", self.basis.conditions),
            )
            .map(|()| None);
        }
        Ok(Some(e))
    }

    /// Checks every value's range and the keys' consistency.
    ///
    /// # Errors
    /// The first bad value, with its key and what is allowed.
    pub fn validate(&self, path: &Path) -> Result<(), RunFileError> {
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        self.validate_source(path)?;
        let f = &self.fit;
        if !(f.lambda >= 0.0 && f.lambda.is_finite()) {
            return bad("fit.lambda", f.lambda.to_string(), "finite, >= 0");
        }
        if !(f.w_max > 0.0 && f.w_max.is_finite()) {
            return bad("fit.w_max", f.w_max.to_string(), "finite, > 0");
        }
        let max = crate::method::MAX_WORK_WIDTH;
        if !(2..=max).contains(&f.work_width) || !f.work_width.is_multiple_of(2) {
            return bad(
                "fit.work_width",
                f.work_width.to_string(),
                &format!("even, 2..={max}"),
            );
        }
        let o = &self.output;
        if !(1..=256).contains(&o.workers) {
            return bad("output.workers", o.workers.to_string(), "1..=256");
        }
        if !(1..=4096).contains(&o.queue) {
            return bad("output.queue", o.queue.to_string(), "1..=4096");
        }
        if !o.exposure.is_finite() {
            return bad(
                "output.exposure",
                o.exposure.to_string(),
                "a finite number of stops",
            );
        }
        if !(1..=1000).contains(&self.demux.max_reuse_cycles) {
            return bad(
                "demux.max_reuse_cycles",
                self.demux.max_reuse_cycles.to_string(),
                "1..=1000",
            );
        }
        if f.temporal == Temporal::Smoother && o.mode == RunModeCfg::Live {
            return bad(
                "fit.temporal",
                "\"smoother\"".into(),
                "\"none\" or \"causal\" in a live run (the smoother needs the whole sequence)",
            );
        }
        let camera = self.source.device.is_some() || self.source.genicam.is_some();
        if f.temporal == Temporal::Smoother && camera {
            return bad(
                "fit.temporal",
                "\"smoother\"".into(),
                "\"none\" or \"causal\" with a camera (the smoother needs the whole sequence)",
            );
        }
        if self.demux.phase == PhaseCfg::Labels && camera {
            return bad(
                "demux.phase",
                "\"labels\"".into(),
                "\"tracking\" or \"signature\" with a camera (it delivers no labels)",
            );
        }
        self.validate_env(path)
    }

    fn validate_source(&self, path: &Path) -> Result<(), RunFileError> {
        let s = &self.source;
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        let kinds = [
            ("source.recording", s.recording.is_some()),
            ("source.sequence", s.sequence.is_some()),
            ("source.video", s.video.is_some()),
            ("source.device", s.device.is_some()),
            ("source.genicam", s.genicam.is_some()),
        ];
        let set: Vec<&str> = kinds
            .iter()
            .filter(|(_, on)| *on)
            .map(|(k, _)| *k)
            .collect();
        let kind = match set.as_slice() {
            [] => {
                return bad(
                    "source.recording",
                    "(missing, and no source.sequence, source.video, source.device or source.genicam)".into(),
                    "`recording = \"DIR\"` (a recorded capture), `sequence = \"take/cam.%06d.exr\"`, `video = \"take.mkv\"`, `device = \"/dev/videoN\"` (a V4L2 camera) or `genicam = \"CAMERA-ID\"` (a GigE Vision or USB3 Vision camera)",
                )
            }
            [k] => *k,
            [a, b, ..] => {
                return bad(
                    kind_key(b),
                    format!("(with {a})"),
                    "one of recording, sequence, video, device or genicam",
                )
            }
        };
        self.check_source_keys(path, kind)?;
        if self.camera.is_some()
            && !matches!(kind, "source.sequence" | "source.video" | "source.genicam")
        {
            return bad(
                "camera",
                format!("(with {kind})"),
                "only with source.sequence, source.video or source.genicam",
            );
        }
        match kind {
            "source.recording" => {
                if let Some(r) = s.repeat.filter(|r| !(1..=1_000_000).contains(r)) {
                    return bad("source.repeat", r.to_string(), "1..=1000000 passes");
                }
                if let Some(&(i, t)) = s
                    .faults
                    .iter()
                    .flat_map(|f| &f.stall)
                    .find(|(_, t)| *t > 60_000)
                {
                    return bad(
                        "source.faults.stall",
                        format!("[{i}, {t}]"),
                        "[index, ms] with ms <= 60000",
                    );
                }
            }
            "source.device" => self.validate_device(path)?,
            "source.genicam" => {
                if let Some(b) = s.buffers.filter(|b| !(2..=256).contains(b)) {
                    return bad("source.buffers", b.to_string(), "2..=256 stream buffers");
                }
                if let Some(t) = s.timeout_s.filter(|t| !(t.is_finite() && *t > 0.0)) {
                    return bad("source.timeout_s", t.to_string(), "seconds > 0");
                }
                self.validate_capture(path, kind)?;
            }
            _ => self.validate_capture(path, kind)?,
        }
        self.validate_schedule(path)
    }

    /// Every `[source]` key set belongs to the source's kind.
    fn check_source_keys(&self, path: &Path, kind: &str) -> Result<(), RunFileError> {
        let s = &self.source;
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        // Keys and the kinds of source they belong to.
        let keys: [(&'static str, bool, &[&str]); 18] = [
            ("source.realtime", s.realtime, &["source.recording"]),
            ("source.form", s.form.is_some(), &["source.recording"]),
            ("source.strip_labels", s.strip_labels, &["source.recording"]),
            ("source.faults", s.faults.is_some(), &["source.recording"]),
            ("source.repeat", s.repeat.is_some(), &["source.recording"]),
            (
                "source.pixel_format",
                s.pixel_format.is_some(),
                &["source.device"],
            ),
            ("source.width", s.width.is_some(), &["source.device"]),
            ("source.height", s.height.is_some(), &["source.device"]),
            (
                "source.buffers",
                s.buffers.is_some(),
                &["source.device", "source.genicam"],
            ),
            (
                "source.frames",
                s.frames.is_some(),
                &["source.device", "source.genicam"],
            ),
            (
                "source.timeout_s",
                s.timeout_s.is_some(),
                &["source.device", "source.genicam"],
            ),
            (
                "source.features",
                !s.features.is_empty(),
                &["source.genicam"],
            ),
            (
                "source.packet_resend",
                s.packet_resend.is_some(),
                &["source.genicam"],
            ),
            ("source.start", s.start.is_some(), &["source.sequence"]),
            ("source.step", s.step.is_some(), &["source.sequence"]),
            ("source.part", s.part.is_some(), &["source.sequence"]),
            (
                "source.fps",
                s.fps.is_some(),
                &[
                    "source.device",
                    "source.sequence",
                    "source.video",
                    "source.genicam",
                ],
            ),
            (
                "source.tracking_period",
                s.tracking_period.is_some(),
                &[
                    "source.device",
                    "source.sequence",
                    "source.video",
                    "source.genicam",
                ],
            ),
        ];
        if let Some((k, _, kinds)) = keys
            .iter()
            .find(|(_, on, kinds)| *on && !kinds.contains(&kind))
        {
            let allowed = format!("only with {}", kinds.join(" or "));
            let why = if kind == "source.recording" {
                " (a recording's manifest gives it)"
            } else {
                ""
            };
            return bad(k, format!("(with {kind})"), &format!("{allowed}{why}"));
        }
        Ok(())
    }

    fn validate_device(&self, path: &Path) -> Result<(), RunFileError> {
        let s = &self.source;
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        for (k, v) in [("source.width", s.width), ("source.height", s.height)] {
            match v {
                Some(v) if (2..=8192).contains(&v) && v % 2 == 0 => {}
                Some(v) => return bad(k, v.to_string(), "even, 2..=8192"),
                None => {
                    return bad(
                        k,
                        "(missing)".into(),
                        "the camera's frame size, even, 2..=8192",
                    )
                }
            }
        }
        if s.fps.is_none() {
            return bad("source.fps", "(missing)".into(), "the camera's frame rate");
        }
        if let Some(b) = s.buffers {
            if !(2..=32).contains(&b) {
                return bad("source.buffers", b.to_string(), "2..=32");
            }
        }
        if let Some(t) = s.timeout_s {
            if !(t.is_finite() && t > 0.0 && t <= 3600.0) {
                return bad("source.timeout_s", t.to_string(), "seconds, 0 < t <= 3600");
            }
        }
        if s.frames == Some(0) {
            return bad(
                "source.frames",
                "0".into(),
                ">= 1, or absent (until stopped)",
            );
        }
        Ok(())
    }

    /// A sequence or a video: its keys and `[camera]`.
    fn validate_capture(&self, path: &Path, kind: &str) -> Result<(), RunFileError> {
        let s = &self.source;
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        if kind == "source.sequence" && s.fps.is_none() {
            return bad(
                "source.fps",
                "(missing)".into(),
                "the capture's frame rate (an image sequence has none)",
            );
        }
        if s.step == Some(0) {
            return bad("source.step", "0".into(), ">= 1 frame numbers");
        }
        if self.demux.phase == PhaseCfg::Labels {
            return bad(
                "demux.phase",
                "\"labels\" (the default)".into(),
                &format!("\"tracking\" or \"signature\" with {kind} (it has no labels)"),
            );
        }
        let Some(c) = &self.camera else {
            return Ok(());
        };
        for (k, v) in [
            ("camera.black_level", c.black_level),
            ("camera.white_level", c.white_level),
        ] {
            if let Some(v) = v.filter(|v| !(v.is_finite() && *v >= 0.0)) {
                return bad(k, v.to_string(), "a finite code value >= 0");
            }
        }
        if let (Some(b), Some(w)) = (c.black_level, c.white_level) {
            if !(w > b) {
                return bad(
                    "camera.white_level",
                    w.to_string(),
                    &format!("above black_level ({b})"),
                );
            }
        }
        if let Some(v) = c.scale.filter(|v| !(v.is_finite() && *v > 0.0)) {
            return bad("camera.scale", v.to_string(), "finite, > 0");
        }
        if let Some(t) = &c.transfer {
            if let Err(e) = relume_ingest::camera::TransferSetting::parse(t) {
                return bad("camera.transfer", format!("\"{t}\""), &e);
            }
        }
        if c.matrix.is_some() && c.white_balance.is_some() {
            return bad(
                "camera.white_balance",
                "(with camera.matrix)".into(),
                "either a matrix or white-balance gains",
            );
        }
        let nums = c
            .matrix
            .iter()
            .flatten()
            .flatten()
            .chain(c.white_balance.iter().flatten());
        if let Some(v) = nums.into_iter().find(|v| !v.is_finite()) {
            return bad("camera.matrix", v.to_string(), "finite numbers");
        }
        if let Some(v) = c
            .exposure
            .iter()
            .flatten()
            .find(|v| !(v.is_finite() && **v > 0.0))
        {
            return bad("camera.exposure", v.to_string(), "finite exposures > 0");
        }
        Ok(())
    }

    /// `fps` and `tracking_period` wherever they are given.
    fn validate_schedule(&self, path: &Path) -> Result<(), RunFileError> {
        let s = &self.source;
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        if let Some(f) = s
            .fps
            .filter(|f| !(f.is_finite() && *f > 0.0 && *f <= 100_000.0))
        {
            return bad("source.fps", f.to_string(), "finite, 0 < fps <= 100000");
        }
        if s.tracking_period == Some(0) || s.tracking_period == Some(1) {
            return bad(
                "source.tracking_period",
                format!("{}", s.tracking_period.unwrap_or(0)),
                ">= 2 frames (a tracking frame, then conditions), or absent",
            );
        }
        Ok(())
    }

    fn validate_env(&self, path: &Path) -> Result<(), RunFileError> {
        let e = &self.env;
        let bad = |key, value, allowed: &str| value_err(path, key, value, allowed);
        if !e.sequence.is_empty() && e.file.is_some() {
            return bad(
                "env.file",
                "(with env.sequence)".into(),
                "either env.file or env.sequence",
            );
        }
        // Orientations: a NaN or infinite angle or time would rotate the EM into NaN (the relit
        // frames with it), and an unbounded spin asks `RotationTrack::spin_y` for a key every 90°.
        if !e.yaw_deg.is_finite() {
            return bad(
                "env.yaw_deg",
                e.yaw_deg.to_string(),
                "a finite number of degrees",
            );
        }
        if let Some(s) = e.spin_deg_per_s {
            if !(s.is_finite() && s.abs() <= 36_000.0) {
                return bad(
                    "env.spin_deg_per_s",
                    s.to_string(),
                    "finite, |v| <= 36000 (100 turns per second)",
                );
            }
        }
        for (i, k) in e.rotation.iter().enumerate() {
            let nums = [Some(k.t), k.yaw_deg, k.angle_deg]
                .into_iter()
                .flatten()
                .chain(k.euler_deg.into_iter().flatten())
                .chain(k.quaternion.into_iter().flatten())
                .chain(k.axis.into_iter().flatten());
            if let Some(v) = nums.into_iter().find(|v| !v.is_finite()) {
                return bad(
                    "env.rotation",
                    format!("key {i}: {v}"),
                    "finite times, angles, quaternions and axes",
                );
            }
        }
        if let Some((i, s)) = e
            .sequence
            .iter()
            .enumerate()
            .find(|(_, s)| !s.t.is_finite())
        {
            return bad(
                "env.sequence",
                format!("entry {i}: t = {}", s.t),
                "finite times",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::key_at;

    #[test]
    fn key_at_names_table_and_key() {
        let t = "[source]\nrecording = \"x\"\n\n[output]\ntone_map = \"reinhardt\"\n";
        let off = t.find("reinhardt").unwrap();
        assert_eq!(key_at(t, off).as_deref(), Some("output.tone_map"));
        assert_eq!(key_at(t, 1), None);
    }

    /// `flow_resolution = "auto"` (the default) picks the coarsest grid at least 240 wide above
    /// half resolution, and half below; the named resolutions ignore the width.
    #[test]
    fn auto_flow_resolution_follows_the_width() {
        use super::{FlowResolution, MotionCfg};
        assert_eq!(MotionCfg::default().flow_resolution, FlowResolution::Auto);
        for (w, d) in [
            (3840, 8),
            (1920, 8),
            (1919, 4),
            (1280, 4),
            (960, 4),
            (959, 2),
            (640, 2),
            (96, 2),
            (0, 2),
        ] {
            assert_eq!(FlowResolution::Auto.scale_for(w), d, "width {w}");
        }
        for (r, d) in [
            (FlowResolution::Full, 1),
            (FlowResolution::Half, 2),
            (FlowResolution::Quarter, 4),
            (FlowResolution::Eighth, 8),
        ] {
            assert_eq!(r.scale_for(1920), d);
            assert_eq!(r.scale_for(64), d);
        }
        // The compensator resolves it against the photographs' width.
        let cfg = |flow_resolution| MotionCfg {
            compensate: super::Compensate::Tracking,
            flow_resolution,
            ..MotionCfg::default()
        };
        let c = crate::process::compensate::Compensator::for_run(&cfg(FlowResolution::Auto));
        let c = c.expect("tracking compensates");
        assert_eq!((c.flow_scale(1920), c.flow_scale(160)), (8, 2));
        let c = crate::process::compensate::Compensator::for_run(&cfg(FlowResolution::Quarter));
        assert_eq!(c.expect("tracking compensates").flow_scale(1920), 4);
    }
}
