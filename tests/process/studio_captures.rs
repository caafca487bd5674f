//! Studio captures through the binary. A relume capture (a head on ls253, the 9+11 set, a
//! tracking frame every 21 frames) is re-encoded by FFmpeg, not relume, into each format a
//! studio hands over; `relume process` reads it with the schedule in the run file and no labels,
//! locks on the tracking frames, calibrates the joint fit on the first locked cycle and relights.
//!
//! Each format is checked twice over:
//! - **the pipeline**: the run on the studio file (run B) equals, bit for bit, a labelled run on
//!   relume's own recording of the very frames the studio source decoded (run C). Lock,
//!   calibration and relight of an unlabelled capture are then those of a labelled one;
//! - **the decode**: the decoded frames match the original recording's frames (run A's input)
//!   within the format's quantisation: one code step of the stored bit depth plus the f16
//!   rounding of the frame store, on the lossless paths; above a PSNR derived from the codec's
//!   sampling on the lossy ones. Run A against run B is printed as PSNR (`--nocapture`).
//!
//! These need FFmpeg (`needs ffmpeg`); `.ci/run` runs them with `--ignored needs_ffmpeg`.

use half::f16;
use relume::sim::capture::{write_capture, CaptureSpec};
use relume::sim::conditions::SetSpec;
use relume::sim::scene::Scene;
use relume_ingest::decode::StillOptions;
use relume_ingest::{
    resolve, Camera, CameraSettings, CaptureSchedule, SequenceSource, VideoSource,
};
use relume_pipeline::frame::{FrameMeta, Label};
use relume_pipeline::image::BufferPool;
use relume_pipeline::recording::{
    schedule_label, Recording, RecordingMeta, RecordingWriter, ReplayForm,
};
use relume_pipeline::source::Source;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

pub(super) const STAGE: &str = "ls253";
pub(super) const SET: &str = "9+11";
const CONDITIONS: usize = 20;
pub(super) const TRACKING: u32 = 21;
pub(super) const CYCLES: u64 = 4;
const SIZE: usize = 32;
pub(super) const FPS: f64 = 240.0;
/// The code range's top is this many scene-linear units (`[camera] scale`): the capture's
/// brightest value (the all-on tracking frame) is about 1.02, so nothing clips.
pub(super) const SCALE: f64 = 1.25;

/// The original capture, made once per test process.
pub(super) struct Take {
    _dir: tempfile::TempDir,
    pub(super) rec: PathBuf,
}

pub(super) fn take() -> &'static Take {
    static TAKE: OnceLock<Take> = OnceLock::new();
    TAKE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("rec");
        let mut scene = Scene::load("head").expect("built-in scene");
        scene.camera.width = SIZE;
        scene.camera.height = SIZE;
        let stage = relume::stage::load_stage(STAGE).unwrap();
        let set = SetSpec::load(SET).unwrap().build(&stage);
        assert_eq!(set.conditions.len(), CONDITIONS);
        let spec = CaptureSpec {
            frames: CYCLES * u64::from(TRACKING),
            fps: FPS,
            tracking_period: Some(TRACKING),
            write_exr: true,
            write_fast: false,
            ..Default::default()
        };
        write_capture(&scene, &stage, &set, &spec, &rec).expect("capture");
        Take { _dir: dir, rec }
    })
}

