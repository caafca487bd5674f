//! Frame sources: the [`Source`] trait and what every source shares ([`SourceInfo`],
//! [`SourceError`]), with one file per kind of source: `replay.rs` (a recording, paced or not,
//! repeated), `closure.rs` (closures and iterators: the simulator in the loop), `faults.rs` (a
//! fault-injecting wrapper for tests) and `v4l2.rs` (a V4L2 camera, feature `v4l2`).
//!
//! A [`Source`] yields `(FrameMeta, Frame)` until it returns `Ok(None)` at the end of the stream.
//! Frames are planar f16 and should come from a [`BufferPool`](crate::image::BufferPool) so steady
//! streaming reuses buffers.

mod closure;
mod faults;
mod replay;
#[cfg(feature = "v4l2")]
mod v4l2;

pub use closure::{from_iter, FnSource};
pub use faults::{Fault, FaultCounts, FaultySource};
pub use replay::ReplaySource;
#[cfg(feature = "v4l2")]
pub use v4l2::{
    pack_yuyv, yuyv_to_linear, RawFrameMeta, V4l2Config, V4l2Source, V4l2Stats, YuyvError,
    YuyvLayout,
};

use crate::frame::FrameMeta;
use crate::image::Frame;
use crate::recording::RecordingError;

/// A boxed error from caller-supplied code.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What a source knows about its stream before the first frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceInfo {
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
    /// Nominal frame rate.
    pub fps: f64,
    /// Condition names if the source knows them (a recording does; a camera does not).
    pub conditions: Option<Vec<String>>,
    /// Tracking-frame period if known.
    pub tracking_period: Option<u32>,
    /// Whether frames carry labels (`Label::Condition`/`Tracking`) rather than `Label::Unknown`.
    pub labelled: bool,
}

/// Errors from a source.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SourceError {
    /// Reading a recording failed.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// A capture device failed.
    #[error("{device}: {message}")]
    Device {
        /// Device path.
        device: String,
        /// What went wrong and what to do.
        message: String,
    },
    /// A caller-supplied source failed.
    #[error("source: {0}")]
    Other(BoxError),
}

/// A stream of frames.
pub trait Source: Send {
    /// The stream's size, rate and labelling.
    fn info(&self) -> SourceInfo;
    /// The next frame, `Ok(None)` at the end of the stream.
    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError>;
}

impl<S: Source + ?Sized> Source for Box<S> {
    fn info(&self) -> SourceInfo {
        (**self).info()
    }
    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        (**self).next_frame()
    }
}
