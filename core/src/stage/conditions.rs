//! Lighting-condition sets: what pattern the LEDs show for each photograph.
//!
//! A condition's **pattern** `p_j ∈ [0, 1]` is the radiance LED `j` shows over its cell, so the LED
//! delivers power `p_j Ω_j` ([`Condition::led_powers`]) and the photograph is `Σ_j p_j Ω_j OLAT_j`.
//! Kinds:
//! - `olat`: LED `j` alone at 1 (the dense reflectance field, the ground truth);
//! - `sh`: real SH basis function `index = l(l+1)+m` scaled to `[0, 1]` by
//!   [`crate::sh::stage_pattern`]; the scale and offset are kept, and
//!   `photo(Y) = scale · photo(pattern) + offset · photo(uniform)`;
//! - `local`: a Gaussian lobe ([`crate::lights::LocalLight::gaussian`], peak 1, width in degrees):
//!   `p_j` = the lobe at LED `j`'s direction;
//! - `uniform`: every LED at 1 (also the tracking frame of captures).
//!
//! Condition-set TOML (`configs/conditions/*.toml`, unknown keys rejected):
//! ```toml
//! name = "9+11"
//! description = "..."
//! sh_order = 2            # SH conditions for every index < (order+1)^2, in index order
//! local_lights = 11       # lobes at lights::hemisphere_layout(n)
//! local_width_deg = 12.0  # default method::DEFAULT_WIDTH_DEG
//! uniform = true          # one all-on condition (last)
//! olat = false            # one condition per LED (first)
//! [[lobes]]               # extra explicit lobes, after the layout's
//! dir = [0, 1, 0]
//! width_deg = 20
//! ```
//! Order of conditions: OLAT, SH, local lights (layout, then explicit), uniform.

use crate::lights::{hemisphere_layout, LocalLight};
use crate::sh::{num_coeffs, stage_pattern, StagePattern};
use crate::stage::layout::Stage;
use crate::stage::ConfigError as SimError;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The most local lights (layout plus explicit lobes) a condition set may have: one photograph
/// each, the same bound as `relume fit --local-lights`.
pub(crate) const MAX_SET_LIGHTS: usize = 512;

/// Built-in condition sets, embedded: `(name, TOML)`.
pub(crate) const BUILTIN_SETS: [(&str, &str); 8] = [
    (
        "9+11",
        include_str!("../../../configs/conditions/budget_9_11.toml"),
    ),
    (
        "4+6",
        include_str!("../../../configs/conditions/budget_4_6.toml"),
    ),
    (
        "4+16",
        include_str!("../../../configs/conditions/budget_4_16.toml"),
    ),
    (
        "16+4",
        include_str!("../../../configs/conditions/budget_16_4.toml"),
    ),
    (
        "olat",
        include_str!("../../../configs/conditions/olat.toml"),
    ),
    ("sh2", include_str!("../../../configs/conditions/sh2.toml")),
    ("sh4", include_str!("../../../configs/conditions/sh4.toml")),
    (
        "uniform",
        include_str!("../../../configs/conditions/uniform.toml"),
    ),
];

/// What a condition shows.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ConditionKind {
    /// One LED at a time.
    Olat {
        /// LED index.
        led: usize,
    },
    /// A scaled SH basis function.
    Sh {
        /// SH order of the set.
        order: usize,
        /// Index `l(l+1)+m`.
        index: usize,
        /// Band.
        l: usize,
        /// Order within the band.
        m: i64,
        /// How to undo the `[0,1]` scaling.
        scale: f64,
        /// See `scale`.
        offset: f64,
    },
    /// A Gaussian local light.
    Local {
        /// Direction toward the light.
        dir: [f64; 3],
        /// Width, degrees.
        width_deg: f64,
    },
    /// All LEDs on.
    Uniform,
}

