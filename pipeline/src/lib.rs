//! relume-pipeline: the streaming runtime of relume, free of relighting math.
//!
//! Frames and image buffers, capture sources, demultiplexing into basis sets, stage threads joined
//! by bounded queues, back-pressure and drop policies, sinks and metrics.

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
pub use sink::{AttrValue, OutputFrame, Sink, SinkError};
pub use source::{
    BoxError, Fault, FaultySource, FnSource, ReplaySource, Source, SourceError, SourceInfo,
};
