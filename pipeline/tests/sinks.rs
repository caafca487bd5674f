//! Sink tests: EXR output read back by the exr crate with its attributes, PNG tone mapping and
//! sRGB encoding, Y4M structure (decoded and counted by ffprobe when it is on PATH), sink specs.

use relume_pipeline::recording::read_exr_frame;
use relume_pipeline::sink::{
    open_sink, srgb_encode, Display8, ExrCompression, ExrSequenceSink, PngSequenceSink, SinkError,
    ToneMap, Y4mChroma, Y4mSink,
};
use relume_pipeline::{AttrValue, BufferPool, Image, Layout, OutputFrame, Sink};
use std::process::Command;

fn gradient(w: usize, h: usize, k: f32) -> Image<f32> {
    let mut img = Image::<f32>::new(w, h, Layout::Planar);
    for y in 0..h {
        for x in 0..w {
            img.set(x, y, [k * x as f32 / w as f32, y as f32 / h as f32, 0.25]);
        }
    }
    img
}

fn write_frames(sink: &mut dyn Sink, frames: &[Image<f32>], attrs: &[(String, AttrValue)]) {
    for (k, img) in frames.iter().enumerate() {
        sink.write(&OutputFrame {
            step: k as u64,
            sequence: k as u64,
            timestamp: k as f64 / 25.0,
            image: img,
            attributes: attrs,
        })
        .unwrap();
    }
    sink.finish().unwrap();
}

#[test]
fn exr_sink_output_is_readable_with_attributes() {
    for compression in [ExrCompression::Zip, ExrCompression::Piz] {
        let dir = tempfile::tempdir().unwrap();
        let mut sink = ExrSequenceSink::new(dir.path(), "relit", 30.0)
            .unwrap()
            .compression(compression);
        let attrs = vec![
            (
                "relume.weights".to_string(),
                AttrValue::FloatVec(vec![0.5, -1.25, 2.0]),
            ),
            ("relume.emRotation".to_string(), AttrValue::Float(12.5)),
            (
                "relume.env".to_string(),
                AttrValue::Text("grace.exr".into()),
            ),
        ];
        let img = gradient(16, 8, 3.0);
        write_frames(&mut sink, std::slice::from_ref(&img), &attrs);
        let path = dir.path().join("relit.000000.exr");
        let meta = exr::meta::MetaData::read_from_file(&path, false).unwrap();
        let h = &meta.headers[0];
        assert_eq!(h.own_attributes.frames_per_second, Some((30, 1)));
        let ch = h.shared_attributes.chromaticities.expect("chromaticities");
        assert!((ch.red.0 - 0.64).abs() < 1e-6 && (ch.white.1 - 0.329).abs() < 1e-6);
        let other = &h.own_attributes.other;
        let get = |k: &str| {
            other
                .get(&exr::meta::attribute::Text::from(k))
                .cloned()
                .unwrap_or_else(|| panic!("{k} missing: {other:?}"))
        };
        match get("relume.weights") {
            exr::meta::attribute::AttributeValue::Custom { kind, bytes } => {
                assert_eq!(kind.to_string(), "floatvector");
                let v: Vec<f32> = bytes
                    .chunks(4)
                    .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                    .collect();
                assert_eq!(v, vec![0.5, -1.25, 2.0]);
            }
            v => panic!("weights stored as {v:?}"),
        }
        assert_eq!(
            get("relume.emRotation"),
            exr::meta::attribute::AttributeValue::F32(12.5)
        );
        assert_eq!(
            get("relume.env"),
            exr::meta::attribute::AttributeValue::Text("grace.exr".into())
        );
        assert_eq!(
            h.channels.list[0].sample_type,
            exr::meta::attribute::SampleType::F16
        );
        let back = read_exr_frame(&path, 0, &BufferPool::new(1)).unwrap();
        for (x, y) in [(0, 0), (15, 7), (9, 3)] {
            let (a, b) = (img.get(x, y), back.get(x, y));
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() <= a[c].abs() * 1e-3,
                    "({x},{y}) {a:?} vs {b:?}"
                );
            }
        }
    }
}

