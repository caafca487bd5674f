//! relume-pipeline: the streaming runtime of relume, free of relighting math.
//!
//! Frames and image buffers ([`image`]), the recorded-stream format ([`recording`], see
//! `pipeline/RECORDING.md`), capture sources ([`source`]), demultiplexing into basis sets
//! ([`demux`]), stage threads joined by bounded queues with back-pressure and drop policies
//! ([`run`]), sinks ([`sink`], chosen by a [`SinkSpec`]) and metrics ([`metrics`], including the
//! source-to-sink latency of written frames).
//!
//! Building a run (the `relume` crate supplies the [`StepProcessor`]):
//!
//! ```no_run
//! use relume_pipeline::*;
//! use std::sync::Arc;
//!
//! struct Sum;
//! impl StepProcessor for Sum {
//!     fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
//!         for y in 0..out.height() {
//!             for x in 0..out.width() {
//!                 let mut v = [0.0; 3];
//!                 for f in &set.frames {
//!                     let p = f.get(x, y);
//!                     (0..3).for_each(|c| v[c] += p[c]);
//!                 }
//!                 out.set(x, y, v);
//!             }
//!         }
//!         Ok(StepOutput::default())
//!     }
//! }
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let rec = Arc::new(Recording::open("take01")?);
//! let source = ReplaySource::new(rec, ReplayForm::Auto, BufferPool::new(16));
//! let demux = DemuxConfig::for_source(&source.info()).expect("a recording names its conditions");
//! let step_fps = demux.fps / demux.period() as f64;
//! let sink = sink::open_sink("y4m:-", step_fps, sink::Display8::default(), false)?;
//! let config = RunConfig::default();
//! config.stop.install_signal_handlers()?;
//! let summary = run(Box::new(source), demux, Arc::new(Sum), sink, config)?;
//! summary.check_accounting()?;
//! eprintln!("{summary}");
//! # Ok(()) }
//! ```

pub mod demux;
pub mod frame;
pub mod image;
pub mod metrics;
pub mod recording;
pub mod run;
pub mod sink;
pub mod source;
mod util;

pub use demux::{
    BasisSet, DemuxConfig, DemuxEvent, DemuxMode, DemuxStats, Demuxer, GapPolicy, PhaseSource,
};
pub use frame::{FrameMeta, Label};
pub use image::{BufferPool, Frame, Image, Layout, PoolStats, Sample};
pub use recording::{
    Manifest, Recording, RecordingError, RecordingMeta, RecordingWriter, ReplayForm,
};
pub use run::{run, RunConfig, RunError, RunMode, RunSummary, StepOutput, StepProcessor, StopFlag};
pub use sink::{AttrValue, OutputFrame, Sink, SinkError, SinkSpec};
pub use source::{
    BoxError, Fault, FaultySource, FnSource, ReplaySource, Source, SourceError, SourceInfo,
};
