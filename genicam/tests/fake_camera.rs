//! A GenICam camera over real GigE Vision on the loopback interface: Aravis's fake camera serves
//! known frames, [`GenicamSource`] reads them, and every delivered frame must equal the frame the
//! camera filled at that index, through unpacking and the camera model. Each test runs itself
//! again inside a network namespace of its own with only loopback up (`unshare --net`), so that
//! GigE Vision discovery never leaves the machine; it needs Aravis and root (CI runs it).
#![cfg(feature = "aravis")]

use relume_genicam::fake::{FakeFrames, FakeGige};
use relume_genicam::netns::in_private_network;
use relume_genicam::{FeatureValue, GenicamSettings, GenicamSource, PixelFormat};
use relume_ingest::{CameraSettings, CaptureSchedule};
use relume_pipeline::image::BufferPool;
use relume_pipeline::source::Source;
use std::process::Command;
use std::time::Duration;

/// Frame `k`: a gradient that moves with `k`, full 16-bit range.
fn frames(w: u32, h: u32, n: usize) -> FakeFrames {
    let frames = (0..n)
        .map(|k| {
            (0..w * h)
                .map(|i| ((i as usize * 977 + k * 7919) % 65536) as u16)
                .collect()
        })
        .collect();
    FakeFrames {
        width: w,
        height: h,
        frames,
    }
}

fn settings(format: &str, n: u64) -> GenicamSettings {
    GenicamSettings {
        pixel_format: PixelFormat::from_name(format),
        features: vec![("AcquisitionFrameRate".into(), FeatureValue::Float(50.0))],
        frames: Some(n),
        timeout: Duration::from_secs(3),
        ..GenicamSettings::new("127.0.0.1")
    }
}

fn schedule() -> CaptureSchedule {
    CaptureSchedule {
        fps: Some(50.0),
        conditions: vec!["a".into(), "b".into()],
        tracking_period: None,
    }
}

#[test]
#[ignore = "needs aravis (libaravis-dev) and root for a network namespace"]
fn mono_formats_arrive_exactly_with_monotone_timestamps() {
    if !in_private_network("mono_formats_arrive_exactly_with_monotone_timestamps") {
        return;
    }
    let (w, h, n) = (64u32, 48u32, 12usize);
    let served = frames(w, h, n);
    let _cam = FakeGige::start("127.0.0.1", "GV01", served.clone(), 0.0).unwrap();
    for format in [
        "Mono16",
        "Mono12",
        "Mono12Packed",
        "Mono12p",
        "Mono10p",
        "Mono8",
    ] {
        let f = PixelFormat::from_name(format).unwrap();
        let cam = CameraSettings {
            white_level: Some(((1u32 << f.bits) - 1) as f32),
            ..CameraSettings::default()
        };
        let mut src = GenicamSource::open(
            settings(format, n as u64),
            schedule(),
            cam,
            BufferPool::new(8),
        )
        .unwrap_or_else(|e| panic!("{format}: {e}"));
        assert_eq!(src.format(), f);
        let info = src.info();
        assert_eq!((info.width, info.height), (w as usize, h as usize));
        let mut last_t = -1.0;
        let mut got = 0;
        while let Some((meta, frame)) = src.next_frame().unwrap() {
            assert!(meta.timestamp > last_t, "{format}: timestamps rise");
            last_t = meta.timestamp;
            got += 1;
            let k = meta.index as usize % n;
            let want: Vec<f32> = served.frames[k]
                .iter()
                .map(|&c| f32::from(c >> (16 - f.bits)))
                .collect();
            let got = &src.last_codes().code;
            let wrong = got.iter().zip(&want).filter(|(a, b)| a != b).count();
            assert!(
                got.len() == want.len() && wrong == 0,
                "{format}: frame {}: {wrong} of {} codes differ (first: {:?} against {:?})",
                meta.index,
                want.len(),
                &got[..4],
                &want[..4]
            );
            assert_eq!(frame.data().len(), 3 * (w * h) as usize);
        }
        assert!(got > 0, "{format}: frames arrived");
        let drops = src.drops().lock().unwrap().clone();
        eprintln!("{format}: {got} frames, {drops}");
    }
}

