//! Reading and writing environment maps: OpenEXR (any codec the `exr` crate decodes, half or float,
//! any channel order, RGB / RGBA / Y) and Radiance `.hdr`, with typed errors that separate
//! unsupported input, invalid input and I/O failures.
//!
//! * [`load`] reads a file and dispatches on its **magic bytes** (`v/1\x01` for OpenEXR, `#?` for
//!   Radiance), not on its extension. [`load_exr_bytes`] and [`load_hdr_bytes`] do the same work on a
//!   buffer (for fuzzing and for callers that already hold the bytes).
//! * Every pixel that comes out is finite and non-negative: negative samples (lossy codecs such as
//!   DWAA/DWAB leave small ones, down to about -1e-3, around bright edges) are clamped to 0 and
//!   counted in [`LoadReport::negatives_clamped`]; NaN/Inf samples are rejected or zeroed according to
//!   [`NonFinitePolicy`].
//! * A lat-long map must be 2:1 unless [`LoadOptions::any_aspect`] is set.
//! * Decoding never panics: the decoders run single-threaded (a panic in a worker thread of the
//!   `exr` crate's own pool would abort the process) under [`std::panic::catch_unwind`], and headers
//!   that claim far more pixels than the file could hold are rejected before anything is allocated.
//! * [`write_exr`] writes RGB, half or float, ZIP compressed, atomically (a temporary file in the same
//!   directory, then a rename).

use super::EnvMap;
use exr::prelude::{
    AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, ReadChannels,
    ReadLayers, WritableImage,
};
use std::io::{Cursor, Write};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

/// What can go wrong loading or writing an EM. Every message names the file and says what to do.
#[non_exhaustive]
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The file could not be read or written.
    #[error("{}: {source} (check that the path exists and is readable/writable)", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A valid file that relume cannot decode (a codec, layout or sample type it does not support).
    #[error("{}: unsupported: {what}; {hint}", path.display())]
    Unsupported {
        path: PathBuf,
        what: String,
        hint: String,
    },
    /// A file that is not a valid EM file: truncated, corrupt, wrong magic, empty.
    #[error("{}: invalid environment map: {reason}", path.display())]
    Invalid { path: PathBuf, reason: String },
    /// A lat-long map must be twice as wide as it is high.
    #[error(
        "{}: a lat-long environment map must be 2:1 (width = 2 x height) but this one is {width}x{height}; \
         convert it to a lat-long (equirectangular) map, or pass the option to accept any aspect ratio",
        path.display()
    )]
    AspectRatio {
        path: PathBuf,
        width: usize,
        height: usize,
    },
    /// NaN or infinite samples, rejected by [`NonFinitePolicy::Reject`].
    #[error(
        "{}: {count} non-finite (NaN or infinite) sample(s), the first at row {first_row}, column {first_col}, \
         channel {channel}; fix the file, or load with the non-finite policy `zero` to replace them with 0",
        path.display()
    )]
    NonFinite {
        path: PathBuf,
        count: usize,
        first_row: usize,
        first_col: usize,
        channel: &'static str,
    },
}

/// What to do with NaN / infinite samples.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Default,
    serde::Deserialize,
    serde::Serialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum NonFinitePolicy {
    /// Fail with [`EnvError::NonFinite`] (count and first position).
    #[default]
    Reject,
    /// Replace them with 0 and count them in [`LoadReport::non_finite_replaced`].
    Zero,
}

/// Options of [`load`].
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    pub non_finite: NonFinitePolicy,
    /// Accept maps that are not 2:1.
    pub any_aspect: bool,
}

