//! `relume process RUN.toml`: the product's main job. Parses a run file into plain settings, then
//! builds — in exactly one place, [`build_and_run`] — a source, the demuxer, the relight processor
//! and a sink, and hands them to the `relume-pipeline` runtime.
//!
//! The weights of every time step come from a [`WeightTrack`]: the fit is defined on the EM alone,
//! so it is computed on a fixed time grid (one point per time step) in time order, whatever order
//! the relight workers finish in. That keeps the causal temporal filter causal and deterministic, and
//! lets the offline smoother solve the whole grid up front.

use crate::envmap::{io as emio, EnvMap};
use crate::factor::{Basis, BasisConfig, Space};
use crate::motion::{euler_deg, to_mat3, EmSequence, RotatingEm, RotationKey, RotationTrack};
use crate::relight::{relight_planar_f16, Condition, RelightPlan};
use crate::sh::StagePattern;
use crate::sim::conditions::{ConditionKind, ConditionSet, SetSpec};
use crate::sim::stage::Stage;
use crate::temporal::{smooth_sequence, CausalFit, SmootherSettings};
use anyhow::{bail, Context, Result};
use nalgebra::UnitQuaternion;
use relume_pipeline::demux::{BasisSet, DemuxConfig, DemuxMode, GapPolicy, PhaseSource};
use relume_pipeline::image::{BufferPool, Image, Layout};
use relume_pipeline::recording::{Recording, ReplayForm};
use relume_pipeline::run::{
    run, RunConfig, RunMode, RunSummary, StepOutput, StepProcessor, StopFlag,
};
use relume_pipeline::sink::{open_sink, AttrValue, Display8, ToneMap};
use relume_pipeline::source::{BoxError, ReplaySource, Source};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A run file (`configs/runs/*.toml`). Unknown keys are errors with their location.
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
    /// Lighting edits, optionally keyframed (`t = seconds`), see `relume::edits`.
    #[serde(default)]
    pub edits: Vec<crate::edits::EditToml>,
    /// A saved edit file whose `[[edits]]` are added to these.
    #[serde(default)]
    pub edit_file: Option<PathBuf>,
}

/// Where frames come from: a recording (the simulator writes them with `relume capture`).
#[derive(Clone, Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SourceCfg {
    /// A recorded capture directory.
    pub recording: Option<PathBuf>,
    /// Pace at the capture rate instead of as fast as possible.
    #[serde(default)]
    pub realtime: bool,
    /// `auto` (fast form when present), `fast` or `exr`.
    #[serde(default)]
    pub form: Option<String>,
    /// Ignore the manifest's labels (test the demuxer's phase lock).
    #[serde(default)]
    pub strip_labels: bool,
}

/// How frames become time steps.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemuxCfg {
    /// `block` (every cycle → one step) or `sliding` (every frame → one step).
    #[serde(default = "default_mode")]
    pub mode: String,
    /// `skip` the step or `reuse` the last good frame of a missing condition.
    #[serde(default = "default_policy")]
    pub policy: String,
    /// `labels` (from the manifest), `tracking` or `signature` (phase lock for unlabelled sources).
    #[serde(default = "default_phase")]
    pub phase: String,
    #[serde(default = "one")]
    pub max_reuse_cycles: u32,
}

fn default_mode() -> String {
    "block".into()
}
fn default_policy() -> String {
    "skip".into()
}
fn default_phase() -> String {
    "labels".into()
}
fn one() -> u32 {
    1
}

impl Default for DemuxCfg {
    fn default() -> Self {
        Self {
            mode: default_mode(),
            policy: default_policy(),
            phase: default_phase(),
            max_reuse_cycles: 1,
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
    /// NaN/Inf pixels in EM files: `reject` or `zero`.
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
    pub objective: String,
    #[serde(default = "default_wmax")]
    pub w_max: f64,
    #[serde(default = "default_work")]
    pub work_width: usize,
    /// `none`, `causal` (live) or `smoother` (offline, whole sequence).
    #[serde(default = "default_temporal")]
    pub temporal: String,
    /// Dimensionless regularisation weight (see `temporal`).
    #[serde(default = "default_lambda")]
    pub lambda: f64,
}

fn default_objective() -> String {
    crate::method::DEFAULT_OBJECTIVE.name().into()
}
fn default_wmax() -> f64 {
    crate::method::DEFAULT_W_MAX
}
fn default_work() -> usize {
    crate::method::DEFAULT_WORK_WIDTH
}
fn default_temporal() -> String {
    "causal".into()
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
            temporal: default_temporal(),
            lambda: default_lambda(),
        }
    }
}

