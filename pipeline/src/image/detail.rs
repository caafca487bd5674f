//! The 4:2:0 *detail form* of a frame and the recycled sample vectors it lives in.
//!
//! A planar RGB frame of even size becomes linear BT.709 luma at full resolution plus the linear
//! R, G, B means of each 2×2 block (1.75 planes instead of 3), converted once when the frame
//! arrives ([`DetailForm::convert`]) and attached to the frame ([`super::Image::detail`]) for
//! every step that uses it. This is an image format only: the relight of the form (which needs
//! the per-photograph coefficients) is the `relume` crate's (`relume::relight::ycc`), and the
//! conversion itself ([`relume_color::detail`]) is shared with it.
//!
//! [`VecPool`] recycles the form's sample vectors, and the 8-bit planes a fused relight-and-encode
//! writes, so steady streaming does not allocate per frame.

use half::f16;
use relume_color::detail::convert_detail_form;
use std::sync::{Arc, Mutex};

/// A pool of sample vectors of any length, shared by cloning. A [`PooledVec`] goes back to it
/// on drop.
pub struct VecPool<T> {
    inner: Arc<VecPoolInner<T>>,
}

struct VecPoolInner<T> {
    free: Mutex<Vec<Vec<T>>>,
    max_free: usize,
}

impl<T> Clone for VecPool<T> {
    fn clone(&self) -> Self {
        Self {
            inner: self.inner.clone(),
        }
    }
}

impl<T: Copy + Default + Send + 'static> VecPool<T> {
    /// A pool that keeps at most `max_free` idle vectors.
    #[must_use]
    pub fn new(max_free: usize) -> Self {
        Self {
            inner: Arc::new(VecPoolInner {
                free: Mutex::new(Vec::new()),
                max_free,
            }),
        }
    }

    /// A vector of `len` samples (contents unspecified: a recycled vector keeps its old samples).
    #[must_use]
    pub fn take(&self, len: usize) -> PooledVec<T> {
        let reused = {
            let mut f = self.inner.free.lock().unwrap_or_else(|e| e.into_inner());
            f.iter()
                .position(|v| v.capacity() >= len)
                .map(|i| f.swap_remove(i))
        };
        let mut data = reused.unwrap_or_default();
        data.resize(len, T::default());
        PooledVec {
            data,
            pool: Some(self.inner.clone()),
        }
    }
}

/// A sample vector that returns to its [`VecPool`] on drop.
pub struct PooledVec<T> {
    data: Vec<T>,
    pool: Option<Arc<VecPoolInner<T>>>,
}

impl<T> std::ops::Deref for PooledVec<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.data
    }
}

impl<T> std::ops::DerefMut for PooledVec<T> {
    fn deref_mut(&mut self) -> &mut Vec<T> {
        &mut self.data
    }
}

impl<T> Drop for PooledVec<T> {
    fn drop(&mut self) {
        if let Some(p) = self.pool.take() {
            let mut f = p.free.lock().unwrap_or_else(|e| e.into_inner());
            if f.len() < p.max_free {
                f.push(std::mem::take(&mut self.data));
            }
        }
    }
}

impl<T: Clone> Clone for PooledVec<T> {
    /// A copy that belongs to no pool.
    fn clone(&self) -> Self {
        Self {
            data: self.data.clone(),
            pool: None,
        }
    }
}

impl<T: std::fmt::Debug> std::fmt::Debug for PooledVec<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PooledVec")
            .field("len", &self.data.len())
            .finish_non_exhaustive()
    }
}

/// One frame in the detail form.
#[derive(Clone, Debug)]
pub struct DetailForm {
    /// Width and height (even).
    pub width: usize,
    pub height: usize,
    /// Linear luma, `width·height`.
    pub luma: PooledVec<f16>,
    /// Block means: R plane, G plane, B plane, each `width/2 · height/2`.
    pub low: PooledVec<f16>,
}

impl DetailForm {
    /// The detail form of a planar frame (`RRR…GGG…BBB…`), its vectors from `pool`; `None` for a
    /// frame that is not planar or has an odd side. On the calling thread only (the run converts
    /// on its source thread, which then overlaps the relight workers instead of queueing behind
    /// their work on rayon's pool); [`relume_color::detail_form_into`] is the parallel conversion.
    #[must_use]
    pub fn convert(frame: &super::Frame, pool: &VecPool<f16>) -> Option<Self> {
        let (w, h) = (frame.width(), frame.height());
        if frame.layout() != super::Layout::Planar || w % 2 == 1 || h % 2 == 1 || w == 0 {
            return None;
        }
        let mut luma = pool.take(w * h);
        let mut low = pool.take(3 * (w / 2) * (h / 2));
        convert_detail_form(frame.data(), w, h, &mut luma, &mut low, false);
        Some(Self {
            width: w,
            height: h,
            luma,
            low,
        })
    }

    /// Bytes the form holds (what a relight of it reads per photograph).
    #[must_use]
    pub fn bytes(&self) -> usize {
        2 * (self.luma.len() + self.low.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{Image, Layout};
    use relume_color::LUMA;

    #[test]
    fn detail_form_is_the_luma_and_the_block_means() {
        let (w, h) = (6, 4);
        let mut f: Image<f16> = Image::new(w, h, Layout::Planar);
        for y in 0..h {
            for x in 0..w {
                f.set(
                    x,
                    y,
                    [x as f32 * 0.25, y as f32 * 0.5, 0.125 * (x + y) as f32],
                );
            }
        }
        let pool = VecPool::new(4);
        let d = DetailForm::convert(&f, &pool).unwrap();
        for y in 0..h {
            for x in 0..w {
                let [r, g, b] = f.get(x, y);
                let want = f16::from_f32(LUMA[0] * r + LUMA[1] * g + LUMA[2] * b);
                assert_eq!(d.luma[y * w + x], want);
            }
        }
        // Block (1, 1): x 2..4, y 2..4. Means of exact binary fractions are exact in f16.
        let i = w / 2 + 1;
        assert_eq!(d.low[i].to_f32(), 0.625);
        assert_eq!(d.low[6 + i].to_f32(), 1.25);
        assert_eq!(d.low[12 + i].to_f32(), 0.125 * 5.0);
        let odd: Image<f16> = Image::new(5, 4, Layout::Planar);
        assert!(DetailForm::convert(&odd, &pool).is_none());
        // Dropped, the vectors go back to the pool and are handed out again.
        let p = d.luma.as_ptr();
        drop(d);
        let again = DetailForm::convert(&f, &pool).unwrap();
        assert!(again.luma.as_ptr() == p || again.low.as_ptr() == p);
    }
}
