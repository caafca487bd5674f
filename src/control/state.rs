//! State shared between the relight pipeline and the control server: the [`LiveControls`] the
//! processor reads, plus what only the server needs — the lights and EM thumbnail of the run, the
//! current edits in their keyed form (for status and the edit file), an EM yaw override, the latest
//! reduced-size preview frame, a metrics snapshot and a step-rate estimate.
//!
//! Everything the pipeline writes here is *latest-value*: a worker thread publishing a preview or
//! a status never blocks on the server (it uses `try_lock` and skips when the slot is busy) and
//! nothing is queued, so a slow or flooding client cannot grow memory or stall the frame path.

use crate::edits::{Edit, EditError, EditFile, EditSet, EditTrack, KeyedEdit};
use crate::lights::LocalLight;
use crate::process::{LiveControls, StepReport};
use relume_pipeline::image::Image;
use relume_pipeline::metrics::MetricsSummary;
use relume_pipeline::run::RunSummary;
use relume_pipeline::sink::{Display8, Encode8};
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

/// Longest side of a preview frame, pixels.
pub const PREVIEW_MAX_SIDE: usize = 192;
/// Shortest interval between two preview frames (the frame path skips the rest).
pub const PREVIEW_INTERVAL: Duration = Duration::from_millis(50);
/// Most edits one request may set.
pub const MAX_EDITS: usize = 256;

/// One local light, as the page draws it.
#[derive(Clone, Debug, Serialize)]
pub struct LightInfo {
    pub index: usize,
    pub name: String,
    pub dir: [f64; 3],
    pub width_deg: f64,
    /// Position on the lat-long EM, `[u, v]` in `[0, 1]` (u = azimuth / 2π, v = polar / π).
    pub uv: [f64; 2],
}

impl LightInfo {
    /// The page's view of a run's lights.
    #[must_use]
    pub fn from_lights(lights: &[LocalLight]) -> Vec<Self> {
        lights
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let (theta, phi) = crate::envmap::dir_to_angles(l.dir);
                Self {
                    index: i,
                    name: l.name.clone().unwrap_or_else(|| format!("L{i}")),
                    dir: l.dir.to_array(),
                    width_deg: l.width_deg(),
                    uv: [
                        phi / (2.0 * std::f64::consts::PI),
                        theta / std::f64::consts::PI,
                    ],
                }
            })
            .collect()
    }
}

/// A reduced-size 8-bit RGB frame of the relit output.
#[derive(Clone, Debug)]
pub struct PreviewFrame {
    pub step: u64,
    pub width: usize,
    pub height: usize,
    /// Interleaved sRGB, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl PreviewFrame {
    /// Mean of all samples, 0..=255 (tests compare frames with it).
    #[must_use]
    pub fn mean(&self) -> f64 {
        if self.rgb.is_empty() {
            return 0.0;
        }
        self.rgb.iter().map(|&v| f64::from(v)).sum::<f64>() / self.rgb.len() as f64
    }

    /// PNG bytes.
    ///
    /// # Errors
    /// The encoder's error (not expected for a well-formed frame).
    pub fn to_png(&self) -> Result<Vec<u8>, image::ImageError> {
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out).write_image(
            &self.rgb,
            self.width as u32,
            self.height as u32,
            image::ExtendedColorType::Rgb8,
        )?;
        Ok(out)
    }
}

use image::ImageEncoder;

/// Why an edit request was refused: which entry (`field`, e.g. `edits[2]`), the offending token
/// when the spec parser names one, and the message.
#[derive(Clone, Debug, Serialize, thiserror::Error)]
#[error("{field}: {message}")]
pub struct EditRejection {
    pub field: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub token: Option<String>,
    pub message: String,
}

impl EditRejection {
    fn new(field: String, e: &EditError) -> Self {
        let token = match e {
            EditError::Spec { token, .. } => Some(token.clone()),
            _ => None,
        };
        Self {
            field,
            token,
            message: e.to_string(),
        }
    }
}

/// An edit as a client sends it: a spec string (`light=L1:scale=0.5`) or a table with an optional
/// keyframe time (`{"light": "L1", "scale": 0.5, "t": 2.0}`, the `[[edits]]` form).
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(untagged)]
pub enum EditInput {
    Spec(String),
    Table(crate::edits::EditToml),
}

