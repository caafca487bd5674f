//! Factorisation of an EM into low-order SH plus local lights (paper §3), and the linear
//! least-squares problems the weight fit solves, in three objective spaces.
//!
//! A [`Basis`] holds everything that depends only on the lighting basis and the working resolution
//! (SH values per pixel, each light's normalised profile, the residual-to-light assignment, and the
//! prefilter matrices with the basis already filtered), so that factorising a new EM — or the same
//! EM at a new time step — is a few passes over the working-resolution pixels.
//!
//! Energies. The residual `max(EM − SH, 0)` is split between the lights: pixel `p` gives light `i`
//! the fraction `G_i(d_p) / Σ_j G_j(d_p)` of its power (a soft Voronoi partition, computed in log
//! space). So the light energies `c_i` (RGB, power) sum exactly to the residual's power, and the
//! unoptimised combination (all weights 1) has the EM's power. The paper's inner product
//! `c_i = β_i · y` instead scales with each lobe's area and double counts where lobes overlap.

use crate::envmap::{luminance64, pixel_dir, pixel_solid_angle, EnvMap};
use crate::lights::{grid_profile, LocalLight};
use crate::sh::{num_coeffs, ShGrid};
use glam::DVec3;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The space in which the fit's objective (and an error) is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Space {
    /// The EM's pixels (solid-angle-weighted luminance): the paper's measure.
    Em,
    /// The EM as a diffuse surface sees it: irradiance (clamped cosine), at fixed directions.
    Diffuse,
    /// The EM as a glossy surface sees it: a normalised Phong lobe of exponent 32.
    Glossy,
}

impl Space {
    pub const ALL: [Space; 3] = [Space::Em, Space::Diffuse, Space::Glossy];

    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Space::Em => "em",
            Space::Diffuse => "diffuse",
            Space::Glossy => "glossy",
        }
    }

    #[must_use]
    pub fn parse(s: &str) -> Option<Space> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }
}

/// Phong exponent of the glossy prefilter.
pub(crate) const GLOSSY_EXPONENT: f64 = 32.0;
/// Number of directions at which prefiltered EMs are compared (Fibonacci sphere).
pub(crate) const PREFILTER_DIRECTIONS: usize = 256;

/// A prefilter: a kernel evaluated at fixed directions; `matrix[j, p] = k(d_j · ω_p) Ω_p`.
#[derive(Debug)]
pub struct Prefilter {
    pub space: Space,
    pub dirs: Vec<DVec3>,
    pub matrix: DMatrix<f64>,
}

impl Prefilter {
    #[must_use]
    pub fn new(space: Space, dirs: &[DVec3], omega: &[f64], ndirs: usize) -> Self {
        let targets = crate::lights::sphere_layout(ndirs);
        let kernel = |c: f64| -> f64 {
            match space {
                Space::Em => unreachable!("the EM space has no prefilter"),
                Space::Diffuse => c.max(0.0) / std::f64::consts::PI,
                Space::Glossy => {
                    (GLOSSY_EXPONENT + 1.0) / (2.0 * std::f64::consts::PI)
                        * c.max(0.0).powf(GLOSSY_EXPONENT)
                }
            }
        };
        let p = dirs.len();
        let mut m = DMatrix::<f64>::zeros(ndirs, p);
        for (j, t) in targets.iter().enumerate() {
            for (q, d) in dirs.iter().enumerate() {
                m[(j, q)] = kernel(t.dot(*d)) * omega[q];
            }
        }
        Self {
            space,
            dirs: targets,
            matrix: m,
        }
    }
}

/// What the basis is made of.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasisConfig {
    /// SH order of the global part (`None`: local lights only).
    pub sh_order: Option<usize>,
    pub lights: Vec<LocalLight>,
}

impl BasisConfig {
    /// Number of lighting conditions (photographs): `m + n`.
    #[must_use]
    pub fn budget(&self) -> usize {
        self.sh_order.map_or(0, num_coeffs) + self.lights.len()
    }

    /// Number of fitted weights: one shared by all SH, one per light.
    #[must_use]
    pub fn num_weights(&self) -> usize {
        usize::from(self.sh_order.is_some()) + self.lights.len()
    }
}

/// The EM-independent, precomputed side of a factorisation at one working resolution.
#[derive(Debug)]
pub struct Basis {
    pub config: BasisConfig,
    pub width: usize,
    pub height: usize,
    pub dirs: Vec<DVec3>,
    pub omega: Vec<f64>,
    pub sh: Option<ShGrid>,
    /// `profiles[i][p]`: light `i`'s radiance per unit power at pixel `p` (`Σ_p prof Ω = 1`).
    pub profiles: Vec<Vec<f64>>,
    /// `assign[p * n + i]`: the fraction of pixel `p`'s residual that light `i` takes.
    pub assign: Vec<f64>,
    /// Prefilters (diffuse, glossy) with the basis already filtered.
    pub filtered: Vec<FilteredBasis>,
}

