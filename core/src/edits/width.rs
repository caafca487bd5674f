//! Width edits by ratio images (see the `edits` module documentation for the normalisation):
//! their options and guards, the replacement photographs they produce, the steering of the
//! true-SH photographs along a light's direction, and the lobe moments that pick a widen amount
//! or an exponent for a target width.

use super::{Edit, EditError, EditSet, LightOp};
use crate::lights::{LocalLight, Shape};
use crate::relight::{BasisPhotos, Condition, PhotoData, RelightPlan};
use crate::sh;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// What to do where the uniform photograph is too dark for a ratio image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DarkPixels {
    /// Keep the unedited photograph there (default: no edit where it is undefined).
    #[default]
    KeepUnedited,
    /// Write black there.
    Black,
}

/// How a light is narrowed (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NarrowModel {
    /// The paper's: exponentiate the ratio of the whole photograph.
    Ratio,
    /// Keep the part explained by the lobe's low-order SH projection (re-weighted for the
    /// narrower lobe) and exponentiate only the ratio of the excess.
    #[default]
    LowFrequencySplit,
}

/// Options of the width edits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WidthOptions {
    pub dark: DarkPixels,
    /// A pixel channel is dark where `U <= dark_threshold * max U` (of that channel).
    pub dark_threshold: f64,
    pub narrow: NarrowModel,
}

/// Default threshold of [`WidthOptions::dark_threshold`].
pub const DEFAULT_DARK_THRESHOLD: f64 = 1e-3;

impl Default for WidthOptions {
    fn default() -> Self {
        Self {
            dark: DarkPixels::KeepUnedited,
            dark_threshold: DEFAULT_DARK_THRESHOLD,
            narrow: NarrowModel::LowFrequencySplit,
        }
    }
}

/// Replacement photographs produced by width edits: `(photo index, image)`.
#[derive(Clone, Debug, Default)]
pub struct Replacements {
    pub images: Vec<(usize, PhotoData)>,
}

impl Replacements {
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// A copy of `photos` with the replacements in place (shares nothing; for one-off use —
    /// a streaming relight should swap the slices instead).
    #[must_use]
    pub fn apply(&self, photos: &BasisPhotos) -> BasisPhotos {
        let mut out = photos.clone();
        for (i, p) in &self.images {
            out.photos[*i] = p.clone();
        }
        out
    }
}

impl EditSet {
    /// The width edits, as `(light index, op)`, skipping identities (`widen 0`, `exponent 1`).
    ///
    /// # Errors
    /// Bad selectors or values, two width edits of one light, a point light.
    pub fn width_edits(&self, lights: &[LocalLight]) -> Result<Vec<(usize, LightOp)>, EditError> {
        let mut out: Vec<(usize, LightOp)> = Vec::new();
        for e in &self.edits {
            if let Edit::Light { light, op } = e {
                if !op.is_width() {
                    continue;
                }
                op.validate()?;
                let i = light.resolve(lights)?;
                if out.iter().any(|(j, _)| *j == i) {
                    return Err(EditError::ConflictingWidth { light: i });
                }
                if matches!(op, LightOp::Widen(w) if *w == 0.0)
                    || matches!(op, LightOp::Exponent(g) if *g == 1.0)
                {
                    continue;
                }
                if lights[i].shape == Shape::Point || lights[i].kappa().is_infinite() {
                    return Err(EditError::PointLight { light: i });
                }
                out.push((i, *op));
            }
        }
        Ok(out)
    }