impl EditInput {
    /// Reads entry `index` of a JSON `edits` list: a spec string or an `[[edits]]`-style table.
    ///
    /// # Errors
    /// Neither a string nor a valid table; the rejection names `edits[index]` (and serde's message
    /// names an unknown or mistyped key).
    pub fn from_json(index: usize, v: serde_json::Value) -> Result<Self, EditRejection> {
        let field = format!("edits[{index}]");
        match v {
            serde_json::Value::String(s) => Ok(Self::Spec(s)),
            serde_json::Value::Object(_) => serde_json::from_value(v)
                .map(Self::Table)
                .map_err(|e| EditRejection {
                    field,
                    token: None,
                    message: e.to_string(),
                }),
            other => Err(EditRejection {
                field,
                token: Some(other.to_string()),
                message: "an edit is a spec string (`light=L1:scale=0.5`) or a table ({\"light\": \"L1\", \"scale\": 0.5, \"t\": 1.0})".into(),
            }),
        }
    }

    /// Reads a JSON `edits` list.
    ///
    /// # Errors
    /// The first bad entry (see [`EditInput::from_json`]).
    pub fn list_from_json(v: Vec<serde_json::Value>) -> Result<Vec<Self>, EditRejection> {
        v.into_iter()
            .enumerate()
            .map(|(i, e)| Self::from_json(i, e))
            .collect()
    }
}

/// What the server keeps besides [`LiveControls`].
pub struct ControlState {
    /// Read by the processor once per step.
    pub controls: Arc<LiveControls>,
    /// The run's local lights.
    pub lights: Vec<LightInfo>,
    lights_full: Vec<LocalLight>,
    /// Whether the fit has an SH weight (`sh:scale` allowed).
    pub has_sh: bool,
    /// A small tone-mapped PNG of the run's EM (unrotated), for the page.
    pub em_png: Option<Vec<u8>>,
    /// The edits in force, in keyed form (what status and the edit file show).
    edits: RwLock<Vec<KeyedEdit>>,
    edits_version: AtomicU64,
    /// EM yaw override, degrees (hook: the weight track should read it; see the module docs of
    /// `relume::control`).
    pub yaw_override: RwLock<Option<f64>>,
    preview: Mutex<Option<Arc<PreviewFrame>>>,
    preview_png: Mutex<Option<(u64, Arc<Vec<u8>>)>>,
    preview_last: Mutex<Option<Instant>>,
    preview_step: AtomicU64,
    encode: Encode8,
    metrics: Mutex<Option<MetricsSummary>>,
    summary: Mutex<Option<RunSummary>>,
    rate: Mutex<VecDeque<(Instant, u64)>>,
    /// Edit requests accepted (HTTP and WebSocket).
    pub edit_requests: AtomicU64,
    /// Offered frames that were downsampled for the preview (at most one per
    /// [`PREVIEW_INTERVAL`]; every other offer returns at once).
    pub previews_made: AtomicU64,
}

impl std::fmt::Debug for ControlState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControlState")
            .field("lights", &self.lights.len())
            .field("edits_version", &self.edits_version())
            .field("preview_step", &self.preview_step())
            .finish_non_exhaustive()
    }
}

impl ControlState {
    /// State for a run with these lights; `initial` are the run's own edits (shown until a client
    /// sets others).
    #[must_use]
    pub fn new(
        controls: Arc<LiveControls>,
        lights: &[LocalLight],
        has_sh: bool,
        initial: Vec<KeyedEdit>,
    ) -> Self {
        Self {
            controls,
            lights: LightInfo::from_lights(lights),
            lights_full: lights.to_vec(),
            has_sh,
            em_png: None,
            edits: RwLock::new(initial),
            edits_version: AtomicU64::new(0),
            yaw_override: RwLock::new(None),
            preview: Mutex::new(None),
            preview_png: Mutex::new(None),
            preview_last: Mutex::new(None),
            preview_step: AtomicU64::new(u64::MAX),
            encode: Encode8::new(Display8::default()),
            metrics: Mutex::new(None),
            summary: Mutex::new(None),
            rate: Mutex::new(VecDeque::new()),
            edit_requests: AtomicU64::new(0),
            previews_made: AtomicU64::new(0),
        }
    }

