//! The joint fit: every photograph's coefficient fitted at once (each SH pattern's and each light's,
//! RGB), in a metric that predicts the relit image's error.
//!
//! Model. Everything lives on the stage's LEDs: photograph `j` is `T p_j` (`T`: the subject's light
//! transport per LED, `p_j`: the LED powers of pattern `j`), the ground truth under an EM is `T E`
//! (`E`: the EM integrated over each LED's cell), and the relit image for coefficients `c` is
//! `Σ_j c_j T p_j`. Its error is `‖T(E − P c)‖² = cᵀGc − 2cᵀb + const`, with `G = PᵀTᵀTP` — the
//! photographs' Gram matrix, which the photographs give exactly — and `b = PᵀTᵀT E`, which needs
//! the ground truth. The fit replaces the unknown `M = TᵀT` by a prior `M̂` read from the
//! photographs: the subject as a non-negative mixture of surface points, each a response atom
//! `f_a` (clamped cosine, Phong 8 or Phong 32 about one of 256 normals), `M̂ = Σ_a w_a f_a f_aᵀ`,
//! with `w ≥ 0` fitted so that the prior's Gram `PᵀM̂P` matches the measured `G` (then floored, see
//! `PRIOR_FLOOR`). The default fit is the optimum under the prior, `c = (PᵀM̂P)⁻¹ PᵀM̂ E`
//! ([`Estimate::ModelOnly`]); the alternatives keep the measured `G` as the quadratic. The map
//! `E → c` is linear and precomputed once per capture (`N × L` per channel): per EM it costs
//! `3 N L` multiply-adds (N photographs, L LEDs) after the cell integration.
//!
//! Edits still act per light: [`plan_inputs`] turns the coefficients back into SH coefficients and
//! one RGB energy per light, which the relight plan maps to the same photograph coefficients with
//! every weight 1. Coefficients are unconstrained (a light's energy may come out negative; the
//! photographs are linear in it).

use crate::relight::{Condition, RelightPlan};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Which fit turns an EM into photograph coefficients.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum FitKind {
    /// Joint least squares of every coefficient in the photograph-calibrated response metric.
    #[default]
    Joint,
    /// The paper's fit: one weight shared by the SH, one per light (K = n + 1), bounded.
    Paper,
    /// No fit: the least-squares projection of the EM's LED powers onto the patterns.
    Projected,
}

impl FitKind {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            FitKind::Joint => "joint",
            FitKind::Paper => "paper",
            FitKind::Projected => "projected",
        }
    }
}

/// Normals at which the smooth kernels are evaluated (Fibonacci sphere).
const NORMALS: usize = 256;
/// Phong exponents of the prior's glossy atoms (the clamped cosine is added).
const PHONG_EXPONENTS: [f64; 2] = [8.0, 32.0];

/// Relative ridge added to Gram matrices before inversion (conditioning only: far below any
/// photograph's energy).
const RIDGE: f64 = 1e-10;

/// How the linear term `b` is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Estimate {
    /// `b̂ = G a + PᵀM̂ r`: exact inside the patterns' span, the model for the residual (measured
    /// worse: the measured `G⁻¹` amplifies the model's error where the subject barely responds).
    Split,
    /// `b̂ = PᵀM̂ E`: the model for everything, the measured `G` as the quadratic.
    Model,
    /// `c = (PᵀM̂P)⁻¹ PᵀM̂ E`: the optimum under the model (the default: best measured).
    #[default]
    ModelOnly,
}

/// The calibrated response model of one subject and the linear map EM → photograph coefficients.
#[derive(Debug, Clone)]
pub struct StageFit {
    /// Per channel: `N × L`, applied to the EM's LED powers.
    map: [DMatrix<f64>; 3],
    /// Per channel: the calibrated weight of each atom (per normal: diffuse, Phong 8, Phong 32).
    pub weights: [Vec<f64>; 3],
    /// Per channel: relative Frobenius misfit of the model Gram against the photographs' Gram
    /// (Jacobi-normalised).
    pub misfit: [f64; 3],
}

