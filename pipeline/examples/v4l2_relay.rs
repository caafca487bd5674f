//! A pass-through camera: reads frames from a V4L2 capture device with the project's capture
//! source (`V4l2Source` as a [`Source`], i.e. YUYV → linear planar f16) and writes them unchanged
//! to a V4L2 output device with the project's loopback sink (linear → sRGB 8-bit → YUYV). Exercises
//! both conversions through real drivers; what comes out should match what went in to within
//! rounding. Needs `--features v4l2`.
//!
//! ```text
//! v4l2_relay --from /dev/video0 --to /dev/video1 [--width 64 --height 64] [--fps F] [--buffers 4]
//!            [--skip N] [--frames K] [--first-timeout S] [--idle-timeout S]
//!            [--wait-for FILE] [--ready-file FILE]
//! ```
//!
//! Drops the first N frames, stops after K relayed frames or when no frame came for
//! `--idle-timeout` seconds. After the first frame (relayed unless skipped, so it also fixes the
//! output's format) it waits for `--wait-for FILE` (the downstream reader streams), then creates
//! `--ready-file` (the upstream feeder may start). Prints one JSON line.

#[path = "v4l2_util/mod.rs"]
mod util;

fn main() {
    let a = util::Args::parse(
        "v4l2_relay",
        "--from /dev/videoN --to /dev/videoM [--width W --height H] [--fps F] [--buffers N] \
         [--skip N] [--frames K] [--first-timeout S] [--idle-timeout S] [--wait-for FILE] \
         [--ready-file FILE]",
        &[],
    );
    if let Err(e) = imp::relay(&a) {
        util::die("v4l2_relay", &e);
    }
}

#[cfg(not(feature = "v4l2"))]
mod imp {
    pub fn relay(_: &super::util::Args) -> Result<(), String> {
        Err("built without V4L2; build with `--features v4l2`".into())
    }
}

#[cfg(feature = "v4l2")]
mod imp {
    use super::util;
    use relume_pipeline::image::{BufferPool, Image, Layout};
    use relume_pipeline::sink::{open_sink, Display8, OutputFrame};
    use relume_pipeline::source::{Source, V4l2Config, V4l2Source};
    use std::time::Duration;

    pub fn relay(a: &util::Args) -> Result<(), String> {
        let from = a.req("from");
        let to = a.req("to");
        let mut cfg = V4l2Config::new(a.num("width", 64), a.num("height", 64), a.num("fps", 30.0));
        cfg.buffers = a.num("buffers", 4);
        cfg.timeout = Some(Duration::from_secs_f64(a.num("first-timeout", 30.0)));
        let idle = Duration::from_secs_f64(a.num("idle-timeout", 3.0));
        let skip: u64 = a.num("skip", 0);
        let want: u64 = a.num("frames", u64::MAX);
        let mut src =
            V4l2Source::open_with(from, &cfg, BufferPool::new(4)).map_err(|e| e.to_string())?;
        let info = src.info();
        let mut sink = open_sink(&format!("v4l2:{to}"), info.fps, Display8::default(), false)
            .map_err(|e| e.to_string())?;
        let mut img = Image::<f32>::new(info.width, info.height, Layout::Planar);
        let (mut seen, mut relayed) = (0u64, 0u64);
        let mut stopped = "frames";
        let mut error = None;
        while relayed < want {
            match src.next_frame() {
                Ok(Some((meta, frame))) => {
                    seen += 1;
                    if seen > skip {
                        img.copy_from(&frame).map_err(|e| e.to_string())?;
                        sink.write(&OutputFrame {
                            step: relayed,
                            sequence: relayed,
                            timestamp: meta.timestamp,
                            image: &img,
                            attributes: &[],
                        })
                        .map_err(|e| e.to_string())?;
                        relayed += 1;
                    }
                    if seen == 1 {
                        src.set_timeout(Some(idle));
                        // The first frame (a feeder's priming copy) has fixed the output's format:
                        // wait until the reader downstream streams, then tell the feeder.
                        if let Some(f) = a.opt("wait-for") {
                            let t = std::time::Instant::now();
                            while !std::path::Path::new(f).exists() {
                                if t.elapsed() > Duration::from_secs(120) {
                                    return Err(format!("{f} did not appear within 120 s"));
                                }
                                std::thread::sleep(Duration::from_millis(5));
                            }
                        }
                        if let Some(f) = a.opt("ready-file") {
                            std::fs::write(f, b"streaming\n").map_err(|e| format!("{f}: {e}"))?;
                        }
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    if e.to_string().contains("within the timeout") && seen > 0 {
                        stopped = "idle";
                    } else {
                        stopped = "error";
                        error = Some(e.to_string());
                    }
                    break;
                }
            }
        }
        sink.finish().map_err(|e| e.to_string())?;
        let st = src.stats();
        println!(
            "{}",
            serde_json::json!({"relay": {
                "from": from, "to": to, "seen": seen, "relayed": relayed, "stopped": stopped,
                "sequence_gaps": st.sequence_gaps, "short_buffers": st.short_buffers,
                "error": error,
            }})
        );
        if stopped == "error" {
            return Err(error.unwrap_or_default());
        }
        Ok(())
    }
}
