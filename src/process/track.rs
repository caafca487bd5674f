//! The weight track: the fit of every time step, on a fixed time grid, in time order.
//!
//! The fit is defined on the EM alone, so it is computed on a grid (one point per time step)
//! whatever order the relight workers finish in. **Owner of the fit:** the track itself. Causal
//! runs extend the chain under the track's mutex, on whichever worker first asks for a grid point
//! past its end, always in time order, so the causal filter stays causal and the output does not
//! depend on worker scheduling; the whole-sequence smoother solves the grid before the run. A causal
//! chain keeps only its newest [`KEEP_POINTS`] points, so memory stays bounded on a run of any length.
//!
//! With `[fit] method = "joint"` (the default) a grid point is a fixed linear map of the EM's LED
//! powers at that time (no state, nothing to regularise): the map is calibrated once, before the
//! run, on the recording's photographs (`basis::calibration_photographs`) or a studio capture's
//! first locked cycle (`capture::first_cycle`), or on a camera's first step.

use super::basis::CaptureBasis;
use super::config::{FitMethod, RunFile, Temporal};
use crate::envmap::{io as emio, EnvMap};
use crate::factor::{Basis, Factorization, Space};
use crate::rotation::{euler_deg, to_mat3, EmSequence, RotatingEm, RotationTrack};
use crate::temporal::{smooth_sequence, CausalFit, SmootherSettings};
use anyhow::{bail, Context, Result};
use nalgebra::UnitQuaternion;
use std::collections::VecDeque;
use std::path::Path;
use std::sync::Mutex;

/// Grid points a causal chain keeps. Workers ask for steps at most `queue + workers` steps behind
/// the newest (the run's dispatch window, at most 4096 + 256), so this never discards a point a
/// worker still needs.
pub const KEEP_POINTS: usize = 8192;

/// Time steps the whole-sequence smoother solves at once (about an hour at 1000 fps in block steps
/// of 21 frames, ~170 000; each point holds a small normal matrix and a factorisation).
pub const MAX_SMOOTHER_POINTS: usize = 1 << 20;

/// The causal chain: the filter's state and its newest points (`first` is the grid index of
/// `points[0]`).
struct Chain {
    fit: CausalFit,
    points: VecDeque<TrackPoint>,
    first: usize,
}

impl Chain {
    fn len(&self) -> usize {
        self.first + self.points.len()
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
    causal: Mutex<Chain>,
    precomputed: Option<Vec<TrackPoint>>,
    /// `[fit] method = "joint"`: the joint fit, instead of the causal chain or the smoother.
    joint: Option<JointTrack>,
}

/// The joint fit of a run (`[fit] method = "joint"`): the capture's patterns on the
/// stage's LEDs, the LED cells at the working resolution (the EM is rotated per step there), and
/// the response model, calibrated once on the capture's own photographs.
struct JointTrack {
    /// Condition indices of the photographs in the weighted sum (SH and local lights).
    used: Vec<usize>,
    /// Their LED powers (pattern × cell solid angle).
    powers: Vec<Vec<f64>>,
    dirs: Vec<glam::DVec3>,
    plan: crate::relight::RelightPlan,
    nc: usize,
    n_lights: usize,
    cells: crate::fit_joint::CellIndex,
    fit: std::sync::OnceLock<crate::fit_joint::StageFit>,
}

impl JointTrack {
    /// The calibrated fit, or (first call wins) the uncalibrated prior
    /// ([`crate::fit_joint::StageFit::prior_only`]) when nothing calibrated it.
    fn fit_or_prior(&self) -> &crate::fit_joint::StageFit {
        self.fit.get_or_init(|| {
            tracing::warn!("joint fit: no photograph of each condition to calibrate on; using the uncalibrated prior");
            crate::fit_joint::StageFit::prior_only(&self.dirs, &self.powers)
        })
    }