fn inverse(g: &DMatrix<f64>) -> DMatrix<f64> {
    let k = g.nrows();
    let tr = g.trace().abs().max(1e-300) / k.max(1) as f64;
    let m = g + DMatrix::identity(k, k) * (RIDGE * tr);
    match m.clone().cholesky() {
        Some(c) => c.inverse(),
        None => m
            .pseudo_inverse(1e-12 * tr)
            .unwrap_or_else(|_| DMatrix::zeros(k, k)),
    }
}

/// After the non-negative fit, every atom gets this fraction of the mean weight: the sparse fit
/// explains the photographs' Gram but extrapolates poorly outside the patterns' span; a floor of
/// 0.3 was the best of 0 / 0.3 / 1 / 3 on the issue-17 sweep (relit geometric mean 0.281 / 0.275 /
/// 0.278 / 0.279 noise-free), and a ridge on the weights was worse (0.291 at 1% of the diagonal).
const PRIOR_FLOOR: f64 = 0.3;

/// Coordinate-descent sweeps of the prior's non-negative least squares.
const NNLS_SWEEPS: usize = 150;

/// The atoms of the reflectance prior: for each of [`NORMALS`] normals and each kernel (clamped
/// cosine, Phong 8, Phong 32), the response `f_a` (`L`) of a surface point to each LED.
fn atoms(dirs: &[glam::DVec3]) -> Vec<DVector<f64>> {
    let normals = crate::lights::sphere_layout(NORMALS);
    let mut out = Vec::with_capacity(NORMALS * (1 + PHONG_EXPONENTS.len()));
    for t in &normals {
        out.push(DVector::from_iterator(
            dirs.len(),
            dirs.iter()
                .map(|d| t.dot(*d).max(0.0) / std::f64::consts::PI),
        ));
        for e in PHONG_EXPONENTS {
            let norm = (e + 1.0) / (2.0 * std::f64::consts::PI);
            out.push(DVector::from_iterator(
                dirs.len(),
                dirs.iter().map(|d| norm * t.dot(*d).max(0.0).powf(e)),
            ));
        }
    }
    out
}

/// The prior `M̂ = Σ_a w_a f_a f_aᵀ` whose Gram `Σ_a w_a u_a u_aᵀ` (`u_a = Pᵀ f_a`) best matches
/// the photographs' Gram `G` (Jacobi-normalised Frobenius norm), `w ≥ 0`: the subject seen as a
/// non-negative mixture of surface points, as its photographs show it. Returns `w` and the relative
/// misfit.
fn calibrate(u: &[DVector<f64>], g: &DMatrix<f64>) -> (Vec<f64>, f64) {
    let k = g.nrows();
    let d = DVector::from_fn(k, |i, _| g[(i, i)].abs().max(1e-300).sqrt());
    let gn = DMatrix::from_fn(k, k, |i, j| g[(i, j)] / (d[i] * d[j]));
    let un: Vec<DVector<f64>> = u.iter().map(|x| x.component_div(&d)).collect();
    let na = un.len();
    // Q_ab = ⟨u_a u_aᵀ, u_b u_bᵀ⟩ = (u_a·u_b)², q_a = u_aᵀ G u_a.
    let ut = DMatrix::from_fn(k, na, |i, a| un[a][i]);
    let mut q = ut.transpose() * &ut;
    q.apply(|v| *v = *v * *v);
    let gu = &gn * &ut;
    let lin: Vec<f64> = (0..na).map(|a| ut.column(a).dot(&gu.column(a))).collect();
    let mut w = vec![0.0f64; na];
    let mut grad: Vec<f64> = lin.iter().map(|v| -v).collect();
    for _ in 0..NNLS_SWEEPS {
        let mut moved = 0.0f64;
        for a in 0..na {
            let qa = q[(a, a)];
            if qa <= 0.0 {
                continue;
            }
            let nw = (w[a] - grad[a] / qa).max(0.0);
            let dw = nw - w[a];
            if dw != 0.0 {
                w[a] = nw;
                moved = moved.max(dw.abs() * qa.sqrt());
                for (gb, qb) in grad.iter_mut().zip(q.column(a).iter()) {
                    *gb += dw * qb;
                }
            }
        }
        if moved < 1e-12 {
            break;
        }
    }
    let mw = w.iter().sum::<f64>() / na.max(1) as f64;
    w.iter_mut().for_each(|x| *x += PRIOR_FLOOR * mw);
    let mut fit = DMatrix::zeros(k, k);
    for (a, wa) in w.iter().enumerate() {
        if *wa > 0.0 {
            fit += &un[a] * un[a].transpose() * *wa;
        }
    }
    let misfit = (fit - &gn).norm() / gn.norm().max(1e-300);
    (w, misfit)
}

