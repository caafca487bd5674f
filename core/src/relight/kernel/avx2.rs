//! The AVX2 + FMA + F16C backend of the weighted-sum kernel ([`super::weighted_sum`]): the
//! register-blocked spans over f32, f16 and u16 samples, and the run-time check of the CPU
//! features they need. [`super::Sample::span`] chooses between these spans and the portable one
//! ([`super::span_portable`]), which is the reference they are tested against.

use super::{Pattern, Sample, BLOCK, PATTERN};
use half::f16;
use std::arch::x86_64::*;

/// Whether the CPU has AVX2, FMA and F16C (detected once, then cached).
pub(crate) fn available() -> bool {
    static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OK.get_or_init(|| {
        is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("fma")
            && is_x86_feature_detected!("f16c")
    })
}

/// Output samples per chunk: each input is read in runs of `CHUNK` samples (6–12 KB), and
/// the chunk's f32 output (12 KB) stays in L1 while the input groups are added into it.
const CHUNK: usize = BLOCK * 64;
/// Most inputs read at once (one group).
const GROUP_MAX: usize = 6;

/// The inputs split into balanced groups of at most [`GROUP_MAX`] (20 → 4 × 5).
fn group_len(inputs: usize) -> usize {
    inputs.div_ceil(inputs.div_ceil(GROUP_MAX).max(1)).max(1)
}

/// The span in chunks of [`CHUNK`] output samples. Within a chunk, each group of at most
/// [`GROUP_MAX`] inputs is added in register blocks of 48 lanes (six accumulators): the first
/// group starts from the bias, the others from the partial sums stored in the chunk (in L1).
/// The sums are the same FMAs in the same order as one pass over all inputs, so the result
/// does not depend on the grouping.
///
/// Why (measured at 1080p, N = 20): one pass over all 20 inputs per block keeps 20 streams in
/// flight and advances each by 3 cache lines between visits; the hardware prefetchers lose
/// them, and in a standalone copy the f32 kernel ran at 0.46–0.84 of the triad on one thread
/// over a sweep of software-prefetch distances and hints (none included). A few streams at a
/// time, each read for 6–12 KB, is how a BLAS `gemv` reads its matrix: 1.07–1.24 of the triad
/// on one thread in the same copy's runs (and 1.06–1.07 in `cargo bench --bench relight`).
macro_rules! span_avx {
    ($name:ident, $t:ty, $load:ident) => {
        /// `out[j] = bias[j % 24] + Σ_k pats[k][j % 24] · xs[k][start + j]` (the contract of
        /// [`Sample::span`]), in FMAs.
        ///
        /// # Safety
        /// The CPU must support AVX2, FMA and F16C, and every input must hold at least
        /// `start + out.len()` samples.
        #[target_feature(enable = "avx2,fma,f16c")]
        pub unsafe fn $name(
            out: &mut [f32],
            xs: &[&[$t]],
            start: usize,
            pats: &[Pattern],
            bias: &Pattern,
        ) {
            let n = out.len();
            let op = out.as_mut_ptr();
            // SAFETY: `bias` holds 24 lanes; the loads read lanes 0..8, 8..16 and 16..24.
            let (b0, b1, b2) = unsafe {
                (
                    _mm256_loadu_ps(bias.as_ptr()),
                    _mm256_loadu_ps(bias.as_ptr().add(8)),
                    _mm256_loadu_ps(bias.as_ptr().add(16)),
                )
            };
            let full = n / BLOCK * BLOCK;
            let g = group_len(xs.len());
            let mut c0 = 0;
            while c0 < full {
                let c1 = (c0 + CHUNK).min(full);
                if xs.is_empty() {
                    let mut i = c0;
                    while i < c1 {
                        for (j, b) in [b0, b1, b2, b0, b1, b2].into_iter().enumerate() {
                            // SAFETY: `i + BLOCK <= c1 <= full <= out.len()` (blocks of 48 from
                            // `c0`, a multiple of 48), so the 8 lanes at `i + 8j`, `j < 6`, are
                            // inside `out`.
                            unsafe { _mm256_storeu_ps(op.add(i + 8 * j), b) };
                        }
                        i += BLOCK;
                    }
                }
                for (gi, (xg, pg)) in xs.chunks(g).zip(pats.chunks(g)).enumerate() {
                    let mut i = c0;
                    while i < c1 {
                        // SAFETY: `i + BLOCK <= c1 <= out.len()`: the 48 lanes from `o` are in
                        // `out`, the 48 from `xp` in their input (`start + out.len()` samples,
                        // the caller's contract); a pattern holds 24 lanes (loads at 0, 8, 16).
                        unsafe {
                            let o = op.add(i);
                            let (mut a0, mut a1, mut a2, mut a3, mut a4, mut a5) = if gi == 0 {
                                (b0, b1, b2, b0, b1, b2)
                            } else {
                                (
                                    _mm256_loadu_ps(o),
                                    _mm256_loadu_ps(o.add(8)),
                                    _mm256_loadu_ps(o.add(16)),
                                    _mm256_loadu_ps(o.add(24)),
                                    _mm256_loadu_ps(o.add(32)),
                                    _mm256_loadu_ps(o.add(40)),
                                )
                            };
                            for (x, p) in xg.iter().zip(pg) {
                                let xp = x.as_ptr().add(start + i);
                                let p0 = _mm256_loadu_ps(p.as_ptr());
                                let p1 = _mm256_loadu_ps(p.as_ptr().add(8));
                                let p2 = _mm256_loadu_ps(p.as_ptr().add(16));
                                a0 = _mm256_fmadd_ps(p0, $load(xp), a0);
                                a1 = _mm256_fmadd_ps(p1, $load(xp.add(8)), a1);
                                a2 = _mm256_fmadd_ps(p2, $load(xp.add(16)), a2);
                                a3 = _mm256_fmadd_ps(p0, $load(xp.add(24)), a3);
                                a4 = _mm256_fmadd_ps(p1, $load(xp.add(32)), a4);
                                a5 = _mm256_fmadd_ps(p2, $load(xp.add(40)), a5);
                            }
                            _mm256_storeu_ps(o, a0);
                            _mm256_storeu_ps(o.add(8), a1);
                            _mm256_storeu_ps(o.add(16), a2);
                            _mm256_storeu_ps(o.add(24), a3);
                            _mm256_storeu_ps(o.add(32), a4);
                            _mm256_storeu_ps(o.add(40), a5);
                        }
                        i += BLOCK;
                    }
                }
                c0 = c1;
            }
            let mut i = full;
            while i < n {
                let k = i % PATTERN;
                let mut a = bias[k];
                for (x, p) in xs.iter().zip(pats) {
                    a = p[k].mul_add(Sample::value(x[start + i]), a);
                }
                // SAFETY: `i < n = out.len()`.
                unsafe { *op.add(i) = a };
                i += 1;
            }
        }
    };
}