    fn new(cb: &CaptureBasis, basis: &Basis) -> Self {
        use crate::stage::ConditionKind;
        let mut used = Vec::new();
        let mut powers = Vec::new();
        for (j, c) in cb.set.conditions.iter().enumerate() {
            if matches!(
                c.kind,
                ConditionKind::Sh { .. } | ConditionKind::Local { .. }
            ) {
                used.push(j);
                powers.push(
                    c.led_powers(&cb.stage)
                        .iter()
                        .map(|v| f64::from(v[0]))
                        .collect(),
                );
            }
        }
        Self {
            used,
            powers,
            dirs: cb.stage.dirs.clone(),
            plan: cb.plan.clone(),
            nc: cb.set.sh_order.map_or(0, crate::sh::num_coeffs),
            n_lights: cb.plan.light_power.len(),
            cells: crate::fit_joint::CellIndex::new(&cb.stage, basis.width, basis.height),
            fit: std::sync::OnceLock::new(),
        }
    }
}

impl WeightTrack {
    /// The EM in force at `t` and its rotation `R(t)` = live yaw override · the run's fixed yaw ·
    /// the run's motion at `t`, with the EM's index in a sequence.
    fn em_at(&self, t: f64, yaw: Option<f64>) -> (&RotatingEm, UnitQuaternion<f64>, usize) {
        let extra =
            yaw.map_or_else(UnitQuaternion::identity, |y| euler_deg(y, 0.0, 0.0)) * self.yaw;
        match &self.em {
            EmTrack::Rotating { em, track } => (em, extra * track.at(t), 0),
            EmTrack::Sequence { maps, seq, track } => {
                let i = seq.index_at(t);
                (&maps[i], extra * track.at(t), i)
            }
        }
    }

    fn factorize_at(
        &self,
        t: f64,
        yaw: Option<f64>,
    ) -> (Factorization, UnitQuaternion<f64>, usize) {
        let (em, q, i) = self.em_at(t, yaw);
        (em.factorize(&self.basis, &to_mat3(&q)), q, i)
    }

    fn point(
        &self,
        t: f64,
        x: Vec<f64>,
        f: &Factorization,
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
        // Grid index of `t`, capped so that index arithmetic cannot overflow on absurd times.
        let k = (((t - self.t0) / self.dt).round().max(0.0) as usize).min(1 << 48);
        if let Some(p) = &self.precomputed {
            return p[k.min(p.len() - 1)].clone();
        }
        if let Some(j) = &self.joint {
            return self.joint_point(j, self.t0 + k as f64 * self.dt, yaw);
        }
        let mut g = self.causal.lock().unwrap_or_else(|e| e.into_inner());
        if k > g.len() + KEEP_POINTS {
            // A jump far past the chain (a gap of hours in the stream's timestamps, or a broken
            // manifest): the chain restarts at `k` from the filter's last state, instead of
            // fitting every grid point in between (that was an unbounded loop).
            tracing::warn!(
                from = g.len(),
                to = k,
                "weight track: time jump, causal chain restarted"
            );
            g.points.clear();
            g.first = k;
        }
        while g.len() <= k {
            let tk = self.t0 + g.len() as f64 * self.dt;
            let (f, q, i) = self.factorize_at(tk, yaw);
            let qd = self.basis.problem(&f, self.space).normal();
            let x = g.fit.step(&qd).x;
            let p = self.point(tk, x, &f, q, i);
            g.points.push_back(p);
            if g.points.len() > KEEP_POINTS {
                g.points.pop_front();
                g.first += 1;
            }
        }
        // A step older than the kept window cannot be asked for (see KEEP_POINTS); the oldest
        // kept point is the nearest in time if it ever is.
        debug_assert!(k >= g.first, "grid point {k} older than the kept window");
        g.points[k.saturating_sub(g.first)].clone()
    }

    /// The joint fit's point at grid time `t`: the EM rotated to `t` at the working resolution,
    /// integrated into the LED cells, mapped to photograph coefficients, and expressed as SH
    /// coefficients and light energies with every weight 1 (so edits act on each light).
    fn joint_point(&self, j: &JointTrack, t: f64, yaw: Option<f64>) -> TrackPoint {
        let (em, q, i) = self.em_at(t, yaw);
        let work = em.resample(&self.basis, &to_mat3(&q));
        // Calibrated before the run from a recording, or on a camera's first step; a track asked
        // for a point before either (a plan of an unlabelled stream) uses the prior alone, for
        // the whole run, so that every point of a run comes from the same map.
        let fit = j.fit_or_prior();
        let c = fit.coefficients(&j.cells.integrate(&work));
        let mut coefs = vec![[0.0f64; 3]; j.plan.conditions.len()];
        for (&k, v) in j.used.iter().zip(c) {
            coefs[k] = v;
        }
        let (sh, energies) = crate::fit_joint::plan_inputs(&j.plan, &coefs, j.nc, j.n_lights);
        let c = q.quaternion().coords;
        TrackPoint {
            t,
            weights: vec![1.0; usize::from(j.nc > 0) + j.n_lights],
            sh,
            energies,
            rotation: [c.w, c.x, c.y, c.z],
            em_index: i,
        }
    }

    /// Whether the track still needs [`WeightTrack::calibrate`] (a joint fit not yet calibrated).
    #[must_use]
    pub fn needs_calibration(&self) -> bool {
        self.precomputed.is_none() && self.joint.as_ref().is_some_and(|j| j.fit.get().is_none())
    }

