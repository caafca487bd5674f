//! The YUV4MPEG2 sink: full-range BT.709 Y'CbCr (4:4:4 or 4:2:0) to a file or stdout, after the
//! display transform, flushed per frame so a write error is reported at the frame it hits.

use super::{check_fps, Display8, Encode8, OutputFrame, Sink, SinkError};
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
