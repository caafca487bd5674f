//! A tiny analytic light-stage subject for ground truth: an orthographic view (from +Z) of a
//! sphere with a Lambertian layer and a normalised Gaussian (von Mises–Fisher) gloss lobe
//! around the mirror direction, photographed under any lighting pattern by integrating the
//! pattern over a dense Fibonacci set of directions. No shadows (convex). Background is black.

use glam::DVec3;
use rayon::prelude::*;
use relume_core::lights::{sphere_layout, LocalLight};
use relume_core::relight::{BasisPhotos, Condition, PhotoData, RelightPlan};
use relume_core::sh;
use std::f64::consts::PI;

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
            dirs: sphere_layout(ndirs),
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
