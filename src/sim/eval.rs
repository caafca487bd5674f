//! `relume eval`: relight a simulated subject under an EM with the paper's three bases at one budget
//! N and compare each with the dense-stage ground truth (paper Fig. 1):
//! - `sh_only`: SH of the largest order with `(order+1)² ≤ N` (N = 20 → order 3, 16 photographs),
//!   coefficients projected from the EM, weight 1;
//! - `local_only`: N Gaussian local lights on the upper hemisphere, energies from the EM, weights
//!   fitted by the core;
//! - `fitted`: the method: SH of the largest order with `(order+1)² ≤ N/2` (N = 20 → 9 + 11,
//!   N = 10 → 4 + 6) plus the remaining local lights, factorised and fitted by the core
//!   ([`crate::factor::Basis`], [`crate::fit::fit`]).
//!
//! Photographs are the simulator's (pattern-weighted sums of the OLAT stack, with the scene's camera
//! effects), relit by the core's kernel ([`crate::relight::relight`]) with coefficients from
//! [`crate::relight::RelightPlan`]; the ground truth integrates the EM into the stage's LED cells.
//! Errors: relative RMSE (`‖relit − gt‖ / ‖gt‖` over pixels and channels) and PSNR (peak = the
//! ground truth's maximum).

use crate::envmap::EnvMap;
use crate::factor::{Basis, BasisConfig, Space};
use crate::fit::{fit, NmSettings, Solver};
use crate::lights::{default_lights, LocalLight};
use crate::method::{DEFAULT_OBJECTIVE, DEFAULT_WIDTH_DEG, DEFAULT_WORK_WIDTH, DEFAULT_W_MAX};
use crate::relight::{relight, BasisPhotos, Condition as PlanCondition, PhotoData, RelightPlan};
use crate::sh::{largest_order_within, StagePattern};
use crate::sim::conditions::{ConditionKind, SetSpec};
use crate::sim::image::{psnr, relative_rmse, Image};
use crate::sim::render::{photograph, OlatStack};
use crate::sim::scene::Scene;
use crate::sim::stage::Stage;
use crate::sim::SimError;
use serde::Serialize;