    /// Sets the EM thumbnail from an EM (tone-mapped to fit 256×128).
    pub fn set_em(&mut self, em: &crate::envmap::EnvMap) {
        let small = em.downsample(256, 128);
        let px = small.pixels();
        let mut lum: Vec<f32> = px.iter().map(|&c| crate::envmap::luminance(c)).collect();
        lum.sort_by(f32::total_cmp);
        let p99 = lum
            .get(lum.len() * 99 / 100)
            .copied()
            .unwrap_or(1.0)
            .max(1e-6);
        let rgb: Vec<u8> = px
            .iter()
            .flat_map(|c| c.map(|v| self.encode.encode(v / p99)))
            .collect();
        let f = PreviewFrame {
            step: 0,
            width: small.width(),
            height: small.height(),
            rgb,
        };
        self.em_png = f.to_png().ok();
    }

    /// Validates edits against the run's lights. Nothing changes on error.
    ///
    /// # Errors
    /// The first bad entry, named `edits[i]`.
    pub fn validate_edits(&self, input: &[EditInput]) -> Result<Vec<KeyedEdit>, EditRejection> {
        if input.len() > MAX_EDITS {
            return Err(EditRejection {
                field: "edits".into(),
                token: None,
                message: format!("{} edits; at most {MAX_EDITS}", input.len()),
            });
        }
        let mut out = Vec::with_capacity(input.len());
        for (i, e) in input.iter().enumerate() {
            let field = format!("edits[{i}]");
            let keyed = match e {
                EditInput::Spec(s) => crate::edits::parse_edit_spec(s)
                    .map(|edit| KeyedEdit { t: None, edit })
                    .map_err(|err| EditRejection::new(field.clone(), &err))?,
                EditInput::Table(t) => {
                    t.to_edit()
                        .map(|edit| KeyedEdit { t: t.t, edit })
                        .map_err(|message| EditRejection {
                            field: field.clone(),
                            token: None,
                            message,
                        })?
                }
            };
            self.check_resolves(&keyed.edit)
                .map_err(|err| EditRejection::new(field.clone(), &err))?;
            out.push(keyed);
        }
        Ok(out)
    }

    fn check_resolves(&self, e: &Edit) -> Result<(), EditError> {
        let n = self.lights_full.len();
        let mut x = vec![1.0; n + usize::from(self.has_sh)];
        let mut en = vec![[1.0; 3]; n];
        EditSet::new(vec![e.clone()]).apply_to_fit(&self.lights_full, &mut x, &mut en, self.has_sh)
    }

    /// Replaces the edits in force from the next step on (latest value wins).
    pub fn set_edits(&self, edits: Vec<KeyedEdit>) {
        let track = EditTrack::new(
            edits
                .iter()
                .map(|k| (k.t.unwrap_or(0.0), k.edit.clone()))
                .collect(),
        );
        // Hold the keyed list's lock across both writes so status and the track agree.
        let mut g = self.edits.write().unwrap_or_else(|e| e.into_inner());
        *self
            .controls
            .edits
            .write()
            .unwrap_or_else(|e| e.into_inner()) = Some(track);
        *g = edits;
        self.edits_version.fetch_add(1, Ordering::Relaxed);
        self.edit_requests.fetch_add(1, Ordering::Relaxed);
    }

