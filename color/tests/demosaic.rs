//! Demosaicing against closed forms: both methods keep every measured sample, reproduce a
//! signal linear in x and y exactly away from the mirrored borders (the module comment's tap
//! sums), and on a band-limited image whose colours share their detail (as natural images do)
//! Malvar–He–Cutler beats the bilinear baseline.

use relume_color::demosaic::{demosaic_bilinear, demosaic_mhc, mosaic, CfaPattern};

const PATTERNS: [CfaPattern; 4] = [
    CfaPattern::Rggb,
    CfaPattern::Bggr,
    CfaPattern::Grbg,
    CfaPattern::Gbrg,
];

fn planar(w: usize, h: usize, f: impl Fn(usize, usize, usize) -> f32) -> Vec<f32> {
    let mut v = vec![0.0; 3 * w * h];
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                v[c * w * h + y * w + x] = f(c, x, y);
            }
        }
    }
    v
}

fn psnr(a: &[f32], b: &[f32], w: usize, h: usize, margin: usize) -> f64 {
    let (mut se, mut n, mut peak) = (0.0f64, 0usize, 0.0f64);
    for c in 0..3 {
        for y in margin..h - margin {
            for x in margin..w - margin {
                let i = c * w * h + y * w + x;
                se += f64::from(a[i] - b[i]).powi(2);
                peak = peak.max(f64::from(a[i]));
                n += 1;
            }
        }
    }
    10.0 * (peak * peak / (se / n as f64)).log10()
}

#[test]
fn measured_samples_are_kept_and_linear_signals_are_exact() {
    let (w, h) = (12, 10);
    // Per channel a different plane a + b·x + c·y.
    let truth = planar(w, h, |c, x, y| {
        0.5 + 0.03 * (c as f32 + 1.0) * x as f32 - 0.02 * (2.0 - c as f32) * y as f32
    });
    for pattern in PATTERNS {
        let mut m = vec![0.0; w * h];
        mosaic(&truth, w, h, pattern, &mut m);
        for (name, f) in [
            (
                "mhc",
                demosaic_mhc as fn(&[f32], usize, usize, CfaPattern, &mut [f32]),
            ),
            ("bilinear", demosaic_bilinear),
        ] {
            let mut out = vec![0.0; 3 * w * h];
            f(&m, w, h, pattern, &mut out);
            for y in 0..h {
                for x in 0..w {
                    let c = pattern.color_at(x, y);
                    assert_eq!(
                        out[c * w * h + y * w + x],
                        m[y * w + x],
                        "{name} {pattern} sample"
                    );
                }
            }
            // The filters reach 2 samples out; inside that margin the result is the plane to
            // f32 rounding of a 13-tap sum (a few ulps of values near 1).
            for c in 0..3 {
                for y in 2..h - 2 {
                    for x in 2..w - 2 {
                        let i = c * w * h + y * w + x;
                        assert!(
                            (out[i] - truth[i]).abs() <= 1e-5,
                            "{name} {pattern} c{c} ({x},{y}): {} vs {}",
                            out[i],
                            truth[i]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn mhc_beats_bilinear_on_shared_detail() {
    let (w, h) = (96, 80);
    // Colours that share a band-limited luminance detail, with a slow chroma drift.
    let truth = planar(w, h, |c, x, y| {
        let (x, y) = (x as f32, y as f32);
        let detail = 0.25 * (0.9 * x + 0.4 * y).sin() + 0.15 * (0.35 * x - 0.8 * y).cos();
        let tint = [1.0, 0.8, 0.6][c] + 0.1 * (0.02 * (x + 2.0 * y) + c as f32).sin();
        tint * (0.6 + detail)
    });
    for pattern in PATTERNS {
        let mut m = vec![0.0; w * h];
        mosaic(&truth, w, h, pattern, &mut m);
        let mut mhc = vec![0.0; 3 * w * h];
        let mut bil = vec![0.0; 3 * w * h];
        demosaic_mhc(&m, w, h, pattern, &mut mhc);
        demosaic_bilinear(&m, w, h, pattern, &mut bil);
        let (p_mhc, p_bil) = (psnr(&truth, &mhc, w, h, 2), psnr(&truth, &bil, w, h, 2));
        // MHC's gradient correction removes the luminance detail that bilinear aliases into
        // the missing colours; the property is the ordering, with no margin chosen by measuring.
        assert!(
            p_mhc > p_bil,
            "{pattern}: mhc {p_mhc:.2} dB, bilinear {p_bil:.2} dB"
        );
    }
}