#[test]
fn png_sink_tone_maps_and_encodes_srgb() {
    let dir = tempfile::tempdir().unwrap();
    let mut img = Image::<f32>::new(4, 1, Layout::Interleaved);
    img.set(0, 0, [0.0, 0.5, 1.0]);
    img.set(1, 0, [2.0, 0.001, -1.0]);
    for (name, tm, exposure) in [("c", ToneMap::Clamp, 0.0), ("r", ToneMap::Reinhard, 1.0)] {
        let mut sink = PngSequenceSink::new(
            dir.path(),
            name,
            Display8 {
                tonemap: tm,
                exposure,
            },
        )
        .unwrap();
        write_frames(&mut sink, std::slice::from_ref(&img), &[]);
        let png = image::open(dir.path().join(format!("{name}.000000.png")))
            .unwrap()
            .to_rgb8();
        let q = |v: f32| (srgb_encode(v) * 255.0 + 0.5) as u8;
        match tm {
            ToneMap::Clamp => {
                assert_eq!(png.get_pixel(0, 0).0, [0, q(0.5), 255]);
                assert_eq!(png.get_pixel(1, 0).0, [255, q(0.001), 0]);
            }
            ToneMap::Reinhard => {
                // exposure +1: 0.5 -> 1.0 -> 0.5 after Reinhard.
                assert_eq!(png.get_pixel(0, 0).0[1], q(0.5));
                assert_eq!(png.get_pixel(1, 0).0[0], q(0.8));
            }
        }
    }
    assert_eq!(q_mid(), 188, "sRGB(0.5) = 188");
    assert!("bogus"
        .parse::<ToneMap>()
        .unwrap_err()
        .to_string()
        .contains("reinhard"));
    // As a sink error, the unknown name reads as it always has.
    let e = SinkError::from("bogus".parse::<ToneMap>().unwrap_err());
    assert!(
        matches!(&e, SinkError::InvalidOption { option, value, .. }
            if option == "tonemap" && value == "bogus"),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        "sink: `tonemap` = \"bogus\": `clamp` or `reinhard`"
    );
}

fn q_mid() -> u8 {
    (srgb_encode(0.5) * 255.0 + 0.5) as u8
}

