//! The camera model: a camera's decoded code values (f32, interleaved mono or RGB, or the planar
//! RGB a demosaic gives) to scene-linear Rec.709 as planar `f16` (the pipeline's frame layout:
//! the whole R plane, then G, then B). [`CameraModel`] is plain data validated when built: black
//! and white levels, a scale, a [`Transfer`] (linear, sRGB, BT.709 or a 1D LUT, [`Lut1d`]) and a
//! 3×3 matrix or white-balance gains.
//!
//! Per sample, in this order:
//!
//! 1. `n = (code − black) / (white − black)`; a code at or above the white level is *saturated*
//!    and reads as white, `n = 1` (the sensor clipped there; what lies above is unknown). Codes
//!    below the black level give negative `n`, kept.
//! 2. The transfer's decode of `n`: [`Transfer::Linear`] keeps `n` (negative noise stays, so
//!    averages over dark regions stay unbiased); [`Transfer::Srgb`] and [`Transfer::Rec709`] are
//!    extended oddly below 0 (`−decode(−n)`), continuous and zero-mean for noise around black;
//!    [`Transfer::Lut`] clamps `n` to the LUT's domain (a LUT says nothing outside it).
//! 3. The matrix (camera RGB → linear Rec.709; identity unless set), then × `scale` (folded into
//!    the matrix once: `(scale·M)·v`, equal to `scale·(M·v)` up to rounding, exactly for a
//!    diagonal matrix).
//!
//! A pixel is saturated when any of its channels is; [`CameraModel::convert`] returns the count
//! of saturated pixels (each once) and [`CameraModel::convert_with_mask`] also flags them.
//! Mono frames are decoded once per pixel and written to R = G = B (× `scale`); the matrix is a
//! colour matrix and does not apply to one channel.
//!
//! Speed: for the non-linear transfers the model holds the decode of every integer code
//! 0 … 65 535 (one table, or one per channel for a 3-curve LUT), computed with the same function
//! the other codes take, so integer codes (8- to 16-bit sources) cost a lookup and any other
//! value (float sources) the exact formula. Frames are split into runs of pixels on rayon's pool.

mod lut;

pub use lut::{Lut1d, MAX_LUT_SIZE};

