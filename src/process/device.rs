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
    use relume_pipeline::source::{V4l2Config, V4l2Source};
    let config = V4l2Config {
        buffers: d.buffers,
        timeout: d.timeout,
        ..V4l2Config::new(d.width, d.height, d.fps)
    };
    let src = V4l2Source::open_with(&d.device, &config, BufferPool::new(4 * conditions + 8))?;
    Ok(Box::new(Camera {
        inner: src,
        left: d.frames,
        timeout: d.timeout,
        last: std::time::Instant::now(),
    }))
}

#[cfg(not(feature = "v4l2"))]
pub(super) fn open(d: &DeviceSpec, _conditions: usize) -> Result<Box<dyn Source>> {
    anyhow::bail!(
        "[source] device = \"{}\": this relume was built without V4L2; rebuild with `cargo build --release --features v4l2` (needs Debian's libclang-dev)",
        d.device
    )
}

/// A camera as a run's source: ends after `left` frames, or when no frame has arrived for
/// `timeout` (the performance is over: the run finishes normally, with its summary).
#[cfg(feature = "v4l2")]
struct Camera<S> {
    inner: S,
    left: Option<u64>,
    timeout: Option<std::time::Duration>,
    last: std::time::Instant,
}

#[cfg(feature = "v4l2")]
impl<S: Source> Source for Camera<S> {
    fn info(&self) -> relume_pipeline::source::SourceInfo {
        self.inner.info()
    }
    fn next_frame(
        &mut self,
    ) -> Result<
        Option<(relume_pipeline::FrameMeta, relume_pipeline::Frame)>,
        relume_pipeline::source::SourceError,
    > {
        if self.left == Some(0) {
            return Ok(None);
        }
        match self.inner.next_frame() {
            Ok(Some(f)) => {
                self.left = self.left.map(|k| k - 1);
                self.last = std::time::Instant::now();
                Ok(Some(f))
            }
            Err(_) if self.timeout.is_some_and(|t| self.last.elapsed() >= t) => {
                tracing::info!("camera: no frame for the timeout, end of stream");
                Ok(None)
            }
            other => other,
        }
    }
}