/// Settings of an evaluation.
#[derive(Clone, Debug)]
pub struct EvalSettings {
    /// Total number of photographs N (excluding the uniform frame, which is `Y_00`'s photograph).
    pub budget: usize,
    /// SH order of the fitted combination (default: largest with `(order+1)² ≤ N/2`).
    pub sh_order: Option<usize>,
    /// Width of the local lights, degrees.
    pub width_deg: f64,
    /// Working EM width for factorisation and fitting.
    pub work_width: usize,
    /// Objective space of the fit.
    pub objective: Space,
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self {
            budget: 20,
            sh_order: None,
            width_deg: DEFAULT_WIDTH_DEG,
            work_width: DEFAULT_WORK_WIDTH,
            objective: DEFAULT_OBJECTIVE,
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
    /// Fitted weights (SH weight first when there is SH).
    pub weights: Vec<f64>,
}

/// The three relightings.
#[derive(Clone, Debug, Serialize)]
pub struct Relit {
    /// SH only.
    pub sh_only: Score,
    /// Local lights only.
    pub local_only: Score,
    /// SH + local lights, fitted weights.
    pub fitted: Score,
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
    /// The errors.
    pub relit: Relit,
}

/// The relit images and the ground truth, in the PNG's order.
pub struct EvalImages {
    /// SH only.
    pub sh_only: Image,
    /// Local only.
    pub local_only: Image,
    /// Fitted.
    pub fitted: Image,
    /// Ground truth.
    pub ground_truth: Image,
}

struct Method {
    sh_order: Option<usize>,
    lights: Vec<LocalLight>,
    /// Fit the weights (else all ones).
    fitted: bool,
}

/// Relights `scene` (already rendered as `olat` on `stage`) under `env` with the three methods.
///
/// # Errors
/// A budget of zero, or a relight-kernel error.
pub fn evaluate(
    scene: &Scene,
    stage: &Stage,
    olat: &OlatStack,
    env: &EnvMap,
    s: &EvalSettings,
) -> Result<(EvalReport, EvalImages), SimError> {
    let n = s.budget;
    let full_order = largest_order_within(n)
        .ok_or_else(|| SimError::Other("eval: --budget must be at least 1".into()))?;
    let comb_order = s
        .sh_order
        .unwrap_or_else(|| largest_order_within((n / 2).max(1)).unwrap_or(0));
    let n_comb = n
        .checked_sub(crate::sh::num_coeffs(comb_order))
        .ok_or_else(|| {
            SimError::Other(format!(
                "eval: SH order {comb_order} needs more than the budget of {n} photographs"
            ))
        })?;
    let methods = [
        Method {
            sh_order: Some(full_order),
            lights: vec![],
            fitted: false,
        },
        Method {
            sh_order: None,
            lights: default_lights(n, s.width_deg),
            fitted: true,
        },
        Method {
            sh_order: Some(comb_order),
            lights: default_lights(n_comb, s.width_deg),
            fitted: true,
        },
    ];
    let mut gt_scene = scene.clone();
    gt_scene.effects.noise = false;
    let gt = photograph(
        &gt_scene,
        &crate::sim::render::ground_truth(stage, olat, env),
        u64::MAX,
    );
    let work = env.downsample(s.work_width.max(2), (s.work_width / 2).max(1));
    let mut scores = Vec::new();
    let mut images = Vec::new();
    for m in &methods {
        let (img, weights) = relight_with(scene, stage, olat, &work, m, s.objective)?;
        scores.push(Score {
            rmse: relative_rmse(&img, &gt),
            psnr: psnr(&img, &gt),
            sh_order: m.sh_order,
            local_lights: m.lights.len(),
            weights,
        });
        images.push(img);
    }
    let mut it = images.into_iter();
    let imgs = EvalImages {
        sh_only: it.next().expect("3 methods"),
        local_only: it.next().expect("3 methods"),
        fitted: it.next().expect("3 methods"),
        ground_truth: gt,
    };
    let mut sc = scores.into_iter();
    let relit = Relit {
        sh_only: sc.next().expect("3"),
        local_only: sc.next().expect("3"),
        fitted: sc.next().expect("3"),
    };
    Ok((
        EvalReport {
            scene: scene.name.clone(),
            stage: stage.name.clone(),
            leds: stage.len(),
            budget: n,
            relit,
        },
        imgs,
    ))
}

fn relight_with(
    scene: &Scene,
    stage: &Stage,
    olat: &OlatStack,
    work: &EnvMap,
    m: &Method,
    objective: Space,
) -> Result<(Image, Vec<f64>), SimError> {
    let basis = Basis::new(
        BasisConfig {
            sh_order: m.sh_order,
            lights: m.lights.clone(),
        },
        work.width(),
        work.height(),
    );
    let f = basis.factorize(work);
    let x = if m.fitted {
        fit(
            &basis.problem(&f, objective),
            Solver::Exact,
            DEFAULT_W_MAX,
            NmSettings::default(),
        )
        .x
    } else {
        vec![1.0; basis.k()]
    };
    // The photographs of this basis on the stage.
    let spec = SetSpec {
        name: "eval".into(),
        sh_order: m.sh_order,
        lights: m.lights.clone(),
        uniform: false,
        olat: false,
    };
    let set = spec.build(stage);
    let mut conditions = Vec::new();
    let mut sh_patterns: Vec<StagePattern> = Vec::new();
    let mut light_power = Vec::new();
    let mut photos = Vec::new();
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
        let img = photograph(scene, &olat.weighted(&c.led_powers(stage)), k as u64);
        photos.push(PhotoData::F32(img.data.iter().flatten().copied().collect()));
    }
    let plan = RelightPlan {
        conditions,
        sh_patterns,
        light_power,
    };
    let coefs = plan.coefficients(&f.sh, &f.energies, &x, m.sh_order.is_some());
    let bp = BasisPhotos {
        width: olat.width,
        height: olat.height,
        photos,
    };
    let mut out = vec![0.0f32; olat.width * olat.height * 3];
    relight(&bp, &coefs, &mut out).map_err(|e| SimError::Other(format!("eval: relight: {e}")))?;
    let data = out.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    Ok((
        Image {
            width: olat.width,
            height: olat.height,
            data,
        },
        x,
    ))
}
