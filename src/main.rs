//! The `relume` command-line program: parses arguments into plain settings, then runs one job.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use relume::envmap::{io, EnvMap};
use relume::factor::Space;
use relume::fit::{NmSettings, Solver};
use relume::method::{procedural_em, FitReport, FitSettings, Fitter};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "relume",
    version,
    about = "Relight light-stage captures with SH + local lights"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Clone)]
struct FitArgs {
    /// SH order of the global part (m = (L+1)^2 photographs).
    #[arg(long, default_value_t = 2)]
    sh_order: usize,
    /// Number of local lights n (N = m + n).
    #[arg(long, default_value_t = 11)]
    local_lights: usize,
    /// Angular width (standard deviation) of the Gaussian local lights, degrees.
    #[arg(long, default_value_t = relume::method::DEFAULT_WIDTH_DEG)]
    width_deg: f64,
    /// Light list (TOML, see configs/lights/) instead of the hemisphere layout.
    #[arg(long)]
    lights: Option<PathBuf>,
    /// Solver of the weights.
    #[arg(long, value_enum, default_value_t = Solver::Exact)]
    solver: Solver,
    /// Objective space.
    #[arg(long, value_enum, default_value_t = relume::method::DEFAULT_OBJECTIVE)]
    objective: Space,
    /// Upper bound of the weights.
    #[arg(long, default_value_t = relume::method::DEFAULT_W_MAX)]
    w_max: f64,
    /// Nelder–Mead iteration cap.
    #[arg(long, default_value_t = 600)]
    max_iter: usize,
    /// Working resolution (width; height = width/2).
    #[arg(long, default_value_t = relume::method::DEFAULT_WORK_WIDTH)]
    work_width: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// What is photographed, and on which stage under which conditions (simulate, capture).
#[derive(clap::Args, Clone)]
struct SubjectArgs {
    /// Scene file or built-in name (head, helmet, plant, sphere).
    #[arg(long, default_value = "head")]
    scene: String,
    /// Stage file or built-in name (ls156, ls253, ...).
    #[arg(long, default_value = "ls253")]
    stage: String,
    /// Condition-set file or built-in name (9+11, 4+6, 4+16, 16+4, olat, sh2, sh4).
    #[arg(long, default_value = "9+11")]
    conditions: String,
}

/// `relume process`: a run file and its command-line overrides.
#[derive(clap::Args)]
struct ProcessArgs {
    /// The run file (configs/runs/*.toml).
    run: PathBuf,
    /// Override [output].sink: exr:DIR, exr-piz:DIR, png:DIR, y4m:FILE|-, y4m420:FILE|-, v4l2:DEV
    #[arg(long)]
    sink: Option<relume_pipeline::sink::SinkSpec>,
    /// Pace the replay at the capture rate.
    #[arg(long)]
    realtime: bool,
    /// Override [output].mode.
    #[arg(long, value_enum)]
    mode: Option<relume::process::RunModeCfg>,
    /// Override [fit].lambda.
    #[arg(long)]
    lambda: Option<f64>,
    /// Override [fit].temporal.
    #[arg(long, value_enum)]
    temporal: Option<relume::process::Temporal>,
    /// Print the run summary as JSON on stdout (not with a y4m:- sink).
    #[arg(long)]
    json: bool,
    /// Serve live control (status, edits, EM rotation, pause) and a web page on ADDR
    /// (IP:PORT or a port on 127.0.0.1); a token printed at start guards changes.
    #[arg(long)]
    control: Option<String>,
    /// A lighting edit, e.g. `light=L3:scale=0.5`, `light=dir:0,1,0:widen=0.4`, `sh:scale=1.2`
    /// (repeatable; see README "Lighting edits").
    #[arg(long = "edit")]
    edits: Vec<String>,
    /// Run one chunk of a plan made by `relume plan` (with --chunk).
    #[arg(long, requires = "chunk")]
    plan: Option<PathBuf>,
    /// The chunk of --plan to run (0..K-1; with Slurm: $SLURM_ARRAY_TASK_ID).
    #[arg(long, requires = "plan")]
    chunk: Option<usize>,
}

impl ProcessArgs {
    fn overrides(&self) -> relume::process::Overrides {
        relume::process::Overrides {
            sink: self.sink.clone(),
            realtime: self.realtime,
            mode: self.mode,
            lambda: self.lambda,
            temporal: self.temporal,
            edits: self.edits.clone(),
            controls: None,
        }
    }
}

/// `relume plan`: make a plan of chunks, or verify one.
#[derive(clap::Args)]
struct PlanArgs {
    /// The run file (not with --verify).
    #[arg(required_unless_present = "verify", conflicts_with = "verify")]
    run: Option<PathBuf>,
    /// Number of chunks K.
    #[arg(long, requires = "run")]
    chunks: Option<usize>,
    /// The plan directory to write.
    #[arg(long, requires = "run")]
    out: Option<PathBuf>,
    /// Frames of demuxer warm-up to try first (default: a few schedule periods).
    #[arg(long)]
    warmup: Option<u64>,
    /// Check a plan's chunks: every step once, the summed accounting; print reruns.
    #[arg(long, value_name = "PLAN")]
    verify: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Factorise an EM into SH + local lights and fit the combination weights.
    Fit {
        /// The EM (OpenEXR or Radiance .hdr, lat-long 2:1).
        #[arg(long)]
        env: PathBuf,
        /// NaN/Inf pixels.
        #[arg(long, value_enum, default_value_t = io::NonFinitePolicy::Reject)]
        non_finite: io::NonFinitePolicy,
        #[command(flatten)]
        fit: FitArgs,
    },
    /// Relight a capture (a recording or a camera) against an EM over time and stream it to a
    /// sink (the main job).
    Process(ProcessArgs),
    /// Split a recorded run into K chunks for a cluster (`--chunks K --out PLAN/`), or check
    /// the chunks' merged output (`--verify PLAN/`). See README "Running on a cluster (Slurm)".
    Plan(PlanArgs),
    /// Simulate a subject on a light stage: OLAT stack, condition photographs, ground truth.
    Simulate {
        #[command(flatten)]
        subject: SubjectArgs,
        #[arg(long)]
        out: PathBuf,
        /// Scene time, seconds.
        #[arg(long, default_value_t = 0.0)]
        time: f64,
        /// Also write every OLAT image.
        #[arg(long)]
        olat: bool,
        /// Also write the ground truth under this EM.
        #[arg(long)]
        env: Option<PathBuf>,
    },
    /// Record a simulated time-multiplexed capture (frame k lit by condition k mod N).
    Capture {
        #[command(flatten)]
        subject: SubjectArgs,
        #[arg(long)]
        out: PathBuf,
        /// Camera frames.
        #[arg(long, default_value_t = 120)]
        frames: u64,
        /// Camera frame rate.
        #[arg(long, default_value_t = 240.0)]
        fps: f64,
        /// A tracking (all-on) frame every T frames (T-1 a multiple of N).
        #[arg(long)]
        tracking_period: Option<u32>,
        /// Frames whose LEDs do not fire (comma-separated indices).
        #[arg(long, value_delimiter = ',')]
        drop: Vec<u64>,
        /// Skip the per-frame EXRs (fast form only).
        #[arg(long)]
        no_exr: bool,
        /// Hold the subject at this scene time in every frame (a motion-free reference).
        #[arg(long)]
        freeze_at: Option<f64>,
        /// Replace the scene's motion by a constant head turn about +Y, degrees per second.
        #[arg(long, allow_hyphen_values = true)]
        yaw_speed: Option<f64>,
        /// Image size WIDTHxHEIGHT instead of the scene's camera (e.g. 128x128 for a quick look).
        #[arg(long)]
        size: Option<String>,
        /// Write ground-truth relit frames at these scene times (comma-separated seconds) to OUT/truth/.
        #[arg(long, value_delimiter = ',')]
        truth_at: Vec<f64>,
        /// The EM of the ground-truth frames.
        #[arg(long)]
        truth_env: Option<PathBuf>,
    },
    /// Write the accuracy/time report (Markdown + SVG plots): every knob that trades one for the other.
    Report {
        /// Output directory.
        #[arg(long, default_value = "report_out")]
        out: PathBuf,
        /// Seconds instead of minutes: fewer EMs, tiny resolutions, 1-3 repeats.
        #[arg(long)]
        quick: bool,
        /// Only these sections (comma-separated: budget, solver, resolution, lights, precision,
        /// temporal, throughput, cluster, motion).
        #[arg(long = "section", value_delimiter = ',')]
        only: Vec<String>,
    },
    /// Relight basis photographs (a `relume simulate` directory) against an EM, with edits.
    Relight {
        /// Directory with index.json and one EXR per basis photograph.
        #[arg(long)]
        photos: PathBuf,
        /// The EM.
        #[arg(long)]
        env: PathBuf,
        /// A lighting edit (repeatable), e.g. light=L3:scale=0.5, light=L1:widen=0.4, sh:scale=1.2
        #[arg(long = "edit")]
        edits: Vec<String>,
        /// A saved edit file ([[edits]] tables).
        #[arg(long)]
        edit_file: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = relume::method::DEFAULT_OBJECTIVE)]
        objective: Space,
        #[arg(long, default_value_t = relume::method::DEFAULT_W_MAX)]
        w_max: f64,
        #[arg(long, default_value_t = relume::method::DEFAULT_WORK_WIDTH)]
        work_width: usize,
        /// Output EXR (linear).
        #[arg(long)]
        out: PathBuf,
        /// Also a tone-mapped PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// PNG exposure in stops.
        #[arg(long, default_value_t = 0.0)]
        exposure: f32,
    },
    /// Relight a simulated subject with SH-only, local-only and the fitted combination at one
    /// budget, compare each with the ground truth, and write the four images side by side.
    Eval {
        #[arg(long, default_value = "head")]
        scene: String,
        #[arg(long, default_value = "ls253")]
        stage: String,
        #[arg(long)]
        env: PathBuf,
        /// Budget N.
        #[arg(long, default_value_t = 20)]
        budget: usize,
        /// SH order of the combination (default: largest with (L+1)^2 <= N/2).
        #[arg(long)]
        sh_order: Option<usize>,
        #[arg(long, default_value_t = relume::method::DEFAULT_WIDTH_DEG)]
        width_deg: f64,
        #[arg(long, value_enum, default_value_t = relume::method::DEFAULT_OBJECTIVE)]
        objective: Space,
        #[arg(long, default_value_t = relume::method::DEFAULT_WORK_WIDTH)]
        work_width: usize,
        /// The fit of the combination: joint (default), paper (the paper's 12-weight fit), projected.
        #[arg(long, value_enum, default_value_t = relume::fit_joint::FitKind::Joint)]
        fit: relume::fit_joint::FitKind,
        /// Photograph through the stated camera sensor (12-bit, full well 10000 e-, read noise
        /// 10 e-, all-on frame at 80% of full well, fixed seed).
        #[arg(long)]
        noise: bool,
        /// Where to write the side-by-side PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The main job on built-in defaults (no files needed): fit the built-in EM and print the
    /// table; relight the default simulated subject against it (comparison PNG); record a short
    /// simulated performance and stream it through the relighting pipeline.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "demo_out")]
        out: PathBuf,
        /// Camera frames of the recorded performance.
        #[arg(long, default_value_t = 63)]
        frames: u64,
        #[command(flatten)]
        fit: FitArgs,
    },
}