    /// Calibrates the joint fit on one photograph of each condition (planar f16, in the capture's
    /// condition order); the first call wins. Does nothing for the paper's fit.
    ///
    /// # Errors
    /// Not one photograph per condition, or a photograph of the wrong size.
    pub fn calibrate(&self, photos: &[&[half::f16]], plane: usize) -> Result<()> {
        let Some(j) = &self.joint else {
            return Ok(());
        };
        if photos.len() != j.plan.conditions.len() {
            bail!(
                "joint fit: {} photographs to calibrate on, expected one per condition ({})",
                photos.len(),
                j.plan.conditions.len()
            );
        }
        if let Some(p) = photos.iter().find(|p| p.len() != 3 * plane) {
            bail!(
                "joint fit: a photograph of {} samples, expected {}",
                p.len(),
                3 * plane
            );
        }
        j.fit.get_or_init(|| {
            let used: Vec<&[half::f16]> = j.used.iter().map(|&k| photos[k]).collect();
            let gram = crate::fit_joint::planar_gram(&used, plane);
            crate::fit_joint::StageFit::new(&j.dirs, &j.powers, &gram, Default::default())
        });
        Ok(())
    }

    /// Grid points computed so far (the causal chain's length, or the precomputed grid's).
    #[must_use]
    pub fn computed(&self) -> usize {
        match &self.precomputed {
            Some(p) => p.len(),
            None => self.causal.lock().map_or(0, |g| g.len()),
        }
    }

