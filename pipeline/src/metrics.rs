//! Run metrics: per-stage busy time and item counts, queue-depth high-water marks, rates.
//!
//! Stages update lock-free counters while the run goes; [`Metrics::summary`] turns them into a
//! [`MetricsSummary`] (serde `Serialize`, and `Display` as a table).

use serde::Serialize;
use std::fmt;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Counters of one stage.
#[derive(Debug)]
pub struct StageMetrics {
    name: &'static str,
    items: AtomicU64,
    busy_ns: AtomicU64,
}

impl StageMetrics {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            items: AtomicU64::new(0),
            busy_ns: AtomicU64::new(0),
        }
    }
    /// Adds one item that took `d`.
    pub fn record(&self, d: Duration) {
        self.items.fetch_add(1, Ordering::Relaxed);
        self.busy_ns
            .fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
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
}

impl QueueMetrics {
    fn new(name: &'static str, capacity: usize) -> Self {
        Self {
            name,
            capacity,
            high_water: AtomicUsize::new(0),
        }
    }
    /// Records a depth seen.
    pub fn observe(&self, depth: usize) {
        self.high_water.fetch_max(depth, Ordering::Relaxed);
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
        Ok(())
    }
}
