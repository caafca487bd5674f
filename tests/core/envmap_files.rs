//! Integration tests of EM input/output (`relume::envmap::io`): every shared real probe loads (five
//! ZIP half EXRs, the Radiance `.hdr` copy of forest, Blender's original DWAB forest), the copies agree
//! with each other to the precision of their encodings, every kind of bad file fails with the right
//! error variant and a message naming the file, `write_exr` round-trips, and no mutated or truncated
//! input makes the decoders panic.

use exr::prelude::{
    AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, WritableImage,
};
use relume::envmap::io::{
    load, load_exr_bytes, load_hdr_bytes, write_exr, EnvError, LoadOptions, LoadReport,
    NonFinitePolicy,
};
use relume::envmap::{luminance, EnvMap};
use std::path::{Path, PathBuf};

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps")
}

fn valid(name: &str) -> PathBuf {
    data_dir().join("valid").join(name)
}

fn invalid_fixture(name: &str) -> PathBuf {
    data_dir().join("invalid").join(name)
}

fn load_ok(path: &Path) -> (EnvMap, LoadReport) {
    load(path, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

fn fmt_e(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.3e}")).collect();
    format!("[{}]", parts.join(", "))
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-30)
}

// ---------------------------------------------------------------------------------------------
// Small synthetic maps and files.

/// A smooth positive test map with a hot spot, w x h.
fn test_map(w: usize, h: usize) -> EnvMap {
    EnvMap::from_fn(w, h, |d| {
        let sun = (d.dot(glam::DVec3::new(0.3, 0.8, -0.5).normalize()).max(0.0)).powi(40) * 500.0;
        [
            (0.2 + 0.5 * d.y.max(0.0) + sun) as f32,
            (0.3 + 0.1 * d.x.abs() + 0.8 * sun) as f32,
            (0.05 + 0.4 * (1.0 - d.y.abs()) + 0.6 * sun) as f32,
        ]
    })
}

/// Write an EXR with the given channels (name, samples) using the `exr` crate directly.
fn write_channels(
    w: usize,
    h: usize,
    channels: Vec<(&str, FlatSamples)>,
    compression: exr::compression::Compression,
    attrs: LayerAttributes,
) -> Vec<u8> {
    let list: exr::prelude::SmallVec<[AnyChannel<FlatSamples>; 4]> = channels
        .into_iter()
        .map(|(n, s)| AnyChannel::new(n, s))
        .collect();
    let layer = Layer::new(
        (w, h),
        attrs,
        Encoding {
            compression,
            ..Encoding::default()
        },
        AnyChannels::sort(list),
    );
    let mut buf = std::io::Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut buf)
        .unwrap();
    buf.into_inner()
}

fn f16s(v: impl Iterator<Item = f32>) -> FlatSamples {
    FlatSamples::F16(v.map(half::f16::from_f32).collect())
}

fn rgb_exr_bytes(map: &EnvMap, compression: exr::compression::Compression) -> Vec<u8> {
    let px = map.pixels();
    write_channels(
        map.width(),
        map.height(),
        vec![
            ("R", f16s(px.iter().map(|p| p[0]))),
            ("G", f16s(px.iter().map(|p| p[1]))),
            ("B", f16s(px.iter().map(|p| p[2]))),
        ],
        compression,
        LayerAttributes::default(),
    )
}

fn hdr_bytes(map: &EnvMap) -> Vec<u8> {
    let px: Vec<image::Rgb<f32>> = map.pixels().iter().map(|p| image::Rgb(*p)).collect();
    let mut out = Vec::new();
    image::codecs::hdr::HdrEncoder::new(&mut out)
        .encode(&px, map.width(), map.height())
        .unwrap();
    out
}

/// Byte offset of the one-byte value of the `compression` attribute in an EXR header.
fn compression_byte_offset(bytes: &[u8]) -> usize {
    let key = b"compression\0compression\0";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap();
    at + key.len() + 4 // skip the i32 attribute size (= 1)
}

// ---------------------------------------------------------------------------------------------
// The real probes.

