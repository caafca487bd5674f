//! The one place a run is wired: [`RunPlan::build`] validates the run file against the capture,
//! loads the EM track, opens the source and the sink, and builds the demuxer's configuration and
//! the relight processor; [`RunPlan::execute`] hands them to the `relume-pipeline` runtime. Every
//! error a run file can cause is raised by `build`, before any frame is read.

use super::basis::CaptureBasis;
use super::config::{Assembly, PhaseCfg, RunFile, SourceSpec};
use super::processor::RelumeProcessor;
use super::track::weight_track;
use super::{Overrides, RunOutcome};
use crate::stage::{load_stage, SetSpec, Stage};
use anyhow::{bail, Context, Result};
use relume_pipeline::demux::{DemuxConfig, DemuxMode, PhaseSource};
use relume_pipeline::image::{BufferPool, Layout};
use relume_pipeline::recording::{schedule_label, Recording};
use relume_pipeline::run::{run, RunConfig, RunSummary, StopFlag};
use relume_pipeline::sink::{Display8, Sink};
use relume_pipeline::source::{FaultySource, ReplaySource, Source};
use std::path::Path;
use std::sync::Arc;

/// What the run knows of the camera's schedule before the first frame: from a recording's
/// manifest, or from `[source]` for a camera.
#[derive(Clone, Debug)]
pub struct Schedule {
    pub fps: f64,
    pub tracking_period: Option<u32>,
    /// Timestamps of the first and last frame, when the source has a known length.
    pub span: Option<(f64, f64)>,
    /// What a sequence or video source met (decode failures, saturation).
    pub ingest: Option<relume_ingest::StatsHandle>,
}

/// A run, built and validated, ready to execute.
pub struct RunPlan {
    source: Box<dyn Source>,
    demux: DemuxConfig,
    processor: Arc<RelumeProcessor>,
    sink: Box<dyn Sink>,
    config: RunConfig,
    ingest: Option<relume_ingest::StatsHandle>,
}

/// What a run is wired from, before its weight track, processor and sink exist: the run file
/// (overrides applied), the capture basis, the demuxer's configuration and the
/// time grid of the weight track. `relume plan` uses it to dry-run the demuxer.
pub(crate) struct Wiring {
    pub run: RunFile,
    pub cb: CaptureBasis,
    pub demux: DemuxConfig,
    /// Grid spacing, first grid point and the source's length (a recording) of the weight track.
    pub dt: f64,
    pub t0: f64,
    pub duration: Option<f64>,
    /// Output (step) rate.
    pub out_fps: f64,
    /// A studio capture's decode accounting, shared with its source.
    pub ingest: Option<relume_ingest::StatsHandle>,
    /// `[camera] exposure`: each condition's relative exposure.
    pub exposure: Option<Vec<f32>>,
}

/// Makes a run's weight track from its wiring.
pub(crate) type TrackFn<'a> = Box<dyn FnOnce(&Wiring) -> Result<super::WeightTrack> + 'a>;
/// Wraps a run's sink.
pub(crate) type SinkFn<'a> = Box<dyn FnOnce(Box<dyn Sink>) -> Box<dyn Sink> + 'a>;

/// A run built differently from the run file alone: one chunk of a plan (`relume plan`).
#[derive(Default)]
pub(crate) struct Custom<'a> {
    /// Replay only these recording positions.
    pub range: Option<(usize, usize)>,
    /// The weight track, instead of fitting one.
    pub track: Option<TrackFn<'a>>,
    /// Wraps the sink the run file names.
    pub sink: Option<SinkFn<'a>>,
}

