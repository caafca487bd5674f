//! "What accuracy costs in time": configurations of the relight-to-output path as
//! points of error vs frames per second, with their Pareto front (the points no other point beats
//! on both), for the throughput section.
//!
//! [`accuracy_cost`] measures the configurations the throughput section can time on its own:
//! basis precision (f32, f16, u16 + scale) on the full RGB path, and the 4:2:0 detail form
//! (`relight::ycc`), each ending in the Y4M sink's 8-bit 4:2:0 frame. Error is the RMS difference
//! in 8-bit codes of that frame against the one an f64 relight of the f32 photographs gives, on a
//! scene with colour edges inside the 2×2 chroma blocks; fps counts the relight and the encode on
//! all threads. The detail form is what `relume process` runs for a Y4M 4:2:0 sink, so
//! its point also pays what a sliding run pays per output frame: one arriving photograph's
//! conversion to the form. Budget N, the SH/local split, working resolution and flow change the
//! fit, not this path: their relit errors against the ground truth are on section 10's plot
//! (`across.rs`).

use super::svg::{Plot, Series};
use super::{time_ms, Ctx};
use half::f16;

/// One configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct ParetoPoint {
    pub name: String,
    /// Error (lower is better).
    pub error: f64,
    /// Frames per second (higher is better).
    pub fps: f64,
}

/// Indices of the points on the Pareto front (no other point has lower-or-equal error and
/// higher-or-equal fps with one of them strict), by increasing fps.
#[must_use]
pub fn front(points: &[ParetoPoint]) -> Vec<usize> {
    let dominated = |i: usize| {
        let p = &points[i];
        points
            .iter()
            .any(|q| q.error <= p.error && q.fps >= p.fps && (q.error < p.error || q.fps > p.fps))
    };
    let mut f: Vec<usize> = (0..points.len()).filter(|&i| !dominated(i)).collect();
    f.sort_by(|&a, &b| points[a].fps.total_cmp(&points[b].fps));
    f
}

/// The plot: one marker series per configuration and the front as a line.
#[must_use]
pub fn plot(title: &str, error_label: &str, points: &[ParetoPoint]) -> Plot {
    let mut series: Vec<Series> = points
        .iter()
        .map(|p| Series {
            name: p.name.clone(),
            points: vec![(p.fps, p.error)],
        })
        .collect();
    series.push(Series {
        name: "Pareto front".into(),
        points: front(points)
            .into_iter()
            .map(|i| (points[i].fps, points[i].error))
            .collect(),
    });
    Plot {
        title: title.into(),
        x_label: "frames per second (relight + 8-bit encode)".into(),
        y_label: error_label.into(),
        log_x: false,
        log_y: false,
        caption: String::new(),
        series,
    }
}

/// A scene of `n` planar f16 photographs with colour regions whose edges fall inside 2×2 blocks
/// (the 4:2:0 detail form's hard case; `benches/relight.rs` uses it too).
#[must_use]
pub fn scene(w: usize, h: usize, n: usize) -> Vec<Vec<f16>> {
    let plane = w * h;
    (0..n)
        .map(|k| {
            let mut p = vec![f16::ZERO; 3 * plane];
            for y in 0..h {
                for x in 0..w {
                    let region = ((x + 1) / 37 + (y + 1) / 29 + k) % 3;
                    let shade =
                        0.5 + 0.4 * ((x as f32 * 0.01 + k as f32).sin() * (y as f32 * 0.013).cos());
                    let col = [[0.9, 0.3, 0.2], [0.2, 0.8, 0.3], [0.3, 0.4, 0.9]][region];
                    for c in 0..3 {
                        p[c * plane + y * w + x] = f16::from_f32(col[c] * shade);
                    }
                }
            }
            p
        })
        .collect()
}

fn rms_codes(a: &[u8], b: &[u8]) -> f64 {
    let s: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    (s / a.len().max(1) as f64).sqrt()
}

