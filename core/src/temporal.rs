//! Temporally regularised weight fits, so that a relit sequence does not flicker.
//!
//! - Causal (live): at step `t`, minimise `‖A_t x − y_t‖² + λ s_t ‖x − x_{t−1}‖²` in the box.
//! - Whole-sequence smoother (offline): minimise `Σ_t ‖A_t x_t − y_t‖² + λ s Σ_t ‖x_t − x_{t−1}‖²`
//!   jointly, by ADMM with an exact block-tridiagonal (block Thomas) solve per iteration.
//!
//! `λ` is dimensionless: it is scaled by `s = tr(G)/K`, the mean diagonal of the normal matrix
//! (per step for the causal filter, averaged over the sequence for the smoother), so one `λ` means
//! the same trade-off for a dim and a bright EM. `λ = 0` is exactly the independent fits; `λ → ∞`
//! holds the first fit (causal) or gives one constant weight vector (smoother).

use crate::fit::{solve_exact, FitResult, Quadratic};
use nalgebra::{DMatrix, DVector};

fn scale_of(q: &Quadratic) -> f64 {
    let k = q.g.nrows().max(1);
    let s = q.g.trace() / k as f64;
    if s > 0.0 && s.is_finite() {
        s
    } else {
        1.0
    }
}

/// `q` plus `mu ‖x − c‖²`.
fn with_prox(q: &Quadratic, mu: f64, c: &[f64]) -> Quadratic {
    let k = q.g.nrows();
    let mut g = q.g.clone();
    let mut b = q.b.clone();
    let mut yy = q.yy;
    for i in 0..k {
        g[(i, i)] += mu;
        b[i] += mu * c[i];
        yy += mu * c[i] * c[i];
    }
    Quadratic { g, b, yy }
}

/// The causal filter's state.
#[derive(Clone, Debug)]
pub struct CausalFit {
    pub lambda: f64,
    pub w_max: f64,
    prev: Option<Vec<f64>>,
}

impl CausalFit {
    #[must_use]
    pub fn new(lambda: f64, w_max: f64) -> Self {
        Self {
            lambda: lambda.max(0.0),
            w_max,
            prev: None,
        }
    }

    /// Forgets the previous weights (after a cut the user asked to honour).
    pub fn reset(&mut self) {
        self.prev = None;
    }

    /// Fits one step.
    pub fn step(&mut self, q: &Quadratic) -> FitResult {
        let r = match &self.prev {
            Some(p) if self.lambda > 0.0 => {
                let mu = self.lambda * scale_of(q);
                if mu.is_finite() {
                    solve_exact(&with_prox(q, mu, p), 0.0, self.w_max)
                } else {
                    FitResult {
                        x: p.clone(),
                        iterations: 0,
                        evaluations: 0,
                        effective_rank: 0,
                        history: vec![],
                    }
                }
            }
            _ => solve_exact(q, 0.0, self.w_max),
        };
        self.prev = Some(r.x.clone());
        r
    }
}

/// Settings of the whole-sequence smoother.
#[derive(Clone, Copy, Debug)]
pub struct SmootherSettings {
    pub lambda: f64,
    pub w_max: f64,
    pub max_iter: usize,
    /// Stop when primal and dual residuals are below `tol` (relative to the weights' range).
    pub tol: f64,
}

impl Default for SmootherSettings {
    fn default() -> Self {
        Self {
            lambda: 1.0,
            w_max: 4.0,
            max_iter: 5000,
            tol: 1e-7,
        }
    }
}

/// Result of the smoother.
#[derive(Clone, Debug)]
pub struct SmoothResult {
    pub x: Vec<Vec<f64>>,
    pub iterations: usize,
    pub converged: bool,
}

