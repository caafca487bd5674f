//! Lighting edits (paper §4): intensity, colour and angular width of the local lights, and the
//! global SH weight, applied after the fit.
//!
//! # Two kinds of edit
//!
//! * **Intensity and colour** ([`LightOp::Scale`], [`LightOp::Tint`], [`LightOp::Remove`],
//!   [`LightOp::Add`], [`Edit::ShScale`]) change only the fit: the weights `x` and the energies `c`
//!   ([`EditSet::apply_to_fit`]). They cost nothing per pixel beyond the relight itself.
//! * **Angular width** ([`LightOp::Widen`], [`LightOp::Exponent`]) produce a *replacement image* for
//!   the edited light's photograph `L_i` ([`EditSet::apply_width`]). The replacement keeps the
//!   photograph's convention (an image "per peak-1 pattern of power `P_i`"), so the relight
//!   coefficients `x_i c_i / P_i` of [`crate::relight::RelightPlan::coefficients`] stay valid and
//!   the edited light keeps its energy `x_i c_i`. Only edited lights cost per-pixel work.
//!
//! # Width edits and their normalisation
//!
//! Write `U` for the uniform-light photograph (`Sh(0)`), `T_k = scale_k S_k + offset_k U` for the
//! true-SH photographs, and `Z_l = Σ_m Y_lm(a) T_lm` for the zonal image of band `l` along the
//! light's direction `a` (`Z_0 = U / 4π`). Everything is done in *per-unit-power* images:
//! `A = L_i / P_i` for the light and `G = Grad / 2π = Z_0 + Z_1 / 3` for the spherical linear
//! gradient `(1 + d·a)/2` (power `2π`), steered from the first-order SH photographs.
//!
//! * **widen `w ∈ [0, 1]`**: the paper interpolates the ratio images `A/U` and `G/U`; multiplied
//!   back by `U` that is `(1−w) A + w G` where `U > 0`, which is what is computed (no division).
//!   Both images have unit power, so the blend does too. [`widen_for_width`] picks the `w` whose
//!   mean cosine `⟨d·a⟩` (the first-order moment, what diffuse shading sees) equals that of a wider
//!   Gaussian; the gradient's mean cosine is 1/3, so widening saturates at a lobe of about 57°.
//! * **exponent `γ ≥ 1`**: a Gaussian lobe raised to `γ` is the Gaussian of width `σ/√γ`, power
//!   `P' = P(σ/√γ)`. The ratio image `ρ = A P / U` (the light's peak-1 photograph over the
//!   all-on one, in `[0, 1]` for any positive transport) is normalised by its image maximum `M`
//!   (per channel), clamped to `[0, 1]`, exponentiated, and scaled back: `M U (ρ/M)^γ / P'`.
//!   That is exact for a mirror-like pixel of a uniform material (its ratio *is* the lobe).
//!   [`NarrowModel::Ratio`] applies it to the whole photograph, as the paper does; the default
//!   [`NarrowModel::LowFrequencySplit`] first splits `A` into the part its own low-order SH
//!   projection `B = Σ_l φ_l(κ) Z_l` explains (`D = min(A, B)`, diffuse-like: re-weighted by the
//!   narrower lobe's projection, `D B'/B`) and the excess `S = A − D` (specular-like), and
//!   exponentiates only the ratio of the excess. Diffuse shading, which barely depends on the width
//!   of a narrow lobe, is then kept instead of being crushed by `ρ^γ`.
//!
//! Identity: `widen = 0` and `exponent = 1` return no replacement at all (bit-identical output).
//!
//! # Numerical guards
//!
//! * [`DarkPixels`]: where `U` (per channel) is at or below `dark_threshold × max U` of that
//!   channel (deep shadow, background, a photograph of zeros), the ratio is undefined; the policy
//!   either keeps the unedited photograph there ([`DarkPixels::KeepUnedited`], default) or writes
//!   black ([`DarkPixels::Black`]).
//! * Ratios are clamped to `[0, 1]` before exponentiation, so `ρ^γ ∈ [0, 1]` for every finite
//!   `γ ≥ 1`; replacement images are clamped at 0 and checked finite.
//! * A light with zero energy (or weight) can be edited: scales and tints keep it at zero, `add`
//!   gives it energy (setting its weight to 1 if it was 0), width edits replace its photograph and
//!   still contribute nothing.
//!
//! # Where edits come from
//!
//! A spec string ([`parse_edit_spec`], for `relume relight … --edit SPEC`), `[[edits]]` TOML tables
//! ([`EditFile`], `deny_unknown_fields`), or keyframes over time ([`EditTrack::at`]).
//!
//! The module also holds [`analytic`], a tiny analytic light-stage subject (a Lambertian + glossy
//! sphere) used by the tests and the demo for ground truth under any lighting pattern.

