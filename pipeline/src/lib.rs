//! relume-pipeline: the streaming runtime of relume, free of relighting math.
//!
//! Frames and image buffers, capture sources, demultiplexing into basis sets, stage threads joined
//! by bounded queues, back-pressure and drop policies, sinks and metrics.

pub mod frame;
pub mod image;
pub mod recording;
mod util;

pub use frame::{FrameMeta, Label};
pub use image::{BufferPool, Frame, Image, Layout, PoolStats, Sample};
pub use recording::{
    Manifest, Recording, RecordingError, RecordingMeta, RecordingWriter, ReplayForm,
};
