//! The camera model against closed forms: the standard encodes inverted, LUT files of known
//! curves, the level/scale mapping, saturation counts, matrices and mono. (The single-core
//! timings of a 1080p conversion and demosaic are `cargo bench -p relume-color --bench camera`.)

use half::f16;
use relume_color::camera::{
    rec709_decode, srgb_decode, transfer_from_name, CameraError, CameraModel, Lut1d, Transfer,
};
use std::fmt::Write as _;

/// f32's unit roundoff, 2⁻²⁴.
const U32: f64 = f32::EPSILON as f64 / 2.0;
/// f16's unit roundoff, 2⁻¹¹ (11 significant bits): the relative error of rounding to f16.
const U16: f64 = 1.0 / 2048.0;

/// IEC 61966-2-1's sRGB encode (the forward OETF), in f64.
fn srgb_encode(l: f64) -> f64 {
    if l <= 0.003_130_8 {
        12.92 * l
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    }
}

/// ITU-R BT.709's OETF, in f64.
fn rec709_encode(l: f64) -> f64 {
    if l < 0.018 {
        4.5 * l
    } else {
        1.099 * l.powf(0.45) - 0.099
    }
}

/// A temporary file holding `text`, removed when dropped.
struct TempFile(std::path::PathBuf);

impl TempFile {
    fn new(name: &str, text: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("relume-color-camera-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        Self(path)
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// A `.cube` 1D LUT with the same curve on the three channels.
fn cube(values: &[f32], domain: (f32, f32)) -> String {
    let mut s = format!(
        "# a test curve\nTITLE \"test\"\nLUT_1D_SIZE {}\nDOMAIN_MIN {a} {a} {a}\nDOMAIN_MAX {b} {b} {b}\n\n",
        values.len(),
        a = domain.0,
        b = domain.1
    );
    for v in values {
        writeln!(s, "{v} {v} {v}").unwrap();
    }
    s
}

/// A one-component `.spi1d` LUT.
fn spi1d(values: &[f32], domain: (f32, f32)) -> String {
    let mut s = format!(
        "Version 1\nFrom {} {}\nLength {}\nComponents 1\n{{\n",
        domain.0,
        domain.1,
        values.len()
    );
    for v in values {
        writeln!(s, "    {v}").unwrap();
    }
    s.push_str("}\n");
    s
}

#[test]
fn srgb_and_rec709_decodes_invert_the_standard_encodes() {
    // Bound: the encoded value rounded to f32 (≤ 2⁻²⁴ absolute on [0, 1]) times the decode's
    // largest slope (sRGB: 2.4/1.055 · (1.055/1.055)^1.4 ≈ 2.27 at 1; BT.709: (1/0.45)/1.099 ≈
    // 2.02 at 1), plus the decode's own f32 roundings (an add, a divide, a powf of ≤ 1 ulp each,
    // ≤ 4 · 2⁻²⁴ relative, amplified by the exponent 2.4 or 2.22 in powf's argument) stays below
    // 16 · 2⁻²⁴ ≈ 9.5e-7 < 1e-6, the standard's tolerance asked for.
    const TOL: f64 = 1e-6;
    for i in 0..=100_000 {
        let l = f64::from(i) / 100_000.0;
        for (name, encode, transfer) in [
            ("srgb", srgb_encode as fn(f64) -> f64, Transfer::Srgb),
            ("rec709", rec709_encode, Transfer::Rec709),
        ] {
            let d = f64::from(transfer.decode(1, encode(l) as f32));
            assert!((d - l).abs() <= TOL, "{name}: decode(encode({l})) = {d}");
        }
    }
    // The BT.709 inverse at its threshold V = 0.081: the OETF's branches miss each other there
    // (4.5 · 0.018 = 0.081 but 1.099 · 0.018^0.45 − 0.099 = 0.08124), so the inverse jumps by
    // that 0.00024 times the power branch's slope at V = 0.081, (1/0.45) · 0.018 / 0.18 = 0.22:
    // 5.3e-5, below 1e-4.
    let below = rec709_decode(0.081 - 1e-6);
    let at = rec709_decode(0.081);
    assert!((at - below).abs() < 1e-4, "{below} vs {at}");
    assert_eq!(srgb_decode(0.0), 0.0);
    assert_eq!(srgb_decode(1.0), 1.0);
}

#[test]
fn srgb_and_rec709_are_odd_below_zero() {
    for v in [0.001f32, 0.03, 0.2, 0.7] {
        for t in [Transfer::Srgb, Transfer::Rec709] {
            assert_eq!(t.decode(0, -v), -t.decode(0, v), "{t:?} at {v}");
        }
    }
    assert_eq!(Transfer::Linear.decode(2, -0.25), -0.25);
}

#[test]
fn an_identity_lut_reproduces_its_input() {
    // 1025 entries i/1024 over [0, 1]: the nodes and t = v · 1024 are exact in binary, so at the
    // nodes the result is the entry itself.
    let values: Vec<f32> = (0..=1024).map(|i| i as f32 / 1024.0).collect();
    for lut in [
        Lut1d::parse_cube(&cube(&values, (0.0, 1.0)), "identity.cube").unwrap(),
        Lut1d::parse_spi1d(&spi1d(&values, (0.0, 1.0)), "identity.spi1d").unwrap(),
    ] {
        assert_eq!(lut.size(), 1025);
        for (i, &v) in values.iter().enumerate() {
            for c in 0..3 {
                assert_eq!(lut.apply(c, v), v, "{} node {i}", lut.origin());
            }
        }
        // Between the nodes, linear interpolation of a linear function is the function: what is
        // left are f32 roundings of t (≤ 2⁻²⁴ relative, i.e. ≤ 2⁻²⁴·v after the slope 1/1024),
        // of f·(b − a) and of a + f·(b − a) (≤ 2⁻²⁴·v each): ≤ 3 · 2⁻²⁴ · v, so 4 · 2⁻²⁴.
        for k in 0..10_000 {
            let v = (k as f32 + 0.37) / 10_000.0;
            let got = lut.apply(0, v);
            assert!(
                f64::from((got - v).abs()) <= 4.0 * U32,
                "{} at {v}: {got}",
                lut.origin()
            );
        }
        // Clamped to the domain.
        assert_eq!(lut.apply(1, -0.5), 0.0);
        assert_eq!(lut.apply(1, 7.0), 1.0);
    }
}

#[test]
fn a_cube_and_an_spi1d_of_the_same_curve_agree() {
    // A gamma-2.2 curve on 33 nodes over a domain wider than [0, 1]: both formats store the same
    // entries and domain, so the interpolation is the same arithmetic and gives the same bits.
    let domain = (-0.125f32, 1.25f32);
    let values: Vec<f32> = (0..33)
        .map(|i| {
            let x = domain.0 + (domain.1 - domain.0) * i as f32 / 32.0;
            x.max(0.0).powf(2.2)
        })
        .collect();
    let a = Lut1d::parse_cube(&cube(&values, domain), "curve.cube").unwrap();
    let b = Lut1d::parse_spi1d(&spi1d(&values, domain), "curve.spi1d").unwrap();
    for k in 0..=2000 {
        let v = -0.3 + 1.8 * k as f32 / 2000.0;
        for c in 0..3 {
            assert_eq!(a.apply(c, v).to_bits(), b.apply(c, v).to_bits(), "at {v}");
        }
    }
    // And loaded from files through the run file's helper, by extension.
    let fa = TempFile::new("curve.cube", &cube(&values, domain));
    let fb = TempFile::new("curve.SPI1D", &spi1d(&values, domain));
    let ta = transfer_from_name(fa.0.to_str().unwrap()).unwrap();
    let tb = transfer_from_name(fb.0.to_str().unwrap()).unwrap();
    for k in 0..=100 {
        let v = k as f32 / 100.0;
        assert_eq!(ta.decode(0, v).to_bits(), tb.decode(2, v).to_bits());
    }
}

#[test]
fn a_three_channel_spi1d_keeps_its_curves_apart() {
    let text = "Version 1\nFrom 0 1\nLength 2\nComponents 3\n{\n0 0 0\n1 2 4\n}\n";
    let lut = Lut1d::parse_spi1d(text, "three.spi1d").unwrap();
    // Linear interpolation at the midpoint: half of the last entry per channel.
    assert_eq!(
        [lut.apply(0, 0.5), lut.apply(1, 0.5), lut.apply(2, 0.5)],
        [0.5, 1.0, 2.0]
    );
}

#[test]
fn a_decreasing_lut_is_refused_with_its_line_and_entries() {
    // Lines: 1 comment, 2 TITLE, 3 LUT_1D_SIZE, 4…8 entries; the blue channel of line 7 falls.
    let text = "# curve\nTITLE \"t\"\nLUT_1D_SIZE 5\n0 0 0\n0.25 0.25 0.25\n0.5 0.5 0.5\n0.75 0.75 0.4\n1 1 1\n";
    match Lut1d::parse_cube(text, "bad.cube") {
        Err(e @ CameraError::NotMonotone { .. }) => {
            let msg = e.to_string();
            let CameraError::NotMonotone {
                origin,
                line,
                previous_line,
                channel,
                index,
                previous,
                value,
            } = e
            else {
                unreachable!()
            };
            assert_eq!((origin.as_str(), line, previous_line), ("bad.cube", 7, 6));
            assert_eq!((channel, index, previous, value), (2, 3, 0.5, 0.4));
            assert!(msg.starts_with("bad.cube:7:"), "{msg}");
        }
        other => panic!("expected NotMonotone, got {other:?}"),
    }
    // Equal neighbours are allowed (non-decreasing, not strictly increasing).
    assert!(Lut1d::parse_cube(&cube(&[0.0, 0.5, 0.5, 1.0], (0.0, 1.0)), "flat.cube").is_ok());
    // spi1d: lines 1…5 header and `{`, entries on 6…9; line 8 falls.
    let text = "Version 1\nFrom 0 1\nLength 4\nComponents 1\n{\n0\n0.6\n0.5\n1\n}\n";
    match Lut1d::parse_spi1d(text, "bad.spi1d") {
        Err(CameraError::NotMonotone {
            line,
            previous_line,
            ..
        }) => assert_eq!((line, previous_line), (8, 7)),
        other => panic!("expected NotMonotone, got {other:?}"),
    }
}

#[test]
fn malformed_luts_name_the_file_and_line() {
    let cases: [(&str, &str, usize); 6] = [
        ("LUT_1D_SIZE 3\n0 0 0\n0.5 x 0.5\n1 1 1\n", "cube", 3),
        ("LUT_1D_SIZE 3\n0 0 0\n0.5 0.5\n1 1 1\n", "cube", 3),
        ("LUT_1D_SIZE 3\n0 0 0\n1 1 1\n", "cube", 3),
        ("LUT_3D_SIZE 17\n", "cube", 1),
        (
            "Version 1\nFrom 0 1\nLength 2\nComponents 2\n{\n0\n1\n}\n",
            "spi1d",
            4,
        ),
        (
            "Version 1\nFrom 0 1\nLength 2\n{\n0\n1\n}\ntrailing\n",
            "spi1d",
            8,
        ),
    ];
    for (text, kind, want) in cases {
        let r = if kind == "cube" {
            Lut1d::parse_cube(text, "f.lut")
        } else {
            Lut1d::parse_spi1d(text, "f.lut")
        };
        match r {
            Err(CameraError::Parse { origin, line, .. }) => {
                assert_eq!((origin.as_str(), line), ("f.lut", want), "{text:?}")
            }
            other => panic!("{text:?}: expected a parse error, got {other:?}"),
        }
    }
    assert!(matches!(
        Lut1d::parse_cube("LUT_1D_SIZE 1\n0 0 0\n", "one.cube"),
        Err(CameraError::LutSize {
            size: 1,
            min: 2,
            line: 1,
            ..
        })
    ));
    assert!(matches!(
        Lut1d::parse_cube(
            "DOMAIN_MIN 1 0 0\nDOMAIN_MAX 1 1 1\nLUT_1D_SIZE 2\n0 0 0\n1 1 1\n",
            "d.cube"
        ),
        Err(CameraError::LutDomain { channel: 0, .. })
    ));
    assert!(matches!(
        transfer_from_name("gamma22"),
        Err(CameraError::UnknownTransfer { .. })
    ));
    assert!(matches!(
        transfer_from_name("/nonexistent/relume/curve.cube"),
        Err(CameraError::Io { .. })
    ));
    assert_eq!(transfer_from_name("srgb").unwrap(), Transfer::Srgb);
    assert_eq!(transfer_from_name("rec709").unwrap(), Transfer::Rec709);
    assert_eq!(transfer_from_name("linear").unwrap(), Transfer::Linear);
}

/// `|got − want| ≤` f16 rounding (2⁻¹¹ relative) plus a few f32 roundings before it
/// (`8 · 2⁻²⁴` relative, more than the subtraction, multiply and matrix row take), plus f16's
/// subnormal spacing 2⁻²⁴ for values near 0.
fn close_f16(got: f16, want: f64) -> bool {
    let err = (f64::from(got.to_f32()) - want).abs();
    err <= (U16 + 8.0 * U32) * want.abs() + 2f64.powi(-24)
}

#[test]
fn levels_and_scale_map_codes_as_the_formula() {
    let (black, white, scale) = (4096.0f32, 60000.0f32, 2.0f32);
    let codes = [0.0f32, black, white, 65535.0, 32000.0];
    let n = |c: f32| {
        if c >= white {
            1.0
        } else {
            f64::from(c - black) / f64::from(white - black)
        }
    };
    for transfer in [Transfer::Linear, Transfer::Srgb, Transfer::Rec709] {
        let model = CameraModel::new(black, white, scale, transfer.clone()).unwrap();
        let frame: Vec<f32> = codes.iter().flat_map(|&c| [c, c, c]).collect();
        let mut out = vec![f16::ZERO; 3 * codes.len()];
        let saturated = model.convert(&frame, 3, &mut out).unwrap();
        assert_eq!(
            saturated, 2,
            "white and 65535 are at or above the white level"
        );
        for (p, &c) in codes.iter().enumerate() {
            let x = n(c);
            let lin = match transfer {
                Transfer::Linear => x,
                Transfer::Srgb => x.signum() * f64::from(srgb_decode(x.abs() as f32)),
                _ => x.signum() * f64::from(rec709_decode(x.abs() as f32)),
            };
            let want = f64::from(scale) * lin;
            for ch in 0..3 {
                let got = out[ch * codes.len() + p];
                assert!(
                    close_f16(got, want),
                    "{transfer:?} code {c}: {got} vs {want}"
                );
            }
        }
        // Black is exactly 0 and white exactly the scale (1 decodes to 1 in every transfer).
        assert_eq!(out[1].to_f32(), 0.0);
        assert_eq!(out[2].to_f32(), scale);
        assert_eq!(out[3].to_f32(), scale);
    }
}

#[test]
fn the_decode_table_holds_the_formula() {
    // Integer codes are looked up; the table was filled with the formula the other codes take.
    let (black, white) = (64.0f32, 1019.0f32);
    let model = CameraModel::new(black, white, 1.0, Transfer::Srgb).unwrap();
    let inv = 1.0 / (white - black);
    for code in 0..=1100u32 {
        let c = code as f32;
        let n = if c >= white { 1.0 } else { (c - black) * inv };
        assert_eq!(
            model.decode(1, c),
            Transfer::Srgb.decode(1, n),
            "code {code}"
        );
    }
}

#[test]
fn saturated_pixels_are_counted_once() {
    let white = 1000.0;
    let model = CameraModel::new(0.0, white, 1.0, Transfer::Srgb).unwrap();
    let pixels = 97;
    let mut frame = vec![500.0f32; 3 * pixels];
    let mut want = vec![false; pixels];
    for p in 0..pixels {
        match p % 5 {
            // one channel at the white level
            0 => frame[3 * p + p % 3] = white,
            // all three above it
            1 => frame[3 * p..3 * p + 3].fill(1200.0),
            // just below it: not saturated
            2 => frame[3 * p + 1] = white - 1.0,
            _ => continue,
        }
        want[p] = p % 5 != 2;
    }
    let expected = want.iter().filter(|&&s| s).count();
    let mut out = vec![f16::ZERO; 3 * pixels];
    let mut mask = vec![false; pixels];
    let n = model
        .convert_with_mask(&frame, 3, &mut out, &mut mask)
        .unwrap();
    assert_eq!(n, expected);
    assert_eq!(mask, want);
    assert_eq!(model.convert(&frame, 3, &mut out).unwrap(), expected);
    // The planar input of the same frame counts the same pixels.
    let planar: Vec<f32> = (0..3)
        .flat_map(|c| (0..pixels).map(move |p| (c, p)))
        .map(|(c, p)| frame[3 * p + c])
        .collect();
    let mut out2 = vec![f16::ZERO; 3 * pixels];
    let mut mask2 = vec![false; pixels];
    let n2 = model
        .convert_planar_with_mask(&planar, &mut out2, &mut mask2)
        .unwrap();
    assert_eq!((n2, &mask2), (expected, &want));
    assert_eq!(
        out, out2,
        "planar and interleaved inputs give the same output"
    );
}

#[test]
fn the_matrix_and_the_gains_apply_after_the_decode() {
    // Codes 256, 512, 128 of 1024 decode linearly to (1/4, 1/2, 1/8), exact in binary.
    let m = [
        [1.6f32, -0.4, -0.2],
        [-0.25, 1.375, -0.125],
        [0.05, -0.3, 1.25],
    ];
    let v = [0.25f64, 0.5, 0.125];
    let scale = 1.5f32;
    let model = CameraModel::new(0.0, 1024.0, scale, Transfer::Linear)
        .unwrap()
        .with_matrix(m)
        .unwrap();
    let mut out = vec![f16::ZERO; 3];
    model.convert(&[256.0, 512.0, 128.0], 3, &mut out).unwrap();
    for row in 0..3 {
        let want = f64::from(scale) * (0..3).map(|j| f64::from(m[row][j]) * v[j]).sum::<f64>();
        assert!(
            close_f16(out[row], want),
            "row {row}: {} vs {want}",
            out[row]
        );
    }
    let gains = [2.0f32, 1.0, 1.5];
    let wb = CameraModel::new(0.0, 1024.0, 1.0, Transfer::Linear)
        .unwrap()
        .with_white_balance(gains)
        .unwrap();
    wb.convert(&[256.0, 512.0, 128.0], 3, &mut out).unwrap();
    // Gains times dyadic values: exact in f32 and in f16.
    assert_eq!(
        out.iter().map(|v| v.to_f32()).collect::<Vec<_>>(),
        [0.5, 0.5, 0.1875]
    );
}

#[test]
fn mono_is_replicated_to_three_planes() {
    let model = CameraModel::new(16.0, 235.0, 1.0, Transfer::Rec709).unwrap();
    let frame: Vec<f32> = (0..=255).map(|c| c as f32).collect();
    let mut out = vec![f16::ZERO; 3 * frame.len()];
    let saturated = model.convert(&frame, 1, &mut out).unwrap();
    assert_eq!(saturated, 255 - 235 + 1, "codes 235 … 255");
    let n = frame.len();
    for p in 0..n {
        let want = f16::from_f32(model.decode(0, frame[p]));
        assert_eq!([out[p], out[n + p], out[2 * n + p]], [want; 3], "code {p}");
    }
}

#[test]
fn bad_parameters_and_buffers_are_refused() {
    use CameraError as E;
    let t = || Transfer::Linear;
    assert!(matches!(
        CameraModel::new(f32::NAN, 1.0, 1.0, t()),
        Err(E::NotFinite { .. })
    ));
    assert!(matches!(
        CameraModel::new(10.0, 10.0, 1.0, t()),
        Err(E::Levels { .. })
    ));
    assert!(matches!(
        CameraModel::new(0.0, 1.0, 0.0, t()),
        Err(E::Scale { .. })
    ));
    assert!(matches!(
        CameraModel::new(0.0, 1.0, f32::INFINITY, t()),
        Err(E::Scale { .. })
    ));
    let ok = CameraModel::new(0.0, 1.0, 1.0, t()).unwrap();
    let mut m = [[0.0; 3]; 3];
    m[1][2] = f32::NAN;
    assert!(matches!(
        ok.clone().with_matrix(m),
        Err(E::Matrix { row: 1, col: 2, .. })
    ));
    assert!(matches!(
        ok.clone().with_white_balance([1.0, 0.0, 1.0]),
        Err(E::Gain { channel: 1, .. })
    ));
    let mut out = vec![f16::ZERO; 6];
    assert!(matches!(
        ok.convert(&[0.0; 4], 2, &mut out),
        Err(E::Channels { channels: 2 })
    ));
    assert!(matches!(
        ok.convert(&[0.0; 5], 3, &mut out),
        Err(E::Length { .. })
    ));
    assert!(matches!(
        ok.convert(&[0.0; 3], 3, &mut out),
        Err(E::Length {
            len: 6,
            expected: 3,
            ..
        })
    ));
}
