//! The V4L2 loopback sink (feature `v4l2`): YUYV, BT.709 limited range, format set before the
//! first frame.

use super::{Display8, Encode8, OutputFrame, Sink, SinkError};
use std::io::Write;
use std::path::{Path, PathBuf};

use v4l::video::Output;

/// Writes frames to a v4l2loopback device (`/dev/videoN` opened as an output).
pub struct V4l2LoopbackSink {
    device: String,
    dev: Option<v4l::Device>,
    file: Option<std::fs::File>,
    display: Encode8,
    size: Option<(usize, usize)>,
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
        let dev = v4l::Device::with_path(device).map_err(|e| err(format!("cannot open: {e}")))?;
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
        super::ycbcr::yuyv(&self.display, f.image, &mut self.yuyv);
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
