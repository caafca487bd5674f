//! Sinks: where relit frames go. EXR and PNG sequences, Y4M to a file or stdout, a V4L2 loopback
//! device (feature `v4l2`), and an in-memory collector for tests and tools.
//!
//! A sink gets frames in step order from the run's reorder buffer ([`crate::run`]). File sinks
//! name files by step (`name.%06d.ext`) and write each atomically (temporary name in the same
//! directory, then rename), so an interrupted run leaves only whole files, and an EXR sink can
//! resume: [`Sink::completed_steps`] tells the run which steps to skip.
//!
//! Tone mapping and sRGB encoding happen only at 8-bit sinks (PNG, Y4M, V4L2), as named options
//! ([`ToneMap`], `exposure` in stops).

use crate::image::{Image, Layout};
use crate::util::write_atomic;
use serde::Serialize;
use std::collections::BTreeSet;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A per-frame attribute supplied by the step processor (e.g. fitted weights, EM rotation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum AttrValue {
    /// A string (EXR `string`).
    Text(String),
    /// One float (EXR `float`).
    Float(f32),
    /// A list of floats (EXR `floatvector`, as OpenEXR's `FloatVectorAttribute`).
    FloatVec(Vec<f32>),
}

/// One relit frame handed to a sink.
#[derive(Debug, Clone, Copy)]
pub struct OutputFrame<'a> {
    /// Time step number (file names use it).
    pub step: u64,
    /// Output frame number: frames written before this one in this run.
    pub sequence: u64,
    /// Time of the step, seconds.
    pub timestamp: f64,
    /// Linear Rec.709 RGB.
    pub image: &'a Image<f32>,
    /// Named attributes for this frame.
    pub attributes: &'a [(String, AttrValue)],
}

/// Sink errors; each names the file or device, and the step where it applies.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SinkError {
    /// Writing failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// File (or `-` for stdout).
        path: PathBuf,
        /// Cause.
        source: io::Error,
    },
    /// EXR encoding failed.
    #[error("{}: step {step}: {source}", path.display())]
    Exr {
        /// File.
        path: PathBuf,
        /// Step.
        step: u64,
        /// Cause.
        source: exr::error::Error,
    },
    /// PNG encoding failed.
    #[error("{}: step {step}: {source}", path.display())]
    Png {
        /// File.
        path: PathBuf,
        /// Step.
        step: u64,
        /// Cause.
        source: image::ImageError,
    },
    /// A frame's size differs from the stream's (Y4M and V4L2 fix the size at the first frame).
    #[error("{}: step {step}: frame is {}x{}, the stream is {}x{}", path.display(), found.0, found.1, expected.0, expected.1)]
    SizeChanged {
        /// Output.
        path: PathBuf,
        /// Step.
        step: u64,
        /// Stream size.
        expected: (usize, usize),
        /// Frame size.
        found: (usize, usize),
    },
    /// An option is out of range or a spec cannot be parsed.
    #[error("sink: `{option}` = {value:?}: {expected}")]
    InvalidOption {
        /// Option name.
        option: String,
        /// Value given.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// A device could not be used.
    #[error("{device}: {message}")]
    Device {
        /// Device path.
        device: String,
        /// What went wrong and what to do.
        message: String,
    },
    /// A caller-supplied sink failed.
    #[error("sink: step {step}: {message}")]
    Other {
        /// Step.
        step: u64,
        /// Message.
        message: String,
    },
}