    /// Computes replacement photographs for the lights with width edits (none for identities).
    ///
    /// # Errors
    /// Missing `Sh(0)` (any width edit) or first-order SH photographs (widen), a bad basis, the
    /// errors of [`EditSet::width_edits`].
    pub fn apply_width(
        &self,
        photos: &BasisPhotos,
        plan: &RelightPlan,
        lights: &[LocalLight],
        opts: &WidthOptions,
    ) -> Result<Replacements, EditError> {
        let edits = self.width_edits(lights)?;
        let mut out = Replacements::default();
        if edits.is_empty() {
            return Ok(out);
        }
        photos.validate()?;
        let ctx = ShContext::new(photos, plan)?;
        for (i, op) in edits {
            let j = plan
                .conditions
                .iter()
                .position(|c| *c == Condition::Local(i))
                .ok_or_else(|| EditError::MissingPhoto {
                    what: format!("Local({i})"),
                })?;
            let l = to_f32(&photos.photos[j]);
            let p = plan
                .light_power
                .get(i)
                .copied()
                .unwrap_or_else(|| lights[i].power_of_unit_pattern());
            let img = match op {
                LightOp::Widen(w) => ctx.widen(&l, p, lights[i].dir, w, opts)?,
                LightOp::Exponent(g) => ctx.narrow(&l, p, &lights[i], g, opts),
                _ => unreachable!("width_edits returns width ops only"),
            };
            let data = match &photos.photos[j] {
                PhotoData::F32(_) => PhotoData::F32(img),
                PhotoData::F16(_) => PhotoData::F16(
                    img.iter()
                        .map(|&v| half::f16::from_f32(v.min(65504.0)))
                        .collect(),
                ),
            };
            out.images.push((j, data));
        }
        Ok(out)
    }
}

fn to_f32(p: &PhotoData) -> Vec<f32> {
    match p {
        PhotoData::F32(v) => v.clone(),
        PhotoData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
    }
}

/// The true-SH photographs of a basis, for steering.
struct ShContext {
    u: Vec<f32>,
    /// Per-channel `max U`.
    umax: [f32; 3],
    /// True-SH photographs `T_k` for `k < (order+1)^2`.
    t: Vec<Vec<f32>>,
    order: Option<usize>,
}

impl ShContext {
    fn new(photos: &BasisPhotos, plan: &RelightPlan) -> Result<Self, EditError> {
        let find = |k: usize| plan.conditions.iter().position(|c| *c == Condition::Sh(k));
        let ui = find(0).ok_or_else(|| EditError::MissingPhoto {
            what: "uniform Sh(0)".into(),
        })?;
        let u = to_f32(&photos.photos[ui]);
        let mut umax = [0.0f32; 3];
        for px in u.chunks_exact(3) {
            for ch in 0..3 {
                if px[ch].is_finite() {
                    umax[ch] = umax[ch].max(px[ch]);
                }
            }
        }
        // Highest complete SH order present.
        let mut order = None;
        let mut t = Vec::new();
        let mut l = 0;
        'bands: loop {
            for k in sh::num_coeffs(l) - (2 * l + 1)..sh::num_coeffs(l) {
                let Some(j) = find(k) else { break 'bands };
                let Some(pat) = plan.sh_patterns.get(k) else {
                    break 'bands;
                };
                let s = to_f32(&photos.photos[j]);
                let (sc, of) = (pat.scale as f32, pat.offset as f32);
                t.push(s.iter().zip(&u).map(|(s, u)| sc * s + of * u).collect());
            }
            order = Some(l);
            l += 1;
        }
        t.truncate(order.map_or(0, sh::num_coeffs));
        Ok(Self { u, umax, t, order })
    }

    /// `Z_l = Σ_m Y_lm(a) T_lm` for `l <= order`.
    fn zonal(&self, a: DVec3, order: usize) -> Vec<Vec<f32>> {
        let y = sh::eval_basis_vec(order, a);
        (0..=order)
            .map(|l| {
                let mut z = vec![0.0f32; self.u.len()];
                for m in -(l as i64)..=(l as i64) {
                    let k = (l as i64 * (l as i64 + 1) + m) as usize;
                    let c = y[k] as f32;
                    for (zv, tv) in z.iter_mut().zip(&self.t[k]) {
                        *zv += c * tv;
                    }
                }
                z
            })
            .collect()
    }

    fn dark(&self, idx: usize, thr: f64) -> bool {
        let ch = idx % 3;
        let u = self.u[idx];
        u.is_nan() || u <= (thr as f32) * self.umax[ch] || self.umax[ch] <= 0.0
    }

