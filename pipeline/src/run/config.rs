//! Run settings: offline or live scheduling, worker and queue sizes, the stop flag, and the checks
//! that a source, a demux configuration and a processor fit together before any thread starts.

use super::StepProcessor;
use crate::demux::{DemuxConfig, PhaseSource};
use crate::image::Layout;
use crate::source::SourceInfo;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

/// Offline or live scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum RunMode {
    /// Block on full queues; never drop.
    Offline,
    /// Drop the oldest item of a full queue; bounded latency.
    Live,
}

/// A shared stop request. Cloning shares the flag.
#[derive(Debug, Clone, Default)]
pub struct StopFlag {
    set: Arc<AtomicBool>,
    /// The signal that set the flag (0: none, or a stop asked for in code).
    signal: Arc<AtomicUsize>,
}

impl StopFlag {
    /// A flag that is not set.
    pub fn new() -> Self {
        Self::default()
    }
    /// Asks the run to stop.
    pub fn stop(&self) {
        self.set.store(true, Ordering::SeqCst);
    }
    /// Whether a stop was asked for.
    pub fn is_stopped(&self) -> bool {
        self.set.load(Ordering::SeqCst)
    }
    /// The signal (`SIGINT` = 2, `SIGTERM` = 15) that asked for the stop, if one did.
    pub fn signal(&self) -> Option<i32> {
        match self.signal.load(Ordering::SeqCst) {
            0 => None,
            s => i32::try_from(s).ok(),
        }
    }
    /// Sets this flag on SIGINT and SIGTERM and records which one ([`StopFlag::signal`]); a
    /// second signal terminates at once, with status 1.
    pub fn install_signal_handlers(&self) -> std::io::Result<()> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        for sig in [SIGINT, SIGTERM] {
            // Second signal: exit with status 1 even if the run is stuck.
            signal_hook::flag::register_conditional_shutdown(sig, 1, self.set.clone())?;
            signal_hook::flag::register_usize(sig, self.signal.clone(), sig as usize)?;
            signal_hook::flag::register(sig, self.set.clone())?;
        }
        Ok(())
    }
}

/// Run settings; [`RunConfig::validate`] checks them.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Offline or live.
    pub mode: RunMode,
    /// Relight worker threads, 1..=256.
    pub workers: usize,
    /// Capacity of each bounded queue, 1..=4096.
    pub queue_capacity: usize,
    /// Layout of output images handed to the processor.
    pub output_layout: Layout,
    /// Stop request.
    pub stop: StopFlag,
    /// Where the running metrics can be read (the run attaches to it and publishes a snapshot of
    /// the last second there, and logs it, once a second).
    pub metrics: crate::metrics::MetricsHandle,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            mode: RunMode::Offline,
            workers: 2,
            queue_capacity: 4,
            output_layout: Layout::Planar,
            stop: StopFlag::new(),
            metrics: Default::default(),
        }
    }
}

/// A [`RunConfig`] field out of range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RunConfigError {
    /// `workers` out of range.
    #[error("run: `workers` = {value}, allowed 1..=256")]
    Workers {
        /// Value given.
        value: usize,
    },
    /// `queue_capacity` out of range.
    #[error("run: `queue_capacity` = {value}, allowed 1..=4096")]
    QueueCapacity {
        /// Value given.
        value: usize,
    },
    /// The source names a different number of conditions than the demuxer expects.
    #[error(
        "run: the source has {source_conditions} conditions, the demux config {demux_conditions}"
    )]
    ConditionsMismatch {
        /// From `SourceInfo::conditions`.
        source_conditions: usize,
        /// From `DemuxConfig::conditions`.
        demux_conditions: usize,
    },
    /// The source is unlabelled but the demuxer was told to trust labels.
    #[error("run: the source's frames are unlabelled; use PhaseSource::Tracking or ::Signature, not Labels")]
    UnlabelledSource,
    /// The processor asked for an empty output.
    #[error("run: output size {width}x{height} from the processor; both must be >= 1")]
    OutputSize {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
}

impl RunConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), RunConfigError> {
        if !(1..=256).contains(&self.workers) {
            return Err(RunConfigError::Workers {
                value: self.workers,
            });
        }
        if !(1..=4096).contains(&self.queue_capacity) {
            return Err(RunConfigError::QueueCapacity {
                value: self.queue_capacity,
            });
        }
        Ok(())
    }
}

/// Checks that the source, the demux settings and the processor agree; returns the output size.
pub(super) fn check_inputs(
    info: &SourceInfo,
    demux: &DemuxConfig,
    processor: &dyn StepProcessor,
) -> Result<(usize, usize), RunConfigError> {
    if let Some(names) = &info.conditions {
        if names.len() != demux.conditions {
            return Err(RunConfigError::ConditionsMismatch {
                source_conditions: names.len(),
                demux_conditions: demux.conditions,
            });
        }
    }
    if !info.labelled && demux.phase == PhaseSource::Labels {
        return Err(RunConfigError::UnlabelledSource);
    }
    let (width, height) = processor.output_size(info);
    if width == 0 || height == 0 {
        return Err(RunConfigError::OutputSize { width, height });
    }
    Ok((width, height))
}