/// Eight f32 samples from `p`.
///
/// # Safety
/// `p` must be valid for reading 8 samples, and the CPU must support AVX (the spans above,
/// into which this is inlined, require AVX2, FMA and F16C).
#[inline(always)]
unsafe fn load_f32(p: *const f32) -> __m256 {
    // SAFETY: the caller's contract: 8 readable samples at `p`, a CPU with AVX.
    unsafe { _mm256_loadu_ps(p) }
}

/// Eight f16 samples from `p`, as f32.
///
/// # Safety
/// `p` must be valid for reading 8 samples, and the CPU must support AVX and F16C.
#[inline(always)]
unsafe fn load_f16(p: *const f16) -> __m256 {
    // SAFETY: the caller's contract: 8 readable samples (16 bytes) at `p`, a CPU with AVX and
    // F16C.
    unsafe { _mm256_cvtph_ps(_mm_loadu_si128(p.cast())) }
}

/// Eight u16 samples from `p`, as f32.
///
/// # Safety
/// `p` must be valid for reading 8 samples, and the CPU must support AVX2.
#[inline(always)]
unsafe fn load_u16(p: *const u16) -> __m256 {
    // SAFETY: the caller's contract: 8 readable samples (16 bytes) at `p`, a CPU with AVX2.
    unsafe { _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(_mm_loadu_si128(p.cast()))) }
}

span_avx!(span_f32, f32, load_f32);
span_avx!(span_f16, f16, load_f16);
span_avx!(span_u16, u16, load_u16);
