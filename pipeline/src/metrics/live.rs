//! Live metrics: once a second while a run goes, a [`LiveSnapshot`] of the last
//! second — per-stage mean time and utilisation, queue depths, input and output fps, latency
//! median/p99 (and p99 in output frames) — logged through `tracing` (target `relume::metrics`)
//! and kept in a [`MetricsHandle`] that a caller (the control server) can read at any time.
//!
//! The reporter is one thread the run starts beside its stages ([`report_every`]); it reads the
//! stages' lock-free counters and the latency samples recorded since its last tick, so it adds no
//! work to the frame path.

use super::{percentile, Metrics, StageMetrics};
use serde::Serialize;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// One stage over the last window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveStage {
    /// Stage name.
    pub name: &'static str,
    /// Items handled in the window.
    pub items: u64,
    /// Mean time per item in the window, ms.
    pub mean_ms: f64,
    /// Busy time / (window × threads).
    pub utilisation: f64,
}

/// One queue now.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveQueue {
    /// Queue name.
    pub name: &'static str,
    /// Depth at the last send.
    pub depth: usize,
    /// Capacity.
    pub capacity: usize,
}

/// The run over the last window (about one second).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveSnapshot {
    /// Seconds since the run started.
    pub elapsed_s: f64,
    /// Length of the window, s.
    pub window_s: f64,
    /// Frames read per second in the window.
    pub input_fps: f64,
    /// Frames written per second in the window.
    pub output_fps: f64,
    /// Per stage.
    pub stages: Vec<LiveStage>,
    /// Per queue.
    pub queues: Vec<LiveQueue>,
    /// Frames written in the window whose latency was measured.
    pub latency_frames: usize,
    /// Median latency in the window, ms (0 with no frame).
    pub latency_median_ms: f64,
    /// p99 latency in the window, ms (nearest rank; 0 with no frame).
    pub latency_p99_ms: f64,
    /// p99 latency in output frame periods at the window's output rate (the live goal is
    /// ≤ 3).
    pub latency_p99_frames: f64,
}

#[derive(Default)]
struct Attached {
    metrics: Option<(Arc<Metrics>, usize)>,
    latest: Option<LiveSnapshot>,
}

/// Where a running pipeline's metrics can be read from outside the run (clone it into
/// `RunConfig::metrics` before the run; every clone sees the same run).
#[derive(Clone, Default)]
pub struct MetricsHandle(Arc<Mutex<Attached>>);

impl std::fmt::Debug for MetricsHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MetricsHandle").finish_non_exhaustive()
    }
}

impl MetricsHandle {
    fn lock(&self) -> std::sync::MutexGuard<'_, Attached> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
    /// Called by the run when it starts.
    pub fn attach(&self, metrics: Arc<Metrics>, workers: usize) {
        let mut a = self.lock();
        a.metrics = Some((metrics, workers));
        a.latest = None;
    }
    /// The whole run so far (`None` before a run attached).
    pub fn summary(&self) -> Option<super::MetricsSummary> {
        let a = self.lock();
        a.metrics.as_ref().map(|(m, w)| m.summary(*w))
    }
    /// The newest once-a-second snapshot (`None` in the first second).
    pub fn latest(&self) -> Option<LiveSnapshot> {
        self.lock().latest.clone()
    }
    fn publish(&self, s: LiveSnapshot) {
        self.lock().latest = Some(s);
    }
}

/// Counter values at the start of a window.
#[derive(Clone, Copy, Default)]
struct Mark {
    at: Option<Instant>,
    items: [u64; 4],
    busy_ns: [u64; 4],
    latency_seen: usize,
}

fn stages(m: &Metrics) -> [&StageMetrics; 4] {
    [&m.source, &m.demux, &m.relight, &m.sink]
}

