//! The 8-bit sRGB code of the display transform: a linear sample → table index
//! `i ∈ [0, 65535]` (exposure, tone map, `·65535 + 0.5`) → 8-bit code, through a table that stays
//! in L1.
//!
//! The reference is the 65 536-entry table `round(srgb(i / 65535) · 255)`.
//! Its steepest slope (12.92 · 255 / 65535 ≈ 0.050 codes per index, the linear toe) means a run
//! of 16 consecutive indices crosses at most one code boundary (15 · 0.050 = 0.75 < 1). So a
//! 4096-entry table of `u16` (8 KB) holds, for each bucket `i >> 4`, the code at the bucket's
//! first index (low byte) and the offset within the bucket where the code steps up by one (high
//! byte, 16 when it does not): `code(i) = low + ((i & 15) >= high)`. That is the reference table
//! exactly, for every index (built from it, and checked exhaustively in the tests), in 8 KB
//! instead of 64 KB, so the look-ups stop evicting and missing in L1 next to the relight's
//! streams. With AVX2 (detected at run time) 8 samples go through at once: the index arithmetic
//! in the same f32 operations as the scalar path (no FMA contraction, so the same bits), a
//! gather from the table, and a pack to bytes; the portable path is checked against it.

use crate::display::{srgb_encode, ToneMap};

/// Entries in the bucket table (`65536 / 16`), plus one of padding so a 4-byte gather of the
/// last entry stays in bounds.
const BUCKETS: usize = 4096;

/// The compact code table (see the module comment).
#[derive(Clone)]
pub(crate) struct CodeTable {
    buckets: Vec<u16>,
}

impl CodeTable {
    /// Builds the table from the reference `round(srgb(i / 65535) · 255)`.
    ///
    /// # Panics
    /// If a bucket crossed two code boundaries (it cannot, by the slope bound above).
    pub(crate) fn new() -> Self {
        let reference = |i: usize| (srgb_encode(i as f32 / 65535.0) * 255.0 + 0.5) as u8;
        let mut buckets = Vec::with_capacity(BUCKETS + 1);
        for b in 0..BUCKETS {
            let base = reference(16 * b);
            let step = (0..16).find(|&j| reference(16 * b + j) != base);
            if let Some(j) = step {
                assert!(
                    (j..16).all(|k| reference(16 * b + k) == base + 1),
                    "bucket {b} crosses two code boundaries"
                );
            }
            buckets.push(u16::from(base) | ((step.unwrap_or(16) as u16) << 8));
        }
        buckets.push(0);
        Self { buckets }
    }

    /// The code of table index `i` (`i ≤ 65535`).
    #[inline]
    pub(crate) fn code(&self, i: u32) -> u8 {
        let e = self.buckets[(i >> 4) as usize];
        (e as u8).wrapping_add(u8::from((i & 15) as u16 >= e >> 8))
    }
}

/// The table index of one linear sample: exposure `scale`, tone map, `·65535 + 0.5`, NaN and
/// negatives to 0 (the arithmetic every encode path shares).
#[inline]
pub(crate) fn index(v: f32, scale: f32, tonemap: ToneMap) -> u32 {
    let x = (v * scale).max(0.0);
    let x = match tonemap {
        ToneMap::Clamp => x.min(1.0),
        // ∞ held at f32::MAX so it maps to white (∞/∞ would be NaN, i.e. black).
        ToneMap::Reinhard => {
            let x = x.min(f32::MAX);
            x / (1.0 + x)
        }
    };
    // In [0, 65535.5]: the signed conversion is exact.
    ((x * 65535.0 + 0.5) as i32).clamp(0, 65535) as u32
}

/// Encodes `v` into `out` (equal lengths): the AVX2 path where the CPU has it, else the portable
/// one; both give [`CodeTable::code`] of [`index`] for every sample.
pub(crate) fn encode_slice(
    table: &CodeTable,
    scale: f32,
    tonemap: ToneMap,
    v: &[f32],
    out: &mut [u8],
) {
    assert_eq!(v.len(), out.len(), "one output byte per sample");
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: AVX2 is present (checked above); lengths are equal (asserted).
        unsafe { avx::encode(table, scale, tonemap, v, out) };
        return;
    }
    encode_portable(table, scale, tonemap, v, out);
}

/// The portable path of [`encode_slice`] (and the reference of its tests).
fn encode_portable(table: &CodeTable, scale: f32, tonemap: ToneMap, v: &[f32], out: &mut [u8]) {
    for (o, &x) in out.iter_mut().zip(v) {
        *o = table.code(index(x, scale, tonemap));
    }
}

