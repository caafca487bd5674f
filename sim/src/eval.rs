//! `relume eval`: relight a simulated subject under an EM with three bases at one budget N and
//! compare each with the dense-stage ground truth (paper Fig. 1):
//! - `sh_only`: SH of the largest order with `(order+1)² ≤ N` (N = 20 → order 3, 16 photographs),
//!   coefficients projected from the EM, weight 1;
//! - `local_only`: N Gaussian local lights on the upper hemisphere, energies from the EM, weights
//!   fitted by the core (the paper's fit);
//! - the combination: SH of the largest order with `(order+1)² ≤ N/2` (N = 20 → 9 + 11,
//!   N = 10 → 4 + 6) plus the remaining local lights, factorised and fitted by the core with the
//!   paper's 12-weight fit (`paper`) and with the selected fit (`fitted`, default the joint fit of
//!   [`relume_core::fit_joint`], calibrated on the photographs' Gram matrix);
//! - ceilings (`*_oracle`): for each basis, the least-squares combination of its photographs against
//!   the ground truth (per channel) — what no fit of that basis can beat.
//!
//! Photographs are the simulator's (pattern-weighted sums of the OLAT stack, with the scene's camera
//! effects and, with [`EvalSettings::noise`], a stated camera sensor), relit by the core's kernel
//! ([`relume_core::relight::relight`]) with coefficients from [`relume_core::relight::RelightPlan`]; the ground
//! truth integrates the EM into the stage's LED cells and is noise-free.
//! Errors: relative RMSE (`‖relit − gt‖ / ‖gt‖` over pixels and channels) and PSNR (peak = the
//! ground truth's maximum).

use crate::conditions::{ConditionKind, SetSpec};
use crate::image::{psnr, relative_rmse, Image};
use crate::render::{photograph, OlatStack, SensorNoise};
use crate::scene::Scene;
use crate::stage::Stage;
use crate::SimError;
use nalgebra::{DMatrix, DVector};
use relume_core::envmap::EnvMap;
use relume_core::factor::{Basis, BasisConfig, Factorization, Space};
use relume_core::fit::{fit, NmSettings, Solver};
use relume_core::fit_joint::{plan_inputs, Estimate, FitKind, StageFit};
use relume_core::lights::{default_lights, LocalLight};
use relume_core::method::{
    DEFAULT_OBJECTIVE, DEFAULT_WIDTH_DEG, DEFAULT_WORK_WIDTH, DEFAULT_W_MAX,
};
use relume_core::relight::{
    relight, BasisPhotos, Condition as PlanCondition, PhotoData, RelightPlan,
};
use relume_core::sh::{largest_order_within, StagePattern};
use serde::Serialize;

/// Settings of an evaluation.
#[derive(Clone, Debug)]
pub struct EvalSettings {
    /// Total number of photographs N (excluding the uniform frame, which is `Y_00`'s photograph).
    pub budget: usize,
    /// SH order of the combination (default: largest with `(order+1)² ≤ N/2`).
    pub sh_order: Option<usize>,
    /// Width of the local lights, degrees.
    pub width_deg: f64,
    /// Working EM width for factorisation and fitting.
    pub work_width: usize,
    /// Objective space of the paper's fit.
    pub objective: Space,
    /// The fit of the `fitted` row.
    pub fit: FitKind,
    /// A camera sensor on every photograph (`None`: noise-free photographs).
    pub noise: Option<SensorNoise>,
    /// Project SH at the EM's source resolution (else at the working resolution).
    pub sh_at_source: bool,
    /// How the joint fit estimates its linear term.
    pub estimate: Estimate,
    /// Integrate the EM into LED cells at its source resolution for the joint fit (else at the
    /// working resolution, where a 64 × 32 grid gives each of 253 cells about 8 pixels).
    pub cells_at_source: bool,
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self {
            budget: 20,
            sh_order: None,
            width_deg: DEFAULT_WIDTH_DEG,
            work_width: DEFAULT_WORK_WIDTH,
            objective: DEFAULT_OBJECTIVE,
            fit: FitKind::default(),
            noise: None,
            sh_at_source: true,
            estimate: Estimate::default(),
            cells_at_source: true,
        }
    }
}

/// Error figures of one relighting.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    /// Relative RMSE against the ground truth.
    pub rmse: f64,
    /// PSNR in dB against the ground truth.
    pub psnr: f64,
    /// SH order used (none for local-only).
    pub sh_order: Option<usize>,
    /// Number of local lights.
    pub local_lights: usize,
    /// Fitted weights (paper fit: SH weight first when there is SH; other fits: empty).
    pub weights: Vec<f64>,
}

