//! `relume fit`: factorise an EM into SH + local lights, fit the combination weights, print the
//! table (or JSON). Its flags ([`FitArgs`]) are shared with `relume demo`.

use crate::envmap::{io, EnvMap};
use crate::factor::Space;
use crate::fit::{NmSettings, Solver};
use crate::method::{FitReport, FitSettings, Fitter};
use anyhow::{bail, Result};
use std::path::PathBuf;

#[derive(clap::Args, Clone)]
pub struct FitArgs {
    /// SH order of the global part (m = (L+1)^2 photographs).
    #[arg(long, default_value_t = 2)]
    sh_order: usize,
    /// Number of local lights n (N = m + n).
    #[arg(long, default_value_t = 11)]
    local_lights: usize,
    /// Angular width (standard deviation) of the Gaussian local lights, degrees.
    #[arg(value_parser = crate::cli::finite_f64, long, default_value_t = crate::method::DEFAULT_WIDTH_DEG)]
    width_deg: f64,
    /// Light list (TOML, see configs/lights/) instead of the hemisphere layout.
    #[arg(long)]
    lights: Option<PathBuf>,
    /// Solver of the weights.
    #[arg(long, value_parser = super::choice::<Solver>(), default_value = "exact")]
    solver: Solver,
    /// Objective space.
    #[arg(long, value_parser = super::choice::<Space>(), default_value = crate::method::DEFAULT_OBJECTIVE.name())]
    objective: Space,
    /// Upper bound of the weights.
    #[arg(value_parser = crate::cli::finite_f64, long, default_value_t = crate::method::DEFAULT_W_MAX)]
    w_max: f64,
    /// Nelder–Mead iteration cap.
    #[arg(long, default_value_t = 600)]
    max_iter: usize,
    /// Working resolution (width; height = width/2).
    #[arg(long, default_value_t = crate::method::DEFAULT_WORK_WIDTH)]
    work_width: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// `--work-width`: the working resolution's width (height = width / 2), as `relume fit` and
/// `relume eval` take it.
pub(crate) fn check_work_width(w: usize) -> Result<()> {
    let max = crate::method::MAX_WORK_WIDTH;
    if !(2..=max).contains(&w) || !w.is_multiple_of(2) {
        bail!("--work-width {w}: allowed: even numbers in 2..={max}");
    }
    Ok(())
}

/// The most local lights `relume fit` takes.
pub(crate) const MAX_LOCAL_LIGHTS: usize = 512;

pub(crate) fn settings(a: &FitArgs) -> Result<FitSettings> {
    let (solver, objective) = (a.solver, a.objective);
    if a.sh_order > 8 {
        bail!("--sh-order {}: allowed range is 0..=8", a.sh_order);
    }
    // One light per photograph: a light stage has a few hundred LEDs (ls253: 253), and the fit's
    // memory grows with the square of the lights times the working pixels.
    if a.local_lights > MAX_LOCAL_LIGHTS {
        bail!(
            "--local-lights {}: allowed range is 0..={MAX_LOCAL_LIGHTS} (one photograph per light)",
            a.local_lights
        );
    }
    if !(a.width_deg > 0.0 && a.width_deg <= 180.0) {
        bail!("--width-deg {}: allowed range is (0, 180]", a.width_deg);
    }
    if !(a.w_max > 0.0 && a.w_max.is_finite()) {
        bail!("--w-max {}: must be positive and finite", a.w_max);
    }
    check_work_width(a.work_width)?;
    let lights = match &a.lights {
        Some(p) => Some(crate::lights::load_lights(p)?),
        None => None,
    };
    Ok(FitSettings {
        sh_order: a.sh_order,
        n_lights: a.local_lights,
        width_deg: a.width_deg,
        lights,
        solver,
        objective,
        w_max: a.w_max,
        nm: NmSettings {
            max_iter: a.max_iter,
            ..NmSettings::default()
        },
        work_width: a.work_width,
    })
}

fn print_table(name: &str, r: &FitReport) {
    println!(
        "{name}: N = {} (SH order {} + {} local lights), solver {}, objective {}, working {}x{}",
        r.budget,
        r.sh_order,
        r.lights.len(),
        r.solver,
        r.objective,
        r.working_resolution[0],
        r.working_resolution[1]
    );
    println!(
        "  {:<12} {:>9} {:>9} {:>9}",
        "method", "em", "diffuse", "glossy"
    );
    for (m, e) in [
        ("sh_only", r.rms.sh_only),
        ("local_only", r.rms.local_only),
        ("unoptimized", r.rms.unoptimized),
        ("fitted", r.rms.fitted),
    ] {
        println!(
            "  {:<12} {:>9.4} {:>9.4} {:>9.4}",
            m, e.em, e.diffuse, e.glossy
        );
    }
    let w: Vec<String> = r.weights.iter().map(|w| format!("{w:.3}")).collect();
    println!("  weights (SH first): [{}]", w.join(", "));
    println!(
        "  objective {:.5} (exact optimum {:.5}), {} iterations, effective rank {}",
        r.objective_value, r.objective_optimum, r.iterations, r.effective_rank
    );
    println!(
        "  time: downsample {:.2} ms, project {:.2} ms, residual {:.2} ms, fit {:.2} ms (basis precompute {:.1} ms, once)",
        r.time_ms.downsample, r.time_ms.project, r.time_ms.residual, r.time_ms.fit, r.time_ms.basis
    );
}

pub(crate) fn run_fit(
    em: &EnvMap,
    name: &str,
    a: &FitArgs,
    extra: Option<serde_json::Value>,
) -> Result<()> {
    let fitter = Fitter::new(settings(a)?);
    let r = fitter.report(em);
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        if let (Some(x), Some(obj)) = (extra, v.as_object_mut()) {
            obj.insert("input".into(), x);
        }
        println!("{}", serde_json::to_string(&v)?);
    } else {
        print_table(name, &r);
    }
    Ok(())
}

/// `relume fit`: load the EM, report what the loader changed, fit and print.
pub fn cmd_fit(
    env: &std::path::Path,
    non_finite: io::NonFinitePolicy,
    fit: &FitArgs,
) -> Result<()> {
    let (em, rep) = io::load(
        env,
        &io::LoadOptions {
            non_finite,
            ..Default::default()
        },
    )?;
    if rep.negatives_clamped > 0 && !fit.json {
        eprintln!(
            "{}: {} negative samples clamped to 0",
            env.display(),
            rep.negatives_clamped
        );
    }
    run_fit(
        &em,
        &env.display().to_string(),
        fit,
        Some(serde_json::to_value(&rep)?),
    )
}
