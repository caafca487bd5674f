//! `relume report`: accuracy against cost of the method's settings, on the shared real EMs and the
//! simulator's built-in scenes, written as `DIR/report.md` plus one SVG per figure.
//!
//! Sections (paper figures in brackets): budget and SH/local split [Figs. 9, 10], solver [Fig. 4],
//! EM working resolution, local-light width and placement [Fig. 11], precision of the basis
//! photographs, temporal regularisation, throughput (relight kernel against a STREAM-like triad,
//! simulator cost per effect, end-to-end pipeline fps), and the cost of a chunked run on a
//! cluster ([`cluster`]).
//!
//! Conventions: every timing is the median of `repeats` runs (after one warm-up); errors are
//! relative (`‖approx − ref‖ / ‖ref‖`) in the space named by the column; the **knee** of a curve is
//! the first row, in the table's order (cheapest first), whose error is within [`KNEE_TOLERANCE`]
//! of the best row's. Relit-image errors come from [`crate::sim::eval::evaluate`] where it applies
//! (default light layout), otherwise from [`common::RelitBasis`], which uses the same core path
//! (condition set on the stage → photographs from the OLAT stack → factorise, fit, plan, relight).

pub mod across;
pub mod budget;
pub mod cluster;
pub mod common;
pub mod ems;
pub mod lights;
pub mod motion;
pub mod pareto;
pub mod precision;
pub mod resolution;
pub mod solver;
pub mod svg;
pub mod temporal;
pub mod throughput;

use crate::envmap::EnvMap;
use crate::sim::image::Image;
use crate::sim::render::{photograph, OlatStack, Renderer};
use crate::sim::scene::Scene;
use crate::sim::stage::Stage;
use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// The knee rule: within 5% (relative) of the best error.
pub const KNEE_TOLERANCE: f64 = 0.05;

/// Arguments of `relume report`.
#[derive(Clone, Debug)]
pub struct ReportArgs {
    /// Output directory (created).
    pub out: PathBuf,
    /// Seconds instead of minutes: two EMs, tiny resolutions, one repeat.
    pub quick: bool,
    /// Only these sections (by name: budget, solver, resolution, lights, precision, temporal,
    /// throughput, cluster, motion); empty = all.
    pub only: Vec<String>,
}

/// A table of the report, as written (cells are the Markdown text).
#[derive(Clone, Debug, Serialize)]
pub struct Table {
    /// Caption line above the table.
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<String>>,
    /// Knees named under the table: `(column, row label)`; the label is a first-column cell.
    pub knees: Vec<(String, String)>,
}

impl Table {
    fn new(title: &str, columns: &[&str]) -> Self {
        Self {
            title: title.into(),
            columns: columns.iter().map(|s| (*s).to_string()).collect(),
            rows: vec![],
            knees: vec![],
        }
    }

    fn push(&mut self, row: Vec<String>) {
        debug_assert_eq!(row.len(), self.columns.len());
        self.rows.push(row);
    }

    /// The values of a column parsed as numbers (NaN where a cell is not a number).
    #[must_use]
    pub fn column(&self, name: &str) -> Vec<f64> {
        let Some(i) = self.columns.iter().position(|c| c == name) else {
            return vec![];
        };
        self.rows
            .iter()
            .map(|r| r[i].trim().parse::<f64>().unwrap_or(f64::NAN))
            .collect()
    }

    /// Names the knee of `column` (rows in cost order), see [`knee`].
    fn knee(&mut self, column: &str) {
        if let Some(k) = knee(&self.column(column)) {
            let label = self.rows[k][0].clone();
            self.knees.push((column.to_string(), label));
        }
    }

    fn markdown(&self) -> String {
        let mut s = format!(
            "**{}**\n\n| {} |\n|{}|\n",
            self.title,
            self.columns.join(" | "),
            self.columns
                .iter()
                .map(|_| " --- ")
                .collect::<Vec<_>>()
                .join("|")
        );
        for r in &self.rows {
            let _ = writeln!(s, "| {} |", r.join(" | "));
        }
        for (c, l) in &self.knees {
            let _ = writeln!(
                s,
                "\nKnee of `{c}`: **{l}** (first row within {:.0}% of the best).",
                KNEE_TOLERANCE * 100.0
            );
        }
        s.push('\n');
        s
    }
}

/// Index of the first entry within [`KNEE_TOLERANCE`] of the smallest finite entry.
#[must_use]
pub fn knee(errors: &[f64]) -> Option<usize> {
    let best = errors
        .iter()
        .copied()
        .filter(|e| e.is_finite())
        .fold(f64::INFINITY, f64::min);
    if !best.is_finite() {
        return None;
    }
    errors
        .iter()
        .position(|&e| e.is_finite() && e <= best * (1.0 + KNEE_TOLERANCE) + 1e-15)
}

