//! `relume report --quick` into a temporary directory: the report and its plots exist, every section
//! and table is there with the expected rows and columns, and the numbers are consistent (knees are
//! rows, errors finite and non-negative, the exact solver never loses to Nelder–Mead, f32 photographs
//! are at least as accurate as f16). Timings are never asserted.
//!
//! The full report runs with `cargo test --release --test cli -- --ignored report::full_report`
//! (writes `target/report-full/`).

use relume::report::{run_report, ReportArgs, ReportSummary, Section, Table};
use std::path::Path;
use std::sync::OnceLock;

fn quick() -> &'static (tempfile::TempDir, ReportSummary) {
    static R: OnceLock<(tempfile::TempDir, ReportSummary)> = OnceLock::new();
    R.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let s = run_report(&ReportArgs {
            out: dir.path().join("rep"),
            quick: true,
            only: vec![],
        })
        .unwrap();
        (dir, s)
    })
}

fn section<'a>(s: &'a ReportSummary, prefix: &str) -> &'a Section {
    s.sections
        .iter()
        .find(|x| x.heading.starts_with(prefix))
        .unwrap_or_else(|| panic!("no section {prefix}"))
}

fn finite_nonneg(t: &Table, col: &str) -> Vec<f64> {
    let v = t.column(col);
    assert!(!v.is_empty(), "column {col} missing in {}", t.title);
    for x in &v {
        assert!(x.is_finite() && *x >= 0.0, "{col} in `{}`: {x}", t.title);
    }
    v
}

#[test]
fn report_has_every_section_table_and_plot() {
    let (_d, s) = quick();
    check_report(s);
}

/// The structure every report (quick or full) must have: the seven sections, valid linked plots,
/// complete tables that name the machine, knees that are rows.
fn check_report(s: &ReportSummary) {
    let md = std::fs::read_to_string(&s.report).unwrap();
    let headings = [
        "1. Budget",
        "2. Solver",
        "3. EM working resolution",
        "4. Local-light width",
        "5. Precision",
        "6. Temporal",
        "7. Throughput",
        "8. Cost on a cluster",
        "9. Motion compensation",
        "10. What accuracy costs in time, across the report",
    ];
    assert_eq!(s.sections.len(), headings.len());
    for h in headings {
        assert!(md.contains(&format!("## {h}")), "missing heading {h}");
        section(s, h);
    }
    assert!(md.contains("Machine:") && md.contains("median of"));
    let dir = s.report.parent().unwrap();
    for sec in &s.sections {
        for p in &sec.plots {
            let text = std::fs::read_to_string(dir.join(p)).unwrap();
            assert!(text.starts_with("<?xml version=\"1.0\""), "{p}");
            assert!(
                text.contains("<svg xmlns=\"http://www.w3.org/2000/svg\""),
                "{p}"
            );
            assert!(text.trim_end().ends_with("</svg>"), "{p}");
            assert!(md.contains(&format!("]({p})")), "{p} not linked");
            assert!(!text.contains("NaN"));
        }
        for t in &sec.tables {
            assert!(!t.rows.is_empty(), "empty table {}", t.title);
            for r in &t.rows {
                assert_eq!(r.len(), t.columns.len(), "{}", t.title);
            }
            // Every table says what machine and how many repeats.
            assert!(
                t.title.contains("CPUs") && t.title.contains("repeat"),
                "{}",
                t.title
            );
            assert!(md.contains(&format!("| {} |", t.columns.join(" | "))));
            for (c, label) in &t.knees {
                assert!(t.columns.contains(c));
                assert!(
                    t.rows.iter().any(|r| &r[0] == label),
                    "knee {label} of {c} is not a row of {}",
                    t.title
                );
                assert!(md.contains(&format!("Knee of `{c}`: **{label}**")));
            }
        }
    }
    assert!(section(s, "1.").plots.len() >= 2 && section(s, "2.").plots.len() >= 2);
    let _ = Path::new("");
}

