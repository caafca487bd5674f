//! The report's sections: each measures one trade-off and returns its tables, plots and notes.
//! See the module docs of [`crate::report`] for the conventions (medians, knees, error spaces).

use super::svg::{Plot, Series};
use super::{mean, num, time_ms, Ctx, Section, Table, KNEE_TOLERANCE};
use crate::envmap::EnvMap;
use crate::factor::{Basis, BasisConfig, Factorization, LsProblem, Space};
use crate::fit::{fit, NmSettings, Solver};
use crate::lights::{default_lights, LocalLight};
use crate::method::{FitSettings, Fitter, DEFAULT_WIDTH_DEG, DEFAULT_W_MAX};
use crate::rotation::{euler_deg, to_mat3, RotatingEm};
use crate::process::CaptureBasis;
use crate::relight::{relight, relight_reference, BasisPhotos, PhotoData, RelightPlan};
use crate::sh::{largest_order_within, num_coeffs};
use crate::sim::conditions::SetSpec;
use crate::sim::eval::{evaluate, EvalSettings};
use crate::sim::image::{relative_rmse, Image};
use crate::sim::render::photographs;
use crate::sim::render::Renderer;
use crate::sim::scene::Effects;
use crate::temporal::{smooth_sequence, weight_flicker, CausalFit, SmootherSettings};
use anyhow::Context;
use rayon::prelude::*;
use std::time::Instant;

/// One plot series' points.
type Points = Vec<(f64, f64)>;

/// Working width of the fits (height is half), the method's default.
const WORK: usize = crate::method::DEFAULT_WORK_WIDTH;

/// A basis shown on the simulated stage: its photographs of the report's scene, the relighting
/// plan, and the fitting basis at the working resolution. Built from the same pieces as
/// `relume eval` and `relume process` ([`SetSpec`], [`CaptureBasis`], [`photographs`]), for light
/// layouts `relume eval` does not take (shifted lights) and for re-using photographs across fits.
pub struct RelitBasis {
    pub sh_order: Option<usize>,
    pub plan: RelightPlan,
    pub photos: BasisPhotos,
    pub basis: Basis,
}

impl RelitBasis {
    /// Photographs the scene under the basis `(sh_order, lights)`.
    ///
    /// # Errors
    /// A basis the relighting plan cannot express.
    pub fn new(
        ctx: &Ctx,
        sh_order: Option<usize>,
        lights: Vec<LocalLight>,
        work: usize,
    ) -> anyhow::Result<Self> {
        let set = SetSpec {
            name: "report".into(),
            sh_order,
            lights: lights.clone(),
            uniform: false,
            olat: false,
        }
        .build(&ctx.stage);
        let cb = CaptureBasis::new(&ctx.stage, set)?;
        let imgs = photographs(&ctx.scene, &ctx.stage, &cb.set, &ctx.olat);
        let photos = BasisPhotos {
            width: ctx.olat.width,
            height: ctx.olat.height,
            photos: imgs
                .iter()
                .map(|i| PhotoData::F32(i.data.iter().flatten().copied().collect()))
                .collect(),
        };
        let basis = Basis::new(BasisConfig { sh_order, lights }, work, (work / 2).max(1));
        Ok(Self {
            sh_order,
            plan: cb.plan,
            photos,
            basis,
        })
    }

    /// Exact fit of `em` in `space` with this basis (or `basis`, another resolution of it).
    #[must_use]
    pub fn fit_with(basis: &Basis, em: &EnvMap, space: Space) -> (Factorization, Vec<f64>) {
        let f = basis.factorize(em);
        let x = fit(
            &basis.problem(&f, space),
            Solver::Exact,
            DEFAULT_W_MAX,
            NmSettings::default(),
        )
        .x;
        (f, x)
    }

    /// Per-photograph coefficients of a fit.
    #[must_use]
    pub fn coefs(&self, f: &Factorization, x: &[f64]) -> Vec<[f32; 3]> {
        self.plan
            .coefficients(&f.sh, &f.energies, x, self.sh_order.is_some())
    }

    /// The relit image for coefficients `c`, with photographs `photos` (default: this basis's f32).
    ///
    /// # Errors
    /// Kernel size mismatches.
    pub fn image_with(&self, photos: &BasisPhotos, c: &[[f32; 3]]) -> anyhow::Result<Image> {
        let mut out = vec![0.0f32; photos.width * photos.height * 3];
        relight(photos, c, &mut out)?;
        Ok(to_image(photos.width, photos.height, &out))
    }

    /// Fits `em` in the glossy space and relights.
    ///
    /// # Errors
    /// Kernel size mismatches.
    pub fn relit(&self, em: &EnvMap) -> anyhow::Result<Image> {
        let (f, x) = Self::fit_with(&self.basis, em, Space::Glossy);
        self.image_with(&self.photos, &self.coefs(&f, &x))
    }
}

fn to_image(width: usize, height: usize, v: &[f32]) -> Image {
    Image {
        width,
        height,
        data: v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
    }
}

/// The SH order of the paper's split for budget `n`: the largest with `(order+1)² ≤ n/2`.
fn split_order(n: usize) -> usize {
    largest_order_within((n / 2).max(1)).unwrap_or(0)
}

/// The EMs at the working resolution (what a fit sees; downsampling the source map is excluded
/// from the fit times).
fn work_ems(ctx: &Ctx) -> Vec<EnvMap> {
    ctx.ems
        .iter()
        .map(|(_, m)| m.downsample(WORK, WORK / 2))
        .collect()
}

fn series(name: &str, points: Vec<(f64, f64)>) -> Series {
    Series {
        name: name.into(),
        points,
    }
}

fn plot(title: &str, x: &str, y: &str, log_x: bool, log_y: bool, series: Vec<Series>) -> Plot {
    Plot {
        title: title.into(),
        x_label: x.into(),
        y_label: y.into(),
        log_x,
        log_y,
        caption: String::new(),
        series,
    }
}

/// Relative error in the four spaces (em, diffuse, glossy, relit) against one knob, log error axis.
fn spaces_plot(title: &str, x: &str, pts: [Vec<(f64, f64)>; 4]) -> Plot {
    let series = ["em", "diffuse", "glossy", "relit"]
        .into_iter()
        .zip(pts)
        .map(|(n, p)| series(n, p))
        .collect();
    plot(title, x, "relative error", false, true, series)
}

/// Mean errors over the EMs of a fitter, and the median fit time (factorise + fit, working res).
fn fitter_stats(
    ctx: &Ctx,
    fitter: &Fitter,
    works: &[EnvMap],
) -> ([f64; 3], [f64; 3], [f64; 3], f64) {
    let reps: Vec<_> = works.iter().map(|m| fitter.report(m)).collect();
    let pick = |g: &dyn Fn(&crate::method::FitReport) -> crate::method::Errors| -> [f64; 3] {
        let e: Vec<_> = reps.iter().map(g).collect();
        [
            mean(&e.iter().map(|e| e.em).collect::<Vec<_>>()),
            mean(&e.iter().map(|e| e.diffuse).collect::<Vec<_>>()),
            mean(&e.iter().map(|e| e.glossy).collect::<Vec<_>>()),
        ]
    };
    let fitted = pick(&|r| r.rms.fitted);
    let sh = pick(&|r| r.rms.sh_only);
    let lo = pick(&|r| r.rms.local_only);
    let t = mean(
        &works
            .iter()
            .map(|m| time_ms(ctx.reps, || fitter.fit_only(m)))
            .collect::<Vec<_>>(),
    );
    (fitted, sh, lo, t)
}

