//! Local lights: Gaussian lobes on the sphere (von Mises–Fisher form, peak 1, angular width in
//! degrees) and point lights; deterministic layouts over the upper hemisphere, or lists read from
//! TOML; and their discretisation on a lat-long grid that keeps each light's energy exact even when
//! the lobe is narrower than a pixel.
//!
//! A Gaussian lobe of width `w` degrees around unit direction `a` is
//! `G(d) = exp((d·a - 1) / σ²)` with `σ = w` in radians: for small angles θ it is
//! `exp(-θ² / (2σ²))`, a Gaussian of standard deviation `w`. Its integral over the sphere is
//! `2πσ² (1 - exp(-2/σ²))` (closed form, see [`LocalLight::integral`]).

use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// The shape of a local light.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Shape {
    /// Gaussian lobe, peak 1, standard deviation `width_deg` degrees.
    Gaussian { width_deg: f64 },
    /// A point (delta) light: all its energy in one direction.
    Point,
}

/// One local light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocalLight {
    /// Unit direction from the subject toward the light.
    pub dir: DVec3,
    pub shape: Shape,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

/// Widths below this are treated as point lights by the discretisation (the exponent would overflow).
pub(crate) const MIN_WIDTH_DEG: f64 = 1e-4;

impl LocalLight {
    #[must_use]
    pub fn gaussian(dir: DVec3, width_deg: f64) -> Self {
        Self {
            dir: dir.normalize_or(DVec3::Y),
            shape: Shape::Gaussian { width_deg },
            name: None,
        }
    }

    #[must_use]
    pub fn point(dir: DVec3) -> Self {
        Self {
            dir: dir.normalize_or(DVec3::Y),
            shape: Shape::Point,
            name: None,
        }
    }

    /// Concentration `κ = 1/σ²` (infinite for a point light).
    #[must_use]
    pub(crate) fn kappa(&self) -> f64 {
        match self.shape {
            Shape::Gaussian { width_deg } if width_deg >= MIN_WIDTH_DEG => {
                let s = width_deg.to_radians();
                1.0 / (s * s)
            }
            _ => f64::INFINITY,
        }
    }

    /// `ln G(d)`: `κ (d·a − 1)`, finite for every Gaussian, `-inf` off-axis for a point light.
    #[must_use]
    pub(crate) fn log_eval(&self, d: DVec3) -> f64 {
        let c = d.normalize_or(DVec3::Y).dot(self.dir).clamp(-1.0, 1.0);
        let k = self.kappa();
        if k.is_infinite() {
            if c >= 1.0 - 1e-15 {
                0.0
            } else {
                f64::NEG_INFINITY
            }
        } else {
            k * (c - 1.0)
        }
    }

    /// The lobe value in direction `d` (peak 1 at the light's direction).
    #[must_use]
    pub fn eval(&self, d: DVec3) -> f64 {
        self.log_eval(d).exp()
    }

    /// `∫ G(ω) dω` over the sphere in closed form: `2π/κ (1 − e^{−2κ})`; 0 for a point light (a
    /// delta of unit energy is handled separately, see [`LocalLight::power_of_unit_pattern`]).
    #[must_use]
    pub fn integral(&self) -> f64 {
        let k = self.kappa();
        if k.is_infinite() {
            0.0
        } else {
            2.0 * PI / k * (-(-2.0 * k).exp_m1())
        }
    }

    /// The power delivered by this light's peak-1 pattern: the lobe integral, or 1 for a point light
    /// (a single unit emitter). Energies `c` are turned into a radiance profile `c · G / this`.
    #[must_use]
    pub fn power_of_unit_pattern(&self) -> f64 {
        match self.shape {
            Shape::Point => 1.0,
            Shape::Gaussian { .. } if self.kappa().is_infinite() => 1.0,
            Shape::Gaussian { .. } => self.integral(),
        }
    }

    /// Width in degrees (0 for a point light).
    #[must_use]
    pub fn width_deg(&self) -> f64 {
        match self.shape {
            Shape::Gaussian { width_deg } => width_deg,
            Shape::Point => 0.0,
        }
    }
}