    /// The edits in force.
    #[must_use]
    pub fn edits(&self) -> Vec<KeyedEdit> {
        self.edits.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// How many times the edits were replaced.
    #[must_use]
    pub fn edits_version(&self) -> u64 {
        self.edits_version.load(Ordering::Relaxed)
    }

    /// The edits in force as an edit file (`relume process --edit-file` replays it).
    #[must_use]
    pub fn edit_file(&self) -> EditFile {
        EditFile {
            edits: self.edits(),
        }
    }

    /// Pauses or resumes the workers.
    pub fn set_paused(&self, on: bool) {
        self.controls.paused.store(on, Ordering::Relaxed);
    }

    /// Whether the workers are held.
    #[must_use]
    pub fn paused(&self) -> bool {
        self.controls.paused.load(Ordering::Relaxed)
    }

    /// The last step's report.
    #[must_use]
    pub fn last(&self) -> Option<StepReport> {
        self.controls
            .last
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Hook for the frame path: offers a relit frame for the preview. Cheap: at most one frame per
    /// [`PREVIEW_INTERVAL`] is downsampled (to at most [`PREVIEW_MAX_SIDE`]) and stored; the rest
    /// return at once, and a busy slot is skipped rather than waited for.
    pub fn offer_frame(&self, step: u64, img: &Image<f32>) {
        let now = Instant::now();
        {
            let Ok(mut last) = self.preview_last.try_lock() else {
                return;
            };
            if last.is_some_and(|t| now.duration_since(t) < PREVIEW_INTERVAL) {
                return;
            }
            *last = Some(now);
        }
        self.previews_made.fetch_add(1, Ordering::Relaxed);
        let f = Arc::new(self.downsample(step, img));
        if let Ok(mut slot) = self.preview.try_lock() {
            if slot.as_ref().is_none_or(|p| p.step <= step) {
                *slot = Some(f);
                self.preview_step.store(step, Ordering::Release);
            }
        }
    }

    fn downsample(&self, step: u64, img: &Image<f32>) -> PreviewFrame {
        let (w, h) = (img.width().max(1), img.height().max(1));
        let k = w.max(h).div_ceil(PREVIEW_MAX_SIDE).max(1);
        let (ow, oh) = (w.div_ceil(k), h.div_ceil(k));
        let mut rgb = Vec::with_capacity(ow * oh * 3);
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = [0.0f32; 3];
                let mut n = 0.0f32;
                for y in (oy * k)..((oy + 1) * k).min(h) {
                    for x in (ox * k)..((ox + 1) * k).min(w) {
                        let p = img.get(x, y);
                        for c in 0..3 {
                            acc[c] += p[c];
                        }
                        n += 1.0;
                    }
                }
                for a in acc {
                    rgb.push(self.encode.encode(a / n.max(1.0)));
                }
            }
        }
        PreviewFrame {
            step,
            width: ow,
            height: oh,
            rgb,
        }
    }

    /// The latest preview frame.
    #[must_use]
    pub fn preview(&self) -> Option<Arc<PreviewFrame>> {
        self.preview
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The step of the latest preview frame (cheap; `None` before the first).
    #[must_use]
    pub fn preview_step(&self) -> Option<u64> {
        match self.preview_step.load(Ordering::Acquire) {
            u64::MAX => None,
            s => Some(s),
        }
    }

    /// The latest preview as PNG (encoded once per frame, off the frame path).
    #[must_use]
    pub fn preview_png(&self) -> Option<(u64, Arc<Vec<u8>>)> {
        let f = self.preview()?;
        let mut cache = self.preview_png.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((s, png)) = &*cache {
            if *s == f.step {
                return Some((*s, png.clone()));
            }
        }
        let png = Arc::new(f.to_png().ok()?);
        *cache = Some((f.step, png.clone()));
        Some((f.step, png))
    }

    /// Hook: a metrics snapshot of the running pipeline.
    pub fn set_metrics(&self, m: MetricsSummary) {
        *self.metrics.lock().unwrap_or_else(|e| e.into_inner()) = Some(m);
    }

    /// The end-of-run summary (also refreshes the metrics snapshot).
    pub fn set_summary(&self, s: RunSummary) {
        self.set_metrics(s.metrics.clone());
        *self.summary.lock().unwrap_or_else(|e| e.into_inner()) = Some(s);
    }

    /// Samples the step counter for the rate estimate (the server calls it a few times a second).
    pub fn sample_rate(&self) {
        let Some(step) = self.last().map(|l| l.step) else {
            return;
        };
        let now = Instant::now();
        let mut r = self.rate.lock().unwrap_or_else(|e| e.into_inner());
        r.push_back((now, step));
        while r.len() > 2 && now.duration_since(r[0].0) > Duration::from_secs(2) {
            r.pop_front();
        }
    }

    /// Steps per second over the last ~2 s (0 while paused or finished).
    #[must_use]
    pub fn fps(&self) -> f64 {
        let r = self.rate.lock().unwrap_or_else(|e| e.into_inner());
        match (r.front(), r.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => {
                b.1.saturating_sub(a.1) as f64 / b.0.duration_since(a.0).as_secs_f64()
            }
            _ => 0.0,
        }
    }

    /// A status snapshot (what `GET /api/status` and the WebSocket send).
    #[must_use]
    pub fn status(&self) -> Status {
        let last = self.last();
        let edits = self.edits();
        let summary = self
            .summary
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        Status {
            step: last.as_ref().map(|l| l.step),
            t: last.as_ref().map(|l| l.t),
            fps: self.fps(),
            paused: self.paused(),
            weights: last.as_ref().map(|l| l.weights.clone()).unwrap_or_default(),
            energies: last
                .as_ref()
                .map(|l| l.energies.clone())
                .unwrap_or_default(),
            rotation: last.as_ref().map(|l| l.rotation),
            yaw_deg: last.as_ref().map(|l| yaw_of(l.rotation)),
            yaw_override: *self.yaw_override.read().unwrap_or_else(|e| e.into_inner()),
            edits: edits.iter().map(|k| k.edit.to_string()).collect(),
            edit_tables: edits
                .iter()
                .map(|k| crate::edits::EditToml::from_edit(&k.edit, k.t))
                .collect(),
            edits_version: self.edits_version(),
            lights: self.lights.clone(),
            has_sh: self.has_sh,
            preview_step: self.preview_step(),
            metrics: self
                .metrics
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone()
                .or_else(|| self.controls.metrics.summary()),
            live: self.controls.metrics.latest(),
            capture: self
                .controls
                .capture
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .as_ref()
                .map(|h| CaptureStatus::of(&h.lock().unwrap_or_else(|e| e.into_inner()))),
            finished: summary.is_some(),
            output_frames: summary.as_ref().map(|s| s.output_frames),
            dropped_frames: summary.as_ref().map(|s| s.dropped_frames),
            skipped_steps: summary.as_ref().map(|s| s.skipped_steps),
        }
    }
}

/// The yaw (degrees about +Y) of a `[w, x, y, z]` quaternion.
#[must_use]
pub fn yaw_of(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * y + x * z))
        .atan2(1.0 - 2.0 * (x * x + y * y))
        .to_degrees()
}

