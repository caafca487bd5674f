//! Light-stage layouts: LED directions and the solid angle of each LED's cell.
//!
//! A direction always points **from the subject toward the LED** (world frame, +Y up, right-handed,
//! the design's convention). LEDs are treated as distant: every point of the subject sees LED `j` in
//! the same direction `dirs[j]`.
//!
//! Layouts come from a deterministic rule or a file:
//! - `fibonacci`: the spherical Fibonacci (golden-angle spiral) set. Point `i` of `n` has
//!   `y_i = 1 - (i + 0.5) / n * (1 - y_min)` and azimuth `phi_i = i * pi * (3 - sqrt 5)`, with
//!   `y_min = sin(min_elevation_deg)` (`-1` = the full sphere). Points are equal-area spaced on the
//!   covered cap `y >= y_min`. The paper's devices (156 and 253 lights) are `configs/stages/ls156.toml`
//!   and `configs/stages/ls253.toml`.
//! - `file`: the common public `light_directions.txt` form: one `x y z` per line (blank lines and `#`
//!   comments skipped), each the direction from the subject toward the light, normalised on read. A file
//!   written Z-up can be read with `up = "+z"`, which maps `(x, y, z)` to `(x, z, -y)`.
//! - `list`: directions written inline in the stage TOML.
//!
//! **Cells.** LED `j`'s cell is its spherical Voronoi cell (the directions nearer to `j` than to any other
//! LED), cut to the covered region `y >= sin(min_elevation_deg)` (the floor beneath a real stage holds
//! no LEDs). Its solid angle is computed on a fine lat-long grid ([`CELL_GRID_W`]×[`CELL_GRID_H`]): every
//! grid pixel is assigned to its nearest LED and its exact solid angle added to that LED. The cell areas
//! therefore sum to the covered area (4π for a full sphere) up to the grid's own quadrature error
//! (< 1e-4 relative), and each cell's error is bounded by the grid pixels along its boundary (tested
//! against the exact 4π/6 of an octahedral layout). The same nearest-LED rule integrates an environment
//! map into LED intensities ([`Stage::integrate_env`]).

use crate::envmap::{pixel_dir, pixel_solid_angle, EnvMap};
use crate::stage::ConfigError as SimError;
use glam::DVec3;
use rayon::prelude::*;
use serde::Deserialize;
#[cfg(test)]
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// The most LEDs a stage may have. Real light stages have a few hundred to about two thousand
/// (ls253 has 253); every simulated photograph costs one shading pass per LED, so a larger count
/// is refused before any work starts.
pub(crate) const MAX_LEDS: usize = 4096;

/// Width of the lat-long grid on which cell solid angles are measured.
pub(crate) const CELL_GRID_W: usize = 1024;
/// Height of the lat-long grid on which cell solid angles are measured.
pub(crate) const CELL_GRID_H: usize = 512;

/// A light stage: named LED directions with their cell solid angles.
#[derive(Clone, Debug)]
pub struct Stage {
    /// Human-readable name.
    pub name: String,
    /// Unit directions from the subject toward each LED.
    pub dirs: Vec<DVec3>,
    /// Solid angle (sr) of each LED's cell.
    pub solid_angles: Vec<f64>,
    /// Lowest covered elevation, as `y = sin(elevation)`; `-1` = full sphere.
    pub y_min: f64,
}

/// `configs/stages/*.toml`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StageFile {
    name: String,
    #[serde(default)]
    description: Option<String>,
    layout: LayoutSpec,
    /// Directions below this elevation (degrees above the horizon) belong to no LED.
    #[serde(default)]
    min_elevation_deg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum LayoutSpec {
    Fibonacci {
        count: usize,
    },
    File {
        path: PathBuf,
        #[serde(default)]
        up: Option<String>,
    },
    List {
        directions: Vec<[f64; 3]>,
    },
}

/// Spherical Fibonacci directions on the cap `y >= y_min` ([`crate::lights::fibonacci_cap`]).
#[must_use]
pub(crate) fn fibonacci_dirs(n: usize, y_min: f64) -> Vec<DVec3> {
    crate::lights::fibonacci_cap(n, y_min)
}