use crate::lights::{LocalLight, Shape};
use crate::relight::{BasisPhotos, Condition, PhotoData, RelightError, RelightPlan};
use crate::sh;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;
use std::path::{Path, PathBuf};

/// Errors of lighting edits.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EditError {
    #[error("no light named `{name}`; available: {available}")]
    UnknownLight { name: String, available: String },
    #[error("light index {index} is out of range: there are {count} lights (0..{count})")]
    LightIndexOutOfRange { index: usize, count: usize },
    #[error("no lights to choose the one nearest to a direction from")]
    NoLights,
    #[error("`sh:scale` needs an SH weight, but this fit has none (local lights only)")]
    NoShWeight,
    #[error("{what} = {value} is not allowed: {allowed}")]
    InvalidValue {
        what: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("edit spec `{spec}`: bad token `{token}`: {message}")]
    Spec {
        spec: String,
        token: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Toml { path: PathBuf, message: String },
    #[error("{path}: edit {index}: {message}")]
    InvalidEntry {
        path: PathBuf,
        index: usize,
        message: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("width edits need the {what} photograph(s) in the basis")]
    MissingPhoto { what: String },
    #[error(
        "light {light} has more than one width edit (widen and/or exponent); keep one per light"
    )]
    ConflictingWidth { light: usize },
    #[error("light {light} is a point light: its angular width cannot be edited")]
    PointLight { light: usize },
    #[error("x has {got} weights, energies {energies}: expected {expected} weights")]
    WeightCount {
        got: usize,
        energies: usize,
        expected: usize,
    },
    #[error(transparent)]
    Relight(#[from] RelightError),
}

/// Which local light an edit applies to.
#[derive(Clone, Debug, PartialEq)]
pub enum LightSel {
    /// By index into the light list.
    Index(usize),
    /// By name (`LocalLight::name`, or `L{i}` for unnamed lights).
    Name(String),
    /// The light whose direction is nearest to this one (need not be unit length).
    Nearest(DVec3),
}

impl LightSel {
    /// The light's index in `lights`.
    ///
    /// # Errors
    /// Index out of range, unknown name (listing the names), or no lights.
    pub fn resolve(&self, lights: &[LocalLight]) -> Result<usize, EditError> {
        match self {
            LightSel::Index(i) => {
                if *i < lights.len() {
                    Ok(*i)
                } else {
                    Err(EditError::LightIndexOutOfRange {
                        index: *i,
                        count: lights.len(),
                    })
                }
            }
            LightSel::Name(n) => lights
                .iter()
                .enumerate()
                .position(|(i, l)| light_name(l, i) == *n)
                .ok_or_else(|| EditError::UnknownLight {
                    name: n.clone(),
                    available: lights
                        .iter()
                        .enumerate()
                        .map(|(i, l)| light_name(l, i))
                        .collect::<Vec<_>>()
                        .join(", "),
                }),
            LightSel::Nearest(d) => {
                let d = d.normalize_or(DVec3::Y);
                lights
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.dir.dot(d).total_cmp(&b.1.dir.dot(d)))
                    .map(|(i, _)| i)
                    .ok_or(EditError::NoLights)
            }
        }
    }
}

impl fmt::Display for LightSel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LightSel::Index(i) => write!(f, "{i}"),
            LightSel::Name(n) => write!(f, "{n}"),
            LightSel::Nearest(d) => write!(f, "dir:{},{},{}", d.x, d.y, d.z),
        }
    }
}

fn light_name(l: &LocalLight, i: usize) -> String {
    l.name.clone().unwrap_or_else(|| format!("L{i}"))
}

/// What an edit does to one local light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightOp {
    /// Multiply the light's energy by `a ≥ 0`.
    Scale(f64),
    /// Multiply the light's energy per channel by `t ≥ 0`.
    Tint([f64; 3]),
    /// Remove the light (the same as `Scale(0)`).
    Remove,
    /// Add RGB energy to the light's effective energy `x_i c_i` (the result is clamped at 0).
    Add([f64; 3]),
    /// Widen: blend toward the spherical linear gradient, `w ∈ [0, 1]` (0 = unchanged).
    Widen(f64),
    /// Narrow: exponentiate the ratio image, `γ ≥ 1` (1 = unchanged; width becomes `σ/√γ`).
    Exponent(f64),
}