/// `n` directions on the cap `y >= y_min` of the unit sphere, equal-area and deterministic: the
/// spherical Fibonacci (golden-angle spiral) set. Point `i` has `y = 1 − (i + ½)/n · (1 − y_min)`
/// (uniform in height, hence in area) and azimuth `i · φ_golden` with `φ_golden = π (3 − √5)`,
/// starting near the zenith. The one Fibonacci layout of the project: local lights, stage LEDs and
/// quadrature directions all use it.
#[must_use]
pub(crate) fn fibonacci_cap(n: usize, y_min: f64) -> Vec<DVec3> {
    fibonacci_band(n, y_min, 1.0)
}

/// [`fibonacci_cap`] between two heights: `n` equal-area directions with `y_min <= y <= y_max`
/// (point `i` at `y = y_max − (i + ½)/n · (y_max − y_min)`).
#[must_use]
pub(crate) fn fibonacci_band(n: usize, y_min: f64, y_max: f64) -> Vec<DVec3> {
    let ga = PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = y_max - (i as f64 + 0.5) / n as f64 * (y_max - y_min);
            let r = (1.0 - y * y).max(0.0).sqrt();
            let phi = i as f64 * ga;
            DVec3::new(r * phi.cos(), y, r * phi.sin())
        })
        .collect()
}

/// `n` directions over the upper hemisphere (y > 0): [`fibonacci_cap`] with `y_min = 0`.
#[must_use]
pub(crate) fn hemisphere_layout(n: usize) -> Vec<DVec3> {
    fibonacci_cap(n, 0.0)
}

/// `n` directions over the whole sphere: [`fibonacci_cap`] with `y_min = −1`.
#[must_use]
pub fn sphere_layout(n: usize) -> Vec<DVec3> {
    fibonacci_cap(n, -1.0)
}

/// Highest elevation of [`horizon_band_layout`], degrees.
pub(crate) const HORIZON_BAND_MAX_ELEVATION_DEG: f64 = 45.0;

/// `n` directions between the horizon and 45° elevation: where real EMs are usually brightest
/// (a sun from dawn to mid-morning, windows, a bright horizon), leaving the zenith to the SH.
#[must_use]
pub fn horizon_band_layout(n: usize) -> Vec<DVec3> {
    fibonacci_band(n, 0.0, HORIZON_BAND_MAX_ELEVATION_DEG.to_radians().sin())
}

/// `n` Gaussian lights of one width on the hemisphere layout.
#[must_use]
pub fn default_lights(n: usize, width_deg: f64) -> Vec<LocalLight> {
    named_lights(hemisphere_layout(n), width_deg)
}

/// Gaussian lights of one width at `dirs`, named `L0`, `L1`, ….
#[must_use]
pub fn named_lights(dirs: Vec<DVec3>, width_deg: f64) -> Vec<LocalLight> {
    dirs.into_iter()
        .enumerate()
        .map(|(i, d)| {
            let mut l = LocalLight::gaussian(d, width_deg);
            l.name = Some(format!("L{i}"));
            l
        })
        .collect()
}

/// A light list in TOML (`configs/lights/*.toml`).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LightsFile {
    /// Width used by entries that give none.
    #[serde(default)]
    pub width_deg: Option<f64>,
    #[serde(rename = "light")]
    pub lights: Vec<LightEntry>,
}

/// One entry: a direction as a vector or as azimuth/elevation in degrees (azimuth 0 = −Z, the EM's
/// centre column; 90 = +X; elevation 90 = zenith).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct LightEntry {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub dir: Option<[f64; 3]>,
    #[serde(default)]
    pub azimuth_deg: Option<f64>,
    #[serde(default)]
    pub elevation_deg: Option<f64>,
    #[serde(default)]
    pub width_deg: Option<f64>,
    #[serde(default)]
    pub point: bool,
}

/// Errors reading a light list.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LightsError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: light {index}: {message}")]
    Invalid {
        path: PathBuf,
        index: usize,
        message: String,
    },
}

/// Reads a TOML light list.
///
/// # Errors
/// I/O, TOML syntax or unknown keys (with location), a light without a usable direction or width.
pub fn load_lights(path: &Path) -> Result<Vec<LocalLight>, LightsError> {
    let text = std::fs::read_to_string(path).map_err(|source| LightsError::Io {
        path: path.into(),
        source,
    })?;
    parse_lights(&text, path)
}