#[test]
fn all_shared_exr_probes_load() {
    for name in ["city", "forest", "interior", "studio", "sunrise"] {
        let (m, r) = load_ok(&valid(&format!("{name}.exr")));
        assert_eq!((m.width(), m.height()), (1024, 512), "{name}");
        assert_eq!(r.format, "exr");
        assert_eq!(r.compression.as_deref(), Some("zip"), "{name}");
        assert_eq!(r.channels, ["B", "G", "R"], "{name}: stored alphabetically");
        assert_eq!(r.non_finite_replaced, 0);
        assert!(m
            .pixels()
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0));
        let peak = m
            .pixels()
            .iter()
            .map(|p| luminance(*p))
            .fold(0.0f32, f32::max);
        let power = m.integral();
        eprintln!(
            "{name}: peak luminance {peak:.4e}, integral {}, negatives clamped {}",
            fmt_e(&power),
            r.negatives_clamped
        );
        assert!(peak > 10.0 && power.iter().all(|&p| p > 0.0), "{name}");
    }
}

#[test]
fn hdr_forest_matches_exr_forest() {
    let (hdr, r) = load_ok(&valid("forest.hdr"));
    assert_eq!(r.format, "hdr");
    assert_eq!(r.compression.as_deref(), Some("uncompressed"));
    let (exr, _) = load_ok(&valid("forest.exr"));
    assert_eq!((hdr.width(), hdr.height()), (exr.width(), exr.height()));
    // Per pixel, error relative to the pixel's largest channel (RGBE shares one exponent, so that
    // is its precision scale).
    let mut sum_rel = 0.0f64;
    let mut max_rel = 0.0f64;
    let mut sum_signed = 0.0f64;
    for (a, b) in hdr.pixels().iter().zip(exr.pixels()) {
        let scale = b.iter().cloned().fold(0.0f32, f32::max).max(1e-6) as f64;
        let mut e = 0.0f64;
        for k in 0..3 {
            e = e.max((a[k] - b[k]).abs() as f64 / scale);
            sum_signed += (a[k] - b[k]) as f64 / scale / 3.0;
        }
        sum_rel += e;
        max_rel = max_rel.max(e);
    }
    let n = exr.pixels().len() as f64;
    let mean_rel = sum_rel / n;
    let ih = hdr.integral();
    let ie = exr.integral();
    let int_rel: Vec<f64> = (0..3).map(|k| rel(ih[k], ie[k])).collect();
    eprintln!(
        "hdr vs exr forest: mean per-pixel rel err {mean_rel:.3e}, max {max_rel:.3e}, mean signed {:.3e}, \
         integral rel err {}",
        sum_signed / n,
        fmt_e(&int_rel)
    );
    // Measured (samples decoded to the centre of their RGBE bin, as Radiance does): mean 2.1e-3,
    // max 3.9e-3 (= 1/256, half a step of an 8-bit mantissa of 128), mean signed +2.9e-4, integral
    // rel err 3.8e-4 / 3.2e-4 / 3.1e-4. Decoding to the bottom of the bin (what the `image` crate
    // returns) gave mean 3.9e-3, max 7.7e-3, signed -2.5e-3, integral 3.3e-3.
    assert!(mean_rel < 5e-3, "{mean_rel}");
    assert!(max_rel < 1e-2, "{max_rel}");
    assert!(int_rel.iter().all(|&e| e < 2e-3), "{int_rel:?}");
}