/// Where relit frames go, in step order.
pub trait Sink: Send {
    /// Writes one frame.
    fn write(&mut self, frame: &OutputFrame<'_>) -> Result<(), SinkError>;
    /// Flushes and closes at the end of the run.
    fn finish(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
    /// Steps already written by an earlier run (resume); asked once, before the run starts.
    fn completed_steps(&self) -> BTreeSet<u64> {
        BTreeSet::new()
    }
}

impl<S: Sink + ?Sized> Sink for Box<S> {
    fn write(&mut self, frame: &OutputFrame<'_>) -> Result<(), SinkError> {
        (**self).write(frame)
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        (**self).finish()
    }
    fn completed_steps(&self) -> BTreeSet<u64> {
        (**self).completed_steps()
    }
}

/// `name.%06d.ext`.
pub fn sequence_file_name(name: &str, step: u64, ext: &str) -> String {
    format!("{name}.{step:06}.{ext}")
}

/// EXR compression choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum ExrCompression {
    /// ZIP, 16 scan lines per block (default).
    #[default]
    Zip,
    /// PIZ wavelet, good for noisy images.
    Piz,
    /// None.
    None,
}

/// Half-float RGB EXR sequence with `framesPerSecond`, Rec.709 `chromaticities` and the
/// per-frame attributes.
pub struct ExrSequenceSink {
    dir: PathBuf,
    name: String,
    compression: ExrCompression,
    fps: f64,
    resume: bool,
}

impl ExrSequenceSink {
    /// Writes `dir/name.%06d.exr` (creating `dir`).
    pub fn new(dir: impl AsRef<Path>, name: &str, fps: f64) -> Result<Self, SinkError> {
        let dir = dir.as_ref().to_path_buf();
        check_name(name)?;
        check_fps(fps)?;
        std::fs::create_dir_all(&dir).map_err(|source| SinkError::Io {
            path: dir.clone(),
            source,
        })?;
        Ok(Self {
            dir,
            name: name.to_string(),
            compression: ExrCompression::Zip,
            fps,
            resume: false,
        })
    }
    /// Chooses the compression.
    pub fn compression(mut self, c: ExrCompression) -> Self {
        self.compression = c;
        self
    }
    /// Skips steps whose file already exists.
    pub fn resume(mut self, on: bool) -> Self {
        self.resume = on;
        self
    }
    /// The path of `step`'s file.
    pub fn path_of(&self, step: u64) -> PathBuf {
        self.dir.join(sequence_file_name(&self.name, step, "exr"))
    }
}

fn check_name(name: &str) -> Result<(), SinkError> {
    if name.is_empty() || name.contains(['/', '\\']) {
        return Err(SinkError::InvalidOption {
            option: "name".into(),
            value: name.into(),
            expected: "a non-empty file name prefix without path separators".into(),
        });
    }
    Ok(())
}

fn check_fps(fps: f64) -> Result<(), SinkError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(SinkError::InvalidOption {
            option: "fps".into(),
            value: fps.to_string(),
            expected: "a positive number".into(),
        });
    }
    Ok(())
}

/// Rec.709 / sRGB primaries and D65 white, as EXR chromaticities.
pub fn rec709_chromaticities() -> exr::meta::attribute::Chromaticities {
    use exr::math::Vec2;
    exr::meta::attribute::Chromaticities {
        red: Vec2(0.64, 0.33),
        green: Vec2(0.30, 0.60),
        blue: Vec2(0.15, 0.06),
        white: Vec2(0.3127, 0.3290),
    }
}

impl Sink for ExrSequenceSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        use exr::meta::attribute::{AttributeValue, Text};
        use exr::prelude::*;
        let path = self.path_of(f.step);
        let img = f.image;
        let (w, h) = (img.width(), img.height());
        let pixels = SpecificChannels::rgb(|p: Vec2<usize>| {
            let [r, g, b] = img.get(p.x(), p.y());
            (f16::from_f32(r), f16::from_f32(g), f16::from_f32(b))
        });
        let mut attrs = LayerAttributes {
            frames_per_second: Some(crate::recording::fps_rational(self.fps)),
            ..Default::default()
        };
        for (name, v) in f.attributes {
            let value = match v {
                AttrValue::Text(s) => AttributeValue::Text(Text::new_or_panic(s)),
                AttrValue::Float(x) => AttributeValue::F32(*x),
                AttrValue::FloatVec(xs) => AttributeValue::Custom {
                    kind: Text::from("floatvector"),
                    bytes: xs.iter().flat_map(|x| x.to_le_bytes()).collect(),
                },
            };
            attrs.other.insert(Text::new_or_panic(name), value);
        }
        let encoding = match self.compression {
            ExrCompression::Zip => Encoding::SMALL_LOSSLESS,
            ExrCompression::Piz => Encoding {
                compression: Compression::PIZ,
                blocks: Blocks::ScanLines,
                line_order: LineOrder::Increasing,
            },
            ExrCompression::None => Encoding::UNCOMPRESSED,
        };
        let layer = Layer::new((w, h), attrs, encoding, pixels);
        let mut image = exr::image::Image::from_layer(layer);
        image.attributes.chromaticities = Some(rec709_chromaticities());
        let step = f.step;
        write_file(&path, |file| {
            image
                .write()
                .to_buffered(file)
                .map_err(|source| SinkError::Exr {
                    path: path.clone(),
                    step,
                    source,
                })
        })
    }

    fn completed_steps(&self) -> BTreeSet<u64> {
        if !self.resume {
            return BTreeSet::new();
        }
        let prefix = format!("{}.", self.name);
        let Ok(rd) = std::fs::read_dir(&self.dir) else {
            return BTreeSet::new();
        };
        rd.filter_map(|e| e.ok())
            .filter_map(|e| {
                let n = e.file_name().into_string().ok()?;
                let digits = n.strip_prefix(&prefix)?.strip_suffix(".exr")?;
                (digits.len() >= 6 && digits.bytes().all(|b| b.is_ascii_digit()))
                    .then(|| digits.parse().ok())
                    .flatten()
            })
            .collect()
    }
}

