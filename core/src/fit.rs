//! Weight fitting: `K = n + 1` combination weights (all SH share one), bounded to `[0, w_max]`.
//!
//! Two families of solvers on the same least-squares objective:
//! - [`solve_exact`]: the exact bounded linear least-squares optimum (a primal active-set method on
//!   the normal equations, Jacobi-scaled, with a pseudo-inverse for rank-deficient subproblems); it
//!   satisfies the KKT conditions (checked by [`kkt_violation`]).
//! - [`nelder_mead`]: the paper's bounded Nelder–Mead (MATLAB `fminsearch` with the `fminsearchbnd`
//!   sine transform), started at all ones, on an objective measured either in the PCA space of the
//!   basis ([`PcaObjective`]) or in the original space ([`OriginalObjective`]).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// `f(x) = xᵀGx − 2bᵀx + yy = ‖W^½(Ax − y)‖²`.
#[derive(Clone, Debug)]
pub struct Quadratic {
    pub g: DMatrix<f64>,
    pub b: DVector<f64>,
    pub yy: f64,
}

impl Quadratic {
    /// `‖W^½(Ax − y)‖²`, never negative (rounding is clamped).
    #[must_use]
    pub fn value(&self, x: &[f64]) -> f64 {
        let xv = DVector::from_column_slice(x);
        let v = (xv.transpose() * &self.g * &xv)[0] - 2.0 * self.b.dot(&xv) + self.yy;
        v.max(0.0)
    }

    /// Gradient of `½ f`: `Gx − b`.
    #[must_use]
    pub(crate) fn half_gradient(&self, x: &[f64]) -> DVector<f64> {
        &self.g * DVector::from_column_slice(x) - &self.b
    }
}

/// Which solver fits the weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Solver {
    /// Exact bounded least squares (active set).
    Exact,
    /// The paper's bounded Nelder–Mead, objective in the PCA space of the basis.
    NelderMead,
    /// Bounded Nelder–Mead, objective in the original space of the objective (pixels or directions).
    NelderMeadEm,
}

impl Solver {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Solver::Exact => "exact",
            Solver::NelderMead => "nelder-mead",
            Solver::NelderMeadEm => "nelder-mead-em",
        }
    }

    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm]
            .into_iter()
            .find(|v| v.name() == s)
    }
}

/// The result of a fit.
#[derive(Clone, Debug, Serialize)]
pub struct FitResult {
    pub x: Vec<f64>,
    pub iterations: usize,
    pub evaluations: usize,
    /// Rank of the (Jacobi-scaled) normal matrix at relative tolerance 1e-10.
    pub effective_rank: usize,
    /// Best objective value after each iteration (Nelder–Mead: in its own space; exact: empty).
    #[serde(skip)]
    pub history: Vec<f64>,
}

/// Symmetric pseudo-inverse solve of `m z = r` (min-norm for singular `m`), returning the rank.
fn pinv_solve(m: &DMatrix<f64>, r: &DVector<f64>) -> (DVector<f64>, usize) {
    let n = m.nrows();
    if n == 0 {
        return (DVector::zeros(0), 0);
    }
    let eig = nalgebra::SymmetricEigen::new(m.clone());
    let lmax = eig.eigenvalues.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
    let tol = lmax * 1e-10;
    let mut z = DVector::zeros(n);
    let mut rank = 0;
    for (i, &lam) in eig.eigenvalues.iter().enumerate() {
        if lam > tol && lam.is_finite() {
            rank += 1;
            let v = eig.eigenvectors.column(i);
            z += v * (v.dot(r) / lam);
        }
    }
    (z, rank)
}

/// Effective rank of a quadratic's normal matrix (Jacobi-scaled, relative tolerance 1e-10).
#[must_use]
pub fn effective_rank(q: &Quadratic) -> usize {
    let (gs, _, _) = jacobi_scale(q);
    let eig = nalgebra::SymmetricEigen::new(gs);
    let lmax = eig.eigenvalues.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
    eig.eigenvalues
        .iter()
        .filter(|&&v| v > lmax * 1e-10)
        .count()
}