/// Mean relit errors of `relume eval` over the EMs: (sh_only, local_only, fitted).
fn eval_stats(ctx: &Ctx, s: &EvalSettings) -> anyhow::Result<[f64; 3]> {
    let mut v = [vec![], vec![], vec![]];
    for (_, em) in &ctx.ems {
        let (r, _) = evaluate(&ctx.scene, &ctx.stage, &ctx.olat, em, s)?;
        v[0].push(r.relit.sh_only.rmse);
        v[1].push(r.relit.local_only.rmse);
        v[2].push(r.relit.fitted.rmse);
    }
    Ok([mean(&v[0]), mean(&v[1]), mean(&v[2])])
}

/// Relit error of every row of `relume eval` (means over the EMs) at N = 10, 15, 20, 25: the
/// baselines, the paper's fit, the default fit and each basis's ceiling, noise-free or with the
/// stated camera sensor (issue 17).
fn ceiling_table(ctx: &Ctx, noise: bool) -> anyhow::Result<Table> {
    let cols = [
        "N",
        "sh_only",
        "local_only",
        "paper fit",
        "default fit",
        "ceiling",
        "sh_only ceiling",
        "local_only ceiling",
        "local band",
        "local band ceiling",
        "sh first-N",
        "sh first-N joint",
        "sh first-N ceiling",
    ];
    let mut t = Table::new(
        &format!(
            "Relit error (relative RMSE, mean over the EMs) with each basis's ceiling (least squares of its photographs against the ground truth), {}. {}",
            if noise {
                "camera noise: 12-bit, full well 10000 e-, read noise 10 e-, all-on frame at 80% of full well"
            } else {
                "noise-free"
            },
            ctx.caption()
        ),
        &cols,
    );
    for n in [10, 15, 20, 25] {
        let s = EvalSettings {
            budget: n,
            noise: noise.then(crate::sim::render::SensorNoise::default),
            ..EvalSettings::default()
        };
        let mut v = vec![vec![]; 12];
        for (_, em) in &ctx.ems {
            let (r, _) = evaluate(&ctx.scene, &ctx.stage, &ctx.olat, em, &s)?;
            let x = &r.relit;
            for (i, sc) in [
                &x.sh_only,
                &x.local_only,
                &x.paper,
                &x.fitted,
                &x.oracle,
                &x.sh_only_oracle,
                &x.local_only_oracle,
                &x.local_band,
                &x.local_band_oracle,
                &x.sh_first_n,
                &x.sh_first_n_joint,
                &x.sh_first_n_oracle,
            ]
            .into_iter()
            .enumerate()
            {
                v[i].push(sc.rmse);
            }
        }
        let mut row = vec![n.to_string()];
        row.extend(v.iter().map(|c| num(mean(c))));
        t.push(row);
    }
    Ok(t)
}

/// A row of section 1's tables: budget, split `m+l`, EM/diffuse/glossy errors, relit error, fit ms.
fn split_row(n: usize, o: usize, nl: usize, e: [f64; 3], relit: f64, ms: f64) -> Vec<String> {
    vec![
        n.to_string(),
        format!("{}+{}", num_coeffs(o), nl),
        num(e[0]),
        num(e[1]),
        num(e[2]),
        num(relit),
        num(ms),
    ]
}

/// Error vs budget N at the paper's split, with a knee per error column, and its plot points.
fn budget_sweep(
    ctx: &Ctx,
    works: &[EnvMap],
    cols: &[&str],
) -> anyhow::Result<(Table, [Points; 4])> {
    let ns: Vec<usize> = if ctx.quick {
        vec![10, 15, 20, 25]
    } else {
        (10..=25).collect()
    };
    let mut t = Table::new(
        &format!(
            "Error vs budget N (paper's split: SH order with (o+1)² ≤ N/2). {}",
            ctx.caption()
        ),
        cols,
    );
    let mut pts: [Vec<(f64, f64)>; 4] = Default::default();
    for &n in &ns {
        let o = split_order(n);
        let nl = n - num_coeffs(o);
        let fitter = Fitter::new(FitSettings {
            sh_order: o,
            n_lights: nl,
            ..FitSettings::default()
        });
        let (e, _, _, ms) = fitter_stats(ctx, &fitter, works);
        let r = eval_stats(
            ctx,
            &EvalSettings {
                budget: n,
                ..EvalSettings::default()
            },
        )?;
        t.push(split_row(n, o, nl, e, r[2], ms));
        if n % 5 == 0 {
            ctx.record_cost(super::across::CostPoint {
                family: "budget N (joint fit)".into(),
                name: format!("N = {n}"),
                relit: r[2],
                photos: n,
                fit_ms: ms,
                extra_ms: 0.0,
                static_subject: true,
            });
        }
        for (i, v) in [e[0], e[1], e[2], r[2]].into_iter().enumerate() {
            pts[i].push((n as f64, v));
        }
    }
    for c in ["em", "diffuse", "glossy", "relit"] {
        t.knee(c);
    }
    Ok((t, pts))
}

/// Every SH/local split at N = 20 (orders 0 to 3), then SH-only (16) and local-only (20) rows, and
/// the plot points against the SH share.
fn split_sweep(ctx: &Ctx, works: &[EnvMap], cols: &[&str]) -> anyhow::Result<(Table, [Points; 4])> {
    let n = 20;
    let mut t = Table::new(
        &format!(
            "Every SH/local split at N = 20, with SH-only and local-only. {}",
            ctx.caption()
        ),
        cols,
    );
    let mut pts: [Vec<(f64, f64)>; 4] = Default::default();
    let mut sh_lo = None;
    for o in 0..=3usize {
        let nl = n - num_coeffs(o);
        let fitter = Fitter::new(FitSettings {
            sh_order: o,
            n_lights: nl,
            ..FitSettings::default()
        });
        let (e, sh, lo, ms) = fitter_stats(ctx, &fitter, works);
        let r = eval_stats(
            ctx,
            &EvalSettings {
                budget: n,
                sh_order: Some(o),
                ..EvalSettings::default()
            },
        )?;
        t.push(split_row(n, o, nl, e, r[2], ms));
        ctx.record_cost(super::across::CostPoint {
            family: "SH/local split at N = 20 (joint fit)".into(),
            name: format!("{}+{nl}", num_coeffs(o)),
            relit: r[2],
            photos: n,
            fit_ms: ms,
            extra_ms: 0.0,
            static_subject: true,
        });
        for (i, v) in [e[0], e[1], e[2], r[2]].into_iter().enumerate() {
            pts[i].push((num_coeffs(o) as f64, v));
        }
        if o == 2 {
            sh_lo = Some((sh, lo, r));
        }
    }
    if let Some((sh, lo, r)) = sh_lo {
        t.push(vec![
            n.to_string(),
            "sh-only 16".into(),
            num(sh[0]),
            num(sh[1]),
            num(sh[2]),
            num(r[0]),
            "-".into(),
        ]);
        t.push(vec![
            n.to_string(),
            "local-only 20".into(),
            num(lo[0]),
            num(lo[1]),
            num(lo[2]),
            num(r[1]),
            "-".into(),
        ]);
    }
    Ok((t, pts))
}

