//! EMs over time: rotation keyframes interpolated by quaternion slerp (nalgebra), the rotated
//! factorisation (SH rotated analytically, the residual re-sampled at rotated directions while the
//! local lights — physical LEDs — stay put), and EM sequences given as timed files.

use crate::envmap::EnvMap;
use crate::factor::{Basis, FactorTimings, Factorization};
use crate::sh::ShRotation;
use glam::{DMat3, DVec3};
use nalgebra::{Quaternion, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Errors building a rotation track.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum MotionError {
    #[error("rotation key {index}: quaternion {q:?} has zero (or non-finite) length; give a non-zero [w, x, y, z]")]
    ZeroQuaternion { index: usize, q: [f64; 4] },
    #[error("rotation key {index}: time {t} is not after the previous key's {prev}; keys must be strictly increasing")]
    Unordered { index: usize, t: f64, prev: f64 },
    #[error("rotation key {index}: axis {axis:?} has zero length")]
    ZeroAxis { index: usize, axis: [f64; 3] },
    #[error("rotation track is empty")]
    Empty,
}

/// One orientation key as written in a run config: exactly one of the forms.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RotationKey {
    /// Time in seconds.
    pub t: f64,
    /// Yaw about +Y (turning the EM to the right in the image), degrees.
    #[serde(default)]
    pub yaw_deg: Option<f64>,
    /// Euler angles in degrees, applied as yaw (Y) then pitch (X) then roll (Z): `R = Ry Rx Rz`.
    #[serde(default)]
    pub euler_deg: Option<[f64; 3]>,
    /// A quaternion `[w, x, y, z]`; it need not be unit length (it is normalised).
    #[serde(default)]
    pub quaternion: Option<[f64; 4]>,
    /// Axis and angle.
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
    #[serde(default)]
    pub angle_deg: Option<f64>,
}

/// Keyframed orientations of the EM, interpolated by slerp along the shortest arc, or a constant
/// spin about +Y (computed in closed form: no keys, so any rate and any length of run is O(1)).
#[derive(Clone, Debug)]
pub struct RotationTrack {
    keys: Vec<(f64, UnitQuaternion<f64>)>,
    /// A constant turn about +Y, degrees per second (`keys` unused then).
    spin_deg_per_s: Option<f64>,
}

/// `R = Ry(yaw) Rx(pitch) Rz(roll)`, angles in degrees.
#[must_use]
pub fn euler_deg(yaw: f64, pitch: f64, roll: f64) -> UnitQuaternion<f64> {
    let y = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw.to_radians());
    let x = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch.to_radians());
    let z = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll.to_radians());
    y * x * z
}

/// Shortest-arc slerp that is defined for every pair, antipodal ones included (`q` and `−q` are the
/// same rotation, so the sign is flipped first and the arc is at most 90° in quaternion space).
#[must_use]
pub fn slerp(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, s: f64) -> UnitQuaternion<f64> {
    let mut bq = *b.quaternion();
    if a.quaternion().dot(&bq) < 0.0 {
        bq = -bq;
    }
    let b2 = Unit::new_unchecked(bq);
    a.try_slerp(&b2, s, 1e-12).unwrap_or_else(|| {
        // (nearly) identical: normalised lerp is exact enough
        UnitQuaternion::new_normalize(a.quaternion().lerp(&bq, s))
    })
}

impl RotationTrack {
    /// A fixed orientation.
    #[must_use]
    pub fn fixed(q: UnitQuaternion<f64>) -> Self {
        Self {
            spin_deg_per_s: None,
            keys: vec![(0.0, q)],
        }
    }

