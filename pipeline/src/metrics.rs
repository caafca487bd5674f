//! Run metrics: per-stage busy time and item counts, queue-depth high-water marks, rates, and
//! the end-to-end latency of written frames (median, p99, max).
//!
//! Stages update lock-free counters while the run goes (the latency samples sit behind a mutex
//! the sink stage takes once per written frame); [`Metrics::summary`] turns them into a
//! [`MetricsSummary`] (serde `Serialize`, and `Display` as a table). While a run goes, `live`
//! logs a [`LiveSnapshot`] of the last second and keeps it in a [`MetricsHandle`].

mod live;
pub use live::{report_every, LiveQueue, LiveSnapshot, LiveStage, MetricsHandle};

use serde::Serialize;
use std::fmt;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Counters of one stage.
#[derive(Debug)]
pub struct StageMetrics {
    name: &'static str,
    items: AtomicU64,
    busy_ns: AtomicU64,
    max_ns: AtomicU64,
}

impl StageMetrics {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            items: AtomicU64::new(0),
            busy_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }
    /// Adds one item that took `d`.
    pub fn record(&self, d: Duration) {
        self.items.fetch_add(1, Ordering::Relaxed);
        self.busy_ns
            .fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
        self.max_ns
            .fetch_max(d.as_nanos() as u64, Ordering::Relaxed);
    }
    /// Times `f` as one item.
    pub fn time<R>(&self, f: impl FnOnce() -> R) -> R {
        let t = Instant::now();
        let r = f();
        self.record(t.elapsed());
        r
    }
}

/// The depth high-water mark of one bounded queue.
#[derive(Debug)]
pub struct QueueMetrics {
    name: &'static str,
    capacity: usize,
    high_water: AtomicUsize,
    /// The depth last seen (live metrics).
    depth: AtomicUsize,
}

impl QueueMetrics {
    fn new(name: &'static str, capacity: usize) -> Self {
        Self {
            name,
            capacity,
            high_water: AtomicUsize::new(0),
            depth: AtomicUsize::new(0),
        }
    }
    /// Records a depth seen.
    pub fn observe(&self, depth: usize) {
        self.high_water.fetch_max(depth, Ordering::Relaxed);
        self.depth.store(depth, Ordering::Relaxed);
    }
}

/// End-to-end latency samples: per written frame, from the first frame of its step entering the
/// run (the source returned it) to the sink finishing the write.
#[derive(Debug, Default)]
pub struct LatencyMetrics {
    seconds: Mutex<Vec<f64>>,
}

impl LatencyMetrics {
    /// Adds one frame's latency.
    pub fn record(&self, d: Duration) {
        self.seconds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(d.as_secs_f64());
    }

    /// Median, p99 and max of the samples so far.
    pub fn summary(&self) -> LatencySummary {
        let mut v = self
            .seconds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        LatencySummary::from_seconds(&mut v)
    }
}

