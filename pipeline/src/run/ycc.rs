//! The run's 4:2:0 detail-form path: whether a run uses it, decided once before the
//! first frame; the conversion of each frame as it arrives (on the source thread, so a
//! photograph that 20 sliding steps use is converted once); and what the path did, for the
//! summary.
//!
//! The path is on when the sink writes 4:2:0 planes and takes them pre-encoded
//! ([`crate::sink::Sink::takes_ycc420`]), the processor can relight the form
//! ([`super::StepProcessor::ycc420_support`]), and the output has the input's even size. Then a
//! worker asks the processor for the step's planes ([`super::StepProcessor::process_ycc420`]),
//! which may still decline a step (e.g. an edit that needs the RGB photographs is in force); that
//! step takes the RGB path and is counted. Every other run takes the RGB path, with the reason
//! logged.

use super::StepProcessor;
use crate::image::{DetailForm, Frame, VecPool};
use crate::sink::{Encode8, Sink};
use crate::source::SourceInfo;
use half::f16;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// The path's state while a run goes.
pub(super) struct YccPath {
    /// The sink's display transform, ready to apply.
    pub enc: Encode8,
    /// Sample vectors of the frames' detail forms.
    detail_pool: VecPool<f16>,
    /// The 8-bit planes of finished steps (back here once the sink wrote them).
    pub planes_pool: VecPool<u8>,
    /// Steps that fell back to RGB (logged once, counted always).
    fallback_logged: AtomicBool,
    pub rgb_steps: AtomicU64,
}

impl YccPath {
    /// Attaches `frame`'s detail form; returns the time it took (`None`: a frame that has none,
    /// not planar or of odd size; its steps take the RGB path).
    pub fn convert(&self, frame: &mut Frame) -> Option<Duration> {
        let t = Instant::now();
        let d = DetailForm::convert(frame, &self.detail_pool)?;
        frame.set_detail(d);
        Some(t.elapsed())
    }

    /// Counts a step that took the RGB path; logs the first reason.
    pub fn fell_back(&self, step: u64, reason: &str) {
        self.rgb_steps.fetch_add(1, Ordering::Relaxed);
        if !self.fallback_logged.swap(true, Ordering::Relaxed) {
            warn!(
                step,
                reason, "run: 4:2:0 detail form declined for this step; relighting RGB (counted in the summary)"
            );
        }
    }
}

/// What the detail-form path did in a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Ycc420Summary {
    /// Whether the run used the path.
    pub enabled: bool,
    /// Why not, when it did not.
    pub off_reason: Option<String>,
    /// Frames converted to the detail form as they arrived.
    pub frames_converted: u64,
    /// Mean conversion time per frame, ms.
    pub convert_mean_ms: f64,
    /// Steps written from the fused relight-and-encode.
    pub steps_encoded: u64,
    /// Steps that took the RGB path in a run that used the form.
    pub steps_rgb: u64,
}

/// Decides whether the run takes the path (`Err(reason)` when not) and logs the decision.
pub(super) fn decide(
    info: &SourceInfo,
    out_size: (usize, usize),
    sink: &dyn Sink,
    processor: &dyn StepProcessor,
    queue: usize,
) -> Result<YccPath, String> {
    let r = (|| {
        let display = sink
            .takes_ycc420()
            .ok_or("the sink does not write 4:2:0 planes")?;
        processor.ycc420_support()?;
        if out_size != (info.width, info.height) {
            return Err(format!(
                "the output ({}x{}) is not the input's size ({}x{})",
                out_size.0, out_size.1, info.width, info.height
            ));
        }
        if info.width % 2 == 1 || info.height % 2 == 1 {
            return Err(format!("odd size {}x{}", info.width, info.height));
        }
        Ok(display)
    })();
    match r {
        Ok(display) => {
            info!("run: 4:2:0 detail form on (frames converted on arrival, steps relit and encoded in bands)");
            Ok(YccPath {
                enc: Encode8::new(display),
                // Two vectors per frame; a sliding window holds about a period of frames plus the
                // queues'.
                detail_pool: VecPool::new(2 * (64 + 2 * queue)),
                planes_pool: VecPool::new(2 * queue + 8),
                fallback_logged: AtomicBool::new(false),
                rgb_steps: AtomicU64::new(0),
            })
        }
        Err(reason) => {
            info!(reason = %reason, "run: RGB path (no 4:2:0 detail form)");
            Err(reason)
        }
    }
}
