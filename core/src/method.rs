//! The paper's method end to end on one EM: factorise, fit, and compare with the SH-only,
//! local-only and unoptimised alternatives in the three error spaces — what `relume fit` prints.

use crate::envmap::EnvMap;
use crate::factor::{Basis, BasisConfig, Factorization, Space};
use crate::fit::{fit, FitResult, NmSettings, Solver};
use crate::lights::{default_lights, LocalLight};
use crate::sh::{largest_order_within, num_coeffs};
use serde::Serialize;
use std::time::Instant;

/// Default working resolution for fitting (width; height is half).
pub const DEFAULT_WORK_WIDTH: usize = 64;
/// The widest working resolution: the prefilter matrices grow with the working pixels (at 1024,
/// 2.7 GB and about 30 s for one `relume fit` on a 2-core machine; at 4096 they would need 43 GB).
pub const MAX_WORK_WIDTH: usize = 1024;
/// Default angular width of the local lights, degrees.
pub const DEFAULT_WIDTH_DEG: f64 = 12.0;
/// Default upper bound of the weights.
pub const DEFAULT_W_MAX: f64 = 4.0;
/// Default objective space, chosen by relit-image error: over the four built-in scenes under the five
/// shared EMs (N = 20, 9 + 11, exact solver, 253-LED ground truth), the fitted combination's relative
/// RMSE has a geometric mean of 0.312 with the `diffuse` objective, 0.369 with `glossy` and 0.380
/// with `em` (glossy wins narrowly on the near-mirror helmet and the head, diffuse wins clearly on
/// the diffuse sphere and the plant). The sweep is in the README's accuracy section.
pub const DEFAULT_OBJECTIVE: Space = Space::Diffuse;

/// Settings of a fit.
#[derive(Clone, Debug)]
pub struct FitSettings {
    pub sh_order: usize,
    pub n_lights: usize,
    pub width_deg: f64,
    /// Explicit lights (overrides `n_lights`/`width_deg` when set).
    pub lights: Option<Vec<LocalLight>>,
    pub solver: Solver,
    pub objective: Space,
    pub w_max: f64,
    pub nm: NmSettings,
    pub work_width: usize,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            sh_order: 2,
            n_lights: 11,
            width_deg: DEFAULT_WIDTH_DEG,
            lights: None,
            solver: Solver::Exact,
            objective: DEFAULT_OBJECTIVE,
            w_max: DEFAULT_W_MAX,
            nm: NmSettings::default(),
            work_width: DEFAULT_WORK_WIDTH,
        }
    }
}

impl FitSettings {
    #[must_use]
    pub fn budget(&self) -> usize {
        num_coeffs(self.sh_order) + self.lights.as_ref().map_or(self.n_lights, Vec::len)
    }

    #[must_use]
    pub fn basis_config(&self) -> BasisConfig {
        BasisConfig {
            sh_order: Some(self.sh_order),
            lights: self
                .lights
                .clone()
                .unwrap_or_else(|| default_lights(self.n_lights, self.width_deg)),
        }
    }
}

/// Relative errors of one method in the three spaces.
#[derive(Clone, Copy, Debug, Serialize, Default)]
pub struct Errors {
    pub em: f64,
    pub diffuse: f64,
    pub glossy: f64,
}

/// Errors of the four methods.
#[derive(Clone, Debug, Serialize)]
pub struct MethodErrors {
    pub sh_only: Errors,
    pub local_only: Errors,
    pub unoptimized: Errors,
    pub fitted: Errors,
}

/// A light in the output.
#[derive(Clone, Debug, Serialize)]
pub struct LightOut {
    pub name: String,
    pub dir: [f64; 3],
    pub width_deg: f64,
    pub energy: [f64; 3],
}

/// Timings in milliseconds.
#[derive(Clone, Debug, Serialize, Default)]
pub struct TimeMs {
    pub downsample: f64,
    pub project: f64,
    pub residual: f64,
    pub fit: f64,
    /// Building the EM-independent basis (cached across EMs and time steps).
    pub basis: f64,
}

/// What `relume fit --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct FitReport {
    pub budget: usize,
    pub sh_order: usize,
    pub objective: &'static str,
    pub solver: &'static str,
    pub working_resolution: [usize; 2],
    pub weights: Vec<f64>,
    pub lights: Vec<LightOut>,
    pub sh: Vec<[f64; 3]>,
    pub rms: MethodErrors,
    /// Relative residual of the objective at the fitted weights.
    pub objective_value: f64,
    /// The same for the exact optimum (equal to `objective_value` for the exact solver).
    pub objective_optimum: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub effective_rank: usize,
    pub time_ms: TimeMs,
}