impl LightOp {
    fn kind(&self) -> &'static str {
        match self {
            LightOp::Scale(_) | LightOp::Remove => "scale",
            LightOp::Tint(_) => "tint",
            LightOp::Add(_) => "add",
            LightOp::Widen(_) => "widen",
            LightOp::Exponent(_) => "exponent",
        }
    }

    fn is_width(&self) -> bool {
        matches!(self, LightOp::Widen(_) | LightOp::Exponent(_))
    }

    /// Checks the value is in the allowed range.
    ///
    /// # Errors
    /// [`EditError::InvalidValue`] naming the op and its range.
    pub fn validate(&self) -> Result<(), EditError> {
        let bad = |what, v: String, allowed| {
            Err(EditError::InvalidValue {
                what,
                value: v,
                allowed,
            })
        };
        match *self {
            LightOp::Scale(a) if !(a.is_finite() && a >= 0.0) => {
                bad("scale", a.to_string(), "a finite number >= 0")
            }
            LightOp::Tint(t) if !t.iter().all(|v| v.is_finite() && *v >= 0.0) => bad(
                "tint",
                format!("{t:?}"),
                "three finite numbers >= 0 (r,g,b)",
            ),
            LightOp::Add(t) if !t.iter().all(|v| v.is_finite()) => {
                bad("add", format!("{t:?}"), "three finite numbers (r,g,b)")
            }
            LightOp::Widen(w) if !(0.0..=1.0).contains(&w) => {
                bad("widen", w.to_string(), "a number in [0, 1]")
            }
            LightOp::Exponent(g) if !(g.is_finite() && (1.0..=1.0e6).contains(&g)) => bad(
                "exponent",
                g.to_string(),
                "a number >= 1 and <= 1e6 (1 = unchanged)",
            ),
            _ => Ok(()),
        }
    }
}

/// One lighting edit.
#[derive(Clone, Debug, PartialEq)]
pub enum Edit {
    /// An edit of one local light.
    Light { light: LightSel, op: LightOp },
    /// Multiply the shared SH weight `x[0]` by `s ≥ 0`.
    ShScale(f64),
}

impl fmt::Display for Edit {
    /// Prints the spec form parsed by [`parse_edit_spec`].
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v3 = |v: &[f64; 3]| format!("{},{},{}", v[0], v[1], v[2]);
        match self {
            Edit::ShScale(s) => write!(f, "sh:scale={s}"),
            Edit::Light { light, op } => {
                write!(f, "light={light}:")?;
                match op {
                    LightOp::Scale(a) => write!(f, "scale={a}"),
                    LightOp::Tint(t) => write!(f, "tint={}", v3(t)),
                    LightOp::Remove => write!(f, "remove"),
                    LightOp::Add(t) => write!(f, "add={}", v3(t)),
                    LightOp::Widen(w) => write!(f, "widen={w}"),
                    LightOp::Exponent(g) => write!(f, "exponent={g}"),
                }
            }
        }
    }
}

