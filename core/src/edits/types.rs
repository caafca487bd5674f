//! The edit vocabulary: which light an edit targets ([`LightSel`]), what it does ([`LightOp`]),
//! one edit ([`Edit`]), an ordered list of them ([`EditSet`]) and its intensity/colour half
//! ([`EditSet::apply_to_fit`]), and the errors of the whole `edits` module ([`EditError`]).

use crate::lights::LocalLight;
use crate::relight::RelightError;
use glam::DVec3;
use std::fmt;
use std::path::PathBuf;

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
    pub(super) fn kind(&self) -> &'static str {
        match self {
            LightOp::Scale(_) | LightOp::Remove => "scale",
            LightOp::Tint(_) => "tint",
            LightOp::Add(_) => "add",
            LightOp::Widen(_) => "widen",
            LightOp::Exponent(_) => "exponent",
        }
    }

    pub(super) fn is_width(&self) -> bool {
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
    /// Prints the spec form parsed by [`super::parse_edit_spec`].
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
}