/// Where relit frames go and how the run is scheduled.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputCfg {
    /// `exr:DIR`, `exr-piz:DIR`, `png:DIR`, `y4m:FILE|-`, `y4m420:FILE|-`, `v4l2:DEVICE`.
    #[serde(default = "default_sink")]
    pub sink: String,
    /// `offline` (block, never drop) or `live` (bounded latency, drop oldest).
    #[serde(default = "default_run_mode")]
    pub mode: String,
    #[serde(default = "two")]
    pub workers: usize,
    #[serde(default = "four")]
    pub queue: usize,
    /// 8-bit sinks: `clamp` or `reinhard`.
    #[serde(default)]
    pub tone_map: Option<String>,
    /// 8-bit sinks: exposure in stops.
    #[serde(default)]
    pub exposure: f32,
    /// Skip frames an earlier run already wrote (EXR sink).
    #[serde(default)]
    pub resume: bool,
}

fn default_sink() -> String {
    "exr:out".into()
}
fn default_run_mode() -> String {
    "offline".into()
}
fn two() -> usize {
    2
}
fn four() -> usize {
    4
}

impl Default for OutputCfg {
    fn default() -> Self {
        Self {
            sink: default_sink(),
            mode: default_run_mode(),
            workers: 2,
            queue: 4,
            tone_map: None,
            exposure: 0.0,
            resume: false,
        }
    }
}

/// Errors in a run file's values, each naming the field and what is allowed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunFileError {
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: `{field}` = {value:?}; allowed: {allowed}")]
    Value {
        path: PathBuf,
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
}