/// One lighting condition.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Condition {
    /// File-safe name, e.g. `sh_04`, `local_03`, `olat_017`, `uniform`.
    pub name: String,
    /// What it shows.
    #[serde(flatten)]
    pub kind: ConditionKind,
    /// LED radiances in `[0, 1]`.
    #[serde(skip)]
    pub pattern: Vec<f64>,
}

impl Condition {
    /// LED powers `p_j Ω_j` (white LEDs, so equal in R, G, B).
    #[must_use]
    pub fn led_powers(&self, stage: &Stage) -> Vec<[f32; 3]> {
        self.pattern
            .iter()
            .zip(&stage.solid_angles)
            .map(|(p, o)| {
                let v = (p * o) as f32;
                [v; 3]
            })
            .collect()
    }

    /// The SH scale/offset of an SH condition.
    #[must_use]
    pub fn stage_pattern(&self) -> Option<StagePattern> {
        match self.kind {
            ConditionKind::Sh { scale, offset, .. } => Some(StagePattern { scale, offset }),
            _ => None,
        }
    }

    /// The uniform (all-on) condition.
    #[must_use]
    pub fn uniform(stage: &Stage) -> Self {
        Self {
            name: "uniform".into(),
            kind: ConditionKind::Uniform,
            pattern: vec![1.0; stage.len()],
        }
    }
}

