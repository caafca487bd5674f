//! Demosaicing of Bayer frames: Malvar–He–Cutler's gradient-corrected linear interpolation
//! ([`demosaic_mhc`]; "High-quality linear interpolation for demosaicing of Bayer-patterned
//! color images", ICASSP 2004), the bilinear baseline ([`demosaic_bilinear`]) and the inverse
//! sampling ([`mosaic`]). Frames are f32, the mosaic one plane, the result planar RGB (R plane,
//! then G, then B).
//!
//! Both methods keep the measured sample at its own site and interpolate the two missing colours
//! with 5×5 filters (÷ 8). With `c` the site, `h1`/`v1` the sums of its two horizontal/vertical
//! neighbours at distance 1, `d1` of its four diagonal neighbours, `h2`/`v2` of its two
//! horizontal/vertical neighbours at distance 2, Malvar–He–Cutler's filters (the paper's
//! figure 2) are:
//!
//! | estimate | where | filter × 8 |
//! | --- | --- | --- |
//! | G | at R and at B | `4c + 2(h1 + v1) − (h2 + v2)` |
//! | the horizontal neighbours' colour | at G (R at G in an R row, B at G in a B row) | `5c + 4h1 − d1 − h2 + ½v2` |
//! | the vertical neighbours' colour | at G (B at G in an R row, R at G in a B row) | `5c + 4v1 − d1 − v2 + ½h2` |
//! | the diagonal colour | at R (B) and at B (R) | `6c + 2d1 − 1.5(h2 + v2)` |
//!
//! and bilinear's `2(h1 + v1)`, `4h1`, `4v1`, `2d1`. Every filter is symmetric about the site,
//! and per colour of the mosaic its taps sum to 8 (the colour estimated) or 0 (the others), so
//! both methods reproduce a signal linear in x and y exactly.
//!
//! Borders are mirrored without repeating the edge sample (`−1 → 1`, `w → w − 2`), periodically
//! for frames narrower than the filters (a 2-wide frame reads columns `0 1 0 1 0 1`): a mirror of
//! this kind maps a column to one of the same parity, so the reflected samples keep their
//! colours of the pattern. Any width and height of 2 or more works.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The colour filter array's 2×2 tile, read row by row from the top-left pixel. Serde,
/// `FromStr` and `Display` use the lowercase names `rggb`, `bggr`, `grbg`, `gbrg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CfaPattern {
    /// R G / G B.
    Rggb,
    /// B G / G R.
    Bggr,
    /// G R / B G.
    Grbg,
    /// G B / R G.
    Gbrg,
}

/// A string that names no [`CfaPattern`] (the `FromStr` error).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown CFA pattern {value:?}: expected `rggb`, `bggr`, `grbg` or `gbrg`")]
pub struct UnknownCfaPattern {
    /// The string given.
    pub value: String,
}

impl CfaPattern {
    /// Every pattern.
    pub const ALL: [Self; 4] = [Self::Rggb, Self::Bggr, Self::Grbg, Self::Gbrg];

    /// The lowercase name.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Rggb => "rggb",
            Self::Bggr => "bggr",
            Self::Grbg => "grbg",
            Self::Gbrg => "gbrg",
        }
    }

    /// The tile's colours (0 R, 1 G, 2 B), `[row][column]`.
    #[must_use]
    pub fn tile(self) -> [[usize; 2]; 2] {
        match self {
            Self::Rggb => [[0, 1], [1, 2]],
            Self::Bggr => [[2, 1], [1, 0]],
            Self::Grbg => [[1, 0], [2, 1]],
            Self::Gbrg => [[1, 2], [0, 1]],
        }
    }

    /// The colour (0 R, 1 G, 2 B) sampled at pixel `(x, y)`.
    #[must_use]
    pub fn color_at(self, x: usize, y: usize) -> usize {
        self.tile()[y & 1][x & 1]
    }
}

impl std::fmt::Display for CfaPattern {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for CfaPattern {
    type Err = UnknownCfaPattern;
    fn from_str(s: &str) -> Result<Self, UnknownCfaPattern> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownCfaPattern {
                value: s.to_string(),
            })
    }
}

/// Samples planar RGB (`3·w·h`) through the pattern: `out[y·w + x]` is the pattern's colour at
/// `(x, y)` (`w·h`).
///
/// # Panics
/// If the lengths do not match the sizes.
pub fn mosaic(
    planar_rgb: &[f32],
    width: usize,
    height: usize,
    pattern: CfaPattern,
    out: &mut [f32],
) {
    let n = width * height;
    assert_eq!(planar_rgb.len(), 3 * n, "planar RGB of {width}×{height}");
    assert_eq!(out.len(), n, "a mosaic of {width}×{height}");
    for (y, row) in out.chunks_exact_mut(width.max(1)).enumerate() {
        for (x, v) in row.iter_mut().enumerate() {
            *v = planar_rgb[pattern.color_at(x, y) * n + y * width + x];
        }
    }
}

