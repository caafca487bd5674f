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
//!
//! Layout: this file holds the error and option types, the dispatch on magic bytes and what the
//! two formats share (pixel budget, panic guard, the final clamping and non-finite policy, atomic
//! writes); `exr` and `hdr` hold one format each.

mod exr;
mod hdr;

pub use exr::{load_exr_bytes, write_exr};
pub use hdr::load_hdr_bytes;

use super::EnvMap;
use std::io::Write;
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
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
    check_not_empty(&bytes, path)?;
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

/// Rejects an empty file (zero bytes) as [`EnvError::Invalid`].
fn check_not_empty(bytes: &[u8], name: &Path) -> Result<(), EnvError> {
    if bytes.is_empty() {
        return Err(invalid(
            name,
            "the file is empty (zero bytes); re-export or re-copy it",
        ));
    }
    Ok(())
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