#[cfg(target_arch = "x86_64")]
fn avx2() -> bool {
    use std::sync::OnceLock;
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| is_x86_feature_detected!("avx2"))
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{encode_portable, CodeTable, ToneMap};
    use std::arch::x86_64::*;

    /// 8 samples → 8 codes in the low bytes of `i32` lanes.
    ///
    /// # Safety
    /// The CPU must have AVX2, and `table` must point to the [`CodeTable`]'s buckets (4097
    /// entries: the gather reads 4 bytes at entry `i >> 4`, so the last bucket reads the padding).
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn codes8(table: *const i32, x: __m256, scale: __m256, reinhard: bool) -> __m256i {
        let one = _mm256_set1_ps(1.0);
        // max_ps returns its second operand when either is NaN: NaN → 0, as `f32::max` does.
        let x = _mm256_max_ps(_mm256_mul_ps(x, scale), _mm256_setzero_ps());
        let x = if reinhard {
            let x = _mm256_min_ps(x, _mm256_set1_ps(f32::MAX));
            _mm256_div_ps(x, _mm256_add_ps(one, x))
        } else {
            _mm256_min_ps(x, one)
        };
        let f = _mm256_add_ps(
            _mm256_mul_ps(x, _mm256_set1_ps(65535.0)),
            _mm256_set1_ps(0.5),
        );
        // In [0.5, 65535.5]; the clamp is the scalar path's (and keeps the gather in bounds).
        let i = _mm256_min_epi32(
            _mm256_max_epi32(_mm256_cvttps_epi32(f), _mm256_setzero_si256()),
            _mm256_set1_epi32(65535),
        );
        let e = _mm256_i32gather_epi32::<2>(table, _mm256_srli_epi32::<4>(i));
        let base = _mm256_and_si256(e, _mm256_set1_epi32(0xff));
        let step = _mm256_and_si256(_mm256_srli_epi32::<8>(e), _mm256_set1_epi32(0xff));
        let lo = _mm256_and_si256(i, _mm256_set1_epi32(15));
        // lo ≥ step ⟺ lo > step − 1; the compare is −1 where true.
        let up = _mm256_cmpgt_epi32(lo, _mm256_sub_epi32(step, _mm256_set1_epi32(1)));
        _mm256_sub_epi32(base, up)
    }

    /// # Safety
    /// The CPU must have AVX2, and `v.len() == out.len()`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn encode(
        table: &CodeTable,
        scale: f32,
        tonemap: ToneMap,
        v: &[f32],
        out: &mut [u8],
    ) {
        let t = table.buckets.as_ptr() as *const i32;
        let s = _mm256_set1_ps(scale);
        let reinhard = matches!(tonemap, ToneMap::Reinhard);
        let n = v.len() / 32 * 32;
        // Lane order after the two in-lane packs: 0-3 8-11 16-19 24-27 | 4-7 12-15 20-23 28-31;
        // the permute puts the 32-bit groups back in order.
        let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        for k in (0..n).step_by(32) {
            let p = v.as_ptr().add(k);
            let c0 = codes8(t, _mm256_loadu_ps(p), s, reinhard);
            let c1 = codes8(t, _mm256_loadu_ps(p.add(8)), s, reinhard);
            let c2 = codes8(t, _mm256_loadu_ps(p.add(16)), s, reinhard);
            let c3 = codes8(t, _mm256_loadu_ps(p.add(24)), s, reinhard);
            let w01 = _mm256_packus_epi32(c0, c1);
            let w23 = _mm256_packus_epi32(c2, c3);
            let b = _mm256_permutevar8x32_epi32(_mm256_packus_epi16(w01, w23), order);
            _mm256_storeu_si256(out.as_mut_ptr().add(k) as *mut __m256i, b);
        }
        encode_portable(table, scale, tonemap, &v[n..], &mut out[n..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The compact table is the 65 536-entry reference at every index.
    #[test]
    fn compact_table_equals_the_full_table_at_every_index() {
        let t = CodeTable::new();
        for i in 0..=65535u32 {
            let want = (srgb_encode(i as f32 / 65535.0) * 255.0 + 0.5) as u8;
            assert_eq!(t.code(i), want, "index {i}");
        }
    }

    /// The AVX2 path (where present) gives the portable path's bytes on every kind of sample:
    /// a dense sweep of [−0.1, 1.2] at several exposures, both tone maps, NaN, ±∞, huge values,
    /// subnormals, and lengths that leave every tail size.
    #[test]
    fn simd_encode_matches_the_portable_path() {
        let t = CodeTable::new();
        let mut v: Vec<f32> = (0..200_003)
            .map(|k| -0.1 + 1.3 * k as f32 / 200_000.0)
            .collect();
        v.extend([
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            -f32::MAX,
            1e-42,
            -0.0,
            0.0,
            1.0,
            0.003_130_8,
        ]);
        for tonemap in [ToneMap::Clamp, ToneMap::Reinhard] {
            for scale in [1.0f32, 0.5, 2.0, 3.7] {
                for len in [v.len(), 31, 33, 64, 7, 0] {
                    let src = &v[v.len() - len..];
                    let mut a = vec![0u8; len];
                    let mut b = vec![1u8; len];
                    encode_slice(&t, scale, tonemap, src, &mut a);
                    encode_portable(&t, scale, tonemap, src, &mut b);
                    assert_eq!(a, b, "{tonemap:?} scale {scale} len {len}");
                }
            }
        }
    }
}
