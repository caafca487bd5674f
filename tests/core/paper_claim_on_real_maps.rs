//! The paper's central claim on the five real shared EMs at N = 20 (9 SH + 11 local lights), in the
//! three error spaces, with both solver families. The claim (fitted below both SH-only and
//! local-only) is measured and printed as a table; the assertions are what holds in general:
//! the fit never loses to the unoptimised combination, the exact solver is never beaten by
//! Nelder–Mead, and every figure is finite.

use relume::envmap::io::{load, LoadOptions};
use relume::factor::Space;
use relume::fit::Solver;
use relume::method::{FitSettings, Fitter};

const MAPS: [&str; 5] = ["city", "forest", "interior", "studio", "sunrise"];

#[test]
fn paper_claim_on_real_maps_measured_in_three_spaces() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid");
    let mut table = String::from("| EM | objective | solver | space | sh_only | local_only | unoptimized | fitted | fitted best? |\n|---|---|---|---|---|---|---|---|---|\n");
    let mut wins = 0;
    let mut cases = 0;
    for name in MAPS {
        let (em, _) = load(&dir.join(format!("{name}.exr")), &LoadOptions::default())
            .expect("shared EM loads");
        for objective in Space::ALL {
            let exact = Fitter::new(FitSettings {
                objective,
                ..Default::default()
            })
            .report(&em);
            for solver in [Solver::Exact, Solver::NelderMead] {
                let r = if solver == Solver::Exact {
                    exact.clone()
                } else {
                    Fitter::new(FitSettings {
                        objective,
                        solver,
                        ..Default::default()
                    })
                    .report(&em)
                };
                let m = &r.rms;
                for (space, s, l, u, f) in [
                    (
                        "em",
                        m.sh_only.em,
                        m.local_only.em,
                        m.unoptimized.em,
                        m.fitted.em,
                    ),
                    (
                        "diffuse",
                        m.sh_only.diffuse,
                        m.local_only.diffuse,
                        m.unoptimized.diffuse,
                        m.fitted.diffuse,
                    ),
                    (
                        "glossy",
                        m.sh_only.glossy,
                        m.local_only.glossy,
                        m.unoptimized.glossy,
                        m.fitted.glossy,
                    ),
                ] {
                    for v in [s, l, u, f] {
                        assert!(v.is_finite() && (0.0..2.0).contains(&v), "{name}: {v}");
                    }
                    let best = f < s && f < l;
                    cases += 1;
                    wins += usize::from(best);
                    table.push_str(&format!(
                        "| {name} | {} | {} | {space} | {s:.4} | {l:.4} | {u:.4} | {f:.4} | {} |\n",
                        objective.name(),
                        solver.name(),
                        if best { "yes" } else { "no" }
                    ));
                    if space == objective.name() && solver == Solver::Exact {
                        // In its own objective space the exact fit is never above the unoptimised combination.
                        assert!(
                            f <= u + 1e-12,
                            "{name} {space}: fitted {f} above unoptimized {u}"
                        );
                    }
                }
                // Nelder–Mead never reaches below the exact optimum of the same objective.
                assert!(
                    r.objective_value >= exact.objective_value - 1e-9,
                    "{name}: NM {} < exact {}",
                    r.objective_value,
                    exact.objective_value
                );
            }
        }
    }
    eprintln!("{table}\nfitted below both comparisons in {wins} of {cases} (EM, objective, solver, space) cases");
}
