//! "What accuracy costs in time" across the report: every section that measures a
//! configuration's relit error against the ground truth and its per-step cost records a
//! [`CostPoint`] ([`super::Ctx::record_cost`]): budget N (section 1), EM working resolution
//! (section 3), motion compensation on or off (section 9). After the sections run, [`section`]
//! puts them on one plot of relit error against modelled 1080p output fps, with the Pareto front.
//! (Basis precision and the 4:2:0 chroma form change the output path, not the fit; their points,
//! in 8-bit codes against an f64 relight, are on the throughput section's plot, `pareto.rs`.)
//!
//! The fps is a model from measured stage costs, stated in the table: per output frame, the relight
//! of the configuration's N photographs (f16 planar, measured here at the output size for each N),
//! the 8-bit 4:2:0 encode (measured here), the configuration's fit per step and its added cost
//! (motion compensation at 1080p), summed as if the stages ran one after the other on all
//! threads. A pipeline overlaps them, so the model is a lower bound on fps; its use is to rank the
//! configurations on one scale.

use super::pareto::{front, ParetoPoint};
use super::svg::{Plot, Series};
use super::{num, time_ms, Ctx, Section, Table};
use half::f16;

/// One configuration a section measured.
#[derive(Clone, Debug, PartialEq)]
pub struct CostPoint {
    /// The knob ("budget N", …); one plot series each.
    pub family: String,
    /// The configuration ("N = 15", …).
    pub name: String,
    /// Relative RMSE of the relit image against the dense-stage ground truth.
    pub relit: f64,
    /// Photographs relit per output frame.
    pub photos: usize,
    /// The fit per step, ms (factorise + fit).
    pub fit_ms: f64,
    /// Added cost per output frame at the output size, ms (motion compensation).
    pub extra_ms: f64,
    /// Whether the subject is static (the front is drawn over static-subject points only; a
    /// moving subject's error is on another scale).
    pub static_subject: bool,
}

/// Relight ms of `n` f16 planar photographs at `w × h` (section 7's synthetic scene), median of
/// `reps`.
fn relight_ms(w: usize, h: usize, n: usize, reps: usize) -> anyhow::Result<f64> {
    let plane = w * h;
    let photos = super::pareto::scene(w, h, n);
    let refs: Vec<&[f16]> = photos.iter().map(Vec::as_slice).collect();
    let coefs = vec![[0.05f32; 3]; n];
    let mut out = vec![0.0f32; 3 * plane];
    crate::relight::relight_planar_f16(&refs, &coefs, plane, &mut out)?;
    Ok(time_ms(reps, || {
        crate::relight::relight_planar_f16(&refs, &coefs, plane, &mut out)
    }))
}

/// 8-bit 4:2:0 encode ms of one `w × h` frame, median of `reps`.
fn encode_ms(w: usize, h: usize, reps: usize) -> f64 {
    use relume_pipeline::sink::{to_ycbcr_planes, Display8, Encode8, Y4mChroma};
    use relume_pipeline::{Image, Layout};
    let mut img = Image::<f32>::new(w, h, Layout::Planar);
    for (i, v) in img.data_mut().iter_mut().enumerate() {
        *v = ((i * 7) % 1000) as f32 / 1000.0;
    }
    let enc = Encode8::new(Display8::default());
    let mut out = Vec::new();
    time_ms(reps, || {
        to_ycbcr_planes(&enc, &img, Y4mChroma::C420Jpeg, &mut out)
    })
}

