//! relume-genicam: machine-vision cameras into relume's runtime.
//!
//! - [`pixel`]: the GenICam (PFNC) pixel formats a light-stage camera sends, Mono and Bayer at 8,
//!   10, 12 and 16 bits, unpacked or packed (GigE Vision's `…Packed` and PFNC's `…p`), unpacked
//!   into code values ([`relume_ingest::RawFrame`]) for the same camera model as file captures;
//! - [`settings`]: what a run file sets on a camera: its id, pixel format, GenICam features by
//!   name (exposure, frame rate, trigger), the stream's buffer count, and the drop counts by kind;
//! - `source` (feature `aravis`): [`GenicamSource`], a camera read through Aravis, with the
//!   camera's timestamps and frame ids, every incomplete buffer, lost packet and underrun counted;
//! - `fake` (feature `aravis`): a GigE Vision camera on a local interface, built on Aravis's
//!   fake camera, that serves given frames over the real protocol (for tests and benches);
//! - [`netns`]: a test or bench run again in a private network namespace, so that a fake
//!   camera's discovery never leaves the machine.
//!
//! Without the `aravis` feature the crate builds with cargo alone, and its pixel code is tested.

pub mod netns;
pub mod pixel;
pub mod settings;

#[cfg(feature = "aravis")]
pub mod fake;
#[cfg(feature = "aravis")]
pub mod source;

pub use pixel::PixelFormat;
pub use settings::{DropCounts, FeatureValue, GenicamSettings};
#[cfg(feature = "aravis")]
pub use source::GenicamSource;

/// Errors of a GenICam camera.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GenicamError {
    /// A pixel format relume does not read.
    #[error("unsupported pixel format {0}")]
    Unsupported(String),
    /// A buffer shorter than its image.
    #[error("a {format} buffer of {got} bytes for a {width}x{height} image, which needs {need}")]
    Short {
        /// The pixel format.
        format: PixelFormat,
        /// Bytes in the buffer.
        got: usize,
        /// Bytes the image needs.
        need: usize,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// The camera cannot be found, opened or configured (Aravis's message).
    #[error("camera `{camera}`: {message}")]
    Camera {
        /// The camera id as given.
        camera: String,
        /// What failed.
        message: String,
    },
    /// A GenICam feature the camera refuses or does not have.
    #[error("camera `{camera}`: feature `{feature}`: {message}")]
    Feature {
        /// The camera id.
        camera: String,
        /// The feature name.
        feature: String,
        /// Why.
        message: String,
    },
}