impl From<io::Error> for SinkError {
    fn from(source: io::Error) -> Self {
        SinkError::Io {
            path: PathBuf::new(),
            source,
        }
    }
}

/// Tone-mapping operator for 8-bit sinks, applied after exposure and before sRGB encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum ToneMap {
    /// Clip to [0, 1].
    #[default]
    Clamp,
    /// Reinhard `x / (1 + x)` per channel.
    Reinhard,
}

impl std::str::FromStr for ToneMap {
    type Err = SinkError;
    fn from_str(s: &str) -> Result<Self, SinkError> {
        match s {
            "clamp" => Ok(ToneMap::Clamp),
            "reinhard" => Ok(ToneMap::Reinhard),
            _ => Err(SinkError::InvalidOption {
                option: "tonemap".into(),
                value: s.into(),
                expected: "`clamp` or `reinhard`".into(),
            }),
        }
    }
}

/// Linear → display: exposure (stops), tone map, piecewise sRGB encode, 8 bits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Display8 {
    /// Tone-mapping operator.
    pub tonemap: ToneMap,
    /// Exposure in stops (multiplies by `2^exposure`).
    pub exposure: f32,
}

impl Default for Display8 {
    fn default() -> Self {
        Self {
            tonemap: ToneMap::Clamp,
            exposure: 0.0,
        }
    }
}

/// Piecewise sRGB encoding of a linear value in [0, 1].
pub fn srgb_encode(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// A [`Display8`] ready to apply: tone map, then a 65536-entry sRGB lookup table.
#[derive(Clone)]
pub struct Encode8 {
    display: Display8,
    scale: f32,
    lut: Vec<u8>,
}

impl Encode8 {
    /// Builds the table.
    pub fn new(display: Display8) -> Self {
        let lut = (0..=65535u32)
            .map(|i| (srgb_encode(i as f32 / 65535.0) * 255.0 + 0.5) as u8)
            .collect();
        Self {
            display,
            scale: display.exposure.exp2(),
            lut,
        }
    }

    /// The settings.
    pub fn display(&self) -> Display8 {
        self.display
    }

    /// One linear sample to 8-bit sRGB (NaN and negatives to 0).
    #[inline]
    pub fn encode(&self, v: f32) -> u8 {
        let x = (v * self.scale).max(0.0);
        let x = match self.display.tonemap {
            ToneMap::Clamp => x.min(1.0),
            ToneMap::Reinhard => x / (1.0 + x),
        };
        self.lut[(x * 65535.0 + 0.5) as usize]
    }

    /// Interleaved 8-bit sRGB of an image.
    pub fn to_rgb8(&self, img: &Image<f32>, out: &mut Vec<u8>) {
        let (w, h) = (img.width(), img.height());
        out.clear();
        out.reserve(w * h * 3);
        match img.layout() {
            Layout::Interleaved => out.extend(img.data().iter().map(|&v| self.encode(v))),
            Layout::Planar => {
                let n = w * h;
                let d = img.data();
                let (r, rest) = d.split_at(n);
                let (g, b) = rest.split_at(n);
                for ((&r, &g), &b) in r.iter().zip(g).zip(b) {
                    out.extend_from_slice(&[self.encode(r), self.encode(g), self.encode(b)]);
                }
            }
        }
    }
}

/// PNG sequence, 8-bit sRGB after a named tone map.
pub struct PngSequenceSink {
    dir: PathBuf,
    name: String,
    display: Encode8,
    buf: Vec<u8>,
}

impl PngSequenceSink {
    /// Writes `dir/name.%06d.png` (creating `dir`).
    pub fn new(dir: impl AsRef<Path>, name: &str, display: Display8) -> Result<Self, SinkError> {
        let dir = dir.as_ref().to_path_buf();
        check_name(name)?;
        if !display.exposure.is_finite() {
            return Err(SinkError::InvalidOption {
                option: "exposure".into(),
                value: display.exposure.to_string(),
                expected: "a finite number of stops".into(),
            });
        }
        std::fs::create_dir_all(&dir).map_err(|source| SinkError::Io {
            path: dir.clone(),
            source,
        })?;
        Ok(Self {
            dir,
            name: name.into(),
            display: Encode8::new(display),
            buf: Vec::new(),
        })
    }
}

impl Sink for PngSequenceSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        let path = self.dir.join(sequence_file_name(&self.name, f.step, "png"));
        self.display.to_rgb8(f.image, &mut self.buf);
        let (w, h) = (f.image.width() as u32, f.image.height() as u32);
        let step = f.step;
        let buf = &self.buf;
        write_file(&path, |file| {
            use image::ImageEncoder;
            image::codecs::png::PngEncoder::new(file)
                .write_image(buf, w, h, image::ExtendedColorType::Rgb8)
                .map_err(|source| SinkError::Png {
                    path: path.clone(),
                    step,
                    source,
                })
        })
    }
}

