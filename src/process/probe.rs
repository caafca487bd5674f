//! `relume probe`: what a capture holds, read before a long run. It opens the run's source as
//! `relume process` would (the same `[source]`, `[camera]` and schedule), reads every frame once
//! and runs the demuxer on them, without relighting: the frames, size, pixel format and rate,
//! the timestamp gaps, the saturated pixels per frame, the brightness trace, and where the phase
//! lock puts each condition.

use super::config::RunFile;
use super::plan::wire;
use super::Overrides;
use anyhow::Result;
use relume_pipeline::demux::{DemuxEvent, Demuxer, PhaseSource};
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// Everything `relume probe` reports (its `--json` form).
#[derive(Debug, Serialize)]
pub struct ProbeReport {
    /// The source as the run file names it.
    pub source: String,
    /// The first frame's file format or codec, pixel type and channels (studio captures).
    pub format: Option<String>,
    /// Frame size.
    pub width: usize,
    pub height: usize,
    /// The capture's frame rate (the run file's, else the container's or the manifest's).
    pub fps: f64,
    /// Frames read.
    pub frames: u64,
    /// First and last capture index.
    pub first_index: u64,
    pub last_index: u64,
    /// Time from the first frame to the last, seconds.
    pub duration_s: f64,
    /// Index gaps: `(index before the gap, frames missing)`.
    pub gaps: Vec<(u64, u64)>,
    /// Frames whose timestamp disagrees with their index by more than half a frame.
    pub timestamp_anomalies: u64,
    /// Frames that could not be decoded: `(index, file, why)`.
    pub undecodable: Vec<(u64, String, String)>,
    /// Frames with saturated pixels and their total.
    pub saturated_frames: u64,
    pub saturated_pixels: u64,
    /// The schedule: condition names, tracking period, the phase source (`labels`, `tracking`,
    /// `signature`).
    pub conditions: Vec<String>,
    pub tracking_period: Option<u32>,
    pub phase: String,
    /// What the demuxer made of the frames.
    pub lock: ProbeLock,
    /// One entry per frame read.
    pub trace: Vec<ProbeFrame>,
}

/// The demuxer's verdict.
#[derive(Debug, Serialize)]
pub struct ProbeLock {
    /// Times the phase lock was acquired and lost; frames rejected while seeking.
    pub locks: u64,
    pub lock_losses: u64,
    pub unlocked: u64,
    /// Index of the first frame placed in a basis set.
    pub first_placed: Option<u64>,
    /// Basis sets formed (time steps a run would relight) and steps skipped.
    pub steps: u64,
    pub skipped_steps: u64,
}

/// One frame of the trace.
#[derive(Debug, Serialize)]
pub struct ProbeFrame {
    pub index: u64,
    /// Timestamp, seconds.
    pub t: f64,
    /// Mean luminance (BT.709 weights, every pixel).
    pub luma: f32,
    /// Saturated pixels.
    pub saturated: u64,
    /// Where the demuxer put it: a condition's name, `tracking`, or `-` (in no set: before the
    /// lock, in a skipped step, rejected).
    pub label: String,
}

