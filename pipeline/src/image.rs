//! RGB image buffers (f32 or f16, planar or interleaved) and a recycling buffer pool.
//!
//! Every buffer in the pipeline has three channels (R, G, B, linear Rec.709). A buffer knows its
//! [`Layout`]: `Planar` stores the whole R plane, then G, then B (what the relight kernels and the
//! fast-replay recording want); `Interleaved` stores `RGBRGB…` (what encoders want).
//!
//! Steady streaming must not allocate per frame. A [`BufferPool`] hands out [`Image`]s whose
//! sample vector goes back to the pool when the image is dropped (also when the last `Arc` to a
//! frame in a basis set goes away). The pool counts what it does ([`PoolStats`]), and tests check
//! that, after warm-up, `allocations` stops growing.
//!
//! A frame may carry its 4:2:0 detail form ([`DetailForm`], `image/detail.rs`; the conversion is
//! `relume_color`'s [`detail_form_into`]), converted once when it arrives; any change to the
//! frame's samples drops it.

mod detail;
pub use detail::{DetailForm, PooledVec, VecPool};
pub use relume_color::detail::{detail_form_into, LUMA};

use half::f16;
use std::fmt;
use std::sync::{Arc, Mutex};

/// A sample type an [`Image`] can hold.
pub trait Sample:
    Copy + Default + Send + Sync + PartialEq + fmt::Debug + bytemuck::Pod + 'static
{
    /// Converts to `f32`.
    fn to_f32(self) -> f32;
    /// Converts from `f32` (rounding to nearest for `f16`).
    fn from_f32(v: f32) -> Self;
    /// Converts `src` into `dst` (equal lengths), the same values as [`Sample::to_f32`]
    /// (F16C-vectorised for `f16` where the CPU has it).
    fn slice_to_f32(src: &[Self], dst: &mut [f32]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = s.to_f32();
        }
    }
}

impl Sample for f32 {
    #[inline]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline]
    fn from_f32(v: f32) -> Self {
        v
    }
}

impl Sample for f16 {
    #[inline]
    fn to_f32(self) -> f32 {
        f16::to_f32(self)
    }
    #[inline]
    fn from_f32(v: f32) -> Self {
        f16::from_f32(v)
    }
    fn slice_to_f32(src: &[Self], dst: &mut [f32]) {
        use half::slice::HalfFloatSliceExt;
        src.convert_to_f32_slice(dst);
    }
}

/// How the three channels are laid out in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `RRR…GGG…BBB…`, each plane `width*height` samples, rows top to bottom.
    Planar,
    /// `RGBRGB…`, rows top to bottom.
    Interleaved,
}

/// Number of channels of every image in the pipeline.
pub const CHANNELS: usize = 3;

/// Bytes an image can view without copying (a memory-mapped recording file).
pub type SharedBytes = Arc<dyn AsRef<[u8]> + Send + Sync>;

/// An RGB image. Its sample vector returns to its pool (if any) on drop. An image made by
/// [`Image::from_shared`] views samples it does not own (the fast replay's memory map) and copies
/// them only when first written.
pub struct Image<T: Sample> {
    width: usize,
    height: usize,
    layout: Layout,
    data: Vec<T>,
    /// Samples viewed in place (`data` is empty then): the bytes and where the samples start.
    view: Option<(SharedBytes, usize)>,
    pool: Option<Arc<PoolInner<T>>>,
    /// The frame's detail form, if converted (dropped by every mutation of `data`).
    detail: Option<Box<DetailForm>>,
}

/// The frame type that flows from sources through the demuxer: half-float, usually planar.
pub type Frame = Image<f16>;

impl<T: Sample> Image<T> {
    /// A zero-filled image that belongs to no pool.
    pub fn new(width: usize, height: usize, layout: Layout) -> Self {
        Self {
            width,
            height,
            layout,
            data: vec![T::default(); width * height * CHANNELS],
            view: None,
            pool: None,
            detail: None,
        }
    }

    /// An image that views `width·height·3` samples of `bytes` from byte `start` in place, in
    /// native byte order, without copying (zero-copy replay from a memory map). The first
    /// mutation copies the samples into a vector of its own. `None` if the range is out of
    /// bounds or not aligned for `T`.
    pub fn from_shared(
        width: usize,
        height: usize,
        layout: Layout,
        bytes: SharedBytes,
        start: usize,
    ) -> Option<Self> {
        let len = width * height * CHANNELS * std::mem::size_of::<T>();
        let b = (*bytes).as_ref().get(start..start.checked_add(len)?)?;
        bytemuck::try_cast_slice::<u8, T>(b).ok()?;
        Some(Self {
            width,
            height,
            layout,
            data: Vec::new(),
            view: Some((bytes, start)),
            pool: None,
            detail: None,
        })
    }