/// Parses the `light_directions.txt` form (one `x y z` per line, subject → light).
///
/// # Errors
/// A line that is not three finite numbers, or a zero vector, names the file and line.
pub fn parse_light_directions(text: &str, file: &Path, z_up: bool) -> Result<Vec<DVec3>, SimError> {
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let bad = |why: &str| SimError::Parse {
            file: file.to_path_buf(),
            line: ln + 1,
            message: format!("{why}: expected `x y z` (direction from subject toward the light)"),
        };
        let vals: Vec<f64> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .map(str::parse::<f64>)
            .collect::<Result<_, _>>()
            .map_err(|_| bad("not a number"))?;
        if vals.len() != 3 || vals.iter().any(|v| !v.is_finite()) {
            return Err(bad(&format!("{} values", vals.len())));
        }
        let mut d = DVec3::new(vals[0], vals[1], vals[2]);
        if d.length() < 1e-12 {
            return Err(bad("zero vector"));
        }
        if z_up {
            d = DVec3::new(d.x, d.z, -d.y);
        }
        out.push(d.normalize());
    }
    if out.is_empty() {
        return Err(SimError::Parse {
            file: file.to_path_buf(),
            line: 0,
            message: "no directions in file".into(),
        });
    }
    Ok(out)
}

/// Index of the direction in `dirs` nearest to `d` (largest dot product).
#[inline]
#[must_use]
pub fn nearest(dirs: &[DVec3], d: DVec3) -> usize {
    let mut best = 0;
    let mut bd = f64::NEG_INFINITY;
    for (j, l) in dirs.iter().enumerate() {
        let c = l.dot(d);
        if c > bd {
            bd = c;
            best = j;
        }
    }
    best
}

impl Stage {
    /// A stage from directions (normalised here); cells are measured on the lat-long grid.
    ///
    /// # Panics
    /// If `dirs` is empty.
    #[must_use]
    pub(crate) fn from_dirs(name: &str, dirs: Vec<DVec3>, y_min: f64) -> Self {
        assert!(!dirs.is_empty(), "a stage needs at least one LED");
        let dirs: Vec<DVec3> = dirs.into_iter().map(|d| d.normalize()).collect();
        let n = dirs.len();
        // Rows in fixed blocks, summed in block order: the same bits whatever the thread count
        // (a rayon fold/reduce splits work by load, and float addition is not associative; the
        // joint fit's plan must be byte-identical between runs).
        let solid_angles = ordered_row_sum(CELL_GRID_H, n, |r, acc: &mut [f64]| {
            let sa = pixel_solid_angle(CELL_GRID_W, CELL_GRID_H, r);
            for c in 0..CELL_GRID_W {
                let d = pixel_dir(CELL_GRID_W, CELL_GRID_H, r, c);
                if d.y < y_min {
                    continue;
                }
                acc[nearest(&dirs, d)] += sa;
            }
        });
        Self {
            name: name.to_string(),
            dirs,
            solid_angles,
            y_min,
        }
    }

    /// The spherical Fibonacci stage with `n` LEDs on the full sphere.
    #[must_use]
    pub fn fibonacci(n: usize) -> Self {
        Self::from_dirs(&format!("fibonacci{n}"), fibonacci_dirs(n, -1.0), -1.0)
    }

    /// Number of LEDs.
    #[must_use]
    pub fn len(&self) -> usize {
        self.dirs.len()
    }