    fn widen(
        &self,
        l: &[f32],
        p: f64,
        a: DVec3,
        w: f64,
        opts: &WidthOptions,
    ) -> Result<Vec<f32>, EditError> {
        if self.order.unwrap_or(0) < 1 {
            return Err(EditError::MissingPhoto {
                what: "first-order SH Sh(1), Sh(2), Sh(3)".into(),
            });
        }
        let z = self.zonal(a, 1);
        let (w32, pw) = (w as f32, (p * w) as f32);
        Ok(l.iter()
            .enumerate()
            .map(|(idx, &lv)| {
                if self.dark(idx, opts.dark_threshold) {
                    return dark_value(lv, opts.dark);
                }
                // P * [(1-w) L/P + w (Z0 + Z1/3)]
                let g = z[0][idx] + z[1][idx] / 3.0;
                finite_nonneg((1.0 - w32) * lv + pw * g)
            })
            .collect())
    }

    fn narrow(
        &self,
        l: &[f32],
        p: f64,
        light: &LocalLight,
        gamma: f64,
        opts: &WidthOptions,
    ) -> Vec<f32> {
        let narrowed = LocalLight::gaussian(light.dir, light.width_deg() / gamma.sqrt());
        let p2 = narrowed.power_of_unit_pattern();
        let n = l.len();
        // Per-unit-power light image A = L/P, and the low-order predictions B, B'.
        let (b, b2) = match (opts.narrow, self.order) {
            (NarrowModel::LowFrequencySplit, Some(order)) => {
                let (b, b2) = self.low_order_predictions(light, gamma, order);
                (Some(b), Some(b2))
            }
            _ => (None, None),
        };
        // Diffuse-like part D and specular-like excess S (per unit power).
        let (d, s) = split_excess(l, (1.0 / p) as f32, b.as_deref());
        // Ratio of the excess, normalised by its maximum over non-dark pixels (per channel).
        let pf = p as f32;
        let ratio = |i: usize| excess_ratio(s[i], pf, self.u[i]);
        let m = self.ratio_max(n, ratio, opts.dark_threshold);
        let g = gamma as f32;
        (0..n)
            .map(|i| {
                if self.dark(i, opts.dark_threshold) {
                    return dark_value(l[i], opts.dark);
                }
                let mc = m[i % 3];
                let spec = if mc > 0.0 {
                    mc * self.u[i] * (ratio(i) / mc).clamp(0.0, 1.0).powf(g)
                } else {
                    0.0
                };
                // spec is a peak-1-pattern image; scale to the narrowed lobe's unit power, then back by P.
                let spec_unit = spec / p2 as f32;
                let diff_unit = match (&b, &b2) {
                    (Some(b), Some(b2)) if b[i] > 1e-6 * self.u[i] && b2[i] > 0.0 => {
                        d[i] * (b2[i] / b[i]).min(1.0e3)
                    }
                    _ => d[i],
                };
                finite_nonneg(pf * (diff_unit + spec_unit))
            })
            .collect()
    }

    /// The light's low-order SH projections per unit power, `B = Σ_l φ_l(κ) Z_l`, and the
    /// narrowed lobe's `B' = Σ_l φ_l(γκ) Z_l`, up to `order`.
    fn low_order_predictions(
        &self,
        light: &LocalLight,
        gamma: f64,
        order: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let kappa = light.kappa();
        let n = self.u.len();
        let z = self.zonal(light.dir, order);
        let f1 = lobe_band_ratios(kappa, order);
        let f2 = lobe_band_ratios(kappa * gamma, order);
        let mut b = vec![0.0f32; n];
        let mut b2 = vec![0.0f32; n];
        for (lb, zl) in z.iter().enumerate() {
            let (c1, c2) = (f1[lb] as f32, f2[lb] as f32);
            for i in 0..n {
                b[i] += c1 * zl[i];
                b2[i] += c2 * zl[i];
            }
        }
        (b, b2)
    }

    /// Per-channel maximum of `ratio` over the non-dark pixels.
    fn ratio_max(&self, n: usize, ratio: impl Fn(usize) -> f32, thr: f64) -> [f32; 3] {
        let mut m = [0.0f32; 3];
        for i in 0..n {
            if !self.dark(i, thr) {
                m[i % 3] = m[i % 3].max(ratio(i));
            }
        }
        m
    }
}