    /// Whether the samples are viewed in place ([`Image::from_shared`]) rather than owned.
    pub fn is_view(&self) -> bool {
        self.view.is_some()
    }

    /// Turns a view into owned samples (one copy); nothing for an owned image.
    fn own(&mut self) {
        if self.view.is_some() {
            let v = self.data().to_vec();
            self.view = None;
            self.data = v;
        }
    }

    /// Wraps existing samples; `data.len()` must be `width*height*3`.
    pub fn from_vec(width: usize, height: usize, layout: Layout, data: Vec<T>) -> Option<Self> {
        (data.len() == width * height * CHANNELS).then_some(Self {
            width,
            height,
            layout,
            data,
            view: None,
            pool: None,
            detail: None,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Memory layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }
    /// Pixels per channel (`width*height`).
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }
    /// All samples, in the image's layout.
    pub fn data(&self) -> &[T] {
        match &self.view {
            None => &self.data,
            Some((bytes, start)) => {
                let len = self.pixels() * CHANNELS * std::mem::size_of::<T>();
                // Checked in `from_shared` (bounds, alignment); the bytes never change.
                bytemuck::cast_slice(&(**bytes).as_ref()[*start..start + len])
            }
        }
    }
    /// All samples, mutable (drops the detail form; a view is copied first).
    pub fn data_mut(&mut self) -> &mut [T] {
        self.detail = None;
        self.own();
        &mut self.data
    }

    /// The frame's 4:2:0 detail form, if one was attached since its samples last changed.
    pub fn detail(&self) -> Option<&DetailForm> {
        self.detail.as_deref()
    }

    /// Attaches the detail form (converted from this frame's samples: [`DetailForm::convert`]).
    pub fn set_detail(&mut self, d: DetailForm) {
        self.detail = Some(Box::new(d));
    }

    /// One channel plane (planar images only).
    pub fn plane(&self, c: usize) -> Option<&[T]> {
        let n = self.pixels();
        (self.layout == Layout::Planar && c < CHANNELS).then(|| &self.data()[c * n..(c + 1) * n])
    }

    /// One channel plane, mutable (planar images only).
    pub fn plane_mut(&mut self, c: usize) -> Option<&mut [T]> {
        let n = self.pixels();
        (self.layout == Layout::Planar && c < CHANNELS)
            .then(move || &mut self.data_mut()[c * n..(c + 1) * n])
    }

    #[inline]
    fn offset(&self, x: usize, y: usize, c: usize) -> usize {
        match self.layout {
            Layout::Planar => c * self.pixels() + y * self.width + x,
            Layout::Interleaved => (y * self.width + x) * CHANNELS + c,
        }
    }

    /// The RGB value at `(x, y)` as `f32`.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> [f32; 3] {
        let d = self.data();
        [0, 1, 2].map(|c| d[self.offset(x, y, c)].to_f32())
    }

    /// Sets the RGB value at `(x, y)`.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, rgb: [f32; 3]) {
        self.detail = None;
        self.own();
        for (c, v) in rgb.into_iter().enumerate() {
            let o = self.offset(x, y, c);
            self.data[o] = T::from_f32(v);
        }
    }

    /// Fills every sample with `v`.
    pub fn fill(&mut self, v: T) {
        self.data_mut().fill(v);
    }

    /// Copies `src` into `self` converting sample type and layout; sizes must match.
    pub fn copy_from<U: Sample>(&mut self, src: &Image<U>) -> Result<(), SizeMismatch> {
        if src.width != self.width || src.height != self.height {
            return Err(SizeMismatch {
                expected: (self.width, self.height),
                found: (src.width, src.height),
            });
        }
        if src.layout == self.layout {
            for (d, s) in self.data_mut().iter_mut().zip(src.data()) {
                *d = T::from_f32(s.to_f32());
            }
        } else {
            for y in 0..self.height {
                for x in 0..self.width {
                    let v = src.get(x, y);
                    self.set(x, y, v);
                }
            }
        }
        Ok(())
    }

    /// Mean luminance (`0.2126 R + 0.7152 G + 0.0722 B`) over a grid of every `stride`-th pixel
    /// in x and y. Used by the demuxer's phase lock; `stride` 1 is exact.
    pub fn mean_luminance(&self, stride: usize) -> f32 {
        // Each sampled row is converted whole (contiguous slice conversions, F16C for f16: the
        // per-sample `get` took 2.4 ms a 1080p frame at stride 4, most of the demuxer's time
        // per frame under the phase lock), into a per-thread scratch row so nothing is allocated
        // per frame; the sum is the per-pixel arithmetic it replaced, so the value is identical.
        thread_local! {
            static ROW: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        let stride = stride.max(1);
        let (w, h) = (self.width, self.height);
        let plane = w * h;
        let d = self.data();
        let (mut sum, mut n) = (0.0f64, 0u64);
        ROW.with(|row| {
            let row = &mut *row.borrow_mut();
            row.resize(3 * w, 0.0);
            for y in (0..h).step_by(stride) {
                match self.layout {
                    Layout::Planar => {
                        for c in 0..3 {
                            let at = c * plane + y * w;
                            T::slice_to_f32(&d[at..at + w], &mut row[c * w..(c + 1) * w]);
                        }
                        for x in (0..w).step_by(stride) {
                            let (r, g, b) = (row[x], row[w + x], row[2 * w + x]);
                            sum += (0.2126 * r + 0.7152 * g + 0.0722 * b) as f64;
                            n += 1;
                        }
                    }
                    Layout::Interleaved => {
                        T::slice_to_f32(&d[3 * w * y..3 * w * (y + 1)], row);
                        for x in (0..w).step_by(stride) {
                            let (r, g, b) = (row[3 * x], row[3 * x + 1], row[3 * x + 2]);
                            sum += (0.2126 * r + 0.7152 * g + 0.0722 * b) as f64;
                            n += 1;
                        }
                    }
                }
            }
        });
        if n == 0 {
            0.0
        } else {
            (sum / n as f64) as f32
        }
    }

    /// Whether this image's samples came from (and go back to) a pool.
    pub fn is_pooled(&self) -> bool {
        self.pool.is_some()
    }
}