/// FFmpeg, or a failed test naming the package (CI installs it; the test never skips).
fn ffmpeg(args: &[&str]) {
    let o = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-y"])
        .args(args)
        .output()
        .expect("ffmpeg is not on PATH: install Debian's ffmpeg package (.ci/run does)");
    assert!(
        o.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// FFmpeg's re-encode of the take's EXR frames, with the code range scaled by `1/SCALE`. The
/// conversion from float to the codec's codes is zimg's (`zscale`, rounding, BT.709 limited
/// range for Y'CbCr): FFmpeg 5.1's own (swscale) is off by up to 11 codes of 16 bits from float
/// input, which would measure swscale rather than relume's decode.
fn encode(out: &Path, codec: &[&str]) {
    let input = take().rec.join("frame.%06d.exr");
    let pix_fmt = codec
        .iter()
        .position(|&a| a == "-pix_fmt")
        .map(|i| codec[i + 1])
        .expect("the codec names its -pix_fmt");
    let g = 1.0 / SCALE;
    let mut vf = format!("colorchannelmixer=rr={g}:gg={g}:bb={g}");
    if !pix_fmt.contains("f32") {
        // JPEG's Y'CbCr is BT.601 at full range by definition; the video codecs' BT.709 limited.
        let matrix = if pix_fmt.starts_with("yuvj") {
            ":m=470bg:r=full"
        } else if pix_fmt.starts_with("yuv") {
            ":m=709:r=limited"
        } else {
            ""
        };
        // zimg writes planar formats only: packed RGB goes through planar 16-bit, and the
        // repacking to the encoder's format is exact.
        let planar = if pix_fmt.starts_with("rgb48") {
            "gbrp16le"
        } else {
            pix_fmt
        };
        vf += &format!(",zscale=d=none{matrix},format={planar}");
    }
    let mut args = vec![
        "-framerate",
        "240",
        "-i",
        input.to_str().unwrap(),
        "-vf",
        &vf,
    ];
    args.extend_from_slice(codec);
    if pix_fmt.starts_with("yuvj") {
        args.extend_from_slice(&["-colorspace", "bt470bg", "-color_range", "pc"]);
    } else if pix_fmt.starts_with("yuv") {
        args.extend_from_slice(&["-colorspace", "bt709", "-color_range", "tv"]);
    }
    args.push(out.to_str().unwrap());
    ffmpeg(&args);
}

/// A studio format: how FFmpeg writes it, how the run file names it, and what bounds its decode.
struct Format {
    /// File name (a pattern for sequences) in the test's directory.
    file: &'static str,
    /// FFmpeg's output options.
    codec: &'static [&'static str],
    /// `[source]` lines beyond the path (`start`, …).
    source: &'static str,
    /// Whether `file` is a sequence pattern (else a video).
    sequence: bool,
    /// The decode's bound.
    bound: Bound,
}

#[derive(Clone, Copy)]
enum Bound {
    /// Lossless at this many bits per code: `|decoded − original| ≤ SCALE·2⁻ᵇⁱᵗˢ·(1 + 2⁻¹⁰)` plus
    /// the f16 store's rounding. One code step covers FFmpeg's float-to-code conversion whether
    /// it rounds or truncates.
    Codes(u32),
    /// A float format: the f16 store's rounding and f32 arithmetic only.
    Float,
    /// Lossy: the PSNR over the frames must reach that of FFmpeg's own decode of the file to
    /// float (zimg's Y'CbCr conversion, no intermediate codes) less [`DECODE_BUDGET_DB`]; the
    /// codec's sampling alone (bit depth, chroma grid) is printed beside it.
    Lossy {
        /// Chroma on a 2×2 grid (4:2:0).
        subsampled: bool,
        /// Bits per code.
        bits: u32,
    },
    /// The PSNR over the frames must exceed this many dB (a raw mosaic: the bilinear
    /// baseline's demosaic of the same mosaic).
    Above(f64),
}

/// The studio source's frames, decoded through relume's ingest (what run B relit).
fn decoded(format: &Format, path: &Path, camera: CameraSettings) -> Vec<(FrameMeta, Vec<f16>)> {
    let schedule = CaptureSchedule {
        fps: Some(FPS),
        conditions: (0..CONDITIONS).map(|i| format!("c{i}")).collect(),
        tracking_period: Some(TRACKING),
    };
    let camera = Camera::new(camera).unwrap();
    let pool = BufferPool::new(8);
    let mut src: Box<dyn Source> = if format.sequence {
        let start = format.source.contains("start = 1001").then_some(1001);
        let files = resolve(path.to_str().unwrap(), start, 1).unwrap();
        Box::new(
            SequenceSource::open(files, StillOptions::default(), schedule, camera, pool).unwrap(),
        )
    } else {
        Box::new(VideoSource::open(path, schedule, camera, pool).unwrap())
    };
    let mut frames = Vec::new();
    while let Some((m, f)) = src.next_frame().unwrap() {
        frames.push((m, f.data().to_vec()));
    }
    frames
}

/// The original recording's frames, by index.
fn originals() -> Vec<Vec<f16>> {
    let rec = Recording::open(&take().rec).unwrap();
    let pool = BufferPool::new(4);
    (0..rec.len())
        .map(|p| {
            rec.read_frame(p, ReplayForm::Exr, &pool)
                .unwrap()
                .1
                .data()
                .to_vec()
        })
        .collect()
}

/// A labelled relume recording of `frames` (run C's input).
fn record(dir: &Path, frames: &[(FrameMeta, Vec<f16>)]) {
    let mut w = RecordingWriter::create(
        dir,
        RecordingMeta {
            width: SIZE as u32,
            height: SIZE as u32,
            fps: FPS,
            conditions: relume::sim::conditions::SetSpec::load(SET)
                .unwrap()
                .build(&relume::stage::load_stage(STAGE).unwrap())
                .conditions
                .iter()
                .map(|c| c.name.clone())
                .collect(),
            tracking_period: Some(TRACKING),
            write_exr: true,
            write_fast: false,
        },
    )
    .unwrap();
    for (m, data) in frames {
        let mut img =
            relume_pipeline::image::Frame::new(SIZE, SIZE, relume_pipeline::image::Layout::Planar);
        img.data_mut().copy_from_slice(data);
        let meta = FrameMeta {
            label: schedule_label(m.index, CONDITIONS, Some(TRACKING)),
            ..*m
        };
        assert!(
            !matches!(m.label, Label::Condition(_)),
            "the studio source is unlabelled"
        );
        w.push(&meta, &img).unwrap();
    }
    w.finish().unwrap();
}

/// Runs the binary on a run file with `source` lines and returns the relit frames
/// (`relume.weights`, pixels) in order, after checking it exits 0.
fn relight(dir: &Path, name: &str, source: &str, extra: &str) -> Vec<(Vec<f32>, Vec<f32>)> {
    let out = dir.join(format!("out-{name}"));
    let rf = dir.join(format!("{name}.toml"));
    std::fs::write(
        &rf,
        format!(
            "[source]\n{source}\n{extra}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n[fit]\nmethod = \"joint\"\n[env]\nspin_deg_per_s = 30.0\n[output]\nsink = \"exr:{}\"\n",
            out.display()
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&rf)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{name}: relume process failed:\n{log}");
    assert!(
        !log.contains("prior"),
        "{name}: the joint fit fell back to its prior instead of calibrating:\n{log}"
    );
    let mut files: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let img = exr::prelude::read_all_flat_layers_from_file(f).unwrap();
            let layer = &img.layer_data[0];
            let weights = match layer
                .attributes
                .other
                .iter()
                .find(|(k, _)| **k == *"relume.weights")
            {
                Some((_, exr::meta::attribute::AttributeValue::Custom { bytes, .. })) => bytes
                    .chunks(4)
                    .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                    .collect::<Vec<f32>>(),
                other => panic!("{f:?}: relume.weights is {other:?}"),
            };
            let px = layer
                .channel_data
                .list
                .iter()
                .flat_map(|c| c.sample_data.values_as_f32())
                .collect();
            (weights, px)
        })
        .collect()
}

