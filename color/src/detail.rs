//! The 4:2:0 *detail form* of a planar f16 RGB frame: linear BT.709 luma ([`LUMA`]) at full
//! resolution plus the linear R, G, B means of each 2×2 block (1.75 planes instead of 3), what the
//! reduced relight of 4:2:0 outputs reads. [`detail_form_into`] converts on rayon's pool,
//! [`convert_detail_form`] on either rayon's pool or the calling thread; row pairs go through
//! AVX2 and F16C where the CPU has them, with the portable path's order of operations, so both
//! give the same bits (checked in the tests).

use half::f16;
use half::slice::HalfFloatSliceExt;
use rayon::prelude::*;

/// BT.709 luma weights of linear RGB.
pub const LUMA: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// Converts planar f16 RGB (`3·w·h`; `w`, `h` even) into linear luma `luma` (`w·h`) and the 2×2
/// block means `low` (R, G, B planes of `w/2·h/2`). Parallel over row pairs; the f16 ↔ f32
/// conversions go through `half`'s slice conversions (F16C where the CPU has it).
///
/// # Panics
/// If the lengths do not match the sizes.
pub fn detail_form_into(planar: &[f16], w: usize, h: usize, luma: &mut [f16], low: &mut [f16]) {
    convert_detail_form(planar, w, h, luma, low, true);
}

/// [`detail_form_into`], on rayon's pool (`parallel`) or on the calling thread (what a caller
/// that converts on its own thread, beside busy rayon workers, wants).
///
/// # Panics
/// If `w` or `h` is odd, or the lengths do not match the sizes.
pub fn convert_detail_form(
    planar: &[f16],
    w: usize,
    h: usize,
    luma: &mut [f16],
    low: &mut [f16],
    parallel: bool,
) {
    assert!(
        w.is_multiple_of(2) && h.is_multiple_of(2),
        "the detail form needs even sizes"
    );
    let (n, cw, ch) = (w * h, w / 2, h / 2);
    assert_eq!(planar.len(), 3 * n);
    assert_eq!(luma.len(), n);
    assert_eq!(low.len(), 3 * cw * ch);
    let (r, g, b) = (&planar[..n], &planar[n..2 * n], &planar[2 * n..]);
    let (lr, rest) = low.split_at_mut(cw * ch);
    let (lg, lb) = rest.split_at_mut(cw * ch);
    let pair = |(fr, fg, fb, out): &mut (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>),
                (pair, (((y, lr), lg), lb)): (
        usize,
        (((&mut [f16], &mut [f16]), &mut [f16]), &mut [f16]),
    )| {
        let o = 2 * pair * w;
        let rows = [&r[o..o + 2 * w], &g[o..o + 2 * w], &b[o..o + 2 * w]];
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if avx::available() {
            // SAFETY: AVX2 and F16C were detected just above; the function checks the lengths.
            done = unsafe { avx::row_pair(rows, w, y, [&mut *lr, &mut *lg, &mut *lb]) };
        }
        if done < w {
            row_pair_portable(rows, w, done, y, [lr, lg, lb], (fr, fg, fb, out));
        }
    };
    let scratch = || {
        (
            vec![0.0f32; 2 * w],
            vec![0.0f32; 2 * w],
            vec![0.0f32; 2 * w],
            vec![0.0f32; 2 * w],
        )
    };
    if parallel {
        luma.par_chunks_mut(2 * w)
            .zip(lr.par_chunks_mut(cw))
            .zip(lg.par_chunks_mut(cw))
            .zip(lb.par_chunks_mut(cw))
            .enumerate()
            .for_each_init(scratch, pair);
    } else {
        let mut s = scratch();
        luma.chunks_mut(2 * w)
            .zip(lr.chunks_mut(cw))
            .zip(lg.chunks_mut(cw))
            .zip(lb.chunks_mut(cw))
            .enumerate()
            .for_each(|item| pair(&mut s, item));
    }
}

