//! Report section 1, budget and SH/local split (paper Figs. 9, 10): error against the photograph
//! budget N at the paper's split, every split at N = 20, and each basis's ceiling, noise-free and
//! with camera noise.

use super::common::{eval_stats, fitter_stats, spaces_plot, work_ems, Points};
use super::{mean, num, Ctx, Section, Table};
use crate::envmap::EnvMap;
use crate::method::{FitSettings, Fitter};
use crate::sh::{largest_order_within, num_coeffs};
use crate::sim::eval::{evaluate, EvalSettings};

/// The SH order of the paper's split for budget `n`: the largest with `(order+1)² ≤ n/2`.
fn split_order(n: usize) -> usize {
    largest_order_within((n / 2).max(1)).unwrap_or(0)
}

/// Relit error of every row of `relume eval` (means over the EMs) at N = 10, 15, 20, 25: the
/// baselines, the paper's fit, the default fit and each basis's ceiling, noise-free or with the
/// stated camera sensor.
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