/// An ordered list of edits, applied in order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EditSet {
    pub edits: Vec<Edit>,
}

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
    #[must_use]
    pub fn new(edits: Vec<Edit>) -> Self {
        Self { edits }
    }

    /// Applies the intensity and colour edits to the fit: `x` (`x[0]` the SH weight when
    /// `has_sh`, then one per light) and `energies` (RGB, one per light). Width edits are ignored
    /// here (see [`EditSet::apply_width`]).
    ///
    /// # Errors
    /// Bad selectors or values, `sh:scale` without SH, or `x` of the wrong length.
    pub fn apply_to_fit(
        &self,
        lights: &[LocalLight],
        x: &mut [f64],
        energies: &mut [[f64; 3]],
        has_sh: bool,
    ) -> Result<(), EditError> {
        let off = usize::from(has_sh);
        if x.len() != energies.len() + off || energies.len() != lights.len() {
            return Err(EditError::WeightCount {
                got: x.len(),
                energies: energies.len(),
                expected: lights.len() + off,
            });
        }
        for e in &self.edits {
            match e {
                Edit::ShScale(s) => {
                    if !has_sh {
                        return Err(EditError::NoShWeight);
                    }
                    LightOp::Scale(*s)
                        .validate()
                        .map_err(|_| EditError::InvalidValue {
                            what: "sh:scale",
                            value: s.to_string(),
                            allowed: "a finite number >= 0",
                        })?;
                    x[0] *= s;
                }
                Edit::Light { light, op } => {
                    op.validate()?;
                    let i = light.resolve(lights)?;
                    let c = &mut energies[i];
                    match *op {
                        LightOp::Scale(a) => c.iter_mut().for_each(|v| *v *= a),
                        LightOp::Tint(t) => c.iter_mut().zip(t).for_each(|(v, t)| *v *= t),
                        LightOp::Remove => *c = [0.0; 3],
                        LightOp::Add(add) => {
                            let w = &mut x[off + i];
                            let eff: Vec<f64> =
                                (0..3).map(|ch| (*w * c[ch] + add[ch]).max(0.0)).collect();
                            if *w == 0.0 {
                                *w = 1.0;
                            }
                            for ch in 0..3 {
                                c[ch] = eff[ch] / *w;
                            }
                        }
                        LightOp::Widen(_) | LightOp::Exponent(_) => {}
                    }
                }
            }
        }
        Ok(())
    }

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
        let kappa = light.kappa();
        let narrowed = LocalLight::gaussian(light.dir, light.width_deg() / gamma.sqrt());
        let p2 = narrowed.power_of_unit_pattern();
        let n = l.len();
        // Per-unit-power light image A = L/P, and the low-order predictions B, B'.
        let (b, b2) = match (opts.narrow, self.order) {
            (NarrowModel::LowFrequencySplit, Some(order)) => {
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
                (Some(b), Some(b2))
            }
            _ => (None, None),
        };
        let inv_p = (1.0 / p) as f32;
        // Diffuse-like part D and specular-like excess S (per unit power).
        let mut d = vec![0.0f32; n];
        let mut s = vec![0.0f32; n];
        for i in 0..n {
            let a = (l[i] * inv_p).max(0.0);
            match &b {
                Some(b) => {
                    let dv = a.min(b[i].max(0.0));
                    d[i] = dv;
                    s[i] = a - dv;
                }
                None => s[i] = a,
            }
        }
        // Ratio of the excess, normalised by its maximum over non-dark pixels (per channel).
        let pf = p as f32;
        let ratio = |i: usize| -> f32 {
            let r = s[i] * pf / self.u[i];
            if r.is_finite() {
                r.clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        let mut m = [0.0f32; 3];
        for i in 0..n {
            if !self.dark(i, opts.dark_threshold) {
                m[i % 3] = m[i % 3].max(ratio(i));
            }
        }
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

// ------------------------------------------------------------------------------------------------
// Spec strings

const OPS: &str = "scale=A, tint=R,G,B, remove, add=R,G,B, widen=W (0..1), exponent=G (>= 1)";

/// Parses one edit spec (`relume relight … --edit SPEC`).
///
/// Grammar (whitespace around tokens is ignored):
///
/// ```text
/// spec     := "sh:scale=" NUM
///           | "light=" selector ":" op
/// selector := INDEX                 (digits: light index)
///           | "dir:" NUM "," NUM "," NUM   (the light nearest to this direction)
///           | NAME                  (a light's name, e.g. L3)
/// op       := "scale=" NUM | "tint=" RGB | "remove" | "add=" RGB
///           | "widen=" NUM (in [0,1]) | "exponent=" NUM (>= 1)
/// RGB      := NUM "," NUM "," NUM
/// ```
///
/// # Errors
/// [`EditError::Spec`] naming the bad token and the allowed values, or [`EditError::InvalidValue`].
pub fn parse_edit_spec(spec: &str) -> Result<Edit, EditError> {
    let err = |token: &str, message: String| EditError::Spec {
        spec: spec.to_string(),
        token: token.to_string(),
        message,
    };
    let tokens: Vec<&str> = spec.split(':').map(str::trim).collect();
    let first = tokens[0];
    if first == "sh" {
        let op = tokens
            .get(1)
            .copied()
            .ok_or_else(|| err(first, "`sh` needs `:scale=S`".into()))?;
        if tokens.len() > 2 {
            return Err(err(tokens[2], "unexpected token after the SH edit".into()));
        }
        let v = op
            .strip_prefix("scale=")
            .ok_or_else(|| err(op, "the SH weight allows only `scale=S`".into()))?;
        let s = parse_num(v).map_err(|m| err(op, m))?;
        LightOp::Scale(s)
            .validate()
            .map_err(|_| err(op, "sh:scale needs a finite number >= 0".into()))?;
        return Ok(Edit::ShScale(s));
    }
    let sel = match first.split_once('=') {
        Some((k, v)) if k.trim() == "light" => v.trim(),
        _ => {
            return Err(err(
                first,
                "an edit starts with `light=SELECTOR` or `sh`".into(),
            ))
        }
    };
    let (light, rest) = if sel == "dir" {
        let v = tokens
            .get(1)
            .copied()
            .ok_or_else(|| err(first, "`light=dir` needs `:x,y,z`".into()))?;
        let d = parse_vec3(v).map_err(|m| err(v, m))?;
        if DVec3::from_array(d).length() < 1e-12 {
            return Err(err(v, "the direction must be non-zero".into()));
        }
        (LightSel::Nearest(DVec3::from_array(d)), &tokens[2..])
    } else if sel.is_empty() {
        return Err(err(
            first,
            "empty light selector: give an index, a name (e.g. L3) or `dir:x,y,z`".into(),
        ));
    } else if sel.bytes().all(|b| b.is_ascii_digit()) {
        (
            LightSel::Index(
                sel.parse()
                    .map_err(|_| err(sel, "light index too large".into()))?,
            ),
            &tokens[1..],
        )
    } else {
        (LightSel::Name(sel.to_string()), &tokens[1..])
    };
    let op_tok = rest
        .first()
        .copied()
        .ok_or_else(|| err(first, format!("missing operation; allowed: {OPS}")))?;
    if let Some(extra) = rest.get(1) {
        return Err(err(
            extra,
            "one operation per spec (use several --edit flags)".into(),
        ));
    }
    let (name, val) = match op_tok.split_once('=') {
        Some((n, v)) => (n.trim(), Some(v.trim())),
        None => (op_tok, None),
    };
    let need = || val.ok_or_else(|| err(op_tok, format!("`{name}` needs a value")));
    let op = match name {
        "scale" => LightOp::Scale(parse_num(need()?).map_err(|m| err(op_tok, m))?),
        "tint" => LightOp::Tint(parse_vec3(need()?).map_err(|m| err(op_tok, m))?),
        "add" => LightOp::Add(parse_vec3(need()?).map_err(|m| err(op_tok, m))?),
        "widen" => LightOp::Widen(parse_num(need()?).map_err(|m| err(op_tok, m))?),
        "exponent" => LightOp::Exponent(parse_num(need()?).map_err(|m| err(op_tok, m))?),
        "remove" => {
            if val.is_some() {
                return Err(err(op_tok, "`remove` takes no value".into()));
            }
            LightOp::Remove
        }
        _ => return Err(err(op_tok, format!("unknown operation; allowed: {OPS}"))),
    };
    op.validate().map_err(|e| err(op_tok, e.to_string()))?;
    Ok(Edit::Light { light, op })
}

fn parse_num(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("`{s}` is not a finite number"))
}

fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 3 {
        return Err(format!("`{s}` must be three comma-separated numbers"));
    }
    Ok([parse_num(v[0])?, parse_num(v[1])?, parse_num(v[2])?])
}