/// Applies the overrides, loads the stage and the condition set, opens the source (only the
/// positions `range` of a recording, if given) and builds the demuxer's configuration.
pub(crate) fn wire(
    mut run: RunFile,
    path: &Path,
    ov: &Overrides,
    range: Option<(usize, usize)>,
) -> Result<(Wiring, Box<dyn Source>)> {
    run.apply(ov, path)?;
    let stage = load_stage(&run.basis.stage)?;
    let set = SetSpec::load(&run.basis.conditions)?.build(&stage);
    let cb = CaptureBasis::new(&stage, set)?;
    let (source, schedule) = open_source(&run, &cb, range)?;
    let exposure = run.camera_exposure(path, cb.set.conditions.len())?;
    let demux = demux_config(&run, &cb, &stage, &schedule)?;
    let period = demux.period() as f64;
    let fps = schedule.fps;
    let block = run.demux.mode == Assembly::Block;
    let dt = if block { period / fps } else { 1.0 / fps };
    let (first_t, last_t) = schedule.span.unwrap_or((0.0, 0.0));
    // A block step's timestamp is the centre of its frames; a sliding step's the centre of the
    // newest cycle. Grid points sit at those centres.
    let t0 = first_t + (period - 1.0) / (2.0 * fps);
    let duration = schedule.span.map(|_| last_t - first_t + dt);
    let out_fps = if block { fps / period } else { fps };
    let w = Wiring {
        exposure,
        ingest: schedule.ingest,
        run,
        cb,
        demux,
        dt,
        t0,
        duration,
        out_fps,
    };
    Ok((w, source))
}

impl RunPlan {
    /// Validates `run` (with the overrides applied), loads the stage, the condition set, the EM
    /// track and the edits, and opens the source and the sink.
    ///
    /// # Errors
    /// Bad inputs, a mismatch between the recording and the named condition set, a device or a
    /// sink that cannot be opened.
    pub fn build(run: RunFile, path: &Path, ov: &Overrides) -> Result<Self> {
        Self::build_with(run, path, ov, Custom::default())
    }

    /// [`RunPlan::build`], with the parts `custom` replaces.
    pub(crate) fn build_with(
        run: RunFile,
        path: &Path,
        ov: &Overrides,
        custom: Custom<'_>,
    ) -> Result<Self> {
        let (w, source) = wire(run, path, ov, custom.range)?;
        let track = match custom.track {
            Some(f) => f(&w)?,
            None => weight_track(&w.run, &w.cb, w.dt, w.t0, w.duration)?,
        };
        let (run, cb) = (&w.run, &w.cb);
        let edits = super::edit_track(run, path, ov, cb)?;
        if let (Some(c), Some(h)) = (&ov.controls, &w.ingest) {
            *c.capture.write().unwrap_or_else(|e| e.into_inner()) = Some(h.clone());
        }
        let processor = Arc::new(RelumeProcessor {
            track,
            conditions: cb.set.conditions.len(),
            plan: cb.plan.clone(),
            lights: cb.set.lights.clone(),
            edits,
            width_options: crate::edits::WidthOptions::default(),
            controls: ov.controls.clone().unwrap_or_default(),
            motion: super::compensate::Compensator::for_run(&run.motion),
            detail_form: run.output.detail_form,
            exposure: w.exposure.clone(),
            ingest: w.ingest.clone(),
        });
        let display = Display8 {
            tonemap: run.output.tone_map.unwrap_or_default(),
            exposure: run.output.exposure,
        };
        let sink =
            relume_pipeline::sink::open(&run.output.sink, w.out_fps, display, run.output.resume)
                .with_context(|| format!("[output] sink = \"{}\"", run.output.sink))?;
        let sink = match custom.sink {
            Some(f) => f(sink),
            None => sink,
        };
        let config = RunConfig {
            mode: run.output.mode.into(),
            workers: run.output.workers,
            queue_capacity: run.output.queue,
            output_layout: Layout::Planar,
            stop: StopFlag::new(),
            metrics: processor.controls.metrics.clone(),
        };
        Ok(Self {
            ingest: w.ingest,
            source,
            demux: w.demux,
            processor,
            sink,
            config,
        })
    }

    /// The processor (its weight track and live controls).
    #[must_use]
    pub fn processor(&self) -> &Arc<RelumeProcessor> {
        &self.processor
    }

