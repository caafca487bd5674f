//! Runtime tests: back-pressure without loss offline, bounded queues, drop-oldest in live mode,
//! sink and processor failures, stop flag, step order with out-of-order workers, resume, and the
//! accounting equations after every injected fault.

mod common;
use common::*;
use relume_pipeline::sink::{CollectSink, ExrSequenceSink};
use relume_pipeline::source::FnSource;
use relume_pipeline::{
    run, BasisSet, BoxError, DemuxConfig, DemuxMode, Fault, FaultySource, FrameMeta, GapPolicy,
    Image, Label, OutputFrame, PhaseSource, RunConfig, RunError, RunMode, RunSummary, Sink,
    SinkError, Source, StepOutput, StepProcessor, StopFlag,
};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Writes the step number everywhere, condition 0's marker into pixel (0,0); optional delay.
struct TestProcessor {
    delay: fn(u64) -> Duration,
    fail_at: Option<u64>,
}

impl StepProcessor for TestProcessor {
    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
        std::thread::sleep((self.delay)(set.step));
        if self.fail_at == Some(set.step) {
            return Err("synthetic relight failure".into());
        }
        out.fill(set.step as f32);
        Ok(StepOutput {
            attributes: vec![(
                "relume.indices".into(),
                relume_pipeline::AttrValue::FloatVec(
                    set.indices.iter().map(|&i| i as f32).collect(),
                ),
            )],
        })
    }
}

fn processor(delay: fn(u64) -> Duration) -> Arc<dyn StepProcessor> {
    Arc::new(TestProcessor {
        delay,
        fail_at: None,
    })
}

fn no_delay(_: u64) -> Duration {
    Duration::ZERO
}

struct SlowSink<S> {
    inner: S,
    delay: Duration,
    fail_at: Option<u64>,
    stop_after: Option<(u64, StopFlag)>,
}

impl<S: Sink> Sink for SlowSink<S> {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        std::thread::sleep(self.delay);
        if self.fail_at == Some(f.step) {
            return Err(SinkError::Other {
                step: f.step,
                message: "disk full (synthetic)".into(),
            });
        }
        if let Some((n, stop)) = &self.stop_after {
            if f.sequence + 1 >= *n {
                stop.stop();
            }
        }
        self.inner.write(f)
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        self.inner.finish()
    }
    fn completed_steps(&self) -> std::collections::BTreeSet<u64> {
        self.inner.completed_steps()
    }
}

fn slow<S: Sink>(inner: S, ms: u64) -> SlowSink<S> {
    SlowSink {
        inner,
        delay: Duration::from_millis(ms),
        fail_at: None,
        stop_after: None,
    }
}

fn steps_of(c: &CollectSink) -> Vec<u64> {
    c.frames.lock().unwrap().iter().map(|f| f.step).collect()
}

fn ok(s: &RunSummary) {
    s.check_accounting()
        .unwrap_or_else(|e| panic!("{e}\n{s:#?}"));
}

#[test]
fn offline_slow_sink_loses_nothing_and_queues_stay_bounded() {
    let (n, t) = (3, Some(4));
    let collect = CollectSink::new(false);
    let cfg = RunConfig {
        workers: 2,
        queue_capacity: 3,
        ..Default::default()
    };
    let s = run(
        Box::new(source(n, t, 120, 0, true)),
        DemuxConfig::new(n, t, 100.0),
        processor(no_delay),
        Box::new(slow(collect.clone(), 3)),
        cfg,
    )
    .unwrap();
    ok(&s);
    assert_eq!(s.time_steps, 30);
    assert_eq!(s.output_frames, 30);
    assert_eq!(s.dropped_frames, 0);
    assert_eq!(s.rejected_frames, 0);
    assert_eq!(s.used_frames, 120);
    assert_eq!(steps_of(&collect), (0..30).collect::<Vec<_>>());
    for q in &s.metrics.queues {
        assert!(
            q.high_water <= q.capacity,
            "queue {} high water {} > {}",
            q.name,
            q.high_water,
            q.capacity
        );
    }
    assert!(
        s.metrics.queue("frames").unwrap().high_water >= 2,
        "the slow sink backs up the source"
    );
    // Output buffers are recycled: allocations bounded by the in-flight window, not by steps.
    assert!(
        s.output_pool.allocations <= 3 + 2 + 2,
        "{:?}",
        s.output_pool
    );
    assert!(s.output_pool.reuses >= 20, "{:?}", s.output_pool);
    println!("{s}");
}

