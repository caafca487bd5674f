//! Decode rate of studio captures at 1080p against the relight rate: frames per second that
//! relume's ingest (decode, camera model, f16 frame) reads of each format, beside the frames per
//! second the relight consumes: in block mode (one N = 20 step per cycle of 21 frames) and in
//! sliding mode (one step per frame), the kernel on one thread and on all. Sequences decode
//! ahead in parallel; videos are FFmpeg's pipe, shown beside FFmpeg alone. The frames are a smooth subject with fine detail and sensor noise, so the
//! lossless codecs do real work. FFmpeg writes the formats relume does not (DPX, FFV1, ProRes);
//! without FFmpeg those rows say so. Run: `cargo bench --bench decode`.

use half::f16;
use relume_ingest::decode::StillOptions;
use relume_ingest::{
    resolve, Camera, CameraSettings, CaptureSchedule, SequenceSource, VideoSource,
};
use relume_pipeline::image::BufferPool;
use relume_pipeline::source::Source;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

const W: usize = 1920;
const H: usize = 1080;
const FRAMES: usize = 12;
const CONDITIONS: usize = 20;
const PERIOD: usize = 21;

/// Planar RGB in [0, 1]: shading, texture and noise (a fixed seed).
fn frame(k: usize) -> Vec<f32> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ k as u64;
    let mut noise = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    let mut v = vec![0.0f32; 3 * W * H];
    for y in 0..H {
        for x in 0..W {
            let (u, t) = (x as f32 / W as f32, y as f32 / H as f32);
            let shade = 0.5 + 0.35 * ((u - 0.5) * 3.0 + k as f32 * 0.1).cos() * (t * 2.5).sin();
            let detail = 0.05 * (x as f32 * 0.21).sin() * (y as f32 * 0.17).cos();
            for c in 0..3 {
                let tint = [1.0, 0.85, 0.7][c];
                v[c * W * H + y * W + x] = (tint * shade + detail + 0.01 * noise()).clamp(0.0, 1.0);
            }
        }
    }
    v
}

/// The EXR encodings benched, as the file stem of each sequence: ZIP in 16-line blocks (the
/// OpenEXR tools' and most compositors' default), PIZ (wavelet, the usual choice for grainy
/// footage) and exr's own default (RLE in 64² tiles).
const EXR_ENCODINGS: [(&str, exr::prelude::Encoding); 3] = [
    ("zip", exr::prelude::Encoding::SMALL_LOSSLESS),
    (
        "piz",
        exr::prelude::Encoding {
            compression: exr::prelude::Compression::PIZ,
            blocks: exr::prelude::Blocks::ScanLines,
            line_order: exr::prelude::LineOrder::Increasing,
        },
    ),
    ("rle", exr::prelude::Encoding::FAST_LOSSLESS),
];

fn write_png_tiff(dir: &Path) {
    for k in 0..FRAMES {
        let f = frame(k);
        let mut codes = Vec::with_capacity(3 * W * H);
        for i in 0..W * H {
            for c in 0..3 {
                codes.push((f[c * W * H + i] * 65535.0).round() as u16);
            }
        }
        let img =
            image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(W as u32, H as u32, codes).unwrap();
        img.save(dir.join(format!("cam.{k:04}.png"))).unwrap();
        img.save(dir.join(format!("cam.{k:04}.tif"))).unwrap();
        let px = |x: usize, y: usize| {
            let i = y * W + x;
            (
                f16::from_f32(f[i]),
                f16::from_f32(f[W * H + i]),
                f16::from_f32(f[2 * W * H + i]),
            )
        };
        for (name, encoding) in EXR_ENCODINGS {
            use exr::prelude::{Image, SpecificChannels, WritableImage};
            let channels = SpecificChannels::rgb(|exr::math::Vec2(x, y)| px(x, y));
            Image::from_encoded_channels((W, H), encoding, channels)
                .write()
                .to_file(dir.join(format!("{name}.{k:04}.exr")))
                .unwrap();
        }
    }
}

fn ffmpeg(args: &[&str]) -> bool {
    Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-y"])
        .args(args)
        .status()
        .is_ok_and(|s| s.success())
}

fn schedule() -> CaptureSchedule {
    CaptureSchedule {
        fps: Some(1000.0),
        conditions: (0..CONDITIONS).map(|i| format!("c{i}")).collect(),
        tracking_period: Some(PERIOD as u32),
    }
}

/// Frames per second of one pass over the source (after open, which decodes frame 0).
fn rate(mut open: impl FnMut() -> Box<dyn Source>) -> f64 {
    let mut best = 0.0f64;
    for _ in 0..3 {
        let mut src = open();
        let t = Instant::now();
        let mut n = 0;
        while let Some(_f) = src.next_frame().unwrap() {
            n += 1;
        }
        best = best.max(n as f64 / t.elapsed().as_secs_f64());
    }
    best
}