#[test]
fn budget_and_split_tables() {
    let (_d, s) = quick();
    let sec = section(s, "1.");
    let budget = &sec.tables[0];
    assert_eq!(
        budget.columns,
        ["N", "split", "em", "diffuse", "glossy", "relit", "fit ms"]
    );
    assert_eq!(budget.column("N"), [10.0, 15.0, 20.0, 25.0]);
    for c in ["em", "diffuse", "glossy", "relit", "fit ms"] {
        finite_nonneg(budget, c);
    }
    assert!(!budget.knees.is_empty());
    let split = &sec.tables[1];
    let splits: Vec<&str> = split.rows.iter().map(|r| r[1].as_str()).collect();
    assert_eq!(
        splits,
        [
            "1+19",
            "4+16",
            "9+11",
            "16+4",
            "sh-only 16",
            "local-only 20"
        ]
    );
    for c in ["em", "diffuse", "glossy", "relit"] {
        finite_nonneg(split, c);
    }
    // The ceilings: a basis's least-squares combination of its photographs against the
    // ground truth bounds every fit of that basis on every EM, hence in the mean; 4 significant
    // digits per cell (1e-3 relative slack).
    assert_eq!(
        sec.tables.len(),
        4,
        "budget, split, ceilings noise-free and with noise"
    );
    for t in &sec.tables[2..] {
        assert_eq!(t.column("N"), [10.0, 15.0, 20.0, 25.0]);
        let le = |a: &str, b: &str| {
            for (x, y) in finite_nonneg(t, a).iter().zip(&finite_nonneg(t, b)) {
                assert!(
                    *x <= y * (1.0 + 1e-3) + 1e-9,
                    "{a} {x} > {b} {y} in {}",
                    t.title
                );
            }
        };
        le("ceiling", "default fit");
        le("ceiling", "paper fit");
        le("sh_only ceiling", "sh_only");
        le("local_only ceiling", "local_only");
    }
}

#[test]
fn exact_solver_never_loses_to_nelder_mead() {
    let (_d, s) = quick();
    let t = &section(s, "2.").tables[0];
    assert_eq!(t.column("max iterations"), [1.0, 10.0, 100.0, 600.0]);
    let ex = finite_nonneg(t, "exact err");
    for c in ["NM-PCA err", "NM-EM err"] {
        let nm = finite_nonneg(t, c);
        for (e, n) in ex.iter().zip(&nm) {
            // Cells carry 4 significant digits.
            assert!(*e <= n * (1.0 + 1e-3) + 1e-9, "{c}: exact {e} > NM {n}");
        }
    }
    for c in ["NM-PCA iters", "NM-EM iters"] {
        let caps = t.column("max iterations");
        for (i, k) in t.column(c).iter().zip(&caps) {
            assert!(i <= k);
        }
    }
    let per_em = &section(s, "2.").tables[1];
    assert_eq!(per_em.rows.len(), 2);
    let ex = finite_nonneg(per_em, "exact err");
    for c in ["NM-PCA err", "NM-EM err"] {
        for (e, n) in ex.iter().zip(&finite_nonneg(per_em, c)) {
            assert!(*e <= n * (1.0 + 1e-3) + 1e-9);
        }
    }
}

