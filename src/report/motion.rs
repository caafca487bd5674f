//! The report's motion section, and the measurement the motion tests share: a head
//! turning at a stated speed is captured time-multiplexed (9+11 on ls253, a tracking frame every
//! 21 frames), relit by `relume process` without and with motion compensation, and compared with
//! the same run on a capture whose subject is frozen at the step's instant (the motion-free relit
//! frame: same photographs' lighting, same fit, no motion). Errors are split into the whole image,
//! the silhouette band (pixels within 3 px of the frozen subject's outline) and the rest.
//! With a truth EM, the dense-stage ground truth at the step's instant is compared as well (that
//! error also holds the basis's own error).

use super::svg::{Plot, Series};
use super::{num, Ctx, Section, Table};
use crate::flow::warp::{warp_planar, warp_planar_many};
use crate::flow::{estimate_grid, relight_compensated, time_offsets, Flow, FlowGrid, FlowSettings};
use crate::process::config::{FlowResolution, WarpMode};
use crate::sim::capture::{write_capture, write_truth, CaptureSpec};
use crate::sim::image::Image;
use crate::sim::scene::Scene;
use anyhow::{Context, Result};
use half::f16;
use std::path::{Path, PathBuf};

/// Tracking period of the motion captures (N = 20 conditions + 1 tracking frame).
pub const PERIOD: u32 = 21;
/// Block step measured: the first with two tracking frames behind it.
pub const STEP: u64 = 1;
/// Width of the silhouette band, pixels.
pub const BAND_PX: usize = 3;
/// Primary rays per pixel of the motion captures (the simulator's `antialias` effect): a
/// sensor's pixel integrates its area, and with one ray through the centre the outline is a
/// hard staircase that flips whole pixels under sub-pixel motion, which no camera records and
/// no warp can undo (at 160², 120 °/s it held most of the silhouette band's error). 4 rays (2 × 2
/// strata) is the cheapest stratified pattern; the report also measures 1 and 16.
pub const PIXEL_SAMPLES: usize = 4;

/// `scene` as the motion measurements render it: `px` × `px`, each pixel integrating its
/// area with `samples` rays (1 = one centred ray, the simulator's default).
#[must_use]
pub fn motion_scene(scene: &Scene, px: usize, samples: usize) -> Scene {
    let mut s = scene.clone();
    s.camera.width = px;
    s.camera.height = px;
    s.effects.antialias = samples > 1;
    s.antialias.samples = samples.max(1);
    s
}

/// Relative errors against a reference, split by region.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct RegionErrors {
    /// `‖a − ref‖ / ‖ref‖` over the whole image.
    pub whole: f64,
    /// The silhouette band's share: `‖a − ref‖_band / ‖ref‖`.
    pub band: f64,
    /// The rest's share: `‖a − ref‖_rest / ‖ref‖` (`whole² = band² + rest²`).
    pub rest: f64,
}

/// One measured head turn.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MotionMeasure {
    /// Head-turn speed, degrees per second.
    pub speed: f64,
    /// Camera frame rate.
    pub fps: f64,
    /// Uncompensated step against the frozen subject's.
    pub none: RegionErrors,
    /// Compensated step against the frozen subject's, one per warp asked for (in order).
    pub tracking: Vec<RegionErrors>,
    /// Against the dense-stage ground truth (when a truth EM is given): frozen, none, then each
    /// warp's.
    pub vs_truth: Option<Vec<f64>>,
    /// The first warp's share of pixels whose flow was unreliable, and of samples outside the
    /// image, per cent.
    pub fallback_pct: [f64; 2],
    /// The relit frames (frozen, none, then each warp's), for strips.
    #[serde(skip)]
    pub images: Vec<Image>,
}