impl StageFit {
    /// Calibrates the response model to the photographs and precomputes the map.
    /// `dirs`: the LED directions; `patterns[j]`: photograph `j`'s LED powers (`L` each);
    /// `gram`: per channel, the photographs' Gram matrix `⟨photo_j, photo_k⟩` (`N × N`).
    ///
    /// # Panics
    /// If the shapes disagree.
    #[must_use]
    pub fn new(
        dirs: &[glam::DVec3],
        patterns: &[Vec<f64>],
        gram: &[DMatrix<f64>; 3],
        estimate: Estimate,
    ) -> Self {
        let n = patterns.len();
        let l = dirs.len();
        let p = DMatrix::from_fn(l, n, |j, k| patterns[k][j]);
        for g in gram {
            assert_eq!(g.shape(), (n, n), "one Gram entry per pair of photographs");
        }
        let pt = p.transpose();
        // Π = (PᵀP)⁻¹Pᵀ and the residual map I − PΠ.
        let proj = inverse(&(&pt * &p)) * &pt;
        let resid = DMatrix::identity(l, l) - &p * &proj;
        let f = atoms(dirs);
        let u: Vec<DVector<f64>> = f.iter().map(|fa| &pt * fa).collect();
        let fm = DMatrix::from_fn(l, f.len(), |j, a| f[a][j]);
        let um = DMatrix::from_fn(n, f.len(), |i, a| u[a][i]);
        let mut maps = Vec::with_capacity(3);
        let mut weights = Vec::with_capacity(3);
        let mut misfit = [0.0; 3];
        for (c, g) in gram.iter().enumerate() {
            let (w, mf) = if g.iter().all(|v| *v == 0.0) {
                // No photograph to calibrate on (see `prior_only`): every atom weighs the same.
                (vec![1.0; u.len()], f64::NAN)
            } else {
                calibrate(&u, g)
            };
            misfit[c] = mf;
            // The weights are in Jacobi-normalised units: M̂ = Σ w_a f_a f_aᵀ in G's units is
            // recovered because u_a/d was fitted to G/(d dᵀ), so the unnormalised atoms fit G.
            // PᵀM̂ = U W Fᵀ (N × L) and the model Gram U W Uᵀ.
            let uw = DMatrix::from_fn(n, f.len(), |i, a| um[(i, a)] * w[a]);
            let ptm = &uw * fm.transpose();
            let hm = &uw * um.transpose();
            let map = match estimate {
                Estimate::Split => &proj + inverse(g) * &ptm * &resid,
                Estimate::Model => inverse(g) * &ptm,
                Estimate::ModelOnly => inverse(&hm) * &ptm,
            };
            maps.push(map);
            weights.push(w);
        }
        let mut mi = maps.into_iter();
        let mut wi = weights.into_iter();
        let mut next = || (mi.next().expect("3"), wi.next().expect("3"));
        let (m0, w0) = next();
        let (m1, w1) = next();
        let (m2, w2) = next();
        Self {
            map: [m0, m1, m2],
            weights: [w0, w1, w2],
            misfit,
        }
    }

    /// The joint fit without photographs: every atom of the prior weighs the same (a subject of
    /// all normals and all three kernels), so the map needs only the stage and the patterns. For
    /// a run that cannot read one photograph per condition before its first step; `misfit` is NaN.
    #[must_use]
    pub fn prior_only(dirs: &[glam::DVec3], patterns: &[Vec<f64>]) -> Self {
        let n = patterns.len();
        let zero = DMatrix::zeros(n, n);
        Self::new(
            dirs,
            patterns,
            &[zero.clone(), zero.clone(), zero],
            Estimate::ModelOnly,
        )
    }

