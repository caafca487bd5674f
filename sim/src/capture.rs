//! Time-multiplexed captures: a high-speed camera whose frame `k` is lit by the schedule of
//! [`relume_pipeline::recording::schedule_label`] (condition `k mod N`, or with tracking period `T`
//! a uniform tracking frame every `T` frames and the conditions in between), each frame rendered at
//! its own timestamp `t0 + k / fps`, written through the pipeline's
//! [`relume_pipeline::RecordingWriter`] (manifest.json + EXR frames + the fast f16 form).
//!
//! A static scene (no `motion` effect, or no keyframes) is rendered once as an OLAT stack and every
//! frame is formed from it; a moving scene renders every frame at its own time (skipping LEDs the
//! frame's pattern leaves off). Camera noise uses the frame index as its stream, so a capture is
//! reproducible from the scene's seed.
//!
//! A stage program's sequence can replace the schedule ([`write_capture_sequenced`]): frame `k` is
//! then lit by slot `k mod period` of the given period, so the simulator and a real stage read the
//! same file.
//!
//! Dropped frames: the recorded-stream format stores what the camera delivered, without gaps
//! (pipeline/RECORDING.md); drops are injected at replay by the pipeline. [`CaptureSpec::drop`] lists
//! camera frames whose *lighting* is lost in the stage (the LEDs did not fire: the frame is black but
//! for noise), the simulator's own fault model.

use crate::conditions::{Condition, ConditionSet};
use crate::image::Image;
use crate::render::{photograph, OlatStack, Renderer};
use crate::scene::Scene;
use crate::stage::Stage;
use crate::SimError;
use relume_pipeline::recording::schedule_label;
use relume_pipeline::{FrameMeta, Label, Layout, RecordingMeta, RecordingWriter};
use std::path::Path;

/// What to capture.
#[derive(Clone, Debug)]
pub struct CaptureSpec {
    /// Number of camera frames.
    pub frames: u64,
    /// Camera frame rate.
    pub fps: f64,
    /// Time of frame 0, seconds.
    pub t0: f64,
    /// Tracking-frame period `T` (`T − 1` must be a multiple of the number of conditions).
    pub tracking_period: Option<u32>,
    /// Camera frames whose LEDs do not fire (black but for noise).
    pub drop: Vec<u64>,
    /// Write one EXR per frame.
    pub write_exr: bool,
    /// Write the fast f16 form.
    pub write_fast: bool,
    /// Hold the subject at this time for every frame (frame timestamps still advance): the
    /// motion-free reference of a moving capture, on the same schedule.
    pub freeze_at: Option<f64>,
}

/// The camera frame rate of a capture that names none, frames per second.
pub const DEFAULT_CAPTURE_FPS: f64 = 240.0;

/// The most frames one capture may have: about 2.8 hours at 1000 fps. Longer performances are
/// recorded as several captures.
pub const MAX_CAPTURE_FRAMES: u64 = 10_000_000;

/// The fastest camera a capture may simulate, frames per second.
pub const MAX_CAPTURE_FPS: f64 = 100_000.0;

/// The slowest: one frame in a thousand seconds.
pub const MIN_CAPTURE_FPS: f64 = 1e-3;

impl CaptureSpec {
    /// Checks the frame count, frame rate, start time and dropped frames against their ranges.
    ///
    /// # Errors
    /// A message naming the flag, its value and the allowed range.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::Other(m));
        if self.frames > MAX_CAPTURE_FRAMES {
            return bad(format!(
                "--frames {}: allowed range is 0..={MAX_CAPTURE_FRAMES} (record a longer performance as several captures)",
                self.frames
            ));
        }
        if !(MIN_CAPTURE_FPS..=MAX_CAPTURE_FPS).contains(&self.fps) {
            return bad(format!(
                "--fps {:?}: allowed range is {MIN_CAPTURE_FPS}..={MAX_CAPTURE_FPS}",
                self.fps
            ));
        }
        if self.freeze_at.is_some_and(|t| !t.is_finite()) {
            return bad(format!("--freeze-at {:?}: must be finite", self.freeze_at));
        }
        if !self.t0.is_finite() {
            return bad(format!("start time {}: must be finite", self.t0));
        }
        if let Some(&k) = self.drop.iter().find(|&&k| k >= self.frames.max(1)) {
            return bad(format!(
                "--drop {k}: allowed range is 0..{} (a frame of the capture)",
                self.frames
            ));
        }
        Ok(())
    }
}

impl Default for CaptureSpec {
    fn default() -> Self {
        Self {
            frames: 24,
            fps: DEFAULT_CAPTURE_FPS,
            t0: 0.0,
            tracking_period: None,
            drop: Vec::new(),
            write_exr: true,
            write_fast: true,
            freeze_at: None,
        }
    }
}

/// The condition (or `None` = tracking/uniform) that lights camera frame `k`.
#[must_use]
pub fn frame_label(k: u64, n: usize, tracking_period: Option<u32>) -> Label {
    schedule_label(k, n, tracking_period)
}

