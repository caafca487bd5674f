//! FFmpeg as a decoder: the `ffprobe` and `ffmpeg` programs, with raw video piped out at the
//! source's bit depth (16-bit integer or 32-bit float, never through 8 bits).
//!
//! [`probe`] reads a file's first video stream (size, pixel format, bit depth, frame rate, codec)
//! and its packet timestamps; [`FfmpegFrames`] decodes the stream frame by frame from a child
//! process; [`decode_still`] decodes one image file (DPX) the same way.
//!
//! Integer sources come back in their own code values: FFmpeg widens an N-bit sample to 16 bits
//! by bit replication, so a right shift by `16 − N` recovers it exactly for RGB and grey pixel
//! formats; a Y'CbCr source's RGB is FFmpeg's conversion, scaled to the source's code range.

use crate::decode::RawFrame;
use crate::IngestError;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

/// The FFmpeg program (`RELUME_FFMPEG` overrides).
fn ffmpeg_program() -> String {
    std::env::var("RELUME_FFMPEG").unwrap_or_else(|_| "ffmpeg".into())
}
/// The ffprobe program (`RELUME_FFPROBE` overrides).
fn ffprobe_program() -> String {
    std::env::var("RELUME_FFPROBE").unwrap_or_else(|_| "ffprobe".into())
}

/// The error for a program that could not be started.
fn spawn_error(program: &str, e: &std::io::Error) -> IngestError {
    IngestError::Tool {
        tool: program.into(),
        message: if e.kind() == std::io::ErrorKind::NotFound {
            "not found: video files and DPX are decoded by FFmpeg; install it (Debian: apt-get install ffmpeg)".into()
        } else {
            e.to_string()
        },
    }
}

/// A video stream as ffprobe describes it.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamInfo {
    /// The codec's name (`ffv1`, `prores`, `h264`, …).
    pub codec: String,
    /// FFmpeg's pixel format (`gbrp16le`, `yuv420p10le`, …).
    pub pix_fmt: String,
    /// Width and height.
    pub width: usize,
    pub height: usize,
    /// Bits per sample of the source (0 for floating point).
    pub bits: u32,
    /// 1 for grey (mono) sources, 3 otherwise.
    pub channels: usize,
    /// Whether the samples are Y'CbCr (FFmpeg converts them to RGB).
    pub ycbcr: bool,
    /// The container's frame rate, if it states one.
    pub fps: Option<f64>,
    /// Presentation timestamps of the frames in seconds, in presentation order (from the
    /// packets; empty when the container has none).
    pub timestamps: Vec<f64>,
}

/// Bits per sample and channel count from an FFmpeg pixel-format name, and whether it is Y'CbCr.
#[must_use]
pub fn pix_fmt_depth(pix_fmt: &str) -> (u32, usize, bool) {
    let base = pix_fmt.trim_end_matches("le").trim_end_matches("be");
    let grey = base.starts_with("gray")
        || base.starts_with("bayer_")
        || base.starts_with('y') && !base.starts_with("yuv") && !base.starts_with("ya");
    let ycbcr = base.starts_with("yuv")
        || base.starts_with("yuva")
        || base.starts_with("nv")
        || base.starts_with("p0")
        || base.starts_with("p2")
        || base.starts_with("p4");
    let channels = if grey { 1 } else { 3 };
    if base.contains("f32") || base.contains("f16") {
        return (0, channels, ycbcr);
    }
    let bits = match base {
        "rgb48" | "bgr48" | "rgba64" | "bgra64" => 16,
        _ => {
            let digits: String = base
                .chars()
                .rev()
                .take_while(char::is_ascii_digit)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect();
            // `bayer_rggb16`, `gray16`, `gray10` end in their depth; `rgb24`, `yuv420p`,
            // `gray` are 8-bit.
            digits
                .parse::<u32>()
                .ok()
                .filter(|b| (9..=16).contains(b))
                .unwrap_or(8)
        }
    };
    (bits, channels, ycbcr)
}

/// Parses `num/den` (ffprobe's rates); `None` for 0/0 or junk.
fn rate(s: &str) -> Option<f64> {
    let (n, d) = s.split_once('/')?;
    let (n, d): (f64, f64) = (n.trim().parse().ok()?, d.trim().parse().ok()?);
    (n > 0.0 && d > 0.0).then_some(n / d)
}