/// The silhouette band of a reference frame: pixels within `k` px of both the subject (luminance
/// above 1e-3 of the frame's maximum) and the background.
#[must_use]
pub fn silhouette_band(reference: &Image, k: usize) -> Vec<bool> {
    let (w, h) = (reference.width, reference.height);
    let lum: Vec<f32> = reference.data.iter().map(|p| p[0] + p[1] + p[2]).collect();
    let max = lum.iter().copied().fold(0.0f32, f32::max);
    let m: Vec<bool> = lum.iter().map(|&l| l > 1e-3 * max).collect();
    let k = k as isize;
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let (mut fg, mut bg) = (false, false);
            for dy in -k..=k {
                for dx in -k..=k {
                    let (qx, qy) = (x + dx, y + dy);
                    if qx >= 0 && qy >= 0 && (qx as usize) < w && (qy as usize) < h {
                        if m[qy as usize * w + qx as usize] {
                            fg = true;
                        } else {
                            bg = true;
                        }
                    }
                }
            }
            fg && bg
        })
        .collect()
}

/// Errors of `a` against `reference`, split by `band`.
#[must_use]
pub fn region_errors(a: &Image, reference: &Image, band: &[bool]) -> RegionErrors {
    let (mut eb, mut er, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for (i, (p, q)) in a.data.iter().zip(&reference.data).enumerate() {
        for c in 0..3 {
            let d = f64::from(p[c] - q[c]);
            n += f64::from(q[c]) * f64::from(q[c]);
            if band[i] {
                eb += d * d;
            } else {
                er += d * d;
            }
        }
    }
    let n = n.max(1e-300);
    RegionErrors {
        whole: ((eb + er) / n).sqrt(),
        band: (eb / n).sqrt(),
        rest: (er / n).sqrt(),
    }
}

/// The shared EM the motion runs are lit by ([`super::ems`]).
const EM: &str = "studio";

/// Where a measurement in `dir` finds its EM: [`capture_setup`] writes it there.
fn em_in(dir: &Path) -> PathBuf {
    dir.join(format!("{EM}.exr"))
}

/// The shared studio EM of the motion runs as a file, for callers outside a measurement's
/// directory (tests, tools): see [`super::ems::shared_file`].
///
/// # Panics
/// When the system temporary directory cannot be written.
#[must_use]
pub fn studio_em() -> PathBuf {
    super::ems::shared_file(EM).unwrap_or_else(|e| panic!("the studio EM as a file: {e:#}"))
}

/// A run file for `rec` with this compensation, writing EXR frames to `out`, demux `"block"`
/// or `"sliding"`.
fn run_file(
    dir: &Path,
    rec: &Path,
    out: &Path,
    compensate: &str,
    res: FlowResolution,
    warp: WarpMode,
    demux: &str,
) -> Result<PathBuf> {
    let warp = match warp {
        WarpMode::Reference => "reference",
        WarpMode::Direct => "direct",
    };
    let res = match res {
        FlowResolution::Auto => "auto",
        FlowResolution::Full => "full",
        FlowResolution::Half => "half",
        FlowResolution::Quarter => "quarter",
        FlowResolution::Eighth => "eighth",
    };
    // The paper's fit (non-negative weights): the joint fit's coefficients alternate in sign,
    // which amplifies what misalignment the warp leaves (the motion test at 120 °/s: away from
    // the outline the joint fit leaves 0.52 of uncompensated with the direct warp, 0.43 with
    // the reference warp; the paper's fit 0.44 and 0.35).
    let text = format!(
        "[source]\nrecording = {rec:?}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
         [demux]\nmode = \"{demux}\"\nphase = \"labels\"\n[env]\nfile = {em:?}\n[fit]\nmethod = \"paper\"\ntemporal = \"none\"\n\
         [output]\nsink = \"exr:{out}\"\nworkers = 1\n[motion]\ncompensate = \"{compensate}\"\nflow_resolution = \"{res}\"\nwarp = \"{warp}\"\n",
        em = em_in(dir),
        out = out.display(),
    );
    let p = dir.join(format!(
        "run-{compensate}-{}.toml",
        out.file_name().and_then(|s| s.to_str()).unwrap_or("x")
    ));
    std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    Ok(p)
}

/// Runs `relume process` on a run file; returns the measured step's frame and the run's motion
/// counts.
fn process(
    run: &Path,
    out: &Path,
) -> Result<(
    Image,
    Option<crate::process::compensate::CompensationTotals>,
)> {
    process_step(run, out, STEP)
}

/// [`process`], returning step `step`'s frame.
fn process_step(
    run: &Path,
    out: &Path,
    step: u64,
) -> Result<(
    Image,
    Option<crate::process::compensate::CompensationTotals>,
)> {
    let file = crate::process::RunFile::load(run)?;
    let o = crate::process::build_and_run(
        file,
        run,
        &crate::process::Overrides::default(),
        relume_pipeline::run::StopFlag::new(),
    )?;
    o.summary.check_accounting().context("run accounting")?;
    let f = out.join(format!("frame.{step:06}.exr"));
    Ok((Image::read_exr(&f)?, o.motion))
}

/// The motion captures' stage (ls253), condition set (9+11) and capture of `frames` at `fps`
/// with a tracking frame every [`PERIOD`], fast form only; creates `dir` and writes the EM of the
/// runs into it ([`em_in`]).
fn capture_setup(
    dir: &Path,
    frames: u64,
    fps: f64,
) -> Result<(
    crate::stage::Stage,
    crate::sim::conditions::ConditionSet,
    CaptureSpec,
)> {
    std::fs::create_dir_all(dir)?;
    super::ems::write(EM, dir)?;
    let stage = crate::stage::load_stage("ls253")?;
    let set = crate::sim::conditions::SetSpec::load("9+11")?.build(&stage);
    let spec = CaptureSpec {
        frames,
        fps,
        tracking_period: Some(PERIOD),
        write_exr: false,
        ..CaptureSpec::default()
    };
    Ok((stage, set, spec))
}

/// Captures a head turn at `speed` °/s and `fps`, relights block step [`STEP`] without and with
/// compensation and with the subject frozen, in `dir` (created; left for the caller to remove).
///
/// # Errors
/// Writing the captures, a run failing, reading its frames.
pub fn measure_case(
    scene: &Scene,
    speed: f64,
    fps: f64,
    res: FlowResolution,
    warps: &[WarpMode],
    truth: bool,
    dir: &Path,
) -> Result<MotionMeasure> {
    let moving = scene.clone().with_yaw_speed(speed);
    let frames = u64::from(PERIOD) * (STEP + 1);
    // Block step k uses frames kT+1 ..= kT+20; its timestamp is their centre.
    let first = STEP * u64::from(PERIOD) + 1;
    let t_s = (first as f64 + (first + 19) as f64) / 2.0 / fps;
    let (stage, set, spec) = capture_setup(dir, frames, fps)?;
    let (rec_m, rec_f) = (dir.join("moving"), dir.join("frozen"));
    write_capture(&moving, &stage, &set, &spec, &rec_m)?;
    write_capture(
        &moving,
        &stage,
        &set,
        &CaptureSpec {
            freeze_at: Some(t_s),
            ..spec.clone()
        },
        &rec_f,
    )?;
    let mut imgs = Vec::new();
    let mut motion = None;
    let runs = [
        (
            &rec_f,
            "out-frozen".to_string(),
            "none",
            WarpMode::default(),
        ),
        (&rec_m, "out-none".into(), "none", WarpMode::default()),
    ]
    .into_iter()
    .chain(
        warps
            .iter()
            .enumerate()
            .map(|(i, &w)| (&rec_m, format!("out-tracking{i}"), "tracking", w)),
    );
    for (rec, name, comp, warp) in runs {
        let out = dir.join(name);
        let run = run_file(dir, rec, &out, comp, res, warp, "block")?;
        let (img, m) = process(&run, &out)?;
        imgs.push(img);
        if m.is_some() && motion.is_none() {
            motion = m;
        }
    }
    let band = silhouette_band(&imgs[0], BAND_PX);
    let none = region_errors(&imgs[1], &imgs[0], &band);
    let tracking = imgs[2..]
        .iter()
        .map(|im| region_errors(im, &imgs[0], &band))
        .collect();
    let vs_truth = if truth {
        let env = crate::cli::simulate::load_env(&em_in(dir))?;
        let t = write_truth(&moving, &stage, &env, &[t_s], &dir.join("truth"))?;
        let gt = Image::read_exr(&dir.join("truth").join(&t[0].file))?;
        Some(
            imgs.iter()
                .map(|a| crate::sim::image::relative_rmse(a, &gt))
                .collect(),
        )
    } else {
        None
    };
    let m = motion.unwrap_or_default();
    let pct = |n: u64, of: u64| {
        if of == 0 {
            0.0
        } else {
            100.0 * n as f64 / of as f64
        }
    };
    Ok(MotionMeasure {
        speed,
        fps,
        none,
        tracking,
        vs_truth,
        fallback_pct: [
            pct(m.counts.unreliable, m.counts.pixels),
            pct(m.counts.border, m.counts.border + m.counts.warped),
        ],
        images: imgs,
    })
}

/// A sliding run of a head turn with both warps.
#[derive(Clone, Debug)]
pub struct SlidingMeasure {
    /// Step [`SLIDING_STEP`]'s frame: uncompensated, reference warp, direct warp.
    pub images: [Image; 3],
    /// The reference and direct runs' compensation counts.
    pub totals: [crate::process::compensate::CompensationTotals; 2],
    /// Photographs captured (tracking frames excluded).
    pub photos: u64,
}

/// The sliding step [`sliding_case`] returns: three tracking periods in.
pub const SLIDING_STEP: u64 = 3 * PERIOD as u64;

/// Captures a head turn at `speed` °/s and `fps` (five tracking periods) and relights it in
/// sliding demux without compensation and with each warp, in `dir` (created; left for the
/// caller to remove).
///
/// # Errors
/// Writing the capture, a run failing, reading its frames.
pub fn sliding_case(scene: &Scene, speed: f64, fps: f64, dir: &Path) -> Result<SlidingMeasure> {
    let frames = 5 * u64::from(PERIOD);
    let (stage, set, spec) = capture_setup(dir, frames, fps)?;
    let rec = dir.join("moving");
    write_capture(
        &scene.clone().with_yaw_speed(speed),
        &stage,
        &set,
        &spec,
        &rec,
    )?;
    let mut images = Vec::new();
    let mut totals = Vec::new();
    for (name, comp, warp) in [
        ("none", "none", WarpMode::Reference),
        ("reference", "tracking", WarpMode::Reference),
        ("direct", "tracking", WarpMode::Direct),
    ] {
        let out = dir.join(format!("out-sliding-{name}"));
        let run = run_file(dir, &rec, &out, comp, FlowResolution::Half, warp, "sliding")?;
        let (img, m) = process_step(&run, &out, SLIDING_STEP)?;
        images.push(img);
        totals.extend(m);
    }
    let [a, b, c]: [Image; 3] = images
        .try_into()
        .map_err(|_| anyhow::anyhow!("three runs"))?;
    let totals: [_; 2] = totals
        .try_into()
        .map_err(|_| anyhow::anyhow!("two compensated runs"))?;
    Ok(SlidingMeasure {
        images: [a, b, c],
        totals,
        photos: frames - frames / u64::from(PERIOD),
    })
}

/// What motion compensation costs, ms (medians), at one size and flow resolution.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct MotionCost {
    /// The flow between two tracking frames, on its grid (once per tracking pair).
    pub flow: f64,
    /// Upsampling it to every pixel (`warp = "direct"`, once per pair).
    pub upsample: f64,
    /// Moving it to a step's instant on the grid (`reference`, every step).
    pub shift_grid: f64,
    /// Moving it to a step's instant at every pixel (`direct`, every step).
    pub shift_full: f64,
    /// Warping one photograph to the reference instant (`reference`).
    pub photo_warp: f64,
    /// Per photograph, re-aligning a window's N photographs to a new pair's instant in one
    /// batch (`reference`, sliding: at every pair change; block: every step).
    pub photo_batch: f64,
    /// Warping the relit frame to the step's instant (`reference`, every step).
    pub out_warp: f64,
    /// The direct compensated relight of N photographs (every step).
    pub direct: f64,
    /// The plain relight of N photographs.
    pub plain: f64,
}