/// `GET /api/status`.
#[derive(Clone, Debug, Serialize)]
pub struct Status {
    pub step: Option<u64>,
    pub t: Option<f64>,
    /// Steps (output frames) per second over the last ~2 s.
    pub fps: f64,
    pub paused: bool,
    pub weights: Vec<f64>,
    pub energies: Vec<[f64; 3]>,
    pub rotation: Option<[f64; 4]>,
    pub yaw_deg: Option<f64>,
    pub yaw_override: Option<f64>,
    /// The edits in force as spec strings.
    pub edits: Vec<String>,
    /// The same as `[[edits]]` tables (with keyframe times).
    pub edit_tables: Vec<crate::edits::EditToml>,
    pub edits_version: u64,
    pub lights: Vec<LightInfo>,
    pub has_sh: bool,
    pub preview_step: Option<u64>,
    /// Per-stage times and queue high-water marks of the run so far (`null` before it starts).
    pub metrics: Option<MetricsSummary>,
    /// The last second of the running pipeline (`null` in the first second).
    pub live: Option<relume_pipeline::metrics::LiveSnapshot>,
    /// A studio capture's or a camera's counts so far (`null` for a recording or V4L2).
    pub capture: Option<CaptureStatus>,
    pub finished: bool,
    pub output_frames: Option<u64>,
    pub dropped_frames: Option<u64>,
    pub skipped_steps: Option<u64>,
}

/// A capture source's counts in the status: frames decoded and lost, by kind.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CaptureStatus {
    /// What the source reads (`GenICam Mono12Packed, 12 bits, 1920x1080`, `PNG, 16-bit, RGB…`).
    pub format: String,
    /// Frames decoded and converted.
    pub decoded: u64,
    /// Frames lost before decoding: missing files, or a camera's losses of every kind.
    pub lost: u64,
    /// Frames with saturated pixels.
    pub saturated_frames: u64,
    /// A camera's losses by kind (incomplete, timed out, failed, underruns, id gaps) and its
    /// missing and resent packets.
    pub dropped: Vec<(String, u64)>,
}

impl CaptureStatus {
    fn of(s: &relume_ingest::IngestStats) -> Self {
        let camera_lost: u64 = s
            .dropped
            .iter()
            .filter(|(k, _)| !k.contains("packets"))
            .map(|(_, v)| v)
            .sum();
        Self {
            format: s.format.clone(),
            decoded: s.decoded,
            lost: s.missing + s.failed.len() as u64 + camera_lost,
            saturated_frames: s.saturated_frames,
            dropped: s.dropped.clone(),
        }
    }
}
