//! The camera between decoder and demuxer: a run file's `[camera]` settings ([`CameraSettings`])
//! and the converter built from them for one capture's format ([`Camera`]).
//!
//! Code values become scene-linear Rec.709 in `relume_color::camera`: black and white levels in
//! code values (defaults 0 and the format's maximum), the transfer (linear, sRGB, Rec.709 or a 1D
//! LUT), a 3×3 matrix or white-balance gains, and a linear scale. A raw Bayer frame is demosaiced
//! first (Malvar–He–Cutler, `relume_color::demosaic`): the filters sum to one, so demosaicing code
//! values commutes with the affine level mapping. Saturated pixels (a code at or above the white
//! level) are counted per frame.

use crate::decode::RawFrame;
use crate::IngestError;
use relume_color::camera::{CameraModel, Lut1d, Transfer};
use relume_color::demosaic::{demosaic_mhc, CfaPattern};
use std::path::{Path, PathBuf};

/// The transfer of a capture's code values, as the run file names it.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum TransferSetting {
    /// Linear code values (raw, scene-linear exports).
    #[default]
    Linear,
    /// The sRGB curve.
    Srgb,
    /// The BT.709 camera curve.
    Rec709,
    /// A 1D LUT file (`.cube` or `.spi1d`) from code (normalised to [0, 1]) to linear.
    Lut(PathBuf),
}

impl TransferSetting {
    /// Parses `linear`, `srgb`, `rec709`, or a path ending in `.cube` / `.spi1d`.
    ///
    /// # Errors
    /// Anything else, with the allowed forms.
    pub fn parse(s: &str) -> Result<Self, String> {
        Ok(match s {
            "linear" => Self::Linear,
            "srgb" => Self::Srgb,
            "rec709" => Self::Rec709,
            p if p.ends_with(".cube") || p.ends_with(".spi1d") => Self::Lut(p.into()),
            other => {
                return Err(format!(
                    "transfer `{other}`: allowed \"linear\", \"srgb\", \"rec709\" or a LUT file (.cube, .spi1d)"
                ))
            }
        })
    }
}

/// How camera RGB becomes Rec.709 RGB.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum ColorSetting {
    /// The camera's RGB is Rec.709 already.
    #[default]
    Identity,
    /// A 3×3 matrix, rows are the output channels.
    Matrix([[f32; 3]; 3]),
    /// White-balance gains per channel (a diagonal matrix).
    Gains([f32; 3]),
}

/// A run file's `[camera]`: plain data, checked when the capture's format is known.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSettings {
    /// Code value of black (default 0).
    pub black_level: Option<f32>,
    /// Code value of the sensor's clip (default: the format's maximum code).
    pub white_level: Option<f32>,
    /// A linear multiplier after the transfer, into the units of the user's choice.
    pub scale: f32,
    /// The transfer.
    pub transfer: TransferSetting,
    /// Camera RGB to Rec.709.
    pub color: ColorSetting,
    /// A raw Bayer mosaic's colour-filter pattern; `None` for RGB and mono frames.
    pub bayer: Option<CfaPattern>,
}

impl Default for CameraSettings {
    fn default() -> Self {
        Self {
            black_level: None,
            white_level: None,
            scale: 1.0,
            transfer: TransferSetting::Linear,
            color: ColorSetting::Identity,
            bayer: None,
        }
    }
}

/// The converter for one capture: the settings with the transfer loaded, and the model built for
/// the capture's format by [`Camera::fit_format`] (its first frame).
#[derive(Clone)]
pub struct Camera {
    settings: CameraSettings,
    transfer: Transfer,
    model: Option<CameraModel>,
    channels: usize,
    planar: Vec<f32>,
}