impl MotionCost {
    /// Photographs per output frame, and output frames per tracking pair, in sliding demux.
    const N: f64 = 20.0;
    const PERIOD: f64 = PERIOD as f64;

    /// Added per output frame by `warp = "reference"` in sliding demux: the flow once per
    /// period, each photograph warped once to the new pair's instant when it arrives and once
    /// more, in the window's batch, when the pair changes (N per period), and the relit frame's
    /// warp.
    #[must_use]
    pub fn reference_sliding(&self) -> f64 {
        self.flow / Self::PERIOD
            + self.shift_grid
            + self.photo_warp
            + Self::N / Self::PERIOD * self.photo_batch
            + self.out_warp
    }

    /// Added per output frame by `warp = "reference"` in block demux (a batch of N photo warps
    /// a step).
    #[must_use]
    pub fn reference_block(&self) -> f64 {
        self.flow + self.shift_grid + Self::N * self.photo_batch + self.out_warp
    }

    /// Added per output frame by `warp = "direct"` in sliding demux.
    #[must_use]
    pub fn direct_sliding(&self) -> f64 {
        (self.flow + self.upsample) / Self::PERIOD + self.shift_full + self.direct - self.plain
    }

    /// Added per output frame by `warp = "direct"` in block demux.
    #[must_use]
    pub fn direct_block(&self) -> f64 {
        self.flow + self.upsample + self.shift_full + self.direct - self.plain
    }
}