/// Splits the per-unit-power light image `A = L/P` (`inv_p = 1/P`) into the diffuse-like part
/// `D = min(A, B)` its low-order projection `B` explains and the specular-like excess `S = A − D`
/// (all of `A` without `B`).
fn split_excess(l: &[f32], inv_p: f32, b: Option<&[f32]>) -> (Vec<f32>, Vec<f32>) {
    let n = l.len();
    let mut d = vec![0.0f32; n];
    let mut s = vec![0.0f32; n];
    for i in 0..n {
        let a = (l[i] * inv_p).max(0.0);
        match b {
            Some(b) => {
                let dv = a.min(b[i].max(0.0));
                d[i] = dv;
                s[i] = a - dv;
            }
            None => s[i] = a,
        }
    }
    (d, s)
}

/// The ratio of the excess `s` (per unit power; `pf = P`) over the uniform photograph `u`,
/// clamped to `[0, 1]` (0 where it is not finite).
fn excess_ratio(s: f32, pf: f32, u: f32) -> f32 {
    let r = s * pf / u;
    if r.is_finite() {
        r.clamp(0.0, 1.0)
    } else {
        0.0
    }
}

fn dark_value(unedited: f32, policy: DarkPixels) -> f32 {
    match policy {
        DarkPixels::KeepUnedited => unedited,
        DarkPixels::Black => 0.0,
    }
}

fn finite_nonneg(v: f32) -> f32 {
    if v.is_finite() {
        v.max(0.0)
    } else {
        0.0
    }
}

/// `F_l / F_0` for the peak-1 lobe `exp(κ(t − 1))`, `l = 0..=order`, with
/// `F_l = 2π ∫ G(t) P_l(t) dt` its Legendre moments: the lobe's SH coefficients are
/// `F_l Y_lm(a)`. `κ = ∞` (a delta) gives all ones. Composite Simpson in `u = 1 − t`.
#[must_use]
pub fn lobe_band_ratios(kappa: f64, order: usize) -> Vec<f64> {
    if !kappa.is_finite() {
        return vec![1.0; order + 1];
    }
    let umax = (60.0 / kappa.max(1e-12)).min(2.0);
    let n = 4000usize;
    let h = umax / n as f64;
    let mut acc = vec![0.0f64; order + 1];
    let mut pl = vec![0.0f64; order + 1];
    for k in 0..=n {
        let u = k as f64 * h;
        let t = 1.0 - u;
        let w = if k == 0 || k == n {
            1.0
        } else if k % 2 == 1 {
            4.0
        } else {
            2.0
        };
        let g = (-kappa * u).exp() * w;
        pl[0] = 1.0;
        if order >= 1 {
            pl[1] = t;
        }
        for l in 2..=order {
            pl[l] = ((2 * l - 1) as f64 * t * pl[l - 1] - (l - 1) as f64 * pl[l - 2]) / l as f64;
        }
        for l in 0..=order {
            acc[l] += g * pl[l];
        }
    }
    let a0 = acc[0];
    acc.iter()
        .map(|v| if a0 > 0.0 { v / a0 } else { 0.0 })
        .collect()
}

/// Mean cosine `⟨d·a⟩` of the lobe of concentration `κ`: `coth κ − 1/κ` (1 for a delta).
#[must_use]
pub fn lobe_mean_cosine(kappa: f64) -> f64 {
    if !kappa.is_finite() {
        return 1.0;
    }
    if kappa < 1e-4 {
        return kappa / 3.0;
    }
    // coth κ − 1/κ, stable for large κ.
    let e = (-2.0 * kappa).exp();
    (1.0 + e) / (1.0 - e) - 1.0 / kappa
}

/// The widen amount `w` that gives the light the first-order moment (mean cosine) of a Gaussian of
/// `target_width_deg`; clamped to `[0, 1]` (0 if the target is not wider; 1 if it is wider than
/// the gradient itself, about 57°).
#[must_use]
pub fn widen_for_width(light: &LocalLight, target_width_deg: f64) -> f64 {
    let a = lobe_mean_cosine(light.kappa());
    let s = target_width_deg.to_radians();
    let b = lobe_mean_cosine(1.0 / (s * s));
    if a <= 1.0 / 3.0 {
        return 0.0;
    }
    ((a - b) / (a - 1.0 / 3.0)).clamp(0.0, 1.0)
}

/// The exponent that narrows a Gaussian of `width_deg` to `target_width_deg`: `(σ/σ')²`.
#[must_use]
pub fn exponent_for_width(width_deg: f64, target_width_deg: f64) -> f64 {
    (width_deg / target_width_deg).powi(2).max(1.0)
}
