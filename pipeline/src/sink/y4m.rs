//! The YUV4MPEG2 sink: full-range BT.709 Y'CbCr (4:4:4 or 4:2:0) to a file or stdout, after the
//! display transform (one row-parallel pass, `ycbcr.rs`), flushed per frame so a write error is reported at the frame it hits.

use super::{check_fps, Display8, Encode8, EncodedFrame, OutputFrame, Sink, SinkError};
use crate::image::Image;
use serde::Serialize;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Y4M chroma layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum Y4mChroma {
    /// Full-resolution chroma (`C444`).
    #[default]
    C444,
    /// 2x2-subsampled chroma, centred (`C420jpeg`); width and height must be even.
    C420Jpeg,
}

/// Converts one frame to Y'CbCr planes (full range, BT.709) after the display transform, in one
/// row-parallel pass (the sink's own encode; public for benchmarks and error measurements).
pub fn to_ycbcr_planes(display: &Encode8, img: &Image<f32>, chroma: Y4mChroma, out: &mut Vec<u8>) {
    match chroma {
        Y4mChroma::C444 => super::ycbcr::planes_444(display, img, out),
        Y4mChroma::C420Jpeg => super::ycbcr::planes_420(display, img, out),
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
            planes: Vec::new(),
        }
    }
}

impl Y4mSink {
    /// Writes the stream header at the first frame; refuses a frame of another size.
    fn start(&mut self, step: u64, w: usize, h: usize) -> Result<(), SinkError> {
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
                .map_err(|source| SinkError::Io {
                    path: self.path.clone(),
                    source,
                })?;
                self.size = Some((w, h));
                Ok(())
            }
            Some(s) if s != (w, h) => Err(SinkError::SizeChanged {
                path: self.path.clone(),
                step,
                expected: s,
                found: (w, h),
            }),
            Some(_) => Ok(()),
        }
    }

    /// One `FRAME` with its planes, flushed: a write error (a full disk, a closed pipe) is
    /// reported at the frame it hits, and a frame counted as written has left the buffer.
    fn put_frame(out: &mut dyn Write, path: &Path, planes: &[u8]) -> Result<(), SinkError> {
        out.write_all(b"FRAME\n")
            .and_then(|_| out.write_all(planes))
            .and_then(|_| out.flush())
            .map_err(|source| SinkError::Io {
                path: path.to_path_buf(),
                source,
            })
    }
}

impl Sink for Y4mSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        self.start(f.step, f.image.width(), f.image.height())?;
        to_ycbcr_planes(&self.display, f.image, self.chroma, &mut self.planes);
        Self::put_frame(self.out.as_mut(), &self.path, &self.planes)
    }

    fn takes_ycc420(&self) -> Option<Display8> {
        (self.chroma == Y4mChroma::C420Jpeg).then(|| self.display.display())
    }

    fn write_ycc420(&mut self, f: &EncodedFrame<'_>) -> Result<(), SinkError> {
        let (w, h) = (f.width, f.height);
        if self.chroma != Y4mChroma::C420Jpeg || f.planes.len() != w * h + 2 * (w / 2) * (h / 2) {
            return Err(SinkError::Other {
                step: f.step,
                message: format!(
                    "{}: 4:2:0 planes of {} bytes for {w}x{h} into a {:?} stream",
                    self.path.display(),
                    f.planes.len(),
                    self.chroma
                ),
            });
        }
        self.start(f.step, w, h)?;
        Self::put_frame(self.out.as_mut(), &self.path, f.planes)
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        let path = self.path.clone();
        self.out
            .flush()
            .map_err(|source| SinkError::Io { path, source })
    }
}