/// [`MotionCost`] at `w × h` with N = 20 synthetic photographs of a smooth pattern that
/// stretches as it moves (the flow varies across the frame, as on a turning head), flow at
/// `1/scale`; medians of `reps`.
#[must_use]
pub fn cost_ms(w: usize, h: usize, scale: usize, reps: usize) -> MotionCost {
    let plane = w * h;
    let frame = |shift: f32, k: usize| -> Vec<f16> {
        let mut v = vec![f16::ZERO; 3 * plane];
        for ch in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let fx = x as f32 - shift * (0.5 + x as f32 / w as f32);
                    let s = 1.0 + 0.5 * (fx * 0.05 + k as f32).sin() * (y as f32 * 0.04).cos();
                    v[ch * plane + y * w + x] = f16::from_f32(s * (1.0 + 0.1 * ch as f32));
                }
            }
        }
        v
    };
    let a = frame(0.0, 0);
    let b = frame(2.0 * scale as f32, 0);
    let photos: Vec<Vec<f16>> = (0..20).map(|k| frame(0.1 * k as f32, k)).collect();
    let refs: Vec<&[f16]> = photos.iter().map(Vec::as_slice).collect();
    let coefs = vec![[0.05f32, 0.05, 0.05]; 20];
    let times: Vec<f64> = (0..20).map(|k| f64::from(k as u32 + 1) / 1000.0).collect();
    let taus = time_offsets(&times, 0.0105, 0.0, 0.021).unwrap_or_default();
    let s = FlowSettings {
        scale,
        ..FlowSettings::default()
    };
    let mut out = vec![0.0f32; 3 * plane];
    let mut grid = FlowGrid::zero(w, h, 1, 1);
    let mut c = MotionCost {
        flow: super::time_ms(reps, || {
            grid = estimate_grid(&a, &b, w, h, &s);
        }),
        ..MotionCost::default()
    };
    let mut flow = Flow::zero(w, h);
    c.upsample = super::time_ms(reps, || flow = grid.to_flow());
    c.shift_grid = super::time_ms(reps, || grid.at_instant(1.5));
    c.shift_full = super::time_ms(reps, || flow.at_instant(1.5));
    let mut aligned = vec![f16::ZERO; 3 * plane];
    c.photo_warp = super::time_ms(reps, || warp_planar(&photos[3], &grid, -0.8, &mut aligned));
    // The batch at a pair change: the window's photographs, each with its own offset.
    let batch_taus: Vec<f32> = (0..20).map(|k| -1.0 + k as f32 / 21.0).collect();
    let mut batch_out: Vec<Vec<f16>> = (0..20).map(|_| vec![f16::ZERO; 3 * plane]).collect();
    c.photo_batch = super::time_ms(reps, || {
        let mut views: Vec<&mut [f16]> = batch_out.iter_mut().map(Vec::as_mut_slice).collect();
        warp_planar_many(&refs, &grid, &batch_taus, &mut views)
    }) / 20.0;
    let relit = out.clone();
    // A fresh field per warp, as in a run (each step's field is moved to its own instant), so
    // any state a field builds on first use is paid here too (a per-field table once hid ~5 ms
    // a step from this column). The clone of the grid is inside the timing: a slight
    // overestimate.
    let fresh = grid.at_instant(0.5);
    c.out_warp = super::time_ms(reps, || {
        let g = fresh.clone();
        warp_planar(&relit, &g, 0.5, &mut out)
    });
    c.direct = super::time_ms(reps, || {
        relight_compensated(&refs, &coefs, &taus, &flow, &mut out)
    });
    c.plain = super::time_ms(reps, || {
        crate::relight::relight_planar_f16(&refs, &coefs, plane, &mut out)
    });
    c
}