/// A prefilter and the basis seen through it.
#[derive(Debug)]
pub struct FilteredBasis {
    pub filter: Arc<Prefilter>,
    /// `M × nc`: filtered SH basis functions.
    pub sh: DMatrix<f64>,
    /// `M × n`: filtered light profiles.
    pub lights: DMatrix<f64>,
}

/// Prefilters are shared between bases of the same working resolution.
fn shared_prefilter(
    space: Space,
    w: usize,
    h: usize,
    dirs: &[DVec3],
    omega: &[f64],
) -> Arc<Prefilter> {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static CACHE: OnceLock<Mutex<HashMap<(Space, usize, usize), Arc<Prefilter>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    let mut g = cache.lock().unwrap_or_else(|e| e.into_inner());
    g.entry((space, w, h))
        .or_insert_with(|| Arc::new(Prefilter::new(space, dirs, omega, PREFILTER_DIRECTIONS)))
        .clone()
}

impl Basis {
    /// Precomputes the basis at working resolution `w`×`h`.
    ///
    /// # Panics
    /// If the basis is empty (no SH and no lights) or a dimension is zero.
    #[must_use]
    pub fn new(config: BasisConfig, w: usize, h: usize) -> Self {
        assert!(
            config.num_weights() > 0,
            "a basis needs SH or at least one light"
        );
        assert!(w > 0 && h > 0);
        let mut dirs = Vec::with_capacity(w * h);
        let mut omega = Vec::with_capacity(w * h);
        for r in 0..h {
            let s = pixel_solid_angle(w, h, r);
            for c in 0..w {
                dirs.push(pixel_dir(w, h, r, c));
                omega.push(s);
            }
        }
        let sh = config.sh_order.map(|o| ShGrid::new(w, h, o));
        let profiles: Vec<Vec<f64>> = config
            .lights
            .iter()
            .map(|l| grid_profile(l, &dirs, &omega))
            .collect();
        let n = config.lights.len();
        let mut assign = vec![0.0; w * h * n];
        if n > 0 {
            for (p, d) in dirs.iter().enumerate() {
                let logs: Vec<f64> = config.lights.iter().map(|l| l.log_eval(*d)).collect();
                let lse = crate::lights::log_sum_exp(logs.iter().copied());
                if lse.is_finite() {
                    for i in 0..n {
                        assign[p * n + i] = (logs[i] - lse).exp();
                    }
                } else {
                    // Only point lights, none exactly here: nearest light.
                    let best = (0..n)
                        .max_by(|&a, &b| {
                            d.dot(config.lights[a].dir)
                                .total_cmp(&d.dot(config.lights[b].dir))
                        })
                        .unwrap_or(0);
                    assign[p * n + best] = 1.0;
                }
            }
        }
        let mut filtered = Vec::new();
        for space in [Space::Diffuse, Space::Glossy] {
            let filter = shared_prefilter(space, w, h, &dirs, &omega);
            let shm = match &sh {
                Some(g) => {
                    let nc = g.nc();
                    let b = DMatrix::from_fn(w * h, nc, |p, k| g.basis[p * nc + k]);
                    // F already carries Ω.
                    &filter.matrix * b
                }
                None => DMatrix::zeros(filter.dirs.len(), 0),
            };
            let prof = DMatrix::from_fn(w * h, n, |p, i| profiles[i][p]);
            let lights = &filter.matrix * prof;
            filtered.push(FilteredBasis {
                filter,
                sh: shm,
                lights,
            });
        }
        Self {
            config,
            width: w,
            height: h,
            dirs,
            omega,
            sh,
            profiles,
            assign,
            filtered,
        }
    }

    /// Number of weights `K`.
    #[must_use]
    pub fn k(&self) -> usize {
        self.config.num_weights()
    }

    /// Factorises an EM (any resolution; it is downsampled to the working resolution here).
    #[must_use]
    pub fn factorize(&self, em: &EnvMap) -> Factorization {
        let t0 = std::time::Instant::now();
        let work = if em.width() == self.width && em.height() == self.height {
            std::borrow::Cow::Borrowed(em)
        } else {
            std::borrow::Cow::Owned(em.downsample(self.width, self.height))
        };
        let t_down = t0.elapsed();
        self.factorize_working(&work, t_down)
    }

    /// Factorises an EM already at the working resolution.
    ///
    /// # Panics
    /// If the EM is not at the working resolution.
    #[must_use]
    pub(crate) fn factorize_working(
        &self,
        em: &EnvMap,
        t_down: std::time::Duration,
    ) -> Factorization {
        assert_eq!((em.width(), em.height()), (self.width, self.height));
        let t0 = std::time::Instant::now();
        let sh = self.sh.as_ref().map(|g| g.project(em)).unwrap_or_default();
        let t_proj = t0.elapsed();
        let mut f = self.factorize_with_sh(em, sh);
        f.timings = FactorTimings {
            downsample: t_down,
            project: t_proj,
            residual: f.timings.residual,
        };
        f
    }

