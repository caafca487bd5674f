//! Grabs frames from a V4L2 capture device with the project's capture source (`V4l2Source`) and
//! writes them, packed YUYV back to back, to `OUT/frames.yuyv`, with `OUT/index.json` (size,
//! fourcc, bytesperline, and per frame the driver's sequence and timestamp and the source's
//! monotonic index and timestamp). Needs `--features v4l2`.
//!
//! ```text
//! v4l2_grab --device /dev/video0 --out DIR [--width 64 --height 64] [--fps F] [--buffers 4]
//!           [--frames K] [--open-timeout S] [--first-timeout S] [--idle-timeout S]
//!           [--ready-file FILE]
//! ```
//!
//! A v4l2loopback device refuses a reader's format until a writer has set one, so the grab retries
//! opening for `--open-timeout` seconds. It stops after K frames, or when no frame came for
//! `--idle-timeout` seconds after the first (the end of the stream; not an error). Once the first
//! frame is in, it creates `--ready-file` (a writer can wait for it). Prints one JSON line.

#[path = "v4l2_util/mod.rs"]
mod util;

fn main() {
    let a = util::Args::parse(
        "v4l2_grab",
        "--device /dev/videoN --out DIR [--width W --height H] [--fps F] [--buffers N] \
         [--frames K] [--open-timeout S] [--first-timeout S] [--idle-timeout S] [--ready-file FILE]",
        &[],
    );
    if let Err(e) = imp::grab(&a) {
        util::die("v4l2_grab", &e);
    }
}

#[cfg(not(feature = "v4l2"))]
mod imp {
    pub fn grab(_: &super::util::Args) -> Result<(), String> {
        Err("built without V4L2; build with `--features v4l2`".into())
    }
}

#[cfg(feature = "v4l2")]
mod imp {
    use super::util::{self, GrabIndex, GrabbedFrame};
    use relume_pipeline::image::BufferPool;
    use relume_pipeline::source::{V4l2Config, V4l2Source};
    use std::io::Write;
    use std::time::{Duration, Instant};

    pub fn grab(a: &util::Args) -> Result<(), String> {
        let device = a.req("device");
        let out = std::path::PathBuf::from(a.req("out"));
        let mut cfg = V4l2Config::new(a.num("width", 64), a.num("height", 64), a.num("fps", 30.0));
        cfg.buffers = a.num("buffers", 4);
        let want: usize = a.num("frames", usize::MAX);
        let open_limit = Duration::from_secs_f64(a.num("open-timeout", 30.0));
        let first = Duration::from_secs_f64(a.num("first-timeout", 30.0));
        let idle = Duration::from_secs_f64(a.num("idle-timeout", 3.0));
        cfg.timeout = Some(first);
        let t = Instant::now();
        let mut src = loop {
            match V4l2Source::open_with(device, &cfg, BufferPool::new(2)) {
                Ok(s) => break s,
                Err(e) if t.elapsed() < open_limit => {
                    tracing_free_log(&format!("waiting for {device}: {e}"), t);
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(format!("gave up after {open_limit:?}: {e}")),
            }
        };
        let opened_after = t.elapsed().as_secs_f64();
        let layout = src.layout();
        let fb = layout.width * layout.height * 2;
        // Keep the loop light (the guest CPU is emulated): frames stay in memory until the end.
        let mut data: Vec<u8> = Vec::with_capacity(fb * want.min(4096));
        let mut frames = Vec::new();
        let mut buf = Vec::with_capacity(fb);
        let mut stopped = "frames";
        let mut error = None;
        while frames.len() < want {
            match src.next_raw(&mut buf) {
                Ok(m) => {
                    frames.push(GrabbedFrame {
                        sequence: m.sequence,
                        driver_timestamp: m.driver_timestamp,
                        bytesused: m.bytesused,
                        index: m.meta.index,
                        timestamp: m.meta.timestamp,
                        offset: data.len() as u64,
                    });
                    data.extend_from_slice(&buf);
                    if frames.len() == 1 {
                        src.set_timeout(Some(idle));
                        if let Some(f) = a.opt("ready-file") {
                            std::fs::write(f, b"streaming\n").map_err(|e| format!("{f}: {e}"))?;
                        }
                    }
                }
                Err(e) => {
                    let timed_out = e.to_string().contains("within the timeout");
                    if timed_out && !frames.is_empty() {
                        stopped = "idle";
                    } else {
                        stopped = "error";
                        error = Some(e.to_string());
                    }
                    break;
                }
            }
        }
        let st = src.stats();
        let idx = GrabIndex {
            device: device.into(),
            width: layout.width,
            height: layout.height,
            fourcc: "YUYV".into(),
            bytesperline: layout.stride,
            buffers: src.buffers(),
            stopped: stopped.into(),
            frames,
            short_buffers: st.short_buffers,
            error_buffers: st.error_buffers,
            timestamp_regressions: st.timestamp_regressions,
            sequence_gaps: st.sequence_gaps,
        };
        std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
        let mut f = std::fs::File::create(out.join("frames.yuyv")).map_err(|e| e.to_string())?;
        f.write_all(&data).map_err(|e| e.to_string())?;
        std::fs::write(
            out.join("index.json"),
            serde_json::to_vec_pretty(&idx).map_err(|e| e.to_string())?,
        )
        .map_err(|e| e.to_string())?;
        println!(
            "{}",
            serde_json::json!({"grab": {
                "device": device, "frames": idx.frames.len(), "stopped": stopped,
                "width": idx.width, "height": idx.height, "bytesperline": idx.bytesperline,
                "first_sequence": idx.frames.first().map(|f| f.sequence),
                "last_sequence": idx.frames.last().map(|f| f.sequence),
                "sequence_gaps": st.sequence_gaps, "short_buffers": st.short_buffers,
                "opened_after_s": (opened_after * 1e3).round() / 1e3,
                "error": error,
            }})
        );
        if stopped == "error" {
            return Err(error.unwrap_or_default());
        }
        Ok(())
    }

    /// Logs the first wait and then one a second, to stderr.
    fn tracing_free_log(msg: &str, since: Instant) {
        use std::sync::atomic::{AtomicU64, Ordering};
        static LAST: AtomicU64 = AtomicU64::new(u64::MAX);
        let s = since.elapsed().as_secs();
        if LAST.swap(s, Ordering::Relaxed) != s {
            eprintln!("v4l2_grab: {msg}");
        }
    }
}