/// One row pair's conversion from pixel column `x0` (even) on: `rows` are the R, G, B planes'
/// two rows (`2·w` each), `y` the pair's luma rows, `low` the pair's block-mean rows. The
/// reference of the AVX2 path, with its order of operations (luma as `(wr·R + wg·G) + wb·B`
/// without FMA, block sums `(t0 + b0) + (t1 + b1)`), so the two agree bit for bit.
fn row_pair_portable(
    rows: [&[f16]; 3],
    w: usize,
    x0: usize,
    y: &mut [f16],
    low: [&mut [f16]; 3],
    (fr, fg, fb, out): (&mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>, &mut Vec<f32>),
) {
    let span = w - x0;
    for (f, plane) in [
        (&mut *fr, rows[0]),
        (&mut *fg, rows[1]),
        (&mut *fb, rows[2]),
    ] {
        f.resize(2 * span, 0.0);
        plane[x0..w].convert_to_f32_slice(&mut f[..span]);
        plane[w + x0..2 * w].convert_to_f32_slice(&mut f[span..]);
    }
    out.resize(2 * span, 0.0);
    for (((v, &r), &g), &b) in out.iter_mut().zip(&*fr).zip(&*fg).zip(&*fb) {
        *v = LUMA[0] * r + LUMA[1] * g + LUMA[2] * b;
    }
    y[x0..w].convert_from_f32_slice(&out[..span]);
    y[w + x0..2 * w].convert_from_f32_slice(&out[span..]);
    let cs = span / 2;
    let [lr, lg, lb] = low;
    for (plane, dst) in [(&*fr, lr), (&*fg, lg), (&*fb, lb)] {
        let (top, bottom) = plane.split_at(span);
        for (cx, m) in out[..cs].iter_mut().enumerate() {
            let (a, b) = (2 * cx, 2 * cx + 1);
            *m = 0.25 * ((top[a] + bottom[a]) + (top[b] + bottom[b]));
        }
        dst[x0 / 2..x0 / 2 + cs].convert_from_f32_slice(&out[..cs]);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use super::LUMA;
    use half::f16;
    use std::arch::x86_64::*;

    pub fn available() -> bool {
        static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *OK.get_or_init(|| is_x86_feature_detected!("avx2") && is_x86_feature_detected!("f16c"))
    }

    /// [`super::row_pair_portable`] over whole groups of 16 pixels from column 0; returns the
    /// columns done.
    ///
    /// # Safety
    /// The CPU must support AVX2 and F16C.
    #[target_feature(enable = "avx2,f16c")]
    pub unsafe fn row_pair(
        rows: [&[f16]; 3],
        w: usize,
        y: &mut [f16],
        mut low: [&mut [f16]; 3],
    ) -> usize {
        let cw = w / 2;
        assert!(rows.iter().all(|r| r.len() >= 2 * w) && y.len() >= 2 * w);
        assert!(low.iter().all(|l| l.len() >= cw));
        let groups = w / 16;
        let ld = |p: &[f16], at: usize| _mm256_cvtph_ps(_mm_loadu_si128(p.as_ptr().add(at).cast()));
        let st = |p: *mut f16, v: __m256| {
            _mm_storeu_si128(
                p.cast(),
                _mm256_cvtps_ph::<{ _MM_FROUND_TO_NEAREST_INT }>(v),
            );
        };
        let (wr, wg, wb) = (
            _mm256_set1_ps(LUMA[0]),
            _mm256_set1_ps(LUMA[1]),
            _mm256_set1_ps(LUMA[2]),
        );
        let quarter = _mm256_set1_ps(0.25);
        for gi in 0..groups {
            let x = 16 * gi;
            // [channel][row][half]: 8 pixels each.
            let mut v = [[[_mm256_setzero_ps(); 2]; 2]; 3];
            for (c, plane) in rows.iter().enumerate() {
                for row in 0..2 {
                    for half in 0..2 {
                        v[c][row][half] = ld(plane, row * w + x + 8 * half);
                    }
                }
            }
            for row in 0..2 {
                for half in 0..2 {
                    let l = _mm256_add_ps(
                        _mm256_add_ps(
                            _mm256_mul_ps(wr, v[0][row][half]),
                            _mm256_mul_ps(wg, v[1][row][half]),
                        ),
                        _mm256_mul_ps(wb, v[2][row][half]),
                    );
                    st(y.as_mut_ptr().add(row * w + x + 8 * half), l);
                }
            }
            for (c, dst) in low.iter_mut().enumerate() {
                // Column sums (t + b), then pair sums: hadd works within 128-bit lanes, so the
                // 64-bit quarters come out as (h0 0-3, h1 0-3, h0 4-7, h1 4-7) and one permute
                // restores the order.
                let s0 = _mm256_add_ps(v[c][0][0], v[c][1][0]);
                let s1 = _mm256_add_ps(v[c][0][1], v[c][1][1]);
                let hs = _mm256_castpd_ps(_mm256_permute4x64_pd(
                    _mm256_castps_pd(_mm256_hadd_ps(s0, s1)),
                    0xD8,
                ));
                st(dst.as_mut_ptr().add(8 * gi), _mm256_mul_ps(quarter, hs));
            }
        }
        16 * groups
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dispatched conversion (AVX2/F16C here when the CPU has it) against the portable row
    /// pairs, bit for bit: random values over f16's range with zeros, subnormals, negatives,
    /// the largest finite value and infinities, at widths that leave every tail length after the
    /// 16-pixel groups.
    #[test]
    fn the_simd_conversion_is_bit_identical_to_the_portable_conversion() {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let special = [
            0.0,
            -0.0,
            1e-7,
            -3e-6,
            65504.0,
            -65504.0,
            f32::INFINITY,
            0.5,
            1.0,
        ];
        for w in (2..=72).step_by(2).chain([1920]) {
            let h = 4;
            let n = w * h;
            let planar: Vec<f16> = (0..3 * n)
                .map(|_| {
                    let r = next();
                    if r % 7 == 0 {
                        f16::from_f32(special[(r >> 8) as usize % special.len()])
                    } else {
                        // Magnitudes 2^-14 … 2^8, either sign.
                        let m = ((r >> 11) as f64 / (1u64 << 53) as f64) * 22.0 - 14.0;
                        let v = 2f64.powf(m) * if r & 2 == 0 { 1.0 } else { -1.0 };
                        f16::from_f64(v)
                    }
                })
                .collect();
            let (cw, ch) = (w / 2, h / 2);
            let (mut luma, mut low) = (vec![f16::ZERO; n], vec![f16::ZERO; 3 * cw * ch]);
            detail_form_into(&planar, w, h, &mut luma, &mut low);
            let (mut pl, mut plo) = (vec![f16::ZERO; n], vec![f16::ZERO; 3 * cw * ch]);
            let mut scratch = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            let (lr, rest) = plo.split_at_mut(cw * ch);
            let (lg, lb) = rest.split_at_mut(cw * ch);
            for pair in 0..ch {
                let o = 2 * pair * w;
                let rows = [
                    &planar[o..o + 2 * w],
                    &planar[n + o..n + o + 2 * w],
                    &planar[2 * n + o..2 * n + o + 2 * w],
                ];
                let c = pair * cw..(pair + 1) * cw;
                row_pair_portable(
                    rows,
                    w,
                    0,
                    &mut pl[o..o + 2 * w],
                    [&mut lr[c.clone()], &mut lg[c.clone()], &mut lb[c]],
                    (
                        &mut scratch.0,
                        &mut scratch.1,
                        &mut scratch.2,
                        &mut scratch.3,
                    ),
                );
            }
            let bits = |v: &[f16]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&luma), bits(&pl), "luma at width {w}");
            assert_eq!(bits(&low), bits(&plo), "block means at width {w}");
        }
    }
}