// ------------------------------------------------------------------------------------------------
// TOML tables and keyframes

/// One `[[edits]]` table: exactly one target (`light`, `index`, `dir` or `sh = true`) and exactly
/// one operation; `t` (seconds) makes it a keyframe.
///
/// ```toml
/// [[edits]]
/// light = "L3"
/// scale = 0.5
///
/// [[edits]]
/// dir = [0.0, 1.0, 0.0]
/// widen = 0.4
/// t = 2.0
/// ```
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EditToml {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dir: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sh: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tint: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub remove: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub add: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub widen: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exponent: Option<f64>,
}

impl EditToml {
    /// The edit this table describes.
    ///
    /// # Errors
    /// A message naming what is missing or doubled.
    pub fn to_edit(&self) -> Result<Edit, String> {
        let mut ops = Vec::new();
        if let Some(v) = self.scale {
            ops.push(LightOp::Scale(v));
        }
        if let Some(v) = self.tint {
            ops.push(LightOp::Tint(v));
        }
        if self.remove {
            ops.push(LightOp::Remove);
        }
        if let Some(v) = self.add {
            ops.push(LightOp::Add(v));
        }
        if let Some(v) = self.widen {
            ops.push(LightOp::Widen(v));
        }
        if let Some(v) = self.exponent {
            ops.push(LightOp::Exponent(v));
        }
        if ops.len() != 1 {
            return Err(format!(
                "give exactly one operation ({OPS}); found {}",
                ops.len()
            ));
        }
        let op = ops[0];
        let mut sels = Vec::new();
        if let Some(n) = &self.light {
            sels.push(LightSel::Name(n.clone()));
        }
        if let Some(i) = self.index {
            sels.push(LightSel::Index(i));
        }
        if let Some(d) = self.dir {
            sels.push(LightSel::Nearest(DVec3::from_array(d)));
        }
        let edit = match (self.sh, sels.len()) {
            (true, 0) => match op {
                LightOp::Scale(s) => Edit::ShScale(s),
                _ => return Err("`sh = true` allows only `scale`".into()),
            },
            (false, 1) => Edit::Light { light: sels.remove(0), op },
            _ => return Err("give exactly one target: `light = \"NAME\"`, `index = N`, `dir = [x, y, z]` or `sh = true`".into()),
        };
        match &edit {
            Edit::ShScale(s) => LightOp::Scale(*s).validate(),
            Edit::Light { op, .. } => op.validate(),
        }
        .map_err(|e| e.to_string())?;
        if let Some(t) = self.t {
            if !t.is_finite() {
                return Err(format!("t = {t} must be finite"));
            }
        }
        Ok(edit)
    }