    /// The least-squares projection of the EM's LED powers onto the patterns (no model), as a
    /// [`StageFit`] with the same interface.
    #[must_use]
    pub fn projection(patterns: &[Vec<f64>], l: usize) -> Self {
        let n = patterns.len();
        let p = DMatrix::from_fn(l, n, |j, k| patterns[k][j]);
        let proj = inverse(&(p.transpose() * &p)) * p.transpose();
        Self {
            map: [proj.clone(), proj.clone(), proj],
            weights: [vec![], vec![], vec![]],
            misfit: [0.0; 3],
        }
    }

    /// Photograph coefficients for the EM's LED powers `e` (RGB, one per LED).
    ///
    /// # Panics
    /// If `e` does not have one entry per LED.
    #[must_use]
    pub fn coefficients(&self, e: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let (n, l) = self.map[0].shape();
        assert_eq!(e.len(), l, "one power per LED");
        let mut out = vec![[0.0f64; 3]; n];
        for c in 0..3 {
            let m = &self.map[c];
            for (i, o) in out.iter_mut().enumerate() {
                let mut s = 0.0;
                for (j, v) in e.iter().enumerate() {
                    s += m[(i, j)] * v[c];
                }
                o[c] = s;
            }
        }
        out
    }
}

/// Pixels a photograph Gram reads at most: more are strided over (the Gram is a mean over the
/// subject, so 65 536 pixels spread across a 1080p frame estimate it as well as all 2 million, at
/// 1/32 of the cost: the prior's calibration is Jacobi-normalised and needs no absolute scale).
pub(crate) const GRAM_MAX_PIXELS: usize = 1 << 16;

/// Per channel, the Gram matrix `⟨photo_j, photo_k⟩` of planar f16 photographs (`3 × plane`
/// samples each: R plane, G plane, B plane), over every `⌈plane / GRAM_MAX_PIXELS⌉`-th pixel.
///
/// # Panics
/// If a photograph has fewer than `3 × plane` samples.
#[must_use]
pub fn planar_gram(photos: &[&[half::f16]], plane: usize) -> [DMatrix<f64>; 3] {
    let n = photos.len();
    let stride = plane.div_ceil(GRAM_MAX_PIXELS).max(1);
    let mut g = [
        DMatrix::zeros(n, n),
        DMatrix::zeros(n, n),
        DMatrix::zeros(n, n),
    ];
    for (c, gc) in g.iter_mut().enumerate() {
        let col: Vec<Vec<f64>> = photos
            .iter()
            .map(|p| {
                p[c * plane..(c + 1) * plane]
                    .iter()
                    .step_by(stride)
                    .map(|v| f64::from(v.to_f32()))
                    .collect()
            })
            .collect();
        for j in 0..n {
            for k in j..n {
                let s: f64 = col[j].iter().zip(&col[k]).map(|(a, b)| a * b).sum();
                gc[(j, k)] = s;
                gc[(k, j)] = s;
            }
        }
    }
    g
}

/// The SH coefficients and light energies that `plan` maps (with every weight 1) to the photograph
/// coefficients `coefs` — so that edits keep acting on each light's energy. `nc`: number of SH
/// coefficients, `n_lights`: number of lights.
///
/// # Panics
/// If the plan has an SH pattern of zero scale.
#[must_use]
pub fn plan_inputs(
    plan: &RelightPlan,
    coefs: &[[f64; 3]],
    nc: usize,
    n_lights: usize,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut sh = vec![[0.0f64; 3]; nc];
    let mut e = vec![[0.0f64; 3]; n_lights];
    let mut uniform = None;
    for (j, c) in plan.conditions.iter().enumerate() {
        match *c {
            Condition::Sh(0) => uniform = Some(j),
            Condition::Sh(k) if k < nc => {
                let s = plan.sh_patterns[k].scale;
                assert!(s != 0.0, "an SH pattern of zero scale");
                for ch in 0..3 {
                    sh[k][ch] = coefs[j][ch] / s;
                }
            }
            Condition::Local(i) if i < n_lights => {
                for ch in 0..3 {
                    e[i][ch] = coefs[j][ch] * plan.light_power[i];
                }
            }
            _ => {}
        }
    }
    if let (Some(u), true) = (uniform, nc > 0) {
        let p0 = plan.sh_patterns[0];
        let s0 = p0.scale + p0.offset;
        assert!(s0 != 0.0, "an SH pattern of zero scale");
        for ch in 0..3 {
            let mut v = coefs[u][ch];
            for (shk, pat) in sh.iter().zip(&plan.sh_patterns).skip(1) {
                v -= shk[ch] * pat.offset;
            }
            sh[0][ch] = v / s0;
        }
    }
    (sh, e)
}