/// A summary of a written capture.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CaptureSummary {
    /// Frames written.
    pub frames: u64,
    /// Frames rendered individually (moving scene) — 0 for a static scene.
    pub rendered_frames: u64,
    /// Whether an OLAT stack was rendered once and reused.
    pub from_olat: bool,
}

/// Renders frame `k` of a capture (without writing it), lit as [`frame_label`] says.
#[must_use]
pub fn render_frame(
    scene: &Scene,
    stage: &Stage,
    set: &ConditionSet,
    spec: &CaptureSpec,
    k: u64,
    olat: Option<&OlatStack>,
) -> (FrameMeta, Image) {
    let label = frame_label(k, set.conditions.len(), spec.tracking_period);
    render_labelled(scene, stage, set, spec, k, label, olat)
}

/// Renders frame `k` lit by `label` (a condition of `set`, else the uniform tracking light).
fn render_labelled(
    scene: &Scene,
    stage: &Stage,
    set: &ConditionSet,
    spec: &CaptureSpec,
    k: u64,
    label: Label,
    olat: Option<&OlatStack>,
) -> (FrameMeta, Image) {
    let t = spec.t0 + k as f64 / spec.fps;
    let uniform = Condition::uniform(stage);
    let cond = match label {
        Label::Condition(c) => &set.conditions[c as usize],
        _ => &uniform,
    };
    let (w, h) = (scene.camera.width, scene.camera.height);
    let radiance = if spec.drop.contains(&k) {
        Image::black(w, h)
    } else {
        let powers = cond.led_powers(stage);
        match olat {
            Some(o) => o.weighted(&powers),
            None => {
                Renderer::new(scene, stage, spec.freeze_at.unwrap_or(t)).render_weighted(&powers)
            }
        }
    };
    (
        FrameMeta {
            index: k,
            timestamp: t,
            label,
        },
        photograph(scene, &radiance, k),
    )
}

/// Renders and writes a capture to `dir` (which must not hold a recording yet).
///
/// # Errors
/// The pipeline's recording errors (as text, naming the file) or an inconsistent schedule.
pub fn write_capture(
    scene: &Scene,
    stage: &Stage,
    set: &ConditionSet,
    spec: &CaptureSpec,
    dir: &Path,
) -> Result<CaptureSummary, SimError> {
    write_capture_with(
        scene,
        stage,
        set,
        spec,
        dir,
        &crate::progress::Progress::hidden(),
    )
}

/// [`write_capture`] with a progress bar: OLAT rows first for a static or frozen subject, then
/// frames written.
///
/// # Errors
/// As [`write_capture`].
pub fn write_capture_with(
    scene: &Scene,
    stage: &Stage,
    set: &ConditionSet,
    spec: &CaptureSpec,
    dir: &Path,
    progress: &crate::progress::Progress,
) -> Result<CaptureSummary, SimError> {
    write_capture_sequenced(scene, stage, set, spec, None, dir, progress)
}

/// [`write_capture_with`] on an explicit schedule: with `sequence` (one period of labels, as a
/// stage program lists them) frame `k` is lit by `sequence[k mod period]` and labelled so;
/// without it by [`frame_label`]. The recording format and the demuxer schedule by
/// [`frame_label`], so a sequence must be one period of it (`T` slots with a tracking period,
/// else one per condition); any other is refused rather than written as a recording the demuxer
/// would misread.
///
/// # Errors
/// As [`write_capture`]; a sequence of the wrong length or with a slot other than
/// [`frame_label`]'s.
pub fn write_capture_sequenced(
    scene: &Scene,
    stage: &Stage,
    set: &ConditionSet,
    spec: &CaptureSpec,
    sequence: Option<&[Label]>,
    dir: &Path,
    progress: &crate::progress::Progress,
) -> Result<CaptureSummary, SimError> {
    if set.conditions.is_empty() {
        return Err(SimError::Other(format!(
            "condition set `{}` is empty",
            set.name
        )));
    }
    spec.validate()?;
    let n = set.conditions.len() as u32;
    if let Some(t) = spec.tracking_period.filter(|&t| t < 2 || (t - 1) % n != 0) {
        return Err(SimError::Other(format!(
            "--tracking-period {t}: T − 1 must be a positive multiple of the {n} conditions of `{}` (e.g. {})",
            set.name,
            n + 1
        )));
    }
    if let Some(seq) = sequence {
        check_sequence(seq, set.conditions.len(), spec.tracking_period)?;
    }
    let label_of = |k: u64| match sequence {
        Some(seq) => seq[(k % seq.len() as u64) as usize],
        None => frame_label(k, set.conditions.len(), spec.tracking_period),
    };
    let meta = RecordingMeta {
        width: scene.camera.width as u32,
        height: scene.camera.height as u32,
        fps: spec.fps,
        conditions: set.conditions.iter().map(|c| c.name.clone()).collect(),
        tracking_period: spec.tracking_period,
        write_exr: spec.write_exr,
        write_fast: spec.write_fast,
    };
    let rec_err = |e: relume_pipeline::RecordingError| SimError::Other(e.to_string());
    let mut writer = RecordingWriter::create(dir, meta).map_err(rec_err)?;
    // A frozen subject is static too: one OLAT stack at the frozen time.
    let olat = (scene.is_static() || spec.freeze_at.is_some()).then(|| {
        progress.restart(scene.camera.height as u64, "OLAT rows (static subject)");
        Renderer::new(scene, stage, spec.freeze_at.unwrap_or(spec.t0)).render_olat_with(progress)
    });
    progress.restart(spec.frames, "frames written");
    for k in 0..spec.frames {
        let (fm, img) = render_labelled(scene, stage, set, spec, k, label_of(k), olat.as_ref());
        let flat: Vec<f32> = img.data.iter().flatten().copied().collect();
        let pimg =
            relume_pipeline::Image::from_vec(img.width, img.height, Layout::Interleaved, flat)
                .ok_or_else(|| SimError::Other("frame buffer size mismatch".into()))?;
        writer.push(&fm, &pimg).map_err(rec_err)?;
        progress.inc(1);
    }
    writer.finish().map_err(rec_err)?;
    progress.finish();
    Ok(CaptureSummary {
        frames: spec.frames,
        rendered_frames: if olat.is_some() { 0 } else { spec.frames },
        from_olat: olat.is_some(),
    })
}