impl RunFile {
    /// Reads and validates a run file; relative paths are resolved against its directory.
    ///
    /// # Errors
    /// I/O, TOML syntax, unknown keys (with location) or out-of-range values.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the run file", path.display()))?;
        let mut r: RunFile = toml::from_str(&text).map_err(|e| RunFileError::Parse {
            path: path.into(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(p) = &mut r.source.recording {
            fix(p);
        }
        if let Some(p) = &mut r.env.file {
            fix(p);
        }
        if let Some(p) = &mut r.edit_file {
            fix(p);
        }
        for e in &mut r.env.sequence {
            fix(&mut e.file);
        }
        for s in [&mut r.basis.stage, &mut r.basis.conditions] {
            if s.ends_with(".toml") || s.ends_with(".txt") {
                let p = Path::new(s.as_str());
                if p.is_relative() {
                    *s = base.join(p).display().to_string();
                }
            }
        }
        r.validate(path)?;
        Ok(r)
    }

    fn validate(&self, path: &Path) -> Result<(), RunFileError> {
        let bad = |field: &'static str, value: String, allowed: &'static str| RunFileError::Value {
            path: path.into(),
            field,
            value,
            allowed,
        };
        if !["block", "sliding"].contains(&self.demux.mode.as_str()) {
            return Err(bad("demux.mode", self.demux.mode.clone(), "block, sliding"));
        }
        if !["skip", "reuse"].contains(&self.demux.policy.as_str()) {
            return Err(bad(
                "demux.policy",
                self.demux.policy.clone(),
                "skip, reuse",
            ));
        }
        if !["labels", "tracking", "signature"].contains(&self.demux.phase.as_str()) {
            return Err(bad(
                "demux.phase",
                self.demux.phase.clone(),
                "labels, tracking, signature",
            ));
        }
        if Space::parse(&self.fit.objective).is_none() {
            return Err(bad(
                "fit.objective",
                self.fit.objective.clone(),
                "em, diffuse, glossy",
            ));
        }
        if !["none", "causal", "smoother"].contains(&self.fit.temporal.as_str()) {
            return Err(bad(
                "fit.temporal",
                self.fit.temporal.clone(),
                "none, causal, smoother",
            ));
        }
        if !(self.fit.lambda >= 0.0 && self.fit.lambda.is_finite()) {
            return Err(bad(
                "fit.lambda",
                self.fit.lambda.to_string(),
                "finite, >= 0",
            ));
        }
        if !(self.fit.w_max > 0.0 && self.fit.w_max.is_finite()) {
            return Err(bad("fit.w_max", self.fit.w_max.to_string(), "finite, > 0"));
        }
        if !(2..=4096).contains(&self.fit.work_width) || self.fit.work_width % 2 != 0 {
            return Err(bad(
                "fit.work_width",
                self.fit.work_width.to_string(),
                "even, 2..=4096",
            ));
        }
        if !["offline", "live"].contains(&self.output.mode.as_str()) {
            return Err(bad(
                "output.mode",
                self.output.mode.clone(),
                "offline, live",
            ));
        }
        if !(1..=256).contains(&self.output.workers) {
            return Err(bad(
                "output.workers",
                self.output.workers.to_string(),
                "1..=256",
            ));
        }
        if !(1..=4096).contains(&self.output.queue) {
            return Err(bad(
                "output.queue",
                self.output.queue.to_string(),
                "1..=4096",
            ));
        }
        if self.source.recording.is_none() {
            return Err(bad(
                "source.recording",
                "(missing)".into(),
                "a recorded capture directory",
            ));
        }
        if self.fit.temporal == "smoother" && self.output.mode == "live" {
            return Err(bad(
                "fit.temporal",
                "smoother".into(),
                "none or causal in a live run (the smoother needs the whole sequence)",
            ));
        }
        if !self.env.sequence.is_empty() && self.env.file.is_some() {
            return Err(bad(
                "env.file",
                "(with env.sequence)".into(),
                "either env.file or env.sequence",
            ));
        }
        // Orientations: a NaN or infinite angle or time would rotate the EM into NaN (the relit
        // frames with it), and an unbounded spin asks `RotationTrack::spin_y` for a key every 90°.
        if !self.env.yaw_deg.is_finite() {
            return Err(bad(
                "env.yaw_deg",
                self.env.yaw_deg.to_string(),
                "a finite number of degrees",
            ));
        }
        if let Some(s) = self.env.spin_deg_per_s {
            if !(s.is_finite() && s.abs() <= 36_000.0) {
                return Err(bad(
                    "env.spin_deg_per_s",
                    s.to_string(),
                    "finite, |v| <= 36000 (100 turns per second)",
                ));
            }
        }
        for (i, k) in self.env.rotation.iter().enumerate() {
            let nums = [Some(k.t), k.yaw_deg, k.angle_deg]
                .into_iter()
                .flatten()
                .chain(k.euler_deg.into_iter().flatten())
                .chain(k.quaternion.into_iter().flatten())
                .chain(k.axis.into_iter().flatten());
            if let Some(v) = nums.into_iter().find(|v| !v.is_finite()) {
                return Err(RunFileError::Value {
                    path: path.into(),
                    field: "env.rotation",
                    value: format!("key {i}: {v}"),
                    allowed: "finite times, angles, quaternions and axes",
                });
            }
        }
        if let Some((i, e)) = self
            .env
            .sequence
            .iter()
            .enumerate()
            .find(|(_, e)| !e.t.is_finite())
        {
            return Err(RunFileError::Value {
                path: path.into(),
                field: "env.sequence",
                value: format!("entry {i}: t = {}", e.t),
                allowed: "finite times",
            });
        }
        if !self.output.exposure.is_finite() {
            return Err(bad(
                "output.exposure",
                self.output.exposure.to_string(),
                "a finite number of stops",
            ));
        }
        if let Some(f) = &self.source.form {
            if !["auto", "fast", "exr"].contains(&f.as_str()) {
                return Err(bad("source.form", f.clone(), "auto, fast, exr"));
            }
        }
        Ok(())
    }
}

/// What every condition of the capture is, for relighting: built from the stage and the condition
/// set the capture used.
#[derive(Clone, Debug)]
pub struct CaptureBasis {
    pub set: ConditionSet,
    pub plan: RelightPlan,
    pub fit_basis: BasisConfig,
}

impl CaptureBasis {
    /// Maps a condition set on a stage to the relighting plan.
    ///
    /// # Errors
    /// A set without SH `Y_00` but with SH offsets, or OLAT conditions (not a relighting basis).
    pub fn new(stage: &Stage, set: ConditionSet) -> Result<Self> {
        let mut conditions = Vec::with_capacity(set.conditions.len());
        let nsh = set.sh_order.map_or(0, crate::sh::num_coeffs);
        let mut sh_patterns = vec![
            StagePattern {
                scale: 0.0,
                offset: 0.0
            };
            nsh
        ];
        let mut light_power = Vec::new();
        for c in &set.conditions {
            match &c.kind {
                ConditionKind::Sh { index, scale, offset, .. } => {
                    sh_patterns[*index] = StagePattern { scale: *scale, offset: *offset };
                    conditions.push(Condition::Sh(*index));
                }
                ConditionKind::Local { .. } => {
                    let i = light_power.len();
                    light_power.push(c.pattern.iter().zip(&stage.solid_angles).map(|(p, o)| p * o).sum());
                    conditions.push(Condition::Local(i));
                }
                ConditionKind::Uniform => {
                    // A separate all-on frame: the same photograph as Y_00's pattern; used for
                    // tracking, not in the weighted sum.
                    conditions.push(Condition::Uniform);
                }
                ConditionKind::Olat { .. } => bail!("condition set `{}` holds OLAT conditions: relight from an SH + local-light set", set.name),
            }
        }
        if nsh > 0 && !conditions.contains(&Condition::Sh(0)) {
            bail!(
                "condition set `{}` has SH conditions but no Y_00 (uniform) pattern",
                set.name
            );
        }
        let fit_basis = BasisConfig {
            sh_order: set.sh_order,
            lights: set.lights.clone(),
        };
        Ok(Self {
            plan: RelightPlan {
                conditions,
                sh_patterns,
                light_power,
            },
            set,
            fit_basis,
        })
    }
}

/// The EM over time, prepared for factorisation at the working resolution.
enum EmTrack {
    Rotating {
        em: RotatingEm,
        track: RotationTrack,
    },
    Sequence {
        maps: Vec<RotatingEm>,
        seq: EmSequence,
        track: RotationTrack,
    },
}

/// One grid point of the weight track.
#[derive(Clone, Debug)]
pub struct TrackPoint {
    pub t: f64,
    pub weights: Vec<f64>,
    pub sh: Vec<[f64; 3]>,
    pub energies: Vec<[f64; 3]>,
    pub rotation: [f64; 4],
    pub em_index: usize,
}

/// Per-time-step weights and relight coefficients on a fixed grid (see the module docs).
pub struct WeightTrack {
    dt: f64,
    t0: f64,
    basis: Basis,
    space: Space,
    w_max: f64,
    em: EmTrack,
    /// The run's fixed yaw (`env.yaw_deg`).
    yaw: UnitQuaternion<f64>,
    causal: Mutex<(CausalFit, Vec<TrackPoint>)>,
    precomputed: Option<Vec<TrackPoint>>,
}

impl WeightTrack {
    fn factorize_at(
        &self,
        t: f64,
        yaw: Option<f64>,
    ) -> (crate::factor::Factorization, UnitQuaternion<f64>, usize) {
        // R(t) = live yaw override · the run's fixed yaw · the run's motion at t.
        let extra =
            yaw.map_or_else(UnitQuaternion::identity, |y| euler_deg(y, 0.0, 0.0)) * self.yaw;
        match &self.em {
            EmTrack::Rotating { em, track } => {
                let q = extra * track.at(t);
                (em.factorize(&self.basis, &to_mat3(&q)), q, 0)
            }
            EmTrack::Sequence { maps, seq, track } => {
                let q = extra * track.at(t);
                let i = seq.index_at(t);
                (maps[i].factorize(&self.basis, &to_mat3(&q)), q, i)
            }
        }
    }

    fn point(
        &self,
        t: f64,
        x: Vec<f64>,
        f: &crate::factor::Factorization,
        q: UnitQuaternion<f64>,
        em_index: usize,
    ) -> TrackPoint {
        let c = q.quaternion().coords;
        TrackPoint {
            t,
            weights: x,
            sh: f.sh.clone(),
            energies: f.energies.clone(),
            rotation: [c.w, c.x, c.y, c.z],
            em_index,
        }
    }

    /// The grid point for time `t` (extending the causal chain in time order when needed; new
    /// points use the extra `yaw`, degrees about +Y, if given).
    pub fn at(&self, t: f64, yaw: Option<f64>) -> TrackPoint {
        let k = (((t - self.t0) / self.dt).round().max(0.0)) as usize;
        if let Some(p) = &self.precomputed {
            return p[k.min(p.len() - 1)].clone();
        }
        let mut g = self.causal.lock().unwrap_or_else(|e| e.into_inner());
        while g.1.len() <= k {
            let tk = self.t0 + g.1.len() as f64 * self.dt;
            let (f, q, i) = self.factorize_at(tk, yaw);
            let qd = self.basis.problem(&f, self.space).normal();
            let x = g.0.step(&qd).x;
            let p = self.point(tk, x, &f, q, i);
            g.1.push(p);
        }
        g.1[k].clone()
    }
}

/// Builds the weight track of a run.
///
/// # Errors
/// Loading EM files, bad rotation keys.
pub fn weight_track(
    run: &RunFile,
    cb: &CaptureBasis,
    dt: f64,
    t0: f64,
    duration: Option<f64>,
) -> Result<WeightTrack> {
    let w = run.fit.work_width;
    let basis = Basis::new(cb.fit_basis.clone(), w, w / 2);
    // The fixed yaw composes with whichever motion the run names (keys, spin or none).
    let yaw = euler_deg(run.env.yaw_deg, 0.0, 0.0);
    let track = if !run.env.rotation.is_empty() {
        RotationTrack::new(&run.env.rotation).context("env.rotation")?
    } else if let Some(s) = run.env.spin_deg_per_s {
        RotationTrack::spin_y(s, duration.unwrap_or(3600.0).max(dt))
    } else {
        RotationTrack::fixed(UnitQuaternion::identity())
    };
    let load = |p: &Path| -> Result<EnvMap> {
        let (m, rep) = emio::load(
            p,
            &emio::LoadOptions {
                non_finite: run.env.non_finite,
                ..Default::default()
            },
        )?;
        if rep.negatives_clamped > 0 {
            tracing::info!(file = %p.display(), clamped = rep.negatives_clamped, "negative EM samples clamped to 0");
        }
        Ok(m)
    };
    let em = if run.env.sequence.is_empty() {
        let m = match &run.env.file {
            Some(p) => load(p)?,
            None => crate::method::procedural_em(512),
        };
        EmTrack::Rotating {
            em: RotatingEm::new(&basis, &m),
            track,
        }
    } else {
        let mut maps = Vec::new();
        let mut times = Vec::new();
        for (i, e) in run.env.sequence.iter().enumerate() {
            if i > 0 && !(e.t > times[i - 1]) {
                bail!(
                    "env.sequence[{i}]: t = {} is not after the previous entry's {}",
                    e.t,
                    times[i - 1]
                );
            }
            let m = load(&e.file)?;
            maps.push(RotatingEm::new(&basis, &m));
            times.push(e.t);
        }
        EmTrack::Sequence {
            maps,
            seq: EmSequence { times },
            track,
        }
    };
    let space = Space::parse(&run.fit.objective).unwrap_or(crate::method::DEFAULT_OBJECTIVE);
    let lambda = if run.fit.temporal == "none" {
        0.0
    } else {
        run.fit.lambda
    };
    let mut wt = WeightTrack {
        dt,
        t0,
        basis,
        space,
        w_max: run.fit.w_max,
        em,
        yaw,
        causal: Mutex::new((CausalFit::new(lambda, run.fit.w_max), Vec::new())),
        precomputed: None,
    };
    if run.fit.temporal == "smoother" {
        let dur = duration
            .context("fit.temporal = smoother needs a source of known length (a recording)")?;
        let n = ((dur / dt).ceil() as usize + 1).max(1);
        let mut fs = Vec::with_capacity(n);
        let mut qs = Vec::with_capacity(n);
        for k in 0..n {
            let t = t0 + k as f64 * dt;
            let (f, q, i) = wt.factorize_at(t, None);
            qs.push(wt.basis.problem(&f, space).normal());
            fs.push((t, f, q, i));
        }
        let sm = smooth_sequence(
            &qs,
            SmootherSettings {
                lambda,
                w_max: wt.w_max,
                ..Default::default()
            },
        );
        if !sm.converged {
            tracing::warn!(
                iterations = sm.iterations,
                "temporal smoother stopped at its iteration cap"
            );
        }
        let pts = fs
            .into_iter()
            .zip(sm.x)
            .map(|((t, f, q, i), x)| wt.point(t, x, &f, q, i))
            .collect();
        wt.precomputed = Some(pts);
    }
    Ok(wt)
}

/// Controls shared with a live control server (or a test): the edits in force, a pause switch,
/// and the last step's fit for status reports. The processor reads them once per step, so a change
/// takes effect from the next step on.
#[derive(Default)]
pub struct LiveControls {
    /// Replaces the run file's edit track when set.
    pub edits: std::sync::RwLock<Option<crate::edits::EditTrack>>,
    /// While set, workers hold the current step (the source is back-pressured in offline runs).
    pub paused: std::sync::atomic::AtomicBool,
    /// The most recent step's time, weights and edited energies.
    pub last: Mutex<Option<StepReport>>,
    /// An extra EM yaw (degrees about +Y) applied after the run's own rotation, from the next
    /// time-grid point the weight track computes on (the offline smoother's precomputed grid
    /// ignores it).
    pub yaw_override: std::sync::RwLock<Option<f64>>,
    /// Called with every relit frame (e.g. a preview); must be cheap (it runs on a worker).
    pub on_frame: std::sync::RwLock<Option<FrameHook>>,
}

/// A per-frame callback: step number and the relit image.
pub type FrameHook = Arc<dyn Fn(u64, &Image<f32>) + Send + Sync>;

impl std::fmt::Debug for LiveControls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveControls")
            .field("paused", &self.paused)
            .field("yaw_override", &self.yaw_override)
            .field(
                "on_frame",
                &self.on_frame.read().map(|h| h.is_some()).unwrap_or(false),
            )
            .finish_non_exhaustive()
    }
}