#[test]
fn output_is_in_step_order_when_workers_finish_out_of_order() {
    let n = 2;
    let collect = CollectSink::new(true);
    fn uneven(step: u64) -> Duration {
        Duration::from_millis([12, 1, 6, 0][step as usize % 4])
    }
    let s = run(
        Box::new(source(n, None, 80, 0, true)),
        DemuxConfig::new(n, None, 100.0),
        processor(uneven),
        Box::new(collect.clone()),
        RunConfig {
            workers: 4,
            queue_capacity: 4,
            ..Default::default()
        },
    )
    .unwrap();
    ok(&s);
    let frames = collect.frames.lock().unwrap();
    assert_eq!(frames.len(), 40);
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.step, k as u64);
        assert_eq!(f.sequence, k as u64);
        assert_eq!(
            f.image.as_ref().unwrap().data()[0],
            k as f32,
            "image belongs to its step"
        );
    }
    assert!(
        s.metrics.queue("reorder").unwrap().high_water >= 2,
        "workers did finish out of order"
    );
    assert!(s.metrics.queue("reorder").unwrap().high_water <= 8);
}

#[test]
fn failing_sink_stops_with_error_naming_the_step_and_earlier_frames_exist() {
    let dir = tempfile::tempdir().unwrap();
    let exr = ExrSequenceSink::new(dir.path(), "relit", 25.0).unwrap();
    let sink = SlowSink {
        inner: exr,
        delay: Duration::ZERO,
        fail_at: Some(5),
        stop_after: None,
    };
    let e = run(
        Box::new(source(2, None, 400, 0, true)),
        DemuxConfig::new(2, None, 100.0),
        processor(no_delay),
        Box::new(sink),
        RunConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, RunError::Sink { step: 5, .. }), "{e}");
    assert!(e.to_string().contains("step 5"), "{e}");
    for k in 0..5 {
        assert!(
            dir.path().join(format!("relit.{k:06}.exr")).exists(),
            "step {k} written"
        );
    }
    assert!(!dir.path().join("relit.000005.exr").exists());
    let s = e.summary().unwrap();
    ok(s);
    assert!(s.stopped_early);
    assert_eq!(s.output_frames, 5);
    assert!(
        s.input_frames < 400,
        "the source stopped early ({} frames read)",
        s.input_frames
    );
    // No temporary files left behind.
    assert!(std::fs::read_dir(dir.path()).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));
}

#[test]
fn processor_failure_stops_with_error_naming_the_step() {
    let collect = CollectSink::new(false);
    let e = run(
        Box::new(source(2, None, 100, 0, true)),
        DemuxConfig::new(2, None, 100.0),
        Arc::new(TestProcessor {
            delay: no_delay,
            fail_at: Some(7),
        }),
        Box::new(collect.clone()),
        RunConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, RunError::Process { step: 7, .. }), "{e}");
    ok(e.summary().unwrap());
    assert_eq!(steps_of(&collect), (0..7).collect::<Vec<_>>());
}