/// The `p`-th percentile (0 < p <= 100) of sorted samples by the nearest-rank method: the
/// smallest sample with at least `p`% of the samples at or below it. `None` for no samples.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() || !(p > 0.0 && p <= 100.0) {
        return None;
    }
    let rank = (p / 100.0 * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// Latency of written frames, milliseconds (all zero when nothing was written).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Frames measured.
    pub frames: u64,
    /// Median (nearest rank: the lower middle sample).
    pub median_ms: f64,
    /// 99th percentile (nearest rank).
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

impl LatencySummary {
    /// From samples in seconds (sorted in place).
    pub fn from_seconds(samples: &mut [f64]) -> Self {
        samples.sort_by(f64::total_cmp);
        let ms = |p| percentile(samples, p).map_or(0.0, |s| s * 1e3);
        Self {
            frames: samples.len() as u64,
            median_ms: ms(50.0),
            p99_ms: ms(99.0),
            max_ms: ms(100.0),
        }
    }
}

/// All counters of a run, shared by its threads.
#[derive(Debug)]
pub struct Metrics {
    start: Instant,
    /// Reading frames from the source.
    pub source: StageMetrics,
    /// Demultiplexing.
    pub demux: StageMetrics,
    /// Relighting, summed over workers.
    pub relight: StageMetrics,
    /// Writing to the sink.
    pub sink: StageMetrics,
    /// source → demux queue.
    pub frame_queue: QueueMetrics,
    /// demux → workers queue.
    pub work_queue: QueueMetrics,
    /// workers → reorder queue.
    pub result_queue: QueueMetrics,
    /// Relit images waiting in the reorder buffer (bounded by the dispatch window).
    pub reorder: QueueMetrics,
    /// Source-to-sink latency of written frames.
    pub latency: LatencyMetrics,
}

impl Metrics {
    /// Fresh counters; the clock starts now.
    pub fn new(frame_cap: usize, work_cap: usize, result_cap: usize, reorder_bound: usize) -> Self {
        Self {
            start: Instant::now(),
            source: StageMetrics::new("source"),
            demux: StageMetrics::new("demux"),
            relight: StageMetrics::new("relight"),
            sink: StageMetrics::new("sink"),
            frame_queue: QueueMetrics::new("frames", frame_cap),
            work_queue: QueueMetrics::new("work", work_cap),
            result_queue: QueueMetrics::new("results", result_cap),
            reorder: QueueMetrics::new("reorder", reorder_bound),
            latency: LatencyMetrics::default(),
        }
    }

    /// A snapshot.
    pub fn summary(&self, workers: usize) -> MetricsSummary {
        let wall = self.start.elapsed().as_secs_f64();
        let stage = |s: &StageMetrics, parallel: usize| {
            let items = s.items.load(Ordering::Relaxed);
            let busy = s.busy_ns.load(Ordering::Relaxed) as f64 * 1e-9;
            StageSummary {
                name: s.name,
                items,
                busy_seconds: busy,
                mean_ms: if items > 0 {
                    busy * 1e3 / items as f64
                } else {
                    0.0
                },
                utilisation: if wall > 0.0 {
                    busy / (wall * parallel as f64)
                } else {
                    0.0
                },
                max_ms: s.max_ns.load(Ordering::Relaxed) as f64 * 1e-6,
            }
        };
        let queue = |q: &QueueMetrics| QueueSummary {
            name: q.name,
            capacity: q.capacity,
            high_water: q.high_water.load(Ordering::Relaxed),
        };
        let sink_items = self.sink.items.load(Ordering::Relaxed);
        let src_items = self.source.items.load(Ordering::Relaxed);
        MetricsSummary {
            wall_seconds: wall,
            input_fps: if wall > 0.0 {
                src_items as f64 / wall
            } else {
                0.0
            },
            output_fps: if wall > 0.0 {
                sink_items as f64 / wall
            } else {
                0.0
            },
            stages: vec![
                stage(&self.source, 1),
                stage(&self.demux, 1),
                stage(&self.relight, workers.max(1)),
                stage(&self.sink, 1),
            ],
            queues: vec![
                queue(&self.frame_queue),
                queue(&self.work_queue),
                queue(&self.result_queue),
                queue(&self.reorder),
            ],
            latency: self.latency.summary(),
        }
    }
}

/// One stage in a [`MetricsSummary`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageSummary {
    /// Stage name.
    pub name: &'static str,
    /// Items handled.
    pub items: u64,
    /// Time spent working.
    pub busy_seconds: f64,
    /// Mean time per item, ms.
    pub mean_ms: f64,
    /// Busy time / (wall time × threads).
    pub utilisation: f64,
    /// Longest time of one item, ms.
    pub max_ms: f64,
}

/// One queue in a [`MetricsSummary`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QueueSummary {
    /// Queue name.
    pub name: &'static str,
    /// Capacity (bound).
    pub capacity: usize,
    /// Deepest seen.
    pub high_water: usize,
}

/// Metrics of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricsSummary {
    /// Wall-clock duration.
    pub wall_seconds: f64,
    /// Frames read per second.
    pub input_fps: f64,
    /// Frames written per second.
    pub output_fps: f64,
    /// Per stage.
    pub stages: Vec<StageSummary>,
    /// Per queue.
    pub queues: Vec<QueueSummary>,
    /// Source-to-sink latency of written frames.
    pub latency: LatencySummary,
}