/// What the processor reports about a step.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StepReport {
    pub step: u64,
    pub t: f64,
    pub weights: Vec<f64>,
    pub energies: Vec<[f64; 3]>,
    pub rotation: [f64; 4],
}

/// The relight stage: per step, the track's fit, edited, turned into coefficients and applied to
/// the basis set's frames.
pub struct RelumeProcessor {
    pub track: WeightTrack,
    pub conditions: usize,
    pub plan: RelightPlan,
    pub lights: Vec<crate::lights::LocalLight>,
    pub edits: crate::edits::EditTrack,
    pub width_options: crate::edits::WidthOptions,
    pub controls: Arc<LiveControls>,
}

impl RelumeProcessor {
    /// The edits in force at `t` (live controls first, then the run's track).
    fn edits_at(&self, t: f64) -> crate::edits::EditSet {
        let live = self
            .controls
            .edits
            .read()
            .unwrap_or_else(|e| e.into_inner());
        match &*live {
            Some(tr) => tr.at(t),
            None => self.edits.at(t),
        }
    }
}

fn planar_to_interleaved(f: &[half::f16], plane: usize) -> Vec<half::f16> {
    let mut v = Vec::with_capacity(plane * 3);
    for i in 0..plane {
        v.push(f[i]);
        v.push(f[plane + i]);
        v.push(f[2 * plane + i]);
    }
    v
}