#[test]
fn stop_flag_mid_run_ends_cleanly() {
    let n = 3;
    let stop = StopFlag::new();
    // An endless source.
    let mut i = 0u64;
    let src = FnSource::new(info(n, None, 100.0, true), move || {
        let label = Label::Condition((i % n as u64) as u32);
        let m = FrameMeta {
            index: i,
            timestamp: i as f64 / 100.0,
            label,
        };
        i += 1;
        Ok(Some((m, make_frame(m.index, label, n, 1.0))))
    });
    let collect = CollectSink::new(false);
    let sink = SlowSink {
        inner: collect.clone(),
        delay: Duration::from_millis(1),
        fail_at: None,
        stop_after: Some((10, stop.clone())),
    };
    let s = run(
        Box::new(src),
        DemuxConfig::new(n, None, 100.0),
        processor(no_delay),
        Box::new(sink),
        RunConfig {
            stop: stop.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    ok(&s);
    assert!(s.stopped_early);
    let steps = steps_of(&collect);
    assert!(
        steps.len() >= 10 && steps.len() < 40,
        "{} frames",
        steps.len()
    );
    assert_eq!(
        steps,
        (0..steps.len() as u64).collect::<Vec<_>>(),
        "no holes"
    );
}

#[test]
fn live_mode_drops_oldest_work_and_keeps_accounting() {
    let n = 2;
    let collect = CollectSink::new(false);
    // A camera-like source at ~1000 frames/s (500 steps/s) into a sink that takes 5 ms a frame.
    let mut inner = source(n, None, 400, 0, true);
    let paced = FnSource::new(info(n, None, 1000.0, true), move || {
        std::thread::sleep(Duration::from_millis(1));
        inner.next_frame()
    });
    let s = run(
        Box::new(paced),
        DemuxConfig::new(n, None, 100.0),
        processor(no_delay),
        Box::new(slow(collect.clone(), 5)),
        RunConfig {
            mode: RunMode::Live,
            workers: 1,
            queue_capacity: 2,
            ..Default::default()
        },
    )
    .unwrap();
    ok(&s);
    assert!(s.dropped_frames > 0, "{s:#?}");
    assert!(
        s.frame_drops.live_work + s.frame_drops.live_queue > 0,
        "oldest work dropped: {s:#?}"
    );
    let steps = steps_of(&collect);
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "still in step order");
    assert!((steps.len() as u64) < 200);
    for q in &s.metrics.queues {
        assert!(
            q.high_water <= q.capacity,
            "{}: {} > {}",
            q.name,
            q.high_water,
            q.capacity
        );
    }
}

#[test]
fn accounting_holds_after_each_injected_fault() {
    let (n, t) = (3, Some(4));
    let faults = [
        vec![],
        vec![Fault::Drop(10)],
        vec![Fault::DropHidden(21)],
        vec![Fault::Duplicate(7), Fault::Duplicate(8)],
        vec![Fault::SwapWithNext(13)],
        vec![Fault::SwapWithNext(16)],
        vec![Fault::Stall(30, Duration::from_millis(20))],
        (40..55).map(Fault::Drop).collect(),
    ];
    for f in faults {
        for labelled in [true, false] {
            for mode in [DemuxMode::Block, DemuxMode::Sliding] {
                for policy in [GapPolicy::SkipStep, GapPolicy::ReuseLast] {
                    let mut cfg = DemuxConfig::new(n, t, 100.0);
                    cfg.mode = mode;
                    cfg.policy = policy;
                    cfg.luminance_stride = 2;
                    if !labelled {
                        cfg.phase = PhaseSource::Tracking {
                            min_ratio: 1.2,
                            all_on: vec![0],
                        };
                    }
                    let src = FaultySource::new(source(n, t, 120, 1, labelled), f.clone());
                    let s = run(
                        Box::new(src),
                        cfg,
                        processor(no_delay),
                        Box::new(CollectSink::new(false)),
                        RunConfig::default(),
                    )
                    .unwrap();
                    let ctx = format!("{f:?} labelled={labelled} {mode:?} {policy:?}");
                    s.check_accounting()
                        .unwrap_or_else(|e| panic!("{ctx}: {e}"));
                    assert!(s.output_frames > 0, "{ctx}");
                    let dup = f
                        .iter()
                        .filter(|x| matches!(x, Fault::Duplicate(_)))
                        .count() as u64;
                    assert!(s.demux.duplicates == dup, "{ctx}: {:?}", s.demux);
                    if f.is_empty() {
                        assert_eq!(s.dropped_frames, 0, "{ctx}");
                    }
                }
            }
        }
    }
}

#[test]
fn exr_sink_resume_skips_steps_already_written() {
    let dir = tempfile::tempdir().unwrap();
    let sink = SlowSink {
        inner: ExrSequenceSink::new(dir.path(), "relit", 25.0).unwrap(),
        delay: Duration::ZERO,
        fail_at: Some(4),
        stop_after: None,
    };
    let mk = || Box::new(source(2, None, 20, 0, true));
    run(
        mk(),
        DemuxConfig::new(2, None, 100.0),
        processor(no_delay),
        Box::new(sink),
        RunConfig::default(),
    )
    .unwrap_err();
    let processed = Arc::new(AtomicUsize::new(0));
    struct Counting(Arc<AtomicUsize>);
    impl StepProcessor for Counting {
        fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
            self.0.fetch_add(1, Ordering::SeqCst);
            out.fill(set.step as f32);
            Ok(StepOutput::default())
        }
    }
    let sink = ExrSequenceSink::new(dir.path(), "relit", 25.0)
        .unwrap()
        .resume(true);
    let s = run(
        mk(),
        DemuxConfig::new(2, None, 100.0),
        Arc::new(Counting(processed.clone())),
        Box::new(sink),
        RunConfig::default(),
    )
    .unwrap();
    ok(&s);
    assert_eq!(s.step_skips.resumed, 4);
    assert_eq!(s.output_frames, 6);
    assert_eq!(
        processed.load(Ordering::SeqCst),
        6,
        "resumed steps are not relit"
    );
    for k in 0..10 {
        assert!(dir.path().join(format!("relit.{k:06}.exr")).exists());
    }
}