/// A capture's explicit sequence: one period long, slot `s` the label [`frame_label`] gives frame
/// `s` (the recording format and the demuxer read no other order).
fn check_sequence(seq: &[Label], n: usize, tracking_period: Option<u32>) -> Result<(), SimError> {
    let period = tracking_period.map_or(n, |t| t as usize);
    if seq.len() != period {
        return Err(SimError::Other(format!(
            "the capture's sequence has {} slots, its period is {period} frames",
            seq.len()
        )));
    }
    let wrong = seq
        .iter()
        .enumerate()
        .map(|(s, &l)| (s, l, frame_label(s as u64, n, tracking_period)))
        .find(|(_, l, want)| l != want);
    if let Some((s, l, want)) = wrong {
        return Err(SimError::Other(format!(
            "the capture's sequence slot {s} shows {l}, the schedule shows {want} there (slot 0 \
             the tracking frame if there is one, then the {n} conditions in order)"
        )));
    }
    Ok(())
}

/// One ground-truth frame written by [`write_truth`].
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct TruthFrame {
    /// Scene time, seconds.
    pub t: f64,
    /// EXR file name inside the truth folder.
    pub file: String,
}

/// Writes the ground-truth relit frame of the (moving) subject at each of `times` under `env`
/// into `dir` (`gt_NNN.exr`, and `truth.json` listing `{t, file}`): the dense stage's OLAT stack
/// rendered at that instant, integrated against the EM's LED cells, photographed by the scene's
/// camera without noise (as `relume eval`'s ground truth). One OLAT render per time.
///
/// # Errors
/// Non-finite times, or writing the files.
pub fn write_truth(
    scene: &Scene,
    stage: &Stage,
    env: &relume_core::envmap::EnvMap,
    times: &[f64],
    dir: &Path,
) -> Result<Vec<TruthFrame>, SimError> {
    if let Some(t) = times.iter().find(|t| !t.is_finite()) {
        return Err(SimError::Other(format!("--truth-at {t}: must be finite")));
    }
    std::fs::create_dir_all(dir).map_err(|e| SimError::Other(format!("{}: {e}", dir.display())))?;
    let mut quiet = scene.clone();
    quiet.effects.noise = false;
    let mut list = Vec::with_capacity(times.len());
    for (i, &t) in times.iter().enumerate() {
        let olat = Renderer::new(scene, stage, t).render_olat();
        let gt = photograph(
            &quiet,
            &crate::render::ground_truth(stage, &olat, env),
            u64::MAX,
        );
        let file = format!("gt_{i:03}.exr");
        gt.write_exr(&dir.join(&file))?;
        list.push(TruthFrame { t, file });
    }
    let j = serde_json::to_string_pretty(&list).map_err(|e| SimError::Other(e.to_string()))?;
    let p = dir.join("truth.json");
    std::fs::write(&p, j).map_err(|e| SimError::Other(format!("{}: {e}", p.display())))?;
    Ok(list)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn period(n: usize, t: Option<u32>) -> Vec<Label> {
        (0..t.map_or(n as u64, u64::from))
            .map(|k| frame_label(k, n, t))
            .collect()
    }

    #[test]
    fn a_sequence_is_one_period_of_the_schedule() {
        for (n, t) in [(20, Some(21)), (20, Some(41)), (9, None), (1, Some(2))] {
            check_sequence(&period(n, t), n, t).unwrap();
        }
        let mut rotated = period(20, Some(21));
        rotated.rotate_left(1);
        let e = check_sequence(&rotated, 20, Some(21))
            .unwrap_err()
            .to_string();
        assert!(e.contains("slot 0") && e.contains("tracking"), "{e}");
        let e = check_sequence(&period(20, None), 20, Some(21))
            .unwrap_err()
            .to_string();
        assert!(e.contains("20 slots") && e.contains("21 frames"), "{e}");
    }
}