/// Parses a TOML light list (see [`load_lights`]).
///
/// # Errors
/// As [`load_lights`].
pub(crate) fn parse_lights(text: &str, path: &Path) -> Result<Vec<LocalLight>, LightsError> {
    let f: LightsFile = toml::from_str(text).map_err(|e| LightsError::Parse {
        path: path.into(),
        message: e.to_string(),
    })?;
    let mut out = Vec::with_capacity(f.lights.len());
    for (i, e) in f.lights.iter().enumerate() {
        let inv = |m: &str| LightsError::Invalid {
            path: path.into(),
            index: i,
            message: m.to_string(),
        };
        let dir = match (e.dir, e.azimuth_deg, e.elevation_deg) {
            (Some(d), None, None) => DVec3::from_array(d),
            (None, Some(az), Some(el)) => {
                let theta = (90.0 - el).to_radians();
                // azimuth 0 = centre column (phi = pi), increasing toward +X (phi = 3pi/2).
                let phi = PI + az.to_radians();
                crate::envmap::angles_to_dir(theta, phi)
            }
            _ => {
                return Err(inv(
                    "give either `dir = [x, y, z]` or both `azimuth_deg` and `elevation_deg`",
                ))
            }
        };
        if !dir.is_finite() || dir.length() < 1e-9 {
            return Err(inv("direction must be finite and non-zero"));
        }
        let mut l = if e.point {
            LocalLight::point(dir)
        } else {
            let w = e
                .width_deg
                .or(f.width_deg)
                .ok_or_else(|| inv("no `width_deg` (set it per light or at the top)"))?;
            if !(w > 0.0 && w <= 180.0) {
                return Err(inv(&format!("width_deg = {w} is outside (0, 180]")));
            }
            LocalLight::gaussian(dir, w)
        };
        l.name = e.name.clone().or_else(|| Some(format!("L{i}")));
        out.push(l);
    }
    Ok(out)
}

/// Numerically stable `ln Σ exp(v_i)` (−inf for an empty or all −inf input).
#[must_use]
pub(crate) fn log_sum_exp(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = v.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    m + v.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// The light's normalised profile on a grid: `ĝ_p ≥ 0` with `Σ_p ĝ_p Ω_p = 1` exactly. For a lobe
/// wider than a pixel this is the sampled lobe divided by its quadrature integral; as the lobe gets
/// narrower than a pixel it tends to the nearest pixel holding all the energy (computed in log space,
/// so it never underflows to 0/0). A point light goes to the nearest pixel.
#[must_use]
pub(crate) fn grid_profile(light: &LocalLight, dirs: &[DVec3], omega: &[f64]) -> Vec<f64> {
    let logs: Vec<f64> = dirs.iter().map(|d| light.log_eval(*d)).collect();
    let lse = log_sum_exp(logs.iter().zip(omega).map(|(l, o)| l + o.ln()));
    if lse.is_finite() {
        logs.iter().map(|l| (l - lse).exp()).collect()
    } else {
        // A point light between pixel centres: nearest pixel.
        let mut best = 0;
        let mut bd = f64::NEG_INFINITY;
        for (i, d) in dirs.iter().enumerate() {
            let c = d.dot(light.dir);
            if c > bd {
                bd = c;
                best = i;
            }
        }
        let mut v = vec![0.0; dirs.len()];
        v[best] = 1.0 / omega[best];
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_upper_hemisphere_unit_and_deterministic() {
        let a = hemisphere_layout(11);
        assert_eq!(a, hemisphere_layout(11));
        for d in &a {
            assert!(d.y > 0.0 && (d.length() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn toml_lights_parse_and_reject_unknown_keys() {
        let ok = "width_deg = 10\n[[light]]\nazimuth_deg = 90\nelevation_deg = 0\n[[light]]\ndir=[0,1,0]\npoint=true\n";
        let l = parse_lights(ok, Path::new("x.toml")).unwrap();
        assert!(l[0].dir.x > 0.999, "{:?}", l[0].dir);
        assert_eq!(l[1].shape, Shape::Point);
        let bad = "[[light]]\ndir=[0,1,0]\nwidht_deg=3\n";
        let e = parse_lights(bad, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("widht_deg"), "{e}");
    }
}