/// The stage's cells on a lat-long grid: which LED each pixel's centre is nearest to (none below
/// the stage's lowest row), so that integrating an EM into LED powers is one pass over the pixels
/// (the same sum as [`crate::stage::Stage::integrate_env`] at this resolution).
///
/// Stored as runs: a row of a 1024-wide map crosses a few dozen cells, so each row is a list of
/// `(first pixel, length, LED)` runs. Integrating sums each run's pixels (contiguous, in `f32`:
/// relative rounding at most the run's length × 2⁻²⁴, 6e-5 for a whole 1024-pixel row, far below
/// any photograph's noise) into an `f64` total per LED, scaling by the row's solid angle once.
#[derive(Debug, Clone)]
pub struct CellIndex {
    width: usize,
    height: usize,
    leds: usize,
    /// Per row: the index of its first run in `runs` (and one past the last row's end).
    row_start: Vec<usize>,
    /// `(first column, length, LED)`.
    runs: Vec<(u32, u32, u32)>,
    /// Per row: the solid angle of one of its pixels.
    omega: Vec<f64>,
}

impl CellIndex {
    /// Precomputes the cells of `stage` on a `w`×`h` grid.
    #[must_use]
    pub fn new(stage: &crate::stage::Stage, w: usize, h: usize) -> Self {
        let mut row_start = Vec::with_capacity(h + 1);
        let mut runs: Vec<(u32, u32, u32)> = Vec::new();
        let mut omega = Vec::with_capacity(h);
        for r in 0..h {
            row_start.push(runs.len());
            omega.push(crate::envmap::pixel_solid_angle(w, h, r));
            let mut cur: Option<(u32, u32, u32)> = None;
            for c in 0..w {
                let d = crate::envmap::pixel_dir(w, h, r, c);
                let led = if d.y < stage.y_min {
                    None
                } else {
                    Some(crate::stage::layout::nearest(&stage.dirs, d) as u32)
                };
                match (cur.as_mut(), led) {
                    (Some(run), Some(j)) if run.2 == j => run.1 += 1,
                    (_, l) => {
                        if let Some(run) = cur.take() {
                            runs.push(run);
                        }
                        cur = l.map(|j| (c as u32, 1, j));
                    }
                }
            }
            if let Some(run) = cur {
                runs.push(run);
            }
        }
        row_start.push(runs.len());
        Self {
            width: w,
            height: h,
            leds: stage.len(),
            row_start,
            runs,
            omega,
        }
    }

    /// The EM's power in each LED's cell (RGB).
    ///
    /// # Panics
    /// If the EM is not at the grid's resolution.
    #[must_use]
    pub fn integrate(&self, em: &crate::envmap::EnvMap) -> Vec<[f64; 3]> {
        assert_eq!((em.width(), em.height()), (self.width, self.height));
        let mut e = vec![[0.0f64; 3]; self.leds];
        let px = em.pixels();
        for r in 0..self.height {
            let row = &px[r * self.width..(r + 1) * self.width];
            let o = self.omega[r];
            for &(c0, len, j) in &self.runs[self.row_start[r]..self.row_start[r + 1]] {
                let mut s = [0.0f32; 3];
                for p in &row[c0 as usize..(c0 + len) as usize] {
                    s[0] += p[0];
                    s[1] += p[1];
                    s[2] += p[2];
                }
                let a = &mut e[j as usize];
                for k in 0..3 {
                    a[k] += f64::from(s[k]) * o;
                }
            }
        }
        e
    }
}