/// The relightings.
#[derive(Clone, Debug, Serialize)]
pub struct Relit {
    /// SH only, projected.
    pub sh_only: Score,
    /// Local lights only, the paper's fit.
    pub local_only: Score,
    /// The combination with the selected fit ([`EvalSettings::fit`]).
    pub fitted: Score,
    /// The combination with the paper's 12-weight fit.
    pub paper: Score,
    /// The combination with the joint fit.
    pub joint: Score,
    /// Ceiling of the combination's photographs (least squares against the ground truth).
    pub oracle: Score,
    /// Ceiling of SH-only's photographs.
    pub sh_only_oracle: Score,
    /// Ceiling of local-only's photographs.
    pub local_only_oracle: Score,
    /// N local lights between the horizon and 45° elevation
    /// ([`relume_core::lights::horizon_band_layout`]), the paper's fit.
    pub local_band: Score,
    /// Ceiling of those photographs.
    pub local_band_oracle: Score,
    /// All N photographs on SH: the first N functions ([`sh_first_n`]; at N = 20 order 3 plus
    /// four band-4 functions), projected.
    pub sh_first_n: Score,
    /// The same photographs with the joint fit.
    pub sh_first_n_joint: Score,
    /// Ceiling of those photographs.
    pub sh_first_n_oracle: Score,
}

/// What `relume eval --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Scene name.
    pub scene: String,
    /// Stage name and LED count.
    pub stage: String,
    /// LEDs of the ground truth.
    pub leds: usize,
    /// Budget N.
    pub budget: usize,
    /// The fit of the `fitted` row.
    pub fit: &'static str,
    /// The camera sensor, if any.
    pub noise: Option<SensorNoise>,
    /// The errors.
    pub relit: Relit,
}

/// The relit images and the ground truth, in the PNG's order.
pub struct EvalImages {
    /// SH only.
    pub sh_only: Image,
    /// Local only.
    pub local_only: Image,
    /// The paper's fit.
    pub paper: Image,
    /// The selected fit.
    pub fitted: Image,
    /// The combination's ceiling.
    pub oracle: Image,
    /// Ground truth.
    pub ground_truth: Image,
}

impl EvalImages {
    /// The panels in the PNG's order with their labels.
    #[must_use]
    pub fn panels(&self) -> [(&'static str, &Image); 6] {
        [
            ("SH ONLY", &self.sh_only),
            ("LOCAL ONLY", &self.local_only),
            ("PAPER FIT", &self.paper),
            ("DEFAULT FIT", &self.fitted),
            ("CEILING", &self.oracle),
            ("GROUND TRUTH", &self.ground_truth),
        ]
    }
}

/// A basis photographed on the stage: its factorisation basis, photographs and relight plan.
pub struct Captured {
    /// The factorisation basis at the working resolution.
    pub basis: Basis,
    /// The photographs (with the camera's effects and the sensor, if any).
    pub photos: Vec<Image>,
    /// The photographs' relight plan.
    pub plan: RelightPlan,
    /// Each photograph's LED powers (pattern × cell solid angle).
    pub powers: Vec<Vec<f64>>,
}

impl Captured {
    /// Photographs `(sh_order, lights)` on the stage. `gain` and `key0`: the sensor's exposure and
    /// the first noise stream.
    #[must_use]
    pub fn new(
        scene: &Scene,
        stage: &Stage,
        olat: &OlatStack,
        (w, h): (usize, usize),
        (sh_order, lights): (Option<usize>, &[LocalLight]),
        sensor: Option<(&SensorNoise, f64, u64)>,
    ) -> Self {
        let basis = Basis::new(
            BasisConfig {
                sh_order,
                lights: lights.to_vec(),
            },
            w,
            h,
        );
        let spec = SetSpec {
            name: "eval".into(),
            sh_order,
            lights: lights.to_vec(),
            uniform: false,
            olat: false,
        };
        let set = spec.build(stage);
        let mut conditions = Vec::new();
        let mut sh_patterns: Vec<StagePattern> = Vec::new();
        let mut light_power = Vec::new();
        let mut photos = Vec::new();
        let mut powers = Vec::new();
        let mut li = 0;
        for (k, c) in set.conditions.iter().enumerate() {
            match c.kind {
                ConditionKind::Sh {
                    index,
                    scale,
                    offset,
                    ..
                } => {
                    conditions.push(PlanCondition::Sh(index));
                    sh_patterns.push(StagePattern { scale, offset });
                }
                ConditionKind::Local { .. } => {
                    conditions.push(PlanCondition::Local(li));
                    light_power.push(
                        c.pattern
                            .iter()
                            .zip(&stage.solid_angles)
                            .map(|(p, o)| p * o)
                            .sum(),
                    );
                    li += 1;
                }
                _ => continue,
            }
            let lp = c.led_powers(stage);
            powers.push(lp.iter().map(|v| f64::from(v[0])).collect());
            let mut img = photograph(scene, &olat.weighted(&lp), k as u64);
            if let Some((s, gain, key0)) = sensor {
                img = s.apply(&img, gain, key0 + k as u64);
            }
            photos.push(img);
        }
        Self {
            basis,
            photos,
            plan: RelightPlan {
                conditions,
                sh_patterns,
                light_power,
            },
            powers,
        }
    }

