//! Still frames to code values, with maintained decoders only: OpenEXR through `exr` (any RGB or Y
//! layer, half, float or uint, the first part or a named one), TIFF and PNG through `image`
//! (8/16-bit integer and float), DPX through the `ffmpeg` program (`ffmpeg.rs`).
//!
//! A decoded frame is a [`RawFrame`]: code values as `f32`, one or three channels, top row first,
//! interleaved (or planar, as OpenEXR stores them), with the format's maximum code (`2^bits − 1` for integers, 1.0 for float) that the
//! camera model's white level defaults to.

use crate::IngestError;
use std::path::Path;

/// One decoded frame in the file's own code values.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RawFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// 1 (mono, or a raw Bayer mosaic) or 3 (RGB).
    pub channels: usize,
    /// Bits per integer sample; 0 for floating-point samples.
    pub bits: u32,
    /// `width · height · channels` code values, top row first: interleaved (`RGBRGB…`), or
    /// one plane per channel when `planar` is set.
    pub code: Vec<f32>,
    /// Whether `code` holds one plane per channel (as OpenEXR stores them) rather than
    /// interleaved pixels; the same thing for one channel.
    pub planar: bool,
}

impl RawFrame {
    /// The format's largest code: `2^bits − 1`, or 1.0 for floating-point samples.
    #[must_use]
    pub fn max_code(&self) -> f32 {
        max_code(self.bits)
    }
}

/// `2^bits − 1`, or 1.0 for floating point (`bits` = 0).
#[must_use]
pub fn max_code(bits: u32) -> f32 {
    if bits == 0 {
        1.0
    } else {
        ((1u64 << bits.min(32)) - 1) as f32
    }
}

/// A still-image format, by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StillFormat {
    /// OpenEXR (`.exr`).
    Exr,
    /// TIFF (`.tif`, `.tiff`).
    Tiff,
    /// PNG (`.png`).
    Png,
    /// DPX (`.dpx`), decoded by FFmpeg.
    Dpx,
}

impl StillFormat {
    /// The format of `path` by its extension.
    ///
    /// # Errors
    /// [`IngestError::Unsupported`] for any other extension.
    pub fn of(path: &Path) -> Result<Self, IngestError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .unwrap_or_default();
        Ok(match ext.as_str() {
            "exr" => Self::Exr,
            "tif" | "tiff" => Self::Tiff,
            "png" => Self::Png,
            "dpx" => Self::Dpx,
            _ => {
                return Err(IngestError::Unsupported {
                    path: path.into(),
                    what: format!(
                        "the image format `.{ext}` (sequences read .exr, .tif/.tiff, .png and .dpx; a video file goes in `video =`)"
                    ),
                })
            }
        })
    }
}

/// Options of a still decoder.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StillOptions {
    /// EXR: the part (layer) to read, by name; `None` reads the first part with RGB or Y.
    pub part: Option<String>,
}

/// Decodes one still frame into `out` (its buffer reused).
///
/// # Errors
/// The file cannot be read or decoded (truncated, corrupt), or holds no RGB or Y channels; the
/// error names the file.
pub fn decode_still(
    path: &Path,
    format: StillFormat,
    opts: &StillOptions,
    out: &mut RawFrame,
) -> Result<(), IngestError> {
    match format {
        StillFormat::Exr => decode_exr(path, opts, out),
        StillFormat::Tiff | StillFormat::Png => decode_image(path, out),
        StillFormat::Dpx => crate::ffmpeg::decode_still(path, out),
    }
}