fn jacobi_scale(q: &Quadratic) -> (DMatrix<f64>, DVector<f64>, Vec<f64>) {
    let k = q.g.nrows();
    let d: Vec<f64> = (0..k)
        .map(|i| {
            let v = q.g[(i, i)];
            if v > 0.0 && v.is_finite() {
                v.sqrt()
            } else {
                1.0
            }
        })
        .collect();
    let gs = DMatrix::from_fn(k, k, |i, j| q.g[(i, j)] / (d[i] * d[j]));
    let bs = DVector::from_fn(k, |i, _| q.b[i] / d[i]);
    (gs, bs, d)
}

/// Why a fit could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// The normal equations hold a NaN or an infinity (e.g. an EM with non-finite pixels).
    #[error(
        "the fit's problem is not finite: {entries} non-finite entries in the normal equations"
    )]
    NonFinite {
        /// How many entries of `G` and `b` are not finite.
        entries: usize,
    },
}

/// [`solve_exact`], failing with [`FitError::NonFinite`] instead of returning the clamped starting
/// point when the problem is not finite.
///
/// # Errors
/// A non-finite entry in `q.g` or `q.b`.
pub fn try_solve_exact(q: &Quadratic, lo: f64, hi: f64) -> Result<FitResult, FitError> {
    let entries =
        q.g.iter()
            .chain(q.b.iter())
            .filter(|v| !v.is_finite())
            .count();
    if entries > 0 {
        return Err(FitError::NonFinite { entries });
    }
    Ok(solve_exact(q, lo, hi))
}

/// Exact minimiser of `‖W^½(Ax − y)‖²` over `lo ≤ x_i ≤ hi` (a box-constrained convex QP), by a
/// primal active-set method. Returns a KKT point; for a rank-deficient problem, one of the optima.
/// Non-finite inputs give the starting point clamped (all ones), never NaN, and a warning in the
/// log; callers that must know use [`try_solve_exact`].
#[must_use]
pub fn solve_exact(q: &Quadratic, lo: f64, hi: f64) -> FitResult {
    let k = q.g.nrows();
    let rank = effective_rank(q);
    if k == 0 {
        return FitResult {
            x: vec![],
            iterations: 0,
            evaluations: 0,
            effective_rank: 0,
            history: vec![],
        };
    }
    let finite = q.g.iter().all(|v| v.is_finite()) && q.b.iter().all(|v| v.is_finite());
    if !finite {
        tracing::warn!("fit: non-finite normal equations; returning the clamped starting point");
        return FitResult {
            x: vec![1.0f64.clamp(lo, hi); k],
            iterations: 0,
            evaluations: 0,
            effective_rank: rank,
            history: vec![],
        };
    }
    let (gs, bs, d) = jacobi_scale(q);
    let los: Vec<f64> = d.iter().map(|di| lo * di).collect();
    let his: Vec<f64> = d.iter().map(|di| hi * di).collect();
    #[derive(Clone, Copy, PartialEq)]
    enum St {
        Free,
        Lo,
        Hi,
    }
    let mut st = vec![St::Free; k];
    let mut xs: Vec<f64> = (0..k).map(|i| d[i].clamp(los[i], his[i])).collect();
    let bnorm = bs.amax().max(1e-300);
    let tol = 1e-11 * bnorm;
    let mut iters = 0;
    let max_iter = 20 * k + 50;
    while iters < max_iter {
        iters += 1;
        let free: Vec<usize> = (0..k).filter(|&i| st[i] == St::Free).collect();
        if !free.is_empty() {
            let nf = free.len();
            let gff = DMatrix::from_fn(nf, nf, |a, b| gs[(free[a], free[b])]);
            let rhs = DVector::from_fn(nf, |a, _| {
                let i = free[a];
                let mut v = bs[i];
                for j in 0..k {
                    if st[j] != St::Free {
                        v -= gs[(i, j)] * xs[j];
                    }
                }
                v
            });
            let (z, _) = pinv_solve(&gff, &rhs);
            // Step toward z, stopping at the first bound.
            let mut alpha = 1.0f64;
            let mut block: Option<(usize, St)> = None;
            for (a, &i) in free.iter().enumerate() {
                let dz = z[a] - xs[i];
                if dz < 0.0 && z[a] < los[i] {
                    let t = ((los[i] - xs[i]) / dz).max(0.0);
                    if t < alpha {
                        alpha = t;
                        block = Some((i, St::Lo));
                    }
                } else if dz > 0.0 && z[a] > his[i] {
                    let t = ((his[i] - xs[i]) / dz).max(0.0);
                    if t < alpha {
                        alpha = t;
                        block = Some((i, St::Hi));
                    }
                }
            }
            for (a, &i) in free.iter().enumerate() {
                xs[i] = (xs[i] + alpha * (z[a] - xs[i])).clamp(los[i], his[i]);
            }
            if let Some((i, s)) = block {
                st[i] = s;
                xs[i] = if s == St::Lo { los[i] } else { his[i] };
                continue;
            }
        }
        // Subspace optimum: check the multipliers of the fixed variables.
        let xv = DVector::from_column_slice(&xs);
        let grad = &gs * xv - &bs;
        let mut worst: Option<(usize, f64)> = None;
        for i in 0..k {
            let viol = match st[i] {
                St::Lo => -grad[i],
                St::Hi => grad[i],
                St::Free => 0.0,
            };
            if viol > tol && worst.is_none_or(|(_, w)| viol > w) {
                worst = Some((i, viol));
            }
        }
        match worst {
            Some((i, _)) => st[i] = St::Free,
            None => break,
        }
    }
    let x: Vec<f64> = (0..k).map(|i| (xs[i] / d[i]).clamp(lo, hi)).collect();
    FitResult {
        x,
        iterations: iters,
        evaluations: 0,
        effective_rank: rank,
        history: vec![],
    }
}