fn psnr(reference: &[f32], test: &[f32]) -> f64 {
    let peak = reference.iter().fold(0.0f32, |m, &v| m.max(v.abs())) as f64;
    let mse = reference
        .iter()
        .zip(test)
        .map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2))
        .sum::<f64>()
        / reference.len() as f64;
    10.0 * (peak * peak / mse.max(1e-300)).log10()
}

fn flat(frames: &[Vec<f16>]) -> Vec<f32> {
    frames.iter().flatten().map(|v| v.to_f32()).collect()
}

/// The whole check of one format (see the module comment).
fn check(format: Format, camera_lines: &str, camera: CameraSettings) {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join(format.file);
    encode(&path, format.codec);
    run_checks(d.path(), &format, &path, camera_lines, camera, None);
}

fn run_checks(
    d: &Path,
    format: &Format,
    path: &Path,
    camera_lines: &str,
    camera: CameraSettings,
    reference: Option<&[Vec<f16>]>,
) {
    let key = if format.sequence { "sequence" } else { "video" };
    let source = format!(
        "{key} = {path:?}\nfps = {FPS:?}\ntracking_period = {TRACKING}\n{}",
        format.source
    );
    let b = relight(
        d,
        "studio",
        &source,
        &format!("[camera]\nscale = {SCALE:?}\n{camera_lines}\n[demux]\nphase = \"tracking\""),
    );
    let frames = decoded(format, path, camera);
    assert_eq!(
        frames.len() as u64,
        CYCLES * u64::from(TRACKING),
        "every frame decoded"
    );
    let crec = d.join("quantised");
    record(&crec, &frames);
    let c = relight(d, "quantised", &format!("recording = {crec:?}"), "");
    let a = relight(d, "original", &format!("recording = {:?}", take().rec), "");
    assert_eq!(
        b.len(),
        a.len(),
        "the studio run relights as many steps as the recording's"
    );
    assert!(!b.is_empty());
    assert!(
        b == c,
        "the studio run differs from the labelled run on the same decoded frames"
    );

    let originals = reference.map_or_else(originals, <[_]>::to_vec);
    let got: Vec<Vec<f16>> = frames.into_iter().map(|(_, f)| f).collect();
    let input_psnr = psnr(&flat(&originals), &flat(&got));
    let output_psnr = psnr(
        &a.iter().flat_map(|(_, p)| p.clone()).collect::<Vec<_>>(),
        &b.iter().flat_map(|(_, p)| p.clone()).collect::<Vec<_>>(),
    );
    eprintln!(
        "{}: decoded frames {input_psnr:.1} dB, relit frames {output_psnr:.1} dB against the recording's",
        format.file
    );
    let step = match format.bound {
        Bound::Codes(bits) => Some(SCALE / f64::from((1u32 << bits) - 1)),
        Bound::Float => Some(0.0),
        Bound::Lossy { .. } | Bound::Above(_) => None,
    };
    if let Some(step) = step {
        for (k, (o, g)) in originals.iter().zip(&got).enumerate() {
            for (i, (&o, &g)) in o.iter().zip(g).enumerate() {
                let (o, g) = (f64::from(o.to_f32()), f64::from(g.to_f32()));
                // One code step, then the f16 store's rounding (2⁻¹¹ relative, and 2⁻²⁵ at the
                // subnormal step) and f32 arithmetic (a few 2⁻²⁴ relative).
                let bound = step + (o.abs() + step) * (1.0 / 2048.0 + 1e-6) + 2f64.powi(-25);
                assert!(
                    (g - o).abs() <= bound,
                    "{}: frame {k} sample {i}: decoded {g}, original {o}, bound {bound}",
                    format.file
                );
            }
        }
    }
    if let Bound::Above(min) = format.bound {
        assert!(
            input_psnr > min,
            "{}: decoded frames at {input_psnr:.2} dB, not above {min:.2} dB",
            format.file
        );
    }
    if let Bound::Lossy { subsampled, bits } = format.bound {
        let sampling = sampling_psnr(|v| ycbcr_sampling(v, bits, subsampled));
        let reference = ffmpeg_float_psnr(path, &originals);
        eprintln!(
            "{}: the {bits}-bit limited-range sampling alone {sampling:.1} dB, FFmpeg's float decode {reference:.1} dB",
            format.file
        );
        let min = reference - DECODE_BUDGET_DB;
        assert!(
            input_psnr >= min,
            "{}: decoded frames at {input_psnr:.2} dB, below FFmpeg's float decode ({reference:.2} dB) less {DECODE_BUDGET_DB} dB",
            format.file
        );
    }
}

/// The PSNR of the original frames after `f` (a sampling structure) against themselves.
fn sampling_psnr(f: impl Fn(&mut [f32])) -> f64 {
    let originals = originals();
    let reference = flat(&originals);
    let mut sampled = Vec::with_capacity(reference.len());
    for frame in &originals {
        let mut v: Vec<f32> = frame.iter().map(|x| x.to_f32()).collect();
        f(&mut v);
        sampled.extend(v);
    }
    psnr(&reference, &sampled)
}