/// What [`load`] found in the file and what it changed.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LoadReport {
    /// `"exr"` or `"hdr"`.
    pub format: String,
    /// The codec named in the file: for EXR OpenEXR's name (`"zip"`, `"zips"`, `"piz"`, `"dwab"`, ...);
    /// for `.hdr` `"rle"` (new-style run-length scanlines) or `"uncompressed"` (flat or old-style RLE).
    pub compression: Option<String>,
    pub source_width: usize,
    pub source_height: usize,
    /// Channel names of the part that was read, in file order (EXR writers store them sorted: B, G, R).
    pub channels: Vec<String>,
    /// Negative samples clamped to 0.
    pub negatives_clamped: usize,
    /// NaN/Inf samples replaced by 0 (only with [`NonFinitePolicy::Zero`]).
    pub non_finite_replaced: usize,
}

const EXR_MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];
const HDR_MAGIC: &[u8] = b"#?";

/// Decoded pixels allowed per byte of file: a bound far above what real codecs reach on real maps,
/// which stops a corrupt header from making us allocate gigabytes before the decoder notices that
/// the data is missing.
const MAX_PIXELS_PER_BYTE: usize = 256;
/// Pixels always allowed, whatever the file size (a small, very compressible map is fine).
const MIN_PIXEL_ALLOWANCE: usize = 1 << 22;
/// Hard cap on the pixel count (64k x 32k).
const MAX_PIXELS: usize = 1 << 31;

const REENCODE_HINT: &str = "re-encode it as an RGB EXR with a codec relume reads (ZIP, PIZ, RLE, DWAA/DWAB, ...), \
     e.g. `oiiotool in.exr --compression zip -o out.exr` (OpenImageIO), or re-save it from Blender or Nuke \
     with ZIP compression";