    /// From keys (times strictly increasing).
    ///
    /// # Errors
    /// Empty, unordered, zero quaternions or axes.
    pub fn new(keys: &[RotationKey]) -> Result<Self, MotionError> {
        if keys.is_empty() {
            return Err(MotionError::Empty);
        }
        let mut out: Vec<(f64, UnitQuaternion<f64>)> = Vec::with_capacity(keys.len());
        for (index, k) in keys.iter().enumerate() {
            if let Some(&(prev, _)) = out.last() {
                if !(k.t > prev) {
                    return Err(MotionError::Unordered {
                        index,
                        t: k.t,
                        prev,
                    });
                }
            }
            let mut q = UnitQuaternion::identity();
            if let Some(y) = k.yaw_deg {
                q = euler_deg(y, 0.0, 0.0) * q;
            }
            if let Some(e) = k.euler_deg {
                q = euler_deg(e[0], e[1], e[2]) * q;
            }
            if let Some(qq) = k.quaternion {
                // Divide by the largest component first: any finite, non-zero scale is the same
                // rotation, even one whose squared norm over- or underflows f64.
                let big = qq.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                let raw = Quaternion::new(qq[0], qq[1], qq[2], qq[3]) / big;
                let n = raw.norm();
                if !(big > 0.0) || !big.is_finite() || !n.is_finite() {
                    return Err(MotionError::ZeroQuaternion { index, q: qq });
                }
                q = UnitQuaternion::new_normalize(raw) * q;
            }
            if let Some(ax) = k.axis {
                let v = Vector3::new(ax[0], ax[1], ax[2]);
                if !(v.norm() > 1e-300) {
                    return Err(MotionError::ZeroAxis { index, axis: ax });
                }
                q = UnitQuaternion::from_axis_angle(
                    &Unit::new_normalize(v),
                    k.angle_deg.unwrap_or(0.0).to_radians(),
                ) * q;
            }
            out.push((k.t, q));
        }
        Ok(Self {
            keys: out,
            spin_deg_per_s: None,
        })
    }

    /// A constant-speed turn about +Y: `deg_per_s` degrees per second, `Ry(deg_per_s · t)`, for
    /// any `t` (it used to make a key every 90° of the whole run, so a fast spin over a
    /// long span asked for billions of keys).
    #[must_use]
    pub fn spin(deg_per_s: f64) -> Self {
        Self {
            keys: vec![(0.0, UnitQuaternion::identity())],
            spin_deg_per_s: Some(deg_per_s),
        }
    }

    /// [`RotationTrack::spin`] (the duration is no longer needed).
    #[must_use]
    pub fn spin_y(deg_per_s: f64, _duration: f64) -> Self {
        Self::spin(deg_per_s)
    }

    /// The orientation at time `t` (held before the first and after the last key).
    #[must_use]
    pub fn at(&self, t: f64) -> UnitQuaternion<f64> {
        if let Some(r) = self.spin_deg_per_s {
            // Reduced to one turn first, so a long run keeps full precision in the angle.
            return euler_deg((r * t) % 360.0, 0.0, 0.0);
        }
        let k = &self.keys;
        if t <= k[0].0 || k.len() == 1 {
            return k[0].1;
        }
        if t >= k[k.len() - 1].0 {
            return k[k.len() - 1].1;
        }
        let i = k.partition_point(|(kt, _)| *kt <= t) - 1;
        let (t0, q0) = k[i];
        let (t1, q1) = k[i + 1];
        slerp(&q0, &q1, (t - t0) / (t1 - t0))
    }
}

/// A nalgebra rotation as a glam matrix.
#[must_use]
pub fn to_mat3(q: &UnitQuaternion<f64>) -> DMat3 {
    let m = q.to_rotation_matrix();
    let m = m.matrix();
    DMat3::from_cols(
        DVec3::new(m[(0, 0)], m[(1, 0)], m[(2, 0)]),
        DVec3::new(m[(0, 1)], m[(1, 1)], m[(2, 1)]),
        DVec3::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]),
    )
}

/// Supersampling per axis used when re-sampling a rotated EM onto the working grid.
pub(crate) const RESAMPLE_SS: usize = 4;

/// An EM prepared for rotated factorisations: its SH coefficients (unrotated) and an area-averaged
/// copy at `RESAMPLE_SS`× the working resolution from which the residual is re-sampled.
pub struct RotatingEm {
    pub sh: Vec<[f64; 3]>,
    pub fine: EnvMap,
}

impl RotatingEm {
    /// Prepares `em` for `basis`.
    #[must_use]
    pub fn new(basis: &Basis, em: &EnvMap) -> Self {
        let fine = em.downsample(basis.width * RESAMPLE_SS, basis.height * RESAMPLE_SS);
        let work = fine.downsample(basis.width, basis.height);
        let sh = basis
            .sh
            .as_ref()
            .map(|g| g.project(&work))
            .unwrap_or_default();
        Self { sh, fine }
    }

    /// The EM rotated by `rot` (`out(d) = em(R⁻¹ d)`), at the working resolution: each working pixel
    /// averages `RESAMPLE_SS²` bilinear samples of the fine copy.
    #[must_use]
    pub fn resample(&self, basis: &Basis, rot: &DMat3) -> EnvMap {
        match self.yaw_shift(basis, rot) {
            Some(shift) => self.resample_yaw(basis, shift),
            None => self.resample_general(basis, rot),
        }
    }

