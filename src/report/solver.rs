//! Report section 2, solver (paper Fig. 4): the exact solver against Nelder–Mead (PCA and EM
//! objectives) by iteration cap, Nelder–Mead's convergence, and every EM at 600 iterations.

use super::common::{plot, series, work_ems, Points, WORK};
use super::svg::{Plot, Series};
use super::{num, time_ms, Ctx, Section, Table, KNEE_TOLERANCE};
use crate::envmap::EnvMap;
use crate::factor::{Basis, LsProblem, Space};
use crate::fit::{fit, NmSettings, Solver};
use crate::method::{FitSettings, DEFAULT_W_MAX};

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
