//! Report section 6, temporal regularisation: weight flicker, image change and accuracy of the
//! causal filter and of the whole-sequence smoother over a range of λ, on a rotating EM and on a
//! cut between two EMs.

use super::common::{plot, series, RelitBasis, WORK};
use super::{mean, num, Ctx, Section, Table};
use crate::envmap::EnvMap;
use crate::factor::{Basis, Factorization, Space};
use crate::lights::default_lights;
use crate::method::{DEFAULT_WIDTH_DEG, DEFAULT_W_MAX};
use crate::rotation::{euler_deg, to_mat3, RotatingEm};
use crate::sim::image::{relative_rmse, Image};
use crate::temporal::{smooth_sequence, weight_flicker, CausalFit, SmootherSettings};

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
