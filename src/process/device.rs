//! A live camera as a run's source: the V4L2 capture device named in `[source] device` (feature
//! `v4l2`), optionally stopped after `frames` frames. Without the feature, naming a device is an
//! error that says how to build relume with it.

use super::config::DeviceSpec;
use anyhow::Result;
use relume_pipeline::source::Source;

/// Opens the camera of `d` for a basis of `conditions` photographs.
///
/// # Errors
/// The device cannot be opened or set to the format (the message names it), or relume was built
/// without the `v4l2` feature.
#[cfg(feature = "v4l2")]
pub(super) fn open(d: &DeviceSpec, conditions: usize) -> Result<Box<dyn Source>> {
    use relume_pipeline::image::BufferPool;
    use relume_pipeline::source::V4l2Source;
    let src = V4l2Source::open(
        &d.device,
        d.width,
        d.height,
        d.fps,
        BufferPool::new(4 * conditions + 8),
    )?;
    Ok(match d.frames {
        Some(k) => Box::new(Limit {
            inner: src,
            left: k,
        }),
        None => Box::new(src),
    })
}

#[cfg(not(feature = "v4l2"))]
pub(super) fn open(d: &DeviceSpec, _conditions: usize) -> Result<Box<dyn Source>> {
    anyhow::bail!(
        "[source] device = \"{}\": this relume was built without V4L2; rebuild with `cargo build --release --features v4l2` (needs Debian's libclang-dev)",
        d.device
    )
}

/// A source that ends after `left` frames.
#[cfg(feature = "v4l2")]
struct Limit<S> {
    inner: S,
    left: u64,
}

#[cfg(feature = "v4l2")]
impl<S: Source> Source for Limit<S> {
    fn info(&self) -> relume_pipeline::source::SourceInfo {
        self.inner.info()
    }
    fn next_frame(
        &mut self,
    ) -> Result<
        Option<(relume_pipeline::FrameMeta, relume_pipeline::Frame)>,
        relume_pipeline::source::SourceError,
    > {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        self.inner.next_frame()
    }
}