    /// The fit's basis (SH order and lights).
    #[must_use]
    pub fn basis(&self) -> &Basis {
        &self.basis
    }
}

/// Builds the weight track of a run: `dt` is the grid spacing, `t0` the first grid point,
/// `duration` the source's length when known (a recording).
///
/// # Errors
/// Loading EM files, bad rotation keys, the smoother without a known length.
pub fn weight_track(
    run: &RunFile,
    cb: &CaptureBasis,
    dt: f64,
    t0: f64,
    duration: Option<f64>,
) -> Result<WeightTrack> {
    let (mut wt, lambda) = unfitted(run, cb, dt, t0)?;
    if run.fit.temporal == Temporal::Smoother {
        let dur = duration
            .context("fit.temporal = smoother needs a source of known length (a recording)")?;
        // The smoother holds every grid point of the sequence at once (the length came
        // from manifest timestamps unchecked, so a huge span asked for an unbounded allocation).
        let n = dur / dt + 1.0;
        if !(n.is_finite() && n <= MAX_SMOOTHER_POINTS as f64) {
            bail!(
                "fit.temporal = smoother: the recording spans {dur} s, {n:.0} time steps of {dt} s; the smoother solves at most {MAX_SMOOTHER_POINTS} at once (use temporal = \"causal\", or split the capture)"
            );
        }
        if run.fit.method == FitMethod::Paper {
            wt.precomputed = Some(smoothed_grid(&wt, dur, lambda));
        }
    }
    if run.fit.method == FitMethod::Joint {
        // Linear in the EM: nothing to regularise in time (see `FitMethod::Joint`).
        wt.joint = Some(JointTrack::new(cb, &wt.basis));
        if run.source.recording.is_some() {
            // From the recording's first photograph of each condition, so that every run and
            // every chunk of the same capture fits the same way; a camera calibrates on its
            // first step (`RelumeProcessor`).
            if let Some((frames, pixels)) =
                super::basis::calibration_photographs(run, cb.set.conditions.len())?
            {
                let data: Vec<&[half::f16]> = frames.iter().map(|f| f.data()).collect();
                wt.calibrate(&data, pixels)?;
            }
            if let Some(j) = wt.joint.as_ref().filter(|j| j.fit.get().is_none()) {
                tracing::warn!("joint fit: the recording's manifest does not label one lit photograph of each condition");
                j.fit_or_prior();
            }
        } else if run.source.sequence.is_some() || run.source.video.is_some() {
            let (super::config::SourceSpec::Sequence(c) | super::config::SourceSpec::Video(c)) =
                run.source_spec()
            else {
                unreachable!("a sequence or video source")
            };
            // A studio capture: on its first locked cycle, found before the run, so every run
            // calibrates the same way whichever worker reaches a step first.
            match super::capture::first_cycle(run, cb, &c)? {
                Some((frames, pixels)) => {
                    let data: Vec<&[half::f16]> = frames.iter().map(|f| f.data()).collect();
                    wt.calibrate(&data, pixels)?;
                }
                None => {
                    if let Some(j) = wt.joint.as_ref() {
                        tracing::warn!(
                            "joint fit: the first {} schedule periods of the capture form no basis set (the phase lock did not lock); using the uncalibrated prior",
                            super::capture::CALIBRATION_SCAN_PERIODS
                        );
                        j.fit_or_prior();
                    }
                }
            }
        }
    }
    Ok(wt)
}

/// A track whose grid points are given (a plan's, `relume plan`): nothing is fitted, and a step
/// gets exactly the point the plan computed for its time.
///
/// # Errors
/// Loading EM files, bad rotation keys; an empty grid.
pub(crate) fn replay_track(
    run: &RunFile,
    cb: &CaptureBasis,
    dt: f64,
    t0: f64,
    points: Vec<TrackPoint>,
) -> Result<WeightTrack> {
    if points.is_empty() {
        bail!("the plan's weight track has no grid point");
    }
    let (mut wt, _) = unfitted(run, cb, dt, t0)?;
    wt.precomputed = Some(points);
    Ok(wt)
}

impl WeightTrack {
    /// Every grid point a run over a recording of length `duration` can ask for: the smoother's
    /// grid as solved, or the causal chain walked in time order from the first point (as a run
    /// extends it; one spare point past the end).
    #[must_use]
    pub fn grid(&self, duration: f64) -> Vec<TrackPoint> {
        if let Some(p) = &self.precomputed {
            return p.clone();
        }
        let n = ((duration / self.dt).ceil().max(0.0) as usize).saturating_add(2);
        (0..n)
            .map(|k| self.at(self.t0 + k as f64 * self.dt, None))
            .collect()
    }
}

/// The track of a run before any fit: the EM over time, the basis, the causal filter's settings;
/// with the temporal weight λ the run uses.
fn unfitted(run: &RunFile, cb: &CaptureBasis, dt: f64, t0: f64) -> Result<(WeightTrack, f64)> {
    let w = run.fit.work_width;
    let basis = Basis::new(cb.fit_basis.clone(), w, w / 2);
    // The fixed yaw composes with whichever motion the run names (keys, spin or none).
    let yaw = euler_deg(run.env.yaw_deg, 0.0, 0.0);
    let track = if !run.env.rotation.is_empty() {
        RotationTrack::new(&run.env.rotation).context("env.rotation")?
    } else if let Some(s) = run.env.spin_deg_per_s {
        RotationTrack::spin(s)
    } else {
        RotationTrack::fixed(UnitQuaternion::identity())
    };
    let em = load_em_track(run, &basis, track)?;
    let lambda = if run.fit.temporal == Temporal::None {
        0.0
    } else {
        run.fit.lambda
    };
    let wt = WeightTrack {
        dt,
        t0,
        basis,
        space: run.fit.objective,
        w_max: run.fit.w_max,
        em,
        yaw,
        causal: Mutex::new(Chain {
            fit: CausalFit::new(lambda, run.fit.w_max),
            points: VecDeque::new(),
            first: 0,
        }),
        precomputed: None,
        joint: None,
    };
    Ok((wt, lambda))
}

/// Loads the run's EM (or EM sequence) and prepares it for rotated factorisation.
fn load_em_track(run: &RunFile, basis: &Basis, track: RotationTrack) -> Result<EmTrack> {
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
    if run.env.sequence.is_empty() {
        let m = match &run.env.file {
            Some(p) => load(p)?,
            None => crate::method::procedural_em(512),
        };
        return Ok(EmTrack::Rotating {
            em: RotatingEm::new(basis, &m),
            track,
        });
    }
    let mut maps = Vec::new();
    let mut times: Vec<f64> = Vec::new();
    for (i, e) in run.env.sequence.iter().enumerate() {
        if i > 0 && !(e.t > times[i - 1]) {
            bail!(
                "env.sequence[{i}]: t = {} is not after the previous entry's {}",
                e.t,
                times[i - 1]
            );
        }
        let m = load(&e.file)?;
        maps.push(RotatingEm::new(basis, &m));
        times.push(e.t);
    }
    Ok(EmTrack::Sequence {
        maps,
        seq: EmSequence { times },
        track,
    })
}

/// The whole grid of a sequence of length `dur`, solved at once by the temporal smoother.
fn smoothed_grid(wt: &WeightTrack, dur: f64, lambda: f64) -> Vec<TrackPoint> {
    let n = ((dur / wt.dt).ceil() as usize + 1).max(1);
    let mut fs = Vec::with_capacity(n);
    let mut qs = Vec::with_capacity(n);
    for k in 0..n {
        let t = wt.t0 + k as f64 * wt.dt;
        let (f, q, i) = wt.factorize_at(t, None);
        qs.push(wt.basis.problem(&f, wt.space).normal());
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
    fs.into_iter()
        .zip(sm.x)
        .map(|((t, f, q, i), x)| wt.point(t, x, &f, q, i))
        .collect()
}