    /// Factorises a working-resolution EM whose SH coefficients are already known (e.g. rotated
    /// analytically): reconstruction, residual and the light energies.
    ///
    /// # Panics
    /// If the EM is not at the working resolution.
    #[must_use]
    pub fn factorize_with_sh(&self, em: &EnvMap, sh: Vec<[f64; 3]>) -> Factorization {
        assert_eq!((em.width(), em.height()), (self.width, self.height));
        let np = self.width * self.height;
        let t_down = std::time::Duration::ZERO;
        let t_proj = std::time::Duration::ZERO;
        let recon = match &self.sh {
            Some(g) => g.reconstruct(&sh, g.order),
            None => vec![[0.0; 3]; np],
        };
        let t1 = std::time::Instant::now();
        let n = self.config.lights.len();
        let mut energies = vec![[0.0f64; 3]; n];
        let px = em.pixels();
        for p in 0..np {
            let mut res = [0.0f64; 3];
            let mut any = false;
            for ch in 0..3 {
                res[ch] = (px[p][ch] as f64 - recon[p][ch]).max(0.0);
                any |= res[ch] > 0.0;
            }
            if !any {
                continue;
            }
            let o = self.omega[p];
            for i in 0..n {
                let a = self.assign[p * n + i] * o;
                if a > 0.0 {
                    for ch in 0..3 {
                        energies[i][ch] += res[ch] * a;
                    }
                }
            }
        }
        let t_res = t1.elapsed();
        Factorization {
            sh,
            recon,
            energies,
            em_lum: em.luminance(),
            timings: FactorTimings {
                downsample: t_down,
                project: t_proj,
                residual: t_res,
            },
        }
    }

    /// The least-squares problem of the weight fit in `space` for this factorisation.
    #[must_use]
    pub fn problem(&self, f: &Factorization, space: Space) -> LsProblem {
        let k = self.k();
        let n = self.config.lights.len();
        let has_sh = self.config.sh_order.is_some();
        let lum_e: Vec<f64> = f.energies.iter().map(|e| luminance64(*e)).collect();
        match space {
            Space::Em => {
                let np = self.width * self.height;
                let mut a = DMatrix::<f64>::zeros(np, k);
                for p in 0..np {
                    let mut col = 0;
                    if has_sh {
                        a[(p, 0)] = luminance64(f.recon[p]);
                        col = 1;
                    }
                    for i in 0..n {
                        a[(p, col + i)] = lum_e[i] * self.profiles[i][p];
                    }
                }
                LsProblem {
                    a,
                    y: DVector::from_vec(f.em_lum.clone()),
                    w: DVector::from_vec(self.omega.clone()),
                }
            }
            Space::Diffuse | Space::Glossy => {
                let fb = &self.filtered[if space == Space::Diffuse { 0 } else { 1 }];
                let m = fb.filter.dirs.len();
                let mut a = DMatrix::<f64>::zeros(m, k);
                let mut col = 0;
                if has_sh {
                    let shl: Vec<f64> = f.sh.iter().map(|c| luminance64(*c)).collect();
                    let v = &fb.sh * DVector::from_vec(shl);
                    a.set_column(0, &v);
                    col = 1;
                }
                for i in 0..n {
                    let v = fb.lights.column(i) * lum_e[i];
                    a.set_column(col + i, &v);
                }
                let y = &fb.filter.matrix * DVector::from_vec(f.em_lum.clone());
                LsProblem {
                    a,
                    y,
                    w: DVector::from_element(m, 1.0 / m as f64),
                }
            }
        }
    }

    /// The approximation as an RGB EM at the working resolution, for weights `x`.
    #[must_use]
    pub fn approximation(&self, f: &Factorization, x: &[f64]) -> EnvMap {
        let np = self.width * self.height;
        let has_sh = self.config.sh_order.is_some();
        let mut data = vec![[0.0f32; 3]; np];
        for (p, o) in data.iter_mut().enumerate() {
            let mut v = [0.0f64; 3];
            let mut col = 0;
            if has_sh {
                for ch in 0..3 {
                    v[ch] += x[0] * f.recon[p][ch];
                }
                col = 1;
            }
            for (i, e) in f.energies.iter().enumerate() {
                let g = self.profiles[i][p] * x[col + i];
                for ch in 0..3 {
                    v[ch] += e[ch] * g;
                }
            }
            *o = [v[0] as f32, v[1] as f32, v[2] as f32];
        }
        EnvMap::from_pixels(self.width, self.height, data)
    }
}

/// Timings of a factorisation.
#[derive(Clone, Copy, Debug, Default)]
pub struct FactorTimings {
    pub downsample: std::time::Duration,
    pub project: std::time::Duration,
    pub residual: std::time::Duration,
}

/// An EM factorised against a [`Basis`].
#[derive(Clone, Debug)]
pub struct Factorization {
    /// The EM's SH coefficients (RGB) up to the basis order.
    pub sh: Vec<[f64; 3]>,
    /// SH reconstruction at each working pixel.
    pub recon: Vec<[f64; 3]>,
    /// RGB energy (power) of each local light.
    pub energies: Vec<[f64; 3]>,
    /// Luminance of the working-resolution EM.
    pub em_lum: Vec<f64>,
    pub timings: FactorTimings,
}

pub use crate::fit::LsProblem;
