//! Report section 5, precision of the basis photographs: f32, f16 and 16-bit integers with a
//! per-photograph scale and offset ([`U16Photos`], a report-local kernel), their error against an
//! f64 relight and against the ground truth, frame time and bandwidth.

use super::common::{kernel_size, plot, series, synthetic, to_image, work_ems, RelitBasis, WORK};
use super::{mean, num, time_ms, Ctx, Section, Table};
use crate::factor::Space;
use crate::lights::default_lights;
use crate::method::DEFAULT_WIDTH_DEG;
use crate::relight::{relight, relight_reference, BasisPhotos, PhotoData};
use crate::sim::image::{relative_rmse, Image};
use anyhow::Context;
use rayon::prelude::*;

/// 16-bit integer photographs with a per-photograph scale and offset (`v ≈ offset + scale · q`).
pub struct U16Photos {
    pub width: usize,
    pub height: usize,
    pub photos: Vec<(Vec<u16>, f32, f32)>,
}

impl U16Photos {
    /// Quantises f32 photographs.
    #[must_use]
    pub fn quantize(p: &BasisPhotos) -> Self {
        let photos = p
            .photos
            .iter()
            .map(|ph| {
                let v: Vec<f32> = match ph {
                    PhotoData::F32(v) => v.clone(),
                    PhotoData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
                };
                let lo = v.iter().copied().fold(f32::INFINITY, f32::min).min(0.0);
                let hi = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let scale = if hi > lo { (hi - lo) / 65535.0 } else { 1.0 };
                let q = v
                    .iter()
                    .map(|&x| ((x - lo) / scale).round().clamp(0.0, 65535.0) as u16)
                    .collect();
                (q, scale, lo)
            })
            .collect();
        Self {
            width: p.width,
            height: p.height,
            photos,
        }
    }

    /// Bytes read by one relight.
    #[must_use]
    pub fn bytes(&self) -> usize {
        self.photos.iter().map(|p| p.0.len() * 2).sum()
    }

    /// `out = Σ_k c_k (offset_k + scale_k q_k)`, data-parallel over pixel chunks (the same chunking
    /// as the core's kernel; a report-local kernel — the core has no integer path).
    pub fn relight(&self, coefs: &[[f32; 3]], out: &mut [f32]) {
        const CH: usize = 4096 * 3;
        let pre: Vec<([f32; 3], [f32; 3])> = self
            .photos
            .iter()
            .zip(coefs)
            .map(|((_, s, o), c)| {
                (
                    [c[0] * s, c[1] * s, c[2] * s],
                    [c[0] * o, c[1] * o, c[2] * o],
                )
            })
            .collect();
        let konst: [f32; 3] = pre.iter().fold([0.0; 3], |a, (_, k)| {
            [a[0] + k[0], a[1] + k[1], a[2] + k[2]]
        });
        out.par_chunks_mut(CH).enumerate().for_each(|(ci, o)| {
            for px in o.chunks_exact_mut(3) {
                px.copy_from_slice(&konst);
            }
            let off = ci * CH;
            for ((q, _, _), (c, _)) in self.photos.iter().zip(&pre) {
                let x = &q[off..off + o.len()];
                for (px, xs) in o.chunks_exact_mut(3).zip(x.chunks_exact(3)) {
                    px[0] += c[0] * f32::from(xs[0]);
                    px[1] += c[1] * f32::from(xs[1]);
                    px[2] += c[2] * f32::from(xs[2]);
                }
            }
        });
    }
}