fn interleaved_to_planar(p: &crate::relight::PhotoData, plane: usize) -> Vec<half::f16> {
    let mut v = vec![half::f16::ZERO; plane * 3];
    for i in 0..plane {
        for ch in 0..3 {
            let x = match p {
                crate::relight::PhotoData::F32(d) => {
                    half::f16::from_f32(d[3 * i + ch].min(65504.0))
                }
                crate::relight::PhotoData::F16(d) => d[3 * i + ch],
            };
            v[ch * plane + i] = x;
        }
    }
    v
}

impl StepProcessor for RelumeProcessor {
    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
        while self
            .controls
            .paused
            .load(std::sync::atomic::Ordering::Relaxed)
        {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let yaw = *self
            .controls
            .yaw_override
            .read()
            .unwrap_or_else(|e| e.into_inner());
        let p = self.track.at(set.timestamp, yaw);
        if set.frames.len() != self.conditions {
            return Err(format!(
                "step {}: {} frames, expected {}",
                set.step,
                set.frames.len(),
                self.conditions
            )
            .into());
        }
        let has_sh = self.track.basis.config.sh_order.is_some();
        let mut x = p.weights.clone();
        let mut energies = p.energies.clone();
        let edits = self.edits_at(set.timestamp);
        edits
            .apply_to_fit(&self.lights, &mut x, &mut energies, has_sh)
            .map_err(|e| format!("step {}: {e}", set.step))?;
        let coefs = self.plan.coefficients(&p.sh, &energies, &x, has_sh);
        let plane = out.width() * out.height();
        for f in &set.frames {
            if f.layout() != Layout::Planar || out.layout() != Layout::Planar {
                return Err(format!("step {}: relume relights planar frames", set.step).into());
            }
        }
        // Width edits replace the edited lights' photographs (per-pixel work only then).
        let mut replaced: Vec<(usize, Vec<half::f16>)> = Vec::new();
        if !edits
            .width_edits(&self.lights)
            .map_err(|e| format!("step {}: {e}", set.step))?
            .is_empty()
        {
            let photos = crate::relight::BasisPhotos {
                width: out.width(),
                height: out.height(),
                photos: set
                    .frames
                    .iter()
                    .map(|f| crate::relight::PhotoData::F16(planar_to_interleaved(f.data(), plane)))
                    .collect(),
            };
            let r = edits
                .apply_width(&photos, &self.plan, &self.lights, &self.width_options)
                .map_err(|e| format!("step {}: {e}", set.step))?;
            for (j, img) in &r.images {
                replaced.push((*j, interleaved_to_planar(img, plane)));
            }
        }
        let inputs: Vec<&[half::f16]> = set
            .frames
            .iter()
            .enumerate()
            .map(|(j, f)| {
                replaced
                    .iter()
                    .find(|(k, _)| *k == j)
                    .map_or(f.data(), |(_, v)| v.as_slice())
            })
            .collect();
        relight_planar_f16(&inputs, &coefs, plane, out.data_mut())
            .map_err(|e| format!("step {}: {e}", set.step))?;
        if let Some(hook) = &*self
            .controls
            .on_frame
            .read()
            .unwrap_or_else(|e| e.into_inner())
        {
            hook(set.step, out);
        }
        if let Ok(mut l) = self.controls.last.lock() {
            if l.as_ref().is_none_or(|r| r.step <= set.step) {
                *l = Some(StepReport {
                    step: set.step,
                    t: p.t,
                    weights: x.clone(),
                    energies: energies.clone(),
                    rotation: p.rotation,
                });
            }
        }
        Ok(StepOutput {
            attributes: vec![
                (
                    "relume.weights".into(),
                    AttrValue::FloatVec(x.iter().map(|&v| v as f32).collect()),
                ),
                (
                    "relume.emRotation".into(),
                    AttrValue::FloatVec(p.rotation.iter().map(|&v| v as f32).collect()),
                ),
                ("relume.emIndex".into(), AttrValue::Float(p.em_index as f32)),
                ("relume.fitTime".into(), AttrValue::Float(p.t as f32)),
                (
                    "relume.edits".into(),
                    AttrValue::Text(
                        edits
                            .edits
                            .iter()
                            .map(|e| e.to_string())
                            .collect::<Vec<_>>()
                            .join(";"),
                    ),
                ),
            ],
        })
    }
}

