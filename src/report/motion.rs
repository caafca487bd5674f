//! The report's motion section (issue 12), and the measurement the motion tests share: a head
//! turning at a stated speed is captured time-multiplexed (9+11 on ls253, a tracking frame every
//! 21 frames), relit by `relume process` without and with motion compensation, and compared with
//! the same run on a capture whose subject is frozen at the step's instant (the motion-free relit
//! frame: same photographs' lighting, same fit, no motion). Errors are split into the whole image,
//! the silhouette band (pixels within 3 px of the frozen subject's outline) and the rest.
//! With a truth EM, the dense-stage ground truth at the step's instant is compared as well (that
//! error also holds the basis's own error, issue 17's subject).

use super::svg::{Plot, Series};
use super::{num, Ctx, Section, Table};
use crate::flow::{estimate, relight_compensated, time_offsets, Flow, FlowSettings};
use crate::process::config::FlowResolution;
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
    /// Compensated step against the frozen subject's.
    pub tracking: RegionErrors,
    /// Against the dense-stage ground truth (when a truth EM is given): frozen, none, tracking.
    pub vs_truth: Option<[f64; 3]>,
    /// Share of pixels whose flow was unreliable, and of samples outside the image, per cent.
    pub fallback_pct: [f64; 2],
    /// The three relit frames (frozen, none, tracking), for strips.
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

/// The shared studio EM of the motion runs.
#[must_use]
pub fn studio_em() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid/studio.exr")
}