/// 5. Precision of the basis photographs.
///
/// # Errors
/// f16 overflow or kernel errors.
pub fn precision(ctx: &Ctx) -> anyhow::Result<Section> {
    let (w, h, n) = kernel_size(ctx);
    let mut sec = Section::new(
        "5. Precision of the basis photographs",
        &format!("9+11 photographs of the scene stored as f32, f16 (the core's kernel) and 16-bit integers with a per-photograph scale and offset (a report-local kernel). `err vs f64` = relative RMSE of the relit scene against an f64 relight of the f32 photographs (mean over EMs); `relit vs GT` against the ground truth. Frame time, bandwidth and memory on synthetic photographs at {w}×{h}, N = {n}."),
    );
    let rb = RelitBasis::new(ctx, Some(2), default_lights(11, DEFAULT_WIDTH_DEG), WORK)?;
    let p16 = rb.photos.to_f16().context("f16 basis")?;
    let pu = U16Photos::quantize(&rb.photos);
    let works = work_ems(ctx);
    let mut err = [vec![], vec![], vec![]];
    let mut gte = [vec![], vec![], vec![]];
    for ((_, em), wm) in ctx.ems.iter().zip(&works) {
        let (f, x) = RelitBasis::fit_with(&rb.basis, wm, Space::Glossy);
        let c = rb.coefs(&f, &x);
        let r64 = relight_reference(&rb.photos, &c);
        let reference = Image {
            width: rb.photos.width,
            height: rb.photos.height,
            data: r64
                .chunks_exact(3)
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect(),
        };
        let i32_ = rb.image_with(&rb.photos, &c)?;
        let i16_ = rb.image_with(&p16, &c)?;
        let mut o = vec![0.0f32; rb.photos.width * rb.photos.height * 3];
        pu.relight(&c, &mut o);
        let iu = to_image(rb.photos.width, rb.photos.height, &o);
        // The f64 reference itself, compared exactly in f64 for f32 (f32 rounding of the reference
        // would otherwise dominate the f32 error).
        let rel64 = |img: &Image| -> f64 {
            let (mut a, mut b) = (0.0f64, 0.0f64);
            for (p, q) in img.data.iter().flatten().zip(&r64) {
                a += (f64::from(*p) - q) * (f64::from(*p) - q);
                b += q * q;
            }
            if b > 0.0 {
                (a / b).sqrt()
            } else {
                a.sqrt()
            }
        };
        let gt = ctx.ground_truth(em);
        for (i, img) in [&i32_, &i16_, &iu].into_iter().enumerate() {
            err[i].push(rel64(img));
            gte[i].push(relative_rmse(img, &gt));
        }
        let _ = reference;
    }
    let (sp, coefs) = synthetic(w, h, n);
    let sp16 = sp.to_f16()?;
    let spu = U16Photos::quantize(&sp);
    let mut out = vec![0.0f32; w * h * 3];
    let t32 = time_ms(ctx.reps, || relight(&sp, &coefs, &mut out));
    let t16 = time_ms(ctx.reps, || relight(&sp16, &coefs, &mut out));
    let tu = time_ms(ctx.reps, || spu.relight(&coefs, &mut out));
    let out_bytes = w * h * 3 * 4;
    let mut t = Table::new(
        &format!("Precision (cheapest first). {}", ctx.caption()),
        &[
            "precision",
            "bytes/sample",
            "basis MB",
            "frame ms",
            "GB/s",
            "err vs f64",
            "relit vs GT",
        ],
    );
    let rows = [
        ("u16+scale", 2usize, spu.bytes(), tu, 2usize),
        ("f16", 2, sp16.bytes(), t16, 1),
        ("f32", 4, sp.bytes(), t32, 0),
    ];
    for (name, b, bytes, ms, i) in rows {
        t.push(vec![
            name.into(),
            b.to_string(),
            num(bytes as f64 / 1e6),
            num(ms),
            num((bytes + out_bytes) as f64 / (ms * 1e-3) / 1e9),
            format!("{:.3e}", mean(&err[i])),
            num(mean(&gte[i])),
        ]);
    }
    t.knee("relit vs GT");
    sec.tables.push(t);
    sec.plots.push(ctx.plot(
        "precision",
        plot(
            "Relight error vs frame time",
            "frame ms",
            "relative error vs f64 relight",
            false,
            true,
            vec![
                series("u16+scale", vec![(tu, mean(&err[2]))]),
                series("f16", vec![(t16, mean(&err[1]))]),
                series("f32", vec![(t32, mean(&err[0]))]),
            ],
        ),
    )?);
    Ok(sec)
}
