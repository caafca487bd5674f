//! Plays a recorded capture into a V4L2 output device (a v4l2loopback device) as a camera would
//! deliver it: the recording's frames, in order, paced at its frame rate, through the project's
//! loopback sink (`open_sink("v4l2:DEVICE", …)`, YUYV).
//!
//! ```text
//! v4l2_feed --recording DIR --device /dev/video0 [--frames K] [--fps F]
//!           [--prime N --wait-for FILE [--wait-timeout S]] [--reference OUT.yuyv]
//! v4l2_feed --recording DIR --encode-only [--reference OUT.yuyv] [--decoded-recording OUTDIR]
//!           [--frames K]
//! ```
//!
//! `--prime N` writes the first frame N times first (that fixes the device's format, so a reader
//! can open it), then waits until `--wait-for FILE` exists (the reader made it once it streams)
//! before the K frames; the driver numbers the writes, so frame k has sequence N + k.
//! `--reference` writes the YUYV bytes the sink encodes for the K frames, back to back: with
//! `--encode-only` no device is needed (the host makes the expected bytes for the guest test).
//! `--decoded-recording` writes a recording (fast form) of those bytes as the capture source
//! decodes them (`yuyv_to_linear`): what a live run reading the device gets, for the offline run
//! to compare the live run with.
//! Prints one JSON line with what was written.

#[path = "v4l2_util/mod.rs"]
mod util;

use relume_pipeline::image::{BufferPool, Image, Layout};
use relume_pipeline::recording::{Recording, RecordingMeta, RecordingWriter, ReplayForm};
use relume_pipeline::sink::{open_sink, Display8, Encode8, OutputFrame};
#[cfg(feature = "v4l2")]
use relume_pipeline::source::{yuyv_to_linear, YuyvLayout};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// Without the feature there is no capture decoder to model; `--decoded-recording` then fails.
#[cfg(not(feature = "v4l2"))]
#[derive(Clone, Copy)]
struct YuyvLayout;
#[cfg(not(feature = "v4l2"))]
impl YuyvLayout {
    fn packed(_: usize, _: usize) -> Result<Self, String> {
        Ok(Self)
    }
}
#[cfg(not(feature = "v4l2"))]
fn yuyv_to_linear(_: &[u8], _: YuyvLayout, _: &mut Image<half::f16>) -> Result<(), String> {
    Err("--decoded-recording needs --features v4l2".into())
}

const USAGE: &str =
    "--recording DIR (--device /dev/videoN | --encode-only) [--frames K] [--fps F] \
                     [--prime N --wait-for FILE [--wait-timeout S]] [--reference OUT.yuyv] \
                     [--decoded-recording OUTDIR]";

fn main() {
    let a = util::Args::parse("v4l2_feed", USAGE, &["encode-only"]);
    if let Err(e) = feed(&a) {
        util::die("v4l2_feed", &e);
    }
}

