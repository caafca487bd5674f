//! One frame as a half-float RGB EXR: writing (ZIP, scan lines, `framesPerSecond`, atomic) and
//! reading into a planar frame from a buffer pool; the EXR frame-rate rational.

use super::RecordingError;
use crate::image::{BufferPool, Frame, Layout};
use crate::util::write_atomic;
use half::f16;
use std::path::Path;

/// Writes planar f16 samples as a half RGB EXR (ZIP, scan lines), atomically.
pub(super) fn write_exr_frame(
    path: &Path,
    index: u64,
    w: usize,
    h: usize,
    planar: &[f16],
    fps: f64,
) -> Result<(), RecordingError> {
    use exr::prelude::*;
    let n = w * h;
    let pixels = SpecificChannels::rgb(|p: Vec2<usize>| {
        let i = p.y() * w + p.x();
        (planar[i], planar[n + i], planar[2 * n + i])
    });
    let attrs = LayerAttributes {
        frames_per_second: Some(fps_rational(fps)),
        ..Default::default()
    };
    let layer = Layer::new((w, h), attrs, Encoding::SMALL_LOSSLESS, pixels);
    let image = exr::image::Image::from_layer(layer);
    let exr_err = |source| RecordingError::Exr {
        path: path.to_path_buf(),
        frame: index,
        source,
    };
    write_atomic(path, RecordingError::io_at, |f| {
        image.write().to_buffered(f).map_err(exr_err)
    })
}

/// A frame rate as the EXR `framesPerSecond` rational (exact for integer and NTSC-style rates).
pub fn fps_rational(fps: f64) -> (i32, u32) {
    for den in [1u32, 1001, 1000] {
        let num = fps * den as f64;
        if (num - num.round()).abs() < 1e-6 * den as f64 {
            return (num.round() as i32, den);
        }
    }
    ((fps * 1000.0).round() as i32, 1000)
}

/// Reads a half RGB EXR into a planar frame from `pool`.
pub fn read_exr_frame(
    path: &Path,
    index: u64,
    pool: &BufferPool<f16>,
) -> Result<Frame, RecordingError> {
    use exr::prelude::*;
    let exr_err = |source| RecordingError::Exr {
        path: path.to_path_buf(),
        frame: index,
        source,
    };
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgb_channels(
            |size, _| pool.take(size.width(), size.height(), Layout::Planar),
            |img: &mut Frame, p: Vec2<usize>, (r, g, b): (f16, f16, f16)| {
                let n = img.pixels();
                let i = p.y() * img.width() + p.x();
                let d = img.data_mut();
                d[i] = r;
                d[n + i] = g;
                d[2 * n + i] = b;
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(exr_err)?;
    Ok(image.layer_data.channel_data.pixels)
}
