//! Demuxer tests: block and sliding steps, injected faults detected and counted, the two gap
//! policies, phase lock from tracking frames and from a brightness signature, re-lock after drops,
//! and never a basis set that mixes frames of different cycles or wrong conditions.

mod common;
use common::*;
use relume_pipeline::demux::{DemuxConfigError, SkipReason};
use relume_pipeline::{
    BasisSet, DemuxConfig, DemuxEvent, DemuxMode, DemuxStats, Demuxer, Fault, FaultySource,
    GapPolicy, PhaseSource, Source,
};
use std::sync::Arc;

fn run_demux(cfg: DemuxConfig, mut src: impl Source) -> (Vec<DemuxEvent>, DemuxStats) {
    let mut d = Demuxer::new(cfg).unwrap();
    let mut out = Vec::new();
    while let Some((m, f)) = src.next_frame().unwrap() {
        d.push(m, Arc::new(f), &mut out);
    }
    d.finish(&mut out);
    let s = *d.stats();
    assert_eq!(s.unaccounted(), 0, "every frame in one bucket: {s:?}");
    assert_eq!(
        s.steps,
        s.steps_emitted + s.skipped_incomplete + s.skipped_stale
    );
    (out, s)
}

fn steps(ev: &[DemuxEvent]) -> Vec<&BasisSet> {
    ev.iter()
        .filter_map(|e| match e {
            DemuxEvent::Step(s) => Some(s),
            _ => None,
        })
        .collect()
}

/// Every frame shows its condition; fresh frames of a block step come from one cycle; reused
/// frames from an earlier one; sliding steps span at most one cycle unless reused.
fn assert_sound(sets: &[&BasisSet], n: usize, window: u64, block: bool) {
    for s in sets {
        assert_eq!(s.frames.len(), n);
        for (c, f) in s.frames.iter().enumerate() {
            // (The marker's index is the source's: hidden drops renumber later frames.)
            let (code, _) = marker(f);
            assert_eq!(
                code, c as i32,
                "step {}: slot {c} holds condition {code}",
                s.step
            );
        }
        let keys: Vec<i64> = (0..n)
            .filter(|&c| !s.reused[c])
            .map(|c| s.indices[c] as i64 - c as i64)
            .collect();
        if block {
            assert!(
                keys.windows(2).all(|k| k[0] == k[1]),
                "step {} mixes cycles: {:?}",
                s.step,
                s.indices
            );
            for c in (0..n).filter(|&c| s.reused[c]) {
                assert!(
                    (s.indices[c] as i64 - c as i64) < keys[0],
                    "reused frame not older"
                );
            }
        } else {
            let newest = *s.indices.iter().max().unwrap();
            for c in (0..n).filter(|&c| !s.reused[c]) {
                assert!(
                    newest - s.indices[c] < window,
                    "step {} spans more than a cycle",
                    s.step
                );
            }
        }
    }
    let mut last = None;
    for s in sets {
        assert!(last < Some(s.step), "steps in order");
        last = Some(s.step);
    }
}

#[test]
fn block_mode_makes_one_step_per_cycle() {
    let (n, t) = (3, Some(4));
    let (ev, s) = run_demux(DemuxConfig::new(n, t, 100.0), source(n, t, 40, 0, true));
    let sets = steps(&ev);
    assert_eq!(sets.len(), 10);
    assert_eq!(s.tracking, 10);
    assert_eq!(s.fresh_emitted, 30);
    assert_sound(&sets, n, 4, true);
    // Step 0 uses frames 1..=3: its timestamp is the centre, 0.02 s.
    assert_eq!(sets[0].indices, vec![1, 2, 3]);
    assert!((sets[0].timestamp - 0.02).abs() < 1e-12);
    assert!(sets.iter().all(|s| s.tracking.is_some() && s.fresh == 3));
}

#[test]
fn sliding_mode_makes_one_step_per_new_frame() {
    let n = 4;
    let mut cfg = DemuxConfig::new(n, None, 100.0);
    cfg.mode = DemuxMode::Sliding;
    let (ev, s) = run_demux(cfg, source(n, None, 30, 0, true));
    let sets = steps(&ev);
    assert_eq!(
        sets.len(),
        27,
        "first step once all 4 conditions are seen, then one per frame"
    );
    assert_eq!(sets[0].fresh, 4);
    assert!(sets[1..].iter().all(|s| s.fresh == 1));
    assert_eq!(sets[5].indices, vec![8, 5, 6, 7]);
    assert_eq!(s.fresh_emitted, 30);
    assert_sound(&sets, n, 4, false);
}