/// The split rows all cost N = 20: a note naming the best split per error column (instead of a
/// knee).
fn best_split_notes(t: &Table) -> Vec<String> {
    let mut notes = Vec::new();
    for c in ["em", "diffuse", "glossy", "relit"] {
        let v = t.column(c);
        if let Some((i, _)) = v
            .iter()
            .enumerate()
            .filter(|(_, x)| x.is_finite())
            .min_by(|a, b| a.1.total_cmp(b.1))
        {
            notes.push(format!("Best at N = 20 in `{c}`: {}.", t.rows[i][1]));
        }
    }
    notes
}

/// 1. Budget (Fig. 10) and split (Fig. 9).
///
/// # Errors
/// Evaluation errors.
pub fn budget(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "1. Budget and SH/local split (paper Figs. 9, 10)",
        "Fitted SH + local lights (exact solver, glossy objective, 12° lights, 64×32 working EM). Errors are means over the EMs; `relit` is `relume eval`'s relative RMSE of the default (joint) fit on the scene. `fit ms` = factorise + fit of one working-resolution EM (median), downsampling the source map excluded.",
    );
    let works = work_ems(ctx);
    let cols = ["N", "split", "em", "diffuse", "glossy", "relit", "fit ms"];
    let (t, pts) = budget_sweep(ctx, &works, &cols)?;
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "budget",
        spaces_plot("Error vs budget N", "N (photographs)", pts),
    )?);
    let (t, pts) = split_sweep(ctx, &works, &cols)?;
    sec.notes.extend(best_split_notes(&t));
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "split",
        spaces_plot(
            "Error vs SH share at N = 20",
            "SH coefficients m (N − m local lights)",
            pts,
        ),
    )?);
    sec.notes.push("1+19 is order 0 (the uniform light) plus 19 local lights; 25+0 exceeds N = 20 and is skipped.".into());
    sec.tables.push(ceiling_table(ctx, false)?);
    sec.tables.push(ceiling_table(ctx, true)?);
    sec.notes.push("`default fit` is the joint fit (every photograph's coefficient, prior calibrated on the photographs' Gram matrix); the gap between a fit and `ceiling` is what the fit loses, the gap between `ceiling` and the ground truth what the basis loses.".into());
    Ok(sec)
}

/// Nelder–Mead (PCA and EM objective) error, iterations and time per iteration cap on problem `p`,
/// beside the exact solver's (`e_ex`, `t_ex`); plot points against the cap and against time.
fn solver_cap_sweep(
    ctx: &Ctx,
    p: &LsProblem,
    e_ex: f64,
    t_ex: f64,
) -> (Table, [Points; 3], [Points; 3]) {
    let its: Vec<usize> = if ctx.quick {
        vec![1, 10, 100, 600]
    } else {
        vec![1, 2, 5, 10, 20, 50, 100, 200, 400, 600]
    };
    let nm = NmSettings::default();
    let mut t = Table::new(
        &format!(
            "EM `{}`: error vs iteration cap. {}",
            ctx.ems[0].0,
            ctx.caption()
        ),
        &[
            "max iterations",
            "NM-PCA err",
            "NM-PCA iters",
            "NM-PCA ms",
            "NM-EM err",
            "NM-EM iters",
            "NM-EM ms",
            "exact err",
            "exact ms",
        ],
    );
    let mut pi: [Vec<(f64, f64)>; 3] = Default::default();
    let mut pt: [Vec<(f64, f64)>; 3] = Default::default();
    for &k in &its {
        let s = NmSettings { max_iter: k, ..nm };
        let mut row = vec![k.to_string()];
        for (si, solver) in [Solver::NelderMead, Solver::NelderMeadEm]
            .into_iter()
            .enumerate()
        {
            let r = fit(p, solver, DEFAULT_W_MAX, s);
            let e = p.relative_error(&r.x);
            let ms = time_ms(ctx.reps, || fit(p, solver, DEFAULT_W_MAX, s));
            row.extend([num(e), r.iterations.to_string(), num(ms)]);
            pi[si].push((k as f64, e));
            pt[si].push((ms, e));
        }
        row.extend([num(e_ex), num(t_ex)]);
        pi[2].push((k as f64, e_ex));
        pt[2].push((t_ex, e_ex));
        t.push(row);
    }
    t.knee("NM-PCA err");
    t.knee("NM-EM err");
    (t, pi, pt)
}

/// Relative EM error of the three solvers against `x` (log-log), series in `[PCA, EM, exact]` order.
fn solver_plot(title: &str, x: &str, pts: [Points; 3]) -> Plot {
    let [a, b, c] = pts;
    plot(
        title,
        x,
        "relative EM error",
        true,
        true,
        vec![
            series("NM, PCA objective", a),
            series("NM, EM objective", b),
            series("exact", c),
        ],
    )
}

/// Convergence history of 600-iteration Nelder–Mead runs on `p` without early stop (each in its
/// own objective).
fn solver_history_plot(p: &LsProblem) -> Plot {
    let nm600 = NmSettings {
        max_iter: 600,
        tol_x: 0.0,
        tol_f: 0.0,
    };
    let h: Vec<Series> = [
        (Solver::NelderMead, "NM, PCA objective"),
        (Solver::NelderMeadEm, "NM, EM objective"),
    ]
    .into_iter()
    .map(|(s, n)| {
        series(
            n,
            fit(p, s, DEFAULT_W_MAX, nm600)
                .history
                .iter()
                .enumerate()
                .map(|(i, v)| ((i + 1) as f64, *v))
                .collect(),
        )
    })
    .collect();
    plot(
        "Best objective per iteration (600 iterations, no early stop)",
        "iteration",
        "objective (own space)",
        true,
        true,
        h,
    )
}

/// Every EM with each solver at the paper's 600 iterations (default tolerances): error and time.
fn solver_every_em(ctx: &Ctx, basis: &Basis, works: &[EnvMap]) -> Table {
    let nm = NmSettings::default();
    let mut t = Table::new(
        &format!(
            "Every EM at 600 iterations (default tolerances). {}",
            ctx.caption()
        ),
        &[
            "EM",
            "exact err",
            "exact ms",
            "NM-PCA err",
            "NM-PCA ms",
            "NM-EM err",
            "NM-EM ms",
        ],
    );
    for ((name, _), w) in ctx.ems.iter().zip(works) {
        let f = basis.factorize(w);
        let p = basis.problem(&f, Space::Em);
        let mut row = vec![name.clone()];
        for solver in [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm] {
            let r = fit(&p, solver, DEFAULT_W_MAX, nm);
            row.push(num(p.relative_error(&r.x)));
            row.push(num(time_ms(ctx.reps, || {
                fit(&p, solver, DEFAULT_W_MAX, nm)
            })));
        }
        t.push(row);
    }
    t
}

