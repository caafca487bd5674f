//! `relume-fake-gige`: a GigE Vision camera on a local interface that serves a relume recording's
//! frames over the real protocol, as a mono or Bayer sensor would see them (Aravis's fake camera
//! with relume's frames in its buffers). For tests, benches and rehearsing a live setup without
//! the stage:
//!
//! ```sh
//! relume-fake-gige target/capture-tracked --format Mono16 --interface 127.0.0.1
//! relume process configs/runs/genicam-live.toml
//! ```
//!
//! A frame's RGB becomes one 16-bit channel: Rec.709 luma for `Mono16`, or the Bayer mosaic's
//! colour at each pixel for `BayerRG16` (and the other patterns); code 65535 is `--white`
//! (default: the recording's largest value, printed as `white = …` for `[camera] scale`). The
//! camera sends them packed as the client's `PixelFormat` asks (the low bits dropped below 16).
//! `--write-sequence DIR` also writes the frames' codes as 16-bit PNGs (`cam.%06d.png`), the same
//! data for an offline run.

use anyhow::{bail, Context, Result};
use clap::Parser;
use relume_genicam::fake::{FakeFrames, FakeGige};
use relume_pipeline::image::BufferPool;
use relume_pipeline::recording::{Recording, ReplayForm};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    version,
    about = "A fake GigE Vision camera serving a relume recording's frames"
)]
struct Args {
    /// The recording (`relume capture --out DIR`).
    recording: PathBuf,
    /// The sensor: `Mono16`, or a Bayer mosaic `BayerRG16`, `BayerGR16`, `BayerGB16`, `BayerBG16`.
    #[arg(long, default_value = "Mono16")]
    format: String,
    /// The interface address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    interface: String,
    /// The camera's serial number.
    #[arg(long, default_value = "GV01")]
    serial: String,
    /// The linear value of code 65535 (default: the recording's largest).
    #[arg(long)]
    white: Option<f32>,
    /// Fraction of stream packets to lose (0..1).
    #[arg(long, default_value_t = 0.0)]
    lost_ratio: f64,
    /// Also write the frames' codes as 16-bit PNGs here.
    #[arg(long)]
    write_sequence: Option<PathBuf>,
    /// The link speed the camera declares (`GevLinkSpeed`, Mbit/s).
    #[arg(long, default_value_t = 1000)]
    link_mbps: u32,
    /// Create this file once the camera is up (a test waits for it).
    #[arg(long)]
    ready: Option<PathBuf>,
}

/// The colour a sensor of `format` sees at pixel (x, y): 0, 1, 2 for R, G, B, or 3 for luma.
fn channel_at(format: &relume_genicam::PixelFormat, x: usize, y: usize) -> usize {
    use relume_color::demosaic::CfaPattern;
    let Some(p) = format.cfa else { return 3 };
    let (ox, oy) = (x % 2, y % 2);
    let rggb = match p {
        CfaPattern::Rggb => (ox, oy),
        CfaPattern::Grbg => (1 - ox, oy),
        CfaPattern::Gbrg => (ox, 1 - oy),
        CfaPattern::Bggr => (1 - ox, 1 - oy),
    };
    match rggb {
        (0, 0) => 0,
        (1, 1) => 2,
        _ => 1,
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    let format = relume_genicam::PixelFormat::from_name(&args.format)
        .filter(|f| f.bits == 16)
        .with_context(|| {
            format!(
                "--format {}: a 16-bit sensor, Mono16 or Bayer??16",
                args.format
            )
        })?;
    let rec = Recording::open(&args.recording)?;
    let (w, h) = (
        rec.manifest().width as usize,
        rec.manifest().height as usize,
    );
    let pool = BufferPool::new(4);
    let mut linear: Vec<Vec<f32>> = Vec::with_capacity(rec.len());
    for k in 0..rec.len() {
        let (_, frame) = rec.read_frame(k, ReplayForm::Auto, &pool)?;
        let d = frame.data();
        let px = w * h;
        let v = (0..px)
            .map(|i| {
                let rgb = [d[i].to_f32(), d[px + i].to_f32(), d[2 * px + i].to_f32()];
                match channel_at(&format, i % w, i / w) {
                    3 => 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2],
                    c => rgb[c],
                }
            })
            .collect();
        linear.push(v);
    }
    let white = match args.white {
        Some(v) => v,
        None => linear.iter().flatten().fold(0.0f32, |a, &b| a.max(b)),
    };
    if !(white.is_finite() && white > 0.0) {
        bail!("--white {white}: a linear value > 0");
    }
    let frames: Vec<Vec<u16>> = linear
        .iter()
        .map(|f| {
            f.iter()
                .map(|&v| ((v / white).clamp(0.0, 1.0) * 65535.0).round() as u16)
                .collect()
        })
        .collect();
    if let Some(dir) = &args.write_sequence {
        std::fs::create_dir_all(dir)?;
        for (k, f) in frames.iter().enumerate() {
            let img =
                image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w as u32, h as u32, f.clone())
                    .context("frame size")?;
            img.save(dir.join(format!("cam.{k:06}.png")))?;
        }
    }
    let cam = FakeGige::start_on_link(
        &args.interface,
        &args.serial,
        FakeFrames {
            width: w as u32,
            height: h as u32,
            frames,
        },
        args.lost_ratio,
        args.link_mbps,
    )?;
    println!(
        "white = {white}\nserving {} frames of {w}x{h} as {format} on {}, serial {}",
        rec.len(),
        args.interface,
        args.serial
    );
    if let Some(r) = &args.ready {
        std::fs::write(r, format!("{white}\n"))?;
    }
    loop {
        std::thread::sleep(std::time::Duration::from_secs(1));
        let _ = cam.served();
    }
}