/// Describes the first video stream of `path`, with its packet timestamps when `timestamps`.
///
/// # Errors
/// ffprobe is missing or fails (not a media file, an unknown codec), or the file has no video
/// stream; the error names the file.
pub fn probe(path: &Path, timestamps: bool) -> Result<StreamInfo, IngestError> {
    let program = ffprobe_program();
    let mut cmd = Command::new(&program);
    cmd.args(["-v", "error", "-select_streams", "v:0", "-of", "json"])
        .arg("-show_entries")
        .arg(if timestamps {
            "stream=codec_name,pix_fmt,width,height,r_frame_rate,avg_frame_rate,bits_per_raw_sample:packet=pts_time"
        } else {
            "stream=codec_name,pix_fmt,width,height,r_frame_rate,avg_frame_rate,bits_per_raw_sample"
        })
        .arg(path);
    if timestamps {
        cmd.arg("-show_packets");
    }
    let out = cmd.output().map_err(|e| spawn_error(&program, &e))?;
    let invalid = |message: String| IngestError::Invalid {
        path: path.into(),
        message,
    };
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(invalid(format!("ffprobe: {}", err.trim())));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| invalid(format!("ffprobe's output: {e}")))?;
    let s = v["streams"]
        .get(0)
        .ok_or_else(|| invalid("no video stream".into()))?;
    let text = |k: &str| s[k].as_str().unwrap_or("").to_string();
    let pix_fmt = text("pix_fmt");
    if pix_fmt.is_empty() {
        return Err(invalid(format!(
            "FFmpeg cannot decode its video (codec `{}`)",
            text("codec_name")
        )));
    }
    let (mut bits, channels, ycbcr) = pix_fmt_depth(&pix_fmt);
    if let Some(b) = s["bits_per_raw_sample"]
        .as_str()
        .and_then(|b| b.parse::<u32>().ok())
    {
        if bits != 0 && (8..=16).contains(&b) {
            bits = b;
        }
    }
    let mut ts: Vec<f64> = v["packets"]
        .as_array()
        .map(|p| {
            p.iter()
                .filter_map(|p| p["pts_time"].as_str()?.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    ts.sort_by(f64::total_cmp);
    Ok(StreamInfo {
        codec: text("codec_name"),
        pix_fmt,
        width: s["width"].as_u64().unwrap_or(0) as usize,
        height: s["height"].as_u64().unwrap_or(0) as usize,
        bits,
        channels,
        ycbcr,
        fps: rate(&text("avg_frame_rate")).or_else(|| rate(&text("r_frame_rate"))),
        timestamps: ts,
    })
}

/// The raw format FFmpeg writes for a stream: its pixel-format name and bytes per pixel. A raw
/// Bayer stream stays a mosaic (its own format, widened to 16 bits), for relume's demosaic.
fn raw_format(info: &StreamInfo) -> (String, usize) {
    if let Some(cfa) = info.pix_fmt.strip_prefix("bayer_") {
        let cfa: String = cfa.chars().take_while(char::is_ascii_alphabetic).collect();
        if info.bits <= 8 {
            return (format!("bayer_{cfa}8"), 1);
        }
        return (format!("bayer_{cfa}16le"), 2);
    }
    let (f, b) = match (info.bits, info.channels) {
        (0, 1) => ("grayf32le", 4),
        (0, _) => ("gbrpf32le", 12),
        (_, 1) => ("gray16le", 2),
        _ => ("rgb48le", 6),
    };
    (f.into(), b)
}

/// The colour-filter pattern of a raw Bayer stream (`rggb`, …), if it is one.
#[must_use]
pub fn bayer_pattern(info: &StreamInfo) -> Option<String> {
    let cfa = info.pix_fmt.strip_prefix("bayer_")?;
    Some(cfa.chars().take_while(char::is_ascii_alphabetic).collect())
}

/// Frames decoded by an `ffmpeg` child process, read from its standard output.
pub struct FfmpegFrames {
    path: PathBuf,
    child: Child,
    stdout: BufReader<ChildStdout>,
    stderr: Option<std::thread::JoinHandle<String>>,
    info: StreamInfo,
    bytes: Vec<u8>,
}

impl FfmpegFrames {
    /// Starts decoding the first video stream of `path` (described by `info`, from [`probe`]).
    ///
    /// # Errors
    /// `ffmpeg` cannot be started.
    pub fn open(path: &Path, info: StreamInfo) -> Result<Self, IngestError> {
        let program = ffmpeg_program();
        let (pix_fmt, bpp) = raw_format(&info);
        let mut child = Command::new(&program)
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(path)
            .args([
                "-map",
                "0:v:0",
                "-fps_mode",
                "passthrough",
                "-f",
                "rawvideo",
                "-pix_fmt",
                &pix_fmt,
                "-",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error(&program, &e))?;
        let stdout = BufReader::with_capacity(1 << 20, child.stdout.take().expect("piped"));
        let mut err = child.stderr.take().expect("piped");
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err.read_to_string(&mut s);
            s
        });
        Ok(Self {
            path: path.into(),
            child,
            stdout,
            stderr: Some(stderr),
            bytes: vec![0; info.width * info.height * bpp],
            info,
        })
    }

    /// The stream's description.
    #[must_use]
    pub fn info(&self) -> &StreamInfo {
        &self.info
    }

    /// The next frame into `out`; `Ok(false)` at the end of the stream.
    ///
    /// # Errors
    /// FFmpeg failed (its message, with the file), or the stream ended inside a frame.
    pub fn next(&mut self, out: &mut RawFrame) -> Result<bool, IngestError> {
        let mut got = 0;
        while got < self.bytes.len() {
            match self.stdout.read(&mut self.bytes[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(IngestError::Io {
                        path: self.path.clone(),
                        source,
                    })
                }
            }
        }
        if got == 0 || got < self.bytes.len() {
            let status = self.child.wait().ok();
            let err = self
                .stderr
                .take()
                .and_then(|h| h.join().ok())
                .unwrap_or_default();
            let failed = status.is_some_and(|s| !s.success());
            if failed || got != 0 {
                return Err(IngestError::Invalid {
                    path: self.path.clone(),
                    message: format!(
                        "ffmpeg: {}",
                        if err.trim().is_empty() {
                            "the stream ended inside a frame"
                        } else {
                            err.trim()
                        }
                    ),
                });
            }
            if !err.trim().is_empty() {
                tracing::warn!("{}: ffmpeg: {}", self.path.display(), err.trim());
            }
            return Ok(false);
        }
        unpack(&self.info, &self.bytes, out);
        Ok(true)
    }
}

impl Drop for FfmpegFrames {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// FFmpeg's raw output (`raw_format`) into code values at the source's depth.
fn unpack(info: &StreamInfo, bytes: &[u8], out: &mut RawFrame) {
    let (w, h) = (info.width, info.height);
    out.width = w;
    out.height = h;
    out.channels = info.channels;
    out.bits = info.bits;
    out.planar = false;
    out.code.clear();
    if info.bits == 0 {
        let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        if info.channels == 1 {
            out.code.extend(bytes.chunks_exact(4).map(f));
        } else {
            // gbrpf32le: planes G, B, R.
            let n = w * h;
            let plane = |p: usize, i: usize| f(&bytes[(p * n + i) * 4..]);
            out.code.reserve(3 * n);
            for i in 0..n {
                out.code.extend([plane(2, i), plane(0, i), plane(1, i)]);
            }
        }
        return;
    }
    if info.bits <= 8 && info.pix_fmt.starts_with("bayer_") {
        out.code.extend(bytes.iter().map(|&v| f32::from(v)));
        return;
    }
    let shift = 16 - info.bits.min(16);
    let samples = bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]));
    if info.ycbcr {
        // FFmpeg's Y'CbCr → RGB conversion at 16 bits, scaled to the source's code range.
        let k = max_code_f(info.bits) / 65535.0;
        out.code.extend(samples.map(|v| f32::from(v) * k));
    } else {
        out.code.extend(samples.map(|v| f32::from(v >> shift)));
    }
}