/// `(°/s, fps)` of the full report's cases, and of the quick report's.
const CASES: &[(f64, f64)] = &[
    (0.0, 1000.0),
    (30.0, 1000.0),
    (120.0, 1000.0),
    (360.0, 1000.0),
    (0.0, 500.0),
    (30.0, 500.0),
    (120.0, 500.0),
    (360.0, 500.0),
];
const QUICK_CASES: &[(f64, f64)] = &[(0.0, 1000.0), (120.0, 1000.0)];

/// The motion section.
///
/// # Errors
/// A capture or a run failing.
pub fn motion(ctx: &Ctx) -> Result<Section> {
    let mut sec = Section::new(
        "9. Motion compensation",
        "A head turning about +Y at constant speed, captured time-multiplexed (9+11 on ls253, one tracking frame every 21), block demux, studio EM, no temporal filter. Block step 1 is relit without compensation (`[motion] compensate = \"none\"`) and with it (`\"tracking\"`: Horn–Schunck flow between the two newest tracking frames). `warp = \"reference\"` (the default) warps each photograph once to the newest tracking frame, relights, and warps the relit frame to the step's instant; `warp = \"direct\"` samples each photograph along the flow at the step's instant. Both are compared with the same run on a capture whose subject is frozen at that instant (the motion-free relit frame). `band` = the share of the error within 3 px of the frozen subject's outline, `rest` = elsewhere (whole² = band² + rest²). `vs truth` compares with the dense-stage ground truth at the instant (it also holds the basis's own error).",
    );
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!("relume-motion-{}-{nanos}", std::process::id()));
    let res = if ctx.quick { 48 } else { 128 };
    let scene = motion_scene(&ctx.scene, res, PIXEL_SAMPLES);
    let cases: &[(f64, f64)] = if ctx.quick { QUICK_CASES } else { CASES };
    let warps: &[WarpMode] = if ctx.quick {
        &[WarpMode::Reference]
    } else {
        &[WarpMode::Reference, WarpMode::Direct]
    };
    let mut head: Vec<String> = vec![
        "fps".into(),
        "°/s".into(),
        "none: whole / band / rest".into(),
    ];
    for w in warps {
        head.push(format!("{}: whole / band / rest", warp_name(*w)));
    }
    head.push(format!("whole cut ({})", warp_name(warps[0])));
    head.push(format!(
        "vs truth: frozen / none / {}",
        warps
            .iter()
            .map(|w| warp_name(*w))
            .collect::<Vec<_>>()
            .join(" / ")
    ));
    head.push("unreliable / border %".into());
    let head: Vec<&str> = head.iter().map(String::as_str).collect();
    let mut t = Table::new(
        &format!("Relit error of block step 1 against the frozen subject's, {res}² px, {PIXEL_SAMPLES} rays per pixel (effect `antialias`), flow at half resolution. {}",
            ctx.machine.line(1)
        ),
        &head,
    );
    let mut truth_120: Option<Vec<f64>> = None;
    let mut series: Vec<Series> = Vec::new();
    let mut strip: Option<Vec<Image>> = None;
    for (i, &(speed, fps)) in cases.iter().enumerate() {
        let m = measure_case(
            &scene,
            speed,
            fps,
            FlowResolution::Half,
            warps,
            !ctx.quick,
            &dir.join(format!("c{i}")),
        )?;
        let _ = std::fs::remove_dir_all(dir.join(format!("c{i}")));
        if (speed, fps) == (120.0, 1000.0) {
            truth_120.clone_from(&m.vs_truth);
        }
        t.push(case_row(&m));
        let mut add = |name: String, e: f64| {
            let k = series
                .iter()
                .position(|s| s.name == name)
                .unwrap_or_else(|| {
                    series.push(Series {
                        name,
                        points: vec![],
                    });
                    series.len() - 1
                });
            series[k].points.push((speed.max(1.0), e.max(1e-6)));
        };
        add(format!("none, {fps:.0} fps"), m.none.whole);
        for (w, e) in warps.iter().zip(&m.tracking) {
            add(format!("{}, {fps:.0} fps", warp_name(*w)), e.whole);
        }
        if speed == cases.iter().map(|c| c.0).fold(0.0, f64::max) && strip.is_none() {
            strip = Some(m.images[..3].to_vec());
        }
    }
    sec.tables.push(t);
    sec.tables.push(pixel_sampling_table(ctx, res, &dir)?);
    let _ = std::fs::remove_dir_all(&dir);
    sec.plots.push(ctx.plot(
        "motion_error",
        Plot {
            title: "Relit error vs head-turn speed (0 °/s drawn at 1)".into(),
            x_label: "head turn, °/s".into(),
            y_label: "relative error vs frozen subject".into(),
            log_x: true,
            log_y: true,
            caption: String::new(),
            series,
        },
    )?);
    if let Some(imgs) = strip {
        let f = write_strip(ctx, &imgs)?;
        sec.notes.push(format!(
            "Before/after at the fastest turn (frozen | none | tracking, reference warp): ![motion strip]({f})"
        ));
    }
    let (costs, sliding_1080) = cost_table(ctx);
    sec.tables.push(costs);
    record_costs(ctx, truth_120.as_deref(), sliding_1080);
    Ok(sec)
}