/// Probes the source of `run` (read from `path`).
///
/// # Errors
/// The run file's source cannot be opened, or a frame cannot be read.
pub fn probe(run: RunFile, path: &Path) -> Result<ProbeReport> {
    let src = &run.source;
    let source_name = match (&src.recording, &src.sequence, &src.video, &src.device) {
        (Some(r), ..) => format!("recording {}", r.display()),
        (_, Some(s), ..) => format!("sequence {s}"),
        (_, _, Some(v), _) => format!("video {}", v.display()),
        (.., Some(d)) => format!("device {d}"),
        _ => match &src.genicam {
            Some(g) => format!("GenICam camera {g}"),
            None => "the run file's source".into(),
        },
    };
    let (w, mut source) = wire(run, path, &Overrides::default(), None)?;
    let cfg = w.demux.clone();
    let names: Vec<String> = w.cb.set.conditions.iter().map(|c| c.name.clone()).collect();
    let info = source.info();
    let mut demux = Demuxer::new(cfg.clone())?;
    let mut events = Vec::new();
    let mut trace = Vec::new();
    let mut gaps = Vec::new();
    let mut last: Option<u64> = None;
    let mut placed: HashMap<u64, String> = HashMap::new();
    let mut steps = (0u64, 0u64);
    let mut collect = |events: &mut Vec<DemuxEvent>| {
        for e in events.drain(..) {
            match e {
                DemuxEvent::Step(set) => {
                    steps.0 += 1;
                    for (c, &i) in set.indices.iter().enumerate() {
                        placed.insert(i, names[c].clone());
                    }
                    for t in &set.tracking_frames {
                        placed.insert(t.index, "tracking".into());
                    }
                }
                DemuxEvent::Skipped { .. } => steps.1 += 1,
            }
        }
    };
    while let Some((meta, frame)) = source.next_frame()? {
        if let Some(l) = last {
            if meta.index > l + 1 {
                gaps.push((l, meta.index - l - 1));
            }
        }
        last = Some(meta.index);
        trace.push(ProbeFrame {
            index: meta.index,
            t: meta.timestamp,
            luma: frame.mean_luminance(1),
            saturated: 0,
            label: String::new(),
        });
        demux.push(meta, Arc::new(frame), &mut events);
        collect(&mut events);
    }
    demux.finish(&mut events);
    collect(&mut events);
    let ingest = w.ingest.as_ref().map(|h| {
        h.lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    });
    let saturation: HashMap<u64, u64> = ingest
        .as_ref()
        .map(|s| s.saturation.iter().copied().collect())
        .unwrap_or_default();
    label_trace(&mut trace, &placed, &saturation);
    let st = *demux.stats();
    let (first, last_index) = (
        trace.first().map_or(0, |f| f.index),
        trace.last().map_or(0, |f| f.index),
    );
    Ok(ProbeReport {
        source: source_name,
        format: ingest.as_ref().map(|s| s.format.clone()),
        width: info.width,
        height: info.height,
        fps: info.fps,
        frames: trace.len() as u64,
        first_index: first,
        last_index,
        duration_s: trace.last().map_or(0.0, |l| l.t - trace[0].t),
        gaps,
        timestamp_anomalies: st.timestamp_anomalies,
        undecodable: ingest
            .as_ref()
            .map(|s| {
                s.failed
                    .iter()
                    .map(|(i, p, why)| (*i, p.display().to_string(), why.clone()))
                    .collect()
            })
            .unwrap_or_default(),
        saturated_frames: ingest.as_ref().map_or(0, |s| s.saturated_frames),
        saturated_pixels: ingest.as_ref().map_or(0, |s| s.saturated_pixels),
        conditions: names,
        tracking_period: cfg.tracking_period,
        phase: match cfg.phase {
            PhaseSource::Labels => "labels",
            PhaseSource::Tracking { .. } => "tracking",
            PhaseSource::Signature { .. } => "signature",
        }
        .into(),
        lock: ProbeLock {
            locks: st.locks,
            lock_losses: st.lock_losses,
            unlocked: st.unlocked,
            first_placed: placed.keys().min().copied(),
            steps: steps.0,
            skipped_steps: steps.1,
        },
        trace,
    })
}

/// Fills in each frame's saturated pixels and its place: a condition's name where a basis set
/// used it, `tracking` where the demuxer took it as a tracking frame, else `-`.
fn label_trace(
    trace: &mut [ProbeFrame],
    placed: &HashMap<u64, String>,
    saturation: &HashMap<u64, u64>,
) {
    for f in trace {
        f.saturated = saturation.get(&f.index).copied().unwrap_or(0);
        f.label = placed.get(&f.index).cloned().unwrap_or_else(|| "-".into());
    }
}

impl ProbeReport {
    /// The human-readable report: a summary, then the trace (one line per frame).
    #[must_use]
    pub fn text(&self) -> String {
        use std::fmt::Write as _;
        let mut o = String::new();
        let _ = writeln!(o, "source:      {}", self.source);
        if let Some(f) = &self.format {
            let _ = writeln!(o, "format:      {f}");
        }
        let _ = writeln!(
            o,
            "frames:      {} (indices {}..{}), {}x{}, {} fps, {:.4} s",
            self.frames,
            self.first_index,
            self.last_index,
            self.width,
            self.height,
            self.fps,
            self.duration_s
        );
        let gaps: u64 = self.gaps.iter().map(|g| g.1).sum();
        let _ = writeln!(
            o,
            "gaps:        {} ({gaps} frames missing){}; {} timestamp anomalies",
            self.gaps.len(),
            self.gaps
                .iter()
                .take(8)
                .map(|(a, n)| format!(" after {a}: {n}"))
                .collect::<String>(),
            self.timestamp_anomalies
        );
        for (i, p, why) in self.undecodable.iter().take(8) {
            let _ = writeln!(o, "undecodable: frame {i} ({p}): {why}");
        }
        let _ = writeln!(
            o,
            "saturation:  {} frames, {} pixels",
            self.saturated_frames, self.saturated_pixels
        );
        let _ = writeln!(
            o,
            "schedule:    {} conditions, tracking every {}, phase from {}",
            self.conditions.len(),
            self.tracking_period
                .map_or_else(|| "- (none)".into(), |t| format!("{t} frames")),
            self.phase
        );
        let l = &self.lock;
        let _ = writeln!(
            o,
            "lock:        {} locks, {} losses, {} frames rejected unlocked; first placed frame {}; {} steps, {} skipped",
            l.locks,
            l.lock_losses,
            l.unlocked,
            l.first_placed.map_or_else(|| "none".into(), |i| i.to_string()),
            l.steps,
            l.skipped_steps
        );
        let _ = writeln!(
            o,
            "{:>8} {:>10} {:>10} {:>6}  label",
            "index", "t (s)", "luma", "sat"
        );
        for f in &self.trace {
            let _ = writeln!(
                o,
                "{:>8} {:>10.5} {:>10.5} {:>6}  {}",
                f.index, f.t, f.luma, f.saturated, f.label
            );
        }
        o
    }
}