/// `--work-width`: the working resolution's width (height = width / 2), as `relume fit` and
/// `relume eval` take it.
fn check_work_width(w: usize) -> Result<()> {
    let max = relume::method::MAX_WORK_WIDTH;
    if !(2..=max).contains(&w) || w % 2 != 0 {
        bail!("--work-width {w}: allowed: even numbers in 2..={max}");
    }
    Ok(())
}

/// The most local lights `relume fit` takes.
const MAX_LOCAL_LIGHTS: usize = 512;

fn settings(a: &FitArgs) -> Result<FitSettings> {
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
        Some(p) => Some(relume::lights::load_lights(p)?),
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

fn run_fit(em: &EnvMap, name: &str, a: &FitArgs, extra: Option<serde_json::Value>) -> Result<()> {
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

/// `relume demo`: every stage of the product on built-in inputs.
/// The demo's performance: at least one cycle of its 20 conditions (9 + 11), at most a minute at
/// its 240 fps (each frame of the moving head is rendered).
const DEMO_FRAMES: std::ops::RangeInclusive<u64> = 20..=14_400;

fn demo(out: &std::path::Path, frames: u64, fit: &FitArgs) -> Result<()> {
    use relume::sim::{capture, cli as simcli, conditions::SetSpec, scene::Scene};
    if !DEMO_FRAMES.contains(&frames) {
        bail!(
            "--frames {frames}: allowed range is {}..={} (one cycle of the 20 conditions to a minute at 240 fps)",
            DEMO_FRAMES.start(),
            DEMO_FRAMES.end()
        );
    }
    settings(fit)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // 1. The fit table on the built-in EM.
    let em = procedural_em(512);
    println!("== 1. factorise + fit (relume fit)");
    run_fit(
        &em,
        "built-in procedural EM (sky + sun + window)",
        fit,
        None,
    )?;
    let em_path = out.join("builtin_em.exr");
    io::write_exr(&em_path, &em, false)?;
    // 2. The simulated subject relit three ways against the ground truth (paper Fig. 1).
    println!("\n== 2. relit subject vs ground truth (relume eval)");
    let png = out.join("comparison.png");
    simcli::run_eval(&simcli::EvalArgs {
        scene: "head".into(),
        stage: "ls253".into(),
        env: em_path.clone(),
        settings: relume::sim::eval::EvalSettings::default(),
        json: false,
        png: Some(png.clone()),
    })?;
    println!(
        "  wrote {} (labelled: SH only | local only | paper fit | default fit | ceiling | ground truth)",
        png.display()
    );
    // The same with the stated camera sensor (issue 17): the ranking can change with noise.
    simcli::run_eval(&simcli::EvalArgs {
        scene: "head".into(),
        stage: "ls253".into(),
        env: em_path.clone(),
        settings: relume::sim::eval::EvalSettings {
            noise: Some(relume::sim::render::SensorNoise::default()),
            ..Default::default()
        },
        json: false,
        png: None,
    })?;
    // 3. A recorded time-multiplexed performance, relit by the streaming pipeline.
    println!(
        "\n== 3. record a moving performance and relight it (relume capture + relume process)"
    );
    let rec = out.join("capture");
    if rec.exists() {
        std::fs::remove_dir_all(&rec).with_context(|| format!("clearing {}", rec.display()))?;
    }
    let mut scene = Scene::load("head")?;
    scene.camera.width = 128;
    scene.camera.height = 128;
    let stage = simcli::load_stage("ls253")?;
    let set = SetSpec::load("9+11")?.build(&stage);
    let spec = capture::CaptureSpec {
        frames,
        fps: 240.0,
        write_exr: false,
        write_fast: true,
        ..Default::default()
    };
    capture::write_capture(&scene, &stage, &set, &spec, &rec)?;
    let relit = out.join("relit");
    let run = relume::process::RunFile {
        source: relume::process::SourceCfg {
            recording: Some(rec.clone()),
            ..Default::default()
        },
        demux: relume::process::DemuxCfg {
            mode: relume::process::Assembly::Sliding,
            ..Default::default()
        },
        basis: relume::process::BasisCfg {
            stage: "ls253".into(),
            conditions: "9+11".into(),
        },
        env: relume::process::EnvCfg {
            file: Some(em_path),
            spin_deg_per_s: Some(120.0),
            ..Default::default()
        },
        fit: relume::process::FitCfg::default(),
        output: relume::process::OutputCfg {
            sink: format!("png:{}", relit.display())
                .parse()
                .map_err(anyhow::Error::msg)?,
            ..Default::default()
        },
        ..Default::default()
    };
    let o = relume::process::build_and_run(
        run,
        std::path::Path::new("(built-in demo run)"),
        &Default::default(),
        relume_pipeline::run::StopFlag::new(),
    )?;
    o.summary.check_accounting().context("run accounting")?;
    println!("{}", o.summary);
    println!(
        "  wrote {} relit frames to {} (EM turning at 120 deg/s, joint fit calibrated on the capture)",
        o.summary.output_frames,
        relit.display()
    );
    Ok(())
}

/// `relume fit`: load the EM, report what the loader changed, fit and print.
fn cmd_fit(env: &std::path::Path, non_finite: io::NonFinitePolicy, fit: &FitArgs) -> Result<()> {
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

/// `relume process`: with `--control`, under the control server; else build, run, print the
/// summary, then check the accounting and that frames were written.
fn cmd_process(p: &ProcessArgs) -> Result<()> {
    if let Some(addr) = &p.control {
        return relume::control::run_with_control(&p.run, p.overrides(), addr);
    }
    let stop = relume_pipeline::run::StopFlag::new();
    stop.install_signal_handlers()
        .context("installing SIGINT/SIGTERM handlers")?;
    if let (Some(plan), Some(i)) = (&p.plan, p.chunk) {
        let r = relume::process::chunk::run_chunk(&p.run, plan, i, &p.overrides(), stop)?;
        eprintln!("chunk {i}: {:?}", r.steps);
        return Ok(());
    }
    let file = relume::process::RunFile::load(&p.run)?;
    // Issue 15: a progress bar on a terminal for offline runs, fed by the run's live metrics.
    let mut ov = p.overrides();
    let progress = (file.output.mode == relume::process::config::RunModeCfg::Offline)
        .then(|| {
            let controls = ov.controls.get_or_insert_with(Default::default).clone();
            let total = relume::process::progress::total_frames(&file);
            relume::process::progress::RunProgress::start(controls.metrics.clone(), total)
        })
        .flatten();
    let out = relume::process::build_and_run(file, &p.run, &ov, stop);
    drop(progress);
    let out = out?;
    // The summary first, so the numbers the checks below use are on screen.
    if p.json {
        println!("{}", serde_json::to_string(&out.summary)?);
    } else {
        eprintln!("{}", out.summary);
    }
    if let Some(m) = &out.motion {
        let pct = |n: u64, of: u64| {
            if of == 0 {
                0.0
            } else {
                100.0 * n as f64 / of as f64
            }
        };
        eprintln!(
            "motion compensation: {} steps along the flow ({} flows, {} photographs warped to a reference), {} unwarped for want of two tracking frames; unreliable flow {:.2}% of pixels (used unwarped), {:.2}% of samples outside the image (used unwarped)",
            m.steps,
            m.flows,
            m.aligned_photos,
            m.steps_without_flow,
            pct(m.counts.unreliable, m.counts.pixels),
            pct(m.counts.border, m.counts.border + m.counts.warped)
        );
    }
    out.summary.check_accounting().context("run accounting")?;
    if let Some(why) = out.why_no_output() {
        bail!("{}: no frame written: {why}", p.run.display());
    }
    Ok(())
}

/// `relume plan`: make a plan, or verify one (non-zero exit when anything is missing).
fn cmd_plan(a: PlanArgs) -> Result<()> {
    use relume::process::chunk;
    let PlanArgs {
        run,
        chunks,
        out,
        warmup,
        verify,
    } = a;
    if let Some(dir) = verify {
        let v = chunk::verify_plan(&dir)?;
        print!("{}", v.report(&dir));
        if !v.ok() {
            bail!("{}: plan not complete", dir.display());
        }
        return Ok(());
    }
    let (Some(run), Some(k), Some(out)) = (run, chunks, out) else {
        bail!("relume plan RUN.toml --chunks K --out PLAN/  (or: relume plan --verify PLAN/)");
    };
    let opts = chunk::PlanOptions { chunks: k, warmup };
    let plan = chunk::make_plan(&run, &relume::process::Overrides::default(), &opts, &out)?;
    let t = &plan.totals;
    eprintln!(
        "{}: {} chunks over {} steps ({} frames, {} track points)",
        out.display(),
        plan.chunks.len(),
        t.time_steps,
        t.input_frames,
        plan.track.points
    );
    for c in &plan.chunks {
        eprintln!(
            "  chunk {}: steps {}..{}, frames {}..{} (warm-up {}, tail {})",
            c.index, c.steps[0], c.steps[1], c.frames[0], c.frames[1], c.warmup, c.tail
        );
    }
    Ok(())
}

/// The edits of `relume relight`: an edit file's, then every `--edit`.
fn edit_set(
    edits: &[String],
    edit_file: Option<&std::path::Path>,
) -> Result<relume::edits::EditSet> {
    let mut list = Vec::new();
    if let Some(f) = edit_file {
        list.extend(relume::edits::EditFile::load(f)?.edit_set().edits);
    }
    for e in edits {
        list.push(relume::edits::parse_edit_spec(e).with_context(|| format!("--edit {e}"))?);
    }
    Ok(relume::edits::EditSet::new(list))
}

/// `relume relight`: relight the photo directory, write the EXR (and a PNG), print the weights.
fn cmd_relight(
    args: relume::photos::RelightArgs,
    out: &std::path::Path,
    png: Option<&std::path::Path>,
    exposure: f32,
) -> Result<()> {
    let (img, x) = relume::photos::relight_dir(&args)?;
    img.write_exr(out)?;
    if let Some(p) = png {
        relume::image::Image::write_png_row(&[&img], 2f32.powf(exposure), p)?;
    }
    let w: Vec<String> = x.iter().map(|v| format!("{v:.3}")).collect();
    eprintln!(
        "wrote {} (weights after edits: [{}])",
        out.display(),
        w.join(", ")
    );
    Ok(())
}

/// Exit status when the output could not be written (a sink or disk fault during a run).
const EXIT_FAULT: u8 = 1;
/// Exit status for every error in the command line or in an input (file, run file, scene,
/// photographs, EM, recording); clap uses the same status for usage errors.
const EXIT_INPUT: u8 = 2;

/// The exit status of a failed command: [`EXIT_FAULT`] when writing the output failed,
/// [`EXIT_INPUT`] for everything else (README "Exit status").
fn exit_status(e: &anyhow::Error) -> u8 {
    use relume_pipeline::run::RunError;
    let output_fault = e.chain().any(|c| {
        matches!(c.downcast_ref::<RunError>(), Some(RunError::Sink { .. }))
            || c.downcast_ref::<std::io::Error>().is_some_and(|io| {
                matches!(
                    io.kind(),
                    std::io::ErrorKind::StorageFull | std::io::ErrorKind::WriteZero
                )
            })
    });
    if output_fault {
        EXIT_FAULT
    } else {
        EXIT_INPUT
    }
}

/// The error and its causes on one line, each cause once: many errors already print their
/// source in their own message, so a cause whose text is already there is not repeated.
fn error_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for c in e.chain() {
        let t = c.to_string();
        if !out.contains(&t) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&t);
        }
    }
    out
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run(cli.cmd) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {}", error_text(&e));
            std::process::ExitCode::from(exit_status(&e))
        }
    }
}

