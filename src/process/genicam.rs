//! A GenICam camera as a run's source: `[source] genicam = "<camera id>"` with its
//! `[source.features]` (feature `genicam`, through Aravis). Without the feature, naming one is
//! an error that says how to build relume with it.

use super::basis::CaptureBasis;
use super::config::GenicamSpec;
use super::plan::Schedule;
use anyhow::Result;
use relume_pipeline::source::Source;

/// Opens the camera of `g` for the capture basis `cb` (its condition order is the schedule).
///
/// # Errors
/// The camera cannot be found, opened or configured (the message names it and the feature), or
/// relume was built without the `genicam` feature.
#[cfg(feature = "genicam")]
pub(super) fn open(cb: &CaptureBasis, g: &GenicamSpec) -> Result<(Box<dyn Source>, Schedule)> {
    use relume_ingest::CaptureSchedule;
    use relume_pipeline::image::BufferPool;
    let n = cb.set.conditions.len();
    let schedule = CaptureSchedule {
        fps: g.fps,
        conditions: cb.set.conditions.iter().map(|c| c.name.clone()).collect(),
        tracking_period: g.tracking_period,
    };
    let src = relume_genicam::GenicamSource::open(
        g.settings.clone(),
        schedule,
        g.camera.clone(),
        BufferPool::new(4 * n + 8),
    )?;
    let info = src.info();
    let stats = src.stats();
    Ok((
        Box::new(src),
        Schedule {
            fps: info.fps,
            tracking_period: g.tracking_period,
            span: None,
            ingest: Some(stats),
        },
    ))
}

#[cfg(not(feature = "genicam"))]
pub(super) fn open(_cb: &CaptureBasis, g: &GenicamSpec) -> Result<(Box<dyn Source>, Schedule)> {
    anyhow::bail!(
        "[source] genicam = \"{}\": this relume was built without GenICam; rebuild with `cargo build --release --features genicam` (needs Debian's libaravis-dev)",
        g.settings.camera
    )
}