impl MetricsSummary {
    /// The queue called `name`.
    pub fn queue(&self, name: &str) -> Option<&QueueSummary> {
        self.queues.iter().find(|q| q.name == name)
    }
    /// The stage called `name`.
    pub fn stage(&self, name: &str) -> Option<&StageSummary> {
        self.stages.iter().find(|s| s.name == name)
    }
}

impl fmt::Display for MetricsSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "wall {:.3} s, input {:.1} frames/s, output {:.1} frames/s",
            self.wall_seconds, self.input_fps, self.output_fps
        )?;
        writeln!(
            f,
            "{:<10} {:>10} {:>10} {:>10} {:>6}",
            "stage", "items", "busy s", "mean ms", "util"
        )?;
        for s in &self.stages {
            writeln!(
                f,
                "{:<10} {:>10} {:>10.3} {:>10.3} {:>5.0}%",
                s.name,
                s.items,
                s.busy_seconds,
                s.mean_ms,
                s.utilisation * 100.0
            )?;
        }
        writeln!(f, "{:<10} {:>10} {:>10}", "queue", "capacity", "high")?;
        for q in &self.queues {
            writeln!(f, "{:<10} {:>10} {:>10}", q.name, q.capacity, q.high_water)?;
        }
        writeln!(f, "{}", self.latency)
    }
}

impl fmt::Display for LatencySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.frames == 0 {
            return write!(f, "latency (source to written): no frames written");
        }
        write!(
            f,
            "latency (source to written): median {:.3} ms, p99 {:.3} ms, max {:.3} ms over {} frames",
            self.median_ms, self.p99_ms, self.max_ms, self.frames
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), Some(50.0));
        assert_eq!(percentile(&v, 99.0), Some(99.0));
        assert_eq!(percentile(&v, 100.0), Some(100.0));
        assert_eq!(percentile(&v, 0.5), Some(1.0));
        let odd = [1.0, 2.0, 3.0];
        assert_eq!(percentile(&odd, 50.0), Some(2.0));
        assert_eq!(percentile(&odd, 99.0), Some(3.0));
        let even = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&even, 50.0), Some(2.0), "lower middle");
        assert_eq!(percentile(&[7.0], 99.0), Some(7.0));
    }

    #[test]
    fn percentile_of_nothing_or_out_of_range_is_none() {
        assert_eq!(percentile(&[], 50.0), None);
        assert_eq!(percentile(&[1.0], 0.0), None);
        assert_eq!(percentile(&[1.0], 101.0), None);
        assert_eq!(percentile(&[1.0], f64::NAN), None);
    }

    #[test]
    fn latency_summary_sorts_and_reports_milliseconds() {
        // 200 samples: 1..=199 ms shuffled, plus one 1 s outlier.
        let mut v: Vec<f64> = (1..200)
            .map(|k| ((k * 37) % 199 + 1) as f64 * 1e-3)
            .collect();
        v.push(1.0);
        let s = LatencySummary::from_seconds(&mut v);
        assert_eq!(s.frames, 200);
        assert!((s.median_ms - 100.0).abs() < 1e-9, "{s:?}");
        assert!((s.p99_ms - 198.0).abs() < 1e-9, "{s:?}");
        assert!((s.max_ms - 1000.0).abs() < 1e-9, "{s:?}");
        assert_eq!(
            LatencySummary::from_seconds(&mut []),
            LatencySummary::default()
        );
    }

    #[test]
    fn latency_recorder_and_display() {
        let m = Metrics::new(1, 1, 1, 1);
        assert!(m.summary(1).latency.to_string().contains("no frames"));
        for ms in [3, 1, 2] {
            m.latency.record(Duration::from_millis(ms));
        }
        let s = m.summary(1);
        assert_eq!(s.latency.frames, 3);
        assert!((s.latency.median_ms - 2.0).abs() < 1e-6);
        let text = s.to_string();
        assert!(
            text.contains("median 2.000 ms, p99 3.000 ms, max 3.000 ms over 3 frames"),
            "{text}"
        );
    }
}