/// The 120 °/s, 1000 fps case with the simulated camera's pixels sampled by 1 ray (the
/// simulator's default: a hard, aliased outline), [`PIXEL_SAMPLES`] and 16 rays, reference warp:
/// how much of the measured error is the simulated camera's aliasing rather than motion.
fn pixel_sampling_table(ctx: &Ctx, res: usize, dir: &Path) -> Result<Table> {
    let mut t = Table::new(
        &format!(
            "Pixel sampling of the simulated camera: 120 °/s at 1000 fps, {res}² px, flow at half resolution, reference warp. {}",
            ctx.machine.line(1)
        ),
        &[
            "rays per pixel",
            "none: whole / band / rest",
            "reference: whole / band / rest",
            "whole cut",
        ],
    );
    let counts: &[usize] = if ctx.quick {
        &[1, PIXEL_SAMPLES]
    } else {
        &[1, PIXEL_SAMPLES, 16]
    };
    for &n in counts {
        let sub = dir.join(format!("rays{n}"));
        let m = measure_case(
            &motion_scene(&ctx.scene, res, n),
            120.0,
            1000.0,
            FlowResolution::Half,
            &[WarpMode::Reference],
            false,
            &sub,
        )?;
        let _ = std::fs::remove_dir_all(&sub);
        t.push(vec![
            n.to_string(),
            regions(&m.none),
            regions(&m.tracking[0]),
            format!("{:.0}%", 100.0 * (1.0 - m.tracking[0].whole / m.none.whole)),
        ]);
    }
    Ok(t)
}