    /// The table form of an edit.
    #[must_use]
    pub fn from_edit(edit: &Edit, t: Option<f64>) -> Self {
        let mut e = EditToml {
            t,
            ..Default::default()
        };
        let op = match edit {
            Edit::ShScale(s) => {
                e.sh = true;
                LightOp::Scale(*s)
            }
            Edit::Light { light, op } => {
                match light {
                    LightSel::Index(i) => e.index = Some(*i),
                    LightSel::Name(n) => e.light = Some(n.clone()),
                    LightSel::Nearest(d) => e.dir = Some(d.to_array()),
                }
                *op
            }
        };
        match op {
            LightOp::Scale(v) => e.scale = Some(v),
            LightOp::Tint(v) => e.tint = Some(v),
            LightOp::Remove => e.remove = true,
            LightOp::Add(v) => e.add = Some(v),
            LightOp::Widen(v) => e.widen = Some(v),
            LightOp::Exponent(v) => e.exponent = Some(v),
        }
        e
    }
}

/// An edit with an optional keyframe time (seconds).
#[derive(Clone, Debug, PartialEq)]
pub struct KeyedEdit {
    pub t: Option<f64>,
    pub edit: Edit,
}

/// A saved edit file: `[[edits]]` tables.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EditFile {
    pub edits: Vec<KeyedEdit>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EditFileToml {
    #[serde(default)]
    edits: Vec<EditToml>,
}