/// [`write_atomic`] for a sink's output file: I/O errors name the file.
fn write_file(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<(), SinkError>,
) -> Result<(), SinkError> {
    write_atomic(path, write).map_err(|e| match e {
        SinkError::Io { source, .. } => SinkError::Io {
            path: path.to_path_buf(),
            source,
        },
        e => e,
    })
}

/// Y4M chroma layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum Y4mChroma {
    /// Full-resolution chroma (`C444`).
    #[default]
    C444,
    /// 2x2-subsampled chroma, centred (`C420jpeg`); width and height must be even.
    C420Jpeg,
}

/// BT.709 full-range Y'CbCr of sRGB-encoded values in [0, 1].
#[cfg(feature = "v4l2")]
#[inline]
fn ycbcr(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let cb = (b - y) / 1.8556 + 0.5;
    let cr = (r - y) / 1.5748 + 0.5;
    (y, cb, cr)
}

/// Full-range BT.709 Y'CbCr of one 8-bit sRGB pixel, fixed point (within 1 code of the float
/// formula).
#[inline]
fn ycbcr8(r: u8, g: u8, b: u8) -> (u8, i32, i32) {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let y = (54 * r + 183 * g + 19 * b + 128) >> 8;
    let cb = ((b - y) * 138 + 128) >> 8;
    let cr = ((r - y) * 163 + 128) >> 8;
    (y.clamp(0, 255) as u8, cb, cr)
}

#[inline]
fn chroma8(c: i32) -> u8 {
    (c + 128).clamp(0, 255) as u8
}

/// Converts one frame to Y'CbCr planes (full range, BT.709) after the display transform.
fn to_ycbcr_planes(
    display: &Encode8,
    img: &Image<f32>,
    chroma: Y4mChroma,
    rgb: &mut Vec<u8>,
    out: &mut Vec<u8>,
) {
    display.to_rgb8(img, rgb);
    let (w, h) = (img.width(), img.height());
    out.clear();
    let px = |i: usize| ycbcr8(rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);
    match chroma {
        Y4mChroma::C444 => {
            out.resize(w * h * 3, 0);
            let (yp, rest) = out.split_at_mut(w * h);
            let (cbp, crp) = rest.split_at_mut(w * h);
            for (i, ((y, cb), cr)) in yp
                .iter_mut()
                .zip(cbp.iter_mut())
                .zip(crp.iter_mut())
                .enumerate()
            {
                let (py, pb, pr) = px(i);
                *y = py;
                *cb = chroma8(pb);
                *cr = chroma8(pr);
            }
        }
        Y4mChroma::C420Jpeg => {
            let (cw, ch) = (w / 2, h / 2);
            out.resize(w * h + 2 * cw * ch, 0);
            let (yp, rest) = out.split_at_mut(w * h);
            let (cbp, crp) = rest.split_at_mut(cw * ch);
            for (i, y) in yp.iter_mut().enumerate() {
                *y = px(i).0;
            }
            for cy in 0..ch {
                for cx in 0..cw {
                    let (mut cb, mut cr) = (0, 0);
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let (_, b, r) = px((2 * cy + dy) * w + 2 * cx + dx);
                        cb += b;
                        cr += r;
                    }
                    cbp[cy * cw + cx] = chroma8((cb + 2) >> 2);
                    crp[cy * cw + cx] = chroma8((cr + 2) >> 2);
                }
            }
        }
    }
}