/// Runs one subcommand.
// long-fn: one arm per subcommand, each only moving the parsed flags into its job's settings.
fn run(cmd: Cmd) -> Result<()> {
    match cmd {
        Cmd::Fit {
            env,
            non_finite,
            fit,
        } => cmd_fit(&env, non_finite, &fit),
        Cmd::Process(p) => cmd_process(&p),
        Cmd::Plan(a) => cmd_plan(a),
        Cmd::Simulate {
            subject:
                SubjectArgs {
                    scene,
                    stage,
                    conditions,
                },
            out,
            time,
            olat,
            env,
        } => {
            if !time.is_finite() {
                bail!("--time {time}: must be a finite scene time, seconds");
            }
            relume::sim::cli::run_simulate(&relume::sim::cli::SimulateArgs {
                scene,
                stage,
                conditions,
                out,
                time,
                write_olat: olat,
                env,
            })
        }
        Cmd::Capture {
            subject:
                SubjectArgs {
                    scene,
                    stage,
                    conditions,
                },
            out,
            frames,
            fps,
            tracking_period,
            drop,
            no_exr,
            freeze_at,
            yaw_speed,
            size,
            truth_at,
            truth_env,
        } => relume::sim::cli::run_capture(&relume::sim::cli::CaptureArgs {
            scene,
            stage,
            conditions,
            out,
            spec: relume::sim::capture::CaptureSpec {
                frames,
                fps,
                tracking_period,
                drop,
                write_exr: !no_exr,
                freeze_at,
                ..Default::default()
            },
            yaw_speed,
            size,
            truth_at,
            truth_env,
        }),
        Cmd::Report { out, quick, only } => {
            let s = relume::report::run_report(&relume::report::ReportArgs { out, quick, only })?;
            eprintln!("wrote {}", s.report.display());
            Ok(())
        }
        Cmd::Relight {
            photos,
            env,
            edits,
            edit_file,
            objective,
            w_max,
            work_width,
            out,
            png,
            exposure,
        } => cmd_relight(
            relume::photos::RelightArgs {
                photos,
                env: io::load(&env, &Default::default())?.0,
                objective,
                w_max,
                work_width,
                edits: edit_set(&edits, edit_file.as_deref())?,
            },
            &out,
            png.as_deref(),
            exposure,
        ),
        Cmd::Eval {
            scene,
            stage,
            env,
            budget,
            sh_order,
            width_deg,
            objective,
            work_width,
            fit,
            noise,
            png,
            json,
        } => {
            check_work_width(work_width)?;
            if budget == 0 || budget > MAX_LOCAL_LIGHTS {
                bail!("--budget {budget}: allowed range is 1..={MAX_LOCAL_LIGHTS}");
            }
            if let Some(o) = sh_order.filter(|&o| o > 8) {
                bail!("--sh-order {o}: allowed range is 0..=8");
            }
            if !(width_deg > 0.0 && width_deg <= 180.0) {
                bail!("--width-deg {width_deg}: allowed range is (0, 180]");
            }
            relume::sim::cli::run_eval(&relume::sim::cli::EvalArgs {
                scene,
                stage,
                env,
                settings: relume::sim::eval::EvalSettings {
                    budget,
                    sh_order,
                    width_deg,
                    work_width,
                    objective,
                    fit,
                    noise: noise.then(relume::sim::render::SensorNoise::default),
                    ..Default::default()
                },
                json,
                png,
            })
        }
        Cmd::Demo { out, frames, fit } => demo(&out, frames, &fit),
    }
}