/// The note comparing the best Nelder–Mead error over all caps (table `caps`) with exact's.
fn solver_best_note(caps: &Table, e_ex: f64) -> String {
    let nm_best = [1usize, 4]
        .iter()
        .map(|&c| {
            caps.column(&caps.columns[c].clone())
                .into_iter()
                .fold(f64::INFINITY, f64::min)
        })
        .collect::<Vec<_>>();
    format!(
        "Best Nelder–Mead error over all caps: PCA {} / EM {}, vs exact {} ({} within {:.0}% of exact).",
        num(nm_best[0]),
        num(nm_best[1]),
        num(e_ex),
        if nm_best.iter().any(|&b| b <= e_ex * (1.0 + KNEE_TOLERANCE)) { "at least one is" } else { "neither is" },
        KNEE_TOLERANCE * 100.0
    )
}

/// 2. Solver (Fig. 4): exact vs Nelder–Mead (PCA and EM objective).
///
/// # Errors
/// None in practice (kept for uniformity).
pub fn solver(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "2. Solver: exact vs Nelder–Mead (paper Fig. 4)",
        "9 SH + 11 lights, objective in EM space (the paper's), 64×32 working EM. Error = relative EM-space error of the returned weights. Nelder–Mead from all ones with MATLAB defaults (tolX = tolF = 1e-4), capped at the given iteration count (the paper uses 600); `iters` = iterations actually run. Times include building the PCA objective (SVD).",
    );
    let works = work_ems(ctx);
    let basis = Basis::new(FitSettings::default().basis_config(), WORK, WORK / 2);
    let f = basis.factorize(&works[0]);
    let p = basis.problem(&f, Space::Em);
    let nm = NmSettings::default();
    let ex = fit(&p, Solver::Exact, DEFAULT_W_MAX, nm);
    let e_ex = p.relative_error(&ex.x);
    let t_ex = time_ms(ctx.reps, || fit(&p, Solver::Exact, DEFAULT_W_MAX, nm));
    let (t, pi, pt) = solver_cap_sweep(ctx, &p, e_ex, t_ex);
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "solver_iterations",
        solver_plot("Error vs iterations", "iteration cap", pi),
    )?);
    sec.plots.push(ctx.plot(
        "solver_time",
        solver_plot("Error vs time", "fit time, ms", pt),
    )?);
    sec.plots
        .push(ctx.plot("solver_history", solver_history_plot(&p))?);
    sec.tables.push(solver_every_em(ctx, &basis, &works));
    let note = solver_best_note(&sec.tables[0], e_ex);
    sec.notes.push(note);
    Ok(sec)
}

/// Mean relative RMSE of images `a` against `b`, pair by pair.
fn mean_rmse(a: &[Image], b: &[Image]) -> f64 {
    mean(
        &a.iter()
            .zip(b)
            .map(|(a, b)| relative_rmse(a, b))
            .collect::<Vec<_>>(),
    )
}

/// One working resolution of section 3, means over the EMs.
struct ResolutionRow {
    width: usize,
    basis_ms: f64,
    factorise_ms: f64,
    fit_ms: f64,
    glossy: f64,
    relit_vs_gt: f64,
}

/// Builds the 9+11 basis at working width `w`, times its factorisation and exact glossy fit of
/// every EM, and relights `rb`'s photographs with each fit: the row and the relit images.
fn measure_resolution(
    ctx: &Ctx,
    rb: &RelitBasis,
    lights: &[LocalLight],
    gts: &[Image],
    w: usize,
) -> anyhow::Result<(ResolutionRow, Vec<Image>)> {
    let t0 = Instant::now();
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: lights.to_vec(),
        },
        w,
        w / 2,
    );
    let basis_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut fact = vec![];
    let mut fitms = vec![];
    let mut gl = vec![];
    let mut gte = vec![];
    let mut im = vec![];
    for ((_, em), gt) in ctx.ems.iter().zip(gts) {
        fact.push(time_ms(ctx.reps, || basis.factorize(em)));
        let f = basis.factorize(em);
        let p = basis.problem(&f, Space::Glossy);
        fitms.push(time_ms(ctx.reps, || {
            fit(&p, Solver::Exact, DEFAULT_W_MAX, NmSettings::default())
        }));
        let x = fit(&p, Solver::Exact, DEFAULT_W_MAX, NmSettings::default()).x;
        gl.push(p.relative_error(&x));
        let img = rb.image_with(&rb.photos, &rb.coefs(&f, &x))?;
        gte.push(relative_rmse(&img, gt));
        im.push(img);
    }
    let row = ResolutionRow {
        width: w,
        basis_ms,
        factorise_ms: mean(&fact),
        fit_ms: mean(&fitms),
        glossy: mean(&gl),
        relit_vs_gt: mean(&gte),
    };
    Ok((row, im))
}

/// The working-resolution table (relit images compared with the finest's), with its knee, and the
/// plot points against factorisation time: `(vs finest, vs GT)`.
fn resolution_table(
    ctx: &Ctx,
    rows: &[ResolutionRow],
    imgs: &[Vec<Image>],
) -> (Table, Points, Points) {
    let finest = imgs.last().cloned().unwrap_or_default();
    let mut t = Table::new(
        &format!("Working resolution. {}", ctx.caption()),
        &[
            "working res",
            "basis ms",
            "factorise ms",
            "fit ms",
            "glossy",
            "relit vs finest",
            "relit vs GT",
        ],
    );
    let mut p1 = vec![];
    let mut p2 = vec![];
    for (r, im) in rows.iter().zip(imgs) {
        let d = mean_rmse(im, &finest);
        t.push(vec![
            format!("{}x{}", r.width, r.width / 2),
            num(r.basis_ms),
            num(r.factorise_ms),
            num(r.fit_ms),
            num(r.glossy),
            num(d),
            num(r.relit_vs_gt),
        ]);
        p1.push((r.factorise_ms, d));
        p2.push((r.factorise_ms, r.relit_vs_gt));
        ctx.record_cost(super::across::CostPoint {
            family: "EM working resolution (9+11, paper fit)".into(),
            name: format!("{}×{}", r.width, r.width / 2),
            relit: r.relit_vs_gt,
            photos: 20,
            fit_ms: r.factorise_ms + r.fit_ms,
            extra_ms: 0.0,
            static_subject: true,
        });
    }
    t.knee("relit vs GT");
    (t, p1, p2)
}