#[test]
fn dwab_original_matches_its_zip_copy() {
    let (dwab, rd) = load_ok(&valid("forest_dwab.exr"));
    let (zip, rz) = load_ok(&valid("forest.exr"));
    assert_eq!(rd.compression.as_deref(), Some("dwab"));
    assert_eq!((dwab.width(), dwab.height()), (zip.width(), zip.height()));
    eprintln!(
        "negatives clamped: dwab {}, zip copy {}",
        rd.negatives_clamped, rz.negatives_clamped
    );
    assert!(
        rd.negatives_clamped > 0,
        "the lossy DWAB original holds negative samples"
    );
    let id = dwab.integral();
    let iz = zip.integral();
    let int_rel: Vec<f64> = (0..3).map(|k| rel(id[k], iz[k])).collect();
    let mut sum_abs = 0.0f64;
    let mut sum_val = 0.0f64;
    let mut max_rel = 0.0f64;
    let mut differing = 0usize;
    for (a, b) in dwab.pixels().iter().zip(zip.pixels()) {
        for k in 0..3 {
            differing += usize::from(a[k] != b[k]);
            let d = (a[k] - b[k]).abs() as f64;
            sum_abs += d;
            sum_val += b[k] as f64;
            // Half precision: 2^-11 relative, plus the half-denormal floor.
            max_rel = max_rel.max(d / (b[k].abs() as f64 + 6.1e-5));
        }
    }
    let n = (3 * zip.pixels().len()) as f64;
    let mean_abs = sum_abs / n;
    let mean_val = sum_val / n;
    eprintln!(
        "dwab vs zip: integral rel err {}, mean abs diff {mean_abs:.3e} (mean value {mean_val:.3e}, \
         ratio {:.3e}), max rel {max_rel:.3e}, {differing} of {n} samples differ",
        fmt_e(&int_rel),
        mean_abs / mean_val
    );
    // Measured: integral rel err 2.7e-7 / 7.9e-7 / 4.1e-7 (R/G/B); mean abs diff 2.6e-7 against a mean
    // sample of 0.56 (ratio 4.7e-7). The `exr` crate's DWAB decode is half-exact, like OpenEXR's, and
    // equals the ZIP copy (made with OpenEXR) in all but 392 of 1,572,864 samples; those differ by a
    // few half ulps (max 4.2e-3 relative, e.g. 18.890625 vs 18.8125): DCT rounding differences between
    // the two decoders.
    assert!(int_rel.iter().all(|&e| e < 1e-3), "{int_rel:?}");
    assert!(mean_abs / mean_val < 1e-5, "{mean_abs} vs {mean_val}");
    assert!(max_rel < 1e-2, "{max_rel}");
    assert!((differing as f64) < 1e-3 * n, "{differing}");
}

#[test]
fn dispatch_is_by_magic_not_extension() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("actually_an_exr.hdr");
    std::fs::write(
        &p,
        rgb_exr_bytes(&test_map(32, 16), exr::compression::Compression::ZIP16),
    )
    .unwrap();
    let (_, r) = load_ok(&p);
    assert_eq!(r.format, "exr");
    let p = dir.path().join("actually_an_hdr.exr");
    std::fs::write(&p, hdr_bytes(&test_map(32, 16))).unwrap();
    let (_, r) = load_ok(&p);
    assert_eq!(r.format, "hdr");
    assert_eq!(r.compression.as_deref(), Some("rle"));
}

#[test]
fn hdr_round_trip_within_half_an_rgbe_step() {
    let m = test_map(64, 32);
    let (back, r) =
        load_hdr_bytes(&hdr_bytes(&m), Path::new("rt.hdr"), &LoadOptions::default()).unwrap();
    assert_eq!(r.compression.as_deref(), Some("rle"));
    for (a, b) in back.pixels().iter().zip(m.pixels()) {
        let mx = b.iter().cloned().fold(0.0f32, f32::max);
        for k in 0..3 {
            // Truncating encoder + bin-centre decoder: |error| <= half a step = mx / 256.
            assert!((a[k] - b[k]).abs() <= mx / 256.0 * 1.001, "{a:?} {b:?}");
        }
    }
}