    fn has_sh(&self) -> bool {
        self.basis.config.sh_order.is_some()
    }

    /// Keeps the SH photographs whose index is in `keep` (and every local light's). The plan's SH
    /// patterns stay indexed by SH index, so the relight plan maps projected coefficients of the
    /// basis's full order onto the photographs kept.
    #[must_use]
    pub fn keep_sh(self, keep: &[usize]) -> Self {
        let Self {
            basis,
            photos,
            plan,
            powers,
        } = self;
        let mask: Vec<bool> = plan
            .conditions
            .iter()
            .map(|c| match c {
                PlanCondition::Sh(k) => keep.contains(k),
                _ => true,
            })
            .collect();
        let conditions = pick(plan.conditions, &mask);
        Self {
            basis,
            photos: pick(photos, &mask),
            plan: RelightPlan { conditions, ..plan },
            powers: pick(powers, &mask),
        }
    }

    /// The relit image for photograph coefficients `coefs`.
    ///
    /// # Errors
    /// A relight-kernel error.
    pub fn relight(&self, coefs: &[[f32; 3]]) -> Result<Image, SimError> {
        let (w, h) = (self.photos[0].width, self.photos[0].height);
        let bp = BasisPhotos {
            width: w,
            height: h,
            photos: self
                .photos
                .iter()
                .map(|i| PhotoData::F32(i.data.iter().flatten().copied().collect()))
                .collect(),
        };
        let mut out = vec![0.0f32; w * h * 3];
        relight(&bp, coefs, &mut out)
            .map_err(|e| SimError::Other(format!("eval: relight: {e}")))?;
        let data = out.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        Ok(Image {
            width: w,
            height: h,
            data,
        })
    }

    /// Per channel, the photographs' Gram matrix `⟨photo_j, photo_k⟩`.
    #[must_use]
    pub fn photo_gram(&self) -> [DMatrix<f64>; 3] {
        let n = self.photos.len();
        let mut g = [
            DMatrix::zeros(n, n),
            DMatrix::zeros(n, n),
            DMatrix::zeros(n, n),
        ];
        for j in 0..n {
            for k in j..n {
                let mut s = [0.0f64; 3];
                for (a, b) in self.photos[j].data.iter().zip(&self.photos[k].data) {
                    for c in 0..3 {
                        s[c] += f64::from(a[c]) * f64::from(b[c]);
                    }
                }
                for c in 0..3 {
                    g[c][(j, k)] = s[c];
                    g[c][(k, j)] = s[c];
                }
            }
        }
        g
    }

    /// The ceiling: per channel, the least-squares combination of the photographs against `gt`.
    ///
    /// # Errors
    /// A relight-kernel error.
    pub fn oracle(&self, gram: &[DMatrix<f64>; 3], gt: &Image) -> Result<Image, SimError> {
        let n = self.photos.len();
        let mut coefs = vec![[0.0f32; 3]; n];
        for c in 0..3 {
            let b = DVector::from_fn(n, |j, _| {
                self.photos[j]
                    .data
                    .iter()
                    .zip(&gt.data)
                    .map(|(a, g)| f64::from(a[c]) * f64::from(g[c]))
                    .sum::<f64>()
            });
            let x = solve_sym(&gram[c], &b);
            for j in 0..n {
                coefs[j][c] = x[j] as f32;
            }
        }
        self.relight(&coefs)
    }

