//! Report section 3, EM working resolution: building the basis, factorising and fitting at each
//! working resolution, against the relit error relative to the finest resolution and to the
//! ground truth.

use super::common::{mean_rmse, plot, series, Points, RelitBasis, WORK};
use super::{mean, num, time_ms, Ctx, Section, Table};
use crate::factor::{Basis, BasisConfig, Space};
use crate::fit::{fit, NmSettings, Solver};
use crate::lights::{default_lights, LocalLight};
use crate::method::{DEFAULT_WIDTH_DEG, DEFAULT_W_MAX};
use crate::sim::image::{relative_rmse, Image};
use std::time::Instant;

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