fn have(tool: &str) -> bool {
    Command::new(tool)
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn y4m_output_has_the_right_structure_and_decodes() {
    let frames: Vec<_> = (0..7)
        .map(|k| gradient(32, 18, 1.0 + k as f32 * 0.1))
        .collect();
    for (chroma, tag, bytes) in [
        (Y4mChroma::C444, "C444", 32 * 18 * 3),
        (Y4mChroma::C420Jpeg, "C420jpeg", 32 * 18 * 3 / 2),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.y4m");
        let mut sink = Y4mSink::new(&path, 25.0, chroma, Display8::default()).unwrap();
        write_frames(&mut sink, &frames, &[]);
        let data = std::fs::read(&path).unwrap();
        let header_end = data.iter().position(|&b| b == b'\n').unwrap();
        let header = std::str::from_utf8(&data[..header_end]).unwrap();
        assert_eq!(
            header,
            format!("YUV4MPEG2 W32 H18 F25:1 Ip A1:1 {tag} XCOLORRANGE=FULL")
        );
        assert_eq!(data.len(), header_end + 1 + 7 * (6 + bytes));
        // Decoded by an independent reader; a missing ffprobe fails the test, never skips it.
        assert!(
            have("ffprobe"),
            "ffprobe is not on PATH: install Debian's ffmpeg package (.ci/run does)"
        );
        {
            let out = Command::new("ffprobe")
                .args([
                    "-v",
                    "error",
                    "-count_frames",
                    "-select_streams",
                    "v:0",
                    "-show_entries",
                    "stream=nb_read_frames,width,height",
                    "-of",
                    "csv=p=0",
                ])
                .arg(&path)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let text = String::from_utf8_lossy(&out.stdout);
            assert_eq!(text.trim(), "32,18,7", "ffprobe says {text}");
        }
    }
    // 4:2:0 needs even sizes.
    let mut sink = Y4mSink::new(
        tempfile::tempdir().unwrap().path().join("o.y4m"),
        25.0,
        Y4mChroma::C420Jpeg,
        Display8::default(),
    )
    .unwrap();
    let odd = gradient(5, 4, 1.0);
    let e = sink
        .write(&OutputFrame {
            step: 0,
            sequence: 0,
            timestamp: 0.0,
            image: &odd,
            attributes: &[],
        })
        .unwrap_err();
    assert!(e.to_string().contains("even"), "{e}");
}

#[test]
fn sink_specs_parse_and_reject_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().display();
    let mut s = open_sink(
        &format!("exr:{d}/take.%06d.exr"),
        25.0,
        Display8::default(),
        false,
    )
    .unwrap();
    write_frames(&mut s, &[gradient(4, 4, 1.0)], &[]);
    assert!(dir.path().join("take.000000.exr").exists());
    let mut s = open_sink(&format!("png:{d}/png"), 25.0, Display8::default(), false).unwrap();
    write_frames(&mut s, &[gradient(4, 4, 1.0)], &[]);
    assert!(dir.path().join("png/frame.000000.png").exists());
    for bad in ["nope", "exr:", "mp4:x", "y4m:"] {
        let e = open_sink(bad, 25.0, Display8::default(), false)
            .err()
            .expect(bad);
        assert!(e.to_string().contains("sink"), "{e}");
    }
    #[cfg(not(feature = "v4l2"))]
    assert!(
        open_sink("v4l2:/dev/video9", 25.0, Display8::default(), false)
            .err()
            .unwrap()
            .to_string()
            .contains("--features v4l2")
    );
}

/// A write whose directory is gone, or whose path runs through a regular file, fails with an
/// error that names the file (or directory) it was touching.
#[test]
fn io_errors_name_the_path() {
    use relume_pipeline::sink::{open, SinkSpec};
    use relume_pipeline::SinkError;
    let dir = tempfile::tempdir().unwrap();
    let frame = gradient(4, 4, 1.0);
    let out = OutputFrame {
        step: 3,
        sequence: 0,
        timestamp: 0.0,
        image: &frame,
        attributes: &[],
    };
    for kind in ["exr", "exr-piz", "png"] {
        let sub = dir.path().join(format!("gone-{kind}"));
        let spec: SinkSpec = format!("{kind}:{}/relit.%06d.{}", sub.display(), &kind[..3])
            .parse()
            .unwrap();
        let mut sink = open(&spec, 25.0, Display8::default(), false).unwrap();
        std::fs::remove_dir_all(&sub).unwrap();
        let e = sink.write(&out).unwrap_err();
        let want = sub.join(format!("relit.000003.{}", &kind[..3]));
        assert!(
            matches!(&e, SinkError::Io { path, .. } if *path == want),
            "{kind}: {e:?}"
        );
        assert!(e.to_string().contains(&*want.to_string_lossy()), "{e}");
    }
    // A "directory" that is a regular file: creating the sink fails naming it.
    let file = dir.path().join("plain-file");
    std::fs::write(&file, b"x").unwrap();
    for spec in [
        format!("exr:{}/sub", file.display()),
        format!("png:{}/sub", file.display()),
        format!("y4m:{}/out.y4m", file.display()),
    ] {
        let e = open_sink(&spec, 25.0, Display8::default(), false)
            .err()
            .expect(&spec);
        assert!(matches!(e, SinkError::Io { .. }), "{spec}: {e:?}");
        assert!(e.to_string().contains("plain-file/"), "{spec}: {e}");
    }
}
