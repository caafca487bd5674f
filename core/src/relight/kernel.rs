//! The register-blocked weighted-sum kernel behind every relight: `out = bias + Σ_k pat_k ⊙ x_k`
//! over f32, f16 or u16 samples, where `pat_k` is a 24-lane coefficient pattern (an RGB
//! coefficient repeated for interleaved photographs, one value for a plane).
//!
//! Why it is shaped this way (issue 15): the old kernel added one photograph at a time into an
//! output chunk, so each output sample was loaded and stored N times (from L1/L2) and each input
//! was read in short runs, one stream after another. This one keeps a block of 48 output lanes in
//! six AVX registers while it walks a group of at most 6 inputs, and adds the groups one after
//! another into an L1-resident chunk of 3072 output samples: each input is read once, in 6–12 KB
//! runs, with few streams in flight, which is what the hardware prefetchers follow (a single pass
//! over all 20 inputs per block measured 0.46–0.84 of the triad for f32; see `avx`).
//!
//! The AVX2/FMA/F16C path is chosen at run time; the portable path (plain Rust the compiler
//! vectorises for the baseline target) is the reference the tests compare it with.

use half::f16;
use rayon::prelude::*;

/// Lanes of a coefficient pattern: the LCM of 3 interleaved channels and 8 AVX lanes.
pub const PATTERN: usize = 24;
/// Output lanes kept in registers while all inputs are summed (six AVX registers).
const BLOCK: usize = 48;
/// Output samples per parallel work item (a multiple of `BLOCK`, so every item starts in phase
/// with the pattern). 48 KiB of f32 output: large enough that rayon's per-item cost is noise.
pub const SPAN: usize = BLOCK * 256;

/// One lane pattern per input.
pub type Pattern = [f32; PATTERN];

/// A sample type the kernel reads.
pub trait Sample: Copy + Send + Sync + 'static {
    /// The value as f32 (the portable path).
    fn value(self) -> f32;
    /// `out[j] = bias[j % 24] + Σ_k pats[k][j % 24] · xs[k][start + j]` for `j < out.len()`.
    /// `start` must be a multiple of [`PATTERN`].
    fn span(out: &mut [f32], xs: &[&[Self]], start: usize, pats: &[Pattern], bias: &Pattern) {
        span_portable(out, xs, start, pats, bias);
    }
}

impl Sample for f32 {
    #[inline]
    fn value(self) -> f32 {
        self
    }
    fn span(out: &mut [f32], xs: &[&[Self]], start: usize, pats: &[Pattern], bias: &Pattern) {
        #[cfg(target_arch = "x86_64")]
        if avx::available() {
            // SAFETY: AVX2, FMA and F16C were detected just above; slice bounds are checked in
            // `weighted_sum` (every input holds at least `start + out.len()` samples).
            unsafe { avx::span_f32(out, xs, start, pats, bias) };
            return;
        }
        span_portable(out, xs, start, pats, bias);
    }
}

impl Sample for f16 {
    #[inline]
    fn value(self) -> f32 {
        self.to_f32()
    }
    fn span(out: &mut [f32], xs: &[&[Self]], start: usize, pats: &[Pattern], bias: &Pattern) {
        #[cfg(target_arch = "x86_64")]
        if avx::available() {
            // SAFETY: as for f32.
            unsafe { avx::span_f16(out, xs, start, pats, bias) };
            return;
        }
        span_portable(out, xs, start, pats, bias);
    }
}

impl Sample for u16 {
    #[inline]
    fn value(self) -> f32 {
        f32::from(self)
    }
    fn span(out: &mut [f32], xs: &[&[Self]], start: usize, pats: &[Pattern], bias: &Pattern) {
        #[cfg(target_arch = "x86_64")]
        if avx::available() {
            // SAFETY: as for f32.
            unsafe { avx::span_u16(out, xs, start, pats, bias) };
            return;
        }
        span_portable(out, xs, start, pats, bias);
    }
}