impl<T: Sample> Clone for Image<T> {
    /// Clones the pixels. The clone takes its buffer from the same pool (counted there); a view
    /// clones as another view of the same bytes.
    fn clone(&self) -> Self {
        if let Some((bytes, start)) = &self.view {
            return Self {
                width: self.width,
                height: self.height,
                layout: self.layout,
                data: Vec::new(),
                view: Some((bytes.clone(), *start)),
                pool: None,
                detail: self.detail.clone(),
            };
        }
        let mut out = match &self.pool {
            Some(p) => BufferPool { inner: p.clone() }.take(self.width, self.height, self.layout),
            None => Image::new(self.width, self.height, self.layout),
        };
        out.data.copy_from_slice(self.data());
        out.detail = self.detail.clone();
        out
    }
}

impl<T: Sample> PartialEq for Image<T> {
    fn eq(&self, other: &Self) -> bool {
        self.width == other.width
            && self.height == other.height
            && self.layout == other.layout
            && self.data() == other.data()
    }
}

impl<T: Sample> fmt::Debug for Image<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Image")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("layout", &self.layout)
            .field("pooled", &self.pool.is_some())
            .field("view", &self.view.is_some())
            .finish_non_exhaustive()
    }
}

impl<T: Sample> Drop for Image<T> {
    fn drop(&mut self) {
        if let Some(pool) = self.pool.take() {
            pool.give_back(std::mem::take(&mut self.data));
        }
    }
}

/// Two images that should have had the same size did not.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("image size mismatch: expected {}x{}, found {}x{}", expected.0, expected.1, found.0, found.1)]
pub struct SizeMismatch {
    /// `(width, height)` wanted.
    pub expected: (usize, usize),
    /// `(width, height)` given.
    pub found: (usize, usize),
}

/// What a [`BufferPool`] has done since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PoolStats {
    /// Buffers newly allocated (the pool had none of the right size).
    pub allocations: u64,
    /// Buffers handed out again from the free list.
    pub reuses: u64,
    /// Buffers returned on drop and kept.
    pub returned: u64,
    /// Buffers returned but freed because the free list was full.
    pub discarded: u64,
    /// Buffers currently handed out and not yet returned.
    pub outstanding: u64,
    /// Most buffers handed out at once.
    pub outstanding_high_water: u64,
}

struct PoolInner<T> {
    state: Mutex<PoolState<T>>,
    max_free: usize,
}

struct PoolState<T> {
    free: Vec<Vec<T>>,
    stats: PoolStats,
}

impl<T: Sample> PoolInner<T> {
    fn give_back(&self, v: Vec<T>) {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        s.stats.outstanding = s.stats.outstanding.saturating_sub(1);
        if s.free.len() < self.max_free {
            s.stats.returned += 1;
            s.free.push(v);
        } else {
            s.stats.discarded += 1;
        }
    }
}

/// A pool of image sample buffers, shared by cloning (cheap, `Arc` inside).
pub struct BufferPool<T: Sample> {
    inner: Arc<PoolInner<T>>,
}

impl<T: Sample> Clone for BufferPool<T> {
    fn clone(&self) -> Self {
        Self {
            inner: self.inner.clone(),
        }
    }
}

impl<T: Sample> fmt::Debug for BufferPool<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BufferPool")
            .field("stats", &self.stats())
            .finish()
    }
}