fn run_file(
    dir: &Path,
    rec: &Path,
    out: &Path,
    compensate: &str,
    res: FlowResolution,
) -> Result<PathBuf> {
    let res = match res {
        FlowResolution::Full => "full",
        FlowResolution::Half => "half",
        FlowResolution::Quarter => "quarter",
    };
    // The paper's fit (non-negative weights): the joint fit's coefficients alternate in sign,
    // which amplifies what misalignment the warp leaves (issue 12's test at 120 °/s: the error
    // away from the outline falls to 0.52 of uncompensated with it, 0.44 with the paper's fit).
    let text = format!(
        "[source]\nrecording = {rec:?}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
         [demux]\nmode = \"block\"\nphase = \"labels\"\n[env]\nfile = {em:?}\n[fit]\nmethod = \"paper\"\ntemporal = \"none\"\n\
         [output]\nsink = \"exr:{out}\"\nworkers = 1\n[motion]\ncompensate = \"{compensate}\"\nflow_resolution = \"{res}\"\n",
        em = studio_em(),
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
    let file = crate::process::RunFile::load(run)?;
    let o = crate::process::build_and_run(
        file,
        run,
        &crate::process::Overrides::default(),
        relume_pipeline::run::StopFlag::new(),
    )?;
    o.summary.check_accounting().context("run accounting")?;
    let f = out.join(format!("frame.{STEP:06}.exr"));
    Ok((Image::read_exr(&f)?, o.motion))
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
    truth: bool,
    dir: &Path,
) -> Result<MotionMeasure> {
    std::fs::create_dir_all(dir)?;
    let stage = crate::sim::cli::load_stage("ls253")?;
    let set = crate::sim::conditions::SetSpec::load("9+11")?.build(&stage);
    let moving = scene.clone().with_yaw_speed(speed);
    let frames = u64::from(PERIOD) * (STEP + 1);
    // Block step k uses frames kT+1 ..= kT+20; its timestamp is their centre.
    let first = STEP * u64::from(PERIOD) + 1;
    let t_s = (first as f64 + (first + 19) as f64) / 2.0 / fps;
    let spec = CaptureSpec {
        frames,
        fps,
        tracking_period: Some(PERIOD),
        write_exr: false,
        ..CaptureSpec::default()
    };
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
    for (rec, name, comp) in [
        (&rec_f, "out-frozen", "none"),
        (&rec_m, "out-none", "none"),
        (&rec_m, "out-tracking", "tracking"),
    ] {
        let out = dir.join(name);
        let run = run_file(dir, rec, &out, comp, res)?;
        let (img, m) = process(&run, &out)?;
        imgs.push(img);
        if m.is_some() {
            motion = m;
        }
    }
    let band = silhouette_band(&imgs[0], BAND_PX);
    let none = region_errors(&imgs[1], &imgs[0], &band);
    let tracking = region_errors(&imgs[2], &imgs[0], &band);
    let vs_truth = if truth {
        let env = crate::sim::cli::load_env(&studio_em())?;
        let t = write_truth(&moving, &stage, &env, &[t_s], &dir.join("truth"))?;
        let gt = Image::read_exr(&dir.join("truth").join(&t[0].file))?;
        let r = |a: &Image| crate::sim::image::relative_rmse(a, &gt);
        Some([r(&imgs[0]), r(&imgs[1]), r(&imgs[2])])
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

/// Milliseconds per output frame of (flow, moving the flow to the step's instant, compensated
/// relight, plain relight) at `w × h` with
/// N = 20 synthetic photographs of a smooth moving pattern, flow at `1/scale`; medians of `reps`.
#[must_use]
pub fn cost_ms(w: usize, h: usize, scale: usize, reps: usize) -> [f64; 4] {
    let plane = w * h;
    let frame = |shift: f32, k: usize| -> Vec<f16> {
        let mut v = vec![f16::ZERO; 3 * plane];
        for ch in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let (fx, fy) = (x as f32 - shift, y as f32);
                    let s = 1.0 + 0.5 * (fx * 0.05 + k as f32).sin() * (fy * 0.04).cos();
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
    let mut flow = Flow::zero(w, h);
    let t_flow = super::time_ms(reps, || {
        flow = estimate(&a, &b, w, h, &s);
    });
    let t_shift = super::time_ms(reps, || flow.at_instant(1.5));
    let t_warp = super::time_ms(reps, || {
        relight_compensated(&refs, &coefs, &taus, &flow, &mut out)
    });
    let t_plain = super::time_ms(reps, || {
        crate::relight::relight_planar_f16(&refs, &coefs, plane, &mut out)
    });
    [t_flow, t_shift, t_warp, t_plain]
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
        "A head turning about +Y at constant speed, captured time-multiplexed (9+11 on ls253, one tracking frame every 21), block demux, studio EM, no temporal filter. Block step 1 is relit without compensation (`[motion] compensate = \"none\"`) and with it (`\"tracking\"`: Horn–Schunck flow between the two newest tracking frames, each photograph warped to the step's instant), and compared with the same run on a capture whose subject is frozen at that instant (the motion-free relit frame). `band` = the share of the error within 3 px of the frozen subject's outline, `rest` = elsewhere (whole² = band² + rest²). `vs truth` compares with the dense-stage ground truth at the instant (it also holds the basis's own error).",
    );
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!("relume-motion-{}-{nanos}", std::process::id()));
    let mut scene = ctx.scene.clone();
    let res = if ctx.quick { 48 } else { 128 };
    scene.camera.width = res;
    scene.camera.height = res;
    let cases: &[(f64, f64)] = if ctx.quick { QUICK_CASES } else { CASES };
    let mut t = Table::new(
        &format!("Relit error of block step 1 against the frozen subject's, {res}² px, flow at half resolution. {}",
            ctx.machine.line(1)
        ),
        &["fps", "°/s", "none: whole", "none: band", "none: rest", "tracking: whole", "tracking: band", "tracking: rest", "whole cut", "vs truth: frozen / none / tracking", "unreliable / border %"],
    );
    let mut truth_120: Option<[f64; 3]> = None;
    let mut s_none: Vec<Series> = Vec::new();
    let mut s_comp: Vec<Series> = Vec::new();
    let mut strip: Option<Vec<Image>> = None;
    for (i, &(speed, fps)) in cases.iter().enumerate() {
        let m = measure_case(
            &scene,
            speed,
            fps,
            FlowResolution::Half,
            !ctx.quick,
            &dir.join(format!("c{i}")),
        )?;
        let _ = std::fs::remove_dir_all(dir.join(format!("c{i}")));
        if (speed, fps) == (120.0, 1000.0) {
            truth_120 = m.vs_truth;
        }
        let cut = if m.none.whole > 0.0 {
            1.0 - m.tracking.whole / m.none.whole
        } else {
            0.0
        };
        t.push(vec![
            num(fps),
            num(speed),
            num(m.none.whole),
            num(m.none.band),
            num(m.none.rest),
            num(m.tracking.whole),
            num(m.tracking.band),
            num(m.tracking.rest),
            if m.none.whole > 0.0 {
                format!("{:.0}%", 100.0 * cut)
            } else {
                "–".into()
            },
            m.vs_truth.map_or("–".into(), |v| {
                format!("{} / {} / {}", num(v[0]), num(v[1]), num(v[2]))
            }),
            format!("{:.1} / {:.1}", m.fallback_pct[0], m.fallback_pct[1]),
        ]);
        let key = format!("{fps:.0} fps");
        let find = |v: &mut Vec<Series>, name: String| -> usize {
            if let Some(k) = v.iter().position(|s| s.name == name) {
                k
            } else {
                v.push(Series {
                    name,
                    points: vec![],
                });
                v.len() - 1
            }
        };
        let k = find(&mut s_none, format!("none, {key}"));
        s_none[k]
            .points
            .push((speed.max(1.0), m.none.whole.max(1e-6)));
        let k = find(&mut s_comp, format!("tracking, {key}"));
        s_comp[k]
            .points
            .push((speed.max(1.0), m.tracking.whole.max(1e-6)));
        if speed == cases.iter().map(|c| c.0).fold(0.0, f64::max) && strip.is_none() {
            strip = Some(m.images.clone());
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    sec.tables.push(t);
    let mut series = s_none;
    series.extend(s_comp);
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
            "Before/after at the fastest turn (frozen | none | tracking): ![motion strip]({f})"
        ));
    }
    let (costs, sliding_1080_half) = cost_table(ctx);
    sec.tables.push(costs);
    record_costs(ctx, truth_120, sliding_1080_half);
    Ok(sec)
}

/// Records the combined accuracy-against-time plot's motion points (`across.rs`): the 120 °/s turn
/// against the dense-stage truth (`[frozen, none, tracking]`), uncompensated and compensated, with
/// the compensation's added cost of a sliding 1080p output frame at half-resolution flow (both
/// need the full report's truth and 1080p cost rows).
fn record_costs(ctx: &Ctx, truth_120: Option<[f64; 3]>, sliding_1080_half: Option<f64>) {
    let (Some(v), Some(added)) = (truth_120, sliding_1080_half) else {
        return;
    };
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
/// frame with half-resolution flow (when measured).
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
        ]
    };
    let mut c = Table::new(
        &format!(
            "Cost per output frame, N = 20 photographs, ms (medians). {}",
            ctx.machine.line(reps)
        ),
        &[
            "size",
            "flow resolution",
            "flow",
            "flow to instant",
            "relight, compensated",
            "relight, plain",
            "added per frame, block",
            "added per frame, sliding (flow once per 21)",
        ],
    );
    let mut sliding_1080_half = None;
    for &(w, h, scale) in sizes {
        let [f, sh, wr, pl] = cost_ms(w, h, scale, reps);
        if (w, h, scale) == (1920, 1080, 2) {
            sliding_1080_half = Some(f / 21.0 + sh + wr - pl);
        }
        c.push(vec![
            format!("{w}×{h}"),
            format!("1/{scale}"),
            num(f),
            num(sh),
            num(wr),
            num(pl),
            num(f + sh + wr - pl),
            num(f / 21.0 + sh + wr - pl),
        ]);
    }
    (c, sliding_1080_half)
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
