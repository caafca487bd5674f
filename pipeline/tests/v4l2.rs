//! The V4L2 capture source and loopback sink (feature `v4l2`): a missing device, or one that is not
//! a video device, is a clear error naming it, before anything streams. (No camera or
//! v4l2loopback device exists on CI, so streaming itself is not exercised here: tools/v4l2-guest/
//! does that in a qemu guest.) The YUYV conversion is tested without a device.
#![cfg(feature = "v4l2")]

use relume_pipeline::image::BufferPool;
use relume_pipeline::sink::{open_sink, Display8};

#[test]
fn missing_loopback_device_is_an_error_naming_it() {
    let e = open_sink(
        "v4l2:/dev/video-relume-missing",
        30.0,
        Display8::default(),
        false,
    )
    .err()
    .expect("no such device");
    let m = e.to_string();
    assert!(m.contains("/dev/video-relume-missing"), "{m}");
}

#[test]
fn a_file_that_is_not_a_video_device_is_refused_by_the_sink() {
    let e = open_sink("v4l2:/dev/null", 30.0, Display8::default(), false)
        .err()
        .expect("/dev/null is not an output device");
    assert!(e.to_string().contains("/dev/null"), "{e}");
}

#[test]
fn missing_camera_is_an_error_naming_it() {
    let e = relume_pipeline::source::V4l2Source::open(
        "/dev/video-relume-missing",
        640,
        480,
        30.0,
        BufferPool::new(4),
    )
    .err()
    .expect("no such camera");
    assert!(e.to_string().contains("/dev/video-relume-missing"), "{e}");
}

#[test]
fn a_file_that_is_not_a_video_device_is_refused_by_the_capture_source() {
    let e =
        relume_pipeline::source::V4l2Source::open("/dev/null", 64, 64, 30.0, BufferPool::new(2))
            .err()
            .expect("/dev/null is not a camera");
    assert!(e.to_string().contains("/dev/null"), "{e}");
}

#[test]
fn zero_buffers_is_refused_before_the_device_is_touched() {
    let mut cfg = relume_pipeline::source::V4l2Config::new(64, 64, 30.0);
    cfg.buffers = 0;
    let e = relume_pipeline::source::V4l2Source::open_with(
        "/dev/video-relume-missing",
        &cfg,
        BufferPool::new(2),
    )
    .err()
    .expect("0 buffers");
    let m = e.to_string();
    assert!(
        m.contains("/dev/video-relume-missing") && m.contains("buffers"),
        "{m}"
    );
}

#[test]
fn strided_yuyv_converts_like_packed_and_short_buffers_are_errors() {
    use relume_pipeline::image::{Frame, Layout};
    use relume_pipeline::source::{pack_yuyv, yuyv_to_linear, YuyvError, YuyvLayout};
    // 6x3 gradient, rows padded to 16 bytes with garbage.
    let (w, h, stride) = (6, 3, 16);
    let mut strided = vec![0xEE; stride * h];
    let mut packed = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let px = [20 + (30 * x + 7 * y) as u8, 100 + (10 * y) as u8];
            strided[y * stride + 2 * x..][..2].copy_from_slice(&px);
            packed.extend_from_slice(&px);
        }
    }
    let ls = YuyvLayout::new(w, h, stride).unwrap();
    let lp = YuyvLayout::packed(w, h).unwrap();
    let mut a = Frame::new(w, h, Layout::Planar);
    let mut b = Frame::new(w, h, Layout::Planar);
    yuyv_to_linear(&strided, ls, &mut a).unwrap();
    yuyv_to_linear(&packed, lp, &mut b).unwrap();
    assert_eq!(a, b);
    let mut out = Vec::new();
    pack_yuyv(&strided, ls, &mut out).unwrap();
    assert_eq!(out, packed);
    assert!(matches!(
        yuyv_to_linear(&strided[..ls.min_bytes() - 1], ls, &mut a),
        Err(YuyvError::Short { .. })
    ));
}