/// Largest violation of the KKT conditions of the box QP at `x`, relative to `max|b|`: free
/// variables need a zero gradient, variables at a bound a gradient pointing out of the box.
#[must_use]
pub fn kkt_violation(q: &Quadratic, x: &[f64], lo: f64, hi: f64) -> f64 {
    let g = q.half_gradient(x);
    let scale = q.b.amax().max(q.g.amax() * hi.abs().max(1.0)).max(1e-300);
    let span = (hi - lo).abs().max(1e-300);
    let mut worst = 0.0f64;
    for i in 0..x.len() {
        let at_lo = (x[i] - lo).abs() <= 1e-12 * span;
        let at_hi = (hi - x[i]).abs() <= 1e-12 * span;
        let v = if at_lo {
            (-g[i]).max(0.0)
        } else if at_hi {
            g[i].max(0.0)
        } else {
            g[i].abs()
        };
        worst = worst.max(v);
    }
    worst / scale
}

/// An objective for Nelder–Mead.
pub trait Objective {
    fn eval(&self, x: &[f64]) -> f64;
}

/// The paper's objective in the PCA space of the basis: with `W^½A = U S Vᵀ` (thin SVD) the
/// principal components `A' = U`, `y' = A'ᵀ W^½ y`, and `f(x) = ‖A'ᵀ W^½ A x − y'‖ = ‖S Vᵀ x − y'‖`,
/// normalised by `‖y'‖` — evaluated in `K` dimensions, without touching pixels.
pub struct PcaObjective {
    svt: DMatrix<f64>,
    yp: DVector<f64>,
    norm: f64,
}

impl PcaObjective {
    #[must_use]
    pub fn new(p: &LsProblem) -> Self {
        let mut wa = p.a.clone();
        let mut wy = p.y.clone();
        for i in 0..wa.nrows() {
            let s = p.w[i].max(0.0).sqrt();
            for j in 0..wa.ncols() {
                wa[(i, j)] *= s;
            }
            wy[i] *= s;
        }
        let svd = wa.svd(true, true);
        let u = svd.u.expect("svd u");
        let vt = svd.v_t.expect("svd vt");
        let smax = svd.singular_values.iter().fold(0.0f64, |a, &b| a.max(b));
        let keep: Vec<usize> = (0..svd.singular_values.len())
            .filter(|&i| svd.singular_values[i] > smax * 1e-12)
            .collect();
        let k = p.a.ncols();
        let svt = DMatrix::from_fn(keep.len(), k, |r, c| {
            svd.singular_values[keep[r]] * vt[(keep[r], c)]
        });
        let yp = DVector::from_fn(keep.len(), |r, _| u.column(keep[r]).dot(&wy));
        let norm = yp.norm().max(1e-300);
        Self { svt, yp, norm }
    }
}