use half::f16;
use half::slice::HalfFloatSliceExt;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Errors of the camera model: its parameters, its LUT files, the frames given to it.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A parameter that must be finite is not.
    #[error("{what} is {value}: it must be finite")]
    NotFinite {
        /// Which parameter.
        what: &'static str,
        /// The value given.
        value: f32,
    },
    /// The white level is not above the black level.
    #[error(
        "white level {white} is not above the black level {black}: white must be in ({black}, inf)"
    )]
    Levels {
        /// The black level.
        black: f32,
        /// The white level.
        white: f32,
    },
    /// The scale is not finite and positive.
    #[error("scale {value} is outside (0, inf)")]
    Scale {
        /// The value given.
        value: f32,
    },
    /// A white-balance gain is not finite and positive.
    #[error("white-balance gain {channel} is {value}: gains must be in (0, inf)")]
    Gain {
        /// 0, 1, 2 for R, G, B.
        channel: usize,
        /// The value given.
        value: f32,
    },
    /// A matrix entry is not finite.
    #[error("matrix entry [{row}][{col}] is {value}: entries must be finite")]
    Matrix {
        /// Row 0 … 2.
        row: usize,
        /// Column 0 … 2.
        col: usize,
        /// The value given.
        value: f32,
    },
    /// A frame with a number of channels the model does not take.
    #[error("{channels} channels: a camera frame has 1 (mono) or 3 (RGB)")]
    Channels {
        /// The number given.
        channels: usize,
    },
    /// A buffer whose length does not match the frame.
    #[error("{what} has {len} samples, expected {expected}")]
    Length {
        /// Which buffer.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The length the frame needs.
        expected: usize,
    },
    /// A LUT file that cannot be read.
    #[error("{}: cannot read the LUT: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A LUT file name whose extension is neither `.cube` nor `.spi1d`.
    #[error("{}: unknown LUT extension: expected .cube or .spi1d", path.display())]
    LutExtension {
        /// The file.
        path: PathBuf,
    },
    /// A malformed LUT file.
    #[error("{origin}:{line}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// 1-based line.
        line: usize,
        /// What is wrong, with the text found.
        message: String,
    },
    /// A LUT size out of range.
    #[error("{origin}:{line}: LUT size {size} is outside {min}..={max}")]
    LutSize {
        /// The file.
        origin: String,
        /// 1-based line of the size.
        line: usize,
        /// The size given.
        size: usize,
        /// The smallest size allowed.
        min: usize,
        /// The largest size allowed.
        max: usize,
    },
    /// A LUT domain that is not finite with min < max.
    #[error("{origin}:{line}: LUT domain [{min}, {max}] of channel {channel}: it must be finite with min < max")]
    LutDomain {
        /// The file.
        origin: String,
        /// 1-based line of the domain.
        line: usize,
        /// The channel.
        channel: usize,
        /// The domain's lower end.
        min: f32,
        /// The domain's upper end.
        max: f32,
    },
    /// A LUT entry that is not finite.
    #[error("{origin}:{line}: LUT entry {value}: entries must be finite")]
    LutValue {
        /// The file.
        origin: String,
        /// 1-based line of the entry.
        line: usize,
        /// The value.
        value: f32,
    },
    /// A LUT with a decreasing step.
    #[error("{origin}:{line}: LUT channel {channel} decreases from {previous} (line {previous_line}) to {value} (entry {index}): a transfer LUT must be non-decreasing")]
    NotMonotone {
        /// The file.
        origin: String,
        /// 1-based line of the entry that decreases.
        line: usize,
        /// 1-based line of the entry before it.
        previous_line: usize,
        /// The channel.
        channel: usize,
        /// 0-based index of the entry that decreases.
        index: usize,
        /// The entry before it.
        previous: f32,
        /// The entry.
        value: f32,
    },
    /// A transfer name that is neither built in nor a LUT file.
    #[error(
        "unknown transfer {name:?}: expected `linear`, `srgb`, `rec709` or a .cube / .spi1d file"
    )]
    UnknownTransfer {
        /// The name given.
        name: String,
    },
}

/// The camera's transfer in the decode direction: encoded `[0, 1]` → linear `[0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub enum Transfer {
    /// Already linear.
    Linear,
    /// The sRGB (IEC 61966-2-1) inverse EOTF.
    Srgb,
    /// The inverse of the BT.709 OETF.
    Rec709,
    /// A 1D LUT, clamped to its domain.
    Lut(Lut1d),
}

/// The names of the built-in transfers, as a run file writes them.
pub const TRANSFER_NAMES: [&str; 3] = ["linear", "srgb", "rec709"];

/// The sRGB inverse EOTF on `[0, 1]`.
#[must_use]
pub fn srgb_decode(v: f32) -> f32 {
    if v <= 0.040_45 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// The inverse of the BT.709 OETF on `[0, 1]`: `V < 0.081 ? V/4.5 : ((V+0.099)/1.099)^(1/0.45)`.
#[must_use]
pub fn rec709_decode(v: f32) -> f32 {
    if v < 0.081 {
        v / 4.5
    } else {
        ((v + 0.099) / 1.099).powf(1.0 / 0.45)
    }
}

impl Transfer {
    /// A built-in transfer by its name (`linear`, `srgb`, `rec709`), or `None`.
    #[must_use]
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "linear" => Some(Self::Linear),
            "srgb" => Some(Self::Srgb),
            "rec709" => Some(Self::Rec709),
            _ => None,
        }
    }

    /// Decodes `v` on `channel` (0, 1, 2): linear kept as is, sRGB and BT.709 extended oddly below
    /// 0, a LUT clamped to its domain (see the module comment).
    ///
    /// # Panics
    /// If `channel > 2`.
    #[must_use]
    pub fn decode(&self, channel: usize, v: f32) -> f32 {
        assert!(channel < 3, "channel {channel} of 0..3");
        match self {
            Self::Linear => v,
            Self::Srgb => v.signum() * srgb_decode(v.abs()),
            Self::Rec709 => v.signum() * rec709_decode(v.abs()),
            Self::Lut(lut) => lut.apply(channel, v),
        }
    }

    /// Whether every channel has the same curve.
    fn curves(&self) -> usize {
        match self {
            Self::Lut(lut) if lut.components() == 3 => 3,
            _ => 1,
        }
    }
}