#[test]
fn resolution_lights_precision_temporal_throughput_tables() {
    let (_d, s) = quick();
    let res = &section(s, "3.").tables[0];
    let labels: Vec<&str> = res.rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(labels, ["16x8", "32x16", "64x32", "128x64"]);
    // Triangle inequality: ‖a − f‖ ≤ ‖a − g‖ + ‖g − f‖ with ‖f‖ ≥ ‖g‖(1 − e_f), so a resolution's
    // relit change against the finest is at most (e_a + e_f)/(1 − e_f) in the GT-relative errors
    // e; cells carry 4 significant digits (1e-3 relative slack).
    let d = finite_nonneg(res, "relit vs finest");
    let gt = finite_nonneg(res, "relit vs GT");
    let e_f = *gt.last().unwrap();
    for (di, ea) in d.iter().zip(&gt) {
        assert!(
            *di <= (ea + e_f) / (1.0 - e_f) * (1.0 + 1e-3) + 1e-9,
            "relit vs finest {di} beyond the triangle bound of {ea} and {e_f}"
        );
    }
    finite_nonneg(res, "factorise ms");

    let l = section(s, "4.");
    assert_eq!(l.tables[0].column("width deg"), [6.0, 12.0, 24.0]);
    for c in ["em", "diffuse", "glossy", "relit"] {
        finite_nonneg(&l.tables[0], c);
    }
    assert_eq!(l.tables[1].column("shift deg"), [0.0, 5.0]);
    let ch = finite_nonneg(&l.tables[1], "relit change");
    assert_eq!(ch[0], 0.0);
    finite_nonneg(&l.tables[1], "relit vs GT");

    let p = &section(s, "5.").tables[0];
    let names: Vec<&str> = p.rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(names, ["u16+scale", "f16", "f32"]);
    let e = finite_nonneg(p, "err vs f64");
    assert!(e[2] <= e[1], "f32 {} > f16 {}", e[2], e[1]);
    assert!(e[2] < 1e-5);
    finite_nonneg(p, "relit vs GT");
    let mb = finite_nonneg(p, "basis MB");
    assert!((mb[2] - 2.0 * mb[1]).abs() < 1e-2 * mb[2]);

    let t = section(s, "6.");
    assert_eq!(t.tables.len(), 2, "rotating and cut");
    for tab in &t.tables {
        assert_eq!(tab.column("λ"), [10.0, 1.0, 0.0]);
        for c in [
            "causal w flicker",
            "causal img change",
            "causal glossy err",
            "smoother w flicker",
            "smoother img change",
            "smoother glossy err",
        ] {
            finite_nonneg(tab, c);
        }
        // More smoothing never makes the weights flicker more than the independent fits.
        let wf = tab.column("causal w flicker");
        assert!(wf[0] <= wf[2] + 1e-9);
        // λ = 0: causal and smoother are both the independent exact fits.
        let (c, sm) = (
            tab.column("causal glossy err"),
            tab.column("smoother glossy err"),
        );
        assert!((c[2] - sm[2]).abs() <= 1e-3 * c[2].max(1e-12));
    }

    let th = section(s, "7.");
    let k = &th.tables[0];
    let names: Vec<&str> = k.rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(names, ["triad", "relight f32", "relight f16"]);
    finite_nonneg(k, "GB/s");
    // none, shadows, specular, subsurface, interreflection + shadows, antialias, the scene's list
    assert_eq!(th.tables[1].rows.len(), 7, "simulator effects");
    let pipe = th.tables.get(2).expect("pipeline table");
    let sinks: Vec<&str> = pipe.rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(sinks, ["exr", "png", "y4m"]);
    for w in pipe.column("written") {
        assert!(w >= 1.0);
    }
    // The accuracy-cost table (every configuration, at least one on the Pareto front)
    // and its plot.
    let ac = th.tables.get(3).expect("accuracy-cost table");
    assert_eq!(ac.rows.len(), 5, "{:?}", ac.rows);
    finite_nonneg(ac, "fps");
    finite_nonneg(ac, "error (codes RMS)");
    assert!(ac.rows.iter().any(|r| r[3] == "yes"));
    assert!(th.plots.iter().any(|p| p.contains("accuracy_cost")));
}

/// Section 10 puts every configuration the sections measured against the ground truth
/// on one table and plot: the budgets 10/15/20/25 and the N = 20 splits (section 1), every working
/// resolution (section 3), and in a full report the motion rows. Its numbers are the sections':
/// each row's relit error is the one its section printed, and the modelled time is the sum of its
/// parts.
#[test]
fn accuracy_against_time_across_the_report() {
    let (_, s) = quick();
    let sec = section(s, "10.");
    assert!(sec.plots.iter().any(|p| p.contains("accuracy_cost_all")));
    let t = &sec.tables[0];
    let knob = |k: &str| t.rows.iter().filter(|r| r[0].starts_with(k)).count();
    assert_eq!(knob("budget N"), 4);
    assert_eq!(knob("SH/local split"), 4);
    let res = &section(s, "3.").tables[0];
    assert_eq!(knob("EM working resolution"), res.rows.len());
    let budget = &section(s, "1.").tables[0];
    for r in t.rows.iter().filter(|r| r[0].starts_with("budget N")) {
        let n = r[1].trim_start_matches("N = ");
        let row = budget
            .rows
            .iter()
            .find(|b| b[0] == n)
            .expect("the budget row");
        let relit = budget.columns.iter().position(|c| c == "relit").unwrap();
        let (a, b): (f64, f64) = (row[relit].parse().unwrap(), r[2].parse().unwrap());
        assert!(
            (a - b).abs() <= 5e-4 * a.max(1e-9) + 1e-4,
            "N = {n}: {a} vs {b}"
        );
    }
    for c in ["relit error", "modelled ms / frame", "modelled fps"] {
        finite_nonneg(t, c);
    }
    let col = |c: &str| t.columns.iter().position(|x| x == c).unwrap();
    for r in &t.rows {
        let (ms, fps): (f64, f64) = (
            r[col("modelled ms / frame")].parse().unwrap(),
            r[col("modelled fps")].parse().unwrap(),
        );
        // Both printed to 4 significant figures.
        assert!((ms * fps - 1e3).abs() <= 2e-3 * 1e3, "{r:?}");
        assert!(
            r[col("modelled ms / frame")].parse::<f64>().unwrap()
                >= r[col("fit ms / step")].parse::<f64>().unwrap()
        );
    }
    let front = t
        .rows
        .iter()
        .filter(|r| r[col("on the Pareto front")] == "yes")
        .count();
    assert!(front >= 1, "{:?}", t.rows);
}