/// The sampling of a BT.709 limited-range Y'CbCr codec at `bits`, in `SCALE`-range units: Y' on
/// 219·2^(bits−8) steps, Cb and Cr on 224·2^(bits−8), chroma averaged over 2×2 blocks and held
/// when `subsample` (4:2:0), then back to RGB.
fn ycbcr_sampling(v: &mut [f32], bits: u32, subsample: bool) {
    let n = SIZE * SIZE;
    let s = SCALE as f32;
    let unit = (1u32 << (bits - 8)) as f32;
    let q = |x: f32, steps: f32| (x / s * steps).round() / steps * s;
    let (r, rest) = v.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    let y: Vec<f32> = (0..n)
        .map(|i| 0.2126 * r[i] + 0.7152 * g[i] + 0.0722 * b[i])
        .collect();
    let mut cb: Vec<f32> = (0..n).map(|i| (b[i] - y[i]) / 1.8556).collect();
    let mut cr: Vec<f32> = (0..n).map(|i| (r[i] - y[i]) / 1.5748).collect();
    for c in [&mut cb, &mut cr] {
        if subsample {
            for by in (0..SIZE).step_by(2) {
                for bx in (0..SIZE).step_by(2) {
                    let idx = [
                        by * SIZE + bx,
                        by * SIZE + bx + 1,
                        (by + 1) * SIZE + bx,
                        (by + 1) * SIZE + bx + 1,
                    ];
                    let m = idx.iter().map(|&i| c[i]).sum::<f32>() / 4.0;
                    for i in idx {
                        c[i] = m;
                    }
                }
            }
        }
        for x in c.iter_mut() {
            *x = q(*x, 224.0 * unit);
        }
    }
    for i in 0..n {
        let y = q(y[i], 219.0 * unit);
        r[i] = y + 1.5748 * cr[i];
        b[i] = y + 1.8556 * cb[i];
        g[i] = (y - 0.2126 * r[i] - 0.0722 * b[i]) / 0.7152;
    }
}

/// What relume's decode of a lossy file may lose against FFmpeg's float decode, in dB: a stated
/// budget. relume asks FFmpeg for 16-bit RGB (swscale's Y'CbCr conversion); 3 dB lets that path
/// at most double the codec's error power.
const DECODE_BUDGET_DB: f64 = 3.0;

/// The PSNR of FFmpeg's decode of `path` to float RGB (through zimg, with the matrix and range
/// the file is tagged with),
/// times `SCALE`, against the original frames.
fn ffmpeg_float_psnr(path: &Path, originals: &[Vec<f16>]) -> f64 {
    let o = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(path)
        .args([
            "-vf",
            "zscale=d=none,format=gbrpf32le",
            "-f",
            "rawvideo",
            "-",
        ])
        .output()
        .expect("ffmpeg");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let n = SIZE * SIZE;
    let v: Vec<f32> = o
        .stdout
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()) * SCALE as f32)
        .collect();
    assert_eq!(
        v.len(),
        originals.len() * 3 * n,
        "FFmpeg decodes every frame"
    );
    // gbrp planes are G, B, R; relume's are R, G, B.
    let mut planar = Vec::with_capacity(v.len());
    for f in v.chunks_exact(3 * n) {
        for p in [2, 0, 1] {
            planar.extend_from_slice(&f[p * n..(p + 1) * n]);
        }
    }
    psnr(&flat(originals), &planar)
}