/// The transfer a run file names: `linear`, `srgb`, `rec709`, or a path ending in `.cube` or
/// `.spi1d` (any case), loaded here. A relative path is taken as it is: the caller resolves it
/// against the run file's folder first.
///
/// # Errors
/// [`CameraError::UnknownTransfer`] for another string, and the errors of [`Lut1d::load`].
pub fn transfer_from_name(name: &str) -> Result<Transfer, CameraError> {
    if let Some(t) = Transfer::builtin(name) {
        return Ok(t);
    }
    let lower = name.to_ascii_lowercase();
    if lower.ends_with(".cube") || lower.ends_with(".spi1d") {
        return Lut1d::load(Path::new(name)).map(Transfer::Lut);
    }
    Err(CameraError::UnknownTransfer {
        name: name.to_string(),
    })
}

/// The number of integer codes the decode table holds (0 … 65 535).
const TABLE: usize = 65_536;
/// Pixels per job on rayon's pool.
const RUN: usize = 8192;

/// A camera: levels, scale, transfer and matrix, validated when built (see the module comment for
/// the order of operations).
#[derive(Clone)]
pub struct CameraModel {
    black_level: f32,
    white_level: f32,
    scale: f32,
    transfer: Transfer,
    matrix: [[f32; 3]; 3],
    /// `1 / (white − black)`.
    inv_range: f32,
    /// `scale · matrix`.
    scaled: [[f32; 3]; 3],
    /// The decode of every integer code per curve (empty for [`Transfer::Linear`]).
    table: Vec<f32>,
    /// Codes from here on are saturated (clipped to the white level and counted): the white
    /// level, or infinity after [`CameraModel::without_clip`].
    clip_level: f32,
}

impl std::fmt::Debug for CameraModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CameraModel")
            .field("black_level", &self.black_level)
            .field("white_level", &self.white_level)
            .field("scale", &self.scale)
            .field("transfer", &self.transfer)
            .field("matrix", &self.matrix)
            .finish_non_exhaustive()
    }
}

/// How a frame's samples are laid out.
#[derive(Clone, Copy)]
enum Layout {
    Mono,
    Interleaved,
    Planar,
}