impl Camera {
    /// Loads the LUT (if any) and keeps the settings.
    ///
    /// # Errors
    /// The LUT cannot be read, does not parse, or is not monotone (the error names the file and
    /// the line).
    pub fn new(settings: CameraSettings) -> Result<Self, IngestError> {
        let transfer = match &settings.transfer {
            TransferSetting::Linear => Transfer::Linear,
            TransferSetting::Srgb => Transfer::Srgb,
            TransferSetting::Rec709 => Transfer::Rec709,
            TransferSetting::Lut(p) => Transfer::Lut(Lut1d::load(p).map_err(camera_err)?),
        };
        Ok(Self {
            settings,
            transfer,
            model: None,
            channels: 0,
            planar: Vec::new(),
        })
    }

    /// Builds the model for the capture whose first frame (from `path`) is `raw`: the white level
    /// defaults to its format's maximum code (for floating-point samples, 1.0 as the unit, with
    /// no clip).
    ///
    /// # Errors
    /// A Bayer pattern given for an RGB file, black ≥ white, or a setting the model refuses.
    pub fn fit_format(&mut self, path: &Path, raw: &RawFrame) -> Result<(), IngestError> {
        let s = &self.settings;
        if let (Some(p), 3) = (s.bayer, raw.channels) {
            return Err(IngestError::Camera {
                message: format!(
                    "{}: `bayer = \"{p}\"` is for a raw mosaic (one channel), and this file has RGB; remove `bayer`",
                    path.display()
                ),
            });
        }
        let black = s.black_level.unwrap_or(0.0);
        let white = s.white_level.unwrap_or_else(|| raw.max_code());
        let matrix = match s.color {
            ColorSetting::Identity => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            ColorSetting::Matrix(m) => m,
            ColorSetting::Gains([r, g, b]) => [[r, 0.0, 0.0], [0.0, g, 0.0], [0.0, 0.0, b]],
        };
        if s.bayer.is_some() && (raw.width < 2 || raw.height < 2) {
            return Err(IngestError::Camera {
                message: format!(
                    "{}: a {}x{} mosaic is too small to demosaic (2x2 at least)",
                    path.display(),
                    raw.width,
                    raw.height
                ),
            });
        }
        let mut model = CameraModel::new(black, white, s.scale, self.transfer.clone())
            .and_then(|m| m.with_matrix(matrix))
            .map_err(|e| IngestError::Camera {
                message: format!("{}: [camera]: {e}", path.display()),
            })?;
        if raw.bits == 0 && s.white_level.is_none() {
            // Floating-point samples are linear light already: 1.0 is the unit, not a clip.
            model = model.without_clip();
        }
        self.model = Some(model);
        self.channels = raw.channels;
        Ok(())
    }

    /// Converts `raw` into planar linear RGB `out` (`width·height·3`); returns the saturated
    /// pixels.
    ///
    /// # Errors
    /// The frame has another channel count than the capture's first.
    ///
    /// # Panics
    /// Before [`Camera::fit_format`], or when `out` has the wrong length.
    pub fn convert(&mut self, raw: &RawFrame, out: &mut [half::f16]) -> Result<usize, IngestError> {
        let model = self.model.as_ref().expect("Camera::fit_format first");
        if raw.channels != self.channels {
            return Err(IngestError::Camera {
                message: format!(
                    "a frame with {} channels in a capture of {}",
                    raw.channels, self.channels
                ),
            });
        }
        let converted = match self.settings.bayer {
            Some(p) => {
                self.planar.resize(raw.width * raw.height * 3, 0.0);
                demosaic_mhc(&raw.code, raw.width, raw.height, p, &mut self.planar);
                // Saturation is a property of the measured samples, before interpolation.
                let white = model.white_level();
                let saturated = raw.code.iter().filter(|&&c| c >= white).count();
                model.convert_planar(&self.planar, out).map(|_| saturated)
            }
            None if raw.planar && raw.channels == 3 => model.convert_planar(&raw.code, out),
            None => model.convert(&raw.code, raw.channels, out),
        };
        converted.map_err(camera_err)
    }
}

fn camera_err(e: relume_color::camera::CameraError) -> IngestError {
    IngestError::Camera {
        message: e.to_string(),
    }
}
