//! Linear RGB images of the simulator, with EXR (float) and PNG (sRGB-encoded, tone-mapped by a named
//! exposure) writers and the error metrics used by `relume eval`.

use crate::stage::ConfigError as SimError;
use std::path::Path;

/// A linear, scene-referred RGB image, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major pixels.
    pub data: Vec<[f32; 3]>,
}

impl Image {
    /// A black image.
    #[must_use]
    pub fn black(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![[0.0; 3]; width * height],
        }
    }

    /// Pixel at (`x`, `y`).
    #[must_use]
    pub fn get(&self, x: usize, y: usize) -> [f32; 3] {
        self.data[y * self.width + x]
    }

    /// `self += s * other`.
    pub fn add_scaled(&mut self, other: &Image, s: [f32; 3]) {
        for (a, b) in self.data.iter_mut().zip(&other.data) {
            for k in 0..3 {
                a[k] += s[k] * b[k];
            }
        }
    }

    /// Mean Rec.709 luminance.
    #[must_use]
    pub fn mean_luminance(&self) -> f64 {
        self.data
            .iter()
            .map(|p| f64::from(crate::envmap::luminance(*p)))
            .sum::<f64>()
            / self.data.len().max(1) as f64
    }

    /// Writes a float RGB OpenEXR file.
    ///
    /// # Errors
    /// If the file cannot be written.
    pub fn write_exr(&self, path: &Path) -> Result<(), SimError> {
        let w = self.width;
        exr::prelude::write_rgb_file(path, self.width, self.height, |x, y| {
            let p = self.data[y * w + x];
            (p[0], p[1], p[2])
        })
        .map_err(|e| SimError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Reads a float RGB OpenEXR file written by [`Image::write_exr`] (or any RGB EXR).
    ///
    /// # Errors
    /// If the file cannot be read or has no RGB channels.
    pub fn read_exr(path: &Path) -> Result<Self, SimError> {
        use exr::prelude::*;
        let img = read_first_rgba_layer_from_file(
            path,
            |res, _| {
                (
                    res.width(),
                    res.height(),
                    vec![[0.0f32; 3]; res.width() * res.height()],
                )
            },
            |(w, _h, data), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                data[pos.y() * *w + pos.x()] = [r, g, b];
            },
        )
        .map_err(|e| SimError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let (width, height, data) = img.layer_data.channel_data.pixels;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// 8-bit sRGB encoding after scaling by `exposure` and clamping (the only place the simulator
    /// tone-maps).
    #[must_use]
    pub(crate) fn to_srgb8(&self, exposure: f32) -> Vec<u8> {
        let enc = |v: f32| {
            let v = (v * exposure).clamp(0.0, 1.0);
            let s = if v <= 0.003_130_8 {
                12.92 * v
            } else {
                1.055 * v.powf(1.0 / 2.4) - 0.055
            };
            (s * 255.0 + 0.5) as u8
        };
        self.data
            .iter()
            .flat_map(|p| [enc(p[0]), enc(p[1]), enc(p[2])])
            .collect()
    }

    /// Writes several images side by side as one sRGB PNG (same height required; shorter ones are
    /// padded black).
    ///
    /// # Errors
    /// If the file cannot be written.
    pub fn write_png_row(images: &[&Image], exposure: f32, path: &Path) -> Result<(), SimError> {
        let h = images.iter().map(|i| i.height).max().unwrap_or(0);
        let w: usize = images.iter().map(|i| i.width).sum();
        let mut buf = vec![0u8; w * h * 3];
        let mut x0 = 0;
        for img in images {
            let enc = img.to_srgb8(exposure);
            for y in 0..img.height {
                let src = &enc[y * img.width * 3..(y + 1) * img.width * 3];
                let dst = (y * w + x0) * 3;
                buf[dst..dst + src.len()].copy_from_slice(src);
            }
            x0 += img.width;
        }
        image::save_buffer(
            path,
            &buf,
            w as u32,
            h as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| SimError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }
}

/// Relative RMSE: `sqrt(Σ|a-b|² / Σ|b|²)` over all pixels and channels (`b` = reference).
#[must_use]
pub fn relative_rmse(a: &Image, reference: &Image) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (p, q) in a.data.iter().zip(&reference.data) {
        for k in 0..3 {
            let d = f64::from(p[k]) - f64::from(q[k]);
            num += d * d;
            den += f64::from(q[k]) * f64::from(q[k]);
        }
    }
    if den > 0.0 {
        (num / den).sqrt()
    } else {
        num.sqrt()
    }
}

/// PSNR in dB with the reference's maximum value as the peak.
#[must_use]
pub fn psnr(a: &Image, reference: &Image) -> f64 {
    let mut mse = 0.0f64;
    let mut peak = 0.0f64;
    for (p, q) in a.data.iter().zip(&reference.data) {
        for k in 0..3 {
            let d = f64::from(p[k]) - f64::from(q[k]);
            mse += d * d;
            peak = peak.max(f64::from(q[k]));
        }
    }
    mse /= (a.data.len() * 3).max(1) as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (peak * peak / mse).log10()
    }
}
