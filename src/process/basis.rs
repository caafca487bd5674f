//! The capture's basis: what every condition of the capture is, for relighting
//! ([`CaptureBasis`], from the stage and the condition set the capture used), and the
//! photographs of a recording a joint fit calibrates on.

use super::config::{RunFile, SourceSpec};
use crate::factor::BasisConfig;
use crate::relight::{Condition, RelightPlan};
use crate::sh::StagePattern;
use crate::stage::{ConditionKind, ConditionSet, Stage};
use anyhow::{bail, Result};
use relume_pipeline::image::BufferPool;
use relume_pipeline::recording::Recording;

/// What every condition of the capture is, for relighting: built from the stage and the condition
/// set the capture used.
#[derive(Clone, Debug)]
pub struct CaptureBasis {
    pub set: ConditionSet,
    pub plan: RelightPlan,
    pub fit_basis: BasisConfig,
    /// The stage the capture was lit by (the joint fit works on its LEDs).
    pub stage: Stage,
}

impl CaptureBasis {
    /// Maps a condition set on a stage to the relighting plan.
    ///
    /// # Errors
    /// A set without SH `Y_00` but with SH offsets, or OLAT conditions (not a relighting basis).
    pub fn new(stage: &Stage, set: ConditionSet) -> Result<Self> {
        let mut conditions = Vec::with_capacity(set.conditions.len());
        let nsh = set.sh_order.map_or(0, crate::sh::num_coeffs);
        let mut sh_patterns = vec![
            StagePattern {
                scale: 0.0,
                offset: 0.0
            };
            nsh
        ];
        let mut light_power = Vec::new();
        for c in &set.conditions {
            match &c.kind {
                ConditionKind::Sh { index, scale, offset, .. } => {
                    sh_patterns[*index] = StagePattern { scale: *scale, offset: *offset };
                    conditions.push(Condition::Sh(*index));
                }
                ConditionKind::Local { .. } => {
                    let i = light_power.len();
                    light_power.push(c.pattern.iter().zip(&stage.solid_angles).map(|(p, o)| p * o).sum());
                    conditions.push(Condition::Local(i));
                }
                ConditionKind::Uniform => {
                    // A separate all-on frame: the same photograph as Y_00's pattern; used for
                    // tracking, not in the weighted sum.
                    conditions.push(Condition::Uniform);
                }
                ConditionKind::Olat { .. } => bail!("condition set `{}` holds OLAT conditions: relight from an SH + local-light set", set.name),
            }
        }
        if nsh == 0 && light_power.is_empty() {
            bail!(
                "condition set `{}` has no SH and no local-light conditions: a relighting basis needs SH patterns or at least one local light",
                set.name
            );
        }
        if nsh > 0 && !conditions.contains(&Condition::Sh(0)) {
            bail!(
                "condition set `{}` has SH conditions but no Y_00 (uniform) pattern",
                set.name
            );
        }
        let fit_basis = BasisConfig {
            sh_order: set.sh_order,
            lights: set.lights.clone(),
        };
        Ok(Self {
            plan: RelightPlan {
                conditions,
                sh_patterns,
                light_power,
            },
            set,
            fit_basis,
            stage: stage.clone(),
        })
    }
}

/// Frames a joint-fit calibration looks through for one lit photograph of each condition.
const CALIBRATION_SCAN_CYCLES: usize = 4;

/// The photographs a joint fit calibrates on, from a recording: for each condition, its first
/// photograph in the manifest (by label) that is not black (a frame whose LEDs did not fire),
/// within the first [`CALIBRATION_SCAN_CYCLES`] cycles, with the pixels per photograph. `None`
/// when the source is not a recording or the manifest does not label them (the weight track then
/// calibrates on the first step).
pub(crate) fn calibration_photographs(
    run: &RunFile,
    n: usize,
) -> Result<Option<(Vec<relume_pipeline::Frame>, usize)>> {
    use relume_pipeline::frame::Label;
    if run.source.recording.is_none() {
        return Ok(None);
    }
    let SourceSpec::Recording { dir, form, .. } = run.source_spec() else {
        return Ok(None);
    };
    let rec = Recording::open(&dir)?;
    let (w, h) = (
        rec.manifest().width as usize,
        rec.manifest().height as usize,
    );
    let pool = BufferPool::<half::f16>::new(n + 1);
    let mut found: Vec<Option<relume_pipeline::Frame>> = (0..n).map(|_| None).collect();
    let scan = rec.len().min(CALIBRATION_SCAN_CYCLES * (n + 1));
    for p in 0..scan {
        let Some(Label::Condition(i)) = rec.frame_meta(p).map(|m| m.label) else {
            continue;
        };
        let i = i as usize;
        if i >= n || found[i].is_some() {
            continue;
        }
        let (_, f) = rec.read_frame(p, form, &pool)?;
        if f.data().iter().any(|v| v.to_f32() > 0.0) {
            found[i] = Some(f);
        }
        if found.iter().all(Option::is_some) {
            break;
        }
    }
    Ok(found
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .map(|frames| (frames, w * h)))
}