    /// For a rotation about +Y only (every entry of the Y row and column other than `M_yy` within
    /// 1e-12 of 0, as a yaw quaternion gives), the lookup column offset, in fine-map pixels, `[0, W_fine)`:
    /// such a rotation keeps each direction's `theta` and adds a constant to its `phi`, so the
    /// supersamples of [`resample`](Self::resample), which sit on the fine map's pixel centres,
    /// move along their rows by the same fraction of a pixel. `None` for any other rotation, or
    /// a fine map that is not `RESAMPLE_SS`× the working grid.
    fn yaw_shift(&self, basis: &Basis, rot: &DMat3) -> Option<f64> {
        // Off-axis entries below 1e-12 tilt a direction by under 1e-12 rad, under 1e-9 of a fine
        // row at any working size this runs at, which moves no f32 lerp by an ulp.
        let m = rot;
        let tol = 1e-12;
        let yaw_only = [m.x_axis.y, m.z_axis.y, m.y_axis.x, m.y_axis.z]
            .iter()
            .all(|v| v.abs() <= tol);
        if !yaw_only
            || (m.y_axis.y - 1.0).abs() > tol
            || self.fine.width() != basis.width * RESAMPLE_SS
            || self.fine.height() != basis.height * RESAMPLE_SS
        {
            return None;
        }
        // The phi the general path looks up for phi = 0 on the horizon is the offset.
        let d = rot.transpose() * crate::envmap::angles_to_dir(std::f64::consts::FRAC_PI_2, 0.0);
        let (_, dphi) = crate::envmap::dir_to_angles(d);
        let wf = self.fine.width() as f64;
        Some((dphi / (2.0 * std::f64::consts::PI) * wf).rem_euclid(wf))
    }

    /// [`resample`](Self::resample) for a yaw: each supersample is a linear interpolation along its
    /// fine-map row with one fraction for the whole map (the general path's bilinear lookup with
    /// `fy = 0`), so no trigonometry per sample. Equal to the general path to a few f32 ulps
    /// (tested).
    fn resample_yaw(&self, basis: &Basis, shift: f64) -> EnvMap {
        let (w, h) = (basis.width, basis.height);
        let ss = RESAMPLE_SS;
        let wf = self.fine.width();
        let whole = shift.floor();
        let fx = (shift - whole) as f32;
        let off = whole as usize % wf;
        let mut data = Vec::with_capacity(w * h);
        let mut row_vals = vec![[0.0f32; 3]; wf];
        let mut acc_row = vec![[0.0f64; 3]; w];
        for r in 0..h {
            acc_row.iter_mut().for_each(|a| *a = [0.0; 3]);
            let mut wsum_row = 0.0;
            for sr in 0..ss {
                let theta =
                    std::f64::consts::PI * (r as f64 + (sr as f64 + 0.5) / ss as f64) / h as f64;
                // Row weight: sin(theta) of the supersample row, as in the general path.
                let wt = theta.sin();
                let fr = r * ss + sr;
                for (j, v) in row_vals.iter_mut().enumerate() {
                    let c0 = (j + off) % wf;
                    let c1 = (c0 + 1) % wf;
                    let (p0, p1) = (self.fine.get(fr, c0), self.fine.get(fr, c1));
                    for k in 0..3 {
                        v[k] = p0[k] + (p1[k] - p0[k]) * fx;
                    }
                }
                for (c, a) in acc_row.iter_mut().enumerate() {
                    for v in &row_vals[c * ss..(c + 1) * ss] {
                        for k in 0..3 {
                            a[k] += v[k] as f64 * wt;
                        }
                    }
                }
                wsum_row += wt * ss as f64;
            }
            for a in &acc_row {
                data.push([
                    (a[0] / wsum_row) as f32,
                    (a[1] / wsum_row) as f32,
                    (a[2] / wsum_row) as f32,
                ]);
            }
        }
        EnvMap::from_pixels(w, h, data)
    }