/// Load an EM from a file, dispatching on the magic bytes (OpenEXR or Radiance `.hdr`).
///
/// # Errors
/// [`EnvError::Io`] if the file cannot be read, [`EnvError::Invalid`] for empty, truncated, corrupt
/// or unrecognised files, [`EnvError::Unsupported`] for valid files relume cannot decode,
/// [`EnvError::AspectRatio`] for non-2:1 maps (unless allowed), [`EnvError::NonFinite`] per policy.
pub fn load(path: &Path, opts: &LoadOptions) -> Result<(EnvMap, LoadReport), EnvError> {
    let bytes = std::fs::read(path).map_err(|source| EnvError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if bytes.is_empty() {
        return Err(invalid(
            path,
            "the file is empty (zero bytes); re-export or re-copy it",
        ));
    }
    if bytes.starts_with(&EXR_MAGIC) {
        load_exr_bytes(&bytes, path, opts)
    } else if bytes.starts_with(HDR_MAGIC) {
        load_hdr_bytes(&bytes, path, opts)
    } else {
        Err(invalid(
            path,
            format!(
                "not an OpenEXR or Radiance .hdr file (it starts with bytes {}; OpenEXR starts with 76 2f 31 01, \
                 Radiance with `#?RADIANCE`); convert the map to EXR or .hdr",
                hex_prefix(&bytes)
            ),
        ))
    }
}

fn hex_prefix(bytes: &[u8]) -> String {
    bytes
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn invalid(path: &Path, reason: impl Into<String>) -> EnvError {
    EnvError::Invalid {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn unsupported(path: &Path, what: impl Into<String>, hint: impl Into<String>) -> EnvError {
    EnvError::Unsupported {
        path: path.to_path_buf(),
        what: what.into(),
        hint: hint.into(),
    }
}

/// Run a decoder; a panic becomes [`EnvError::Invalid`].
fn guarded<T>(name: &Path, f: impl FnOnce() -> Result<T, EnvError>) -> Result<T, EnvError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(invalid(
                name,
                format!("the decoder failed on corrupt data ({msg}); re-export the file"),
            ))
        }
    }
}

fn check_pixel_budget(name: &Path, w: usize, h: usize, data_bytes: usize) -> Result<(), EnvError> {
    let pixels = w.saturating_mul(h);
    let budget = data_bytes
        .saturating_mul(MAX_PIXELS_PER_BYTE)
        .clamp(MIN_PIXEL_ALLOWANCE, MAX_PIXELS);
    if pixels > budget {
        return Err(invalid(
            name,
            format!(
                "the header claims {w}x{h} pixels but the file holds only {data_bytes} bytes of data: it is \
                 truncated or its header is corrupt; re-export or re-copy it"
            ),
        ));
    }
    Ok(())
}

/// Channels of one pixel source: indices into the part's channel list for R, G, B (grey: all equal).
struct ChannelPick {
    rgb: [usize; 3],
    labels: [&'static str; 3],
}

fn last_component(name: &str) -> &str {
    name.rsplit('.').next().unwrap_or(name)
}

fn prefix_of(name: &str) -> &str {
    match name.rfind('.') {
        Some(i) => &name[..i],
        None => "",
    }
}

/// Choose R, G, B (or Y, or the only channel) among `names`: unprefixed channels first, then the
/// first layer prefix (`diffuse.R`, ...) that has them.
fn pick_channels(names: &[String]) -> Option<ChannelPick> {
    let mut prefixes: Vec<&str> = Vec::new();
    if names.iter().any(|n| prefix_of(n).is_empty()) {
        prefixes.push("");
    }
    for n in names {
        let p = prefix_of(n);
        if !prefixes.contains(&p) {
            prefixes.push(p);
        }
    }
    for p in &prefixes {
        let find = |wanted: &[&str]| {
            names.iter().position(|n| {
                prefix_of(n) == *p
                    && wanted
                        .iter()
                        .any(|w| last_component(n).eq_ignore_ascii_case(w))
            })
        };
        if let (Some(r), Some(g), Some(b)) = (
            find(&["r", "red"]),
            find(&["g", "green"]),
            find(&["b", "blue"]),
        ) {
            return Some(ChannelPick {
                rgb: [r, g, b],
                labels: ["R", "G", "B"],
            });
        }
        if let Some(y) = find(&["y", "l", "luminance"]) {
            return Some(ChannelPick {
                rgb: [y; 3],
                labels: ["Y"; 3],
            });
        }
    }
    if names.len() == 1 {
        return Some(ChannelPick {
            rgb: [0; 3],
            labels: ["grey"; 3],
        });
    }
    None
}

/// Load an OpenEXR EM from memory; `name` is used in messages only.
///
/// # Errors
/// As [`load`].
pub fn load_exr_bytes(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    guarded(name, || load_exr_inner(bytes, name, opts))
}

fn map_exr_error(name: &Path, err: exr::error::Error, compression: Option<&str>) -> EnvError {
    use exr::error::Error as E;
    match err {
        E::NotSupported(msg) => {
            let what = match compression {
                Some(c) => format!("{msg} (the file uses {c} compression)"),
                None => msg.into_owned(),
            };
            unsupported(name, what, REENCODE_HINT)
        }
        E::Invalid(msg) => invalid(
            name,
            format!("{msg}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
        E::Io(e) => invalid(
            name,
            format!("{e}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
        E::Aborted => invalid(name, "decoding was aborted; try again"),
    }
}

fn compression_name(c: exr::compression::Compression) -> String {
    use exr::compression::Compression as C;
    // OpenEXR's own names (as `exrheader` and `oiiotool --compression` spell them).
    match c {
        C::Uncompressed => "none",
        C::RLE => "rle",
        C::ZIP1 => "zips",
        C::ZIP16 => "zip",
        C::PIZ => "piz",
        C::PXR24 => "pxr24",
        C::B44 => "b44",
        C::B44A => "b44a",
        C::DWAA(_) => "dwaa",
        C::DWAB(_) => "dwab",
        C::HTJ2K32 => "htj2k32",
        C::HTJ2K256 => "htj2k256",
    }
    .to_string()
}

fn load_exr_inner(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    use exr::meta::attribute::{EnvironmentMap, SampleType};
    use exr::meta::MetaData;

    if bytes.is_empty() {
        return Err(invalid(
            name,
            "the file is empty (zero bytes); re-export or re-copy it",
        ));
    }
    if !bytes.starts_with(&EXR_MAGIC) {
        return Err(invalid(
            name,
            format!(
                "not an OpenEXR file (magic bytes {} instead of 76 2f 31 01); convert the map to EXR",
                hex_prefix(bytes)
            ),
        ));
    }
    let meta = MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| map_exr_error(name, e, None))?;

    // The first part (EXR "layer") with usable channels.
    let mut chosen = None;
    let mut seen = Vec::new();
    for (i, h) in meta.headers.iter().enumerate() {
        let names: Vec<String> = h.channels.list.iter().map(|c| c.name.to_string()).collect();
        if let Some(pick) = pick_channels(&names) {
            chosen = Some((i, pick, names));
            break;
        }
        seen.extend(names);
    }
    let Some((part, pick, names)) = chosen else {
        return Err(unsupported(
            name,
            format!(
                "no R, G, B or Y channel (channels found: {})",
                if seen.is_empty() {
                    "none".to_string()
                } else {
                    seen.join(", ")
                }
            ),
            "write the radiance into channels named R, G, B (or a single Y), e.g. \
             `oiiotool in.exr --ch R=X,G=Y,B=Z -o out.exr`",
        ));
    };
    let header = &meta.headers[part];
    let comp = compression_name(header.compression);
    if header.deep {
        return Err(unsupported(
            name,
            "deep (multi-sample per pixel) data",
            "flatten it first, e.g. `oiiotool in.exr --flatten -o out.exr`",
        ));
    }
    if header.own_attributes.environment_map == Some(EnvironmentMap::Cube) {
        return Err(unsupported(
            name,
            "a cube-face environment map",
            "convert it to a lat-long map, e.g. `exrenvmap -l -w 1024 in.exr out.exr` (OpenEXR tools; \
             check the orientation afterwards, OpenEXR's lat-long azimuth may differ from relume's)",
        ));
    }
    for &i in &pick.rgb {
        let c = &header.channels.list[i];
        if c.sample_type == SampleType::U32 {
            return Err(unsupported(
                name,
                format!("channel `{}` holds unsigned integers, not radiance", c.name),
                "store radiance as half or float channels",
            ));
        }
        if c.sampling.x() != 1 || c.sampling.y() != 1 {
            return Err(unsupported(
                name,
                format!("channel `{}` is subsampled", c.name),
                REENCODE_HINT,
            ));
        }
    }
    if matches!(
        header.compression,
        exr::compression::Compression::HTJ2K32 | exr::compression::Compression::HTJ2K256
    ) {
        return Err(unsupported(
            name,
            format!(
                "{comp} compression (High-Throughput JPEG 2000) is not decoded by the `exr` crate"
            ),
            REENCODE_HINT,
        ));
    }
    let (w, h) = (header.layer_size.x(), header.layer_size.y());
    if w == 0 || h == 0 {
        return Err(invalid(
            name,
            format!("the image is {w}x{h} pixels; re-export it"),
        ));
    }
    check_pixel_budget(name, w, h, bytes.len())?;
    // Every part is decoded, so every part must fit the budget.
    let all_pixels = meta
        .headers
        .iter()
        .fold(0usize, |acc, hd| acc.saturating_add(hd.layer_size.area()));
    check_pixel_budget(name, all_pixels, 1, bytes.len())?;
    if !opts.any_aspect && w != 2 * h {
        return Err(EnvError::AspectRatio {
            path: name.to_path_buf(),
            width: w,
            height: h,
        });
    }
    // Tiled files (also mip-mapped ones) are fine: the largest level is read.

    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| map_exr_error(name, e, Some(&comp)))?;
    let layer = image
        .layer_data
        .get(part)
        .ok_or_else(|| invalid(name, "the selected part is missing from the decoded image"))?;
    let (lw, lh) = (layer.size.x(), layer.size.y());
    if (lw, lh) != (w, h) {
        return Err(invalid(
            name,
            format!("decoded size {lw}x{lh} differs from the header's {w}x{h}"),
        ));
    }
    let list = &layer.channel_data.list;
    let n = w * h;
    let mut planes: Vec<Vec<f32>> = Vec::with_capacity(3);
    for &i in &pick.rgb {
        let ch = list.get(i).ok_or_else(|| {
            invalid(
                name,
                "a channel of the header is missing from the decoded image",
            )
        })?;
        let v: Vec<f32> = match &ch.sample_data {
            FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
            FlatSamples::F32(v) => v.clone(),
            FlatSamples::U32(_) => {
                return Err(unsupported(
                    name,
                    format!(
                        "channel `{}` holds unsigned integers, not radiance",
                        ch.name
                    ),
                    "store radiance as half or float channels",
                ))
            }
        };
        if v.len() != n {
            return Err(invalid(
                name,
                format!(
                    "channel `{}` has {} samples, expected {n}",
                    ch.name,
                    v.len()
                ),
            ));
        }
        planes.push(v);
    }
    let data: Vec<[f32; 3]> = (0..n)
        .map(|k| [planes[0][k], planes[1][k], planes[2][k]])
        .collect();
    let report = LoadReport {
        format: "exr".into(),
        compression: Some(comp),
        source_width: w,
        source_height: h,
        channels: names,
        ..LoadReport::default()
    };
    finish(name, w, h, data, pick.labels, report, opts)
}

/// Clamp negatives, apply the non-finite policy and build the map.
fn finish(
    name: &Path,
    w: usize,
    h: usize,
    mut data: Vec<[f32; 3]>,
    labels: [&'static str; 3],
    mut report: LoadReport,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    let grey = labels[0] == labels[1];
    let mut bad = 0usize;
    let mut first: Option<(usize, &'static str)> = None;
    let mut neg = 0usize;
    for (k, p) in data.iter_mut().enumerate() {
        for (c, v) in p.iter_mut().enumerate() {
            if !v.is_finite() {
                // A grey source is one sample copied three times: count it once.
                if !grey || c == 0 {
                    bad += 1;
                    if first.is_none() {
                        first = Some((k, labels[c]));
                    }
                }
                *v = 0.0;
            } else if *v < 0.0 {
                if !grey || c == 0 {
                    neg += 1;
                }
                *v = 0.0;
            }
        }
    }
    if let Some((k, channel)) = first {
        if opts.non_finite == NonFinitePolicy::Reject {
            return Err(EnvError::NonFinite {
                path: name.to_path_buf(),
                count: bad,
                first_row: k / w,
                first_col: k % w,
                channel,
            });
        }
    }
    report.negatives_clamped = neg;
    report.non_finite_replaced = bad;
    if report.negatives_clamped > 0 || report.non_finite_replaced > 0 {
        tracing::debug!(
            file = %name.display(),
            negatives = report.negatives_clamped,
            non_finite = report.non_finite_replaced,
            "environment map samples replaced"
        );
    }
    Ok((EnvMap::from_pixels(w, h, data), report))
}

/// Load a Radiance RGBE `.hdr` EM from memory; `name` is used in messages only.
///
/// Accepts `#?RADIANCE` and `#?RGBE` signatures, `FORMAT=32-bit_rle_rgbe`, the standard `-Y H +X W`
/// orientation, flat and run-length-encoded scanlines. Samples are decoded to the centre of their
/// RGBE quantisation bin, as Radiance does (`(c + 0.5) * 2^(e-136)`), and `EXPOSURE` and `COLORCORR`
/// header values are divided out, as the format specifies, so the result is the original radiance.
///
/// # Errors
/// As [`load`].
pub fn load_hdr_bytes(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    guarded(name, || load_hdr_inner(bytes, name, opts))
}

/// The parts of a Radiance header that we check before decoding.
struct HdrHeader {
    width: usize,
    height: usize,
    /// Offset of the first scanline byte.
    data_start: usize,
}

fn parse_hdr_header(bytes: &[u8], name: &Path) -> Result<HdrHeader, EnvError> {
    let mut lines = Vec::new();
    let mut pos = 0usize;
    // Header lines up to the blank line, then the resolution line.
    loop {
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(invalid(
                name,
                "the Radiance header ends before the resolution line: the file is truncated; re-export it",
            ));
        };
        let line = &bytes[pos..pos + nl];
        pos += nl + 1;
        let blank = line.iter().all(|b| b.is_ascii_whitespace());
        lines.push(line);
        if blank && lines.len() > 1 {
            break;
        }
        if lines.len() > 10_000 {
            return Err(invalid(
                name,
                "the Radiance header never ends; the file is corrupt",
            ));
        }
    }
    let sig = String::from_utf8_lossy(lines[0]);
    let sig = sig.trim_end();
    if sig != "#?RADIANCE" && sig != "#?RGBE" {
        return Err(invalid(
            name,
            format!("unknown Radiance signature `{sig}` (expected `#?RADIANCE` or `#?RGBE`); re-export it"),
        ));
    }
    for l in &lines[1..] {
        let l = String::from_utf8_lossy(l);
        if let Some(v) = l.trim().strip_prefix("FORMAT=") {
            if v.trim() != "32-bit_rle_rgbe" {
                return Err(unsupported(
                    name,
                    format!("Radiance pixel format `{}`", v.trim()),
                    "convert it to RGBE (`32-bit_rle_rgbe`) or to EXR, e.g. `oiiotool in.hdr -o out.exr`",
                ));
            }
        }
    }
    let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
        return Err(invalid(
            name,
            "the Radiance resolution line is missing: the file is truncated; re-export it",
        ));
    };
    let res = String::from_utf8_lossy(&bytes[pos..pos + nl]).into_owned();
    pos += nl + 1;
    let parts: Vec<&str> = res.split_whitespace().collect();
    if parts.len() != 4 {
        return Err(invalid(
            name,
            format!(
                "bad Radiance resolution line `{}`; re-export the file",
                res.trim()
            ),
        ));
    }
    if (parts[0], parts[2]) != ("-Y", "+X") {
        let known = ["-Y", "+Y", "-X", "+X"];
        if known.contains(&parts[0]) && known.contains(&parts[2]) {
            return Err(unsupported(
                name,
                format!("Radiance orientation `{} {}`", parts[0], parts[2]),
                "re-save it in the standard `-Y H +X W` orientation, e.g. `oiiotool in.hdr -o out.hdr`",
            ));
        }
        return Err(invalid(
            name,
            format!(
                "bad Radiance resolution line `{}`; re-export the file",
                res.trim()
            ),
        ));
    }
    let (Ok(height), Ok(width)) = (parts[1].parse::<u32>(), parts[3].parse::<u32>()) else {
        return Err(invalid(
            name,
            format!(
                "bad Radiance resolution line `{}`; re-export the file",
                res.trim()
            ),
        ));
    };
    Ok(HdrHeader {
        width: width as usize,
        height: height as usize,
        data_start: pos,
    })
}

fn load_hdr_inner(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    use image::codecs::hdr::HdrDecoder;

    if bytes.is_empty() {
        return Err(invalid(
            name,
            "the file is empty (zero bytes); re-export or re-copy it",
        ));
    }
    if !bytes.starts_with(HDR_MAGIC) {
        return Err(invalid(
            name,
            format!(
                "not a Radiance .hdr file (it starts with bytes {} instead of `#?RADIANCE`); convert the map",
                hex_prefix(bytes)
            ),
        ));
    }
    let hh = parse_hdr_header(bytes, name)?;
    let (w, h) = (hh.width, hh.height);
    if w == 0 || h == 0 {
        return Err(invalid(
            name,
            format!("the image is {w}x{h} pixels; re-export it"),
        ));
    }
    let data_bytes = bytes.len() - hh.data_start;
    // Every scanline takes at least 4 bytes, whatever its encoding.
    if data_bytes < 4 * h {
        return Err(invalid(
            name,
            format!(
                "the header claims {w}x{h} pixels but only {data_bytes} bytes of pixel data follow: the file is \
                 truncated; re-export or re-copy it"
            ),
        ));
    }
    check_pixel_budget(name, w, h, data_bytes)?;
    if !opts.any_aspect && w != 2 * h {
        return Err(EnvError::AspectRatio {
            path: name.to_path_buf(),
            width: w,
            height: h,
        });
    }
    let scan = &bytes[hh.data_start..];
    let rle = (8..0x8000).contains(&w) && scan[0] == 2 && scan[1] == 2 && scan[2] < 128;

    // The `image` decoder (strict mode) wants the `#?RADIANCE` signature; `#?RGBE` is the same format.
    let owned;
    let input: &[u8] = if bytes.starts_with(b"#?RADIANCE") {
        bytes
    } else {
        let nl = bytes.iter().position(|&b| b == b'\n').unwrap_or(0);
        let mut v = b"#?RADIANCE".to_vec();
        v.extend_from_slice(&bytes[nl..]);
        owned = v;
        &owned
    };
    let decoder = HdrDecoder::new(Cursor::new(input)).map_err(|e| map_image_error(name, e))?;
    let meta = decoder.metadata();
    if (meta.width as usize, meta.height as usize) != (w, h) {
        return Err(invalid(
            name,
            format!(
                "the Radiance header is ambiguous ({}x{} vs {w}x{h}); re-export the file",
                meta.width, meta.height
            ),
        ));
    }
    let img = image::DynamicImage::from_decoder(decoder).map_err(|e| map_image_error(name, e))?;
    let mut raw = img.into_rgb32f().into_raw();
    if raw.len() != 3 * w * h {
        return Err(invalid(name, "decoded pixel count differs from the header"));
    }
    rgbe_bin_centres(&mut raw);
    let mut scale = [1.0f32; 3];
    if let Some(e) = meta.exposure {
        if e.is_finite() && e > 0.0 {
            scale.iter_mut().for_each(|s| *s /= e);
        }
    }
    if let Some((r, g, b)) = meta.color_correction {
        for (s, c) in scale.iter_mut().zip([r, g, b]) {
            if c.is_finite() && c > 0.0 {
                *s /= c;
            }
        }
    }
    let data: Vec<[f32; 3]> = raw
        .chunks_exact(3)
        .map(|p| [p[0] * scale[0], p[1] * scale[1], p[2] * scale[2]])
        .collect();
    let report = LoadReport {
        format: "hdr".into(),
        compression: Some(if rle { "rle" } else { "uncompressed" }.into()),
        source_width: w,
        source_height: h,
        channels: vec!["R".into(), "G".into(), "B".into()],
        ..LoadReport::default()
    };
    finish(name, w, h, data, ["R", "G", "B"], report, opts)
}

/// Move RGBE samples from the bottom to the centre of their quantisation bins.
///
/// RGBE encoders truncate (Radiance, Ward's `rgbe.c`, stb, the `image` crate), and the `image` decoder
/// returns `c * 2^(e-136)`, the bottom of the bin, which biases every sample low by half a step
/// (about -0.25 % relative on average). Radiance itself decodes `(c + 0.5) * 2^(e-136)`; we do the
/// same. The step `2^(e-136)` is recovered from the largest channel, whose mantissa `c` is in
/// `[128, 255]` for a normalised pixel: its f32 exponent is `e - 136 + 7`. Black pixels (`e = 0`) stay
/// black; pixels so dim that they are f32 subnormals are left as they are.
fn rgbe_bin_centres(rgb: &mut [f32]) {
    for p in rgb.chunks_exact_mut(3) {
        let m = p[0].max(p[1]).max(p[2]);
        if !(m.is_normal() && m > 0.0) {
            continue;
        }
        let exp = ((m.to_bits() >> 23) & 0xff) as i32 - 127; // floor(log2(m))
        let half_step = f32::powi(2.0, exp - 8); // 0.5 * 2^(exp - 7)
        if half_step == 0.0 || !half_step.is_finite() {
            continue;
        }
        for v in p.iter_mut() {
            *v += half_step;
        }
    }
}

fn map_image_error(name: &Path, err: image::ImageError) -> EnvError {
    use image::ImageError as E;
    match err {
        E::Unsupported(u) => unsupported(
            name,
            u.to_string(),
            "convert it to a standard RGBE .hdr or to EXR, e.g. `oiiotool in.hdr -o out.exr`",
        ),
        E::IoError(e) => invalid(
            name,
            format!("{e}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
        other => invalid(
            name,
            format!("{other}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
    }
}

/// Write `map` as an RGB OpenEXR file with ZIP compression, half (`half = true`) or float samples,
/// marked as a lat-long environment map. The file appears atomically: the data goes to a temporary
/// file in the same directory, which is then renamed over `path`.
///
/// Half floats saturate at 65504: larger values are written as 65504 rather than as infinity.
///
/// # Errors
/// [`EnvError::Io`] if the temporary file cannot be written or renamed; [`EnvError::Invalid`] if the
/// encoder rejects the image.
pub fn write_exr(path: &Path, map: &EnvMap, half: bool) -> Result<(), EnvError> {
    use exr::meta::attribute::EnvironmentMap;
    let (w, h) = (map.width(), map.height());
    let px = map.pixels();
    let plane = |k: usize| -> FlatSamples {
        if half {
            FlatSamples::F16(
                px.iter()
                    .map(|p| {
                        let v = p[k];
                        let v = if v.is_nan() {
                            v
                        } else {
                            v.clamp(-65504.0, 65504.0)
                        };
                        half::f16::from_f32(v)
                    })
                    .collect(),
            )
        } else {
            FlatSamples::F32(px.iter().map(|p| p[k]).collect())
        }
    };
    let channels = AnyChannels::sort(smallvec_of([
        AnyChannel::new("R", plane(0)),
        AnyChannel::new("G", plane(1)),
        AnyChannel::new("B", plane(2)),
    ]));
    let attrs = LayerAttributes {
        environment_map: Some(EnvironmentMap::LatitudeLongitude),
        ..LayerAttributes::default()
    };
    let encoding = Encoding {
        compression: exr::compression::Compression::ZIP16,
        ..Encoding::default()
    };
    let layer = Layer::new((w, h), attrs, encoding, channels);
    let image = Image::from_layer(layer);
    let mut buf = Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut buf)
        .map_err(|e| invalid(path, format!("the EXR encoder failed: {e}")))?;
    write_atomic(path, buf.get_ref())
}

fn smallvec_of(
    c: [AnyChannel<FlatSamples>; 3],
) -> exr::prelude::SmallVec<[AnyChannel<FlatSamples>; 4]> {
    c.into_iter().collect()
}

/// Write `bytes` to a temporary file beside `path`, sync it, then rename it over `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), EnvError> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| EnvError::Io { path: p, source }
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| invalid(path, "the output path has no file name; give a file path"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(io(path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn picks_rgb_in_any_order_and_case() {
        let p = pick_channels(&names(&["A", "b", "G", "R"])).unwrap();
        assert_eq!(p.rgb, [3, 2, 1]);
    }

    #[test]
    fn picks_layer_prefixed_and_grey() {
        let p = pick_channels(&names(&["rgba.B", "rgba.G", "rgba.R"])).unwrap();
        assert_eq!(p.rgb, [2, 1, 0]);
        let p = pick_channels(&names(&["A", "Y"])).unwrap();
        assert_eq!(p.rgb, [1, 1, 1]);
        let p = pick_channels(&names(&["Z"])).unwrap();
        assert_eq!(p.rgb, [0, 0, 0]);
        assert!(pick_channels(&names(&["X", "Z"])).is_none());
    }

    #[test]
    fn unprefixed_channels_win_over_layers() {
        let p = pick_channels(&names(&[
            "B",
            "G",
            "R",
            "diffuse.B",
            "diffuse.G",
            "diffuse.R",
        ]))
        .unwrap();
        assert_eq!(p.rgb, [2, 1, 0]);
    }
}
