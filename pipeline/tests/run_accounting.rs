//! Accounting under stress: live mode (drop-oldest queues), a slow processor, injected faults
//! (drops, hidden drops, duplicates, reorders, stalls) and stops while frames are in flight, over
//! many seeds; and an unlabelled stream that never locks (every frame rejected). After every run
//! `check_accounting` must hold and the printed summary must show the checked numbers. Also the
//! latency metric of a run.

mod common;
use common::*;
use relume_pipeline::sink::CollectSink;
use relume_pipeline::source::FnSource;
use relume_pipeline::{
    run, BasisSet, BoxError, DemuxConfig, DemuxMode, Fault, FaultySource, FrameMeta, GapPolicy,
    Image, Label, PhaseSource, RunConfig, RunMode, RunSummary, Source, StepOutput, StepProcessor,
    StopFlag,
};
use std::sync::Arc;
use std::time::Duration;

/// Sleeps `micros` per step, optionally sets a stop flag at a step.
struct Slow {
    micros: u64,
    stop_at: Option<(u64, StopFlag)>,
}

impl StepProcessor for Slow {
    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
        std::thread::sleep(Duration::from_micros(self.micros));
        if let Some((k, stop)) = &self.stop_at {
            if set.step >= *k {
                stop.stop();
            }
        }
        out.fill(set.step as f32);
        Ok(StepOutput::default())
    }
}

/// A small deterministic generator (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn faults(rng: &mut Rng, count: u64) -> Vec<Fault> {
    (0..rng.below(12))
        .map(|_| {
            let i = rng.below(count);
            match rng.below(5) {
                0 => Fault::Drop(i),
                1 => Fault::DropHidden(i),
                2 => Fault::Duplicate(i),
                3 => Fault::SwapWithNext(i),
                _ => Fault::Stall(i, Duration::from_micros(300)),
            }
        })
        .collect()
}

/// Checks the balance and that Display prints exactly the checked numbers.
fn check(s: &RunSummary, ctx: &str) {
    s.check_accounting()
        .unwrap_or_else(|e| panic!("{ctx}: {e}\n{s}\n{s:#?}"));
    let text = s.to_string();
    assert!(
        text.contains(&format!("frames: {}", s.frame_balance())),
        "{ctx}: {text}"
    );
    assert!(text.contains(&s.step_balance()), "{ctx}: {text}");
    assert_eq!(
        s.input_frames,
        s.used_frames + s.dropped_frames + s.rejected_frames
    );
    assert_eq!(s.output_frames, s.time_steps - s.skipped_steps);
}

/// A source paced at roughly `period_us` per frame.
fn paced(inner: impl Source + 'static, period_us: u64) -> impl Source {
    let info = inner.info();
    let mut inner = inner;
    FnSource::new(info, move || {
        if period_us > 0 {
            std::thread::sleep(Duration::from_micros(period_us));
        }
        inner.next_frame()
    })
}

#[test]
fn live_mode_with_faults_and_a_slow_processor_balances_for_every_seed() {
    live_with_faults(false);
}

/// Regression: `Demuxer::lose_lock` on a gap while *seeking* swapped in an empty window
/// before counting the old one, so those frames landed in no bucket, and phase-locked live runs
/// with gaps did not balance (the reported `210 in = 0 used + 1 dropped + 168 rejected`).
#[test]
fn live_mode_with_faults_and_a_phase_lock_balances_for_every_seed() {
    live_with_faults(true);
}

fn live_with_faults(phase_lock: bool) {
    let (n, t, count) = (3, Some(4), 160);
    // Over all seeds: frames dropped from the live frame queue, steps from the live work queue,
    // and runs stopped part-way (the paths under test).
    let mut seen = [0u64; 3];
    // 48 seeds, then more (up to 192) until every path has been taken: whether a live queue
    // overflows or a stop finds work in flight depends on the machine's load at that instant (a
    // CI run beside a busy build saw 5350 frame drops and not one step drop in 48 seeds; one on
    // an idle machine saw step drops and no frame drop in 192). Every seed's accounting is
    // checked either way.
    for seed in 1..=192u64 {
        if seed > 48 && seen.iter().all(|&k| k > 0) {
            break;
        }
        let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
        let f = faults(&mut rng, count);
        let labelled = !phase_lock;
        let mut cfg = DemuxConfig::new(n, t, 100.0);
        cfg.mode = if rng.below(2) == 0 {
            DemuxMode::Block
        } else {
            DemuxMode::Sliding
        };
        cfg.policy = if rng.below(2) == 0 {
            GapPolicy::SkipStep
        } else {
            GapPolicy::ReuseLast
        };
        cfg.luminance_stride = 2;
        if !labelled {
            cfg.phase = PhaseSource::Tracking {
                min_ratio: 1.2,
                all_on: vec![0],
            };
        }
        let stop = StopFlag::new();
        // A third of the runs stop part-way, with frames and steps in flight.
        let stop_at = (rng.below(3) == 0).then(|| (5 + rng.below(20), stop.clone()));
        let processor = Arc::new(Slow {
            micros: 200 + rng.below(1500),
            stop_at,
        });
        let src = FaultySource::new(source(n, t, count, 1, labelled), f.clone());
        // Past the first 48 seeds, odd seeds pace the source 4× slower (a loaded machine keeps
        // up enough to lock and to queue steps), even seeds do not pace it and queue one frame
        // (an idle machine's demuxer keeps up with a paced source, so only a burst overflows the
        // frame queue: a CI run on an idle machine saw no frame drop in 192 seeds).
        let burst = seed > 48 && seed % 2 == 0;
        let run_cfg = RunConfig {
            mode: RunMode::Live,
            workers: 1 + rng.below(3) as usize,
            queue_capacity: if burst { 1 } else { 1 + rng.below(3) as usize },
            stop,
            ..Default::default()
        };
        let ctx = format!(
            "seed {seed}: {f:?} labelled={labelled} {:?} {:?} workers={} cap={}",
            cfg.mode, cfg.policy, run_cfg.workers, run_cfg.queue_capacity
        );
        let s = run(
            Box::new(paced(
                src,
                if burst {
                    0
                } else if seed > 48 {
                    300 + 4 * rng.below(300)
                } else {
                    rng.below(300)
                },
            )),
            cfg,
            processor,
            Box::new(CollectSink::new(false)),
            run_cfg,
        )
        .unwrap_or_else(|e| panic!("{ctx}: {e}"));
        check(&s, &ctx);
        if s.output_frames > 0 {
            assert_eq!(s.metrics.latency.frames, s.output_frames, "{ctx}");
        }
        seen[0] += s.frame_drops.live_queue;
        seen[1] += s.step_skips.live_dropped;
        // Whether a stop finds frames or steps in flight depends on scheduling at that instant
        // (under CI load a phase-locked run sometimes had none): what must hold is that runs did
        // stop part-way, and balanced when they did.
        seen[2] += s.stopped_early as u64;
    }
    assert!(
        seen.iter().all(|&k| k > 0),
        "every drop path exercised: {seen:?}"
    );
}