impl EditFile {
    /// Parses TOML text (`path` is for messages only).
    ///
    /// # Errors
    /// TOML syntax or unknown keys (with line and column), or an invalid table (with its index).
    pub fn parse(text: &str, path: &Path) -> Result<Self, EditError> {
        let f: EditFileToml = toml::from_str(text).map_err(|e| EditError::Toml {
            path: path.into(),
            message: e.to_string(),
        })?;
        let edits = f
            .edits
            .iter()
            .enumerate()
            .map(|(index, e)| {
                e.to_edit()
                    .map(|edit| KeyedEdit { t: e.t, edit })
                    .map_err(|message| EditError::InvalidEntry {
                        path: path.into(),
                        index,
                        message,
                    })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { edits })
    }

    /// Reads an edit file.
    ///
    /// # Errors
    /// As [`EditFile::parse`], or I/O.
    pub fn load(path: &Path) -> Result<Self, EditError> {
        let text = std::fs::read_to_string(path).map_err(|source| EditError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// The TOML text of this file.
    ///
    /// # Panics
    /// Never for edits built by this module (serialisation of plain tables cannot fail).
    #[must_use]
    pub fn to_toml(&self) -> String {
        let f = EditFileToml {
            edits: self
                .edits
                .iter()
                .map(|k| EditToml::from_edit(&k.edit, k.t))
                .collect(),
        };
        toml::to_string(&f).expect("edit tables serialise")
    }

    /// Writes the file.
    ///
    /// # Errors
    /// I/O.
    pub fn save(&self, path: &Path) -> Result<(), EditError> {
        std::fs::write(path, self.to_toml()).map_err(|source| EditError::Io {
            path: path.into(),
            source,
        })
    }

    /// The edits without times, as a set (for a still).
    #[must_use]
    pub fn edit_set(&self) -> EditSet {
        EditSet::new(self.edits.iter().map(|k| k.edit.clone()).collect())
    }

    /// The keyframe track of this file (edits without `t` are keys at `t = 0`).
    #[must_use]
    pub fn track(&self) -> EditTrack {
        EditTrack::new(
            self.edits
                .iter()
                .map(|k| (k.t.unwrap_or(0.0), k.edit.clone()))
                .collect(),
        )
    }
}

/// One animated parameter: a target and an operation kind, with keys sorted by time.
#[derive(Clone, Debug, PartialEq)]
struct Channel {
    target: Option<LightSel>,
    kind: &'static str,
    keys: Vec<(f64, Edit)>,
}

/// Keyframed edits: for each (target, operation) pair, values are interpolated linearly between
/// keys and held before the first and after the last. `remove` keys count as `scale = 0`, so a
/// `scale = 1` key followed by a `remove` key is a fade-out. Channels are applied in the order
/// they first appear.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EditTrack {
    channels: Vec<Channel>,
}

impl EditTrack {
    /// Builds the track from `(t, edit)` keys.
    #[must_use]
    pub fn new(keys: Vec<(f64, Edit)>) -> Self {
        let mut channels: Vec<Channel> = Vec::new();
        for (t, e) in keys {
            let e = match e {
                Edit::Light {
                    light,
                    op: LightOp::Remove,
                } => Edit::Light {
                    light,
                    op: LightOp::Scale(0.0),
                },
                other => other,
            };
            let (target, kind) = match &e {
                Edit::ShScale(_) => (None, "sh-scale"),
                Edit::Light { light, op } => (Some(light.clone()), op.kind()),
            };
            match channels
                .iter_mut()
                .find(|c| c.target == target && c.kind == kind)
            {
                Some(c) => c.keys.push((t, e)),
                None => channels.push(Channel {
                    target,
                    kind,
                    keys: vec![(t, e)],
                }),
            }
        }
        for c in &mut channels {
            c.keys.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        Self { channels }
    }

    /// The edits in effect at time `t` (seconds).
    #[must_use]
    pub fn at(&self, t: f64) -> EditSet {
        EditSet::new(self.channels.iter().map(|c| sample(&c.keys, t)).collect())
    }
}

fn sample(keys: &[(f64, Edit)], t: f64) -> Edit {
    let first = &keys[0];
    let last = &keys[keys.len() - 1];
    if t <= first.0 {
        return first.1.clone();
    }
    if t >= last.0 {
        return last.1.clone();
    }
    let k = keys
        .windows(2)
        .find(|w| t >= w[0].0 && t <= w[1].0)
        .expect("t lies between the first and last keys");
    let (t0, t1) = (k[0].0, k[1].0);
    let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
    lerp_edit(&k[0].1, &k[1].1, s)
}

fn lerp_edit(a: &Edit, b: &Edit, s: f64) -> Edit {
    let l = |x: f64, y: f64| x + (y - x) * s;
    let l3 = |x: [f64; 3], y: [f64; 3]| [l(x[0], y[0]), l(x[1], y[1]), l(x[2], y[2])];
    match (a, b) {
        (Edit::ShScale(x), Edit::ShScale(y)) => Edit::ShScale(l(*x, *y)),
        (Edit::Light { light, op: oa }, Edit::Light { op: ob, .. }) => {
            let op = match (*oa, *ob) {
                (LightOp::Scale(x), LightOp::Scale(y)) => LightOp::Scale(l(x, y)),
                (LightOp::Tint(x), LightOp::Tint(y)) => LightOp::Tint(l3(x, y)),
                (LightOp::Add(x), LightOp::Add(y)) => LightOp::Add(l3(x, y)),
                (LightOp::Widen(x), LightOp::Widen(y)) => LightOp::Widen(l(x, y)),
                // Exponents interpolate in log space (so the width changes evenly).
                (LightOp::Exponent(x), LightOp::Exponent(y)) => {
                    LightOp::Exponent((l(x.ln(), y.ln())).exp())
                }
                _ => *oa,
            };
            Edit::Light {
                light: light.clone(),
                op,
            }
        }
        _ => a.clone(),
    }
}

// ------------------------------------------------------------------------------------------------

pub mod analytic {
    //! A tiny analytic light-stage subject for ground truth: an orthographic view (from +Z) of a
    //! sphere with a Lambertian layer and a normalised Gaussian (von Mises–Fisher) gloss lobe
    //! around the mirror direction, photographed under any lighting pattern by integrating the
    //! pattern over a dense Fibonacci set of directions. No shadows (convex). Background is black.

    use super::*;
    use rayon::prelude::*;

    /// The subject.
    #[derive(Clone, Debug)]
    pub struct SphereSubject {
        /// Image width and height in pixels.
        pub size: usize,
        pub albedo: [f64; 3],
        /// Weight of the Lambertian layer.
        pub kd: f64,
        /// Weight of the gloss lobe (white, integrates to `ks` over the sphere).
        pub ks: f64,
        /// Gloss lobe width (degrees).
        pub gloss_deg: f64,
        /// Quadrature directions (equal solid angle `4π / n`).
        pub dirs: Vec<DVec3>,
    }

    /// `n` Fibonacci directions over the whole sphere.
    #[must_use]
    pub fn fibonacci(n: usize) -> Vec<DVec3> {
        crate::lights::sphere_layout(n)
    }

    impl SphereSubject {
        /// The default subject: orange-ish albedo, `kd = 0.6`, `ks = 0.4`, 4° gloss.
        #[must_use]
        pub fn new(size: usize, ndirs: usize) -> Self {
            Self {
                size,
                albedo: [0.8, 0.55, 0.35],
                kd: 0.6,
                ks: 0.4,
                gloss_deg: 4.0,
                dirs: fibonacci(ndirs),
            }
        }

        /// Photographs under lighting patterns given by their values at [`SphereSubject::dirs`].
        #[must_use]
        pub fn render(&self, patterns: &[Vec<f64>]) -> Vec<Vec<f32>> {
            let n = self.size;
            let omega = 4.0 * PI / self.dirs.len() as f64;
            let ks_kappa = {
                let s = self.gloss_deg.to_radians();
                1.0 / (s * s)
            };
            let ks_norm = ks_kappa / (2.0 * PI * (-(-2.0 * ks_kappa).exp_m1()));
            let cut = 1.0 - 40.0 / ks_kappa;
            let np = patterns.len();
            let px: Vec<Vec<[f64; 2]>> = (0..n * n)
                .into_par_iter()
                .map(|p| {
                    let (row, col) = (p / n, p % n);
                    let x = (col as f64 + 0.5) / n as f64 * 2.0 - 1.0;
                    let y = 1.0 - (row as f64 + 0.5) / n as f64 * 2.0;
                    let r2 = x * x + y * y;
                    let mut acc = vec![[0.0f64; 2]; np];
                    if r2 >= 1.0 {
                        return acc;
                    }
                    let nrm = DVec3::new(x, y, (1.0 - r2).sqrt());
                    let v = DVec3::Z;
                    let refl = 2.0 * nrm.dot(v) * nrm - v;
                    for (di, d) in self.dirs.iter().enumerate() {
                        let c = nrm.dot(*d);
                        let rc = refl.dot(*d);
                        let wd = if c > 0.0 { c / PI } else { 0.0 };
                        let ws = if rc > cut {
                            ks_norm * (ks_kappa * (rc - 1.0)).exp()
                        } else {
                            0.0
                        };
                        if wd == 0.0 && ws == 0.0 {
                            continue;
                        }
                        for (a, pat) in acc.iter_mut().zip(patterns) {
                            let f = pat[di] * omega;
                            a[0] += f * wd;
                            a[1] += f * ws;
                        }
                    }
                    acc
                })
                .collect();
            (0..np)
                .map(|k| {
                    let mut img = vec![0.0f32; n * n * 3];
                    for (p, a) in px.iter().enumerate() {
                        for ch in 0..3 {
                            img[p * 3 + ch] =
                                (self.kd * self.albedo[ch] * a[k][0] + self.ks * a[k][1]) as f32;
                        }
                    }
                    img
                })
                .collect()
        }

        /// Values of a light's peak-1 pattern at the quadrature directions.
        #[must_use]
        pub fn light_pattern(&self, light: &LocalLight) -> Vec<f64> {
            self.dirs.iter().map(|d| light.eval(*d)).collect()
        }

        /// A light-stage capture: SH conditions `Sh(0..(order+1)^2)` shown as `[0,1]` patterns,
        /// then one peak-1 photograph per light; and the plan that relights it.
        #[must_use]
        pub fn capture(&self, order: usize, lights: &[LocalLight]) -> (BasisPhotos, RelightPlan) {
            let nc = sh::num_coeffs(order);
            let mut patterns = Vec::new();
            let mut sh_patterns = Vec::new();
            let mut conditions = Vec::new();
            for k in 0..nc {
                let (pat, sp) = sh::stage_pattern(order, k, &self.dirs);
                patterns.push(pat);
                sh_patterns.push(sp);
                conditions.push(Condition::Sh(k));
            }
            for (i, l) in lights.iter().enumerate() {
                patterns.push(self.light_pattern(l));
                conditions.push(Condition::Local(i));
            }
            let photos = self
                .render(&patterns)
                .into_iter()
                .map(PhotoData::F32)
                .collect();
            let light_power = lights
                .iter()
                .map(LocalLight::power_of_unit_pattern)
                .collect();
            (
                BasisPhotos {
                    width: self.size,
                    height: self.size,
                    photos,
                },
                RelightPlan {
                    conditions,
                    sh_patterns,
                    light_power,
                },
            )
        }
    }
}
