//! Sources driven by caller code: a closure called for every frame ([`FnSource`], e.g. relume's
//! simulator rendering each frame on demand) or any iterator of frames ([`from_iter`]).

use super::{Source, SourceError, SourceInfo};
use crate::frame::FrameMeta;
use crate::image::Frame;

/// A source driven by a closure (e.g. relume's simulator rendering each frame on demand).
pub struct FnSource<F> {
    info: SourceInfo,
    next: F,
}

impl<F> FnSource<F>
where
    F: FnMut() -> Result<Option<(FrameMeta, Frame)>, SourceError> + Send,
{
    /// `next` is called for every frame until it returns `Ok(None)`.
    pub fn new(info: SourceInfo, next: F) -> Self {
        Self { info, next }
    }
}

impl<F> Source for FnSource<F>
where
    F: FnMut() -> Result<Option<(FrameMeta, Frame)>, SourceError> + Send,
{
    fn info(&self) -> SourceInfo {
        self.info.clone()
    }
    fn next_frame(&mut self) -> Result<Option<(FrameMeta, Frame)>, SourceError> {
        (self.next)()
    }
}

/// A source over any iterator of frames.
pub fn from_iter<I>(
    info: SourceInfo,
    iter: I,
) -> FnSource<impl FnMut() -> Result<Option<(FrameMeta, Frame)>, SourceError> + Send>
where
    I: IntoIterator<Item = (FrameMeta, Frame)>,
    I::IntoIter: Send,
{
    let mut it = iter.into_iter();
    FnSource::new(info, move || Ok(it.next()))
}