#[test]
fn injected_drop_duplicate_reorder_are_detected_and_counted_skipstep() {
    let n = 4;
    let faults = vec![
        Fault::Drop(9),
        Fault::Duplicate(13),
        Fault::SwapWithNext(17),
    ];
    let src = FaultySource::new(source(n, None, 40, 0, true), faults);
    let (ev, s) = run_demux(DemuxConfig::new(n, None, 100.0), src);
    assert_eq!(s.duplicates, 1);
    assert_eq!(s.gaps, 2, "9 dropped, and 18 came before 17");
    assert_eq!(s.missing_frames, 1, "17 turned up");
    assert_eq!(s.reordered, 1, "17 after 18, same cycle: accepted");
    assert_eq!(s.late, 0);
    assert_eq!(s.skipped_incomplete, 1, "cycle 8..11 lost frame 9");
    assert_eq!(s.fresh_skipped, 3);
    let sets = steps(&ev);
    assert_eq!(sets.len(), 9);
    assert!(sets.iter().all(|s| !s.indices.contains(&8)));
    assert!(ev.iter().any(|e| matches!(
        e,
        DemuxEvent::Skipped {
            step: 2,
            reason: SkipReason::Incomplete,
            fresh: 3
        }
    )));
    assert_sound(&sets, n, 4, true);
}

#[test]
fn reorder_across_cycles_is_rejected_late_not_mixed() {
    let n = 4;
    // 11 is the last of cycle 8..11, 12 the first of the next: 12 closes cycle 8..11 first.
    let src = FaultySource::new(source(n, None, 24, 0, true), vec![Fault::SwapWithNext(11)]);
    let (ev, s) = run_demux(DemuxConfig::new(n, None, 100.0), src);
    assert_eq!(s.late, 1);
    assert_eq!(s.skipped_incomplete, 1);
    assert_sound(&steps(&ev), n, 4, true);
}

#[test]
fn reuse_last_fills_missing_condition_from_previous_cycle() {
    let n = 4;
    let mut cfg = DemuxConfig::new(n, None, 100.0);
    cfg.policy = GapPolicy::ReuseLast;
    // Frame 9 (cycle 8..11, condition 1) dropped; frames 16..=27 (three cycles) dropped.
    let mut faults = vec![Fault::Drop(9)];
    faults.extend((16..28).map(Fault::Drop));
    faults.push(Fault::Drop(29));
    let src = FaultySource::new(source(n, None, 40, 0, true), faults);
    let (ev, s) = run_demux(cfg, src);
    let sets = steps(&ev);
    let s2 = sets
        .iter()
        .find(|s| s.indices[0] == 8)
        .expect("cycle 8..11 emitted");
    assert_eq!(s2.reused, vec![false, true, false, false]);
    assert_eq!(
        s2.indices,
        vec![8, 5, 10, 11],
        "condition 1 from the cycle before"
    );
    // Cycle 28..31 lost 29; the previous condition-1 frame is 13, four cycles back: stale.
    assert_eq!(s.skipped_stale, 1);
    assert_eq!(s.reused, 1);
    assert_eq!(s.skipped_incomplete, 0);
    assert_sound(&sets, n, 4, true);

    let mut cfg = DemuxConfig::new(n, None, 100.0);
    cfg.policy = GapPolicy::SkipStep;
    let src = FaultySource::new(source(n, None, 40, 0, true), vec![Fault::Drop(9)]);
    let (ev, s) = run_demux(cfg, src);
    assert_eq!(s.reused, 0);
    assert!(steps(&ev).iter().all(|s| s.reused.iter().all(|r| !r)));
    assert_eq!(s.skipped_incomplete, 1);
}

#[test]
fn sliding_policies_skip_or_reuse_and_never_span_two_cycles() {
    let n = 4;
    for policy in [GapPolicy::SkipStep, GapPolicy::ReuseLast] {
        let mut cfg = DemuxConfig::new(n, None, 100.0);
        cfg.mode = DemuxMode::Sliding;
        cfg.policy = policy;
        let src = FaultySource::new(source(n, None, 30, 0, true), vec![Fault::Drop(10)]);
        let (ev, s) = run_demux(cfg, src);
        let sets = steps(&ev);
        assert_sound(&sets, n, 4, false);
        match policy {
            // Frames 11, 12, 13 would need frame 10's condition: 3 steps skipped.
            GapPolicy::SkipStep => assert_eq!(s.skipped_incomplete, 3, "{s:?}"),
            GapPolicy::ReuseLast => {
                assert_eq!(s.skipped_incomplete + s.skipped_stale, 0);
                assert_eq!(s.reused, 3);
                assert!(sets
                    .iter()
                    .filter(|s| s.reused[2])
                    .all(|s| s.indices[2] == 6));
            }
        }
    }
}