/// 3. EM working resolution: factorisation time vs error against the finest.
///
/// # Errors
/// Relight errors.
pub fn resolution(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "3. EM working resolution",
        "9+11, exact glossy fit at each working resolution. `basis ms` = building the EM-independent basis once (SH grid, light profiles, prefilters; cached across EMs and time steps); `factorise ms` = downsampling the source EM + SH projection + residual split (median, mean over EMs); `relit vs finest` = relative RMSE of the relit scene against the relit scene at the finest resolution; `relit vs GT` against the ground truth.",
    );
    let widths: Vec<usize> = if ctx.quick {
        vec![16, 32, 64, 128]
    } else {
        vec![32, 64, 128, 256, 512, 1024]
    };
    let lights = default_lights(11, DEFAULT_WIDTH_DEG);
    let rb = RelitBasis::new(ctx, Some(2), lights.clone(), WORK)?;
    let gts: Vec<Image> = ctx.ems.iter().map(|(_, m)| ctx.ground_truth(m)).collect();
    let mut rows = Vec::new();
    let mut imgs: Vec<Vec<Image>> = Vec::new();
    for &w in &widths {
        let (row, im) = measure_resolution(ctx, &rb, &lights, &gts, w)?;
        rows.push(row);
        imgs.push(im);
    }
    let (t, p1, p2) = resolution_table(ctx, &rows, &imgs);
    let within: Vec<&Vec<String>> = t
        .rows
        .iter()
        .filter(|r| r[5].parse::<f64>().is_ok_and(|v| v <= 0.01))
        .collect();
    if let Some(r) = within.first() {
        sec.notes.push(format!(
            "Smallest working resolution whose relit image is within 1% of the finest's: {}.",
            r[0]
        ));
    }
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "resolution",
        plot(
            "Factorisation time vs error",
            "factorise ms",
            "relative error",
            true,
            true,
            vec![series("relit vs finest", p1), series("relit vs GT", p2)],
        ),
    )?);
    if ctx.quick {
        sec.notes.push(
            "Quick mode: the EMs are 128×64 copies, so the finest working resolution is 128×64."
                .into(),
        );
    }
    Ok(sec)
}

/// Error vs the local lights' width (on the stage and in the fit), with a knee per error column,
/// and its plot points.
fn light_width_sweep(ctx: &Ctx, works: &[EnvMap]) -> anyhow::Result<(Table, [Points; 4])> {
    let ws: Vec<f64> = if ctx.quick {
        vec![6.0, 12.0, 24.0]
    } else {
        vec![4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0]
    };
    let mut t = Table::new(
        &format!("Error vs light width (narrowest first). {}", ctx.caption()),
        &["width deg", "em", "diffuse", "glossy", "relit"],
    );
    let mut pts: [Vec<(f64, f64)>; 4] = Default::default();
    for &w in &ws {
        let fitter = Fitter::new(FitSettings {
            width_deg: w,
            ..FitSettings::default()
        });
        let (e, _, _, _) = fitter_stats(ctx, &fitter, works);
        let r = eval_stats(
            ctx,
            &EvalSettings {
                budget: 20,
                width_deg: w,
                ..EvalSettings::default()
            },
        )?;
        t.push(vec![num(w), num(e[0]), num(e[1]), num(e[2]), num(r[2])]);
        for (i, v) in [e[0], e[1], e[2], r[2]].into_iter().enumerate() {
            pts[i].push((w, v));
        }
    }
    for c in ["em", "diffuse", "glossy", "relit"] {
        t.knee(c);
    }
    Ok((t, pts))
}

/// The default 11-light hemisphere layout rotated about +Y by `deg` degrees.
fn shifted_lights(deg: f64) -> Vec<LocalLight> {
    let rot = glam::DMat3::from_rotation_y(deg.to_radians());
    default_lights(11, DEFAULT_WIDTH_DEG)
        .into_iter()
        .map(|mut l| {
            l.dir = (rot * l.dir).normalize();
            l
        })
        .collect()
}

/// Errors with the light layout shifted (shown on the stage and assumed by the fit), and the relit
/// images' change against the unshifted layout; plot points `(vs GT, change)`.
fn light_shift_sweep(ctx: &Ctx, works: &[EnvMap]) -> anyhow::Result<(Table, [Points; 2])> {
    let shifts: Vec<f64> = if ctx.quick {
        vec![0.0, 5.0]
    } else {
        vec![0.0, 2.0, 5.0, 10.0, 16.0]
    };
    let mut t = Table::new(
        &format!(
            "Shifted light positions (layout rotated about +Y). {}",
            ctx.caption()
        ),
        &[
            "shift deg",
            "em",
            "diffuse",
            "glossy",
            "relit vs GT",
            "relit change",
        ],
    );
    let gts: Vec<Image> = ctx.ems.iter().map(|(_, m)| ctx.ground_truth(m)).collect();
    let mut base: Vec<Image> = vec![];
    let mut pts: [Vec<(f64, f64)>; 2] = Default::default();
    for &s in &shifts {
        let lights = shifted_lights(s);
        let fitter = Fitter::new(FitSettings {
            lights: Some(lights.clone()),
            ..FitSettings::default()
        });
        let (e, _, _, _) = fitter_stats(ctx, &fitter, works);
        let rb = RelitBasis::new(ctx, Some(2), lights, WORK)?;
        let imgs: Vec<Image> = works
            .iter()
            .map(|m| rb.relit(m))
            .collect::<anyhow::Result<_>>()?;
        let gte = mean_rmse(&imgs, &gts);
        if base.is_empty() {
            base = imgs.clone();
        }
        let ch = mean_rmse(&imgs, &base);
        t.push(vec![
            num(s),
            num(e[0]),
            num(e[1]),
            num(e[2]),
            num(gte),
            num(ch),
        ]);
        pts[0].push((s, gte));
        pts[1].push((s, ch));
    }
    Ok((t, pts))
}

/// 4. Local-light width and placement (Fig. 11).
///
/// # Errors
/// Evaluation errors.
pub fn lights(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "4. Local-light width and placement (paper Fig. 11)",
        "9+11 at N = 20. Width: the Gaussian local lights' angular width, used both on the stage and in the fit (`relit` from `relume eval`). Placement: the hemisphere layout rotated about +Y by a few degrees (the stage shows, and the fit assumes, the rotated lights); `relit change` = relative RMSE between the relit images of the shifted and the unshifted layout.",
    );
    let works = work_ems(ctx);
    let (t, pts) = light_width_sweep(ctx, &works)?;
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "light_width",
        spaces_plot("Error vs local-light width", "width, degrees", pts),
    )?);
    let (t, pts) = light_shift_sweep(ctx, &works)?;
    sec.tables.push(t);
    let [a, b] = pts;
    sec.plots.push(ctx.plot(
        "light_shift",
        plot(
            "Robustness to shifted light positions",
            "layout rotation, degrees",
            "relative error",
            false,
            false,
            vec![series("relit vs GT", a), series("relit change vs 0°", b)],
        ),
    )?);
    Ok(sec)
}

/// 16-bit integer photographs with a per-photograph scale and offset (`v ≈ offset + scale · q`).
pub struct U16Photos {
    pub width: usize,
    pub height: usize,
    pub photos: Vec<(Vec<u16>, f32, f32)>,
}

