//! The PNG sequence sink: 8-bit sRGB files `DIR/NAME.%06d.png` after the display transform, each
//! written atomically.

use super::{
    check_name, sequence_file_name, to_rgb8, write_file, Display8, Encode8, OutputFrame, Sink,
    SinkError,
};
use std::path::{Path, PathBuf};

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
        to_rgb8(&self.display, f.image, &mut self.buf);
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