fn write_recording(dir: &std::path::Path, n: usize, t: Option<u32>, count: u64) {
    use relume_pipeline::{RecordingMeta, RecordingWriter};
    let mut w = RecordingWriter::create(
        dir,
        RecordingMeta {
            width: W as u32,
            height: H as u32,
            fps: 100.0,
            conditions: (0..n).map(|c| format!("c{c}")).collect(),
            tracking_period: t,
            write_exr: true,
            write_fast: true,
        },
    )
    .unwrap();
    for (m, f) in stream(n, t, count, 0, 100.0, true) {
        w.push(&m, &f).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn replay_through_a_run_recycles_frame_buffers_in_both_forms() {
    use relume_pipeline::{BufferPool, Recording, ReplayForm, ReplaySource, Source};
    let (n, t) = (3, Some(4));
    let dir = tempfile::tempdir().unwrap();
    write_recording(dir.path(), n, t, 120);
    let rec = Arc::new(Recording::open(dir.path()).unwrap());
    let mut outputs = Vec::new();
    for form in [ReplayForm::Fast, ReplayForm::Exr] {
        let pool = BufferPool::new(64);
        let src = ReplaySource::new(rec.clone(), form, pool.clone());
        let demux = DemuxConfig::for_source(&src.info()).unwrap();
        let collect = CollectSink::new(false);
        let cfg = RunConfig {
            workers: 2,
            queue_capacity: 3,
            ..Default::default()
        };
        let s = run(
            Box::new(src),
            demux,
            processor(no_delay),
            Box::new(slow(collect.clone(), 1)),
            cfg,
        )
        .unwrap();
        ok(&s);
        assert_eq!(s.output_frames, 30);
        let p = pool.stats();
        // Alive at most: frame queue + frame being read + the demuxer's open and previous cycle +
        // every in-flight step's N frames.
        let bound = (3 + 1) + 2 * n as u64 + n as u64 * (3 + 2);
        assert!(p.allocations <= bound, "{form:?}: {p:?} (bound {bound})");
        assert_eq!(p.outstanding, 0, "every frame buffer returned");
        outputs.push(
            collect
                .frames
                .lock()
                .unwrap()
                .iter()
                .map(|f| f.attributes.clone())
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(
        outputs[0], outputs[1],
        "EXR and fast replay give the same steps"
    );
}

#[test]
fn realtime_replay_is_paced_by_timestamps() {
    use relume_pipeline::{BufferPool, Recording, ReplayForm, ReplaySource, Source};
    let dir = tempfile::tempdir().unwrap();
    write_recording(dir.path(), 2, None, 11);
    let rec = Arc::new(Recording::open(dir.path()).unwrap());
    let mut src = ReplaySource::new(rec, ReplayForm::Fast, BufferPool::new(2)).realtime(true);
    let t = std::time::Instant::now();
    while src.next_frame().unwrap().is_some() {}
    assert!(
        t.elapsed() >= Duration::from_millis(95),
        "11 frames at 100 fps span 0.1 s: {:?}",
        t.elapsed()
    );
}

#[test]
fn mismatched_source_and_demux_are_config_errors() {
    let e = run(
        Box::new(source(3, None, 10, 0, true)),
        DemuxConfig::new(4, None, 100.0),
        processor(no_delay),
        Box::new(CollectSink::new(false)),
        RunConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("3 conditions"), "{e}");
    let e = run(
        Box::new(source(3, None, 10, 0, false)),
        DemuxConfig::new(3, None, 100.0),
        processor(no_delay),
        Box::new(CollectSink::new(false)),
        RunConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("unlabelled"), "{e}");
    let e = run(
        Box::new(source(3, None, 10, 0, true)),
        DemuxConfig::new(3, None, 100.0),
        processor(no_delay),
        Box::new(CollectSink::new(false)),
        RunConfig {
            workers: 0,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("`workers` = 0, allowed 1..=256"),
        "{e}"
    );
}

/// Regression (live latency at 1080p): when every step in flight is past the work
/// queue (here: waiting on a slow sink), a live dispatcher drops the *new* step instead of
/// waiting for a token. Waiting stopped it draining the frame queue for a whole sink write, so
/// the camera's next frames overflowed it and broke the cycles after that too.
///
/// The bound: the sink takes 10 frame periods a write and the frame queue holds 1, so a
/// dispatcher that waits for the sink loses at least 9 of every 10 frames that arrive while it
/// waits (about half the stream here, once two steps are in the sink stage). One that never waits
/// loses a frame only if its thread is not scheduled for a whole frame period (10 ms); the test
/// allows a tenth of the frames for that.
#[test]
fn live_dispatch_drops_the_new_step_instead_of_blocking_frame_intake() {
    let n = 2;
    let collect = CollectSink::new(false);
    let mut inner = source(n, None, 80, 0, true);
    let paced = FnSource::new(info(n, None, 100.0, true), move || {
        std::thread::sleep(Duration::from_millis(10));
        inner.next_frame()
    });
    let s = run(
        Box::new(paced),
        DemuxConfig::new(n, None, 100.0),
        processor(no_delay),
        Box::new(slow(collect.clone(), 100)),
        RunConfig {
            mode: RunMode::Live,
            workers: 1,
            queue_capacity: 1,
            ..Default::default()
        },
    )
    .unwrap();
    ok(&s);
    assert!(s.step_skips.live_dropped > 0, "new steps dropped: {s:#?}");
    assert!(
        s.frame_drops.live_queue * 10 <= s.input_frames,
        "frame intake blocked: {} of {} frames lost at the frame queue\n{s:#?}",
        s.frame_drops.live_queue,
        s.input_frames
    );
    let steps = steps_of(&collect);
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "still in step order");
}