impl U16Photos {
    /// Quantises f32 photographs.
    #[must_use]
    pub fn quantize(p: &BasisPhotos) -> Self {
        let photos = p
            .photos
            .iter()
            .map(|ph| {
                let v: Vec<f32> = match ph {
                    PhotoData::F32(v) => v.clone(),
                    PhotoData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
                };
                let lo = v.iter().copied().fold(f32::INFINITY, f32::min).min(0.0);
                let hi = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let scale = if hi > lo { (hi - lo) / 65535.0 } else { 1.0 };
                let q = v
                    .iter()
                    .map(|&x| ((x - lo) / scale).round().clamp(0.0, 65535.0) as u16)
                    .collect();
                (q, scale, lo)
            })
            .collect();
        Self {
            width: p.width,
            height: p.height,
            photos,
        }
    }

    /// Bytes read by one relight.
    #[must_use]
    pub fn bytes(&self) -> usize {
        self.photos.iter().map(|p| p.0.len() * 2).sum()
    }

    /// `out = Σ_k c_k (offset_k + scale_k q_k)`, data-parallel over pixel chunks (the same chunking
    /// as the core's kernel; a report-local kernel — the core has no integer path).
    pub fn relight(&self, coefs: &[[f32; 3]], out: &mut [f32]) {
        const CH: usize = 4096 * 3;
        let pre: Vec<([f32; 3], [f32; 3])> = self
            .photos
            .iter()
            .zip(coefs)
            .map(|((_, s, o), c)| {
                (
                    [c[0] * s, c[1] * s, c[2] * s],
                    [c[0] * o, c[1] * o, c[2] * o],
                )
            })
            .collect();
        let konst: [f32; 3] = pre.iter().fold([0.0; 3], |a, (_, k)| {
            [a[0] + k[0], a[1] + k[1], a[2] + k[2]]
        });
        out.par_chunks_mut(CH).enumerate().for_each(|(ci, o)| {
            for px in o.chunks_exact_mut(3) {
                px.copy_from_slice(&konst);
            }
            let off = ci * CH;
            for ((q, _, _), (c, _)) in self.photos.iter().zip(&pre) {
                let x = &q[off..off + o.len()];
                for (px, xs) in o.chunks_exact_mut(3).zip(x.chunks_exact(3)) {
                    px[0] += c[0] * f32::from(xs[0]);
                    px[1] += c[1] * f32::from(xs[1]);
                    px[2] += c[2] * f32::from(xs[2]);
                }
            }
        });
    }
}

/// Synthetic basis photographs for kernel timings (the benchmarks use the same).
fn synthetic(w: usize, h: usize, n: usize) -> (BasisPhotos, Vec<[f32; 3]>) {
    crate::relight::synthetic_basis(w, h, n)
}

fn kernel_size(ctx: &Ctx) -> (usize, usize, usize) {
    if ctx.quick {
        (320, 240, 20)
    } else {
        (1920, 1080, 20)
    }
}

/// 5. Precision of the basis photographs.
///
/// # Errors
/// f16 overflow or kernel errors.
pub fn precision(ctx: &Ctx) -> anyhow::Result<Section> {
    let (w, h, n) = kernel_size(ctx);
    let mut sec = Section::new(
        "5. Precision of the basis photographs",
        &format!("9+11 photographs of the scene stored as f32, f16 (the core's kernel) and 16-bit integers with a per-photograph scale and offset (a report-local kernel). `err vs f64` = relative RMSE of the relit scene against an f64 relight of the f32 photographs (mean over EMs); `relit vs GT` against the ground truth. Frame time, bandwidth and memory on synthetic photographs at {w}×{h}, N = {n}."),
    );
    let rb = RelitBasis::new(ctx, Some(2), default_lights(11, DEFAULT_WIDTH_DEG), WORK)?;
    let p16 = rb.photos.to_f16().context("f16 basis")?;
    let pu = U16Photos::quantize(&rb.photos);
    let works = work_ems(ctx);
    let mut err = [vec![], vec![], vec![]];
    let mut gte = [vec![], vec![], vec![]];
    for ((_, em), wm) in ctx.ems.iter().zip(&works) {
        let (f, x) = RelitBasis::fit_with(&rb.basis, wm, Space::Glossy);
        let c = rb.coefs(&f, &x);
        let r64 = relight_reference(&rb.photos, &c);
        let reference = Image {
            width: rb.photos.width,
            height: rb.photos.height,
            data: r64
                .chunks_exact(3)
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect(),
        };
        let i32_ = rb.image_with(&rb.photos, &c)?;
        let i16_ = rb.image_with(&p16, &c)?;
        let mut o = vec![0.0f32; rb.photos.width * rb.photos.height * 3];
        pu.relight(&c, &mut o);
        let iu = to_image(rb.photos.width, rb.photos.height, &o);
        // The f64 reference itself, compared exactly in f64 for f32 (f32 rounding of the reference
        // would otherwise dominate the f32 error).
        let rel64 = |img: &Image| -> f64 {
            let (mut a, mut b) = (0.0f64, 0.0f64);
            for (p, q) in img.data.iter().flatten().zip(&r64) {
                a += (f64::from(*p) - q) * (f64::from(*p) - q);
                b += q * q;
            }
            if b > 0.0 {
                (a / b).sqrt()
            } else {
                a.sqrt()
            }
        };
        let gt = ctx.ground_truth(em);
        for (i, img) in [&i32_, &i16_, &iu].into_iter().enumerate() {
            err[i].push(rel64(img));
            gte[i].push(relative_rmse(img, &gt));
        }
        let _ = reference;
    }
    let (sp, coefs) = synthetic(w, h, n);
    let sp16 = sp.to_f16()?;
    let spu = U16Photos::quantize(&sp);
    let mut out = vec![0.0f32; w * h * 3];
    let t32 = time_ms(ctx.reps, || relight(&sp, &coefs, &mut out));
    let t16 = time_ms(ctx.reps, || relight(&sp16, &coefs, &mut out));
    let tu = time_ms(ctx.reps, || spu.relight(&coefs, &mut out));
    let out_bytes = w * h * 3 * 4;
    let mut t = Table::new(
        &format!("Precision (cheapest first). {}", ctx.caption()),
        &[
            "precision",
            "bytes/sample",
            "basis MB",
            "frame ms",
            "GB/s",
            "err vs f64",
            "relit vs GT",
        ],
    );
    let rows = [
        ("u16+scale", 2usize, spu.bytes(), tu, 2usize),
        ("f16", 2, sp16.bytes(), t16, 1),
        ("f32", 4, sp.bytes(), t32, 0),
    ];
    for (name, b, bytes, ms, i) in rows {
        t.push(vec![
            name.into(),
            b.to_string(),
            num(bytes as f64 / 1e6),
            num(ms),
            num((bytes + out_bytes) as f64 / (ms * 1e-3) / 1e9),
            format!("{:.3e}", mean(&err[i])),
            num(mean(&gte[i])),
        ]);
    }
    t.knee("relit vs GT");
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "precision",
        plot(
            "Relight error vs frame time",
            "frame ms",
            "relative error vs f64 relight",
            false,
            true,
            vec![
                series("u16+scale", vec![(tu, mean(&err[2]))]),
                series("f16", vec![(t16, mean(&err[1]))]),
                series("f32", vec![(t32, mean(&err[0]))]),
            ],
        ),
    )?);
    Ok(sec)
}