/// The snapshot of the window since `mark`, and the mark for the next window.
fn window(m: &Metrics, workers: usize, mark: &mut Mark) -> LiveSnapshot {
    let now = Instant::now();
    let since = mark.at.unwrap_or(m.start);
    let dt = now.duration_since(since).as_secs_f64().max(1e-9);
    let mut live_stages = Vec::with_capacity(4);
    for (k, s) in stages(m).into_iter().enumerate() {
        let items = s.items.load(Ordering::Relaxed);
        let busy = s.busy_ns.load(Ordering::Relaxed);
        let (di, db) = (
            items.saturating_sub(mark.items[k]),
            busy.saturating_sub(mark.busy_ns[k]),
        );
        let threads = if k == 2 { workers.max(1) } else { 1 };
        live_stages.push(LiveStage {
            name: s.name,
            items: di,
            mean_ms: if di > 0 {
                db as f64 * 1e-6 / di as f64
            } else {
                0.0
            },
            utilisation: db as f64 * 1e-9 / (dt * threads as f64),
        });
        mark.items[k] = items;
        mark.busy_ns[k] = busy;
    }
    let mut lat: Vec<f64> = {
        let v = m.latency.seconds.lock().unwrap_or_else(|e| e.into_inner());
        let from = mark.latency_seen.min(v.len());
        mark.latency_seen = v.len();
        v[from..].to_vec()
    };
    lat.sort_by(f64::total_cmp);
    let ms = |p| percentile(&lat, p).map_or(0.0, |s| s * 1e3);
    let output_fps = live_stages[3].items as f64 / dt;
    mark.at = Some(now);
    let queues = [&m.frame_queue, &m.work_queue, &m.result_queue, &m.reorder]
        .into_iter()
        .map(|q| LiveQueue {
            name: q.name,
            depth: q.depth.load(Ordering::Relaxed),
            capacity: q.capacity,
        })
        .collect();
    LiveSnapshot {
        elapsed_s: now.duration_since(m.start).as_secs_f64(),
        window_s: dt,
        input_fps: live_stages[0].items as f64 / dt,
        output_fps,
        stages: live_stages,
        queues,
        latency_frames: lat.len(),
        latency_median_ms: ms(50.0),
        latency_p99_ms: ms(99.0),
        latency_p99_frames: ms(99.0) * 1e-3 * output_fps,
    }
}

/// Logs a snapshot of `metrics` every `period` through `tracing` and publishes it in `handle`,
/// until `done` is closed (its sender dropped). Runs on its own thread.
pub fn report_every(
    period: Duration,
    metrics: &Metrics,
    workers: usize,
    handle: &MetricsHandle,
    done: &crossbeam_channel::Receiver<()>,
) {
    let mut mark = Mark::default();
    while let Err(crossbeam_channel::RecvTimeoutError::Timeout) = done.recv_timeout(period) {
        let s = window(metrics, workers, &mut mark);
        let st = |k: usize| s.stages[k].mean_ms;
        tracing::info!(
            target: "relume::metrics",
            t_s = format!("{:.1}", s.elapsed_s),
            in_fps = format!("{:.1}", s.input_fps),
            out_fps = format!("{:.1}", s.output_fps),
            source_ms = format!("{:.1}", st(0)),
            relight_ms = format!("{:.1}", st(2)),
            sink_ms = format!("{:.1}", st(3)),
            frames_q = s.queues[0].depth,
            work_q = s.queues[1].depth,
            results_q = s.queues[2].depth,
            reorder = s.queues[3].depth,
            latency_p99_ms = format!("{:.0}", s.latency_p99_ms),
            latency_p99_frames = format!("{:.2}", s.latency_p99_frames),
            "live"
        );
        handle.publish(s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_counts_only_what_happened_in_it() {
        let m = Metrics::new(4, 4, 4, 6);
        let mut mark = Mark::default();
        for _ in 0..3 {
            m.sink.record(Duration::from_millis(10));
            m.latency.record(Duration::from_millis(40));
        }
        m.work_queue.observe(3);
        let a = window(&m, 2, &mut mark);
        assert_eq!(a.stages[3].items, 3);
        assert!((a.stages[3].mean_ms - 10.0).abs() < 1e-9);
        assert_eq!(a.latency_frames, 3);
        assert!((a.latency_p99_ms - 40.0).abs() < 1e-9);
        assert_eq!(a.queues[1].depth, 3);
        m.sink.record(Duration::from_millis(30));
        m.latency.record(Duration::from_millis(90));
        m.work_queue.observe(1);
        let b = window(&m, 2, &mut mark);
        // Only the one new item and sample: the earlier ones belong to the first window.
        assert_eq!(b.stages[3].items, 1);
        assert!((b.stages[3].mean_ms - 30.0).abs() < 1e-9);
        assert_eq!(b.latency_frames, 1);
        assert!((b.latency_p99_ms - 90.0).abs() < 1e-9);
        assert_eq!(
            b.queues[1].depth, 1,
            "depth is the latest, not the high-water mark"
        );
        assert_eq!(m.summary(2).queue("work").unwrap().high_water, 3);
    }

    #[test]
    fn the_reporter_publishes_and_stops_when_done_closes() {
        let m = Arc::new(Metrics::new(1, 1, 1, 1));
        let h = MetricsHandle::default();
        h.attach(m.clone(), 1);
        let (tx, rx) = crossbeam_channel::bounded::<()>(0);
        let t = {
            let (m, h) = (m.clone(), h.clone());
            std::thread::spawn(move || report_every(Duration::from_millis(5), &m, 1, &h, &rx))
        };
        while h.latest().is_none() {
            std::thread::yield_now();
        }
        drop(tx);
        t.join().unwrap();
        assert!(h.summary().is_some());
    }
}