fn sequence(dir: &Path, stem: &str, ext: &str) -> f64 {
    let pattern = dir.join(format!("{stem}.%04d.{ext}")).display().to_string();
    rate(|| {
        let files = resolve(&pattern, None, 1).unwrap();
        let cam = Camera::new(CameraSettings::default()).unwrap();
        Box::new(
            SequenceSource::open(
                files,
                StillOptions::default(),
                schedule(),
                cam,
                BufferPool::new(8),
            )
            .unwrap(),
        )
    })
}

fn video(path: &Path) -> f64 {
    rate(|| {
        let cam = Camera::new(CameraSettings::default()).unwrap();
        Box::new(VideoSource::open(path, schedule(), cam, BufferPool::new(8)).unwrap())
    })
}

/// Frames per second of FFmpeg alone decoding `path` to 16-bit RGB into /dev/null (the bound of
/// relume's FFmpeg pipe), process start included.
fn ffmpeg_alone(path: &Path) -> f64 {
    let t = Instant::now();
    assert!(ffmpeg(&[
        "-i",
        path.to_str().unwrap(),
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb48le",
        "/dev/null"
    ]));
    FRAMES as f64 / t.elapsed().as_secs_f64()
}

/// Frames per second the relight consumes: `PERIOD` frames per N = 20 step, the kernel timed.
fn relight_rate(threads: usize) -> f64 {
    let photos: Vec<Vec<f16>> = (0..CONDITIONS)
        .map(|k| frame(k % 3).iter().map(|&v| f16::from_f32(v)).collect())
        .collect();
    let inputs: Vec<&[f16]> = photos.iter().map(Vec::as_slice).collect();
    let coefs: Vec<[f32; 3]> = (0..CONDITIONS)
        .map(|k| [0.1 + 0.01 * k as f32; 3])
        .collect();
    let mut out = vec![0.0f32; 3 * W * H];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut times = Vec::new();
    for _ in 0..7 {
        let t = Instant::now();
        pool.install(|| {
            relume::relight::relight_planar_f16(&inputs, &coefs, W * H, &mut out).unwrap()
        });
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    PERIOD as f64 / times[times.len() / 2]
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_png_tiff(d);
    let png = d.join("cam.%04d.png").display().to_string();
    let have = ffmpeg(&[
        "-i",
        &png,
        "-pix_fmt",
        "gbrp10le",
        d.join("cam.%04d.dpx").to_str().unwrap(),
    ]);
    let mut rows: Vec<(&str, Option<f64>)> = vec![
        ("EXR half, ZIP", Some(sequence(d, "zip", "exr"))),
        ("EXR half, PIZ", Some(sequence(d, "piz", "exr"))),
        ("EXR half, RLE tiles", Some(sequence(d, "rle", "exr"))),
        ("TIFF 16-bit", Some(sequence(d, "cam", "tif"))),
        ("PNG 16-bit", Some(sequence(d, "cam", "png"))),
    ];
    let dpx = have.then(|| sequence(d, "cam", "dpx"));
    rows.push(("DPX 10-bit (ffmpeg per frame)", dpx));
    let ffv1 = d.join("take.mkv");
    let ok = have
        && ffmpeg(&[
            "-i",
            &png,
            "-c:v",
            "ffv1",
            "-level",
            "3",
            "-pix_fmt",
            "gbrp16le",
            ffv1.to_str().unwrap(),
        ]);
    rows.push(("FFV1 16-bit (ffmpeg pipe)", ok.then(|| video(&ffv1))));
    rows.push((
        "  FFmpeg alone, to /dev/null",
        ok.then(|| ffmpeg_alone(&ffv1)),
    ));
    let prores = d.join("take.mov");
    let ok = have
        && ffmpeg(&[
            "-i",
            &png,
            "-c:v",
            "prores_ks",
            "-profile:v",
            "5",
            "-pix_fmt",
            "yuv444p10le",
            prores.to_str().unwrap(),
        ]);
    rows.push(("ProRes 4444 XQ (ffmpeg pipe)", ok.then(|| video(&prores))));
    rows.push((
        "  FFmpeg alone, to /dev/null",
        ok.then(|| ffmpeg_alone(&prores)),
    ));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (one, all) = (relight_rate(1), relight_rate(cores));
    println!("decode at {W}x{H}, {FRAMES} frames, best of 3 passes (frames/s):");
    for (name, r) in &rows {
        match r {
            Some(r) => println!(
                "  {name:<32} {r:>8.1}   ({:.2}x the sliding relight on {cores} threads)",
                r / (all / PERIOD as f64)
            ),
            None => println!("  {name:<32}      n/a   (ffmpeg is not installed)"),
        }
    }
    println!("relight kernel (N = {CONDITIONS}), frames/s consumed, block (a step per {PERIOD} frames) | sliding (a step per frame):");
    println!(
        "  1 thread                        {one:>8.1} | {:>8.1}",
        one / PERIOD as f64
    );
    println!(
        "  {cores} threads                       {all:>8.1} | {:>8.1}",
        all / PERIOD as f64
    );
}
