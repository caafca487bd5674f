//! `track.bin`: the weight track's grid points as exact little-endian f64 bit patterns.
//!
//! Layout: the magic `RELUMETRACK1`, then `u64` counts (points, weights, SH coefficients,
//! energies), then per point: `t`, the weights, the SH coefficients (RGB), the light energies
//! (RGB), the rotation quaternion `[w, x, y, z]` (f64 each) and the EM index (`u64`).

use super::PlanError;
use crate::process::TrackPoint;
use std::path::Path;

const MAGIC: &[u8; 12] = b"RELUMETRACK1";

/// The bytes of `points` (every point must have the same lengths as the first).
///
/// # Panics
/// Points of different lengths (one track never has them).
#[must_use]
pub fn encode(points: &[TrackPoint]) -> Vec<u8> {
    let (nw, nsh, ne) = points.first().map_or((0, 0, 0), |p| {
        (p.weights.len(), p.sh.len(), p.energies.len())
    });
    let mut b = Vec::with_capacity(44 + points.len() * 8 * (6 + nw + 3 * (nsh + ne)));
    b.extend_from_slice(MAGIC);
    for n in [points.len(), nw, nsh, ne] {
        b.extend_from_slice(&(n as u64).to_le_bytes());
    }
    let mut f = |x: f64| b.extend_from_slice(&x.to_bits().to_le_bytes());
    for p in points {
        assert!(
            p.weights.len() == nw && p.sh.len() == nsh && p.energies.len() == ne,
            "track points of different lengths"
        );
        f(p.t);
        p.weights.iter().for_each(|&x| f(x));
        p.sh.iter().flatten().for_each(|&x| f(x));
        p.energies.iter().flatten().for_each(|&x| f(x));
        p.rotation.iter().for_each(|&x| f(x));
        f(f64::from_bits(p.em_index as u64));
    }
    b
}

/// The points of [`encode`]'s bytes.
///
/// # Errors
/// Not a track file, or a truncated one.
pub fn decode(path: &Path, b: &[u8]) -> Result<Vec<crate::process::TrackPoint>, PlanError> {
    let bad = |m: &str| PlanError::Invalid {
        path: path.to_path_buf(),
        message: m.to_string(),
    };
    if b.len() < 44 || &b[..12] != MAGIC {
        return Err(bad("not a relume track file (RELUMETRACK1)"));
    }
    let word = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
    let [n, nw, nsh, ne] = [0, 1, 2, 3].map(|k| word(12 + 8 * k) as usize);
    let per = 6 + nw + 3 * (nsh + ne);
    if n.checked_mul(per * 8).and_then(|x| x.checked_add(44)) != Some(b.len()) {
        return Err(bad(
            "track file length does not match its counts (truncated?)",
        ));
    }
    let mut pos = 44;
    let mut next = || {
        let v = word(pos);
        pos += 8;
        v
    };
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let t = f64::from_bits(next());
        let weights = (0..nw).map(|_| f64::from_bits(next())).collect();
        let mut rgb = |k: usize| -> Vec<[f64; 3]> {
            (0..k)
                .map(|_| [0; 3].map(|_| f64::from_bits(next())))
                .collect()
        };
        let sh = rgb(nsh);
        let energies = rgb(ne);
        let rotation = [0; 4].map(|_| f64::from_bits(next()));
        let em_index = next() as usize;
        out.push(TrackPoint {
            t,
            weights,
            sh,
            energies,
            rotation,
            em_index,
        });
    }
    Ok(out)
}