/// A table cell of region errors: `whole / band / rest`.
fn regions(e: &RegionErrors) -> String {
    format!("{} / {} / {}", num(e.whole), num(e.band), num(e.rest))
}

/// The `[motion] warp` value's name.
fn warp_name(w: WarpMode) -> &'static str {
    match w {
        WarpMode::Reference => "reference",
        WarpMode::Direct => "direct",
    }
}

/// One case's row of the motion table.
fn case_row(m: &MotionMeasure) -> Vec<String> {
    let mut row = vec![num(m.fps), num(m.speed), regions(&m.none)];
    row.extend(m.tracking.iter().map(regions));
    row.push(if m.none.whole > 0.0 {
        format!("{:.0}%", 100.0 * (1.0 - m.tracking[0].whole / m.none.whole))
    } else {
        "–".into()
    });
    row.push(m.vs_truth.as_ref().map_or("–".into(), |v| {
        v.iter().map(|x| num(*x)).collect::<Vec<_>>().join(" / ")
    }));
    row.push(format!(
        "{:.1} / {:.1}",
        m.fallback_pct[0], m.fallback_pct[1]
    ));
    row
}

/// Records the combined accuracy-against-time plot's motion points (`across.rs`): the 120 °/s turn
/// against the dense-stage truth (`[frozen, none, reference, direct]`), uncompensated and
/// compensated (reference warp), with the compensation's added cost of a sliding 1080p output
/// frame at the flow resolution `auto` picks there, an eighth (both need the full report's
/// truth and 1080p cost rows).
fn record_costs(ctx: &Ctx, truth_120: Option<&[f64]>, sliding_1080_auto: Option<f64>) {
    let (Some(v), Some(added)) = (truth_120, sliding_1080_auto) else {
        return;
    };
    if v.len() < 3 {
        return;
    }
    for (name, relit, extra) in [
        ("120 °/s, compensate = \"none\"", v[1], 0.0),
        (
            "120 °/s, compensate = \"tracking\" (paper fit)",
            v[2],
            added,
        ),
    ] {
        ctx.record_cost(super::across::CostPoint {
            family: "motion compensation (moving head)".into(),
            name: name.into(),
            relit,
            photos: 20,
            fit_ms: 0.0,
            extra_ms: extra,
            static_subject: false,
        });
    }
}