/// Per-step fitting problems of an EM track at the working resolution.
struct Track {
    name: String,
    facts: Vec<Factorization>,
    problems: Vec<crate::factor::LsProblem>,
}

fn track(basis: &Basis, name: &str, maps: &[(&EnvMap, usize)], yaw_per_step: f64) -> Track {
    let rems: Vec<RotatingEm> = maps
        .iter()
        .map(|(m, _)| RotatingEm::new(basis, m))
        .collect();
    let mut facts = vec![];
    let mut problems = vec![];
    let mut step = 0usize;
    for (mi, (_, steps)) in maps.iter().enumerate() {
        for _ in 0..*steps {
            let rot = to_mat3(&euler_deg(step as f64 * yaw_per_step, 0.0, 0.0));
            let f = rems[mi].factorize(basis, &rot);
            problems.push(basis.problem(&f, Space::Glossy));
            facts.push(f);
            step += 1;
        }
    }
    Track {
        name: name.into(),
        facts,
        problems,
    }
}

/// 6. Temporal regularisation: flicker vs accuracy for a range of λ.
///
/// # Errors
/// Relight errors.
pub fn temporal(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "6. Temporal regularisation",
        "9+11, glossy objective, 64×32. For each λ (dimensionless, see `relume::temporal`): the causal filter (live) and the whole-sequence smoother (offline). `w flicker` = mean ‖x_t − x_{t−1}‖; `img change` = mean relative RMSE between consecutive relit frames of the scene; `glossy err` = mean relative glossy error of the step's fit. Rows run from the most smoothing to none, so the knee of `glossy err` is the **largest λ** whose error is within 5% of the best.",
    );
    let rb = RelitBasis::new(ctx, Some(2), default_lights(11, DEFAULT_WIDTH_DEG), WORK)?;
    let steps = if ctx.quick { 12 } else { 48 };
    let a = &ctx.ems[0];
    let b = &ctx.ems[1 % ctx.ems.len()];
    let tracks = [
        track(
            &rb.basis,
            &format!("rotating `{}` (4°/step)", a.0),
            &[(&a.1, steps)],
            4.0,
        ),
        track(
            &rb.basis,
            &format!(
                "cut `{}` → `{}` at step {} (1°/step spin)",
                a.0,
                b.0,
                steps / 2
            ),
            &[(&a.1, steps / 2), (&b.1, steps - steps / 2)],
            1.0,
        ),
    ];
    let mut lambdas: Vec<f64> = if ctx.quick {
        vec![0.0, 1.0, 10.0]
    } else {
        vec![0.0, 0.01, 0.1, 1.0, 10.0, 100.0]
    };
    lambdas.reverse();
    for (ti, tr) in tracks.iter().enumerate() {
        let qs: Vec<_> = tr
            .problems
            .iter()
            .map(crate::factor::LsProblem::normal)
            .collect();
        let mut t = Table::new(
            &format!("{} — {} steps. {}", tr.name, tr.facts.len(), ctx.caption()),
            &[
                "λ",
                "causal w flicker",
                "causal img change",
                "causal glossy err",
                "smoother w flicker",
                "smoother img change",
                "smoother glossy err",
            ],
        );
        let mut pts: [Vec<(f64, f64)>; 2] = Default::default();
        for &lam in &lambdas {
            let mut cf = CausalFit::new(lam, DEFAULT_W_MAX);
            let xc: Vec<Vec<f64>> = qs.iter().map(|q| cf.step(q).x).collect();
            let xs = smooth_sequence(
                &qs,
                SmootherSettings {
                    lambda: lam,
                    w_max: DEFAULT_W_MAX,
                    ..SmootherSettings::default()
                },
            )
            .x;
            let mut row = vec![num(lam)];
            for (mi, x) in [&xc, &xs].into_iter().enumerate() {
                let imgs: Vec<Image> = tr
                    .facts
                    .iter()
                    .zip(x)
                    .map(|(f, xt)| rb.image_with(&rb.photos, &rb.coefs(f, xt)))
                    .collect::<anyhow::Result<_>>()?;
                let change = mean(
                    &imgs
                        .windows(2)
                        .map(|w| relative_rmse(&w[1], &w[0]))
                        .collect::<Vec<_>>(),
                );
                let err = mean(
                    &tr.problems
                        .iter()
                        .zip(x)
                        .map(|(p, xt)| p.relative_error(xt))
                        .collect::<Vec<_>>(),
                );
                row.extend([num(weight_flicker(x)), num(change), num(err)]);
                pts[mi].push((change, err));
            }
            t.push(row);
        }
        t.knee("causal glossy err");
        t.knee("smoother glossy err");
        sec.tables.push(t);
        let [c, s] = pts;
        sec.plots.push(ctx.plot(
            &format!("temporal_{ti}"),
            plot(
                &format!("Flicker vs accuracy: {}", tr.name),
                "mean image change per step",
                "mean glossy error",
                false,
                false,
                vec![series("causal", c), series("smoother", s)],
            ),
        )?);
    }
    sec.notes.push("The image change at λ = 0 includes the true change of the lighting (the EM turns or cuts); smoothing lowers it by lagging or blending the fit, which the glossy error measures.".into());
    Ok(sec)
}

/// A STREAM-like triad `a = b + s·c` over rayon chunks: (array length, median ms, GB/s moved).
fn triad(ctx: &Ctx) -> (usize, f64, f64) {
    let len = if ctx.quick { 1 << 20 } else { 32 << 20 };
    let bv: Vec<f32> = (0..len).map(|i| (i % 97) as f32).collect();
    let cv: Vec<f32> = (0..len).map(|i| (i % 89) as f32).collect();
    let mut av = vec![0.0f32; len];
    let chunk = 1 << 16;
    let t_triad = time_ms(ctx.reps.max(3), || {
        av.par_chunks_mut(chunk)
            .zip(bv.par_chunks(chunk))
            .zip(cv.par_chunks(chunk))
            .for_each(|((a, b), c)| {
                for i in 0..a.len() {
                    a[i] = b[i] + 1.5 * c[i];
                }
            });
    });
    let gbps = (3 * len * 4) as f64 / (t_triad * 1e-3) / 1e9;
    (len, t_triad, gbps)
}