/// Whether the SIMD path is taken on this CPU.
#[must_use]
pub fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx::available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The portable span (also the tests' reference for the SIMD spans).
pub fn span_portable<T: Sample>(
    out: &mut [f32],
    xs: &[&[T]],
    start: usize,
    pats: &[Pattern],
    bias: &Pattern,
) {
    for (bi, ob) in out.chunks_mut(BLOCK).enumerate() {
        let base = start + bi * BLOCK;
        let mut acc = [0.0f32; BLOCK];
        for (k, a) in acc.iter_mut().enumerate() {
            *a = bias[k % PATTERN];
        }
        if ob.len() == BLOCK {
            for (x, p) in xs.iter().zip(pats) {
                let xb = &x[base..base + BLOCK];
                for k in 0..BLOCK {
                    acc[k] += p[k % PATTERN] * xb[k].value();
                }
            }
        } else {
            for (x, p) in xs.iter().zip(pats) {
                for (k, a) in acc.iter_mut().take(ob.len()).enumerate() {
                    *a += p[k % PATTERN] * x[base + k].value();
                }
            }
        }
        ob.copy_from_slice(&acc[..ob.len()]);
    }
}

/// `out = bias + Σ_k pats[k] ⊙ xs[k]`, data-parallel over spans of `out` on rayon's current pool.
/// Inputs whose pattern is all zero are skipped.
///
/// # Panics
/// If an input is shorter than `out` or the pattern count differs from the input count.
pub fn weighted_sum<T: Sample>(xs: &[&[T]], pats: &[Pattern], bias: &Pattern, out: &mut [f32]) {
    assert_eq!(xs.len(), pats.len(), "one pattern per input");
    assert!(
        xs.iter().all(|x| x.len() >= out.len()),
        "every input must cover the output"
    );
    let (xs, pats): (Vec<&[T]>, Vec<Pattern>) = xs
        .iter()
        .zip(pats)
        .filter(|(_, p)| p.iter().any(|&v| v != 0.0))
        .map(|(x, p)| (*x, *p))
        .unzip();
    out.par_chunks_mut(SPAN)
        .enumerate()
        .for_each(|(ci, o)| T::span(o, &xs, ci * SPAN, &pats, bias));
}

/// [`weighted_sum`] with the portable span only (tests compare the two).
pub fn weighted_sum_portable<T: Sample>(
    xs: &[&[T]],
    pats: &[Pattern],
    bias: &Pattern,
    out: &mut [f32],
) {
    assert_eq!(xs.len(), pats.len(), "one pattern per input");
    assert!(xs.iter().all(|x| x.len() >= out.len()));
    out.par_chunks_mut(SPAN)
        .enumerate()
        .for_each(|(ci, o)| span_portable(o, xs, ci * SPAN, pats, bias));
}

/// The 24-lane pattern of an interleaved RGB coefficient.
#[must_use]
pub fn rgb_pattern(c: [f32; 3]) -> Pattern {
    std::array::from_fn(|k| c[k % 3])
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{Pattern, BLOCK, PATTERN};
    use half::f16;
    use std::arch::x86_64::*;

    pub fn available() -> bool {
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
    /// Why (issue 15, measured at 1080p, N = 20): one pass over all 20 inputs per block keeps
    /// 20 streams in flight and advances each by 3 cache lines between visits; the hardware
    /// prefetchers lose them, and in a standalone copy the f32 kernel ran at 0.46–0.84 of the
    /// triad on one thread over a sweep of software-prefetch distances and hints (none
    /// included). A few streams at a time, each read for 6–12 KB, is how a BLAS `gemv` reads
    /// its matrix: 1.07–1.24 of the triad on one thread in the same copy's runs (and 1.06–1.07
    /// in `cargo bench --bench relight`).
    macro_rules! span_avx {
        ($name:ident, $t:ty, $load:ident) => {
            /// # Safety
            /// AVX2, FMA and F16C; every input holds `start + out.len()` samples.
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
                let b0 = _mm256_loadu_ps(bias.as_ptr());
                let b1 = _mm256_loadu_ps(bias.as_ptr().add(8));
                let b2 = _mm256_loadu_ps(bias.as_ptr().add(16));
                let full = n / BLOCK * BLOCK;
                let g = group_len(xs.len());
                let mut c0 = 0;
                while c0 < full {
                    let c1 = (c0 + CHUNK).min(full);
                    if xs.is_empty() {
                        let mut i = c0;
                        while i < c1 {
                            for (j, b) in [b0, b1, b2, b0, b1, b2].into_iter().enumerate() {
                                _mm256_storeu_ps(op.add(i + 8 * j), b);
                            }
                            i += BLOCK;
                        }
                    }
                    for (gi, (xg, pg)) in xs.chunks(g).zip(pats.chunks(g)).enumerate() {
                        let mut i = c0;
                        while i < c1 {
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
                        a = p[k].mul_add(super::Sample::value(x[start + i]), a);
                    }
                    *op.add(i) = a;
                    i += 1;
                }
            }
        };
    }

    #[inline(always)]
    unsafe fn load_f32(p: *const f32) -> __m256 {
        _mm256_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn load_f16(p: *const f16) -> __m256 {
        _mm256_cvtph_ps(_mm_loadu_si128(p.cast()))
    }
    #[inline(always)]
    unsafe fn load_u16(p: *const u16) -> __m256 {
        _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(_mm_loadu_si128(p.cast())))
    }

    span_avx!(span_f32, f32, load_f32);
    span_avx!(span_f16, f16, load_f16);
    span_avx!(span_u16, u16, load_u16);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: Sample>(make: impl Fn(usize) -> T) {
        // Lengths around the block, chunk and span edges, so every tail path runs; input counts
        // of one group (7 with one zero pattern skipped), several groups, and uneven groups.
        for (len, n) in [
            1,
            47,
            48,
            49,
            24 * 7 + 5,
            3072 + 48,
            SPAN - 1,
            SPAN + 49,
            2 * SPAN + 3,
        ]
        .into_iter()
        .flat_map(|len| [(len, 7), (len, 20), (len, 13)])
        {
            let data: Vec<Vec<T>> = (0..n)
                .map(|k| (0..len).map(|i| make(i * 31 + k * 7)).collect())
                .collect();
            let xs: Vec<&[T]> = data.iter().map(Vec::as_slice).collect();
            let mut pats: Vec<Pattern> = (0..n)
                .map(|k| rgb_pattern([0.1 * k as f32, -0.7, 1.0 / (k + 1) as f32]))
                .collect();
            pats[3] = [0.0; PATTERN];
            let bias = rgb_pattern([0.25, 0.0, -1.0]);
            let mut a = vec![f32::NAN; len];
            let mut b = vec![f32::NAN; len];
            weighted_sum(&xs, &pats, &bias, &mut a);
            weighted_sum_portable(&xs, &pats, &bias, &mut b);
            for (j, (p, q)) in a.iter().zip(&b).enumerate() {
                // Both sum the same 7 products in the same order; FMA rounds once per product
                // where the portable path may round twice: ≤ 2 ulp per term of the running sum.
                let scale: f32 = xs
                    .iter()
                    .zip(&pats)
                    .map(|(x, p)| (p[j % PATTERN] * x[j].value()).abs())
                    .sum::<f32>()
                    + bias[j % PATTERN].abs();
                assert!(
                    (p - q).abs() <= 16.0 * f32::EPSILON * scale.max(1e-30),
                    "len {len} lane {j}: simd {p} vs portable {q}"
                );
            }
        }
    }

    /// The grouped SIMD sum is the FMA chain `bias, then + p_k·x_k for k = 0, 1, …` in input
    /// order, bit for bit, whatever the grouping (20 inputs are 4 groups of 5; 0 inputs leave
    /// the bias).
    #[test]
    fn grouped_simd_sum_is_the_in_order_fma_chain_bit_for_bit() {
        if !simd_available() {
            eprintln!("no AVX2/FMA/F16C here: the portable path is the only path");
            return;
        }
        for n in [0usize, 1, 5, 6, 7, 20, 23] {
            let len = SPAN + 3072 + 97;
            let data: Vec<Vec<f32>> = (0..n)
                .map(|k| {
                    (0..len)
                        .map(|i| ((i * 37 + k * 11) % 997) as f32 / 31.0 - 9.0)
                        .collect()
                })
                .collect();
            let xs: Vec<&[f32]> = data.iter().map(Vec::as_slice).collect();
            let pats: Vec<Pattern> = (0..n)
                .map(|k| {
                    rgb_pattern([0.3 + k as f32, -1.0 / (k + 2) as f32, 0.01 * k as f32 + 0.5])
                })
                .collect();
            let bias = rgb_pattern([0.125, -3.0, 7.5]);
            let mut got = vec![f32::NAN; len];
            weighted_sum(&xs, &pats, &bias, &mut got);
            for (j, g) in got.iter().enumerate() {
                let want = xs.iter().zip(&pats).fold(bias[j % PATTERN], |a, (x, p)| {
                    p[j % PATTERN].mul_add(x[j], a)
                });
                assert_eq!(
                    g.to_bits(),
                    want.to_bits(),
                    "n {n} sample {j}: {g} vs {want}"
                );
            }
        }
    }

    #[test]
    fn simd_span_matches_portable_for_every_sample_type() {
        check(|i| ((i % 1000) as f32 / 77.0) - 3.0);
        check(|i| f16::from_f32(((i % 1000) as f32 / 77.0) - 3.0));
        check(|i| (i % 65536) as u16);
    }
}