/// YUV4MPEG2 stream to a file or stdout (`-`), e.g. `relume process … --sink y4m:- | ffplay -`.
/// Full-range BT.709 (`XCOLORRANGE=FULL`), frame rate from the step rate.
pub struct Y4mSink {
    path: PathBuf,
    out: Box<dyn Write + Send>,
    fps: f64,
    chroma: Y4mChroma,
    display: Encode8,
    size: Option<(usize, usize)>,
    rgb: Vec<u8>,
    planes: Vec<u8>,
}

impl Y4mSink {
    /// Writes to `path`, or stdout for `-`. `fps` is the output (step) rate.
    pub fn new(
        path: impl AsRef<Path>,
        fps: f64,
        chroma: Y4mChroma,
        display: Display8,
    ) -> Result<Self, SinkError> {
        check_fps(fps)?;
        let path = path.as_ref().to_path_buf();
        let out: Box<dyn Write + Send> = if path.as_os_str() == "-" {
            Box::new(io::BufWriter::with_capacity(1 << 20, io::stdout()))
        } else {
            let f = std::fs::File::create(&path).map_err(|source| SinkError::Io {
                path: path.clone(),
                source,
            })?;
            Box::new(io::BufWriter::with_capacity(1 << 20, f))
        };
        Ok(Self::to_writer(path, out, fps, chroma, display))
    }

    /// Writes to any writer (`name` is used in error messages).
    pub fn to_writer(
        name: impl Into<PathBuf>,
        out: Box<dyn Write + Send>,
        fps: f64,
        chroma: Y4mChroma,
        display: Display8,
    ) -> Self {
        Self {
            path: name.into(),
            out,
            fps,
            chroma,
            display: Encode8::new(display),
            size: None,
            rgb: Vec::new(),
            planes: Vec::new(),
        }
    }
}

impl Sink for Y4mSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        let (w, h) = (f.image.width(), f.image.height());
        let io_err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| SinkError::Io { path, source }
        };
        match self.size {
            None => {
                if self.chroma == Y4mChroma::C420Jpeg && (w % 2 == 1 || h % 2 == 1) {
                    return Err(SinkError::InvalidOption {
                        option: "y4m chroma".into(),
                        value: format!("C420jpeg at {w}x{h}"),
                        expected: "even width and height for 4:2:0, or C444".into(),
                    });
                }
                let (num, den) = crate::recording::fps_rational(self.fps);
                let c = match self.chroma {
                    Y4mChroma::C444 => "C444",
                    Y4mChroma::C420Jpeg => "C420jpeg",
                };
                writeln!(
                    self.out,
                    "YUV4MPEG2 W{w} H{h} F{num}:{den} Ip A1:1 {c} XCOLORRANGE=FULL"
                )
                .map_err(io_err(&self.path))?;
                self.size = Some((w, h));
            }
            Some(s) if s != (w, h) => {
                return Err(SinkError::SizeChanged {
                    path: self.path.clone(),
                    step: f.step,
                    expected: s,
                    found: (w, h),
                })
            }
            Some(_) => {}
        }
        to_ycbcr_planes(
            &self.display,
            f.image,
            self.chroma,
            &mut self.rgb,
            &mut self.planes,
        );
        // Flushed per frame: a write error (a full disk, a closed pipe) is reported at the frame it
        // hits, and a frame counted as written has left the buffer.
        self.out
            .write_all(b"FRAME\n")
            .and_then(|_| self.out.write_all(&self.planes))
            .and_then(|_| self.out.flush())
            .map_err(io_err(&self.path))
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        let path = self.path.clone();
        self.out
            .flush()
            .map_err(|source| SinkError::Io { path, source })
    }
}

