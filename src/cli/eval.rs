//! `relume eval`: a simulated subject relit with SH only, local lights only and the fitted
//! combination at one budget, each against the ground truth and its basis's ceiling.

use super::simulate::load_env;
use crate::sim::image::Image;
use crate::sim::render::Renderer;
use crate::sim::scene::Scene;
use crate::stage::load_stage;
use std::path::PathBuf;

/// Arguments of `relume eval`.
#[derive(Clone, Debug)]
pub struct EvalArgs {
    /// Scene file or built-in name.
    pub scene: String,
    /// Stage file or built-in name (the ground truth's LEDs).
    pub stage: String,
    /// Environment map (EXR or HDR).
    pub env: PathBuf,
    /// Budget N and method settings.
    pub settings: crate::sim::eval::EvalSettings,
    /// Print the report as JSON instead of text.
    pub json: bool,
    /// Where to write the side-by-side PNG (SH only | local only | fitted | ground truth).
    pub png: Option<PathBuf>,
}

/// `relume eval`: prints relative RMSE and PSNR of every relighting against the ground truth
/// (`relit.<row>.{rmse,psnr}` in JSON: `sh_only`, `local_only`, `paper`, `fitted` — the selected fit
/// —, `joint` and the ceilings `oracle`, `sh_only_oracle`, `local_only_oracle`) and writes the PNG
/// (labelled panels: SH only | local only | paper fit | default fit | ceiling | ground truth).
///
/// # Errors
/// Loading inputs, an impossible budget, or writing the PNG.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.scene)?;
    let stage = load_stage(&args.stage)?;
    let env = load_env(&args.env)?;
    let olat = Renderer::new(&scene, &stage, 0.0).render_olat();
    let (report, imgs) = crate::sim::eval::evaluate(&scene, &stage, &olat, &env, &args.settings)?;
    if let Some(png) = &args.png {
        let m = imgs.ground_truth.mean_luminance().max(1e-12) as f32;
        let panels = imgs.panels();
        let labelled: Vec<Image> = panels
            .iter()
            .map(|(l, i)| crate::sim::label::labelled(i, l, 0.25 / m))
            .collect();
        let refs: Vec<&Image> = labelled.iter().collect();
        Image::write_png_row(&refs, 0.25 / m, png)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", eval_table(&report));
    }
    Ok(())
}

/// The text table of an evaluation: each basis's rows and its ceiling.
#[must_use]
pub fn eval_table(report: &crate::sim::eval::EvalReport) -> String {
    use std::fmt::Write;
    let r = &report.relit;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} on {} ({} LEDs), budget {}{}:",
        report.scene,
        report.stage,
        report.leds,
        report.budget,
        if report.noise.is_some() {
            ", camera noise (12-bit, 10000 e- full well, 10 e- read, all-on at 80%)"
        } else {
            ", noise-free"
        }
    );
    let fitted = format!("fitted ({})", report.fit);
    for (name, sc) in [
        ("sh_only", &r.sh_only),
        ("sh_only ceiling", &r.sh_only_oracle),
        ("local_only", &r.local_only),
        ("local_only ceiling", &r.local_only_oracle),
        ("paper fit", &r.paper),
        (fitted.as_str(), &r.fitted),
        ("combination ceiling", &r.oracle),
        ("local horizon band", &r.local_band),
        ("local band ceiling", &r.local_band_oracle),
        ("sh first-N", &r.sh_first_n),
        ("sh first-N joint", &r.sh_first_n_joint),
        ("sh first-N ceiling", &r.sh_first_n_oracle),
    ] {
        let _ = writeln!(
            s,
            "  {name:<20} rmse {:.4}  psnr {:6.2} dB",
            sc.rmse, sc.psnr
        );
    }
    s
}