impl<T: Sample> BufferPool<T> {
    /// A pool that keeps at most `max_free` idle buffers.
    pub fn new(max_free: usize) -> Self {
        Self {
            inner: Arc::new(PoolInner {
                state: Mutex::new(PoolState {
                    free: Vec::new(),
                    stats: PoolStats::default(),
                }),
                max_free,
            }),
        }
    }

    /// An image of the given size from the pool. Its contents are unspecified (a recycled
    /// buffer keeps its old samples): write every sample before reading.
    pub fn take(&self, width: usize, height: usize, layout: Layout) -> Image<T> {
        let len = width * height * CHANNELS;
        let reused = {
            let mut s = self.inner.state.lock().unwrap_or_else(|e| e.into_inner());
            s.stats.outstanding += 1;
            s.stats.outstanding_high_water =
                s.stats.outstanding_high_water.max(s.stats.outstanding);
            let pos = s.free.iter().position(|v| v.len() == len);
            match pos {
                Some(i) => {
                    s.stats.reuses += 1;
                    Some(s.free.swap_remove(i))
                }
                None => {
                    s.stats.allocations += 1;
                    None
                }
            }
        };
        let data = reused.unwrap_or_else(|| vec![T::default(); len]);
        Image {
            width,
            height,
            layout,
            data,
            view: None,
            pool: Some(self.inner.clone()),
            detail: None,
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> PoolStats {
        self.inner
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-converting mean luminance equals the per-sample definition it replaced (bit for
    /// bit: same conversions, same arithmetic, same order) for both layouts and sample types,
    /// odd sizes and strides that do and do not divide them.
    #[test]
    fn mean_luminance_equals_the_per_sample_definition() {
        fn reference<T: Sample>(img: &Image<T>, stride: usize) -> f32 {
            let (mut sum, mut n) = (0.0f64, 0u64);
            for y in (0..img.height()).step_by(stride.max(1)) {
                for x in (0..img.width()).step_by(stride.max(1)) {
                    let [r, g, b] = img.get(x, y);
                    sum += (0.2126 * r + 0.7152 * g + 0.0722 * b) as f64;
                    n += 1;
                }
            }
            (sum / n as f64) as f32
        }
        fn check<T: Sample>(layout: Layout) {
            for (w, h) in [(1, 1), (7, 5), (33, 17), (64, 48)] {
                let mut img: Image<T> = Image::new(w, h, layout);
                for y in 0..h {
                    for x in 0..w {
                        let v = ((x * 31 + y * 17) % 97) as f32 / 13.0;
                        img.set(x, y, [v, 0.5 * v + 0.25, 3.0 - 0.1 * v]);
                    }
                }
                for stride in [0, 1, 2, 3, 4, 5, 8] {
                    assert_eq!(
                        img.mean_luminance(stride).to_bits(),
                        reference(&img, stride).to_bits(),
                        "{w}x{h} {layout:?} stride {stride}"
                    );
                }
            }
        }
        check::<f32>(Layout::Planar);
        check::<f32>(Layout::Interleaved);
        check::<f16>(Layout::Planar);
        check::<f16>(Layout::Interleaved);
    }

    #[test]
    fn layouts_agree_on_pixels() {
        let mut p = Image::<f32>::new(4, 3, Layout::Planar);
        let mut i = Image::<f16>::new(4, 3, Layout::Interleaved);
        for y in 0..3 {
            for x in 0..4 {
                let v = [x as f32, y as f32, 0.5];
                p.set(x, y, v);
                i.set(x, y, v);
            }
        }
        assert_eq!(p.plane(1).unwrap()[2 * 4 + 1], 2.0);
        assert_eq!(i.data()[(4 + 3) * 3], f16::from_f32(3.0));
        let mut back = Image::<f32>::new(4, 3, Layout::Planar);
        back.copy_from(&i).unwrap();
        assert_eq!(back, p);
        assert!(back
            .copy_from(&Image::<f32>::new(2, 2, Layout::Planar))
            .is_err());
    }

    #[test]
    fn pool_stops_allocating_in_steady_state() {
        let pool = BufferPool::<f16>::new(8);
        // Warm-up: up to 3 frames alive at once.
        let mut live = std::collections::VecDeque::new();
        for _ in 0..1000 {
            live.push_back(Arc::new(pool.take(16, 8, Layout::Planar)));
            if live.len() > 3 {
                live.pop_front();
            }
        }
        let s = pool.stats();
        assert_eq!(s.allocations, 4, "{s:?}");
        assert_eq!(s.reuses, 996);
        assert_eq!(s.outstanding, 3);
        assert_eq!(s.outstanding_high_water, 4);
        drop(live);
        assert_eq!(pool.stats().outstanding, 0);
    }
}