/// One section of the report.
#[derive(Clone, Debug, Serialize)]
pub struct Section {
    /// The `##` heading.
    pub heading: String,
    /// Prose above the tables.
    pub text: String,
    pub tables: Vec<Table>,
    /// Plot files, relative to the output directory.
    pub plots: Vec<String>,
    /// What could not be measured, and why.
    pub notes: Vec<String>,
}

impl Section {
    fn new(heading: &str, text: &str) -> Self {
        Self {
            heading: heading.into(),
            text: text.into(),
            tables: vec![],
            plots: vec![],
            notes: vec![],
        }
    }
}

/// What `run_report` returns.
#[derive(Clone, Debug, Serialize)]
pub struct ReportSummary {
    /// `DIR/report.md`.
    pub report: PathBuf,
    pub sections: Vec<Section>,
    /// Wall time of the whole report, seconds.
    pub seconds: f64,
    pub machine: Machine,
}

/// What the numbers were measured on.
#[derive(Clone, Debug, Serialize)]
pub struct Machine {
    pub nproc: usize,
    pub cpu: String,
    pub rayon_threads: usize,
}

impl Machine {
    fn detect() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        let nproc = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
        Self {
            nproc,
            cpu,
            rayon_threads: rayon::current_num_threads(),
        }
    }

    pub(crate) fn line(&self, repeats: usize) -> String {
        format!(
            "{} ({} CPUs, {} rayon threads); timings: median of {} repeat(s)",
            self.cpu, self.nproc, self.rayon_threads, repeats
        )
    }
}

/// Shared inputs of the sections.
pub struct Ctx {
    pub quick: bool,
    /// Repeats of every timing.
    pub reps: usize,
    pub out: PathBuf,
    pub machine: Machine,
    /// `(name, map)` of the shared real EMs used (all five, or two in quick mode); the name is
    /// the one [`ems`] knows the map by.
    pub ems: Vec<(String, EnvMap)>,
    /// The scene relit (camera resolution reduced in quick mode), its stage and OLAT stack.
    pub scene: Scene,
    pub stage: Stage,
    /// The stage's built-in name (what a run file names).
    pub stage_name: String,
    pub olat: OlatStack,
    /// Configurations measured against the ground truth, with their cost (`across.rs`).
    pub costs: std::sync::Mutex<Vec<across::CostPoint>>,
}

impl Ctx {
    /// Records a configuration for the report's combined accuracy-against-time plot.
    pub fn record_cost(&self, p: across::CostPoint) {
        self.costs.lock().unwrap_or_else(|e| e.into_inner()).push(p);
    }

    /// Caption for a plot or table.
    #[must_use]
    pub fn caption(&self) -> String {
        self.machine.line(self.reps)
    }

    /// The noise-free ground truth of the scene under `em` (as `relume eval` forms it).
    #[must_use]
    pub fn ground_truth(&self, em: &EnvMap) -> Image {
        let mut s = self.scene.clone();
        s.effects.noise = false;
        photograph(
            &s,
            &crate::sim::render::ground_truth(&self.stage, &self.olat, em),
            u64::MAX,
        )
    }

    /// Writes a plot, returns its file name.
    ///
    /// # Errors
    /// I/O.
    pub fn plot(&self, name: &str, mut p: svg::Plot) -> anyhow::Result<String> {
        if p.caption.is_empty() {
            p.caption = self.caption();
        }
        let file = format!("{name}.svg");
        let path = self.out.join(&file);
        std::fs::write(&path, p.to_svg()).with_context(|| format!("writing {}", path.display()))?;
        Ok(file)
    }
}

/// Median of `reps` timed runs of `f` (after one warm-up), milliseconds.
pub fn time_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> f64 {
    std::hint::black_box(f());
    let mut v: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(&mut v)
}

/// Median (upper median for even lengths); NaN for none.
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Mean; NaN for none.
#[must_use]
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// A number for a table cell: 4 significant digits.
#[must_use]
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e6).contains(&a) {
        format!("{v:.3e}")
    } else {
        let d = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
        format!("{v:.d$}")
    }
}

/// The shared real EMs used: all five, or two in quick mode (decoded from the copies embedded in
/// the binary, see [`ems`]).
fn load_ems(quick: bool) -> anyhow::Result<Vec<(String, EnvMap)>> {
    let names: &[&str] = if quick {
        &["studio", "sunrise"]
    } else {
        &["city", "forest", "interior", "studio", "sunrise"]
    };
    let mut out = Vec::new();
    for n in names {
        let m = ems::load(n)?;
        // Quick mode works from a small copy; the full report keeps the maps' own resolution.
        let m = if quick { m.downsample(128, 64) } else { m };
        out.push(((*n).to_string(), m));
    }
    Ok(out)
}