/// `image`'s decoders (TIFF, PNG) into code values.
fn decode_image(path: &Path, out: &mut RawFrame) -> Result<(), IngestError> {
    use image::DynamicImage as D;
    let invalid = |message: String| IngestError::Invalid {
        path: path.into(),
        message,
    };
    let mut reader = image::ImageReader::open(path)
        .map_err(|source| IngestError::Io {
            path: path.into(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| IngestError::Io {
            path: path.into(),
            source,
        })?;
    reader.no_limits();
    let img = reader.decode().map_err(|e| invalid(e.to_string()))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    fn fill<T: Copy>(
        out: &mut RawFrame,
        src: &[T],
        step: usize,
        keep: usize,
        f: impl Fn(T) -> f32,
    ) {
        out.planar = false;
        out.code.clear();
        out.code.reserve(src.len() / step * keep);
        for px in src.chunks_exact(step) {
            out.code.extend(px[..keep].iter().map(|&v| f(v)));
        }
    }
    let (channels, bits) = match &img {
        D::ImageLuma8(i) => {
            fill(out, i.as_raw(), 1, 1, f32::from);
            (1, 8)
        }
        D::ImageLumaA8(i) => {
            fill(out, i.as_raw(), 2, 1, f32::from);
            (1, 8)
        }
        D::ImageRgb8(i) => {
            fill(out, i.as_raw(), 3, 3, f32::from);
            (3, 8)
        }
        D::ImageRgba8(i) => {
            fill(out, i.as_raw(), 4, 3, f32::from);
            (3, 8)
        }
        D::ImageLuma16(i) => {
            fill(out, i.as_raw(), 1, 1, f32::from);
            (1, 16)
        }
        D::ImageLumaA16(i) => {
            fill(out, i.as_raw(), 2, 1, f32::from);
            (1, 16)
        }
        D::ImageRgb16(i) => {
            fill(out, i.as_raw(), 3, 3, f32::from);
            (3, 16)
        }
        D::ImageRgba16(i) => {
            fill(out, i.as_raw(), 4, 3, f32::from);
            (3, 16)
        }
        D::ImageRgb32F(i) => {
            fill(out, i.as_raw(), 3, 3, |v| v);
            (3, 0)
        }
        D::ImageRgba32F(i) => {
            fill(out, i.as_raw(), 4, 3, |v| v);
            (3, 0)
        }
        other => {
            return Err(IngestError::Unsupported {
                path: path.into(),
                what: format!("the pixel type {:?}", other.color()),
            })
        }
    };
    out.width = w;
    out.height = h;
    out.channels = channels;
    out.bits = bits;
    Ok(())
}

/// The channels of an EXR layer that make an image: `R`, `G`, `B` or `Y` (after an optional
/// `prefix.`), as indices into the layer's channel list.
fn exr_channels(names: &[String], prefix: &str) -> Option<Vec<usize>> {
    let find = |c: &str| {
        names
            .iter()
            .position(|n| n.as_str() == format!("{prefix}{c}"))
    };
    match (find("R"), find("G"), find("B")) {
        (Some(r), Some(g), Some(b)) => Some(vec![r, g, b]),
        _ => find("Y").map(|y| vec![y]),
    }
}

/// An EXR file's first (or named) part with RGB or Y channels into code values.
fn decode_exr(path: &Path, opts: &StillOptions, out: &mut RawFrame) -> Result<(), IngestError> {
    use exr::prelude::{FlatSamples, ReadChannels, ReadLayers};
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        // Sequences decode files in parallel themselves; exr's parallel mode would build a
        // thread pool per file.
        .non_parallel()
        .from_file(path)
        .map_err(|e| IngestError::Invalid {
            path: path.into(),
            message: format!("OpenEXR: {e}"),
        })?;
    let mut available = Vec::new();
    for layer in &image.layer_data {
        let names: Vec<String> = layer
            .channel_data
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        let layer_name = layer.attributes.layer_name.as_ref().map(|t| t.to_string());
        // A part by its name, or a channel prefix (`beauty.R`) of a single-part file.
        let prefixes: Vec<String> = match (&opts.part, &layer_name) {
            (None, _) => vec![String::new()],
            (Some(p), Some(l)) if p == l => vec![String::new(), format!("{p}.")],
            (Some(p), _) => vec![format!("{p}.")],
        };
        available.push(format!(
            "{}[{}]",
            layer_name.as_deref().unwrap_or("(unnamed)"),
            names.join(",")
        ));
        let Some(idx) = prefixes.iter().find_map(|p| exr_channels(&names, p)) else {
            continue;
        };
        let (w, h) = (layer.size.width(), layer.size.height());
        let chans: Vec<&exr::image::AnyChannel<FlatSamples>> =
            idx.iter().map(|&i| &layer.channel_data.list[i]).collect();
        if chans
            .iter()
            .any(|c| c.sampling.x() != 1 || c.sampling.y() != 1)
        {
            return Err(IngestError::Unsupported {
                path: path.into(),
                what: "subsampled RGB/Y channels".into(),
            });
        }
        let mut bits = 0;
        let plane = w * h;
        out.code.resize(plane * chans.len(), 0.0);
        let k = chans.len();
        for (ch, dst) in chans.iter().zip(out.code.chunks_exact_mut(plane)) {
            match &ch.sample_data {
                FlatSamples::F16(v) => {
                    use half::slice::HalfFloatSliceExt;
                    v.convert_to_f32_slice(dst);
                }
                FlatSamples::F32(v) => dst.copy_from_slice(v),
                FlatSamples::U32(v) => {
                    bits = 32;
                    dst.iter_mut().zip(v).for_each(|(d, s)| *d = *s as f32);
                }
            }
        }
        out.planar = true;
        out.width = w;
        out.height = h;
        out.channels = k;
        out.bits = bits;
        return Ok(());
    }
    Err(IngestError::Invalid {
        path: path.into(),
        message: format!(
            "no {}RGB or Y channels; the file holds {}",
            opts.part
                .as_ref()
                .map(|p| format!("part `{p}` with "))
                .unwrap_or_default(),
            available.join(" ")
        ),
    })
}
