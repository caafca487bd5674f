//! The reduced relight for 4:2:0 outputs: each planar f16 photograph is converted once,
//! when it arrives, into a *detail form* — linear luma at full resolution plus the linear R, G, B
//! means of each 2×2 block — 1.75 planes instead of 3, so a relight reads 58% of the bytes. The
//! relight of that form is fused with the display transform and the 8-bit Y'CbCr 4:2:0 encode, one
//! band of 16 rows at a time on rayon's pool, so no full-frame f32 image exists.
//!
//! What is exact and what is not: the block means relight exactly (relighting is linear per
//! channel, and averaging commutes with it), so each block's mean colour is the full path's. The
//! luma detail inside a block is relit with the luma-weighted coefficient
//! `e_k = 0.2126 a_k + 0.7152 b_k + 0.0722 d_k` of each photograph's RGB coefficient
//! `(a_k, b_k, d_k)`; that is exact when the coefficients are grey or the block's chroma is
//! constant, and otherwise misses the chroma detail the colour weighting would have added (a
//! 4:2:0 output drops most of it anyway). `cargo bench --bench relight` prints the error against
//! the full RGB path; the report's Pareto plot carries it as the "4:2:0 detail form" point.

use super::kernel::{Pattern, Sample, PATTERN};
use half::f16;
use rayon::prelude::*;
use relume_color::{encode_420_band, Encode8};

/// BT.709 luma weights of linear RGB (the ones the runtime's conversion of the frames uses).
pub use relume_color::LUMA;

/// Chroma rows per band of the fused relight-and-encode (16 luma rows).
const BAND: usize = 8;

/// One photograph in the detail form.
#[derive(Clone, Debug, Default)]
pub struct DetailPhoto {
    /// Width and height (even).
    pub width: usize,
    pub height: usize,
    /// Linear luma, `width·height`.
    pub luma: Vec<f16>,
    /// Block means: R plane, G plane, B plane, each `width/2 · height/2`.
    pub low: Vec<f16>,
}

/// Converts a planar f16 RGB photograph (`RRR…GGG…BBB…`, `w·h` each; `w`, `h` even) into `out`,
/// reusing its buffers. Parallel over row pairs (the runtime's conversion,
/// [`relume_color::detail_form_into`], which `relume process` runs once per arriving frame).
///
/// # Panics
/// If `w` or `h` is odd or `planar` is not `3·w·h` samples.
pub fn to_detail_form(planar: &[f16], w: usize, h: usize, out: &mut DetailPhoto) {
    assert!(
        w.is_multiple_of(2) && h.is_multiple_of(2),
        "the detail form needs even sizes"
    );
    out.width = w;
    out.height = h;
    out.luma.resize(w * h, f16::ZERO);
    out.low.resize(3 * (w / 2) * (h / 2), f16::ZERO);
    relume_color::detail_form_into(planar, w, h, &mut out.luma, &mut out.low);
}

/// Relights photographs in the detail form with RGB coefficients and encodes the result as a
/// full-range BT.709 Y'CbCr 4:2:0 frame (the Y4M sink's `C420jpeg` planes) into `out`, in bands
/// of 16 rows (relight of the band, then its encode, while it is in cache).
///
/// # Panics
/// If the photographs differ in size or the coefficient count differs.
pub fn relight_encode_420(
    photos: &[&DetailPhoto],
    coefs: &[[f32; 3]],
    enc: &Encode8,
    out: &mut Vec<u8>,
) {
    let Some(first) = photos.first() else {
        out.clear();
        return;
    };
    let (w, h) = (first.width, first.height);
    assert!(photos.iter().all(|p| p.width == w && p.height == h));
    let luma: Vec<&[f16]> = photos.iter().map(|p| p.luma.as_slice()).collect();
    let low: Vec<&[f16]> = photos.iter().map(|p| p.low.as_slice()).collect();
    relight_encode_420_views(w, h, &luma, &low, coefs, enc, out);
}