    /// Runs the plan until the end of the stream, `stop`, or an error. On an error the summary so
    /// far is printed to stderr.
    ///
    /// # Errors
    /// A source, relight or sink error.
    pub fn execute(self, stop: StopFlag) -> Result<RunOutcome> {
        let processor = self.processor.clone();
        let config = RunConfig {
            stop,
            ..self.config
        };
        let summary: RunSummary = match run(
            self.source,
            self.demux,
            processor.clone(),
            self.sink,
            config,
        ) {
            Ok(s) => s,
            Err(e) => {
                if let Some(s) = e.summary() {
                    eprintln!("{}", super::summary_table(s));
                    // The books of a failed run must balance too (every frame read is in one
                    // bucket, every step written or skipped).
                    match s.check_accounting() {
                        Ok(()) => eprintln!("accounting of the run so far: balanced"),
                        Err(a) => eprintln!("accounting of the run so far: {a}"),
                    }
                }
                return Err(e.into());
            }
        };
        Ok(RunOutcome {
            summary,
            steps_in_track: processor.track.computed(),
            motion: processor.motion.as_ref().map(|m| m.totals()),
            ingest: self.ingest.map(|h| {
                h.lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .clone()
            }),
        })
    }
}

/// Opens the run's source (only the recording positions `range`, if given) and tells its
/// schedule (always the whole recording's).
fn open_source(
    run: &RunFile,
    cb: &CaptureBasis,
    range: Option<(usize, usize)>,
) -> Result<(Box<dyn Source>, Schedule)> {
    let n = cb.set.conditions.len();
    match run.source_spec() {
        SourceSpec::Recording {
            dir,
            realtime,
            form,
            strip_labels,
            faults,
            repeat,
        } => {
            let rec = Arc::new(Recording::open(&dir).map_err(|e| {
                let hint = if dir.join("manifest.json").exists() {
                    String::new()
                } else {
                    format!(
                        "; record it first, e.g. `relume capture --scene head --stage {} --conditions {} --out {}`",
                        run.basis.stage, run.basis.conditions, dir.display()
                    )
                };
                anyhow::anyhow!("{e}{hint}")
            })?);
            let m = rec.manifest().clone();
            let names: Vec<&str> = cb.set.conditions.iter().map(|c| c.name.as_str()).collect();
            let rec_names: Vec<&str> = m.conditions.iter().map(|c| c.name.as_str()).collect();
            if names != rec_names {
                bail!(
                    "{}: the recording's conditions {:?} are not the condition set `{}` on stage `{}` ({:?}); name the set the capture used in [basis]",
                    dir.display(), rec_names, run.basis.conditions, run.basis.stage, names
                );
            }
            if repeat > 1 && range.is_some() {
                bail!("[source] repeat replays the whole recording; a plan's chunks replay parts of it (set repeat = 1)");
            }
            // With repeats, the run spans every pass (each one recording span plus one frame).
            let dt = if m.fps > 0.0 { 1.0 / m.fps } else { 0.0 };
            let span = m.frames.first().zip(m.frames.last()).map(|(a, b)| {
                let pass = b.timestamp - a.timestamp + dt;
                (a.timestamp, b.timestamp + (repeat - 1) as f64 * pass)
            });
            let source = ReplaySource::new(rec.clone(), form, BufferPool::new(4 * n + 8))
                .realtime(realtime)
                .strip_labels(strip_labels)
                .repeat(repeat);
            let source = match range {
                Some((a, b)) => source.range(a, b),
                None => source,
            };
            let source: Box<dyn Source> = if faults.is_empty() {
                Box::new(source)
            } else {
                Box::new(FaultySource::new(source, faults))
            };
            Ok((
                source,
                Schedule {
                    fps: m.fps,
                    tracking_period: m.tracking_period,
                    span: span.or(Some((0.0, 0.0))),
                    ingest: None,
                },
            ))
        }
        SourceSpec::Device(d) => {
            if range.is_some() {
                bail!("a plan's chunks replay a recording; [source] names a camera");
            }
            let schedule = Schedule {
                fps: d.fps,
                tracking_period: d.tracking_period,
                span: None,
                ingest: None,
            };
            Ok((super::device::open(&d, n)?, schedule))
        }
        SourceSpec::Genicam(g) => {
            if range.is_some() {
                bail!("a plan's chunks replay a recording; [source] names a camera");
            }
            super::genicam::open(cb, &g)
        }
        SourceSpec::Sequence(c) | SourceSpec::Video(c) => {
            if range.is_some() {
                bail!(
                    "a plan's chunks replay a recording; [source] names a {}",
                    if run.source.video.is_some() {
                        "video file"
                    } else {
                        "sequence"
                    }
                );
            }
            super::capture::open(run, cb, &c)
        }
    }
}