/// Measures the configurations (see the module comment) at `w`×`h`, N = 20.
///
/// # Errors
/// Kernel size errors (none for the sizes used).
pub fn accuracy_cost(ctx: &Ctx, w: usize, h: usize) -> anyhow::Result<Vec<ParetoPoint>> {
    use crate::relight::ycc::{relight_encode_420, to_detail_form, DetailPhoto};
    use crate::relight::{relight, relight_planar_f16, relight_u16, BasisPhotos, PhotoData};
    use relume_pipeline::sink::{to_ycbcr_planes, Display8, Encode8, Y4mChroma};
    use relume_pipeline::{Image, Layout};
    let (n, plane) = (20usize, w * h);
    let planar = scene(w, h, n);
    let coefs: Vec<[f32; 3]> = (0..n)
        .map(|k| [0.03 + 0.004 * k as f32, 0.05, 0.08 / (k + 1) as f32])
        .collect();
    let enc = Encode8::new(Display8::default());
    let encode = |lin: Vec<f32>, out: &mut Vec<u8>| {
        let img = Image::from_vec(w, h, Layout::Planar, lin).expect("size");
        to_ycbcr_planes(&enc, &img, Y4mChroma::C420Jpeg, out);
    };
    // Reference: f64 sum of the f32 values, planar.
    let mut reference = vec![0.0f32; 3 * plane];
    for (i, r) in reference.iter_mut().enumerate() {
        let ch = i / plane;
        *r = planar
            .iter()
            .zip(&coefs)
            .map(|(p, c)| f64::from(c[ch]) * p[i].to_f64())
            .sum::<f64>() as f32;
    }
    let mut want = Vec::new();
    encode(reference, &mut want);
    // Interleaved copies for the RGB kernels.
    let inter = |k: usize| -> Vec<f32> {
        (0..3 * plane)
            .map(|i| planar[k][(i % 3) * plane + i / 3].to_f32())
            .collect()
    };
    let p32 = BasisPhotos {
        width: w,
        height: h,
        photos: (0..n).map(|k| PhotoData::F32(inter(k))).collect(),
    };
    let p16 = p32.to_f16()?;
    let q: Vec<Vec<u16>> = (0..n)
        .map(|k| {
            inter(k)
                .iter()
                .map(|&v| (v / 1.5 * 65535.0).round() as u16)
                .collect()
        })
        .collect();
    let qrefs: Vec<&[u16]> = q.iter().map(Vec::as_slice).collect();
    let so = vec![(1.5f32 / 65535.0, 0.0f32); n];
    let to_planar = |v: &[f32]| -> Vec<f32> {
        (0..3 * plane)
            .map(|i| v[3 * (i % plane) + i / plane])
            .collect()
    };
    let mut points = Vec::new();
    let mut lin = vec![0.0f32; 3 * plane];
    let mut got = Vec::new();
    let reps = ctx.reps.max(3);
    for (name, which) in [("f32, RGB", 0), ("f16, RGB", 1), ("u16+scale, RGB", 2)] {
        let run = |lin: &mut Vec<f32>| match which {
            0 => relight(&p32, &coefs, lin),
            1 => relight(&p16, &coefs, lin),
            _ => relight_u16(&qrefs, &so, &coefs, lin),
        };
        let ms = time_ms(reps, || {
            run(&mut lin).expect("relight");
            encode(to_planar(&lin), &mut got);
        });
        run(&mut lin)?;
        encode(to_planar(&lin), &mut got);
        points.push(ParetoPoint {
            name: name.into(),
            error: rms_codes(&got, &want),
            fps: 1e3 / ms,
        });
    }
    let inputs: Vec<&[f16]> = planar.iter().map(Vec::as_slice).collect();
    let mut img = Image::<f32>::new(w, h, Layout::Planar);
    let ms = time_ms(reps, || {
        relight_planar_f16(&inputs, &coefs, plane, img.data_mut()).expect("relight");
        to_ycbcr_planes(&enc, &img, Y4mChroma::C420Jpeg, &mut got);
    });
    points.push(ParetoPoint {
        name: "f16 planar, RGB (the pipeline's)".into(),
        error: rms_codes(&got, &want),
        fps: 1e3 / ms,
    });
    let mut forms = vec![DetailPhoto::default(); n];
    for (p, f) in planar.iter().zip(forms.iter_mut()) {
        to_detail_form(p, w, h, f);
    }
    let refs: Vec<&DetailPhoto> = forms.iter().collect();
    let mut arriving = DetailPhoto::default();
    let ms = time_ms(reps, || {
        to_detail_form(&planar[0], w, h, &mut arriving);
        relight_encode_420(&refs, &coefs, &enc, &mut got);
    });
    points.push(ParetoPoint {
        name:
            "f16, 4:2:0 detail form (fused; + 1 conversion, as sliding `relume process` to y4m420)"
                .into(),
        error: rms_codes(&got, &want),
        fps: 1e3 / ms,
    });
    Ok(points)
}

/// The throughput section's accuracy-cost table and plot file (at 1080p, or 320×240 in a quick
/// report).
///
/// # Errors
/// Kernel errors or writing the plot.
pub fn section_parts(ctx: &Ctx) -> anyhow::Result<(super::Table, String)> {
    let (w, h) = if ctx.quick { (320, 240) } else { (1920, 1080) };
    let points = accuracy_cost(ctx, w, h)?;
    let on_front = front(&points);
    let mut t = super::Table::new(
        &format!(
            "What accuracy costs in time: relight + 8-bit 4:2:0 encode at {w}×{h}, N = 20; error = RMS 8-bit code difference of the 4:2:0 frame against an f64 relight of the same photographs. `relume process` takes the detail form for a Y4M 4:2:0 sink and the f16 planar RGB path for every other sink. {}",
            ctx.caption()
        ),
        &["configuration", "fps", "error (codes RMS)", "on the Pareto front"],
    );
    for (i, p) in points.iter().enumerate() {
        t.push(vec![
            p.name.clone(),
            super::num(p.fps),
            format!("{:.3}", p.error),
            if on_front.contains(&i) { "yes" } else { "no" }.into(),
        ]);
    }
    let file = ctx.plot(
        "accuracy_cost",
        plot(
            "What accuracy costs in time (Pareto front)",
            "error of the 4:2:0 frame, 8-bit codes RMS",
            &points,
        ),
    )?;
    Ok((t, file))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(name: &str, error: f64, fps: f64) -> ParetoPoint {
        ParetoPoint {
            name: name.into(),
            error,
            fps,
        }
    }

    #[test]
    fn the_front_keeps_exactly_the_points_nothing_beats_on_both() {
        let pts = [
            p("slow exact", 0.0, 10.0),
            p("fast rough", 2.0, 60.0),
            p("dominated", 1.0, 9.0), // worse than "slow exact" on both
            p("middle", 0.5, 30.0),
            p("tie", 0.5, 30.0), // equal points do not dominate each other
        ];
        assert_eq!(front(&pts), vec![0, 3, 4, 1]);
        let plot = plot("t", "err", &pts);
        assert_eq!(plot.series.len(), pts.len() + 1);
        assert_eq!(plot.series.last().unwrap().points.len(), 4);
    }
}
