//! `relume process` to a Y4M 4:2:0 sink relights each step from the frames' detail form
//! (converted once per arriving frame) fused with the 8-bit encode. Its output is checked against
//! the RGB path's (`build_and_run_rgb`, same run file), its accounting is checked, and a width
//! edit is checked to fall back to the RGB path step by step.

use relume::envmap::io::write_exr;
use relume::envmap::EnvMap;
use relume::process::{build_and_run, build_and_run_rgb, Overrides, RunFile, RunOutcome};
use relume_pipeline::frame::Label;
use relume_pipeline::recording::{write_synthetic, RecordingMeta};
use relume_pipeline::run::StopFlag;
use std::path::{Path, PathBuf};

const STAGE: &str = "ls156";
const SET: &str = "4+6";
const N: u64 = 10;
const W: usize = 32;
const H: usize = 24;

/// A labelled recording whose every frame is, per 2×2 block, one colour plus a per-pixel grey
/// level: its colour differences are constant over each block, which is where the detail form is
/// exact (see `relight::ycc`).
fn recording(dir: &Path, cycles: u64) {
    let meta = RecordingMeta {
        width: W as u32,
        height: H as u32,
        fps: 240.0,
        conditions: (0..N).map(|k| format!("c{k}")).collect(),
        tracking_period: None,
        write_exr: false,
        write_fast: true,
    };
    let names = relume::sim::conditions::SetSpec::load(SET)
        .unwrap()
        .build(&relume::stage::load_stage(STAGE).unwrap())
        .conditions
        .into_iter()
        .map(|c| c.name)
        .collect();
    let meta = RecordingMeta {
        conditions: names,
        ..meta
    };
    write_synthetic(
        dir,
        meta,
        cycles * N,
        |k| Label::Condition((k % N) as u32),
        |k, i| {
            let (c, p) = (i / (W * H), i % (W * H));
            let (x, y, j) = (p % W, p / W, (k % N) as usize);
            let (bx, by) = (x / 2, y / 2);
            let col = [
                0.05 + 0.03 * ((bx + j) % 7) as f32,
                0.06 + 0.025 * ((by + 2 * j) % 5) as f32,
                0.04 + 0.02 * ((bx + by + j) % 9) as f32,
            ];
            col[c] + 0.06 * (((x * 3 + y * 5 + j) % 11) as f32 / 11.0)
        },
    )
    .unwrap();
}

/// A grey EM (R = G = B everywhere, varying with direction): every photograph's coefficient is
/// grey, the other condition for the detail form to be exact.
fn grey_em(path: &Path) {
    let map = EnvMap::from_fn(64, 32, |d| {
        let v = (0.6 + 0.3 * d.y + 0.2 * d.x) as f32;
        [v; 3]
    });
    write_exr(path, &map, false).unwrap();
}

fn run_file(dir: &Path, rec: &Path, em: &Path, out: &Path, name: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!(
            "[source]\nrecording = {rec:?}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n\
             [demux]\nmode = \"sliding\"\n[env]\nfile = {em:?}\nspin_deg_per_s = 45.0\n\
             [output]\nsink = \"y4m420:{}\"\ndetail_form = true\n",
            out.display()
        ),
    )
    .unwrap();
    p
}

/// The frames of a Y4M `C420jpeg` file, each `W·H + 2·(W/2·H/2)` bytes.
fn y4m_frames(path: &Path) -> Vec<Vec<u8>> {
    let b = std::fs::read(path).unwrap();
    let nl = b.iter().position(|&c| c == b'\n').unwrap();
    let header = String::from_utf8_lossy(&b[..nl]);
    assert!(
        header.contains(&format!("W{W} H{H}")) && header.contains("C420jpeg"),
        "{header}"
    );
    let size = W * H + 2 * (W / 2) * (H / 2);
    let mut rest = &b[nl + 1..];
    let mut out = Vec::new();
    while !rest.is_empty() {
        assert!(rest.starts_with(b"FRAME\n"));
        out.push(rest[6..6 + size].to_vec());
        rest = &rest[6 + size..];
    }
    out
}

fn max_diff(a: &[u8], b: &[u8]) -> u8 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

fn go(
    f: fn(RunFile, &Path, &Overrides, StopFlag) -> anyhow::Result<RunOutcome>,
    rf: &Path,
    ov: &Overrides,
) -> RunOutcome {
    let o = f(RunFile::load(rf).unwrap(), rf, ov, StopFlag::new()).unwrap();
    o.summary.check_accounting().unwrap();
    o
}