/// The demuxer's configuration: assembly, gap policy and the phase lock predicted from the
/// schedule (which slots are all-on, and every slot's relative brightness).
/// Per slot of the schedule period: the tracking frames at 1, each condition at its
/// `[camera] exposure` (empty without one).
fn slot_exposure(run: &RunFile, demux: &DemuxConfig) -> Vec<f32> {
    let Some(e) = run.camera.as_ref().and_then(|c| c.exposure.as_ref()) else {
        return Vec::new();
    };
    if e.len() != demux.conditions {
        return Vec::new(); // refused by `RunFile::camera_exposure` before a run is wired
    }
    (0..demux.period() as u64)
        .map(
            |s| match schedule_label(s, e.len(), demux.tracking_period) {
                relume_pipeline::Label::Condition(c) => e[c as usize],
                _ => 1.0,
            },
        )
        .collect()
}

pub(super) fn demux_config(
    run: &RunFile,
    cb: &CaptureBasis,
    stage: &Stage,
    schedule: &Schedule,
) -> Result<DemuxConfig> {
    let n = cb.set.conditions.len();
    if run.motion.compensate == super::config::Compensate::Tracking
        && schedule.tracking_period.is_none()
    {
        bail!(
            "[motion] compensate = \"tracking\" needs tracking frames, and this capture has none; \
             record with `relume capture --tracking-period {}` (or set `source.tracking_period` for a camera), \
             or set compensate = \"none\"",
            n + 1
        );
    }
    let mut demux = DemuxConfig::new(n, schedule.tracking_period, schedule.fps);
    demux.mode = DemuxMode::from(run.demux.mode);
    demux.policy = run.demux.policy.into();
    demux.max_reuse_cycles = run.demux.max_reuse_cycles;
    demux.gaps_from_timestamps = run.demux.gaps == super::config::GapsCfg::IndexAndTime;
    // A studio capture's indices are frame-grid positions (sequence numbers, presentation times).
    demux.indices_are_positions = schedule.ingest.is_some();
    demux.slot_exposure = slot_exposure(run, &demux);
    let brightness = slot_brightness(cb, stage, &demux);
    demux.phase = match run.demux.phase {
        PhaseCfg::Labels => PhaseSource::Labels,
        PhaseCfg::Tracking => {
            // All-on slots: the tracking frame and every condition that lights each LED fully
            // (the SH budgets' Y_00, a uniform condition). The slots in between are at most
            // about 0.7 of an all-on frame on the built-in subjects (SH patterns scaled to [0,1]
            // average 1/3..1/2 of full power; local lights a few per cent), so 1.2 is a margin.
            let full = brightness.iter().copied().fold(0.0f32, f32::max);
            PhaseSource::Tracking {
                min_ratio: 1.2,
                all_on: (0..brightness.len())
                    .filter(|&k| brightness[k] >= full * 0.999)
                    .collect(),
            }
        }
        PhaseCfg::Signature => PhaseSource::Signature {
            brightness,
            min_correlation: 0.9,
        },
    };
    demux.validate().with_context(|| {
        format!(
            "[demux] phase = {:?} on condition set `{}`",
            run.demux.phase, cb.set.name
        )
    })?;
    Ok(demux)
}

/// Expected relative brightness of every slot of one schedule period: the power each pattern
/// delivers (a proxy for the mean luminance of a roughly diffuse subject); slot 0 is the tracking
/// frame when there is one, and longer tracking periods repeat the cycle after it.
fn slot_brightness(cb: &CaptureBasis, stage: &Stage, demux: &DemuxConfig) -> Vec<f32> {
    let power = |c: &crate::stage::Condition| -> f32 {
        c.pattern
            .iter()
            .zip(&stage.solid_angles)
            .map(|(p, o)| p * o)
            .sum::<f64>() as f32
    };
    let cond: Vec<f32> = cb.set.conditions.iter().map(power).collect();
    let tracking = demux.tracking_period.is_some();
    (0..demux.period())
        .map(|k| match (tracking, k) {
            (true, 0) => stage.solid_angles.iter().sum::<f64>() as f32,
            (true, k) => cond[(k - 1) % cond.len()],
            (false, k) => cond[k % cond.len()],
        })
        .collect()
}