/// An ordered set of conditions for one stage.
#[derive(Clone, Debug, Serialize)]
pub struct ConditionSet {
    /// Name.
    pub name: String,
    /// SH order of the SH conditions, if any.
    pub sh_order: Option<usize>,
    /// The local lights, in condition order.
    #[serde(skip)]
    pub lights: Vec<LocalLight>,
    /// The conditions.
    pub conditions: Vec<Condition>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SetFile {
    name: String,
    #[serde(default)]
    description: Option<String>,
    #[serde(default)]
    sh_order: Option<usize>,
    #[serde(default)]
    local_lights: usize,
    #[serde(default)]
    local_width_deg: Option<f64>,
    #[serde(default)]
    uniform: bool,
    #[serde(default)]
    olat: bool,
    #[serde(default)]
    lobes: Vec<LobeSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LobeSpec {
    dir: [f64; 3],
    width_deg: f64,
}

/// What a condition set asks for, independent of the stage.
#[derive(Clone, Debug, PartialEq)]
pub struct SetSpec {
    /// Name.
    pub name: String,
    /// SH order (none = no SH conditions).
    pub sh_order: Option<usize>,
    /// Local lights.
    pub lights: Vec<LocalLight>,
    /// Add the uniform condition.
    pub uniform: bool,
    /// Add one condition per LED.
    pub olat: bool,
}

/// Highest SH order the simulator shows (the paper goes to order 4, 25 conditions).
pub const MAX_SH_ORDER: usize = 4;

impl SetSpec {
    /// Parses a condition-set TOML.
    ///
    /// # Errors
    /// Schema errors with line and key; out-of-range values name the key.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, SimError> {
        let f: SetFile = toml::from_str(text).map_err(|e| SimError::toml(path, text, e))?;
        let _ = f.description;
        if let Some(o) = f.sh_order {
            if o > MAX_SH_ORDER {
                return Err(SimError::invalid(
                    path,
                    "sh_order",
                    &format!("{o} > {MAX_SH_ORDER}"),
                ));
            }
        }
        let width = f
            .local_width_deg
            .unwrap_or(crate::method::DEFAULT_WIDTH_DEG);
        if !(width > 0.0 && width.is_finite()) {
            return Err(SimError::invalid(path, "local_width_deg", "must be > 0"));
        }
        if f.local_lights + f.lobes.len() > MAX_SET_LIGHTS {
            return Err(SimError::invalid(
                path,
                "local_lights",
                &format!(
                    "{} local lights + {} lobes: allowed at most {MAX_SET_LIGHTS} in all (one photograph each)",
                    f.local_lights,
                    f.lobes.len()
                ),
            ));
        }
        let mut lights: Vec<LocalLight> = hemisphere_layout(f.local_lights)
            .into_iter()
            .map(|d| LocalLight::gaussian(d, width))
            .collect();
        for (i, l) in f.lobes.iter().enumerate() {
            let d = DVec3::from_array(l.dir);
            if !d.is_finite() || d.length() < 1e-12 {
                return Err(SimError::invalid(
                    path,
                    &format!("lobes[{i}].dir"),
                    "must be a non-zero vector",
                ));
            }
            if l.width_deg.is_nan() || l.width_deg <= 0.0 {
                return Err(SimError::invalid(
                    path,
                    &format!("lobes[{i}].width_deg"),
                    "must be > 0",
                ));
            }
            lights.push(LocalLight::gaussian(d, l.width_deg));
        }
        if f.sh_order.is_none() && lights.is_empty() && !f.uniform && !f.olat {
            return Err(SimError::invalid(
                path,
                "name",
                "the set has no conditions (set sh_order, local_lights, lobes, uniform or olat)",
            ));
        }
        Ok(Self {
            name: f.name,
            sh_order: f.sh_order,
            lights,
            uniform: f.uniform,
            olat: f.olat,
        })
    }

    /// A built-in set by name (`9+11`, `4+6`, `4+16`, `16+4`, `olat`, `sh2`, `sh4`, `uniform`) or a
    /// TOML file.
    ///
    /// # Errors
    /// See [`SetSpec::from_toml`]; I/O errors.
    pub fn load(name_or_path: &str) -> Result<Self, SimError> {
        if let Some((_, text)) = BUILTIN_SETS.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml(text, Path::new(&format!("<built-in {name_or_path}>")));
        }
        let path = Path::new(name_or_path);
        let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// Number of photographs excluding OLAT: the paper's budget (SH + local lights), plus the
    /// uniform frame if asked for.
    #[must_use]
    pub fn budget(&self) -> usize {
        self.sh_order.map_or(0, num_coeffs) + self.lights.len()
    }

    /// The conditions on a stage.
    #[must_use]
    pub fn build(&self, stage: &Stage) -> ConditionSet {
        let mut c = Vec::new();
        if self.olat {
            for j in 0..stage.len() {
                let mut p = vec![0.0; stage.len()];
                p[j] = 1.0;
                c.push(Condition {
                    name: format!("olat_{j:03}"),
                    kind: ConditionKind::Olat { led: j },
                    pattern: p,
                });
            }
        }
        if let Some(order) = self.sh_order {
            for index in 0..num_coeffs(order) {
                let (pattern, sp) = stage_pattern(order, index, &stage.dirs);
                let l = (index as f64).sqrt().floor() as usize;
                let m = index as i64 - (l * (l + 1)) as i64;
                c.push(Condition {
                    name: format!("sh_{index:02}"),
                    kind: ConditionKind::Sh {
                        order,
                        index,
                        l,
                        m,
                        scale: sp.scale,
                        offset: sp.offset,
                    },
                    pattern,
                });
            }
        }
        for (i, light) in self.lights.iter().enumerate() {
            let pattern = stage.dirs.iter().map(|d| light.eval(*d)).collect();
            c.push(Condition {
                name: format!("local_{i:02}"),
                kind: ConditionKind::Local {
                    dir: light.dir.to_array(),
                    width_deg: light.width_deg(),
                },
                pattern,
            });
        }
        if self.uniform {
            c.push(Condition::uniform(stage));
        }
        ConditionSet {
            name: self.name.clone(),
            sh_order: self.sh_order,
            lights: self.lights.clone(),
            conditions: c,
        }
    }
}

impl ConditionSet {
    /// Index of the uniform condition, if present.
    #[must_use]
    pub fn uniform_index(&self) -> Option<usize> {
        self.conditions
            .iter()
            .position(|c| c.kind == ConditionKind::Uniform)
    }
}