#[test]
fn y4m_420_from_the_detail_form_matches_the_rgb_path_and_accounts() {
    let d = tempfile::tempdir().unwrap();
    let (rec, em) = (d.path().join("rec"), d.path().join("grey.exr"));
    let cycles = 3;
    recording(&rec, cycles);
    grey_em(&em);
    let (a, b) = (d.path().join("form.y4m"), d.path().join("rgb.y4m"));
    let ov = Overrides::default();
    let form = go(
        build_and_run,
        &run_file(d.path(), &rec, &em, &a, "form"),
        &ov,
    );
    let rgb = go(
        build_and_run_rgb,
        &run_file(d.path(), &rec, &em, &b, "rgb"),
        &ov,
    );
    let (s, r) = (&form.summary, &rgb.summary);
    // The wired path: every frame converted once (not once per step: a sliding step reuses
    // N − 1 frames), every step written from it.
    assert!(s.ycc420.enabled, "{:?}", s.ycc420);
    assert_eq!(s.ycc420.frames_converted, s.input_frames);
    assert_eq!(s.input_frames, cycles * N);
    assert!(
        s.output_frames > s.input_frames / 2,
        "sliding: {}",
        s.output_frames
    );
    assert_eq!(s.ycc420.steps_encoded, s.output_frames);
    assert_eq!(s.ycc420.steps_rgb, 0);
    // The reference took the RGB path, and said why.
    assert!(!r.ycc420.enabled);
    assert!(r.ycc420.off_reason.as_deref().unwrap().contains("4:2:0"));
    assert_eq!(s.output_frames, r.output_frames);
    assert_eq!(s.used_frames, r.used_frames);
    let (fa, fb) = (y4m_frames(&a), y4m_frames(&b));
    assert_eq!(fa.len() as u64, s.output_frames);
    assert_eq!(fa.len(), fb.len());
    // Where the form is exact (grey coefficients, colour differences constant per 2×2 block) the
    // two paths differ only by the f16 rounding of the stored luma and block means (relative
    // 2^-11), under half a code of sRGB at any level (the sRGB slope times the value is at most
    // 0.42·255·v^0.42 ≤ 107 codes at v ≤ 1, times 3 stored values' rounding, 0.16 code); with
    // the 8-bit rounding of either path that is at most 1 code in each of R', G', B' (a rounding
    // tie), so at most 1 in Y' (its weights sum to 1) and at most 2 in Cb, Cr (weights up to
    // 138/256 · 2 per pixel, averaged over the block).
    let luma = W * H;
    let (mut worst_y, mut worst_c, mut differing) = (0, 0, 0usize);
    for (x, y) in fa.iter().zip(&fb) {
        worst_y = worst_y.max(max_diff(&x[..luma], &y[..luma]));
        worst_c = worst_c.max(max_diff(&x[luma..], &y[luma..]));
        differing += x.iter().zip(y).filter(|(p, q)| p != q).count();
    }
    eprintln!(
        "detail form vs RGB path: max Y' {worst_y}, max Cb/Cr {worst_c}, {differing} of {} samples differ",
        fa.len() * fa[0].len()
    );
    assert!(worst_y <= 1, "Y' differs by {worst_y} codes");
    assert!(worst_c <= 2, "Cb/Cr differ by {worst_c} codes");
    // Not trivially equal: the frames vary over the run.
    assert_ne!(fa[0], fa[fa.len() - 1]);

    // A width edit needs the RGB photographs: every step falls back, and the output is the RGB
    // path's byte for byte.
    let ov = Overrides {
        edits: vec!["light=0:widen=0.5".into()],
        ..Default::default()
    };
    let (c, e) = (d.path().join("w-form.y4m"), d.path().join("w-rgb.y4m"));
    let wf = go(
        build_and_run,
        &run_file(d.path(), &rec, &em, &c, "wform"),
        &ov,
    );
    let wr = go(
        build_and_run_rgb,
        &run_file(d.path(), &rec, &em, &e, "wrgb"),
        &ov,
    );
    assert_eq!(wf.summary.ycc420.steps_rgb, wf.summary.output_frames);
    assert_eq!(wf.summary.ycc420.steps_encoded, 0);
    assert_eq!(wf.summary.output_frames, wr.summary.output_frames);
    assert_eq!(std::fs::read(&c).unwrap(), std::fs::read(&e).unwrap());
}
