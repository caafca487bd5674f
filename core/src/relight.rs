//! Basis relighting: N basis photographs + weights + energies → the relit RGB image.
//!
//! Relighting is one weighted sum with an RGB coefficient per photograph (a triad-like, memory-bound
//! kernel). [`RelightPlan`] turns a fit (SH coefficients, light energies, weights) and the way the
//! basis was shown on the stage (SH patterns scaled to `[0,1]`) into those coefficients:
//!
//! `relit = Σ_k x₀ s_k (scale_k · S_k + offset_k · U) + Σ_i x_i (c_i / P_i) · L_i`
//!
//! with `S_k` the photograph under SH pattern `k`, `U` the uniform-light photograph (the `Y_00`
//! pattern is all-on, so `U = S_0`), `L_i` the photograph under local light `i`'s peak-1 pattern and
//! `P_i` the power that pattern delivers.

use half::f16;
use rayon::prelude::*;

/// Interleaved RGB photograph storage.
#[derive(Clone, Debug)]
pub enum PhotoData {
    F32(Vec<f32>),
    F16(Vec<f16>),
}

impl PhotoData {
    #[must_use]
    pub fn len(&self) -> usize {
        match self {
            PhotoData::F32(v) => v.len(),
            PhotoData::F16(v) => v.len(),
        }
    }
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Bytes per sample.
    #[must_use]
    pub(crate) fn sample_bytes(&self) -> usize {
        match self {
            PhotoData::F32(_) => 4,
            PhotoData::F16(_) => 2,
        }
    }
}

/// Errors of the relight kernel.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum RelightError {
    #[error("basis photograph {index} has {got} samples, expected {expected} (width*height*3)")]
    SizeMismatch {
        index: usize,
        got: usize,
        expected: usize,
    },
    #[error("{photos} photographs but {coefs} coefficients")]
    CountMismatch { photos: usize, coefs: usize },
    #[error("value {value} of photograph {index} at sample {sample} exceeds the f16 range (65504); store this basis as f32")]
    F16Overflow {
        index: usize,
        sample: usize,
        value: f32,
    },
}

/// A set of basis photographs of one size.
#[derive(Clone, Debug)]
pub struct BasisPhotos {
    pub width: usize,
    pub height: usize,
    pub photos: Vec<PhotoData>,
}

impl BasisPhotos {
    /// Checks every photograph has `width*height*3` samples.
    ///
    /// # Errors
    /// [`RelightError::SizeMismatch`] naming the first bad photograph.
    pub fn validate(&self) -> Result<(), RelightError> {
        let expected = self.width * self.height * 3;
        for (index, p) in self.photos.iter().enumerate() {
            if p.len() != expected {
                return Err(RelightError::SizeMismatch {
                    index,
                    got: p.len(),
                    expected,
                });
            }
        }
        Ok(())
    }

    /// Converts f32 photographs to f16. Values above the f16 range are an error (never Inf).
    ///
    /// # Errors
    /// [`RelightError::F16Overflow`] with the first offending sample.
    pub fn to_f16(&self) -> Result<BasisPhotos, RelightError> {
        let mut photos = Vec::with_capacity(self.photos.len());
        for (index, p) in self.photos.iter().enumerate() {
            photos.push(match p {
                PhotoData::F16(v) => PhotoData::F16(v.clone()),
                PhotoData::F32(v) => {
                    if let Some((sample, &value)) = v
                        .iter()
                        .enumerate()
                        .find(|(_, x)| x.abs() > 65504.0 || !x.is_finite())
                    {
                        return Err(RelightError::F16Overflow {
                            index,
                            sample,
                            value,
                        });
                    }
                    PhotoData::F16(v.iter().map(|&x| f16::from_f32(x)).collect())
                }
            });
        }
        Ok(BasisPhotos {
            width: self.width,
            height: self.height,
            photos,
        })
    }