/// Runs every section and writes `args.out/report.md`.
///
/// # Errors
/// Loading the shared EMs or the built-in scene, or writing the output.
pub fn run_report(args: &ReportArgs) -> anyhow::Result<ReportSummary> {
    let t0 = Instant::now();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let quick = args.quick;
    let machine = Machine::detect();
    let ems = load_ems(quick)?;
    let mut scene = Scene::load("head")?;
    let res = if quick { 24 } else { 64 };
    scene.camera.width = res;
    scene.camera.height = res;
    scene.effects.motion = false;
    let stage_name = if quick { "ls156" } else { "ls253" }.to_string();
    let stage = crate::stage::load_stage(&stage_name)?;
    let olat = Renderer::new(&scene, &stage, 0.0).render_olat();
    let ctx = Ctx {
        quick,
        reps: if quick { 1 } else { 5 },
        out: args.out.clone(),
        machine,
        ems,
        scene,
        stage,
        stage_name,
        olat,
        costs: Default::default(),
    };
    let mut sections = Vec::new();
    type SectionFn = fn(&Ctx) -> anyhow::Result<Section>;
    let all: [(&str, SectionFn); 9] = [
        ("budget", budget::budget),
        ("solver", solver::solver),
        ("resolution", resolution::resolution),
        ("lights", lights::lights),
        ("precision", precision::precision),
        ("temporal", temporal::temporal),
        ("throughput", throughput::throughput),
        ("cluster", cluster::cluster_cost),
        ("motion", motion::motion),
    ];
    if let Some(bad) = args.only.iter().find(|n| !all.iter().any(|(k, _)| k == n)) {
        anyhow::bail!(
            "--section {bad}: allowed: {}",
            all.iter().map(|(k, _)| *k).collect::<Vec<_>>().join(", ")
        );
    }
    let chosen = |name: &str| args.only.is_empty() || args.only.iter().any(|n| n == name);
    let bar = crate::progress::Progress::new(
        all.iter().filter(|(k, _)| chosen(k)).count() as u64,
        "report",
        "sections",
    );
    for (name, f) in all {
        if !chosen(name) {
            continue;
        }
        bar.message(&format!("sections ({name})"));
        let t = Instant::now();
        let mut s = f(&ctx).with_context(|| format!("report section `{name}`"))?;
        s.notes
            .push(format!("Section time: {:.1} s.", t.elapsed().as_secs_f64()));
        tracing::info!(
            section = name,
            seconds = t.elapsed().as_secs_f64(),
            "report section done"
        );
        sections.push(s);
        bar.inc(1);
    }
    bar.finish();
    if let Some(s) = across::section(&ctx)? {
        sections.push(s);
    }
    let seconds = t0.elapsed().as_secs_f64();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# relume report{}\n",
        if quick { " (quick)" } else { "" }
    );
    let _ = writeln!(md, "Machine: {}.\n", ctx.caption());
    let _ = writeln!(
        md,
        "EMs: {} (shared real maps{}). Scene: `{}` at {}×{} px on stage `{}` ({} LEDs). Errors are relative; `em` = solid-angle-weighted EM luminance, `diffuse`/`glossy` = the EM prefiltered by a clamped cosine / a Phong-32 lobe at 256 directions, `relit` = relative RMSE of the relit image against the dense-stage ground truth. Knee = first row (cheapest first) within {:.0}% of the best. Total run time: {:.1} s.\n",
        ctx.ems.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", "),
        if quick { ", downsampled to 128×64" } else { "" },
        ctx.scene.name,
        ctx.scene.camera.width,
        ctx.scene.camera.height,
        ctx.stage.name,
        ctx.stage.len(),
        KNEE_TOLERANCE * 100.0,
        seconds
    );
    for s in &sections {
        let _ = writeln!(md, "## {}\n\n{}\n", s.heading, s.text);
        for t in &s.tables {
            md.push_str(&t.markdown());
        }
        for p in &s.plots {
            let _ = writeln!(md, "![{p}]({p})\n");
        }
        for n in &s.notes {
            let _ = writeln!(md, "- {n}");
        }
        md.push('\n');
    }
    let report = args.out.join("report.md");
    std::fs::write(&report, md).with_context(|| format!("writing {}", report.display()))?;
    Ok(ReportSummary {
        report,
        sections,
        seconds,
        machine: ctx.machine,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knee_is_first_within_tolerance() {
        assert_eq!(knee(&[1.0, 0.5, 0.21, 0.2, 0.205]), Some(2));
        assert_eq!(knee(&[f64::NAN, 0.3]), Some(1));
        assert_eq!(knee(&[]), None);
    }

    #[test]
    fn numbers_format() {
        assert_eq!(num(0.25), "0.2500");
        assert_eq!(num(123.456), "123.5");
        assert_eq!(num(0.0), "0");
    }
}