fn max_code_f(bits: u32) -> f32 {
    crate::decode::max_code(bits)
}

/// Decodes one image file (DPX) through FFmpeg into `out`.
///
/// # Errors
/// FFmpeg cannot read it (truncated, corrupt, unknown), with the file named.
pub fn decode_still(path: &Path, out: &mut RawFrame) -> Result<(), IngestError> {
    let info = probe(path, false)?;
    let mut frames = FfmpegFrames::open(path, info)?;
    if !frames.next(out)? {
        return Err(IngestError::Invalid {
            path: path.into(),
            message: "FFmpeg decoded no frame".into(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::pix_fmt_depth;

    #[test]
    fn pixel_format_names_give_depth_and_channels() {
        for (f, want) in [
            ("rgb48le", (16, 3, false)),
            ("gbrp16le", (16, 3, false)),
            ("gbrp10le", (10, 3, false)),
            ("gbrp12be", (12, 3, false)),
            ("yuv420p10le", (10, 3, true)),
            ("yuv444p12le", (12, 3, true)),
            ("yuva444p10le", (10, 3, true)),
            ("yuv420p", (8, 3, true)),
            ("yuvj422p", (8, 3, true)),
            ("rgb24", (8, 3, false)),
            ("gray", (8, 1, false)),
            ("gray16le", (16, 1, false)),
            ("gray12le", (12, 1, false)),
            ("bayer_rggb16le", (16, 1, false)),
            ("gbrpf32le", (0, 3, false)),
            ("grayf32le", (0, 1, false)),
        ] {
            assert_eq!(pix_fmt_depth(f), want, "{f}");
        }
    }
}