#[test]
fn rgbe_signature_and_exposure_are_understood() {
    let m = test_map(32, 16);
    let bytes = hdr_bytes(&m);
    let (base, _) = load_hdr_bytes(&bytes, Path::new("a.hdr"), &LoadOptions::default()).unwrap();
    // `#?RGBE` signature.
    let nl = bytes.iter().position(|&b| b == b'\n').unwrap();
    let mut rgbe = b"#?RGBE".to_vec();
    rgbe.extend_from_slice(&bytes[nl..]);
    let (m2, _) = load_hdr_bytes(&rgbe, Path::new("b.hdr"), &LoadOptions::default()).unwrap();
    assert_eq!(m2, base);
    // EXPOSURE=2 means the stored values were doubled: they must come out halved.
    let mut exp = bytes[..nl + 1].to_vec();
    exp.extend_from_slice(b"EXPOSURE=2.0\n");
    exp.extend_from_slice(&bytes[nl + 1..]);
    let (m3, _) = load_hdr_bytes(&exp, Path::new("c.hdr"), &LoadOptions::default()).unwrap();
    for (a, b) in m3.pixels().iter().zip(base.pixels()) {
        for k in 0..3 {
            assert!((a[k] * 2.0 - b[k]).abs() <= 1e-6 * b[k].abs());
        }
    }
}

#[test]
fn channel_layouts_rgba_y_float_and_layer_prefix() {
    let (w, h) = (16, 8);
    let n = w * h;
    let ramp = |s: f32| (0..n).map(move |i| s * (i as f32 + 1.0));
    let opts = LoadOptions::default();
    // RGBA, float samples: alpha ignored.
    let b = write_channels(
        w,
        h,
        vec![
            ("A", FlatSamples::F32(ramp(-1.0).collect())),
            ("R", FlatSamples::F32(ramp(1.0).collect())),
            ("G", FlatSamples::F32(ramp(2.0).collect())),
            ("B", FlatSamples::F32(ramp(3.0).collect())),
        ],
        exr::compression::Compression::PIZ,
        LayerAttributes::default(),
    );
    let (m, r) = load_exr_bytes(&b, Path::new("rgba.exr"), &opts).unwrap();
    assert_eq!(r.channels, ["A", "B", "G", "R"]);
    assert_eq!(r.compression.as_deref(), Some("piz"));
    assert_eq!(r.negatives_clamped, 0, "alpha is not read");
    assert_eq!(m.get(0, 0), [1.0, 2.0, 3.0]);
    assert_eq!(
        m.get(h - 1, w - 1),
        [n as f32, 2.0 * n as f32, 3.0 * n as f32]
    );
    // Y only -> grey.
    let b = write_channels(
        w,
        h,
        vec![("Y", f16s(ramp(0.5)))],
        exr::compression::Compression::RLE,
        LayerAttributes::default(),
    );
    let (m, r) = load_exr_bytes(&b, Path::new("y.exr"), &opts).unwrap();
    assert_eq!(r.channels, ["Y"]);
    assert_eq!(m.get(0, 1), [1.0, 1.0, 1.0]);
    // Layer-prefixed, lower case.
    let b = write_channels(
        w,
        h,
        vec![
            ("rgba.r", f16s(ramp(1.0))),
            ("rgba.g", f16s(ramp(0.0))),
            ("rgba.b", f16s(ramp(0.25))),
        ],
        exr::compression::Compression::ZIP1,
        LayerAttributes::default(),
    );
    let (m, _) = load_exr_bytes(&b, Path::new("layer.exr"), &opts).unwrap();
    assert_eq!(m.get(0, 3), [4.0, 0.0, 1.0]);
}