fn errors(basis: &Basis, f: &Factorization, x: &[f64]) -> Errors {
    Errors {
        em: basis.problem(f, Space::Em).relative_error(x),
        diffuse: basis.problem(f, Space::Diffuse).relative_error(x),
        glossy: basis.problem(f, Space::Glossy).relative_error(x),
    }
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// A prepared fitter: the basis of the method and of its two comparisons at the working resolution.
pub struct Fitter {
    pub settings: FitSettings,
    pub basis: Basis,
    pub basis_ms: f64,
    sh_only: Basis,
    local_only: Basis,
}

impl Fitter {
    /// Precomputes the three bases.
    ///
    /// # Panics
    /// If the budget is zero.
    #[must_use]
    pub fn new(settings: FitSettings) -> Self {
        let t = Instant::now();
        let w = settings.work_width.max(2);
        let h = (w / 2).max(1);
        let basis = Basis::new(settings.basis_config(), w, h);
        let n = settings.budget();
        let sh_order = largest_order_within(n).expect("budget > 0");
        let sh_only = Basis::new(
            BasisConfig {
                sh_order: Some(sh_order),
                lights: vec![],
            },
            w,
            h,
        );
        let local_only = Basis::new(
            BasisConfig {
                sh_order: None,
                lights: default_lights(n, settings.width_deg),
            },
            w,
            h,
        );
        Self {
            settings,
            basis,
            basis_ms: ms(t.elapsed()),
            sh_only,
            local_only,
        }
    }

    /// Factorises and fits only the method itself (the hot path of a time step).
    #[must_use]
    pub fn fit_only(&self, em: &EnvMap) -> (Factorization, FitResult) {
        let f = self.basis.factorize(em);
        let p = self.basis.problem(&f, self.settings.objective);
        let r = fit(
            &p,
            self.settings.solver,
            self.settings.w_max,
            self.settings.nm,
        );
        (f, r)
    }

    /// The full report for one EM.
    #[must_use]
    pub fn report(&self, em: &EnvMap) -> FitReport {
        let s = &self.settings;
        let f = self.basis.factorize(em);
        let t = Instant::now();
        let p = self.basis.problem(&f, s.objective);
        let r = fit(&p, s.solver, s.w_max, s.nm);
        let t_fit = t.elapsed();
        let opt = if s.solver == Solver::Exact {
            r.x.clone()
        } else {
            fit(&p, Solver::Exact, s.w_max, s.nm).x
        };
        let k = self.basis.k();
        let fitted = errors(&self.basis, &f, &r.x);
        let unoptimized = errors(&self.basis, &f, &vec![1.0; k]);
        let fs = self.sh_only.factorize(em);
        let sh_only = errors(&self.sh_only, &fs, &[1.0]);
        let fl = self.local_only.factorize(em);
        let pl = self.local_only.problem(&fl, s.objective);
        let rl = fit(&pl, s.solver, s.w_max, s.nm);
        let local_only = errors(&self.local_only, &fl, &rl.x);
        let lights = self
            .basis
            .config
            .lights
            .iter()
            .zip(&f.energies)
            .enumerate()
            .map(|(i, (l, e))| LightOut {
                name: l.name.clone().unwrap_or_else(|| format!("L{i}")),
                dir: l.dir.to_array(),
                width_deg: l.width_deg(),
                energy: *e,
            })
            .collect();
        FitReport {
            budget: s.budget(),
            sh_order: s.sh_order,
            objective: s.objective.name(),
            solver: s.solver.name(),
            working_resolution: [self.basis.width, self.basis.height],
            weights: r.x.clone(),
            lights,
            sh: f.sh.clone(),
            rms: MethodErrors {
                sh_only,
                local_only,
                unoptimized,
                fitted,
            },
            objective_value: p.relative_error(&r.x),
            objective_optimum: p.relative_error(&opt),
            iterations: r.iterations,
            evaluations: r.evaluations,
            effective_rank: r.effective_rank,
            time_ms: TimeMs {
                downsample: ms(f.timings.downsample),
                project: ms(f.timings.project),
                residual: ms(f.timings.residual),
                fit: ms(t_fit),
                basis: self.basis_ms,
            },
        }
    }
}

/// The built-in procedural EM: a sky gradient, a small hot sun and a window-like area light, on a
/// darker ground. Deterministic; `w`×`w/2`.
#[must_use]
pub fn procedural_em(w: usize) -> EnvMap {
    EnvMap::from_fn(w, (w / 2).max(1), procedural_radiance)
}

/// The radiance of the built-in procedural EM in direction `d` (see [`procedural_em`]).
#[must_use]
pub(crate) fn procedural_radiance(d: glam::DVec3) -> [f32; 3] {
    let sun = glam::DVec3::new(0.45, 0.6, -0.66).normalize();
    let window_c = glam::DVec3::new(-0.85, 0.35, 0.2).normalize();
    {
        let mut c = if d.y >= 0.0 {
            let t = d.y as f32;
            [0.55 + 0.25 * (1.0 - t), 0.7 + 0.15 * (1.0 - t), 1.0]
        } else {
            [0.18, 0.15, 0.12]
        };
        // Sun: ~0.8 degrees radius, very bright, warm.
        let cs = d.dot(sun);
        if cs > (0.8f64).to_radians().cos() {
            c = [12000.0, 10500.0, 8500.0];
        } else if cs > 0.99 {
            // a soft aureole
            let k = ((cs - 0.99) / 0.01) as f32;
            c = [c[0] + 40.0 * k, c[1] + 36.0 * k, c[2] + 30.0 * k];
        }
        // Window: a rectangle around window_c, ~25 x 35 degrees.
        let up = glam::DVec3::Y;
        let right = window_c.cross(up).normalize();
        let up2 = right.cross(window_c);
        let dc = d.dot(window_c);
        if dc > 0.0 {
            let u = d.dot(right) / dc;
            let v = d.dot(up2) / dc;
            if u.abs() < 0.22 && v.abs() < 0.32 {
                c = [25.0, 24.0, 22.0];
            }
        }
        c
    }
}