/// The combined section, or `None` when no section recorded a point (e.g. `--section` chose none
/// of budget, resolution, motion).
///
/// # Errors
/// Kernel errors or writing the plot.
pub fn section(ctx: &Ctx) -> anyhow::Result<Option<Section>> {
    let points: Vec<CostPoint> = ctx.costs.lock().unwrap_or_else(|e| e.into_inner()).clone();
    if points.is_empty() {
        return Ok(None);
    }
    let (w, h) = if ctx.quick { (320, 240) } else { (1920, 1080) };
    let reps = ctx.reps.max(3);
    let mut ns: Vec<usize> = points.iter().map(|p| p.photos).collect();
    ns.sort_unstable();
    ns.dedup();
    let mut relight = Vec::new();
    for &n in &ns {
        relight.push((n, relight_ms(w, h, n, reps)?));
    }
    let encode = encode_ms(w, h, reps);
    let relight_of = |n: usize| relight.iter().find(|r| r.0 == n).map_or(0.0, |r| r.1);
    let modelled: Vec<f64> = points
        .iter()
        .map(|p| relight_of(p.photos) + encode + p.fit_ms + p.extra_ms)
        .collect();
    let statics: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].static_subject)
        .collect();
    let as_pareto: Vec<ParetoPoint> = statics
        .iter()
        .map(|&i| ParetoPoint {
            name: points[i].name.clone(),
            error: points[i].relit,
            fps: 1e3 / modelled[i],
        })
        .collect();
    let on_front: Vec<usize> = front(&as_pareto).into_iter().map(|j| statics[j]).collect();
    let mut sec = Section::new(
        "10. What accuracy costs in time, across the report",
        &format!(
            "Every configuration a section measured against the ground truth, on one scale: relit error (relative RMSE against the dense-stage ground truth) against a modelled {w}×{h} output fps = 1000 / (relight of the configuration's N f16 planar photographs + the 8-bit 4:2:0 encode + the fit per step + any added cost), the stages measured here or in their section and summed as if run one after the other (a lower bound on a pipeline's fps, which overlaps them). The Pareto front is drawn over the static subject's points; the motion points are a head turning at 120 °/s (their error includes the motion's), with the compensation's cost at 1080p and the flow at the resolution `auto` picks there (an eighth). Precision and the chroma form are on section 7's plot (they change the output path, not the fit)."
        ),
    );
    let mut t = Table::new(
        &format!(
            "Relight at {w}×{h}: {}; encode {} ms. {}",
            relight
                .iter()
                .map(|(n, ms)| format!("N = {n} {} ms", num(*ms)))
                .collect::<Vec<_>>()
                .join(", "),
            num(encode),
            ctx.caption()
        ),
        &[
            "knob",
            "configuration",
            "relit error",
            "fit ms / step",
            "added ms / frame",
            "modelled ms / frame",
            "modelled fps",
            "on the Pareto front",
        ],
    );
    for (i, p) in points.iter().enumerate() {
        t.push(vec![
            p.family.clone(),
            p.name.clone(),
            format!("{:.4}", p.relit),
            num(p.fit_ms),
            num(p.extra_ms),
            num(modelled[i]),
            num(1e3 / modelled[i]),
            if on_front.contains(&i) {
                "yes"
            } else if p.static_subject {
                "no"
            } else {
                "– (moving)"
            }
            .into(),
        ]);
    }
    sec.tables.push(t);
    let mut series: Vec<Series> = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let pt = (1e3 / modelled[i], p.relit);
        match series.iter_mut().find(|s| s.name == p.family) {
            Some(s) => s.points.push(pt),
            None => series.push(Series {
                name: p.family.clone(),
                points: vec![pt],
            }),
        }
    }
    let mut fr: Vec<(f64, f64)> = on_front
        .iter()
        .map(|&i| (1e3 / modelled[i], points[i].relit))
        .collect();
    fr.sort_by(|a, b| a.0.total_cmp(&b.0));
    series.push(Series {
        name: "Pareto front (static subject)".into(),
        points: fr,
    });
    let file = ctx.plot(
        "accuracy_cost_all",
        Plot {
            title: "What accuracy costs in time, across the report".into(),
            x_label: format!("modelled output fps at {w}×{h}"),
            y_label: "relit error against the ground truth".into(),
            log_x: true,
            log_y: true,
            caption: String::new(),
            series,
        },
    )?;
    sec.plots.push(file);
    Ok(Some(sec))
}