#[test]
#[ignore = "the full report takes minutes; run explicitly"]
fn full_report() {
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/report-full");
    let s = run_report(&ReportArgs {
        out,
        quick: false,
        only: vec![],
    })
    .unwrap();
    eprintln!("full report: {:.1} s -> {}", s.seconds, s.report.display());
    // The full report has the quick one's structure, with every budget from 10 to 25.
    check_report(&s);
    let n: Vec<f64> = (10..=25).map(f64::from).collect();
    assert_eq!(section(&s, "1.").tables[0].column("N"), n);
}

#[test]
fn cluster_cost_section_gives_node_hours_for_both_sizes() {
    // The cost model, chunked against one run, at the two sizes of the mode.
    let (_d, s) = quick();
    let t = &section(s, "8.").tables[0];
    assert_eq!(t.rows.len(), 2, "two sizes");
    for col in [
        "single fps",
        "chunked fps",
        "chunked frames / node-hour",
        "node-hours, 1 h at 1000 fps",
    ] {
        assert!(finite_nonneg(t, col).iter().all(|&x| x > 0.0), "{col}");
    }
    // node-hours = 3.6 M frames / frames per node-hour (the definition; 4-digit cells).
    for (fph, nh) in t
        .column("chunked frames / node-hour")
        .iter()
        .zip(t.column("node-hours, 1 h at 1000 fps"))
    {
        assert!((fph * nh / 3.6e6 - 1.0).abs() < 2e-3, "{fph} {nh}");
    }
}

#[test]
fn report_runs_outside_the_source_tree() {
    // As an installed binary runs it: in an empty directory, without the build's environment.
    // The throughput section decodes the embedded EMs and hands the pipeline one as a file.
    let dir = tempfile::tempdir().unwrap();
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .current_dir(dir.path())
        .env_remove("CARGO_MANIFEST_DIR")
        .env("TMPDIR", &tmp)
        .args([
            "report",
            "--quick",
            "--section",
            "throughput",
            "--out",
            "rep",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "relume report failed: {stderr}");
    let md = std::fs::read_to_string(dir.path().join("rep/report.md")).unwrap();
    assert!(md.contains("EMs: studio, sunrise"), "{md}");
    assert!(md.contains("## 7. Throughput"), "{md}");
    assert!(
        md.contains("`relume process` on a recorded capture"),
        "{md}"
    );
    assert!(!md.contains("not measured"), "{md}");
    // The EM file and the capture were written under TMPDIR and removed afterwards.
    let left: Vec<_> = std::fs::read_dir(&tmp).unwrap().collect();
    assert!(left.is_empty(), "left in TMPDIR: {left:?}");
}

#[test]
fn embedded_ems_are_the_shared_files() {
    // What `relume report` measures on is byte for byte `tests/data/envmaps/valid`, and decodes
    // as the file does.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid");
    let opts = relume::envmap::io::LoadOptions::default();
    for n in relume::report::ems::names() {
        let file = dir.join(format!("{n}.exr"));
        let bytes = relume::report::ems::bytes(n).unwrap();
        assert!(std::fs::read(&file).unwrap() == bytes, "{n}");
        let (from_file, _) = relume::envmap::io::load(&file, &opts).unwrap();
        assert!(relume::report::ems::load(n).unwrap() == from_file, "{n}");
    }
    assert!(relume::report::ems::bytes("nowhere").is_err());
    let shared = relume::report::motion::studio_em();
    assert!(std::fs::read(shared).unwrap() == relume::report::ems::bytes("studio").unwrap());
}

#[test]
fn report_and_demo_sources_do_not_name_the_source_tree() {
    // A path from `env!("CARGO_MANIFEST_DIR")` would still be found when the test runs the binary
    // in the checkout, but not by an installed binary: the report and the demo carry their data.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(root.join("src/report"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.extend([root.join("src/cli/report.rs"), root.join("src/cli/demo.rs")]);
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        assert!(
            !text.contains("CARGO_MANIFEST_DIR"),
            "{} names CARGO_MANIFEST_DIR",
            f.display()
        );
    }
}