/// [`relight_encode_420`] on views of the forms: photograph `k`'s luma `luma[k]` (`w·h`) and
/// block means `low[k]` (`3·w/2·h/2`), e.g. the runtime's per-frame
/// `relume_pipeline::image::DetailForm`s.
///
/// # Panics
/// If a view's length or the coefficient count does not match.
pub fn relight_encode_420_views(
    w: usize,
    h: usize,
    luma: &[&[f16]],
    low: &[&[f16]],
    coefs: &[[f32; 3]],
    enc: &Encode8,
    out: &mut Vec<u8>,
) {
    assert!(luma.len() == coefs.len() && low.len() == coefs.len());
    let (cw, ch) = (w / 2, h / 2);
    assert!(luma.iter().all(|l| l.len() == w * h));
    assert!(low.iter().all(|l| l.len() == 3 * cw * ch));
    out.resize(w * h + 2 * cw * ch, 0);
    let zero: Pattern = [0.0; PATTERN];
    let e: Vec<Pattern> = coefs
        .iter()
        .map(|c| [LUMA[0] * c[0] + LUMA[1] * c[1] + LUMA[2] * c[2]; PATTERN])
        .collect();
    let per_ch: Vec<Vec<Pattern>> = (0..3)
        .map(|k| coefs.iter().map(|c| [c[k]; PATTERN]).collect())
        .collect();
    let (yp, rest) = out.split_at_mut(w * h);
    let (cbp, crp) = rest.split_at_mut(cw * ch);
    yp.par_chunks_mut(2 * BAND * w)
        .zip(cbp.par_chunks_mut(BAND * cw))
        .zip(crp.par_chunks_mut(BAND * cw))
        .enumerate()
        .for_each(|(band, ((y, cb), cr))| {
            // Per-thread scratch, kept across bands and frames: a fresh 200 KB pair per rayon
            // job was above glibc's mmap threshold, so every job paid page faults and zeroing.
            thread_local! {
                static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
                    const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
            }
            SCRATCH.with(|s| {
                let (detail, lows) = &mut *s.borrow_mut();
                detail.resize(2 * BAND * w, 0.0);
                lows.resize(3 * BAND * cw, 0.0);
                let rows = cb.len() / cw;
                let detail = &mut detail[..2 * rows * w];
                f16::span(detail, luma, 2 * band * BAND * w, &e, &zero);
                let (l0, rest) = lows.split_at_mut(BAND * cw);
                let (l1, l2) = rest.split_at_mut(BAND * cw);
                for (k, l) in [l0, l1, l2].into_iter().enumerate() {
                    let start = k * cw * ch + band * BAND * cw;
                    f16::span(&mut l[..rows * cw], low, start, &per_ch[k], &zero);
                }
                let n = rows * cw;
                encode_420_band(
                    enc,
                    w,
                    detail,
                    [
                        &lows[..n],
                        &lows[BAND * cw..BAND * cw + n],
                        &lows[2 * BAND * cw..2 * BAND * cw + n],
                    ],
                    y,
                    cb,
                    cr,
                );
            })
        });
}

/// Bytes one [`relight_encode_420`] reads (the photographs in the detail form).
#[must_use]
pub fn detail_bytes(photos: &[&DetailPhoto]) -> usize {
    photos
        .iter()
        .map(|p| 2 * (p.luma.len() + p.low.len()))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use relume_pipeline::sink::{to_ycbcr_planes, Display8, Y4mChroma};
    use relume_pipeline::{Image, Layout};

    /// Photographs whose colour differences (R − Y, B − Y) are constant over each 2×2 block (a
    /// block colour plus a per-pixel grey level), relit with grey coefficients: the detail form
    /// is exact there, so its 4:2:0 frame may differ from the full RGB path's only through the
    /// f16 rounding of the stored luma and block means.
    #[test]
    fn detail_form_matches_the_full_path_where_it_is_exact() {
        let (w, h, n) = (52usize, 38usize, 5usize);
        let mut planar = Vec::new();
        let mut forms = Vec::new();
        for k in 0..n {
            let mut p = vec![f16::ZERO; 3 * w * h];
            for y in 0..h {
                for x in 0..w {
                    let (bx, by) = (x / 2, y / 2);
                    let col = [
                        0.2 + 0.05 * ((bx + k) % 7) as f32,
                        0.3 + 0.04 * ((by + 2 * k) % 5) as f32,
                        0.1 + 0.03 * ((bx + by) % 9) as f32,
                    ];
                    let grey = 0.1 * (((x * 3 + y * 5 + k) % 11) as f32 / 11.0);
                    for c in 0..3 {
                        p[c * w * h + y * w + x] = f16::from_f32(col[c] + grey);
                    }
                }
            }
            let mut d = DetailPhoto::default();
            to_detail_form(&p, w, h, &mut d);
            forms.push(d);
            planar.push(p);
        }
        let coefs: Vec<[f32; 3]> = (0..n).map(|k| [0.1 + 0.05 * k as f32; 3]).collect();
        let enc = Encode8::new(Display8::default());
        let refs: Vec<&DetailPhoto> = forms.iter().collect();
        let mut got = Vec::new();
        relight_encode_420(&refs, &coefs, &enc, &mut got);
        let inputs: Vec<&[f16]> = planar.iter().map(Vec::as_slice).collect();
        let mut full = vec![0.0f32; 3 * w * h];
        crate::relight::relight_planar_f16(&inputs, &coefs, w * h, &mut full).unwrap();
        let img = Image::from_vec(w, h, Layout::Planar, full).unwrap();
        let mut want = Vec::new();
        to_ycbcr_planes(&enc, &img, Y4mChroma::C420Jpeg, &mut want);
        assert_eq!(got.len(), want.len());
        // f16 rounding (relative 2^-11) of the stored values, times the sRGB slope at the
        // darkest relit sample here (≈ 0.1 linear: ≈ 430 codes per unit), is < 0.5 code; with the
        // 8-bit rounding on either side that is at most 1 code, and 2 leaves room for the
        // fixed-point chroma rounding of a 2×2 mean.
        let max = got
            .iter()
            .zip(&want)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        assert!(max <= 2, "max code difference {max}");
    }
}
