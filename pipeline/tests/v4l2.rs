//! The V4L2 capture source and loopback sink (feature `v4l2`): a missing device, or one that is not
//! a video device, is a clear error naming it, before anything streams. (No camera or
//! v4l2loopback device exists on CI, so streaming itself is not exercised here.)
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