fn feed(a: &util::Args) -> Result<(), String> {
    let dir = a.req("recording");
    let rec = Recording::open(dir).map_err(|e| e.to_string())?;
    let m = rec.manifest().clone();
    let k = a.num("frames", rec.len()).min(rec.len());
    let fps: f64 = a.num("fps", m.fps);
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(format!("--fps {fps}: must be positive"));
    }
    let prime: usize = a.num("prime", 0);
    let encode_only = a.flag("encode-only");
    let display = Display8::default();
    let enc = Encode8::new(display);
    let pool = BufferPool::new(4);
    let (w, h) = (m.width as usize, m.height as usize);
    let mut img = Image::<f32>::new(w, h, Layout::Planar);
    let load = |i: usize, img: &mut Image<f32>| -> Result<(), String> {
        let (_, f) = rec
            .read_frame(i, ReplayForm::Auto, &pool)
            .map_err(|e| e.to_string())?;
        img.copy_from(&f).map_err(|e| e.to_string())
    };
    let mut reference = match a.opt("reference") {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| format!("{p}: {e}"))?,
        )),
        None => None,
    };
    // The frames as a camera source decodes what the sink sent: the input of a live run.
    let mut decoded = match a.opt("decoded-recording") {
        Some(d) => Some(
            RecordingWriter::create(
                d,
                RecordingMeta {
                    width: m.width,
                    height: m.height,
                    fps: m.fps,
                    conditions: m.conditions.iter().map(|c| c.name.clone()).collect(),
                    tracking_period: m.tracking_period,
                    write_exr: false,
                    write_fast: true,
                },
            )
            .map_err(|e| format!("{d}: {e}"))?,
        ),
        None => None,
    };
    let yuyv_layout = YuyvLayout::packed(w, h)?;
    let mut dec = Image::<half::f16>::new(w, h, Layout::Planar);
    let (mut rgb, mut yuyv) = (Vec::new(), Vec::new());
    let mut sink = if encode_only {
        None
    } else {
        let dev = a.req("device");
        Some(open_sink(&format!("v4l2:{dev}"), fps, display, false).map_err(|e| e.to_string())?)
    };
    let mut written = 0u64;
    let mut write = |sink: &mut Option<Box<dyn relume_pipeline::Sink>>,
                     img: &Image<f32>,
                     step: u64,
                     t: f64|
     -> Result<(), String> {
        if let Some(s) = sink {
            s.write(&OutputFrame {
                step,
                sequence: written,
                timestamp: t,
                image: img,
                attributes: &[],
            })
            .map_err(|e| e.to_string())?;
            written += 1;
        }
        Ok(())
    };
    let t_start = Instant::now();
    if prime > 0 && sink.is_some() {
        load(0, &mut img)?;
        for _ in 0..prime {
            write(&mut sink, &img, 0, 0.0)?;
        }
    }
    if let Some(f) = a.opt("wait-for").filter(|_| sink.is_some()) {
        let limit = Duration::from_secs_f64(a.num("wait-timeout", 60.0));
        let t = Instant::now();
        while !Path::new(f).exists() {
            if t.elapsed() > limit {
                return Err(format!(
                    "{f} did not appear within {limit:?} (is the reader running?)"
                ));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // Each frame is due one period after the previous one was due; a late frame moves the
    // schedule rather than being caught up with a burst (a camera never delivers a burst, and a
    // loopback reader more than two frames behind skips to the newest).
    let period = Duration::from_secs_f64(1.0 / fps);
    let mut due = Instant::now();
    let mut late_max = 0.0f64;
    let mut late_frames = 0u64;
    for i in 0..k {
        load(i, &mut img)?;
        if reference.is_some() || decoded.is_some() {
            util::encode_like_sink(&enc, &img, &mut rgb, &mut yuyv);
        }
        if let Some(r) = reference.as_mut() {
            r.write_all(&yuyv).map_err(|e| e.to_string())?;
        }
        if let Some(d) = decoded.as_mut() {
            yuyv_to_linear(&yuyv, yuyv_layout, &mut dec).map_err(|e| e.to_string())?;
            let meta = rec.frame_meta(i).ok_or("frame meta")?;
            d.push(&meta, &dec).map_err(|e| e.to_string())?;
        }
        if sink.is_some() {
            let now = Instant::now();
            match due.checked_duration_since(now) {
                Some(wait) => std::thread::sleep(wait),
                None => {
                    let late = (now - due).as_secs_f64();
                    if late > 1e-3 {
                        late_frames += 1;
                    }
                    late_max = late_max.max(late);
                    due = now;
                }
            }
            due += period;
            write(&mut sink, &img, i as u64, i as f64 / fps)?;
        }
    }
    if let Some(s) = sink.as_mut() {
        s.finish().map_err(|e| e.to_string())?;
    }
    if let Some(mut r) = reference {
        r.flush().map_err(|e| e.to_string())?;
    }
    if let Some(d) = decoded {
        d.finish().map_err(|e| e.to_string())?;
    }
    println!(
        "{}",
        serde_json::json!({
            "feed": {
                "device": a.opt("device"),
                "recording": dir,
                "width": w, "height": h,
                "frames": k, "prime": if encode_only { 0 } else { prime },
                "fps": fps,
                "written": written,
                "late_frames": late_frames,
                "late_max_ms": (late_max * 1e3 * 10.0).round() / 10.0,
                "seconds": (t_start.elapsed().as_secs_f64() * 1e3).round() / 1e3,
            }
        })
    );
    Ok(())
}