    /// Bytes read by one relight.
    #[must_use]
    pub fn bytes(&self) -> usize {
        self.photos.iter().map(|p| p.len() * p.sample_bytes()).sum()
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2;
pub mod kernel;
pub mod ycc;

use kernel::{rgb_pattern, weighted_sum, Pattern, PATTERN};

/// Pixels per work item of the mixed-precision fallback (fits the output chunk and one input
/// chunk in L2).
const CHUNK_PIXELS: usize = 4096;

fn check_counts(
    photos: usize,
    coefs: usize,
    out: usize,
    expected: usize,
) -> Result<(), RelightError> {
    if coefs != photos {
        return Err(RelightError::CountMismatch { photos, coefs });
    }
    if out != expected {
        return Err(RelightError::SizeMismatch {
            index: usize::MAX,
            got: out,
            expected,
        });
    }
    Ok(())
}

/// `out = Σ_k coefs[k] ⊙ photos[k]` (per channel), data-parallel over pixel spans with the
/// register-blocked kernel ([`kernel`]) when every photograph has the same precision.
///
/// # Errors
/// Size or count mismatches.
pub fn relight(
    photos: &BasisPhotos,
    coefs: &[[f32; 3]],
    out: &mut [f32],
) -> Result<(), RelightError> {
    photos.validate()?;
    let expected = photos.width * photos.height * 3;
    check_counts(photos.photos.len(), coefs.len(), out.len(), expected)?;
    let pats: Vec<Pattern> = coefs.iter().map(|c| rgb_pattern(*c)).collect();
    let zero = [0.0; PATTERN];
    let f32s: Option<Vec<&[f32]>> = photos
        .photos
        .iter()
        .map(|p| match p {
            PhotoData::F32(v) => Some(v.as_slice()),
            PhotoData::F16(_) => None,
        })
        .collect();
    if let Some(xs) = f32s {
        weighted_sum(&xs, &pats, &zero, out);
        return Ok(());
    }
    let f16s: Option<Vec<&[f16]>> = photos
        .photos
        .iter()
        .map(|p| match p {
            PhotoData::F16(v) => Some(v.as_slice()),
            PhotoData::F32(_) => None,
        })
        .collect();
    if let Some(xs) = f16s {
        weighted_sum(&xs, &pats, &zero, out);
        return Ok(());
    }
    relight_photo_at_a_time(photos, coefs, out);
    Ok(())
}

/// The kernel the register-blocked one ([`kernel`]) replaced, kept for mixed f32/f16 bases and
/// as the benchmarks' baseline: one photograph at a time is added into an L2-sized output chunk
/// (each output sample is loaded and stored N times, the inputs are read in short runs one after
/// another). No size checks: `out` must hold `width·height·3` samples.
pub fn relight_photo_at_a_time(photos: &BasisPhotos, coefs: &[[f32; 3]], out: &mut [f32]) {
    let chunk = CHUNK_PIXELS * 3;
    out.par_chunks_mut(chunk).enumerate().for_each_init(
        || vec![0.0f32; chunk],
        |scratch, (ci, o)| {
            let start = ci * chunk;
            o.iter_mut().for_each(|v| *v = 0.0);
            for (p, c) in photos.photos.iter().zip(coefs) {
                if c[0] == 0.0 && c[1] == 0.0 && c[2] == 0.0 {
                    continue;
                }
                match p {
                    PhotoData::F32(v) => accumulate(o, &v[start..start + o.len()], c),
                    PhotoData::F16(v) => accumulate_f16(o, &v[start..start + o.len()], c, scratch),
                }
            }
        },
    );
}

/// `out = Σ_k coefs[k] ⊙ (offset_k + scale_k · q_k)` for interleaved RGB 16-bit integer
/// photographs `q_k` (a camera's raw 16-bit output) with a per-photograph scale and offset. The
/// scale is folded into the coefficient and the offsets into one constant, so the kernel is the
/// same one pass as for f16.
///
/// # Errors
/// Count or size mismatches.
pub fn relight_u16(
    photos: &[&[u16]],
    scale_offset: &[(f32, f32)],
    coefs: &[[f32; 3]],
    out: &mut [f32],
) -> Result<(), RelightError> {
    check_counts(photos.len(), coefs.len(), out.len(), out.len())?;
    if scale_offset.len() != photos.len() {
        return Err(RelightError::CountMismatch {
            photos: photos.len(),
            coefs: scale_offset.len(),
        });
    }
    for (index, p) in photos.iter().enumerate() {
        if p.len() != out.len() {
            return Err(RelightError::SizeMismatch {
                index,
                got: p.len(),
                expected: out.len(),
            });
        }
    }
    let mut bias = [0.0f32; 3];
    let pats: Vec<Pattern> = coefs
        .iter()
        .zip(scale_offset)
        .map(|(c, (s, o))| {
            for ch in 0..3 {
                bias[ch] += c[ch] * o;
            }
            rgb_pattern([c[0] * s, c[1] * s, c[2] * s])
        })
        .collect();
    weighted_sum(photos, &pats, &rgb_pattern(bias), out);
    Ok(())
}

/// `out = Σ_k coefs[k] ⊙ inputs[k]` for **planar** f16 images (`RRR…GGG…BBB…`, each plane
/// `plane` samples) — the layout of the streaming pipeline's frames. Data-parallel over chunks of
/// each plane; the per-plane coefficient is a scalar, so it uses the same fused F16C kernel.
///
/// # Errors
/// Count or size mismatches.
pub fn relight_planar_f16(
    inputs: &[&[f16]],
    coefs: &[[f32; 3]],
    plane: usize,
    out: &mut [f32],
) -> Result<(), RelightError> {
    if coefs.len() != inputs.len() {
        return Err(RelightError::CountMismatch {
            photos: inputs.len(),
            coefs: coefs.len(),
        });
    }
    for (index, x) in inputs.iter().enumerate() {
        if x.len() != plane * 3 {
            return Err(RelightError::SizeMismatch {
                index,
                got: x.len(),
                expected: plane * 3,
            });
        }
    }
    if out.len() != plane * 3 {
        return Err(RelightError::SizeMismatch {
            index: usize::MAX,
            got: out.len(),
            expected: plane * 3,
        });
    }
    let zero = [0.0; PATTERN];
    for ch in 0..3 {
        let o_plane = &mut out[ch * plane..(ch + 1) * plane];
        let xs: Vec<&[f16]> = inputs
            .iter()
            .map(|x| &x[ch * plane..(ch + 1) * plane])
            .collect();
        let pats: Vec<Pattern> = coefs.iter().map(|c| [c[ch]; PATTERN]).collect();
        weighted_sum(&xs, &pats, &zero, o_plane);
    }
    Ok(())
}

#[inline]
fn accumulate(o: &mut [f32], x: &[f32], c: &[f32; 3]) {
    // The RGB coefficient repeated to 24 lanes (LCM of 3 channels and 8 AVX lanes), so the inner
    // loop is a plain vectorisable multiply-add over flat slices.
    const L: usize = 24;
    let mut pat = [0.0f32; L];
    for (k, p) in pat.iter_mut().enumerate() {
        *p = c[k % 3];
    }
    let mut oc = o.chunks_exact_mut(L);
    let mut xc = x.chunks_exact(L);
    for (ob, xb) in (&mut oc).zip(&mut xc) {
        for k in 0..L {
            ob[k] += pat[k] * xb[k];
        }
    }
    for (k, (op, xp)) in oc
        .into_remainder()
        .iter_mut()
        .zip(xc.remainder())
        .enumerate()
    {
        *op += pat[k % 3] * xp;
    }
}

/// `o += c ⊙ x` for f16 `x`: fused F16C conversion + FMA where the CPU has them (detected at run
/// time; the AVX2 backend is `avx2::accumulate_f16`), else convert to f32 through `scratch` and use
/// [`accumulate`]. Both paths are checked against the f64 reference in the tests.
#[inline]
fn accumulate_f16(o: &mut [f32], x: &[f16], c: &[f32; 3], scratch: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if kernel::simd_available() {
            // SAFETY: the CPU has AVX2, FMA and F16C (`kernel::simd_available`, just above):
            // all that `avx2::accumulate_f16` needs (it bounds its reads by both lengths).
            unsafe { avx2::accumulate_f16(o, x, c) };
            return;
        }
    }
    accumulate_f16_portable(o, x, c, scratch);
}

/// The portable f16 path (also the reference for the SIMD path in tests).
pub fn accumulate_f16_portable(o: &mut [f32], x: &[f16], c: &[f32; 3], scratch: &mut [f32]) {
    let s = &mut scratch[..o.len()];
    half::slice::HalfFloatSliceExt::convert_to_f32_slice(x, s);
    accumulate(o, s, c);
}

/// Public entry of the f16 accumulate (whichever path the CPU takes), for tests and benchmarks.
pub fn accumulate_f16_dispatch(o: &mut [f32], x: &[f16], c: &[f32; 3]) {
    let mut scratch = vec![0.0f32; o.len()];
    accumulate_f16(o, x, c, &mut scratch);
}

/// A deterministic synthetic basis of `n` f32 photographs (values in `[0, 1)`) and RGB
/// coefficients, for kernel timings in benchmarks and the report.
#[must_use]
pub fn synthetic_basis(w: usize, h: usize, n: usize) -> (BasisPhotos, Vec<[f32; 3]>) {
    let samples = w * h * 3;
    let photos = (0..n)
        .map(|k| {
            PhotoData::F32(
                (0..samples)
                    .map(|i| ((i * 7 + k * 13) % 1000) as f32 / 1000.0)
                    .collect(),
            )
        })
        .collect();
    let coefs = (0..n)
        .map(|k| [0.05 * k as f32, 0.5, 1.0 / (k + 1) as f32])
        .collect();
    (
        BasisPhotos {
            width: w,
            height: h,
            photos,
        },
        coefs,
    )
}

/// Scalar f64 reference of [`relight`] (for tests).
#[must_use]
pub fn relight_reference(photos: &BasisPhotos, coefs: &[[f32; 3]]) -> Vec<f64> {
    let n = photos.width * photos.height * 3;
    let mut out = vec![0.0f64; n];
    for (p, c) in photos.photos.iter().zip(coefs) {
        for i in 0..n {
            let v = match p {
                PhotoData::F32(v) => v[i] as f64,
                PhotoData::F16(v) => v[i].to_f64(),
            };
            out[i] += c[i % 3] as f64 * v;
        }
    }
    out
}

/// What each basis photograph is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", content = "index")]
pub enum Condition {
    /// SH basis function `k` shown as a `[0,1]` pattern (`k = 0` is the uniform light).
    Sh(usize),
    /// Local light `i`'s peak-1 pattern.
    Local(usize),
    /// A separate all-on frame (e.g. for tracking): the same light as `Sh(0)`'s pattern, not part
    /// of the weighted sum (its coefficient is 0).
    Uniform,
}

/// Turns a fit into per-photograph RGB coefficients.
#[derive(Clone, Debug)]
pub struct RelightPlan {
    pub conditions: Vec<Condition>,
    /// Scale/offset of each SH pattern on the stage (indexed by SH index).
    pub sh_patterns: Vec<crate::sh::StagePattern>,
    /// Power delivered by each local light's peak-1 pattern on the stage.
    pub light_power: Vec<f64>,
}

impl RelightPlan {
    /// Coefficients for SH coefficients `sh` (RGB, radiance), energies `c` (RGB power) and weights
    /// `x` (`x[0]` for SH when `has_sh`, then one per light).
    ///
    /// # Panics
    /// If there is no uniform (`Sh(0)`) photograph while an SH offset is non-zero.
    #[must_use]
    pub fn coefficients(
        &self,
        sh: &[[f64; 3]],
        energies: &[[f64; 3]],
        x: &[f64],
        has_sh: bool,
    ) -> Vec<[f32; 3]> {
        let mut out = vec![[0.0f64; 3]; self.conditions.len()];
        let uniform = self.conditions.iter().position(|c| *c == Condition::Sh(0));
        let off = usize::from(has_sh);
        for (j, c) in self.conditions.iter().enumerate() {
            match *c {
                Condition::Sh(k) if has_sh && k < sh.len() => {
                    let pat = self.sh_patterns[k];
                    for ch in 0..3 {
                        let s = x[0] * sh[k][ch];
                        out[j][ch] += s * pat.scale;
                        if pat.offset != 0.0 {
                            let u = uniform.expect(
                                "SH patterns with an offset need the uniform photograph Sh(0)",
                            );
                            out[u][ch] += s * pat.offset;
                        }
                    }
                }
                Condition::Local(i) if i < energies.len() => {
                    let p = self.light_power[i];
                    let g = if p > 0.0 { x[off + i] / p } else { 0.0 };
                    for ch in 0..3 {
                        out[j][ch] += g * energies[i][ch];
                    }
                }
                _ => {}
            }
        }
        out.iter()
            .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
            .collect()
    }
}