impl Objective for PcaObjective {
    fn eval(&self, x: &[f64]) -> f64 {
        (&self.svt * DVector::from_column_slice(x) - &self.yp).norm() / self.norm
    }
}

/// The objective in the original space: `‖W^½(Ax − y)‖ / ‖W^½ y‖`, evaluated over every row.
pub struct OriginalObjective<'a> {
    p: &'a LsProblem,
}

impl<'a> OriginalObjective<'a> {
    #[must_use]
    pub fn new(p: &'a LsProblem) -> Self {
        Self { p }
    }
}

impl Objective for OriginalObjective<'_> {
    fn eval(&self, x: &[f64]) -> f64 {
        self.p.relative_error(x)
    }
}

/// Settings of the bounded Nelder–Mead (MATLAB `fminsearch` defaults).
#[derive(Clone, Copy, Debug)]
pub struct NmSettings {
    pub max_iter: usize,
    pub tol_x: f64,
    pub tol_f: f64,
}

impl Default for NmSettings {
    fn default() -> Self {
        Self {
            max_iter: 600,
            tol_x: 1e-4,
            tol_f: 1e-4,
        }
    }
}

/// Bounded Nelder–Mead from all ones: `x = lo + (hi − lo)(sin z + 1)/2` (`fminsearchbnd`), the
/// simplex and coefficients of MATLAB's `fminsearch` (Lagarias et al.). Every evaluated point lies in
/// the box by construction; the best value never rises from one iteration to the next.
#[must_use]
pub fn nelder_mead(obj: &dyn Objective, k: usize, lo: f64, hi: f64, s: NmSettings) -> FitResult {
    let to_x = |z: &[f64]| -> Vec<f64> {
        z.iter()
            .map(|zi| (lo + (hi - lo) * (zi.sin() + 1.0) / 2.0).clamp(lo, hi))
            .collect()
    };
    let x0 = 1.0f64.clamp(lo, hi);
    let z0v = if hi > lo {
        (2.0 * (x0 - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0).asin()
    } else {
        0.0
    };
    let mut evals = 0usize;
    let mut f = |z: &[f64]| -> f64 {
        evals += 1;
        let v = obj.eval(&to_x(z));
        if v.is_finite() {
            v
        } else {
            f64::MAX
        }
    };
    let n = k;
    let mut simplex: Vec<Vec<f64>> = Vec::with_capacity(n + 1);
    simplex.push(vec![z0v; n]);
    for i in 0..n {
        let mut z = vec![z0v; n];
        z[i] = if z[i] != 0.0 { 1.05 * z[i] } else { 0.00025 };
        simplex.push(z);
    }
    let mut fv: Vec<f64> = simplex.iter().map(|z| f(z)).collect();
    let (rho, chi, psi, sigma) = (1.0, 2.0, 0.5, 0.5);
    let mut history = Vec::new();
    let mut it = 0;
    let sort = |simplex: &mut Vec<Vec<f64>>, fv: &mut Vec<f64>| {
        let mut idx: Vec<usize> = (0..fv.len()).collect();
        idx.sort_by(|&a, &b| fv[a].total_cmp(&fv[b]));
        *simplex = idx.iter().map(|&i| simplex[i].clone()).collect();
        *fv = idx.iter().map(|&i| fv[i]).collect();
    };
    sort(&mut simplex, &mut fv);
    while it < s.max_iter && n > 0 {
        let fspread = fv.iter().map(|v| (v - fv[0]).abs()).fold(0.0, f64::max);
        let xspread = simplex[1..]
            .iter()
            .flat_map(|z| z.iter().zip(&simplex[0]).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        if fspread <= s.tol_f && xspread <= s.tol_x {
            break;
        }
        it += 1;
        let mut xbar = vec![0.0; n];
        for z in &simplex[..n] {
            for j in 0..n {
                xbar[j] += z[j] / n as f64;
            }
        }
        let worst = simplex[n].clone();
        let lin =
            |a: f64, b: f64| -> Vec<f64> { (0..n).map(|j| a * xbar[j] + b * worst[j]).collect() };
        let xr = lin(1.0 + rho, -rho);
        let fr = f(&xr);
        if fr < fv[0] {
            let xe = lin(1.0 + rho * chi, -rho * chi);
            let fe = f(&xe);
            if fe < fr {
                simplex[n] = xe;
                fv[n] = fe;
            } else {
                simplex[n] = xr;
                fv[n] = fr;
            }
        } else if fr < fv[n - 1] {
            simplex[n] = xr;
            fv[n] = fr;
        } else {
            let mut shrink = false;
            if fr < fv[n] {
                let xc = lin(1.0 + psi * rho, -psi * rho);
                let fc = f(&xc);
                if fc <= fr {
                    simplex[n] = xc;
                    fv[n] = fc;
                } else {
                    shrink = true;
                }
            } else {
                let xcc = lin(1.0 - psi, psi);
                let fcc = f(&xcc);
                if fcc < fv[n] {
                    simplex[n] = xcc;
                    fv[n] = fcc;
                } else {
                    shrink = true;
                }
            }
            if shrink {
                let best = simplex[0].clone();
                for i in 1..=n {
                    let z: Vec<f64> = (0..n)
                        .map(|j| best[j] + sigma * (simplex[i][j] - best[j]))
                        .collect();
                    fv[i] = f(&z);
                    simplex[i] = z;
                }
            }
        }
        sort(&mut simplex, &mut fv);
        history.push(fv[0]);
    }
    let x = to_x(&simplex[0]);
    FitResult {
        x,
        iterations: it,
        evaluations: evals,
        effective_rank: 0,
        history,
    }
}

/// Fits weights to a problem with the named solver.
#[must_use]
pub fn fit(p: &LsProblem, solver: Solver, w_max: f64, nm: NmSettings) -> FitResult {
    let q = p.normal();
    match solver {
        Solver::Exact => solve_exact(&q, 0.0, w_max),
        Solver::NelderMead => {
            let mut r = nelder_mead(&PcaObjective::new(p), p.a.ncols(), 0.0, w_max, nm);
            r.effective_rank = effective_rank(&q);
            r
        }
        Solver::NelderMeadEm => {
            let mut r = nelder_mead(&OriginalObjective::new(p), p.a.ncols(), 0.0, w_max, nm);
            r.effective_rank = effective_rank(&q);
            r
        }
    }
}

/// `min_x ‖W^½ (A x − y)‖²`: a weighted linear least-squares problem.
#[derive(Clone, Debug)]
pub struct LsProblem {
    pub a: DMatrix<f64>,
    pub y: DVector<f64>,
    pub w: DVector<f64>,
}

impl LsProblem {
    /// Relative error `‖W^½(Ax − y)‖ / ‖W^½ y‖` (0 when `y` is 0 and `Ax` is 0; the absolute norm
    /// when `y` is 0).
    #[must_use]
    pub fn relative_error(&self, x: &[f64]) -> f64 {
        let ax = &self.a * DVector::from_column_slice(x);
        let mut num = 0.0;
        let mut den = 0.0;
        for i in 0..self.y.len() {
            let r = ax[i] - self.y[i];
            num += self.w[i] * r * r;
            den += self.w[i] * self.y[i] * self.y[i];
        }
        if den > 0.0 {
            (num / den).sqrt()
        } else {
            num.sqrt()
        }
    }

    /// The normal equations `(AᵀWA, AᵀWy, yᵀWy)`.
    #[must_use]
    pub fn normal(&self) -> Quadratic {
        let k = self.a.ncols();
        let mut aw = self.a.clone();
        for i in 0..aw.nrows() {
            let s = self.w[i];
            for j in 0..k {
                aw[(i, j)] *= s;
            }
        }
        let g = self.a.transpose() * &aw;
        let b = aw.transpose() * &self.y;
        let yy = self
            .y
            .iter()
            .zip(self.w.iter())
            .map(|(y, w)| y * y * w)
            .sum();
        Quadratic { g, b, yy }
    }
}