/// Jointly fits all steps (see the module docs). `λ = 0` returns the independent exact fits.
#[must_use]
pub fn smooth_sequence(qs: &[Quadratic], s: SmootherSettings) -> SmoothResult {
    let t_n = qs.len();
    if t_n == 0 {
        return SmoothResult {
            x: vec![],
            iterations: 0,
            converged: true,
        };
    }
    if !(s.lambda > 0.0) || t_n == 1 {
        return SmoothResult {
            x: qs.iter().map(|q| solve_exact(q, 0.0, s.w_max).x).collect(),
            iterations: 0,
            converged: true,
        };
    }
    let k = qs[0].g.nrows();
    let scale = qs.iter().map(scale_of).sum::<f64>() / t_n as f64;
    // Normalise the whole problem by `scale` so ADMM's rho is well-conditioned.
    let lam = s.lambda.min(1e12);
    let gs: Vec<DMatrix<f64>> = qs.iter().map(|q| &q.g / scale).collect();
    let bs: Vec<DVector<f64>> = qs.iter().map(|q| &q.b / scale).collect();
    // x = argmin xᵀHx − 2bᵀx + ρ/2‖x − z + u‖²  ⇔  (2H + ρI) x = 2b + ρ(z − u)
    let rho = 2.0 * (1.0 + lam).sqrt();
    let alpha = 2.0 * lam; // off-diagonal blocks are −alpha I
    let mut dinv: Vec<DMatrix<f64>> = Vec::with_capacity(t_n);
    for t in 0..t_n {
        let nb = if t == 0 || t == t_n - 1 { 1.0 } else { 2.0 };
        let mut d = &gs[t] * 2.0;
        for i in 0..k {
            d[(i, i)] += 2.0 * lam * nb + rho;
        }
        if t > 0 {
            d -= &dinv[t - 1] * (alpha * alpha);
        }
        let inv = d.clone().try_inverse().unwrap_or_else(|| {
            d.pseudo_inverse(1e-14)
                .unwrap_or_else(|_| DMatrix::identity(k, k))
        });
        dinv.push(inv);
    }
    let solve = |rhs: &[DVector<f64>]| -> Vec<DVector<f64>> {
        let mut rp: Vec<DVector<f64>> = Vec::with_capacity(t_n);
        for t in 0..t_n {
            let mut r = rhs[t].clone();
            if t > 0 {
                r += &dinv[t - 1] * &rp[t - 1] * alpha;
            }
            rp.push(r);
        }
        let mut x = vec![DVector::zeros(k); t_n];
        x[t_n - 1] = &dinv[t_n - 1] * &rp[t_n - 1];
        for t in (0..t_n - 1).rev() {
            x[t] = &dinv[t] * (&rp[t] + &x[t + 1] * alpha);
        }
        x
    };
    let clamp = |v: &DVector<f64>| v.map(|a| a.clamp(0.0, s.w_max));
    // Warm start: independent fits.
    let mut z: Vec<DVector<f64>> = qs
        .iter()
        .map(|q| DVector::from_vec(solve_exact(q, 0.0, s.w_max).x))
        .collect();
    let mut u: Vec<DVector<f64>> = vec![DVector::zeros(k); t_n];
    let mut it = 0;
    let mut converged = false;
    let tol = s.tol * s.w_max.max(1.0);
    while it < s.max_iter {
        it += 1;
        let rhs: Vec<DVector<f64>> = (0..t_n)
            .map(|t| &bs[t] * 2.0 + (&z[t] - &u[t]) * rho)
            .collect();
        let x = solve(&rhs);
        let mut rp = 0.0f64;
        let mut rd = 0.0f64;
        for t in 0..t_n {
            let zn = clamp(&(&x[t] + &u[t]));
            rd = rd.max((&zn - &z[t]).amax());
            u[t] += &x[t] - &zn;
            rp = rp.max((&x[t] - &zn).amax());
            z[t] = zn;
        }
        if rp < tol && rd < tol {
            converged = true;
            break;
        }
    }
    SmoothResult {
        x: z.into_iter().map(|v| v.iter().copied().collect()).collect(),
        iterations: it,
        converged,
    }
}

/// The smoother's objective (for tests and reports): `Σ ‖·‖² + λ s Σ ‖Δx‖²`.
#[must_use]
pub fn sequence_objective(qs: &[Quadratic], x: &[Vec<f64>], lambda: f64) -> f64 {
    let scale = qs.iter().map(scale_of).sum::<f64>() / qs.len().max(1) as f64;
    let mut v: f64 = qs.iter().zip(x).map(|(q, xi)| q.value(xi)).sum();
    for t in 1..x.len() {
        v += lambda
            * scale
            * x[t]
                .iter()
                .zip(&x[t - 1])
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>();
    }
    v
}

/// Mean frame-to-frame change of the weights: `mean_t ‖x_t − x_{t−1}‖₂`.
#[must_use]
pub fn weight_flicker(x: &[Vec<f64>]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let s: f64 = x
        .windows(2)
        .map(|w| {
            w[1].iter()
                .zip(&w[0])
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    s / (x.len() - 1) as f64
}
