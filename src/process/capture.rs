//! A studio capture as a run's source: the image sequence or video file named in `[source]`,
//! read through `[camera]` with the schedule the run file gives (there is no manifest). The
//! frames are unlabelled; the demuxer's phase lock finds the schedule's phase.

use super::basis::CaptureBasis;
use super::config::{CaptureSpec, RunFile};
use super::plan::Schedule;
use anyhow::{bail, Result};
use relume_ingest::{Camera, CaptureSchedule, SequenceSource, VideoSource};
use relume_pipeline::demux::{DemuxEvent, Demuxer};
use relume_pipeline::image::{BufferPool, Frame, Layout};
use relume_pipeline::source::Source;
use std::path::Path;
use std::sync::Arc;

/// Schedule periods searched for the first locked cycle to calibrate on.
pub(super) const CALIBRATION_SCAN_PERIODS: usize = 4;

/// Opens the capture `c` of `run` for the basis `cb`, with its schedule.
///
/// # Errors
/// The pattern matches nothing, the first frame cannot be decoded, the camera settings do not fit
/// the file, or the capture is shorter than one period of the schedule.
pub(super) fn open(
    run: &RunFile,
    cb: &CaptureBasis,
    c: &CaptureSpec,
) -> Result<(Box<dyn Source>, Schedule)> {
    let n = cb.set.conditions.len();
    let schedule = CaptureSchedule {
        fps: c.fps,
        conditions: cb.set.conditions.iter().map(|c| c.name.clone()).collect(),
        tracking_period: c.tracking_period,
    };
    let camera = Camera::new(c.camera.clone())?;
    let pool = BufferPool::new(4 * n + 8);
    let period = c.tracking_period.map_or(n as u64, u64::from);
    if run.source.sequence.is_some() {
        let files = relume_ingest::resolve(&c.path, c.start, c.step)?;
        let span = files.span();
        if span < period {
            bail!(
                "schedule: `{}` holds {span} frame positions, fewer than one period of the schedule ({period} frames: {n} conditions{}); check [source] start/step and [basis] conditions",
                c.path,
                c.tracking_period.map(|t| format!(", a tracking frame every {t}")).unwrap_or_default()
            );
        }
        let missing = files.missing().len();
        if missing > 0 {
            tracing::warn!(
                "{}: {missing} of {span} frame numbers have no file (counted as dropped)",
                c.path
            );
        }
        let src = SequenceSource::open(
            files,
            relume_ingest::decode::StillOptions {
                part: c.part.clone(),
            },
            schedule,
            camera,
            pool,
        )?;
        let info = src.info();
        let stats = src.stats();
        let last = (span - 1) as f64 / info.fps;
        Ok((
            Box::new(src),
            Schedule {
                fps: info.fps,
                tracking_period: c.tracking_period,
                span: Some((0.0, last)),
                ingest: Some(stats),
            },
        ))
    } else {
        let src = VideoSource::open(Path::new(&c.path), schedule, camera, pool)?;
        let info = src.info();
        let stats = src.stats();
        // (A container without packet timestamps says nothing of its length here.)
        let frames = src.stream().timestamps.len();
        if frames > 0 && (frames as u64) < period {
            bail!(
                "schedule: `{}` holds {frames} frames, fewer than one period of the schedule ({period} frames)",
                c.path
            );
        }
        let span = src
            .stream()
            .timestamps
            .first()
            .zip(src.stream().timestamps.last())
            .map(|(a, b)| {
                (
                    0.0,
                    (b - a) * src.stream().fps.unwrap_or(info.fps) / info.fps,
                )
            });
        Ok((
            Box::new(src),
            Schedule {
                fps: info.fps,
                tracking_period: c.tracking_period,
                span,
                ingest: Some(stats),
            },
        ))
    }
}

/// The first basis set the demuxer forms from the capture `c` of `run` with no saturated pixel
/// (its first locked cycle, unless that one clips), each photograph at exposure 1, with the
/// pixels per photograph: what the joint fit calibrates on, the same on every run. If every set
/// of the first [`CALIBRATION_SCAN_PERIODS`] periods clips, the first one, with a warning; `None`
/// if they form none.
///
/// # Errors
/// The capture cannot be opened or read.
pub(super) fn first_cycle(
    run: &RunFile,
    cb: &CaptureBasis,
    c: &CaptureSpec,
) -> Result<Option<(Vec<Frame>, usize)>> {
    let (mut src, schedule) = open(run, cb, c)?;
    let stage = crate::stage::load_stage(&run.basis.stage)?;
    let cfg = super::plan::demux_config(run, cb, &stage, &schedule)?;
    let scan = CALIBRATION_SCAN_PERIODS * cfg.period();
    let exposure = run.camera.as_ref().and_then(|c| c.exposure.clone());
    let mut demux = Demuxer::new(cfg)?;
    let mut events = Vec::new();
    let mut clipped: Option<(relume_pipeline::demux::BasisSet, u64)> = None;
    for _ in 0..scan {
        let Some((meta, frame)) = src.next_frame()? else {
            break;
        };
        demux.push(meta, Arc::new(frame), &mut events);
        let Some(set) = events.drain(..).find_map(|e| match e {
            DemuxEvent::Step(set) => Some(set),
            DemuxEvent::Skipped { .. } => None,
        }) else {
            continue;
        };
        let saturated: u64 = schedule.ingest.as_ref().map_or(0, |h| {
            let s = h.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            set.indices.iter().map(|&i| s.saturated_at(i)).sum()
        });
        if saturated == 0 {
            return Ok(Some(at_exposure_one(&set, exposure.as_deref())));
        }
        clipped.get_or_insert((set, saturated));
    }
    Ok(clipped.map(|(set, n)| {
        tracing::warn!(
            "joint fit: every basis set of the first {CALIBRATION_SCAN_PERIODS} periods has saturated pixels; calibrating on the first ({n} saturated pixels, frames {}..={})",
            set.indices.iter().min().unwrap_or(&0),
            set.indices.iter().max().unwrap_or(&0)
        );
        at_exposure_one(&set, exposure.as_deref())
    }))
}

/// The set's photographs divided by their conditions' exposures, and the pixels per photograph.
fn at_exposure_one(
    set: &relume_pipeline::demux::BasisSet,
    exposure: Option<&[f32]>,
) -> (Vec<Frame>, usize) {
    let frames = set
        .frames
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let inv = 1.0 / exposure.map_or(1.0, |e| e[k]);
            let mut img = Frame::new(f.width(), f.height(), Layout::Planar);
            for (o, v) in img.data_mut().iter_mut().zip(f.data()) {
                *o = half::f16::from_f32(v.to_f32() * inv);
            }
            img
        })
        .collect::<Vec<_>>();
    let pixels = frames[0].width() * frames[0].height();
    (frames, pixels)
}
