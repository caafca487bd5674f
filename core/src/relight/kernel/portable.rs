//! The portable weighted-sum span: plain Rust that the compiler vectorises for the baseline
//! target. It is the path on CPUs without AVX2/FMA/F16C (and on other architectures), and the
//! reference the tests compare the SIMD spans ([`super::avx2`]) with.

use super::{Pattern, Sample, BLOCK, PATTERN};

/// The portable span (also the tests' reference for the SIMD spans): the contract of
/// [`Sample::span`], in blocks of 48 output lanes.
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