/// `arv-fake-gv-camera-0.8` (Aravis's own tool, its own test pattern) killed when dropped.
struct Tool(std::process::Child);

impl Drop for Tool {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
#[ignore = "needs aravis-tools (arv-fake-gv-camera-0.8) and root for a network namespace"]
fn aravis_fake_camera_tool_formats_sizes_and_frame_timing() {
    if !in_private_network("aravis_fake_camera_tool_formats_sizes_and_frame_timing") {
        return;
    }
    let _tool = Tool(
        Command::new("arv-fake-gv-camera-0.8")
            .args(["-i", "127.0.0.1", "-s", "GV02"])
            .spawn()
            .expect("arv-fake-gv-camera-0.8 (Debian aravis-tools)"),
    );
    let fps = 50.0;
    for format in ["Mono8", "Mono16", "BayerRG8"] {
        let f = PixelFormat::from_name(format).unwrap();
        let settings = GenicamSettings {
            features: vec![
                ("PixelFormat".into(), FeatureValue::Str(format.into())),
                ("Width".into(), FeatureValue::Int(320)),
                ("Height".into(), FeatureValue::Int(240)),
                ("AcquisitionFrameRate".into(), FeatureValue::Float(fps)),
            ],
            frames: Some(25),
            timeout: Duration::from_secs(3),
            ..GenicamSettings::new("127.0.0.1")
        };
        // The tool may take a moment to answer on the new interface.
        let t = std::time::Instant::now();
        let mut src = loop {
            match GenicamSource::open(
                settings.clone(),
                schedule(),
                CameraSettings::default(),
                BufferPool::new(8),
            ) {
                Ok(s) => break s,
                Err(e) if t.elapsed() < Duration::from_secs(10) => {
                    eprintln!("{format}: {e}; again");
                    std::thread::sleep(Duration::from_millis(200));
                }
                Err(e) => panic!("{format}: {e}"),
            }
        };
        assert_eq!(src.format(), f, "the camera reports the format set");
        let info = src.info();
        assert_eq!(
            (info.width, info.height),
            (320, 240),
            "{format}: the size set"
        );
        let mut times = Vec::new();
        let mut indices = Vec::new();
        while let Some((meta, frame)) = src.next_frame().unwrap() {
            assert_eq!(frame.data().len(), 3 * 320 * 240);
            let codes = &src.last_codes().code;
            assert!(
                codes.iter().any(|&c| c > 0.0),
                "{format}: the tool's pattern arrives"
            );
            times.push(meta.timestamp);
            indices.push(meta.index);
        }
        assert!(times.len() >= 20, "{format}: {} frames", times.len());
        assert!(
            times.windows(2).all(|w| w[1] > w[0]),
            "{format}: timestamps rise"
        );
        assert!(
            indices.windows(2).all(|w| w[1] > w[0]),
            "{format}: indices rise"
        );
        // The camera's clock stamps frames one period apart: the median interval per index step
        // is the period, within a 10% budget for the fake camera's software timer.
        let mut dt: Vec<f64> = times
            .windows(2)
            .zip(indices.windows(2))
            .map(|(t, i)| (t[1] - t[0]) / (i[1] - i[0]) as f64)
            .collect();
        dt.sort_by(f64::total_cmp);
        let median = dt[dt.len() / 2];
        assert!(
            (median * fps - 1.0).abs() < 0.1,
            "{format}: median frame interval {median} s at {fps} fps"
        );
        let drops = src.drops().lock().unwrap().clone();
        assert_eq!(drops.frames_lost(), 0, "{format}: {drops}");
    }
    // A feature the camera lacks, or a value it refuses, is an error naming it.
    for (name, value) in [
        ("NoSuchFeature", FeatureValue::Int(1)),
        ("PixelFormat", FeatureValue::Str("YUV422Packed_Nope".into())),
    ] {
        let settings = GenicamSettings {
            features: vec![(name.into(), value)],
            ..GenicamSettings::new("127.0.0.1")
        };
        let e = GenicamSource::open(
            settings,
            schedule(),
            CameraSettings::default(),
            BufferPool::new(4),
        )
        .err()
        .unwrap_or_else(|| panic!("{name} must be refused"))
        .to_string();
        assert!(e.contains(name), "{e}");
    }
}
