//! Shared by the V4L2 test examples (`v4l2_feed`, `v4l2_grab`, `v4l2_check`): argument parsing,
//! the loopback sink's YUYV encoding, YUYV decoding to 8-bit RGB, PSNR, and the grab index.
#![allow(dead_code)]

use relume_pipeline::image::Image;
use relume_pipeline::sink::Encode8;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// `--key value` pairs and bare `--flag`s.
pub struct Args {
    prog: &'static str,
    usage: &'static str,
    vals: HashMap<String, String>,
    flags: Vec<String>,
    pub positional: Vec<String>,
}

impl Args {
    /// Parses `std::env::args`; `flags` names the options that take no value.
    pub fn parse(prog: &'static str, usage: &'static str, flags: &[&str]) -> Self {
        let mut vals = HashMap::new();
        let mut fl = Vec::new();
        let mut positional = Vec::new();
        let mut it = std::env::args().skip(1);
        while let Some(a) = it.next() {
            if a == "-h" || a == "--help" {
                println!("usage: {prog} {usage}");
                std::process::exit(0);
            }
            if let Some(k) = a.strip_prefix("--") {
                if flags.contains(&k) {
                    fl.push(k.to_string());
                } else {
                    let v = it
                        .next()
                        .unwrap_or_else(|| die(prog, &format!("--{k} needs a value")));
                    vals.insert(k.to_string(), v);
                }
            } else {
                positional.push(a);
            }
        }
        Self {
            prog,
            usage,
            vals,
            flags: fl,
            positional,
        }
    }

    pub fn flag(&self, k: &str) -> bool {
        self.flags.iter().any(|f| f == k)
    }

    pub fn opt(&self, k: &str) -> Option<&str> {
        self.vals.get(k).map(String::as_str)
    }

    pub fn req(&self, k: &str) -> &str {
        self.opt(k).unwrap_or_else(|| {
            die(
                self.prog,
                &format!("--{k} is required\nusage: {} {}", self.prog, self.usage),
            )
        })
    }

    pub fn num<T: std::str::FromStr>(&self, k: &str, default: T) -> T {
        match self.opt(k) {
            None => default,
            Some(v) => v
                .parse()
                .unwrap_or_else(|_| die(self.prog, &format!("--{k} {v}: not a number"))),
        }
    }
}

pub fn die(prog: &str, msg: &str) -> ! {
    eprintln!("{prog}: {msg}");
    std::process::exit(2)
}

/// 8-bit sRGB (interleaved) → YUYV exactly as the loopback sink writes it (the sink's own encoder).
pub use relume_pipeline::sink::rgb8_to_yuyv;

/// A linear image → the YUYV bytes the loopback sink writes for it.
pub fn encode_like_sink(enc: &Encode8, img: &Image<f32>, rgb: &mut Vec<u8>, out: &mut Vec<u8>) {
    relume_pipeline::sink::to_rgb8(enc, img, rgb);
    rgb8_to_yuyv(rgb, out);
}

/// YUYV (BT.709 limited range) → interleaved 8-bit sRGB.
pub fn yuyv_to_rgb8(yuyv: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let to8 = |v: f32| (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8;
    for px in yuyv.chunks_exact(4) {
        let (cb, cr) = (
            (px[1] as f32 - 128.0) / 224.0,
            (px[3] as f32 - 128.0) / 224.0,
        );
        for y in [px[0], px[2]] {
            let y = (y as f32 - 16.0) / 219.0;
            out.extend_from_slice(&[
                to8(y + 1.5748 * cr),
                to8(y - 0.1873 * cb - 0.4681 * cr),
                to8(y + 1.8556 * cb),
            ]);
        }
    }
}

/// PSNR of two 8-bit buffers, dB (capped at 99 for identical ones).
pub fn psnr8(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let se: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = x as f64 - y as f64;
            d * d
        })
        .sum();
    if se == 0.0 {
        return 99.0;
    }
    let mse = se / a.len() as f64;
    (10.0 * (255.0f64 * 255.0 / mse).log10()).min(99.0)
}

/// One grabbed frame in `index.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GrabbedFrame {
    /// The driver's `sequence`.
    pub sequence: u32,
    /// The driver's timestamp, seconds.
    pub driver_timestamp: f64,
    /// `bytesused`.
    pub bytesused: u32,
    /// The source's monotonic index and timestamp.
    pub index: u64,
    pub timestamp: f64,
    /// Byte offset of this frame in `frames.yuyv`.
    pub offset: u64,
}

/// `index.json` of a grab directory (`frames.yuyv` holds the packed YUYV frames back to back).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GrabIndex {
    pub device: String,
    pub width: usize,
    pub height: usize,
    pub fourcc: String,
    /// The driver's bytesperline.
    pub bytesperline: usize,
    pub buffers: u32,
    /// Why the grab stopped: `frames` (got what was asked), `idle` (no frame within the timeout).
    pub stopped: String,
    pub frames: Vec<GrabbedFrame>,
    pub short_buffers: u64,
    pub error_buffers: u64,
    pub timestamp_regressions: u64,
    pub sequence_gaps: u64,
}

impl GrabIndex {
    pub fn frame_bytes(&self) -> usize {
        self.width * self.height * 2
    }
}

pub fn read_grab(dir: &std::path::Path) -> Result<(GrabIndex, Vec<u8>), String> {
    let ip = dir.join("index.json");
    let idx: GrabIndex =
        serde_json::from_slice(&std::fs::read(&ip).map_err(|e| format!("{}: {e}", ip.display()))?)
            .map_err(|e| format!("{}: {e}", ip.display()))?;
    let fp = dir.join("frames.yuyv");
    let data = std::fs::read(&fp).map_err(|e| format!("{}: {e}", fp.display()))?;
    if data.len() != idx.frames.len() * idx.frame_bytes() {
        return Err(format!(
            "{}: {} bytes, {} frames of {} expected",
            fp.display(),
            data.len(),
            idx.frames.len(),
            idx.frame_bytes()
        ));
    }
    Ok((idx, data))
}