/// Command-line overrides of a run file.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub sink: Option<String>,
    pub realtime: bool,
    pub mode: Option<String>,
    pub lambda: Option<f64>,
    pub temporal: Option<String>,
    /// `--edit SPEC` (static edits added after the run file's).
    pub edits: Vec<String>,
    /// Live controls shared with a control server.
    pub controls: Option<Arc<LiveControls>>,
}

/// What a run reports.
pub struct RunOutcome {
    pub summary: RunSummary,
    pub steps_in_track: usize,
}

/// Builds the source, demuxer, processor and sink, and runs them (the one place a run is wired).
///
/// # Errors
/// Bad inputs, a mismatch between the recording and the named condition set, or a run error.
pub fn build_and_run(
    mut run: RunFile,
    path: &Path,
    ov: &Overrides,
    stop: StopFlag,
) -> Result<RunOutcome> {
    if let Some(s) = &ov.sink {
        run.output.sink = s.clone();
    }
    if ov.realtime {
        run.source.realtime = true;
    }
    if let Some(m) = &ov.mode {
        run.output.mode = m.clone();
    }
    if let Some(l) = ov.lambda {
        run.fit.lambda = l;
    }
    if let Some(t) = &ov.temporal {
        run.fit.temporal = t.clone();
    }
    run.validate(path)?;
    let stage = crate::sim::cli::load_stage(&run.basis.stage)?;
    let set = SetSpec::load(&run.basis.conditions)?.build(&stage);
    let cb = CaptureBasis::new(&stage, set)?;
    let rec_dir = run.source.recording.clone().expect("validated");
    let rec = Arc::new(Recording::open(&rec_dir)?);
    let m = rec.manifest().clone();
    let names: Vec<String> = cb.set.conditions.iter().map(|c| c.name.clone()).collect();
    let rec_names: Vec<String> = m.conditions.iter().map(|c| c.name.clone()).collect();
    if names != rec_names {
        bail!(
            "{}: the recording's conditions {:?} are not the condition set `{}` on stage `{}` ({:?}); name the set the capture used in [basis]",
            rec_dir.display(),
            rec_names,
            run.basis.conditions,
            run.basis.stage,
            names
        );
    }
    let fps = m.fps;
    let n = names.len();
    let mode = if run.demux.mode == "sliding" {
        DemuxMode::Sliding
    } else {
        DemuxMode::Block
    };
    let mut demux = DemuxConfig::new(n, m.tracking_period, fps);
    demux.mode = mode;
    demux.policy = if run.demux.policy == "reuse" {
        GapPolicy::ReuseLast
    } else {
        GapPolicy::SkipStep
    };
    demux.phase = match run.demux.phase.as_str() {
        // The tracking frame has every LED on; the brightest condition frame is a local light or
        // SH pattern, well below that: 1.2x is a safe margin.
        "tracking" => PhaseSource::Tracking { min_ratio: 1.2 },
        "signature" => {
            // Expected brightness per slot: the power each pattern delivers (a proxy for the mean
            // luminance of a roughly diffuse subject); slot 0 is the tracking frame when present.
            let power = |c: &crate::sim::conditions::Condition| -> f32 {
                c.pattern
                    .iter()
                    .zip(&stage.solid_angles)
                    .map(|(p, o)| p * o)
                    .sum::<f64>() as f32
            };
            let mut b: Vec<f32> = Vec::new();
            if m.tracking_period.is_some() {
                b.push(stage.solid_angles.iter().sum::<f64>() as f32);
            }
            b.extend(cb.set.conditions.iter().map(power));
            let period = demux.period();
            let cond: Vec<f32> = b.clone();
            while b.len() < period {
                // longer tracking periods repeat the cycle after the tracking slot
                let k = (b.len() - 1) % cb.set.conditions.len();
                b.push(cond[1 + k]);
            }
            PhaseSource::Signature {
                brightness: b,
                min_correlation: 0.9,
            }
        }
        _ => PhaseSource::Labels,
    };
    demux.max_reuse_cycles = run.demux.max_reuse_cycles;
    let period = demux.period() as f64;
    let dt = if mode == DemuxMode::Block {
        period / fps
    } else {
        1.0 / fps
    };
    let first_t = m.frames.first().map_or(0.0, |f| f.timestamp);
    let last_t = m.frames.last().map_or(0.0, |f| f.timestamp);
    // A block step's timestamp is the centre of its frames; a sliding step's the centre of the
    // newest cycle. Grid points sit at those centres.
    let t0 = first_t + (period - 1.0) / (2.0 * fps);
    let track = weight_track(&run, &cb, dt, t0, Some(last_t - first_t + dt))?;
    let mut keyed: Vec<(f64, crate::edits::Edit)> = Vec::new();
    if let Some(f) = &run.edit_file {
        let ef = crate::edits::EditFile::load(f)?;
        keyed.extend(ef.edits.into_iter().map(|k| (k.t.unwrap_or(0.0), k.edit)));
    }
    for (i, e) in run.edits.iter().enumerate() {
        let edit = e
            .to_edit()
            .map_err(|m| anyhow::anyhow!("{}: edits[{i}]: {m}", path.display()))?;
        keyed.push((e.t.unwrap_or(0.0), edit));
    }
    for s in &ov.edits {
        keyed.push((
            0.0,
            crate::edits::parse_edit_spec(s).with_context(|| format!("--edit {s}"))?,
        ));
    }
    let lights = cb.set.lights.clone();
    // Check every edit resolves (a light name that does not exist fails before the run starts).
    for (_, e) in &keyed {
        let mut x = vec![1.0; cb.fit_basis.num_weights()];
        let mut en = vec![[1.0; 3]; lights.len()];
        crate::edits::EditSet::new(vec![e.clone()])
            .apply_to_fit(&lights, &mut x, &mut en, cb.fit_basis.sh_order.is_some())
            .with_context(|| format!("{}: edit `{e}`", path.display()))?;
    }
    let processor = Arc::new(RelumeProcessor {
        track,
        conditions: n,
        plan: cb.plan.clone(),
        lights,
        edits: crate::edits::EditTrack::new(keyed),
        width_options: crate::edits::WidthOptions::default(),
        controls: ov.controls.clone().unwrap_or_default(),
    });
    let form = match run.source.form.as_deref() {
        Some("fast") => ReplayForm::Fast,
        Some("exr") => ReplayForm::Exr,
        _ => ReplayForm::Auto,
    };
    let source: Box<dyn Source> = Box::new(
        ReplaySource::new(rec.clone(), form, BufferPool::new(4 * n + 8))
            .realtime(run.source.realtime)
            .strip_labels(run.source.strip_labels),
    );
    let display = Display8 {
        tonemap: match run.output.tone_map.as_deref() {
            Some("reinhard") => ToneMap::Reinhard,
            _ => ToneMap::Clamp,
        },
        exposure: run.output.exposure,
    };
    let sink = open_sink(
        &run.output.sink,
        if mode == DemuxMode::Block {
            fps / period
        } else {
            fps
        },
        display,
        run.output.resume,
    )?;
    let config = RunConfig {
        mode: if run.output.mode == "live" {
            RunMode::Live
        } else {
            RunMode::Offline
        },
        workers: run.output.workers,
        queue_capacity: run.output.queue,
        output_layout: Layout::Planar,
        stop,
    };
    let summary = run_pipeline(source, demux, processor.clone(), sink, config)?;
    let steps_in_track = processor
        .track
        .causal
        .lock()
        .map(|g| g.1.len())
        .unwrap_or(0);
    Ok(RunOutcome {
        summary,
        steps_in_track,
    })
}

fn run_pipeline(
    source: Box<dyn Source>,
    demux: DemuxConfig,
    processor: Arc<RelumeProcessor>,
    sink: Box<dyn relume_pipeline::sink::Sink>,
    config: RunConfig,
) -> Result<RunSummary> {
    match run(source, demux, processor, sink, config) {
        Ok(s) => Ok(s),
        Err(e) => {
            if let Some(s) = e.summary() {
                eprintln!("{}", summary_table(s));
            }
            Err(e.into())
        }
    }
}

/// A readable end-of-run summary.
#[must_use]
pub fn summary_table(s: &RunSummary) -> String {
    let mut o = String::new();
    o.push_str(&format!(
        "frames: input {} = used {} + dropped {} + rejected {}\nsteps: {} time steps, {} written, {} skipped{}\n",
        s.input_frames,
        s.used_frames,
        s.dropped_frames,
        s.rejected_frames,
        s.time_steps,
        s.output_frames,
        s.skipped_steps,
        if s.stopped_early { " (stopped early)" } else { "" }
    ));
    o.push_str(&format!(
        "{}\n",
        serde_json::to_string(&s.metrics).unwrap_or_default()
    ));
    o
}
