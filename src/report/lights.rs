//! Report section 4, local lights (paper Fig. 11): error against the lights' angular width, and
//! robustness to a light layout rotated by a few degrees.

use super::common::{
    eval_stats, fitter_stats, mean_rmse, plot, series, spaces_plot, work_ems, Points, RelitBasis,
    WORK,
};
use super::{num, Ctx, Section, Table};
use crate::envmap::EnvMap;
use crate::lights::{default_lights, LocalLight};
use crate::method::{FitSettings, Fitter, DEFAULT_WIDTH_DEG};
use crate::sim::eval::EvalSettings;
use crate::sim::image::Image;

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