impl CameraModel {
    /// A camera with the identity matrix.
    ///
    /// # Errors
    /// [`CameraError::NotFinite`] for a non-finite level, [`CameraError::Levels`] unless
    /// `white_level > black_level`, [`CameraError::Scale`] unless `scale` is finite and > 0.
    pub fn new(
        black_level: f32,
        white_level: f32,
        scale: f32,
        transfer: Transfer,
    ) -> Result<Self, CameraError> {
        for (what, value) in [("black level", black_level), ("white level", white_level)] {
            if !value.is_finite() {
                return Err(CameraError::NotFinite { what, value });
            }
        }
        if !(white_level > black_level) || !(white_level - black_level).is_finite() {
            return Err(CameraError::Levels {
                black: black_level,
                white: white_level,
            });
        }
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(CameraError::Scale { value: scale });
        }
        let mut model = Self {
            black_level,
            white_level,
            scale,
            transfer,
            matrix: IDENTITY,
            inv_range: 1.0 / (white_level - black_level),
            scaled: IDENTITY,
            table: Vec::new(),
            clip_level: white_level,
        };
        model.scaled = model.scale_matrix(IDENTITY);
        if model.transfer != Transfer::Linear {
            let curves = model.transfer.curves();
            let mut table = vec![0.0; curves * TABLE];
            for (c, t) in table.chunks_exact_mut(TABLE).enumerate() {
                for (code, v) in t.iter_mut().enumerate() {
                    *v = model.exact(c, code as f32);
                }
            }
            model.table = table;
        }
        Ok(model)
    }

    /// This camera with a 3×3 matrix (camera RGB → linear Rec.709, row-major: `out[i] = Σⱼ
    /// m[i][j]·in[j]`) in place of the current matrix or gains.
    ///
    /// # Errors
    /// [`CameraError::Matrix`] for a non-finite entry (or one that is not finite once × scale).
    pub fn with_matrix(mut self, matrix: [[f32; 3]; 3]) -> Result<Self, CameraError> {
        let scaled = self.scale_matrix(matrix);
        for row in 0..3 {
            for col in 0..3 {
                if !scaled[row][col].is_finite() {
                    return Err(CameraError::Matrix {
                        row,
                        col,
                        value: matrix[row][col],
                    });
                }
            }
        }
        self.matrix = matrix;
        self.scaled = scaled;
        Ok(self)
    }

    /// This camera with white-balance gains (the diagonal matrix `diag(gains)`) in place of the
    /// current matrix or gains.
    ///
    /// # Errors
    /// [`CameraError::Gain`] for a gain that is not finite and > 0.
    pub fn with_white_balance(self, gains: [f32; 3]) -> Result<Self, CameraError> {
        for (channel, &value) in gains.iter().enumerate() {
            if !(value > 0.0 && value.is_finite()) {
                return Err(CameraError::Gain { channel, value });
            }
        }
        let mut m = [[0.0; 3]; 3];
        for c in 0..3 {
            m[c][c] = gains[c];
        }
        self.with_matrix(m)
    }

    /// The black level (code value of no light).
    #[must_use]
    pub fn black_level(&self) -> f32 {
        self.black_level
    }

    /// The white level (the code at and above which a sample is saturated).
    #[must_use]
    pub fn white_level(&self) -> f32 {
        self.white_level
    }

    /// The scale applied last.
    #[must_use]
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// The transfer.
    #[must_use]
    pub fn transfer(&self) -> &Transfer {
        &self.transfer
    }

    /// The model with no clip: codes above the white level keep their value (normalised past 1)
    /// and are not saturated. For floating-point sources, whose white level only sets the unit.
    #[must_use]
    pub fn without_clip(mut self) -> Self {
        self.clip_level = f32::INFINITY;
        self
    }

    /// The matrix (the gains' diagonal matrix when built with gains), without the scale.
    #[must_use]
    pub fn matrix(&self) -> [[f32; 3]; 3] {
        self.matrix
    }

    fn scale_matrix(&self, m: [[f32; 3]; 3]) -> [[f32; 3]; 3] {
        m.map(|row| row.map(|v| v * self.scale))
    }

    /// Step 1 of the module comment: the normalised code, 1 from the white level on.
    #[inline(always)]
    fn normalise(&self, code: f32) -> f32 {
        if code >= self.clip_level {
            1.0
        } else {
            (code - self.black_level) * self.inv_range
        }
    }

    /// Steps 1 and 2 by the formula (what the table holds for integer codes).
    fn exact(&self, channel: usize, code: f32) -> f32 {
        self.transfer.decode(channel, self.normalise(code))
    }

    /// The linear value of one sample on `channel` before the matrix: steps 1 and 2.
    ///
    /// # Panics
    /// If `channel > 2`.
    #[must_use]
    pub fn decode(&self, channel: usize, code: f32) -> f32 {
        assert!(channel < 3, "channel {channel} of 0..3");
        if self.table.is_empty() {
            self.normalise(code)
        } else {
            self.lookup(channel, code)
        }
    }

    #[inline(always)]
    fn lookup(&self, channel: usize, code: f32) -> f32 {
        let i = code as u32; // saturating: negative and NaN give 0, never equal to the code
        if i as f32 == code && (i as usize) < TABLE {
            let c = if self.table.len() == TABLE {
                0
            } else {
                channel
            };
            self.table[c * TABLE + i as usize]
        } else {
            self.exact(channel, code)
        }
    }

    /// Converts one frame of `code.len() / channels` pixels, interleaved (`channels` 1 for mono,
    /// 3 for RGB), into planar RGB `f16` in `out` (`3 ×` the pixels). Returns the number of
    /// saturated pixels.
    ///
    /// # Errors
    /// [`CameraError::Channels`] unless `channels` is 1 or 3, [`CameraError::Length`] if
    /// `code.len()` is not a multiple of `channels` or `out.len()` is not 3 × the pixels.
    pub fn convert(
        &self,
        code: &[f32],
        channels: usize,
        out: &mut [f16],
    ) -> Result<usize, CameraError> {
        let layout = interleaved_layout(code, channels)?;
        self.run(code, layout, out, None)
    }

    /// [`CameraModel::convert`], also setting `mask[p]` to whether pixel `p` is saturated.
    ///
    /// # Errors
    /// Those of [`CameraModel::convert`], and [`CameraError::Length`] unless `mask` has one
    /// entry per pixel.
    pub fn convert_with_mask(
        &self,
        code: &[f32],
        channels: usize,
        out: &mut [f16],
        mask: &mut [bool],
    ) -> Result<usize, CameraError> {
        let layout = interleaved_layout(code, channels)?;
        self.run(code, layout, out, Some(mask))
    }

    /// [`CameraModel::convert`] on planar RGB codes (`3 ×` the pixels: the R plane, then G, then
    /// B), what [`crate::demosaic`] gives for a raw Bayer frame.
    ///
    /// # Errors
    /// [`CameraError::Length`] unless `planar.len()` is a multiple of 3 and
    /// `out.len() == planar.len()`.
    pub fn convert_planar(&self, planar: &[f32], out: &mut [f16]) -> Result<usize, CameraError> {
        planar_layout(planar)?;
        self.run(planar, Layout::Planar, out, None)
    }

    /// [`CameraModel::convert_planar`], also setting `mask[p]` to whether pixel `p` is saturated.
    ///
    /// # Errors
    /// Those of [`CameraModel::convert_planar`], and [`CameraError::Length`] unless `mask` has
    /// one entry per pixel.
    pub fn convert_planar_with_mask(
        &self,
        planar: &[f32],
        out: &mut [f16],
        mask: &mut [bool],
    ) -> Result<usize, CameraError> {
        planar_layout(planar)?;
        self.run(planar, Layout::Planar, out, Some(mask))
    }

    fn run(
        &self,
        code: &[f32],
        layout: Layout,
        out: &mut [f16],
        mask: Option<&mut [bool]>,
    ) -> Result<usize, CameraError> {
        let pixels = match layout {
            Layout::Mono => code.len(),
            Layout::Interleaved | Layout::Planar => code.len() / 3,
        };
        check_len("the output", out.len(), 3 * pixels)?;
        if let Some(m) = &mask {
            check_len("the saturation mask", m.len(), pixels)?;
        }
        let (r, rest) = out.split_at_mut(pixels);
        let (g, b) = rest.split_at_mut(pixels);
        let planes = r
            .par_chunks_mut(RUN)
            .zip(g.par_chunks_mut(RUN))
            .zip(b.par_chunks_mut(RUN))
            .enumerate();
        let scratch = || [vec![0.0f32; RUN], vec![0.0f32; RUN], vec![0.0f32; RUN]];
        let job = |s: &mut [Vec<f32>; 3],
                   (k, ((r, g), b)): (usize, ((&mut [f16], &mut [f16]), &mut [f16])),
                   m: Option<&mut [bool]>| {
            let p0 = k * RUN;
            let len = r.len();
            let [sr, sg, sb] = s;
            let bufs = [&mut sr[..len], &mut sg[..len], &mut sb[..len]];
            let n = if self.table.is_empty() {
                self.span(code, layout, pixels, p0, bufs, m, |_, v| self.normalise(v))
            } else {
                self.span(code, layout, pixels, p0, bufs, m, |c, v| self.lookup(c, v))
            };
            r.convert_from_f32_slice(&sr[..len]);
            g.convert_from_f32_slice(&sg[..len]);
            b.convert_from_f32_slice(&sb[..len]);
            n
        };
        Ok(match mask {
            Some(mask) => planes
                .zip(mask.par_chunks_mut(RUN))
                .map_init(scratch, |s, (item, m)| job(s, item, Some(m)))
                .sum(),
            None => planes.map_init(scratch, |s, item| job(s, item, None)).sum(),
        })
    }

    /// Pixels `p0 .. p0 + bufs[0].len()` into the f32 rows `bufs`, `decode(channel, code)` being
    /// steps 1 and 2; returns the saturated pixels and flags them in `mask`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn span(
        &self,
        code: &[f32],
        layout: Layout,
        pixels: usize,
        p0: usize,
        bufs: [&mut [f32]; 3],
        mut mask: Option<&mut [bool]>,
        decode: impl Fn(usize, f32) -> f32,
    ) -> usize {
        let [br, bg, bb] = bufs;
        let len = br.len();
        let (white, m, s) = (self.clip_level, self.scaled, self.scale);
        let mut saturated = 0;
        let mut mark = |i: usize, sat: bool| {
            saturated += usize::from(sat);
            if let Some(mask) = mask.as_deref_mut() {
                mask[i] = sat;
            }
        };
        match layout {
            Layout::Mono => {
                for (i, &c) in code[p0..p0 + len].iter().enumerate() {
                    let v = s * decode(0, c);
                    (br[i], bg[i], bb[i]) = (v, v, v);
                    mark(i, c >= white);
                }
            }
            Layout::Interleaved | Layout::Planar => {
                for i in 0..len {
                    let p = p0 + i;
                    let c = match layout {
                        Layout::Planar => [code[p], code[pixels + p], code[2 * pixels + p]],
                        _ => [code[3 * p], code[3 * p + 1], code[3 * p + 2]],
                    };
                    let v = [decode(0, c[0]), decode(1, c[1]), decode(2, c[2])];
                    let row = |r: [f32; 3]| r[0] * v[0] + r[1] * v[1] + r[2] * v[2];
                    (br[i], bg[i], bb[i]) = (row(m[0]), row(m[1]), row(m[2]));
                    mark(i, c[0] >= white || c[1] >= white || c[2] >= white);
                }
            }
        }
        saturated
    }
}

const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn check_len(what: &'static str, len: usize, expected: usize) -> Result<(), CameraError> {
    if len == expected {
        Ok(())
    } else {
        Err(CameraError::Length {
            what,
            len,
            expected,
        })
    }
}

fn interleaved_layout(code: &[f32], channels: usize) -> Result<Layout, CameraError> {
    let layout = match channels {
        1 => Layout::Mono,
        3 => Layout::Interleaved,
        _ => return Err(CameraError::Channels { channels }),
    };
    check_len(
        "the code values",
        code.len(),
        code.len().next_multiple_of(channels),
    )?;
    Ok(layout)
}

fn planar_layout(planar: &[f32]) -> Result<(), CameraError> {
    check_len(
        "the planar code values",
        planar.len(),
        planar.len().next_multiple_of(3),
    )
}