fn format(file: &'static str, codec: &'static [&'static str], bound: Bound) -> Format {
    Format {
        file,
        codec,
        source: "",
        sequence: file.contains('%'),
        bound,
    }
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn exr_sequence_from_ffmpeg_relights_as_the_recording_needs_ffmpeg() {
    let f = format(
        "cam.%06d.exr",
        &["-c:v", "exr", "-format", "float", "-pix_fmt", "gbrpf32le"],
        Bound::Float,
    );
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn tiff16_sequence_relights_as_the_recording_needs_ffmpeg() {
    let f = format("cam.%06d.tif", &["-pix_fmt", "rgb48le"], Bound::Codes(16));
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn png16_sequence_from_frame_1001_relights_as_the_recording_needs_ffmpeg() {
    let f = Format {
        source: "start = 1001",
        ..format(
            "cam.%04d.png",
            &["-pix_fmt", "rgb48be", "-start_number", "1001"],
            Bound::Codes(16),
        )
    };
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn dpx10_sequence_relights_as_the_recording_needs_ffmpeg() {
    let f = format("cam.%06d.dpx", &["-pix_fmt", "gbrp10le"], Bound::Codes(10));
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn ffv1_video_relights_as_the_recording_needs_ffmpeg() {
    let f = format(
        "take.mkv",
        &["-c:v", "ffv1", "-level", "3", "-pix_fmt", "gbrp16le"],
        Bound::Codes(16),
    );
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn prores_4444_xq_video_relights_as_ffmpeg_decodes_it_needs_ffmpeg() {
    let f = format(
        "take.mov",
        &[
            "-c:v",
            "prores_ks",
            "-profile:v",
            "5",
            "-pix_fmt",
            "yuv444p10le",
        ],
        Bound::Lossy {
            subsampled: false,
            bits: 10,
        },
    );
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn h264_high10_video_relights_as_ffmpeg_decodes_it_needs_ffmpeg() {
    let f = format(
        "take.mp4",
        &[
            "-c:v",
            "libx264",
            "-profile:v",
            "high10",
            "-pix_fmt",
            "yuv420p10le",
            "-crf",
            "8",
            "-colorspace",
            "bt709",
            "-color_primaries",
            "bt709",
            "-color_trc",
            "bt709",
        ],
        Bound::Lossy {
            subsampled: true,
            bits: 10,
        },
    );
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn raw_rggb16_sequence_demosaics_and_relights_needs_ffmpeg() {
    use relume_color::demosaic::{demosaic_bilinear, mosaic, CfaPattern};
    let d = tempfile::tempdir().unwrap();
    // FFmpeg's 16-bit RGB frames, sampled through an RGGB filter array (FFmpeg writes no
    // Bayer formats): a raw sensor's export as 16-bit grey PNGs.
    let rgb = d.path().join("rgb.%06d.png");
    encode(&rgb, &["-pix_fmt", "rgb48be"]);
    let n = SIZE * SIZE;
    let mut bilinear = Vec::new();
    for k in 0..CYCLES * u64::from(TRACKING) {
        let img = image::open(d.path().join(format!("rgb.{:06}.png", k + 1)))
            .unwrap()
            .into_rgb16();
        let mut planar = vec![0.0f32; 3 * n];
        for (i, px) in img.pixels().enumerate() {
            for c in 0..3 {
                planar[c * n + i] = f32::from(px.0[c]);
            }
        }
        let mut m = vec![0.0f32; n];
        mosaic(&planar, SIZE, SIZE, CfaPattern::Rggb, &mut m);
        let raw = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
            SIZE as u32,
            SIZE as u32,
            m.iter().map(|&v| v as u16).collect::<Vec<_>>(),
        )
        .unwrap();
        raw.save(d.path().join(format!("raw.{k:06}.png"))).unwrap();
        let mut out = vec![0.0f32; 3 * n];
        let linear: Vec<f32> = m.iter().map(|&v| v / 65535.0 * SCALE as f32).collect();
        demosaic_bilinear(&linear, SIZE, SIZE, CfaPattern::Rggb, &mut out);
        bilinear.extend(out);
    }
    let baseline = psnr(&flat(&originals()), &bilinear);
    eprintln!("raw RGGB: bilinear demosaic {baseline:.1} dB against the full-colour frames");
    let f = Format {
        file: "raw.%06d.png",
        codec: &[],
        source: "",
        sequence: true,
        bound: Bound::Above(baseline),
    };
    let camera = CameraSettings {
        scale: SCALE as f32,
        bayer: Some(CfaPattern::Rggb),
        ..Default::default()
    };
    let path = d.path().join(f.file);
    run_checks(d.path(), &f, &path, "bayer = \"rggb\"", camera, None);
}

/// The take as a 16-bit PNG sequence written here (not by FFmpeg: these tests need no outside
/// tool), `cam.%04d.png` from frame 1001, and the `[source]` lines that read it.
fn png_take(dir: &Path) -> String {
    png_take_exposed(dir, |_| 1.0)
}

/// [`png_take`] with frame `k`'s light multiplied by `gain(k)` (a longer exposure).
fn png_take_exposed(dir: &Path, gain: impl Fn(u64) -> f64) -> String {
    let n = SIZE * SIZE;
    for (k, frame) in originals().iter().enumerate() {
        let mut codes = Vec::with_capacity(3 * n);
        let g = gain(k as u64);
        for i in 0..n {
            for c in 0..3 {
                let v = f64::from(frame[c * n + i].to_f32()) * g / SCALE * 65535.0;
                assert!(v < 65535.0, "frame {k} would clip at gain {g}");
                codes.push(v.round().clamp(0.0, 65535.0) as u16);
            }
        }
        image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(SIZE as u32, SIZE as u32, codes)
            .unwrap()
            .save(dir.join(format!("cam.{:04}.png", 1001 + k)))
            .unwrap();
    }
    format!(
        "sequence = {:?}\nstart = 1001\nfps = {FPS:?}\ntracking_period = {TRACKING}",
        dir.join("cam.%04d.png")
    )
}

/// Runs the binary on `source` and `extra` lines; (exit success, stderr).
fn run(dir: &Path, source: &str, extra: &str) -> (bool, String) {
    let rf = dir.join("run.toml");
    std::fs::write(
        &rf,
        format!(
            "[source]\n{source}\n[camera]\nscale = {SCALE:?}\n{extra}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n[demux]\nphase = \"tracking\"\n[output]\nsink = \"exr:{}\"\n",
            dir.join("out").display()
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&rf)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The summary's `steps: W out = …`: steps written.
fn written_steps(log: &str) -> u64 {
    let line = log
        .lines()
        .find(|l| l.starts_with("steps:"))
        .expect("a summary");
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// The summary's `frames: N in = U used + D dropped + R rejected`, as (N, D).
fn frames_in_and_dropped(log: &str) -> (u64, u64) {
    let line = log
        .lines()
        .find(|l| l.starts_with("frames:"))
        .unwrap_or_else(|| panic!("no summary in:\n{log}"));
    let num = |after: &str| -> u64 {
        let w: Vec<&str> = line.split_whitespace().collect();
        let i = w.iter().position(|&x| x == after).unwrap();
        w[i - 1].parse().unwrap()
    };
    (num("in"), num("dropped"))
}

#[test]
fn a_missing_frame_number_is_a_drop_not_an_abort() {
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    std::fs::remove_file(d.path().join("cam.1030.png")).unwrap();
    let (ok, log) = run(d.path(), &source, "");
    assert!(ok, "{log}");
    assert!(log.contains("1 of 84 frame numbers have no file"), "{log}");
    assert!(
        log.contains("frames 1030..1030 missing"),
        "the frame, named:\n{log}"
    );
    // 83 frames in; the run went on and relit the three cycles the gap left whole.
    assert_eq!(frames_in_and_dropped(&log).0, 83, "{log}");
    assert!(
        log.contains("83 frames decoded, 1 missing, 0 undecodable"),
        "{log}"
    );
    assert_eq!(written_steps(&log), 3, "{log}");
}

#[test]
fn a_frame_of_another_size_or_truncated_is_named_and_dropped() {
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    image::ImageBuffer::<image::Rgb<u16>, _>::new(16, 16)
        .save(d.path().join("cam.1070.png"))
        .unwrap();
    let bytes = std::fs::read(d.path().join("cam.1050.png")).unwrap();
    std::fs::write(d.path().join("cam.1050.png"), &bytes[..bytes.len() / 2]).unwrap();
    let (ok, log) = run(d.path(), &source, "");
    assert!(ok, "{log}");
    assert!(
        log.contains("frame 1070") && log.contains("cam.1070.png") && log.contains("16x16"),
        "the other size, named:\n{log}"
    );
    assert!(
        log.contains("frame 1050") && log.contains("cam.1050.png"),
        "the truncated file, named:\n{log}"
    );
    // Both are counted and the run goes on: the lock holds across the gaps they leave, and
    // the two cycles without one (frames 0..41) are relit.
    assert_eq!(frames_in_and_dropped(&log).0, 82, "{log}");
    assert!(
        log.contains("82 frames decoded, 0 missing, 2 undecodable"),
        "{log}"
    );
    assert_eq!(written_steps(&log), 2, "{log}");
}

#[test]
fn a_truncated_first_frame_stops_at_open_naming_it() {
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    std::fs::write(d.path().join("cam.1001.png"), b"\x89PNG\r\n\x1a\n").unwrap();
    let (ok, log) = run(d.path(), &source, "");
    assert!(!ok);
    assert!(log.contains("cam.1001.png"), "{log}");
}

#[test]
fn a_pattern_that_matches_no_file_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let source = format!(
        "sequence = {:?}\nfps = 240.0\ntracking_period = 21",
        d.path().join("take.%04d.exr")
    );
    let (ok, log) = run(d.path(), &source, "");
    assert!(!ok);
    assert!(
        log.contains("take.%04d.exr") && log.contains("no file"),
        "{log}"
    );
}

#[test]
fn a_bayer_pattern_for_a_colour_file_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    let (ok, log) = run(d.path(), &source, "bayer = \"rggb\"");
    assert!(!ok);
    assert!(
        log.contains("cam.1001.png") && log.contains("bayer"),
        "{log}"
    );
}

#[test]
fn a_lut_that_is_not_monotone_is_refused_with_its_line() {
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    let lut = d.path().join("camera.cube");
    std::fs::write(
        &lut,
        "LUT_1D_SIZE 4\n0 0 0\n0.5 0.5 0.5\n0.4 0.4 0.4\n1 1 1\n",
    )
    .unwrap();
    let (ok, log) = run(d.path(), &source, &format!("transfer = {lut:?}"));
    assert!(!ok);
    assert!(
        log.contains("camera.cube:4") && log.contains("decreases"),
        "{log}"
    );
}

#[test]
fn a_schedule_the_capture_does_not_fit_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    for k in 1016..=1084 {
        std::fs::remove_file(d.path().join(format!("cam.{k}.png"))).unwrap();
    }
    // 15 frames: less than one period of 21.
    let (ok, log) = run(d.path(), &source, "");
    assert!(!ok);
    assert!(
        log.contains("15 frame positions") && log.contains("one period"),
        "{log}"
    );
}

#[test]
fn a_schedule_that_never_locks_says_so() {
    let d = tempfile::tempdir().unwrap();
    // The take has a tracking frame every 21 frames; the run file says every 41 (two cycles).
    let source = png_take(d.path()).replace("tracking_period = 21", "tracking_period = 41");
    let (ok, log) = run(d.path(), &source, "");
    assert!(!ok, "{log}");
    assert!(log.contains("phase lock never acquired"), "{log}");
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn a_video_ffmpeg_cannot_decode_is_refused_naming_it_needs_ffmpeg() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("take.mkv");
    std::fs::write(&f, vec![0x5au8; 4096]).unwrap();
    let (ok, log) = run(
        d.path(),
        &format!("video = {f:?}\nfps = 240.0\ntracking_period = 21"),
        "",
    );
    assert!(!ok);
    assert!(log.contains("take.mkv"), "{log}");
}

#[test]
fn probe_reports_gaps_saturation_and_places_every_condition() {
    let d = tempfile::tempdir().unwrap();
    png_take(d.path());
    std::fs::remove_file(d.path().join("cam.1030.png")).unwrap();
    // Ten pixels of frame 1005 (index 4) at the top code in every channel: saturated.
    let f = d.path().join("cam.1005.png");
    let mut img = image::open(&f).unwrap().into_rgb16();
    for x in 0..10 {
        img.put_pixel(x, 3, image::Rgb([65535, 65535, 65535]));
    }
    img.save(&f).unwrap();
    let program = d.path().join("program");
    let bin = env!("CARGO_BIN_EXE_relume");
    let o = Command::new(bin)
        .args([
            "stage-program",
            "--stage",
            STAGE,
            "--conditions",
            SET,
            "--tracking-period",
            "21",
            "--fps",
            "240",
            "--out",
        ])
        .arg(&program)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new(bin)
        .arg("probe")
        .arg(d.path().join("cam.%04d.png"))
        .args(["--start", "1001", "--json", "--program"])
        .arg(&program)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["frames"], 83);
    assert_eq!(r["width"], SIZE);
    assert_eq!(r["fps"], FPS);
    assert_eq!(
        r["gaps"],
        serde_json::json!([[28, 1]]),
        "index 29 is missing"
    );
    assert_eq!(r["saturated_frames"], 1);
    assert_eq!(r["saturated_pixels"], 10);
    let names: Vec<String> = r["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    let mut placed = 0;
    for f in r["trace"].as_array().unwrap() {
        let index = f["index"].as_u64().unwrap();
        let label = f["label"].as_str().unwrap();
        if index == 4 {
            assert_eq!(f["saturated"], 10);
        }
        // The take's frame k is schedule slot k: every placed frame is where the schedule has it.
        let want = match schedule_label(index, CONDITIONS, Some(TRACKING)) {
            Label::Tracking => "tracking".to_string(),
            Label::Condition(c) => names[c as usize].clone(),
            Label::Unknown => unreachable!(),
        };
        if label != "-" {
            assert_eq!(label, want, "frame {index}");
            placed += 1;
        }
        // Cycles 0, 2 and 3 are whole; only the cycle with the gap (21..41) is unplaced.
        if !(21..42).contains(&index) {
            assert_eq!(label, want, "frame {index} of a whole cycle");
        }
    }
    // Three whole cycles, and the tracking frame 21 before the broken one (the demuxer took it
    // as a tracking frame; its cycle's conditions made no step).
    assert_eq!(placed, 3 * 21 + 1);
    assert_eq!(r["trace"][21]["label"], "tracking");
    assert_eq!(r["lock"]["steps"], 3);
}

#[test]
fn per_condition_exposure_is_undone_and_the_lock_still_finds_the_phase() {
    // The local lights' frames are dim: expose them longer, as a studio would, as far as the
    // brightest of them allows without clipping.
    let originals = originals();
    let is_local = |k: u64| matches!(schedule_label(k, CONDITIONS, Some(TRACKING)), Label::Condition(c) if c >= 9);
    let local_max = originals
        .iter()
        .enumerate()
        .filter(|(k, _)| is_local(*k as u64))
        .flat_map(|(_, f)| f.iter().map(|v| f64::from(v.to_f32())))
        .fold(0.0f64, f64::max);
    let gain = (0.9 * SCALE / local_max).floor().min(16.0);
    assert!(gain >= 4.0, "local lights at most {local_max}: gain {gain}");
    let exposure: Vec<String> = (0..CONDITIONS)
        .map(|c| format!("{:?}", if c >= 9 { gain } else { 1.0 }))
        .collect();
    let camera = format!("exposure = [{}]", exposure.join(", "));
    let d = tempfile::tempdir().unwrap();
    let plain_dir = d.path().join("plain");
    let exposed_dir = d.path().join("exposed");
    std::fs::create_dir_all(&plain_dir).unwrap();
    std::fs::create_dir_all(&exposed_dir).unwrap();
    let plain = png_take(&plain_dir);
    let exposed = png_take_exposed(&exposed_dir, |k| if is_local(k) { gain } else { 1.0 });
    let lines = |extra: &str| {
        format!("[camera]\nscale = {SCALE:?}\n{extra}\n[demux]\nphase = \"tracking\"")
    };
    let a = relight(
        d.path(),
        "original",
        &format!("recording = {:?}", take().rec),
        "",
    );
    let p = relight(&plain_dir, "plain", &plain, &lines(""));
    let e = relight(&exposed_dir, "exposed", &exposed, &lines(&camera));
    assert_eq!(
        (p.len(), e.len()),
        (a.len(), a.len()),
        "every run relights every cycle"
    );
    let pixels =
        |r: &[(Vec<f32>, Vec<f32>)]| r.iter().flat_map(|(_, px)| px.clone()).collect::<Vec<_>>();
    let (pa, pp, pe) = (pixels(&a), pixels(&p), pixels(&e));
    let (plain_db, exposed_db) = (psnr(&pa, &pp), psnr(&pa, &pe));
    eprintln!("exposure {gain} on the local lights: relit {exposed_db:.1} dB, unexposed take {plain_db:.1} dB");
    // The longer exposure only quantises the local lights' frames more finely, so with the
    // exposures undone the take relights at least as well as the unexposed one, within a stated
    // budget of 3 dB for the joint fit's calibration moving with the quantisation.
    // Without `exposure` the same take is relit as if the local lights were `gain` times
    // brighter (or not locked at all).
    let (ok, log) = run(&exposed_dir, &exposed, "");
    if ok {
        let wrong = relight(&exposed_dir, "unexposed", &exposed, &lines(""));
        let db = psnr(&pa, &pixels(&wrong));
        eprintln!("without the exposures: {db:.1} dB");
        assert!(
            db < exposed_db - 10.0,
            "{db:.2} dB without the exposures:\n{log}"
        );
    }
    assert!(
        exposed_db >= plain_db - 3.0,
        "{exposed_db:.2} dB against {plain_db:.2} dB"
    );
}

#[test]
fn a_studio_capture_relights_the_same_on_every_run() {
    // The joint fit calibrates on the first locked cycle, found before the run: not on whichever
    // step one of the two workers (the default) reaches first.
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    let lines = format!("[camera]\nscale = {SCALE:?}\n[demux]\nphase = \"tracking\"");
    let first = relight(d.path(), "first", &source, &lines);
    for k in 0..3 {
        let again = relight(d.path(), &format!("again{k}"), &source, &lines);
        assert!(first == again, "run {k} differs from the first");
    }
}

#[test]
fn saturated_frames_are_flagged_and_not_calibrated_on() {
    let lines = format!("[camera]\nscale = {SCALE:?}\n[demux]\nphase = \"tracking\"");
    // Ten pixels of frame 1005 (cycle 0) at the top code: saturated.
    let d = tempfile::tempdir().unwrap();
    let source = png_take(d.path());
    let f = d.path().join("cam.1005.png");
    let mut img = image::open(&f).unwrap().into_rgb16();
    for x in 0..10 {
        img.put_pixel(x, 3, image::Rgb([65535, 65535, 65535]));
    }
    img.save(&f).unwrap();
    let clipped = relight(d.path(), "clipped", &source, &lines);
    // The same take without cycle 0 (frames 1001..=1021 missing, positions kept): its first
    // locked cycle is cycle 1, the one the clipped take must calibrate on instead of cycle 0.
    let e = tempfile::tempdir().unwrap();
    let source_e = png_take(e.path());
    for k in 1001..=1021 {
        std::fs::remove_file(e.path().join(format!("cam.{k}.png"))).unwrap();
    }
    let later = relight(e.path(), "later", &source_e, &lines);
    assert_eq!((clipped.len(), later.len()), (4, 3));
    assert!(
        clipped[1..] == later[..],
        "cycles 1..3 relight as with the calibration on cycle 1"
    );
    // Every relit frame says how many saturated pixels its photographs had.
    let out = d.path().join("out-clipped");
    let mut files: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let counts: Vec<f32> = files
        .iter()
        .map(|f| {
            let img = exr::prelude::read_all_flat_layers_from_file(f).unwrap();
            match img.layer_data[0]
                .attributes
                .other
                .iter()
                .find(|(k, _)| **k == *"relume.saturatedPixels")
            {
                Some((_, exr::meta::attribute::AttributeValue::F32(v))) => *v,
                other => panic!("{f:?}: relume.saturatedPixels is {other:?}"),
            }
        })
        .collect();
    assert_eq!(counts, vec![10.0, 0.0, 0.0, 0.0]);
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn hevc_main10_video_relights_as_ffmpeg_decodes_it_needs_ffmpeg() {
    let f = format(
        "take.mkv",
        &[
            "-c:v",
            "libx265",
            "-pix_fmt",
            "yuv420p10le",
            "-crf",
            "8",
            "-x265-params",
            "log-level=error",
        ],
        Bound::Lossy {
            subsampled: true,
            bits: 10,
        },
    );
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
#[ignore = "needs ffmpeg: apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn mjpeg_video_relights_as_ffmpeg_decodes_it_needs_ffmpeg() {
    // 8-bit full-range 4:4:4 JPEG frames: what an MJPEG camera export holds.
    let f = format(
        "take.avi",
        &["-c:v", "mjpeg", "-q:v", "1", "-pix_fmt", "yuvj444p"],
        Bound::Lossy {
            subsampled: false,
            bits: 8,
        },
    );
    check(
        f,
        "",
        CameraSettings {
            scale: SCALE as f32,
            ..Default::default()
        },
    );
}

#[test]
fn a_float_sequence_is_not_clipped_at_one() {
    // The take's own EXR frames as another tool's float sequence: the tracking frames peak
    // above 1.0 (about 1.02), which is light, not a clip.
    let d = tempfile::tempdir().unwrap();
    let source = format!(
        "sequence = {:?}\nfps = {FPS:?}\ntracking_period = {TRACKING}",
        take().rec.join("frame.%06d.exr")
    );
    let peak = originals()
        .iter()
        .flatten()
        .fold(0.0f32, |m, v| m.max(v.to_f32()));
    assert!(peak > 1.0, "the take peaks at {peak}");
    let (ok, log) = run(d.path(), &source, "");
    assert!(ok, "{log}");
    assert!(
        log.contains("84 frames decoded, 0 missing, 0 undecodable; 0 frames with saturated pixels"),
        "{log}"
    );
}

#[test]
fn two_files_with_one_frame_number_are_refused() {
    let d = tempfile::tempdir().unwrap();
    png_take(d.path());
    std::fs::copy(
        d.path().join("cam.1001.png"),
        d.path().join("cam.01001.png"),
    )
    .unwrap();
    let source = format!(
        "sequence = {:?}\nfps = {FPS:?}\ntracking_period = {TRACKING}",
        d.path().join("cam.*.png")
    );
    let (ok, log) = run(d.path(), &source, "");
    assert!(!ok);
    assert!(
        log.contains("frame 1001 has two files") && log.contains("cam.01001.png"),
        "{log}"
    );
}