fn tracking_cfg(n: usize, t: u32, mode: DemuxMode) -> DemuxConfig {
    let mut cfg = DemuxConfig::new(n, Some(t), 100.0);
    cfg.phase = PhaseSource::Tracking {
        min_ratio: 1.2,
        all_on: vec![0],
    };
    cfg.mode = mode;
    cfg.luminance_stride = 2; // skips the marker pixel
    cfg
}

#[test]
fn phase_lock_from_tracking_frames() {
    let (n, t) = (5, 6);
    for mode in [DemuxMode::Block, DemuxMode::Sliding] {
        // Unlabelled, starting mid-cycle.
        let (ev, s) = run_demux(tracking_cfg(n, t, mode), source(n, Some(t), 120, 3, false));
        assert_eq!(s.locks, 1);
        assert_eq!(s.lock_losses, 0);
        let sets = steps(&ev);
        assert_sound(&sets, n, 6, mode == DemuxMode::Block);
        if mode == DemuxMode::Block {
            // Lost before the lock is confirmed: the 3 frames before the first tracking frame.
            assert_eq!(s.unlocked, 3);
            assert_eq!(sets.len(), 19);
        }
    }
}

#[test]
fn relock_after_hidden_and_visible_drops_tracking() {
    let (n, t) = (5, 6);
    let faults = vec![Fault::DropHidden(40), Fault::Drop(90)];
    let src = FaultySource::new(source(n, Some(t), 200, 0, false), faults);
    let (ev, s) = run_demux(tracking_cfg(n, t, DemuxMode::Block), src);
    assert_eq!(s.locks, 3, "{s:?}");
    assert_eq!(s.lock_losses, 2);
    assert!(s.unlocked > 0);
    let sets = steps(&ev);
    assert_sound(&sets, n, 6, true);
    assert!(sets.len() >= 25, "{} steps", sets.len());
}

#[test]
fn a_gap_keeps_the_lock_where_indices_are_grid_positions() {
    let (n, t) = (5, 6);
    // A lost frame while the lock is sought (8), a lost tracking frame (90) and a lost
    // condition frame (100), all visible as index gaps.
    let run = |positions: bool| {
        let src = FaultySource::new(
            source(n, Some(t), 200, 0, false),
            vec![Fault::Drop(8), Fault::Drop(90), Fault::Drop(100)],
        );
        let mut cfg = tracking_cfg(n, t, DemuxMode::Block);
        cfg.indices_are_positions = positions;
        run_demux(cfg, src)
    };
    let (ev, s) = run(true);
    // Locked on the first window despite its gap: no frame rejected unlocked.
    assert_eq!((s.locks, s.lock_losses, s.unlocked), (1, 0, 0), "{s:?}");
    let kept = steps(&ev);
    assert_sound(&kept, n, 6, true);
    // 200 frames from a tracking frame: cycles 0..33 (one every 6 frames); only the cycles that
    // lost a condition frame (frames 6..11 and 96..101) are incomplete. The cycle whose tracking
    // frame was lost (90..95) is still whole.
    let firsts: Vec<u64> = kept.iter().map(|set| set.indices[0]).collect();
    assert_eq!(kept.len(), 33 - 2, "{firsts:?}");
    assert!(
        firsts.contains(&91),
        "the cycle after the lost tracking frame: {firsts:?}"
    );
    assert!(!firsts.contains(&7) && !firsts.contains(&97), "{firsts:?}");
    let (ev, s) = run(false);
    assert!(s.lock_losses >= 1, "{s:?}");
    let relocked = steps(&ev);
    assert_sound(&relocked, n, 6, true);
    assert!(
        kept.len() > relocked.len(),
        "keeping the lock relights more: {} against {} steps",
        kept.len(),
        relocked.len()
    );
}