/// A frame kept by [`CollectSink`].
#[derive(Debug, Clone)]
pub struct Collected {
    /// Step.
    pub step: u64,
    /// Output sequence number.
    pub sequence: u64,
    /// Step time.
    pub timestamp: f64,
    /// The image (only if the sink keeps images).
    pub image: Option<Image<f32>>,
    /// The attributes.
    pub attributes: Vec<(String, AttrValue)>,
}

/// Keeps what it is given, in memory, behind a shared handle.
#[derive(Clone, Default)]
pub struct CollectSink {
    /// The frames written so far.
    pub frames: Arc<Mutex<Vec<Collected>>>,
    keep_images: bool,
}

impl CollectSink {
    /// A collector; `keep_images` copies every image (use for small frames).
    pub fn new(keep_images: bool) -> Self {
        Self {
            frames: Default::default(),
            keep_images,
        }
    }
}

impl Sink for CollectSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        let image = self.keep_images.then(|| {
            let mut c = Image::new(f.image.width(), f.image.height(), f.image.layout());
            c.data_mut().copy_from_slice(f.image.data());
            c
        });
        self.frames
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(Collected {
                step: f.step,
                sequence: f.sequence,
                timestamp: f.timestamp,
                image,
                attributes: f.attributes.to_vec(),
            });
        Ok(())
    }
}

/// Opens a sink from a spec: `exr:DIR` or `exr:DIR/NAME.%06d.exr` (ZIP; `exr-piz:` for PIZ),
/// `png:DIR` or `png:DIR/NAME.%06d.png`,
/// `y4m:FILE` (`y4m:-` for stdout; `y4m420:` for C420jpeg), `v4l2:DEVICE` (feature `v4l2`).
/// `NAME` defaults to `frame`. `fps` is the output (step) rate.
pub fn open_sink(
    spec: &str,
    fps: f64,
    display: Display8,
    resume: bool,
) -> Result<Box<dyn Sink>, SinkError> {
    let bad = || SinkError::InvalidOption {
        option: "sink".into(),
        value: spec.into(),
        expected: "exr:DIR[/NAME.%06d.exr], exr-piz:…, png:DIR[/NAME.%06d.png], y4m:FILE|-, \
                   y4m420:FILE|-, or v4l2:DEVICE"
            .into(),
    };
    let (kind, arg) = spec.split_once(':').ok_or_else(bad)?;
    if arg.is_empty() {
        return Err(bad());
    }
    // `DIR` (files `DIR/frame.%06d.EXT`) or a pattern `DIR/NAME.%06d.EXT`.
    let dir_name = |arg: &str| -> (PathBuf, String) {
        let p = Path::new(arg);
        match p.file_name().map(|n| n.to_string_lossy().into_owned()) {
            Some(n) if n.contains(".%06d") => (
                p.parent()
                    .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
                n[..n.find(".%06d").unwrap_or(0)].to_string(),
            ),
            _ => (p.to_path_buf(), "frame".into()),
        }
    };
    match kind {
        "exr" | "exr-piz" => {
            let (dir, name) = dir_name(arg);
            let c = if kind == "exr" {
                ExrCompression::Zip
            } else {
                ExrCompression::Piz
            };
            Ok(Box::new(
                ExrSequenceSink::new(dir, &name, fps)?
                    .compression(c)
                    .resume(resume),
            ))
        }
        "png" => {
            let (dir, name) = dir_name(arg);
            Ok(Box::new(PngSequenceSink::new(dir, &name, display)?))
        }
        "y4m" => Ok(Box::new(Y4mSink::new(arg, fps, Y4mChroma::C444, display)?)),
        "y4m420" => Ok(Box::new(Y4mSink::new(
            arg,
            fps,
            Y4mChroma::C420Jpeg,
            display,
        )?)),
        #[cfg(feature = "v4l2")]
        "v4l2" => Ok(Box::new(v4l2_out::V4l2LoopbackSink::new(arg, display)?)),
        #[cfg(not(feature = "v4l2"))]
        "v4l2" => Err(SinkError::Device {
            device: arg.into(),
            message: "V4L2 output needs relume built with `--features v4l2`".into(),
        }),
        _ => Err(bad()),
    }
}

#[cfg(feature = "v4l2")]
pub use v4l2_out::V4l2LoopbackSink;

#[cfg(feature = "v4l2")]
mod v4l2_out {
    //! V4L2 loopback output (YUYV, BT.709 limited range), format set before the first frame.
    use super::*;
    use v4l::video::Output;

