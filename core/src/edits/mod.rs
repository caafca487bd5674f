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
//! # Layout
//!
//! `types` (the edit vocabulary and [`EditSet::apply_to_fit`]), `width` (width edits by
//! ratio images), `spec` (the spec grammar), `files` (`[[edits]]` TOML and edit files), `track`
//! (keyframes). Everything public is re-exported here, so `relume::edits::X` is the one path.
//! The analytic sphere subject used as ground truth by the tests and the demo is a simulator and
//! lives in the simulator crate (`relume_sim::analytic`).

mod files;
mod spec;
mod track;
mod types;
mod width;

pub use files::{EditFile, EditToml, KeyedEdit};
pub use spec::parse_edit_spec;
pub use track::EditTrack;
pub use types::{Edit, EditError, EditSet, LightOp, LightSel};
pub use width::{
    exponent_for_width, lobe_band_ratios, lobe_mean_cosine, widen_for_width, DarkPixels,
    NarrowModel, Replacements, WidthOptions, DEFAULT_DARK_THRESHOLD,
};
