//! The register-blocked weighted-sum kernel behind every relight: `out = bias + Σ_k pat_k ⊙ x_k`
//! over f32, f16 or u16 samples, where `pat_k` is a 24-lane coefficient pattern (an RGB
//! coefficient repeated for interleaved photographs, one value for a plane).
//!
//! Why it is shaped this way: adding one photograph at a time into an output chunk (as
//! [`super::relight_photo_at_a_time`] does) loads and stores each output sample N times (from
//! L1/L2) and reads each input in short runs, one stream after another. This kernel keeps a
//! block of 48 output lanes in six AVX registers while it walks a group of at most 6 inputs,
//! and adds the groups one after another into an L1-resident chunk of 3072 output samples:
//! each input is read once, in 6–12 KB runs, with few streams in flight, which is what the
//! hardware prefetchers follow (a single pass over all 20 inputs per block measured 0.46–0.84
//! of the triad for f32; see `avx2`).
//!
//! Backends: `avx2` (AVX2/FMA/F16C, chosen at run time in [`Sample::span`]) and
//! `portable` (plain Rust the compiler vectorises for the baseline target), which is the
//! reference the tests compare the SIMD path with.

use half::f16;
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
mod avx2;
mod portable;

pub use portable::span_portable;

/// Lanes of a coefficient pattern: the LCM of 3 interleaved channels and 8 AVX lanes.
pub(crate) const PATTERN: usize = 24;
/// Output lanes kept in registers while all inputs are summed (six AVX registers).
const BLOCK: usize = 48;
/// Output samples per parallel work item (a multiple of `BLOCK`, so every item starts in phase
/// with the pattern). 48 KiB of f32 output: large enough that rayon's per-item cost is noise.
pub(crate) const SPAN: usize = BLOCK * 256;

/// One lane pattern per input.
pub(crate) type Pattern = [f32; PATTERN];

/// A sample type the kernel reads.
pub trait Sample: Copy + Send + Sync + 'static {
    /// The value as f32 (the portable path).
    fn value(self) -> f32;
    /// This type's AVX2 span (`avx2`), with [`Self::span`]'s contract.
    ///
    /// # Safety
    /// The CPU must support AVX2, FMA and F16C, and every input must hold at least
    /// `start + out.len()` samples.
    #[cfg(target_arch = "x86_64")]
    #[doc(hidden)]
    unsafe fn span_avx2(
        out: &mut [f32],
        xs: &[&[Self]],
        start: usize,
        pats: &[Pattern],
        bias: &Pattern,
    );
    /// `out[j] = bias[j % 24] + Σ_k pats[k][j % 24] · xs[k][start + j]` for `j < out.len()`.
    /// `start` must be a multiple of [`PATTERN`]. The AVX2 span where the CPU has AVX2, FMA
    /// and F16C (detected at run time), else [`span_portable`].
    ///
    /// # Panics
    /// If an input holds fewer than `start + out.len()` samples.
    fn span(out: &mut [f32], xs: &[&[Self]], start: usize, pats: &[Pattern], bias: &Pattern) {
        #[cfg(target_arch = "x86_64")]
        if avx2::available() && xs.iter().all(|x| x.len() >= start + out.len()) {
            // SAFETY: AVX2, FMA and F16C were detected just above (`avx2::available`), and
            // every input was just checked to hold `start + out.len()` samples.
            unsafe { Self::span_avx2(out, xs, start, pats, bias) };
            return;
        }
        span_portable(out, xs, start, pats, bias);
    }
}

impl Sample for f32 {
    #[inline]
    fn value(self) -> f32 {
        self
    }
    /// # Safety
    /// As [`Sample::span_avx2`].
    #[cfg(target_arch = "x86_64")]
    unsafe fn span_avx2(
        out: &mut [f32],
        xs: &[&[Self]],
        start: usize,
        pats: &[Pattern],
        bias: &Pattern,
    ) {
        // SAFETY: this function's contract (CPU features, input lengths) is `span_f32`'s.
        unsafe { avx2::span_f32(out, xs, start, pats, bias) };
    }
}

impl Sample for f16 {
    #[inline]
    fn value(self) -> f32 {
        self.to_f32()
    }
    /// # Safety
    /// As [`Sample::span_avx2`].
    #[cfg(target_arch = "x86_64")]
    unsafe fn span_avx2(
        out: &mut [f32],
        xs: &[&[Self]],
        start: usize,
        pats: &[Pattern],
        bias: &Pattern,
    ) {
        // SAFETY: this function's contract (CPU features, input lengths) is `span_f16`'s.
        unsafe { avx2::span_f16(out, xs, start, pats, bias) };
    }
}

impl Sample for u16 {
    #[inline]
    fn value(self) -> f32 {
        f32::from(self)
    }
    /// # Safety
    /// As [`Sample::span_avx2`].
    #[cfg(target_arch = "x86_64")]
    unsafe fn span_avx2(
        out: &mut [f32],
        xs: &[&[Self]],
        start: usize,
        pats: &[Pattern],
        bias: &Pattern,
    ) {
        // SAFETY: this function's contract (CPU features, input lengths) is `span_u16`'s.
        unsafe { avx2::span_u16(out, xs, start, pats, bias) };
    }
}

/// Whether the SIMD path is taken on this CPU.
#[must_use]
pub fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2::available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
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
pub(crate) fn rgb_pattern(c: [f32; 3]) -> Pattern {
    std::array::from_fn(|k| c[k % 3])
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