    /// Writes frames to a v4l2loopback device (`/dev/videoN` opened as an output).
    pub struct V4l2LoopbackSink {
        device: String,
        dev: Option<v4l::Device>,
        file: Option<std::fs::File>,
        display: Encode8,
        size: Option<(usize, usize)>,
        rgb: Vec<u8>,
        yuyv: Vec<u8>,
    }

    impl V4l2LoopbackSink {
        /// Checks that `device` exists and is a video output device.
        pub fn new(device: &str, display: Display8) -> Result<Self, SinkError> {
            let err = |message: String| SinkError::Device {
                device: device.into(),
                message,
            };
            if !Path::new(device).exists() {
                return Err(err(
                    "no such device; load v4l2loopback (modprobe v4l2loopback) \
                                or pass the right /dev/videoN"
                        .into(),
                ));
            }
            let dev =
                v4l::Device::with_path(device).map_err(|e| err(format!("cannot open: {e}")))?;
            let caps = dev
                .query_caps()
                .map_err(|e| err(format!("cannot query capabilities: {e}")))?;
            if !caps
                .capabilities
                .contains(v4l::capability::Flags::VIDEO_OUTPUT)
            {
                return Err(err(format!(
                    "`{}` is not a video output device (capabilities: {}); use a v4l2loopback device",
                    caps.card, caps.capabilities
                )));
            }
            Ok(Self {
                device: device.into(),
                dev: Some(dev),
                file: None,
                display: Encode8::new(display),
                size: None,
                rgb: Vec::new(),
                yuyv: Vec::new(),
            })
        }
    }

    impl Sink for V4l2LoopbackSink {
        fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
            let (w, h) = (f.image.width(), f.image.height());
            let err = |message: String| SinkError::Device {
                device: self.device.clone(),
                message,
            };
            match self.size {
                None => {
                    if w % 2 == 1 {
                        return Err(err(format!(
                            "YUYV needs an even width, the frame is {w} wide"
                        )));
                    }
                    let dev = self
                        .dev
                        .as_ref()
                        .expect("device open until the first frame");
                    let fmt = v4l::Format::new(w as u32, h as u32, v4l::FourCC::new(b"YUYV"));
                    let got = Output::set_format(dev, &fmt)
                        .map_err(|e| err(format!("cannot set YUYV {w}x{h}: {e}")))?;
                    if got.width as usize != w || got.height as usize != h {
                        return Err(err(format!(
                            "device accepted {}x{} instead of {w}x{h}",
                            got.width, got.height
                        )));
                    }
                    self.file = Some(
                        std::fs::OpenOptions::new()
                            .write(true)
                            .open(&self.device)
                            .map_err(|e| err(format!("cannot open for writing: {e}")))?,
                    );
                    self.size = Some((w, h));
                }
                Some(s) if s != (w, h) => {
                    return Err(SinkError::SizeChanged {
                        path: PathBuf::from(&self.device),
                        step: f.step,
                        expected: s,
                        found: (w, h),
                    })
                }
                Some(_) => {}
            }
            self.display.to_rgb8(f.image, &mut self.rgb);
            self.yuyv.clear();
            let lim = |y: f32, c: bool| -> u8 {
                if c {
                    (16.0 + 224.0 * y + 0.5).clamp(0.0, 255.0) as u8
                } else {
                    (16.0 + 219.0 * y + 0.5).clamp(0.0, 255.0) as u8
                }
            };
            for px in self.rgb.chunks_exact(6) {
                let a = ycbcr(
                    px[0] as f32 / 255.0,
                    px[1] as f32 / 255.0,
                    px[2] as f32 / 255.0,
                );
                let b = ycbcr(
                    px[3] as f32 / 255.0,
                    px[4] as f32 / 255.0,
                    px[5] as f32 / 255.0,
                );
                self.yuyv.extend_from_slice(&[
                    lim(a.0, false),
                    lim(0.5 * (a.1 + b.1), true),
                    lim(b.0, false),
                    lim(0.5 * (a.2 + b.2), true),
                ]);
            }
            let device = self.device.clone();
            self.file
                .as_mut()
                .expect("opened at the first frame")
                .write_all(&self.yuyv)
                .map_err(|e| SinkError::Device {
                    device,
                    message: format!("write failed: {e}"),
                })
        }
    }
}
pub use crate::sinkspec_tmp::SinkSpec;
