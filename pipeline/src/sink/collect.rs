//! The in-memory collector sink, for tests and tools: keeps every frame (optionally its image)
//! behind a shared handle.

use super::{AttrValue, OutputFrame, Sink, SinkError};
use crate::image::Image;
use std::sync::{Arc, Mutex};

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