    /// The joint fit calibrated on these photographs (`gram`: [`Captured::photo_gram`]).
    #[must_use]
    pub fn stage_fit(
        &self,
        stage: &Stage,
        gram: &[DMatrix<f64>; 3],
        estimate: Estimate,
    ) -> StageFit {
        StageFit::new(&stage.dirs, &self.powers, gram, estimate)
    }

    /// Photograph coefficients of the fit `kind` for the working-resolution EM `work` (SH as
    /// projected in `f`; `e`: the EM's LED powers), and the paper fit's weights (empty for the
    /// other fits). `joint`: the joint fit (built from the photographs when `None`).
    #[must_use]
    pub fn fit(
        &self,
        kind: FitKind,
        (work, f, e): (&EnvMap, &Factorization, &[[f64; 3]]),
        objective: Space,
        (stage, joint): (&Stage, Option<&StageFit>),
    ) -> (Vec<[f32; 3]>, Vec<f64>) {
        let _ = work;
        let ones = vec![1.0; self.basis.k()];
        let through_plan = |sf: &StageFit| {
            let c = sf.coefficients(e);
            let nc = self
                .basis
                .sh
                .as_ref()
                .map_or(0, relume_core::sh::ShGrid::nc);
            let (sh, en) = plan_inputs(&self.plan, &c, nc, self.basis.profiles.len());
            self.plan.coefficients(&sh, &en, &ones, self.has_sh())
        };
        match kind {
            FitKind::Paper => {
                let x = fit(
                    &self.basis.problem(f, objective),
                    Solver::Exact,
                    DEFAULT_W_MAX,
                    NmSettings::default(),
                )
                .x;
                (
                    self.plan
                        .coefficients(&f.sh, &f.energies, &x, self.has_sh()),
                    x,
                )
            }
            FitKind::Joint => match joint {
                Some(j) => (through_plan(j), vec![]),
                None => {
                    let j = self.stage_fit(stage, &self.photo_gram(), Estimate::default());
                    (through_plan(&j), vec![])
                }
            },
            FitKind::Projected => (
                through_plan(&StageFit::projection(&self.powers, stage.len())),
                vec![],
            ),
        }
    }
}

/// `G⁻¹ b` for a symmetric positive semi-definite `G` (pseudo-inverse when singular).
fn solve_sym(g: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let n = g.nrows();
    let tr = g.trace().abs().max(1e-300) / n.max(1) as f64;
    let m = g + DMatrix::identity(n, n) * (1e-12 * tr);
    match m.clone().cholesky() {
        Some(c) => c.solve(b),
        None => m
            .pseudo_inverse(1e-12 * tr)
            .map_or_else(|_| DVector::zeros(n), |p| p * b),
    }
}

/// The factorisation of `work` against `basis`, with SH projected from `source` when given.
#[must_use]
pub fn factorize(basis: &Basis, work: &EnvMap, source: Option<&EnvMap>) -> Factorization {
    match (source, basis.config.sh_order) {
        (Some(src), Some(order)) => {
            basis.factorize_with_sh(work, relume_core::sh::project(src, order))
        }
        _ => basis.factorize(work),
    }
}

fn score(img: &Image, gt: &Image, c: &Captured, weights: Vec<f64>) -> Score {
    Score {
        rmse: relative_rmse(img, gt),
        psnr: psnr(img, gt),
        sh_order: c.basis.config.sh_order,
        local_lights: c.basis.config.lights.len(),
        weights,
    }
}

/// A basis as `relume eval` photographs it: SH order (none: lights only) and the local lights.
pub type BasisSpec = (Option<usize>, Vec<LocalLight>);

/// The three bases of an evaluation at budget `n`: `[sh_only, local_only, combination]`.
///
/// # Errors
/// A budget of zero or an SH order beyond the budget.
pub fn bases(s: &EvalSettings) -> Result<[BasisSpec; 3], SimError> {
    let n = s.budget;
    let full_order = largest_order_within(n)
        .ok_or_else(|| SimError::Other("eval: --budget must be at least 1".into()))?;
    let comb_order = s
        .sh_order
        .unwrap_or_else(|| largest_order_within((n / 2).max(1)).unwrap_or(0));
    let n_comb = n
        .checked_sub(relume_core::sh::num_coeffs(comb_order))
        .ok_or_else(|| {
            SimError::Other(format!(
                "eval: SH order {comb_order} needs more than the budget of {n} photographs"
            ))
        })?;
    Ok([
        (Some(full_order), vec![]),
        (None, default_lights(n, s.width_deg)),
        (Some(comb_order), default_lights(n_comb, s.width_deg)),
    ])
}

/// The items of `v` whose `mask` entry is set, in order.
fn pick<T>(v: Vec<T>, mask: &[bool]) -> Vec<T> {
    v.into_iter()
        .zip(mask)
        .filter_map(|(x, m)| m.then_some(x))
        .collect()
}

/// The first `n` SH functions in band order, the last, partial band's by increasing `|m|`
/// (`m = 0, −1, +1, −2, +2, …`: its smoothest functions in azimuth first, as EMs vary most with
/// elevation): a full SH basis of the largest order within `n` plus chosen functions of the next
/// band — at N = 20 order 3 and band 4's `m = 0, −1, +1, −2`. Returns the SH
/// indices and the order of the highest band used.
#[must_use]
pub fn sh_first_n(n: usize) -> (Vec<usize>, usize) {
    let full = largest_order_within(n.max(1)).unwrap_or(0);
    let mut idx: Vec<usize> = (0..relume_core::sh::num_coeffs(full)).collect();
    let rest = n.max(1) - idx.len();
    if rest == 0 {
        return (idx, full);
    }
    let l = full + 1;
    let centre = l * l + l;
    for k in 0..rest {
        let m = k.div_ceil(2);
        idx.push(if k % 2 == 1 { centre - m } else { centre + m });
    }
    (idx, l)
}

/// The sensor's exposure for a scene on a stage: the all-on frame (every LED at full power).
#[must_use]
pub fn sensor_gain(scene: &Scene, stage: &Stage, olat: &OlatStack, s: &SensorNoise) -> f64 {
    let all_on: Vec<[f32; 3]> = stage.solid_angles.iter().map(|o| [*o as f32; 3]).collect();
    s.gain(&photograph(scene, &olat.weighted(&all_on), u64::MAX - 1))
}

/// Relights `scene` (already rendered as `olat` on `stage`) under `env` with the three bases, the
/// fits and the ceilings.
///
/// # Errors
/// A budget of zero, or a relight-kernel error.
// long-fn: one row per relighting of the report, in order; splitting it scatters the table.
pub fn evaluate(
    scene: &Scene,
    stage: &Stage,
    olat: &OlatStack,
    env: &EnvMap,
    s: &EvalSettings,
) -> Result<(EvalReport, EvalImages), SimError> {
    let [b_sh, b_local, b_comb] = bases(s)?;
    let mut gt_scene = scene.clone();
    gt_scene.effects.noise = false;
    let gt = photograph(
        &gt_scene,
        &crate::render::ground_truth(stage, olat, env),
        u64::MAX,
    );
    let (w, h) = (s.work_width.max(2), (s.work_width / 2).max(1));
    let work = env.downsample(w, h);
    let src = s.sh_at_source.then_some(env);
    let sensor = s.noise.map(|n| (n, sensor_gain(scene, stage, olat, &n)));
    let sensor_for = |key0: u64| sensor.as_ref().map(|(n, g)| (n, *g, key0));
    let cap = |b: &BasisSpec, key0: u64| {
        Captured::new(scene, stage, olat, (w, h), (b.0, &b.1), sensor_for(key0))
    };
    let c_sh = cap(&b_sh, 0);
    let c_local = cap(&b_local, 1000);
    let c_comb = cap(&b_comb, 2000);
    // The EM projected on a capture's SH photographs, weight 1 each (no fit).
    let projected = |c: &Captured, f: &Factorization| {
        c.relight(
            &c.plan
                .coefficients(&f.sh, &f.energies, &vec![1.0; c.basis.k()], true),
        )
    };
    // SH only: projected.
    let f_sh = factorize(&c_sh.basis, &work, src);
    let i_sh = projected(&c_sh, &f_sh)?;
    // Local only: the paper's fit.
    let f_local = factorize(&c_local.basis, &work, src);
    let e_work = if s.cells_at_source {
        relume_core::fit_joint::CellIndex::new(stage, env.width(), env.height()).integrate(env)
    } else {
        relume_core::fit_joint::CellIndex::new(stage, w, h).integrate(&work)
    };
    let e_in = |f| (&work, f, e_work.as_slice());
    let (k_local, x_local) =
        c_local.fit(FitKind::Paper, e_in(&f_local), s.objective, (stage, None));
    let i_local = c_local.relight(&k_local)?;
    // The combination: paper, joint, selected.
    let f_comb = factorize(&c_comb.basis, &work, src);
    let (k_paper, x_paper) = c_comb.fit(FitKind::Paper, e_in(&f_comb), s.objective, (stage, None));
    let i_paper = c_comb.relight(&k_paper)?;
    let g_comb = c_comb.photo_gram();
    let joint = c_comb.stage_fit(stage, &g_comb, s.estimate);
    let (k_joint, _) = c_comb.fit(
        FitKind::Joint,
        e_in(&f_comb),
        s.objective,
        (stage, Some(&joint)),
    );
    let i_joint = c_comb.relight(&k_joint)?;
    let (i_fitted, x_fitted) = match s.fit {
        FitKind::Paper => (i_paper.clone(), x_paper.clone()),
        FitKind::Joint => (i_joint.clone(), vec![]),
        FitKind::Projected => {
            let (k, x) = c_comb.fit(
                FitKind::Projected,
                e_in(&f_comb),
                s.objective,
                (stage, None),
            );
            (c_comb.relight(&k)?, x)
        }
    };
    // All N photographs on SH: projected, the joint fit, and their ceiling.
    let (keep, top) = sh_first_n(s.budget);
    let c_shn = cap(&(Some(top), vec![]), 3000).keep_sh(&keep);
    let f_shn = factorize(&c_shn.basis, &work, src);
    let i_shn = projected(&c_shn, &f_shn)?;
    let g_shn = c_shn.photo_gram();
    let (k_shn, _) = c_shn.fit(
        FitKind::Joint,
        e_in(&f_shn),
        s.objective,
        (stage, Some(&c_shn.stage_fit(stage, &g_shn, s.estimate))),
    );
    let i_shn_joint = c_shn.relight(&k_shn)?;
    let i_shn_oracle = c_shn.oracle(&g_shn, &gt)?;
    // N local lights placed where EMs are usually bright: the paper's fit, and the ceiling.
    let band = relume_core::lights::named_lights(
        relume_core::lights::horizon_band_layout(s.budget),
        s.width_deg,
    );
    let c_band = cap(&(None, band), 4000);
    let f_band = factorize(&c_band.basis, &work, src);
    let (k_band, x_band) = c_band.fit(FitKind::Paper, e_in(&f_band), s.objective, (stage, None));
    let i_band = c_band.relight(&k_band)?;
    let i_band_oracle = c_band.oracle(&c_band.photo_gram(), &gt)?;
    // Ceilings.
    let i_oracle = c_comb.oracle(&g_comb, &gt)?;
    let i_sh_oracle = c_sh.oracle(&c_sh.photo_gram(), &gt)?;
    let i_local_oracle = c_local.oracle(&c_local.photo_gram(), &gt)?;
    let relit = Relit {
        sh_only: score(&i_sh, &gt, &c_sh, vec![1.0]),
        local_only: score(&i_local, &gt, &c_local, x_local),
        fitted: score(&i_fitted, &gt, &c_comb, x_fitted),
        paper: score(&i_paper, &gt, &c_comb, x_paper),
        joint: score(&i_joint, &gt, &c_comb, vec![]),
        oracle: score(&i_oracle, &gt, &c_comb, vec![]),
        sh_only_oracle: score(&i_sh_oracle, &gt, &c_sh, vec![]),
        local_only_oracle: score(&i_local_oracle, &gt, &c_local, vec![]),
        local_band: score(&i_band, &gt, &c_band, x_band),
        local_band_oracle: score(&i_band_oracle, &gt, &c_band, vec![]),
        sh_first_n: score(&i_shn, &gt, &c_shn, vec![1.0]),
        sh_first_n_joint: score(&i_shn_joint, &gt, &c_shn, vec![]),
        sh_first_n_oracle: score(&i_shn_oracle, &gt, &c_shn, vec![]),
    };
    Ok((
        EvalReport {
            scene: scene.name.clone(),
            stage: stage.name.clone(),
            leds: stage.len(),
            budget: s.budget,
            fit: s.fit.name(),
            noise: s.noise,
            relit,
        },
        EvalImages {
            sh_only: i_sh,
            local_only: i_local,
            paper: i_paper,
            fitted: i_fitted,
            oracle: i_oracle,
            ground_truth: gt,
        },
    ))
}
