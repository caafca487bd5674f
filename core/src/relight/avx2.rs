//! The AVX2 + FMA + F16C backend of the photograph-at-a-time f16 accumulate `o += c ⊙ x`
//! ([`super::relight_photo_at_a_time`] on mixed f32/f16 bases): F16C conversion fused with the
//! FMA, 24 samples (three registers) at a time. `accumulate_f16` in the parent module chooses
//! it at run time; the portable path ([`super::accumulate_f16_portable`]) is the reference.

use half::f16;
use std::arch::x86_64::*;

/// `o[i] += c[i % 3] · x[i]` for `i < min(o.len(), x.len())`, in FMAs.
#[target_feature(enable = "avx2,fma,f16c")]
pub(crate) fn accumulate_f16(o: &mut [f32], x: &[f16], c: &[f32; 3]) {
    let n = o.len().min(x.len());
    let mut pat = [0.0f32; 24];
    for (k, p) in pat.iter_mut().enumerate() {
        *p = c[k % 3];
    }
    // SAFETY: `pat` holds 24 lanes; the loads read lanes 0..8, 8..16 and 16..24.
    let (p0, p1, p2) = unsafe {
        (
            _mm256_loadu_ps(pat.as_ptr()),
            _mm256_loadu_ps(pat.as_ptr().add(8)),
            _mm256_loadu_ps(pat.as_ptr().add(16)),
        )
    };
    let op = o.as_mut_ptr();
    let xp = x.as_ptr().cast::<u16>();
    let mut i = 0;
    while i + 24 <= n {
        // SAFETY: `i + 24 <= n <= min(o.len(), x.len())`: the 24 samples from `i` are inside
        // both `o` and `x` (an f16 is 16 bits, so `xp` reads the same samples as `u16`s).
        unsafe {
            let x0 = _mm256_cvtph_ps(_mm_loadu_si128(xp.add(i).cast()));
            let x1 = _mm256_cvtph_ps(_mm_loadu_si128(xp.add(i + 8).cast()));
            let x2 = _mm256_cvtph_ps(_mm_loadu_si128(xp.add(i + 16).cast()));
            _mm256_storeu_ps(
                op.add(i),
                _mm256_fmadd_ps(p0, x0, _mm256_loadu_ps(op.add(i))),
            );
            _mm256_storeu_ps(
                op.add(i + 8),
                _mm256_fmadd_ps(p1, x1, _mm256_loadu_ps(op.add(i + 8))),
            );
            _mm256_storeu_ps(
                op.add(i + 16),
                _mm256_fmadd_ps(p2, x2, _mm256_loadu_ps(op.add(i + 16))),
            );
        }
        i += 24;
    }
    while i < n {
        // SAFETY: `i < n <= o.len()`.
        unsafe { *op.add(i) += pat[i % 24] * f16::to_f32(x[i]) };
        i += 1;
    }
}