/// Malvar–He–Cutler demosaicing of `mosaic` (`w·h`) into planar RGB `out_planar_rgb` (`3·w·h`),
/// rows in parallel on rayon's pool (see the module comment for the filters and the borders).
///
/// # Panics
/// If `width` or `height` is below 2, or the lengths do not match the sizes.
pub fn demosaic_mhc(
    mosaic: &[f32],
    width: usize,
    height: usize,
    pattern: CfaPattern,
    out_planar_rgb: &mut [f32],
) {
    demosaic::<true>(mosaic, width, height, pattern, out_planar_rgb);
}

/// Bilinear demosaicing (the baseline): each missing colour the mean of its nearest samples,
/// with [`demosaic_mhc`]'s borders, layout and panics.
///
/// # Panics
/// If `width` or `height` is below 2, or the lengths do not match the sizes.
pub fn demosaic_bilinear(
    mosaic: &[f32],
    width: usize,
    height: usize,
    pattern: CfaPattern,
    out_planar_rgb: &mut [f32],
) {
    demosaic::<false>(mosaic, width, height, pattern, out_planar_rgb);
}

/// The mirrored index of `i` (which may lie 2 outside) in `0..n`, `n ≥ 2`: reflection about the
/// edge samples without repeating them, with period `2(n − 1)`.
fn reflect(i: isize, n: usize) -> usize {
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    (if m >= n as isize { period - m } else { m }) as usize
}

/// The margin the 5×5 filters read outside the frame.
const PAD: usize = 2;

fn demosaic<const MHC: bool>(
    mosaic: &[f32],
    w: usize,
    h: usize,
    pattern: CfaPattern,
    out: &mut [f32],
) {
    assert!(
        w >= 2 && h >= 2,
        "demosaicing needs at least 2×2 pixels, got {w}×{h}"
    );
    let n = w * h;
    assert_eq!(mosaic.len(), n, "a mosaic of {w}×{h}");
    assert_eq!(out.len(), 3 * n, "planar RGB of {w}×{h}");
    let pw = w + 2 * PAD;
    let mut pad = vec![0.0f32; pw * (h + 2 * PAD)];
    pad.par_chunks_mut(pw).enumerate().for_each(|(py, row)| {
        let src = &mosaic[reflect(py as isize - PAD as isize, h) * w..][..w];
        row[PAD..PAD + w].copy_from_slice(src);
        for k in 1..=PAD {
            row[PAD - k] = src[reflect(-(k as isize), w)];
            row[PAD + w - 1 + k] = src[reflect((w - 1 + k) as isize, w)];
        }
    });
    let (r, rest) = out.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    r.par_chunks_mut(w)
        .zip(g.par_chunks_mut(w))
        .zip(b.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((r, g), b))| {
            let tile = pattern.tile()[y & 1];
            let green_parity = usize::from(tile[1] == 1);
            // The row's own colour (R or B) beside green, and the other one.
            let (own, other) = if tile[1 - green_parity] == 0 {
                (r, b)
            } else {
                (b, r)
            };
            let rows: [&[f32]; 5] = std::array::from_fn(|k| &pad[(y + k) * pw..][..pw]);
            row::<MHC>(rows, w, green_parity, g, own, other);
        });
}

/// One output row from the five padded mosaic rows around it (`rows[2]` its own): `green` is
/// the row's green parity (the column parity of its green sites), `own` the plane of the row's
/// other colour, `other` the third plane.
#[inline(always)]
fn row<const MHC: bool>(
    rows: [&[f32]; 5],
    w: usize,
    green: usize,
    g: &mut [f32],
    own: &mut [f32],
    other: &mut [f32],
) {
    // Windows of length w at column offsets −2 … 2 (padded column x + 2 is pixel x).
    let at = |k: usize, dx: usize| &rows[k][dx..dx + w];
    let (m2, m1, c, p1, p2) = (at(2, 0), at(2, 1), at(2, 2), at(2, 3), at(2, 4));
    let (u1l, u1, u1r) = (at(1, 1), at(1, 2), at(1, 3));
    let (d1l, d1, d1r) = (at(3, 1), at(3, 2), at(3, 3));
    let (u2, d2) = (at(0, 2), at(4, 2));
    let (g, own, other) = (&mut g[..w], &mut own[..w], &mut other[..w]);
    for x in 0..w {
        let cc = c[x];
        let h1 = m1[x] + p1[x];
        let v1 = u1[x] + d1[x];
        let dg = (u1l[x] + u1r[x]) + (d1l[x] + d1r[x]);
        let h2 = m2[x] + p2[x];
        let v2 = u2[x] + d2[x];
        let (at_rb, horizontal, vertical, diagonal) = if MHC {
            (
                0.125 * (4.0 * cc + 2.0 * (h1 + v1) - (h2 + v2)),
                0.125 * (5.0 * cc + 4.0 * h1 - dg - h2 + 0.5 * v2),
                0.125 * (5.0 * cc + 4.0 * v1 - dg - v2 + 0.5 * h2),
                0.125 * (6.0 * cc + 2.0 * dg - 1.5 * (h2 + v2)),
            )
        } else {
            (0.25 * (h1 + v1), 0.5 * h1, 0.5 * v1, 0.25 * dg)
        };
        if x & 1 == green {
            (g[x], own[x], other[x]) = (cc, horizontal, vertical);
        } else {
            (g[x], own[x], other[x]) = (at_rb, cc, diagonal);
        }
    }
}