    /// [`resample`](Self::resample) for any rotation: a bilinear lookup of every supersample's
    /// rotated direction.
    fn resample_general(&self, basis: &Basis, rot: &DMat3) -> EnvMap {
        let (w, h) = (basis.width, basis.height);
        let inv = rot.transpose();
        let ss = RESAMPLE_SS;
        let mut data = Vec::with_capacity(w * h);
        for r in 0..h {
            for c in 0..w {
                let mut acc = [0.0f64; 3];
                let mut wsum = 0.0;
                for sr in 0..ss {
                    let theta = std::f64::consts::PI * (r as f64 + (sr as f64 + 0.5) / ss as f64)
                        / h as f64;
                    let wt = theta.sin();
                    for sc in 0..ss {
                        let phi =
                            2.0 * std::f64::consts::PI * (c as f64 + (sc as f64 + 0.5) / ss as f64)
                                / w as f64;
                        let d = crate::envmap::angles_to_dir(theta, phi);
                        let v = self.fine.lookup_bilinear(inv * d);
                        for ch in 0..3 {
                            acc[ch] += v[ch] as f64 * wt;
                        }
                        wsum += wt;
                    }
                }
                data.push([
                    (acc[0] / wsum) as f32,
                    (acc[1] / wsum) as f32,
                    (acc[2] / wsum) as f32,
                ]);
            }
        }
        EnvMap::from_pixels(w, h, data)
    }

    /// Factorises the EM rotated by `rot`: SH rotated analytically, residual from the re-sampled map.
    #[must_use]
    pub fn factorize(&self, basis: &Basis, rot: &DMat3) -> Factorization {
        let t0 = std::time::Instant::now();
        let work = self.resample(basis, rot);
        let t_down = t0.elapsed();
        let sh = match &basis.sh {
            Some(g) => ShRotation::new(rot, g.order).apply(&self.sh),
            None => Vec::new(),
        };
        let mut f = basis.factorize_with_sh(&work, sh);
        f.timings = FactorTimings {
            downsample: t_down,
            ..f.timings
        };
        f
    }
}

/// The timing of a time-varying EM given as files with timestamps: the map in force at `t` is the
/// last one whose time is `<= t` (sample and hold; a cut stays a cut). The maps themselves are held
/// by the caller, indexed like `times`.
#[derive(Clone, Debug)]
pub struct EmSequence {
    pub times: Vec<f64>,
}

impl EmSequence {
    /// The index of the map in force at `t`.
    #[must_use]
    pub fn index_at(&self, t: f64) -> usize {
        self.times.partition_point(|&x| x <= t).saturating_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factor::{Basis, BasisConfig};

    /// The yaw path against the general path (which it replaces for yaw-only rotations): equal to
    /// a few f32 ulps of the map's largest value (both interpolate in f32; the general path's
    /// trigonometric round trip can put a supersample 1e-13 px to the other side of a pixel
    /// centre, which changes a lerp by at most one ulp), for yaws on and between pixel centres,
    /// with and without a spin track's quaternion round trip. Other rotations keep the general path.
    #[test]
    fn the_yaw_resample_matches_the_general_resample() {
        let em = EnvMap::from_fn(512, 256, |d| {
            let s = (d.dot(DVec3::new(0.3, 0.5, -0.8).normalize()) - 1.0) / 0.01;
            let sky = 0.5 + 0.5 * d.y.max(0.0) + 0.2 * (7.0 * d.x).sin() * d.z;
            [
                (sky + 40.0 * s.exp()) as f32,
                (sky * 0.8) as f32,
                (sky + 20.0 * s.exp()) as f32,
            ]
        });
        let basis = Basis::new(
            BasisConfig {
                sh_order: Some(2),
                lights: crate::lights::default_lights(11, 12.0),
            },
            64,
            32,
        );
        let rem = RotatingEm::new(&basis, &em);
        let peak = rem
            .fine
            .pixels()
            .iter()
            .flatten()
            .fold(0.0f32, |a, &v| a.max(v.abs()));
        let track = RotationTrack::spin_y(30.0, 1.0);
        let mut rots: Vec<DMat3> = [0.0, 1e-9, 0.7, 90.0, 179.3, 359.99]
            .iter()
            .map(|&deg: &f64| DMat3::from_rotation_y(deg.to_radians()))
            .collect();
        rots.extend((0..7).map(|i| to_mat3(&track.at(0.137 * i as f64))));
        for rot in &rots {
            assert!(rem.yaw_shift(&basis, rot).is_some(), "{rot:?} is a yaw");
            let fast = rem.resample(&basis, rot);
            let slow = rem.resample_general(&basis, rot);
            let worst = fast
                .pixels()
                .iter()
                .zip(slow.pixels())
                .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
                .fold(0.0f32, f32::max);
            assert!(
                worst <= 8.0 * f32::EPSILON * peak,
                "{rot:?}: {worst} vs peak {peak}"
            );
        }
        let tilted = to_mat3(&euler_deg(30.0, 12.0, 0.0));
        assert!(rem.yaw_shift(&basis, &tilted).is_none());
    }
}
