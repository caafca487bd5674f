//! Shared helpers for the integration tests: synthetic light-stage streams whose pixels say
//! which condition and which frame they are, so tests can check every basis set.
#![allow(dead_code)]

use half::f16;
use relume_pipeline::recording::schedule_label;
use relume_pipeline::source::{from_iter, SourceInfo};
use relume_pipeline::{Frame, FrameMeta, Image, Label, Layout, Source};

pub const W: usize = 4;
pub const H: usize = 2;

/// Mean luminance of a slot: tracking 1.0, condition c `0.1 + 0.6 * ((c * 7) % n) / n`.
pub fn slot_brightness(label: Label, n: usize) -> f32 {
    match label {
        Label::Tracking => 1.0,
        Label::Condition(c) => 0.1 + 0.6 * (((c as usize * 7) % n) as f32 / n as f32),
        Label::Unknown => 0.0,
    }
}

/// A frame whose luminance is `slot_brightness * gain`, with the condition in pixel (0,0)'s G
/// channel marker and the index (mod 2048) in B, grey elsewhere.
pub fn make_frame(index: u64, label: Label, n: usize, gain: f32) -> Frame {
    let mut img = Image::<f16>::new(W, H, Layout::Planar);
    let b = slot_brightness(label, n) * gain;
    for y in 0..H {
        for x in 0..W {
            img.set(x, y, [b, b, b]);
        }
    }
    // Marker pixel at (W-1, H-1): R = condition code, B = index mod 2048 (luminance barely moves).
    let code = match label {
        Label::Condition(c) => c as f32,
        Label::Tracking => -1.0,
        Label::Unknown => -2.0,
    };
    img.set(W - 1, H - 1, [code, b, (index % 2048) as f32]);
    img
}

/// What a frame's marker says: (condition code, index mod 2048).
pub fn marker(f: &Frame) -> (i32, u64) {
    let [r, _, b] = f.get(W - 1, H - 1);
    (r as i32, b as u64)
}

/// `count` frames of the schedule starting at schedule offset `start_offset`.
pub fn stream(
    n: usize,
    t: Option<u32>,
    count: u64,
    start_offset: u64,
    fps: f64,
    labelled: bool,
) -> Vec<(FrameMeta, Frame)> {
    (0..count)
        .map(|i| {
            let label = schedule_label(i + start_offset, n, t);
            let meta = FrameMeta {
                index: i,
                timestamp: i as f64 / fps,
                label: if labelled { label } else { Label::Unknown },
            };
            (meta, make_frame(i, label, n, 1.0))
        })
        .collect()
}

pub fn info(n: usize, t: Option<u32>, fps: f64, labelled: bool) -> SourceInfo {
    SourceInfo {
        width: W,
        height: H,
        fps,
        conditions: Some((0..n).map(|c| format!("c{c}")).collect()),
        tracking_period: t,
        labelled,
    }
}

pub fn source(
    n: usize,
    t: Option<u32>,
    count: u64,
    start_offset: u64,
    labelled: bool,
) -> impl Source {
    from_iter(
        info(n, t, 100.0, labelled),
        stream(n, t, count, start_offset, 100.0, labelled),
    )
}