/// Unlabelled frames of equal brightness: a tracking lock never finds its frame.
fn never_locking(count: u64) -> impl Source {
    let n = 20;
    let mut i = 0u64;
    FnSource::new(info(n, Some(21), 1000.0, false), move || {
        if i == count {
            return Ok(None);
        }
        let m = FrameMeta {
            index: i,
            timestamp: i as f64 / 1000.0,
            label: Label::Unknown,
        };
        i += 1;
        Ok(Some((m, make_frame(m.index, Label::Condition(0), n, 1.0))))
    })
}

#[test]

fn an_unlabelled_stream_that_never_locks_rejects_everything_and_balances() {
    for seed in 0..40u64 {
        let mut rng = Rng(seed.wrapping_mul(0x2545_f491_4f6c_dd1d) | 1);
        let mut cfg = DemuxConfig::new(20, Some(21), 1000.0);
        cfg.phase = PhaseSource::Tracking {
            min_ratio: 1.2,
            all_on: vec![0],
        };
        cfg.luminance_stride = 1;
        let stop = StopFlag::new();
        let stop_early = rng.below(4) == 0;
        let run_cfg = RunConfig {
            mode: if rng.below(4) == 0 {
                RunMode::Offline
            } else {
                RunMode::Live
            },
            workers: 1 + rng.below(2) as usize,
            queue_capacity: 1 + rng.below(2) as usize,
            stop: stop.clone(),
            ..Default::default()
        };
        let ctx = format!("seed {seed}: stop={stop_early} {:?}", run_cfg.mode);
        let pace = rng.below(50);
        let stopper = stop_early.then(|| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(2));
                stop.stop();
            })
        });
        let s = run(
            Box::new(paced(never_locking(210), pace)),
            cfg,
            Arc::new(Slow {
                micros: 500,
                stop_at: None,
            }),
            Box::new(CollectSink::new(false)),
            run_cfg,
        )
        .unwrap_or_else(|e| panic!("{ctx}: {e}"));
        if let Some(h) = stopper {
            h.join().unwrap();
        }
        check(&s, &ctx);
        assert_eq!(s.used_frames, 0, "{ctx}");
        assert_eq!(s.time_steps, 0, "{ctx}");
        assert_eq!(s.demux.locks, 0, "{ctx}");
        assert_eq!(
            s.rejected_frames + s.frame_drops.live_queue + s.frame_drops.at_stop,
            s.input_frames,
            "{ctx}"
        );
        if !stop_early {
            assert_eq!(s.input_frames, 210, "{ctx}");
        }
    }
}

#[test]
fn latency_is_reported_per_written_frame() {
    let n = 2;
    let s = run(
        Box::new(source(n, None, 40, 0, true)),
        DemuxConfig::new(n, None, 100.0),
        Arc::new(Slow {
            micros: 3000,
            stop_at: None,
        }),
        Box::new(CollectSink::new(false)),
        RunConfig {
            workers: 1,
            ..Default::default()
        },
    )
    .unwrap();
    check(&s, "latency");
    let l = s.metrics.latency;
    assert_eq!(l.frames, 20);
    assert!(l.median_ms >= 3.0, "{l:?}");
    assert!(l.median_ms <= l.p99_ms && l.p99_ms <= l.max_ms, "{l:?}");
    let text = s.to_string();
    assert!(
        text.contains("latency (source to written): median"),
        "{text}"
    );
    let json = serde_json::to_string(&s).unwrap();
    assert!(json.contains("\"p99_ms\""), "{json}");
}