#[test]
fn phase_lock_from_brightness_signature_and_relock() {
    let n = 6;
    let sig: Vec<f32> = (0..n)
        .map(|c| slot_brightness(relume_pipeline::Label::Condition(c as u32), n))
        .collect();
    let mut cfg = DemuxConfig::new(n, None, 100.0);
    cfg.phase = PhaseSource::Signature {
        brightness: sig,
        min_correlation: 0.9,
    };
    cfg.luminance_stride = 2; // skips the marker pixel
                              // Exposure twice the signature's scale: correlation does not care.
    let frames: Vec<_> = stream(n, None, 150, 2, 100.0, false)
        .into_iter()
        .map(|(m, _)| {
            let label = relume_pipeline::recording::schedule_label(m.index + 2, n, None);
            (m, make_frame(m.index, label, n, 2.0))
        })
        .collect();
    let src = relume_pipeline::source::from_iter(info(n, None, 100.0, false), frames);
    let src = FaultySource::new(src, vec![Fault::DropHidden(70)]);
    let (ev, s) = run_demux(cfg, src);
    assert_eq!(s.locks, 2, "{s:?}");
    assert_eq!(s.lock_losses, 1);
    let sets = steps(&ev);
    assert_sound(&sets, n, 6, true);
    assert!(sets.len() >= 18, "{} steps", sets.len());
}

#[test]
fn config_errors_name_field_and_range() {
    let mut cfg = DemuxConfig::new(4, Some(6), 100.0);
    let e = cfg.validate().unwrap_err();
    assert!(matches!(
        e,
        DemuxConfigError::TrackingPeriod {
            value: 6,
            conditions: 4
        }
    ));
    assert!(e.to_string().contains("tracking_period"), "{e}");
    cfg.tracking_period = None;
    cfg.phase = PhaseSource::Tracking {
        min_ratio: 1.5,
        all_on: vec![],
    };
    assert_eq!(
        cfg.validate(),
        Err(DemuxConfigError::TrackingLockWithoutPeriod)
    );
    cfg.phase = PhaseSource::Signature {
        brightness: vec![1.0; 3],
        min_correlation: 0.9,
    };
    assert!(matches!(
        cfg.validate(),
        Err(DemuxConfigError::SignatureLength {
            found: 3,
            expected: 4
        })
    ));
    assert!(DemuxConfig::new(0, None, 100.0).validate().is_err());
    assert!(DemuxConfig::new(3, None, 0.0)
        .validate()
        .unwrap_err()
        .to_string()
        .contains("fps"));
}

/// every frame ends in exactly one bucket, whatever faults follow each other, for both
/// locks and both assembly modes (a hidden drop followed by a reorder during the re-lock lost
/// two periods of frames from the counts).
#[test]
fn accounting_holds_for_every_pair_of_faults() {
    let (n, t) = (5u32, 6u32);
    let kinds = |i: u64| {
        vec![
            Fault::Drop(i),
            Fault::DropHidden(i),
            Fault::Duplicate(i),
            Fault::SwapWithNext(i),
        ]
    };
    for mode in [DemuxMode::Block, DemuxMode::Sliding] {
        for a in kinds(20) {
            for gap in 1..20u64 {
                for b in kinds(20 + gap) {
                    let faults = vec![a.clone(), b.clone()];
                    let src = FaultySource::new(
                        source(n as usize, Some(t), 90, 0, false),
                        faults.clone(),
                    );
                    let mut d = Demuxer::new(tracking_cfg(n as usize, t, mode)).unwrap();
                    let mut out = Vec::new();
                    let mut src = src;
                    while let Some((m, f)) = src.next_frame().unwrap() {
                        d.push(m, Arc::new(f), &mut out);
                    }
                    d.finish(&mut out);
                    let s = *d.stats();
                    assert_eq!(s.unaccounted(), 0, "{mode:?} {faults:?}: {s:?}");
                }
            }
        }
    }
}

/// an all-on slot that is a condition (an SH budget's `Y_00`) locks without tracking
/// frames; a schedule whose all-on slots repeat under a shift (every slot all-on, as a `uniform`
/// set) is refused, since no lock could tell its phase.
#[test]
fn all_on_condition_locks_and_ambiguous_schedules_are_refused() {
    let n = 5;
    let mut cfg = DemuxConfig::new(n, None, 100.0);
    cfg.luminance_stride = 2;
    cfg.phase = PhaseSource::Tracking {
        min_ratio: 1.2,
        all_on: vec![0, 1, 2, 3, 4],
    };
    assert!(matches!(
        cfg.validate(),
        Err(DemuxConfigError::AmbiguousSchedule { shift: 1, .. })
    ));
    let mut six = DemuxConfig::new(6, None, 100.0);
    six.phase = PhaseSource::Tracking {
        min_ratio: 1.2,
        all_on: vec![0, 3],
    };
    assert!(matches!(
        six.validate(),
        Err(DemuxConfigError::AmbiguousSchedule { shift: 3, .. })
    ));
    cfg.phase = PhaseSource::Tracking {
        min_ratio: 1.2,
        all_on: vec![7],
    };
    assert!(matches!(
        cfg.validate(),
        Err(DemuxConfigError::AllOnSlot { slot: 7, period: 5 })
    ));
}