/// The cost-per-output-frame table of the motion section, and the added ms of a sliding 1080p
/// frame with the flow at the resolution `auto` picks there, reference warp (when measured).
fn cost_table(ctx: &Ctx) -> (Table, Option<f64>) {
    let reps = ctx.reps.max(1);
    let sizes: &[(usize, usize, usize)] = if ctx.quick {
        &[(64, 64, 1)]
    } else {
        &[
            (256, 256, 1),
            (256, 256, 2),
            (1920, 1080, 2),
            (1920, 1080, 4),
            (1920, 1080, 8),
        ]
    };
    let mut c = Table::new(
        &format!(
            "Cost of motion compensation, N = 20 photographs, ms (medians; the added cost per output frame is the sum of the measured parts, serial). {}",
            ctx.machine.line(reps)
        ),
        &[
            "size",
            "flow resolution",
            "flow (per pair)",
            "to instant: grid / every pixel",
            "warp: one photograph / per photograph in a batch of 20 / relit frame",
            "relight: direct / plain",
            "added per sliding frame: reference / direct",
            "added per block frame: reference / direct",
        ],
    );
    let mut sliding_1080_auto = None;
    for &(w, h, scale) in sizes {
        let m = cost_ms(w, h, scale, reps);
        if (w, h, scale) == (1920, 1080, FlowResolution::Auto.scale_for(1920)) {
            sliding_1080_auto = Some(m.reference_sliding());
        }
        let pair = |a: f64, b: f64| format!("{} / {}", num(a), num(b));
        c.push(vec![
            format!("{w}×{h}"),
            format!("1/{scale}"),
            num(m.flow),
            pair(m.shift_grid, m.shift_full),
            format!(
                "{} / {} / {}",
                num(m.photo_warp),
                num(m.photo_batch),
                num(m.out_warp)
            ),
            pair(m.direct, m.plain),
            pair(m.reference_sliding(), m.direct_sliding()),
            pair(m.reference_block(), m.direct_block()),
        ]);
    }
    (c, sliding_1080_auto)
}

/// Writes the labelled before/after strip (frozen | none | tracking), returns its file name.
fn write_strip(ctx: &Ctx, imgs: &[Image]) -> Result<String> {
    let m = imgs[0].mean_luminance().max(1e-12) as f32;
    let exposure = 0.25 / m;
    let labelled: Vec<Image> = imgs
        .iter()
        .zip(["frozen", "none", "tracking"])
        .map(|(im, l)| crate::sim::label::labelled(im, l, exposure))
        .collect();
    let refs: Vec<&Image> = labelled.iter().collect();
    let p = ctx.out.join("motion_strip.png");
    Image::write_png_row(&refs, exposure, &p)?;
    Ok("motion_strip.png".into())
}