/// The relight kernel on synthetic f32 and f16 photographs against the triad measured first.
fn kernel_table(ctx: &Ctx) -> anyhow::Result<Table> {
    let (w, h, n) = kernel_size(ctx);
    let (len, t_triad, triad) = triad(ctx);
    let (sp, coefs) = synthetic(w, h, n);
    let sp16 = sp.to_f16()?;
    let mut out = vec![0.0f32; w * h * 3];
    let mut t = Table::new(
        &format!(
            "Relight kernel at {w}×{h}, N = {n}, vs triad ({} MiB arrays). {}",
            (4 * len) >> 20,
            ctx.caption()
        ),
        &["kernel", "ms/frame", "GB/s", "fraction of triad", "fps"],
    );
    t.push(vec![
        "triad".into(),
        num(t_triad),
        num(triad),
        "1".into(),
        "-".into(),
    ]);
    for (name, p) in [("relight f32", &sp), ("relight f16", &sp16)] {
        let ms = time_ms(ctx.reps.max(3), || relight(p, &coefs, &mut out));
        let gb = (p.bytes() + w * h * 12) as f64 / (ms * 1e-3) / 1e9;
        t.push(vec![
            name.into(),
            num(ms),
            num(gb),
            num(gb / triad),
            num(1e3 / ms),
        ]);
    }
    Ok(t)
}

/// The simulator-cost configurations: no effect, each effect alone, and the scene's own list
/// (motion off throughout).
fn effect_configs(listed: Effects) -> [(&'static str, Effects); 7] {
    let none = Effects {
        noise: false,
        motion: false,
        exposure: false,
        ..Effects::default()
    };
    let listed = Effects {
        motion: false,
        ..listed
    };
    [
        ("none", none),
        (
            "shadows",
            Effects {
                shadows: true,
                ..none
            },
        ),
        (
            "specular",
            Effects {
                specular: true,
                ..none
            },
        ),
        (
            "subsurface",
            Effects {
                subsurface: true,
                ..none
            },
        ),
        (
            "interreflection (4 samples) + shadows",
            Effects {
                interreflection: true,
                shadows: true,
                ..none
            },
        ),
        (
            "antialias (4 rays per pixel)",
            Effects {
                antialias: true,
                ..none
            },
        ),
        ("the scene's list", listed),
    ]
}

/// Time to render the scene's OLAT stack at a small size with each effect configuration.
fn simulator_cost_table(ctx: &Ctx) -> Table {
    let res = if ctx.quick { 12 } else { 32 };
    let mut s0 = ctx.scene.clone();
    s0.camera.width = res;
    s0.camera.height = res;
    let mut t = Table::new(
        &format!(
            "OLAT stack of `{}` at {res}×{res} px, {} LEDs. {}",
            ctx.scene.name,
            ctx.stage.len(),
            ctx.caption()
        ),
        &["effects", "ms", "µs per LED·pixel", "vs none"],
    );
    let mut base = f64::NAN;
    for (name, e) in effect_configs(ctx.scene.effects) {
        let mut s = s0.clone();
        s.effects = e;
        s.interreflection.samples = 4;
        s.antialias.samples = 4;
        let ms = time_ms(ctx.reps, || {
            Renderer::new(&s, &ctx.stage, 0.0).render_olat()
        });
        if base.is_nan() {
            base = ms;
        }
        t.push(vec![
            name.into(),
            num(ms),
            num(ms * 1e3 / (res * res * ctx.stage.len()) as f64),
            num(ms / base),
        ]);
    }
    t
}

/// 7. Throughput: relight vs triad, simulator cost by effect, pipeline fps by sink.
///
/// # Errors
/// Capture or pipeline errors.
pub fn throughput(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "7. Throughput",
        "Relighting reads every basis photograph once, so its limit is memory bandwidth: it is compared with a STREAM-like triad `a = b + s·c` measured in the same run (bytes moved / time; arrays far larger than the caches in the full report). Simulator cost: rendering the scene's OLAT stack with each effect alone. Pipeline: `relume process` on a capture recorded by the simulator into a temporary directory.",
    );
    sec.tables.push(kernel_table(ctx)?);
    sec.tables.push(simulator_cost_table(ctx));
    match pipeline_fps(ctx) {
        Ok(t) => sec.tables.push(t),
        Err(e) => sec.notes.push(format!("Pipeline fps not measured: {e:#}")),
    }
    // Issue 15: what accuracy costs in time (src/report/pareto.rs).
    match super::pareto::section_parts(ctx) {
        Ok((t, plot)) => {
            sec.tables.push(t);
            sec.plots.push(plot);
        }
        Err(e) => sec
            .notes
            .push(format!("Accuracy-cost plot not measured: {e:#}")),
    }
    Ok(sec)
}

fn pipeline_fps(ctx: &Ctx) -> anyhow::Result<Table> {
    use crate::process::{
        build_and_run, BasisCfg, EnvCfg, OutputCfg, Overrides, RunFile, SourceCfg,
    };
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!("relume-report-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = (|| -> anyhow::Result<Table> {
        let set = SetSpec::load("9+11")?.build(&ctx.stage);
        let cycles = if ctx.quick { 2 } else { 6 };
        let spec = crate::sim::capture::CaptureSpec {
            frames: (cycles * set.conditions.len()) as u64,
            ..Default::default()
        };
        let rec = dir.join("capture");
        crate::sim::capture::write_capture(&ctx.scene, &ctx.stage, &set, &spec, &rec)?;
        let mut t = Table::new(
            &format!("`relume process` on a recorded capture ({} frames, {} steps of 9+11, {}×{} px, offline, 2 workers; wall time includes loading the EM file and building the basis). {}", spec.frames, cycles, ctx.scene.camera.width, ctx.scene.camera.height, ctx.machine.line(ctx.reps.clamp(1, 3))),
            &["sink", "wall ms", "input fps", "output fps", "written"],
        );
        for (name, sink) in [
            ("exr", format!("exr:{}", dir.join("exr").display())),
            ("png", format!("png:{}", dir.join("png").display())),
            ("y4m", format!("y4m:{}", dir.join("out.y4m").display())),
        ] {
            let mut walls = vec![];
            let mut last = None;
            for _ in 0..ctx.reps.clamp(1, 3) {
                let run = RunFile {
                    source: SourceCfg {
                        recording: Some(rec.clone()),
                        ..SourceCfg::default()
                    },
                    basis: BasisCfg {
                        stage: ctx.stage_name.clone(),
                        conditions: "9+11".into(),
                    },
                    env: EnvCfg {
                        file: Some(ctx.em_paths[0].clone()),
                        ..EnvCfg::default()
                    },
                    output: OutputCfg {
                        sink: sink.parse().map_err(anyhow::Error::msg)?,
                        ..OutputCfg::default()
                    },
                    ..RunFile::default()
                };
                let t0 = Instant::now();
                let o = build_and_run(
                    run,
                    &dir.join("report-run.toml"),
                    &Overrides::default(),
                    relume_pipeline::run::StopFlag::new(),
                )?;
                walls.push(t0.elapsed().as_secs_f64() * 1e3);
                last = Some(o.summary);
            }
            let ms = super::median(&mut walls);
            let s = last.context("no run")?;
            t.push(vec![
                name.into(),
                num(ms),
                num(s.input_frames as f64 / (ms * 1e-3)),
                num(s.output_frames as f64 / (ms * 1e-3)),
                s.output_frames.to_string(),
            ]);
        }
        Ok(t)
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