#[test]
fn multi_part_file_uses_first_part_with_colour_channels() {
    let (w, h) = (16, 8);
    let n = w * h;
    let depth = Layer::new(
        (w, h),
        LayerAttributes::named("depth"),
        Encoding::default(),
        AnyChannels::sort(
            std::iter::once(AnyChannel::new("Z", FlatSamples::F32(vec![5.0; n])))
                .chain(std::iter::once(AnyChannel::new(
                    "X",
                    FlatSamples::F32(vec![6.0; n]),
                )))
                .collect(),
        ),
    );
    let beauty = Layer::new(
        (w, h),
        LayerAttributes::named("beauty"),
        Encoding::default(),
        AnyChannels::sort(
            [("R", 1.0f32), ("G", 2.0), ("B", 3.0)]
                .into_iter()
                .map(|(c, v)| AnyChannel::new(c, FlatSamples::F32(vec![v; n])))
                .collect(),
        ),
    );
    let mut buf = std::io::Cursor::new(Vec::new());
    Image::from_layers(
        exr::prelude::ImageAttributes::with_size((w, h)),
        vec![depth, beauty],
    )
    .write()
    .non_parallel()
    .to_buffered(&mut buf)
    .unwrap();
    let (m, r) = load_exr_bytes(
        buf.get_ref(),
        Path::new("multi.exr"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(r.channels, ["B", "G", "R"]);
    assert!(m.pixels().iter().all(|p| *p == [1.0, 2.0, 3.0]));
}

#[test]
fn tiled_mip_mapped_file_reads_the_largest_level() {
    use exr::math::RoundingMode;
    use exr::prelude::{Blocks, Levels, Vec2};
    let full = Vec2(32usize, 16usize);
    let levels: Vec<_> = exr::meta::mip_map_levels(RoundingMode::Up, full).collect();
    let chan = |name: &str, v: f32| {
        let data = levels
            .iter()
            .map(|(i, size)| FlatSamples::F32(vec![if *i == 0 { v } else { -9.0 }; size.area()]))
            .collect();
        AnyChannel::new(
            name,
            Levels::Mip {
                level_data: data,
                rounding_mode: RoundingMode::Up,
            },
        )
    };
    let layer = Layer::new(
        full,
        LayerAttributes::default(),
        Encoding {
            compression: exr::compression::Compression::ZIP16,
            blocks: Blocks::Tiles(Vec2(8, 8)),
            ..Encoding::default()
        },
        AnyChannels::sort(
            [chan("R", 1.0), chan("G", 2.0), chan("B", 3.0)]
                .into_iter()
                .collect(),
        ),
    );
    let mut buf = std::io::Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut buf)
        .unwrap();
    let (m, r) =
        load_exr_bytes(buf.get_ref(), Path::new("mip.exr"), &LoadOptions::default()).unwrap();
    assert_eq!((m.width(), m.height()), (32, 16));
    assert_eq!(
        r.negatives_clamped, 0,
        "the smaller levels (-9) are not read"
    );
    assert!(m.pixels().iter().all(|p| *p == [1.0, 2.0, 3.0]));
}

// ---------------------------------------------------------------------------------------------
// Bad files.

fn expect_err(path: &Path, opts: &LoadOptions) -> EnvError {
    let e = match load(path, opts) {
        Ok(_) => panic!("{} should not load", path.display()),
        Err(e) => e,
    };
    let msg = e.to_string();
    let file = path.file_name().unwrap().to_string_lossy();
    assert!(msg.contains(&*file), "message must name the file: {msg}");
    eprintln!("{msg}");
    e
}

#[test]
fn truncated_exr_is_invalid() {
    let e = expect_err(&invalid_fixture("truncated.exr"), &LoadOptions::default());
    assert!(matches!(e, EnvError::Invalid { .. }), "{e:?}");
}

#[test]
fn zero_length_file_is_invalid() {
    let e = expect_err(&invalid_fixture("empty.exr"), &LoadOptions::default());
    assert!(matches!(e, EnvError::Invalid { .. }), "{e:?}");
    assert!(e.to_string().contains("empty"));
}

#[test]
fn wrong_magic_is_invalid() {
    let e = expect_err(&invalid_fixture("wrong_magic.exr"), &LoadOptions::default());
    assert!(matches!(e, EnvError::Invalid { .. }), "{e:?}");
    // The same bytes through the EXR entry point directly.
    let bytes = std::fs::read(invalid_fixture("wrong_magic.exr")).unwrap();
    let e = load_exr_bytes(&bytes, Path::new("x.exr"), &LoadOptions::default()).unwrap_err();
    assert!(matches!(e, EnvError::Invalid { .. }), "{e:?}");
}

#[test]
fn missing_file_is_io() {
    let e = expect_err(
        &invalid_fixture("does_not_exist.exr"),
        &LoadOptions::default(),
    );
    assert!(matches!(e, EnvError::Io { .. }), "{e:?}");
}

#[test]
fn nan_exr_rejected_or_zeroed_by_policy() {
    let p = invalid_fixture("nan.exr");
    let e = expect_err(&p, &LoadOptions::default());
    match e {
        EnvError::NonFinite {
            count,
            first_row,
            first_col,
            channel,
            ..
        } => {
            assert_eq!((count, first_row, first_col, channel), (2, 3, 5, "G"));
        }
        other => panic!("{other:?}"),
    }
    let opts = LoadOptions {
        non_finite: NonFinitePolicy::Zero,
        ..LoadOptions::default()
    };
    let (m, r) = load(&p, &opts).unwrap();
    assert_eq!(r.non_finite_replaced, 2);
    assert_eq!(m.get(3, 5)[1], 0.0);
    assert_eq!(m.get(7, 1)[0], 0.0);
    assert!(m.pixels().iter().flatten().all(|v| v.is_finite()));
}

#[test]
fn non_finite_policy_is_kebab_case_in_config() {
    #[derive(serde::Deserialize)]
    struct C {
        p: NonFinitePolicy,
    }
    let c: C = toml::from_str("p = \"zero\"").unwrap();
    assert_eq!(c.p, NonFinitePolicy::Zero);
    let c: C = toml::from_str("p = \"reject\"").unwrap();
    assert_eq!(c.p, NonFinitePolicy::Reject);
}

#[test]
fn non_2_to_1_is_rejected_unless_allowed() {
    let p = invalid_fixture("aspect_3x1.exr");
    let e = expect_err(&p, &LoadOptions::default());
    assert!(
        matches!(
            e,
            EnvError::AspectRatio {
                width: 48,
                height: 16,
                ..
            }
        ),
        "{e:?}"
    );
    let opts = LoadOptions {
        any_aspect: true,
        ..LoadOptions::default()
    };
    let (m, _) = load(&p, &opts).unwrap();
    assert_eq!((m.width(), m.height()), (48, 16));
}

#[test]
fn undecodable_codec_is_unsupported() {
    // HTJ2K (codec id 10): valid header the `exr` crate cannot decode.
    let e = expect_err(&invalid_fixture("htj2k.exr"), &LoadOptions::default());
    match &e {
        EnvError::Unsupported { what, hint, .. } => {
            assert!(what.contains("htj2k256"), "{what}");
            assert!(hint.contains("oiiotool"), "{hint}");
        }
        other => panic!("{other:?}"),
    }
    // A future file format version (3): the `exr` crate's own NotSupported error.
    let e = expect_err(
        &invalid_fixture("future_version.exr"),
        &LoadOptions::default(),
    );
    assert!(matches!(e, EnvError::Unsupported { .. }), "{e:?}");
    // An unknown codec id (200) is no codec at all: the crate drops the attribute as corrupt.
    let mut b = std::fs::read(invalid_fixture("htj2k.exr")).unwrap();
    let at = compression_byte_offset(&b);
    b[at] = 200;
    let e =
        load_exr_bytes(&b, Path::new("unknown_codec.exr"), &LoadOptions::default()).unwrap_err();
    assert!(matches!(e, EnvError::Invalid { .. }), "{e:?}");
}

#[test]
fn unusable_layouts_are_unsupported() {
    let e = expect_err(&invalid_fixture("no_rgb.exr"), &LoadOptions::default());
    match &e {
        EnvError::Unsupported { what, .. } => assert!(what.contains("X, Z"), "{what}"),
        other => panic!("{other:?}"),
    }
    let e = expect_err(&invalid_fixture("cube.exr"), &LoadOptions::default());
    match &e {
        EnvError::Unsupported { hint, .. } => assert!(hint.contains("exrenvmap"), "{hint}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn truncated_and_corrupt_hdr_are_invalid() {
    let bytes = hdr_bytes(&test_map(64, 32));
    let opts = LoadOptions::default();
    for cut in [3, 20, bytes.len() / 2, bytes.len() - 1] {
        let e = load_hdr_bytes(&bytes[..cut], Path::new("cut.hdr"), &opts).unwrap_err();
        assert!(matches!(e, EnvError::Invalid { .. }), "cut {cut}: {e:?}");
        assert!(e.to_string().contains("cut.hdr"));
    }
    // A header claiming a huge image is refused before any allocation.
    let s =
        String::from_utf8_lossy(&bytes).replacen("-Y 32 +X 64", "-Y 2000000000 +X 4000000000", 1);
    let e = load_hdr_bytes(s.as_bytes(), Path::new("huge.hdr"), &opts).unwrap_err();
    assert!(matches!(e, EnvError::Invalid { .. }), "{e:?}");
    // A flipped orientation is a valid file we do not read.
    let s = String::from_utf8_lossy(&bytes).replacen("-Y 32 +X 64", "+Y 32 +X 64", 1);
    let e = load_hdr_bytes(s.as_bytes(), Path::new("flip.hdr"), &opts).unwrap_err();
    assert!(matches!(e, EnvError::Unsupported { .. }), "{e:?}");
}

// ---------------------------------------------------------------------------------------------
// Writing.

#[test]
fn write_exr_round_trips_float_exactly_and_half_to_half_precision() {
    let dir = tempfile::tempdir().unwrap();
    let m = test_map(64, 32);
    let p = dir.path().join("float.exr");
    write_exr(&p, &m, false).unwrap();
    let (back, r) = load_ok(&p);
    assert_eq!(back, m);
    assert_eq!(r.compression.as_deref(), Some("zip"));
    assert_eq!(r.channels, ["B", "G", "R"]);

    let p = dir.path().join("half.exr");
    write_exr(&p, &m, true).unwrap();
    // Overwrite in place (atomic rename over an existing file).
    write_exr(&p, &m, true).unwrap();
    let (back, _) = load_ok(&p);
    for (a, b) in back.pixels().iter().zip(m.pixels()) {
        for k in 0..3 {
            assert!(
                (a[k] - b[k]).abs() <= b[k].abs() * 4.9e-4 + 6e-8,
                "{a:?} {b:?}"
            );
        }
    }
    // No temporary files are left behind.
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["float.exr", "half.exr"]);
}

#[test]
fn write_exr_half_saturates_instead_of_overflowing() {
    let dir = tempfile::tempdir().unwrap();
    let mut m = test_map(8, 4);
    m.pixels_mut()[0] = [1e6, 70000.0, 1.0];
    let p = dir.path().join("big.exr");
    write_exr(&p, &m, true).unwrap();
    let (back, _) = load_ok(&p);
    assert_eq!(back.get(0, 0), [65504.0, 65504.0, 1.0]);
}

#[test]
fn write_exr_into_missing_directory_is_io_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("no/such/dir/out.exr");
    let e = write_exr(&p, &test_map(8, 4), true).unwrap_err();
    assert!(matches!(e, EnvError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("out.exr"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Never panic.

mod never_panic {
    use super::*;
    use proptest::prelude::*;

    fn small_exr() -> Vec<u8> {
        rgb_exr_bytes(&test_map(32, 16), exr::compression::Compression::ZIP16)
    }
    fn small_piz_exr() -> Vec<u8> {
        rgb_exr_bytes(&test_map(32, 16), exr::compression::Compression::PIZ)
    }
    fn small_hdr() -> Vec<u8> {
        hdr_bytes(&test_map(32, 16))
    }

    fn mutate(mut b: Vec<u8>, cut: usize, edits: &[(usize, u8)]) -> Vec<u8> {
        for &(i, v) in edits {
            let i = i % b.len();
            b[i] = v;
        }
        // Half of the cases keep the full length, the other half are truncated (possibly to nothing).
        let cut = cut % (2 * b.len());
        b.truncate(cut);
        b
    }

    fn edits() -> impl Strategy<Value = (usize, Vec<(usize, u8)>)> {
        (
            any::<usize>(),
            proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, failure_persistence: None, ..ProptestConfig::default() })]

        #[test]
        fn mutated_exr_never_panics((cut, e) in edits(), piz in any::<bool>()) {
            let b = mutate(if piz { small_piz_exr() } else { small_exr() }, cut, &e);
            let _ = load_exr_bytes(&b, Path::new("fuzz.exr"), &LoadOptions { any_aspect: true, non_finite: NonFinitePolicy::Zero });
        }

        #[test]
        fn mutated_hdr_never_panics((cut, e) in edits()) {
            let b = mutate(small_hdr(), cut, &e);
            let _ = load_hdr_bytes(&b, Path::new("fuzz.hdr"), &LoadOptions { any_aspect: true, non_finite: NonFinitePolicy::Zero });
        }
    }

    /// Header-targeted mutations: flip bytes only in the first 400 bytes, where the dimensions,
    /// channel list and offset table live.
    #[test]
    fn header_mutations_never_panic() {
        let exr = small_exr();
        let hdr = small_hdr();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let opts = LoadOptions {
            any_aspect: true,
            non_finite: NonFinitePolicy::Zero,
        };
        let mut errors = 0;
        for _ in 0..200 {
            let mut a = exr.clone();
            let mut b = hdr.clone();
            for _ in 0..1 + next() % 3 {
                let i = (next() % 400) as usize;
                let (la, lb) = (a.len(), b.len());
                a[i % la] = next() as u8;
                b[(i % 80) % lb] = next() as u8;
            }
            errors += usize::from(load_exr_bytes(&a, Path::new("h.exr"), &opts).is_err());
            errors += usize::from(load_hdr_bytes(&b, Path::new("h.hdr"), &opts).is_err());
        }
        eprintln!("header mutations: {errors} of 400 were rejected, none panicked");
    }
}

// ---------------------------------------------------------------------------------------------
// Fixture generator: `cargo test --release --test core -- --ignored regenerate_invalid_fixtures`.

#[test]
#[ignore = "regenerates tests/data/envmaps/invalid/"]
fn regenerate_invalid_fixtures() {
    let dir = data_dir().join("invalid");
    std::fs::create_dir_all(&dir).unwrap();
    let put = |n: &str, b: &[u8]| std::fs::write(dir.join(n), b).unwrap();
    let zip = exr::compression::Compression::ZIP16;
    let m = test_map(32, 16);
    let good = rgb_exr_bytes(&m, zip);
    put("truncated.exr", &good[..good.len() * 6 / 10]);
    put("empty.exr", b"");
    put(
        "wrong_magic.exr",
        b"\x89PNG\r\n\x1a\n this is not an OpenEXR file\n",
    );
    // NaN in G at (row 3, col 5), +Inf in R at (row 7, col 1).
    let mut px = m.pixels().to_vec();
    px[3 * 32 + 5][1] = f32::NAN;
    px[7 * 32 + 1][0] = f32::INFINITY;
    put(
        "nan.exr",
        &rgb_exr_bytes(&EnvMap::from_pixels(32, 16, px), zip),
    );
    put("aspect_3x1.exr", &rgb_exr_bytes(&test_map(48, 16), zip));
    let mut htj2k = good.clone();
    let at = compression_byte_offset(&htj2k);
    assert_eq!(htj2k[at], 3, "ZIP16");
    htj2k[at] = 10; // HTJ2K256: 256 lines per block, still one block for 16 rows
    put("htj2k.exr", &htj2k);
    let mut future = good.clone();
    assert_eq!(future[4], 2, "version 2");
    future[4] = 3;
    put("future_version.exr", &future);
    let n = 32 * 16;
    put(
        "no_rgb.exr",
        &write_channels(
            32,
            16,
            vec![
                ("X", f16s((0..n).map(|_| 1.0))),
                ("Z", f16s((0..n).map(|_| 2.0))),
            ],
            zip,
            LayerAttributes::default(),
        ),
    );
    let attrs = LayerAttributes {
        environment_map: Some(exr::meta::attribute::EnvironmentMap::Cube),
        ..LayerAttributes::default()
    };
    let px = m.pixels();
    put(
        "cube.exr",
        &write_channels(
            32,
            16,
            vec![
                ("R", f16s(px.iter().map(|p| p[0]))),
                ("G", f16s(px.iter().map(|p| p[1]))),
                ("B", f16s(px.iter().map(|p| p[2]))),
            ],
            zip,
            attrs,
        ),
    );
}