    /// True if the stage has no LEDs (never, for a constructed stage).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.dirs.is_empty()
    }

    /// Total covered solid angle (sum of the cells).
    #[must_use]
    pub fn covered_solid_angle(&self) -> f64 {
        self.solid_angles.iter().sum()
    }

    /// Loads `configs/stages/*.toml`; a `file` layout's path is relative to the TOML file.
    ///
    /// # Errors
    /// Unreadable files, TOML errors (with the key location) and malformed direction files.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// Parses a stage TOML; `path` names it in errors and anchors relative direction files.
    ///
    /// # Errors
    /// See [`Stage::load`].
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, SimError> {
        let f: StageFile = toml::from_str(text).map_err(|e| SimError::toml(path, text, e))?;
        let _ = f.description;
        let y_min = f.min_elevation_deg.map_or(-1.0, |e| e.to_radians().sin());
        let dirs = match f.layout {
            LayoutSpec::Fibonacci { count } => {
                if !(1..=MAX_LEDS).contains(&count) {
                    return Err(SimError::invalid(
                        path,
                        "layout.count",
                        &format!("{count}: allowed range is 1..={MAX_LEDS} LEDs"),
                    ));
                }
                fibonacci_dirs(count, y_min)
            }
            LayoutSpec::File { path: rel, up } => {
                let z_up = match up.as_deref() {
                    None | Some("+y") => false,
                    Some("+z") => true,
                    Some(o) => {
                        return Err(SimError::invalid(
                            path,
                            "layout.up",
                            &format!("`{o}`: use \"+y\" (default) or \"+z\""),
                        ))
                    }
                };
                let full = path.parent().unwrap_or(Path::new(".")).join(rel);
                let text = std::fs::read_to_string(&full).map_err(|e| SimError::io(&full, e))?;
                parse_light_directions(&text, &full, z_up)?
            }
            LayoutSpec::List { directions } => {
                if directions.is_empty() {
                    return Err(SimError::invalid(path, "layout.directions", "is empty"));
                }
                let mut v = Vec::new();
                for (i, d) in directions.iter().enumerate() {
                    let d = DVec3::from_array(*d);
                    if !d.is_finite() || d.length() < 1e-12 {
                        return Err(SimError::invalid(
                            path,
                            &format!("layout.directions[{i}]"),
                            "must be a finite non-zero vector",
                        ));
                    }
                    v.push(d);
                }
                v
            }
        };
        Ok(Self::from_dirs(&f.name, dirs, y_min))
    }

    /// Integrates an EM into LED intensities: LED `j` gets `∫ over its cell L(ω) dω` (RGB), the sum of
    /// radiance × pixel solid angle over the EM pixels whose centre is nearest to LED `j`. EM pixels
    /// outside the covered region contribute nothing. Applying these intensities to the OLAT stack is
    /// the ground-truth image-based relighting with this stage's lights.
    #[must_use]
    pub fn integrate_env(&self, env: &EnvMap) -> Vec<[f64; 3]> {
        let (w, h) = (env.width(), env.height());
        let n = self.len();
        let flat = ordered_row_sum(h, 3 * n, |r, acc: &mut [f64]| {
            let sa = pixel_solid_angle(w, h, r);
            for c in 0..w {
                let d = pixel_dir(w, h, r, c);
                if d.y < self.y_min {
                    continue;
                }
                let p = env.get(r, c);
                let j = 3 * nearest(&self.dirs, d);
                for k in 0..3 {
                    acc[j + k] += f64::from(p[k]) * sa;
                }
            }
        });
        flat.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect()
    }

    /// Writes the directions in the `light_directions.txt` form.
    #[must_use]
    pub fn to_light_directions(&self) -> String {
        let mut s =
            String::from("# x y z: unit direction from the subject toward each light (+Y up)\n");
        for d in &self.dirs {
            s.push_str(&format!("{:.9} {:.9} {:.9}\n", d.x, d.y, d.z));
        }
        s
    }
}

/// Rows per block of [`ordered_row_sum`].
const ROW_BLOCK: usize = 8;

/// `Σ_r row(r)` of `len`-vectors over `rows` rows: blocks of [`ROW_BLOCK`] rows in parallel, each
/// summed in row order, then the blocks summed in block order, so the result is bit-identical
/// for any thread count.
fn ordered_row_sum(rows: usize, len: usize, row: impl Fn(usize, &mut [f64]) + Sync) -> Vec<f64> {
    let blocks: Vec<Vec<f64>> = (0..rows.div_ceil(ROW_BLOCK))
        .into_par_iter()
        .map(|b| {
            let mut acc = vec![0.0f64; len];
            for r in b * ROW_BLOCK..((b + 1) * ROW_BLOCK).min(rows) {
                row(r, &mut acc);
            }
            acc
        })
        .collect();
    let mut out = vec![0.0f64; len];
    for blk in blocks {
        out.iter_mut().zip(blk).for_each(|(x, y)| *x += y);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn octahedron_cells_are_exact_sixths() {
        let dirs = vec![
            DVec3::X,
            -DVec3::X,
            DVec3::Y,
            -DVec3::Y,
            DVec3::Z,
            -DVec3::Z,
        ];
        let s = Stage::from_dirs("octa", dirs, -1.0);
        for &a in &s.solid_angles {
            assert!((a - 4.0 * PI / 6.0).abs() / (4.0 * PI / 6.0) < 5e-3, "{a}");
        }
    }
}
