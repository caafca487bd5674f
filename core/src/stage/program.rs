//! Stage programs: what a light-stage sequencer needs to show a capture's conditions, as files.
//!
//! A program is a directory of three files (`docs/stage-program.md` is the reference):
//! - `program.json` ([`ProgramJson`]): the format and version, the stage (name, LED count,
//!   covered region), the condition set (name, SH order), the frame rate and tracking period,
//!   the trigger timing, every condition (name, kind and the parameters that define it: for SH
//!   the `scale` and `offset` that undo the `[0, 1]` drive, for local lights the direction and
//!   width) and one period of the **sequence** (which condition, or the all-on tracking frame,
//!   each slot shows);
//! - `drive.csv`: one row per LED (index, direction, cell solid angle) and one column per
//!   condition with its drive level in `[0, 1]` (the condition's `pattern`), plus `tracking`
//!   (all 1);
//! - `sequence.csv`: the sequence again, with each slot's start time in microseconds.
//!
//! The drive of an SH condition is `p_j = (Y_lm(d_j) − offset) / scale`, so
//! `Y_lm(d_j) = offset + scale · p_j` ([`crate::sh::StagePattern::unscale`]) and a photograph
//! under the SH function is `scale · photo(p) + offset · photo(uniform)`.
//!
//! Trigger rule: frame `k` of a capture starts at `k · frame_period_us` (frame 0 is slot 0) and
//! shows slot `k mod period`; the LED pattern of that slot is latched before the camera's
//! exposure of frame `k` begins and held until the exposure of frame `k + 1` begins. relume has
//! no exposure or trigger offset of its own.
//!
//! Numbers are written in Rust's shortest round-trip form and read back exactly, so a program
//! rebuilds the stage ([`StageProgram::stage`]) and the condition set
//! ([`StageProgram::condition_set`]) bit for bit. [`StageProgram::load`] refuses unknown keys, a
//! version other than [`FORMAT_VERSION`], drive levels outside `[0, 1]` or not finite, drive
//! levels that are not their condition's pattern (so an SH column always satisfies the identity
//! above), and an LED count that disagrees between the files; every error names the file, the key
//! and the value.
//! This module does not know the runtime's schedule function: the caller builds the sequence
//! (relume's CLI from `relume_pipeline::recording::schedule_label`) and checks a loaded one.

use crate::lights::{LocalLight, Shape};
use crate::stage::conditions::{Condition, ConditionKind, ConditionSet};
use crate::stage::layout::Stage;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `program.json`'s `format`.
pub const FORMAT_NAME: &str = "relume-stage-program";
/// `program.json`'s `version`.
pub const FORMAT_VERSION: u32 = 1;
/// The program file in a program directory.
pub const PROGRAM_FILE: &str = "program.json";
/// The drive table in a program directory.
pub const DRIVE_FILE: &str = "drive.csv";
/// The sequence table in a program directory.
pub const SEQUENCE_FILE: &str = "sequence.csv";
/// The sequence's name of the all-on tracking slot (and the drive table's last column).
pub const TRACKING: &str = "tracking";

/// How far an LED direction in `drive.csv` may be from unit length. The writer stores unit
/// vectors in shortest round-trip form, so a read direction is unit to a few ulps; 1e-9 leaves
/// room for a hand-edited file with nine decimals (`Stage::to_light_directions`' precision).
const UNIT_TOLERANCE: f64 = 1e-9;

/// Errors reading or writing a stage program. Each names the file; value errors name the key
/// and the value found.
#[derive(Debug, thiserror::Error)]
pub enum ProgramError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// `program.json` is not JSON of the program's schema.
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// serde's message.
        message: String,
    },
    /// `program.json` has a key the format does not define.
    #[error("{path}:{line}: unknown key `{key}`")]
    UnknownKey {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The key.
        key: String,
    },
    /// `format` or `version` is not this reader's.
    #[error(
        "{path}: `{key}` is {value}, this reader reads {FORMAT_NAME:?} version {FORMAT_VERSION}"
    )]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// `format` or `version`.
        key: String,
        /// The value found.
        value: String,
    },
    /// A value is out of range or disagrees with another.
    #[error("{path}: `{key}` is {value}: {expected}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key (`stage.leds`, `sequence[3].condition`, or for a CSV `row 17 column sh_03`).
        key: String,
        /// The value found.
        value: String,
        /// What is allowed.
        expected: String,
    },
}

impl ProgramError {
    fn invalid(path: &Path, key: impl Into<String>, value: impl ToString, expected: &str) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            key: key.into(),
            value: value.to_string(),
            expected: expected.to_string(),
        }
    }
    fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// `program.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProgramJson {
    /// [`FORMAT_NAME`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// The stage the drive levels are for.
    pub stage: StageEntry,
    /// The condition set.
    pub condition_set: SetEntry,
    /// Camera frame rate, frames per second.
    pub fps: f64,
    /// A tracking (all-on) frame every `tracking_period` frames, or `null`.
    pub tracking_period: Option<u32>,
    /// When each frame starts and when its pattern is latched.
    pub timing: Timing,
    /// The conditions, in set order (the drive table's columns).
    pub conditions: Vec<ProgramCondition>,
    /// One period of the schedule, slot 0 first.
    pub sequence: Vec<Slot>,
}

/// `program.json`'s `stage`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageEntry {
    /// The stage's name (its TOML's `name`).
    pub name: String,
    /// Number of LEDs (the drive table's rows).
    pub leds: usize,
    /// The covered region's lowest `y = sin(elevation)`; `-1` = the full sphere.
    pub y_min: f64,
}

/// `program.json`'s `condition_set`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetEntry {
    /// The set's name (its TOML's `name`).
    pub name: String,
    /// SH order of its SH conditions, or `null`.
    pub sh_order: Option<usize>,
}

/// `program.json`'s `timing`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// `1e6 / fps`: frame `k` starts at `k · frame_period_us`.
    pub frame_period_us: f64,
    /// When a slot's LED pattern is latched.
    pub latch: Latch,
}

/// When a slot's LED pattern must be on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Latch {
    /// Latched before the camera's exposure of the frame begins, held until the next frame's.
    BeforeExposure,
}

/// One condition of `program.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ProgramCondition {
    /// One LED at 1.
    Olat {
        /// Condition name (`olat_017`).
        name: String,
        /// The LED.
        led: usize,
    },
    /// A real SH basis function shown in `[0, 1]`: `Y_lm(d_j) = offset + scale · p_j`.
    Sh {
        /// Condition name (`sh_04`).
        name: String,
        /// SH order of the set.
        order: usize,
        /// `l(l+1)+m`.
        index: usize,
        /// Band.
        l: usize,
        /// Order within the band.
        m: i64,
        /// See the variant.
        scale: f64,
        /// See the variant.
        offset: f64,
    },
    /// A Gaussian lobe (peak 1): `p_j` = the lobe at LED `j`'s direction.
    Local {
        /// Condition name (`local_03`).
        name: String,
        /// Unit direction from the subject toward the light.
        dir: [f64; 3],
        /// Standard deviation, degrees.
        width_deg: f64,
    },
    /// Every LED at 1.
    Uniform {
        /// Condition name (`uniform`).
        name: String,
    },
}

impl ProgramCondition {
    /// The condition's name.
    #[must_use]
    pub fn name(&self) -> &str {
        match self {
            Self::Olat { name, .. }
            | Self::Sh { name, .. }
            | Self::Local { name, .. }
            | Self::Uniform { name } => name,
        }
    }

    fn from_condition(c: &Condition) -> Self {
        let name = c.name.clone();
        match c.kind {
            ConditionKind::Olat { led } => Self::Olat { name, led },
            ConditionKind::Sh {
                order,
                index,
                l,
                m,
                scale,
                offset,
            } => Self::Sh {
                name,
                order,
                index,
                l,
                m,
                scale,
                offset,
            },
            ConditionKind::Local { dir, width_deg } => Self::Local {
                name,
                dir,
                width_deg,
            },
            ConditionKind::Uniform => Self::Uniform { name },
        }
    }

    fn kind(&self) -> ConditionKind {
        match *self {
            Self::Olat { led, .. } => ConditionKind::Olat { led },
            Self::Sh {
                order,
                index,
                l,
                m,
                scale,
                offset,
                ..
            } => ConditionKind::Sh {
                order,
                index,
                l,
                m,
                scale,
                offset,
            },
            Self::Local { dir, width_deg, .. } => ConditionKind::Local { dir, width_deg },
            Self::Uniform { .. } => ConditionKind::Uniform,
        }
    }
}

/// One slot of the sequence.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Slot {
    /// Position in the period, from 0.
    pub slot: usize,
    /// A condition's name, or [`TRACKING`].
    pub condition: String,
}

/// One LED's row of `drive.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct LedRow {
    /// Unit direction from the subject toward the LED.
    pub dir: [f64; 3],
    /// The LED's cell solid angle, sr.
    pub solid_angle: f64,
    /// Drive level per condition, in `program.json`'s condition order.
    pub drive: Vec<f64>,
}

/// A stage program: `program.json` and the drive table.
#[derive(Clone, Debug, PartialEq)]
pub struct StageProgram {
    /// `program.json`.
    pub json: ProgramJson,
    /// `drive.csv`, one row per LED.
    pub leds: Vec<LedRow>,
}

impl StageProgram {
    /// The program of `set` on `stage` at `fps`, with `sequence` (one period: `Some(c)` shows
    /// condition `c`, `None` the tracking frame).
    ///
    /// # Errors
    /// The checks of [`StageProgram::load`], naming `program.json` under `<new>`.
    pub fn new(
        stage: &Stage,
        set: &ConditionSet,
        fps: f64,
        tracking_period: Option<u32>,
        sequence: &[Option<usize>],
    ) -> Result<Self, ProgramError> {
        let names: Vec<&str> = set.conditions.iter().map(|c| c.name.as_str()).collect();
        let json = ProgramJson {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            stage: StageEntry {
                name: stage.name.clone(),
                leds: stage.len(),
                y_min: stage.y_min,
            },
            condition_set: SetEntry {
                name: set.name.clone(),
                sh_order: set.sh_order,
            },
            fps,
            tracking_period,
            timing: Timing {
                frame_period_us: 1e6 / fps,
                latch: Latch::BeforeExposure,
            },
            conditions: set
                .conditions
                .iter()
                .map(ProgramCondition::from_condition)
                .collect(),
            sequence: sequence
                .iter()
                .enumerate()
                .map(|(slot, c)| Slot {
                    slot,
                    condition: c
                        .and_then(|c| names.get(c).copied())
                        .unwrap_or(TRACKING)
                        .to_string(),
                })
                .collect(),
        };
        let leds = (0..stage.len())
            .map(|j| LedRow {
                dir: stage.dirs[j].to_array(),
                solid_angle: stage.solid_angles[j],
                drive: set
                    .conditions
                    .iter()
                    .map(|c| c.pattern.get(j).copied().unwrap_or(f64::NAN))
                    .collect(),
            })
            .collect();
        if let Some((i, c)) = sequence
            .iter()
            .enumerate()
            .find(|(_, c)| c.is_some_and(|c| c >= names.len()))
        {
            return Err(ProgramError::invalid(
                Path::new("<new>/program.json"),
                format!("sequence[{i}]"),
                format!("condition {c:?}"),
                &format!("a condition index below {}", names.len()),
            ));
        }
        let p = Self { json, leds };
        p.validate(Path::new("<new>"))?;
        Ok(p)
    }

    /// Reads and checks a program directory.
    ///
    /// # Errors
    /// I/O, JSON syntax, unknown keys ([`ProgramError::UnknownKey`]), another format or version
    /// ([`ProgramError::Unsupported`]), and [`ProgramError::Invalid`] for: a drive level outside
    /// `[0, 1]` or not finite, or more than 1e-9 from the level its condition's parameters give
    /// at the LED (SH: `(Y_lm(d_j) − offset) / scale`), a row count other than `stage.leds`, a
    /// header other than the conditions', SH parameters that name no basis function of the
    /// set's order, a sequence that is not one period of slots naming known conditions, a
    /// `sequence.csv` that disagrees with `program.json`.
    pub fn load(dir: &Path) -> Result<Self, ProgramError> {
        let path = dir.join(PROGRAM_FILE);
        let text = std::fs::read_to_string(&path).map_err(ProgramError::io(&path))?;
        let json = parse_json(&text, &path)?;
        let drive_path = dir.join(DRIVE_FILE);
        let drive_text =
            std::fs::read_to_string(&drive_path).map_err(ProgramError::io(&drive_path))?;
        let p = Self {
            leds: read_drive(&drive_text, &drive_path, &json)?,
            json,
        };
        p.validate(dir)?;
        let seq_path = dir.join(SEQUENCE_FILE);
        let seq_text = std::fs::read_to_string(&seq_path).map_err(ProgramError::io(&seq_path))?;
        if seq_text != p.sequence_csv() {
            let found = first_difference(&seq_text, &p.sequence_csv());
            return Err(ProgramError::invalid(
                &seq_path,
                found.0,
                found.1,
                "the sequence and timing of program.json (rewrite it with `relume stage-program`)",
            ));
        }
        Ok(p)
    }

    /// Writes `program.json`, `drive.csv` and `sequence.csv` into `dir` (created if missing;
    /// existing program files are replaced).
    ///
    /// # Errors
    /// I/O.
    pub fn write(&self, dir: &Path) -> Result<(), ProgramError> {
        std::fs::create_dir_all(dir).map_err(ProgramError::io(dir))?;
        let json = serde_json::to_string_pretty(&self.json).expect("a program serialises") + "\n";
        for (name, text) in [
            (PROGRAM_FILE, json),
            (DRIVE_FILE, self.drive_csv()),
            (SEQUENCE_FILE, self.sequence_csv()),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(ProgramError::io(&path))?;
        }
        Ok(())
    }

    /// The text of `drive.csv`.
    #[must_use]
    pub fn drive_csv(&self) -> String {
        let mut s = drive_header(&self.json).join(",");
        s.push('\n');
        for (j, row) in self.leds.iter().enumerate() {
            let [x, y, z] = row.dir;
            s.push_str(&format!("{j},{x},{y},{z},{}", row.solid_angle));
            for v in &row.drive {
                s.push_str(&format!(",{v}"));
            }
            s.push_str(",1\n");
        }
        s
    }

    /// The text of `sequence.csv`: `slot,condition,start_us`, `start_us = slot · frame_period_us`.
    #[must_use]
    pub fn sequence_csv(&self) -> String {
        let mut s = String::from("slot,condition,start_us\n");
        for sl in &self.json.sequence {
            let start = sl.slot as f64 * self.json.timing.frame_period_us;
            s.push_str(&format!("{},{},{start}\n", sl.slot, sl.condition));
        }
        s
    }

    /// The sequence as condition indices (`None` = the tracking frame), slot 0 first.
    #[must_use]
    pub fn sequence(&self) -> Vec<Option<usize>> {
        self.json
            .sequence
            .iter()
            .map(|s| {
                self.json
                    .conditions
                    .iter()
                    .position(|c| c.name() == s.condition)
            })
            .collect()
    }

    /// The stage the program drives: its LED directions, cell solid angles and covered region.
    #[must_use]
    pub fn stage(&self) -> Stage {
        Stage {
            name: self.json.stage.name.clone(),
            dirs: self.leds.iter().map(|r| DVec3::from_array(r.dir)).collect(),
            solid_angles: self.leds.iter().map(|r| r.solid_angle).collect(),
            y_min: self.json.stage.y_min,
        }
    }

    /// The condition set, each condition's pattern the drive table's column.
    #[must_use]
    pub fn condition_set(&self) -> ConditionSet {
        let conditions: Vec<Condition> = self
            .json
            .conditions
            .iter()
            .enumerate()
            .map(|(i, c)| Condition {
                name: c.name().to_string(),
                kind: c.kind(),
                pattern: self.leds.iter().map(|r| r.drive[i]).collect(),
            })
            .collect();
        let lights = self
            .json
            .conditions
            .iter()
            .filter_map(|c| match *c {
                ProgramCondition::Local { dir, width_deg, .. } => Some(LocalLight {
                    dir: DVec3::from_array(dir),
                    shape: Shape::Gaussian { width_deg },
                    name: None,
                }),
                _ => None,
            })
            .collect();
        ConditionSet {
            name: self.json.condition_set.name.clone(),
            sh_order: self.json.condition_set.sh_order,
            lights,
            conditions,
        }
    }

    /// Checks everything but the CSV syntax; `dir` names the files.
    fn validate(&self, dir: &Path) -> Result<(), ProgramError> {
        let path = dir.join(PROGRAM_FILE);
        let j = &self.json;
        if j.format != FORMAT_NAME {
            return Err(ProgramError::Unsupported {
                path,
                key: "format".into(),
                value: format!("{:?}", j.format),
            });
        }
        if j.version != FORMAT_VERSION {
            return Err(ProgramError::Unsupported {
                path,
                key: "version".into(),
                value: j.version.to_string(),
            });
        }
        validate_header(j, &path)?;
        validate_conditions(j, &path)?;
        validate_sequence(j, &path)?;
        validate_drive(self, &dir.join(DRIVE_FILE))
    }
}

/// `program.json` parsed, an unknown key reported as [`ProgramError::UnknownKey`].
fn parse_json(text: &str, path: &Path) -> Result<ProgramJson, ProgramError> {
    serde_json::from_str(text).map_err(|e| {
        let message = e.to_string();
        // serde's message for a key a struct does not define: "unknown field `KEY`, expected …".
        let key = message
            .strip_prefix("unknown field `")
            .and_then(|r| r.split_once('`'))
            .map(|(k, _)| k.to_string());
        match key {
            Some(key) => ProgramError::UnknownKey {
                path: path.to_path_buf(),
                line: e.line(),
                key,
            },
            None => ProgramError::Parse {
                path: path.to_path_buf(),
                line: e.line(),
                column: e.column(),
                message,
            },
        }
    })
}

/// `drive.csv`'s header: `led,x,y,z,solid_angle`, the conditions, `tracking`.
fn drive_header(j: &ProgramJson) -> Vec<&str> {
    let mut h = vec!["led", "x", "y", "z", "solid_angle"];
    h.extend(j.conditions.iter().map(ProgramCondition::name));
    h.push(TRACKING);
    h
}

/// The rows of `drive.csv`; its header must be [`drive_header`] and every `led` its row's index.
fn read_drive(text: &str, path: &Path, j: &ProgramJson) -> Result<Vec<LedRow>, ProgramError> {
    let header = drive_header(j);
    let mut lines = text.lines();
    let first = lines.next().unwrap_or("");
    if first != header.join(",") {
        return Err(ProgramError::invalid(
            path,
            "header",
            format!("{first:?}"),
            &format!(
                "{:?} (the conditions of program.json, in order)",
                header.join(",")
            ),
        ));
    }
    let mut rows = Vec::new();
    for (r, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != header.len() {
            return Err(ProgramError::invalid(
                path,
                format!("row {r}"),
                format!("{} cells", cells.len()),
                &format!("{} cells, one per header column", header.len()),
            ));
        }
        let mut vals = Vec::with_capacity(cells.len());
        for (c, cell) in cells.iter().enumerate() {
            let key = || format!("row {r} column {}", header[c]);
            let v: f64 = cell
                .trim()
                .parse()
                .map_err(|_| ProgramError::invalid(path, key(), format!("{cell:?}"), "a number"))?;
            vals.push(v);
        }
        if vals[0] != r as f64 {
            return Err(ProgramError::invalid(
                path,
                format!("row {r} column led"),
                cells[0],
                &format!("{r} (rows in LED order, from 0)"),
            ));
        }
        let tracking = vals[vals.len() - 1];
        if tracking != 1.0 {
            return Err(ProgramError::invalid(
                path,
                format!("row {r} column {TRACKING}"),
                cells[cells.len() - 1],
                "1 (the tracking frame lights every LED fully)",
            ));
        }
        rows.push(LedRow {
            dir: [vals[1], vals[2], vals[3]],
            solid_angle: vals[4],
            drive: vals[5..vals.len() - 1].to_vec(),
        });
    }
    Ok(rows)
}

/// The stage, rate, tracking period and timing.
fn validate_header(j: &ProgramJson, path: &Path) -> Result<(), ProgramError> {
    let bad = |key: &str, value: String, expected: &str| {
        Err(ProgramError::invalid(path, key, value, expected))
    };
    if j.stage.leds == 0 {
        return bad("stage.leds", "0".into(), "at least 1");
    }
    if !(-1.0..=1.0).contains(&j.stage.y_min) {
        return bad(
            "stage.y_min",
            j.stage.y_min.to_string(),
            "in [-1, 1] (sin of the lowest covered elevation)",
        );
    }
    if !(j.fps.is_finite() && j.fps > 0.0) {
        return bad("fps", j.fps.to_string(), "a finite rate > 0");
    }
    if j.timing.frame_period_us != 1e6 / j.fps {
        return bad(
            "timing.frame_period_us",
            j.timing.frame_period_us.to_string(),
            &format!("1e6 / fps = {}", 1e6 / j.fps),
        );
    }
    let n = j.conditions.len();
    if let Some(t) = j.tracking_period {
        if n == 0 || t < 2 || !(t as usize - 1).is_multiple_of(n) {
            return bad(
                "tracking_period",
                t.to_string(),
                &format!("T >= 2 with T - 1 a multiple of the {n} conditions"),
            );
        }
    }
    Ok(())
}

/// Names unique and CSV-safe, kinds' parameters in range.
fn validate_conditions(j: &ProgramJson, path: &Path) -> Result<(), ProgramError> {
    if j.conditions.is_empty() {
        return Err(ProgramError::invalid(
            path,
            "conditions",
            "[]",
            "at least one condition",
        ));
    }
    for (i, c) in j.conditions.iter().enumerate() {
        let key = |k: &str| format!("conditions[{i}].{k}");
        let name = c.name();
        if name.is_empty()
            || name == TRACKING
            || name.contains([',', '"', '\n', '\r'])
            || j.conditions[..i].iter().any(|o| o.name() == name)
        {
            return Err(ProgramError::invalid(
                path,
                key("name"),
                format!("{name:?}"),
                "a unique non-empty name other than \"tracking\", without commas, quotes or line breaks",
            ));
        }
        match *c {
            ProgramCondition::Olat { led, .. } if led >= j.stage.leds => {
                return Err(ProgramError::invalid(
                    path,
                    key("led"),
                    led,
                    &format!("an LED below stage.leds = {}", j.stage.leds),
                ));
            }
            ProgramCondition::Sh { .. } => check_sh(j, c, path, &key)?,
            ProgramCondition::Local { dir, width_deg, .. } => {
                if !(width_deg.is_finite() && width_deg > 0.0) {
                    return Err(ProgramError::invalid(
                        path,
                        key("width_deg"),
                        width_deg,
                        "a finite width > 0 degrees",
                    ));
                }
                check_unit(dir, path, &key("dir"))?;
            }
            _ => {}
        }
    }
    Ok(())
}

/// One period of slots `0, 1, …`, each a known condition or `tracking` (present exactly when
/// there is a tracking period), every condition shown.
fn validate_sequence(j: &ProgramJson, path: &Path) -> Result<(), ProgramError> {
    let n = j.conditions.len();
    let period = j.tracking_period.map_or(n, |t| t as usize);
    if j.sequence.len() != period {
        return Err(ProgramError::invalid(
            path,
            "sequence",
            format!("{} slots", j.sequence.len()),
            &format!("{period} slots (one period: the tracking period, else the conditions)"),
        ));
    }
    for (i, s) in j.sequence.iter().enumerate() {
        if s.slot != i {
            return Err(ProgramError::invalid(
                path,
                format!("sequence[{i}].slot"),
                s.slot,
                &format!("{i} (slots in order, from 0)"),
            ));
        }
        let known = j.conditions.iter().any(|c| c.name() == s.condition)
            || (s.condition == TRACKING && j.tracking_period.is_some());
        if !known {
            return Err(ProgramError::invalid(
                path,
                format!("sequence[{i}].condition"),
                format!("{:?}", s.condition),
                "a condition's name, or \"tracking\" when there is a tracking period",
            ));
        }
    }
    let shown = |name: &str| j.sequence.iter().any(|s| s.condition == name);
    let missing = j
        .conditions
        .iter()
        .map(ProgramCondition::name)
        .chain(j.tracking_period.map(|_| TRACKING))
        .find(|name| !shown(name));
    if let Some(name) = missing {
        return Err(ProgramError::invalid(
            path,
            "sequence",
            format!("no slot showing {name:?}"),
            "every condition (and the tracking frame, with a tracking period) in the period",
        ));
    }
    Ok(())
}

/// The drive table against `program.json`: one row per LED, unit directions, solid angles and
/// drive levels finite, levels in `[0, 1]`.
fn validate_drive(p: &StageProgram, path: &Path) -> Result<(), ProgramError> {
    let leds = p.json.stage.leds;
    if p.leds.len() != leds {
        return Err(ProgramError::invalid(
            path,
            "rows",
            p.leds.len(),
            &format!("{leds}, one per LED (stage.leds in program.json)"),
        ));
    }
    let n = p.json.conditions.len();
    for (r, row) in p.leds.iter().enumerate() {
        check_unit(row.dir, path, &format!("row {r} columns x,y,z"))?;
        if !(row.solid_angle.is_finite() && row.solid_angle >= 0.0) {
            return Err(ProgramError::invalid(
                path,
                format!("row {r} column solid_angle"),
                row.solid_angle,
                "a finite solid angle >= 0 sr",
            ));
        }
        if row.drive.len() != n {
            return Err(ProgramError::invalid(
                path,
                format!("row {r}"),
                format!("{} drive levels", row.drive.len()),
                &format!("{n}, one per condition"),
            ));
        }
        for (c, &v) in row.drive.iter().enumerate() {
            if !(0.0..=1.0).contains(&v) {
                return Err(ProgramError::invalid(
                    path,
                    format!("row {r} column {}", p.json.conditions[c].name()),
                    v,
                    "a drive level in [0, 1]",
                ));
            }
        }
    }
    validate_patterns(p, path)
}

/// An SH condition's `order` the set's, `index` below `(order+1)^2` with `l`, `m` its band and
/// order, `scale > 0` and `offset` finite.
fn check_sh(
    j: &ProgramJson,
    c: &ProgramCondition,
    path: &Path,
    key: &dyn Fn(&str) -> String,
) -> Result<(), ProgramError> {
    let ProgramCondition::Sh {
        order,
        index,
        l,
        m,
        scale,
        offset,
        ..
    } = *c
    else {
        return Ok(());
    };
    if j.condition_set.sh_order != Some(order) {
        return Err(ProgramError::invalid(
            path,
            key("order"),
            order,
            &format!(
                "condition_set.sh_order = {:?}, the order of every SH condition",
                j.condition_set.sh_order
            ),
        ));
    }
    let band_ok = (m.unsigned_abs() as usize) <= l && (l * (l + 1)) as i64 + m == index as i64;
    if index >= crate::sh::num_coeffs(order) || !band_ok {
        return Err(ProgramError::invalid(
            path,
            key("index"),
            format!("{index} (l {l}, m {m})"),
            &format!(
                "an index below (order+1)^2 = {} with index = l(l+1)+m and |m| <= l",
                crate::sh::num_coeffs(order)
            ),
        ));
    }
    if !(scale.is_finite() && scale > 0.0 && offset.is_finite()) {
        return Err(ProgramError::invalid(
            path,
            key("scale"),
            format!("{scale} (offset {offset})"),
            "a finite scale > 0 and a finite offset",
        ));
    }
    Ok(())
}

/// How far a drive level may be from the one its condition's parameters give (`PATTERN_TOLERANCE`
/// of the full `[0, 1]` range): the writer's levels agree to a few ulps; the margin admits a
/// hand-edited table with nine decimals.
const PATTERN_TOLERANCE: f64 = 1e-9;

/// Each drive column against its condition's definition at the LEDs' directions: OLAT one-hot,
/// SH `(Y_lm(d_j) − offset) / scale`, local the lobe, uniform all on. A table that is in range
/// but shows another pattern would be photographed and then undone as the condition it is not.
fn validate_patterns(p: &StageProgram, path: &Path) -> Result<(), ProgramError> {
    let mut sh: Option<(crate::sh::ShEval, Vec<f64>)> = None;
    for (i, c) in p.json.conditions.iter().enumerate() {
        let light = match *c {
            ProgramCondition::Local { dir, width_deg, .. } => {
                Some(LocalLight::gaussian(DVec3::from_array(dir), width_deg))
            }
            _ => None,
        };
        for (r, row) in p.leds.iter().enumerate() {
            let d = DVec3::from_array(row.dir);
            let want = match *c {
                ProgramCondition::Olat { led, .. } => f64::from(u8::from(led == r)),
                ProgramCondition::Sh {
                    order,
                    index,
                    scale,
                    offset,
                    ..
                } => {
                    let (e, y) = sh.get_or_insert_with(|| {
                        let e = crate::sh::ShEval::new(order);
                        let y = vec![0.0; e.len()];
                        (e, y)
                    });
                    e.eval(d, y);
                    ((y[index] - offset) / scale).clamp(0.0, 1.0)
                }
                ProgramCondition::Local { .. } => light.as_ref().map_or(1.0, |l| l.eval(d)),
                ProgramCondition::Uniform { .. } => 1.0,
            };
            let v = row.drive[i];
            if (v - want).abs() > PATTERN_TOLERANCE {
                return Err(ProgramError::invalid(
                    path,
                    format!("row {r} column {}", c.name()),
                    v,
                    &format!(
                        "{want}, the drive level conditions[{i}] of program.json gives at this LED's direction"
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn check_unit(d: [f64; 3], path: &Path, key: &str) -> Result<(), ProgramError> {
    let len = DVec3::from_array(d).length();
    if (len - 1.0).abs() <= UNIT_TOLERANCE {
        Ok(())
    } else {
        Err(ProgramError::invalid(
            path,
            key,
            format!("{d:?} (length {len})"),
            "a unit direction from the subject toward the light",
        ))
    }
}

/// The first line where `found` and `want` differ: (`line N`, the line found).
fn first_difference(found: &str, want: &str) -> (String, String) {
    let mut f = found.lines();
    let mut w = want.lines();
    for i in 1.. {
        match (f.next(), w.next()) {
            (Some(a), Some(b)) if a == b => continue,
            (a, _) => return (format!("line {i}"), format!("{:?}", a.unwrap_or(""))),
        }
    }
    unreachable!("the loop returns at the first difference")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sh::ShEval;
    use crate::stage::{load_stage, SetSpec};
    use relume_pipeline::recording::schedule_label;
    use relume_pipeline::Label;

    /// The program of a built-in set on a built-in stage, on relume's schedule.
    fn program(stage: &str, set: &str, fps: f64, tracking_period: Option<u32>) -> StageProgram {
        let stage = load_stage(stage).unwrap();
        let set = SetSpec::load(set).unwrap().build(&stage);
        let n = set.conditions.len();
        let period = tracking_period.map_or(n as u64, u64::from);
        let sequence: Vec<Option<usize>> = (0..period)
            .map(|k| match schedule_label(k, n, tracking_period) {
                Label::Condition(c) => Some(c as usize),
                _ => None,
            })
            .collect();
        StageProgram::new(&stage, &set, fps, tracking_period, &sequence).unwrap()
    }

    /// `p` written to a fresh directory.
    fn written(p: &StageProgram) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        p.write(dir.path()).unwrap();
        dir
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    fn dir_bits(v: &[DVec3]) -> Vec<[u64; 3]> {
        v.iter().map(|d| d.to_array().map(f64::to_bits)).collect()
    }

    /// The kind's floats as bits (`==` would take `-0.0` for `0.0`).
    fn kind_bits(k: &ConditionKind) -> Vec<u64> {
        match *k {
            ConditionKind::Sh { scale, offset, .. } => bits(&[scale, offset]),
            ConditionKind::Local { dir, width_deg } => bits(&[dir[0], dir[1], dir[2], width_deg]),
            _ => Vec::new(),
        }
    }

    const CASES: [(&str, &str, f64, Option<u32>); 6] = [
        ("ls253", "9+11", 1000.0, Some(21)),
        ("ls253", "9+11", 240.0, None),
        ("ls253", "sh4", 600.0, Some(51)),
        ("ls156", "4+16", 333.0, None),
        ("ls156", "olat", 1000.0, Some(157)),
        ("ls253", "16+4", 1e-3, Some(21)),
    ];

    #[test]
    fn write_then_load_rebuilds_the_stage_and_the_conditions_bit_for_bit() {
        for (stage_name, set_name, fps, tp) in CASES {
            let what = format!("{stage_name} {set_name} {fps} {tp:?}");
            let stage = load_stage(stage_name).unwrap();
            let set = SetSpec::load(set_name).unwrap().build(&stage);
            let p = program(stage_name, set_name, fps, tp);
            let dir = written(&p);
            let back = StageProgram::load(dir.path()).unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(back, p, "{what}");
            assert_eq!(back.sequence(), p.sequence(), "{what}");
            assert_eq!(back.json.fps.to_bits(), fps.to_bits(), "{what}");

            let s = back.stage();
            assert_eq!(s.name, stage.name, "{what}");
            assert_eq!(dir_bits(&s.dirs), dir_bits(&stage.dirs), "{what}");
            assert_eq!(bits(&s.solid_angles), bits(&stage.solid_angles), "{what}");
            assert_eq!(s.y_min.to_bits(), stage.y_min.to_bits(), "{what}");

            let c = back.condition_set();
            assert_eq!(c.name, set.name, "{what}");
            assert_eq!(c.sh_order, set.sh_order, "{what}");
            assert_eq!(c.lights, set.lights, "{what}");
            assert_eq!(c.conditions, set.conditions, "{what}");
            for (a, b) in c.conditions.iter().zip(&set.conditions) {
                assert_eq!(bits(&a.pattern), bits(&b.pattern), "{what} {}", a.name);
                assert_eq!(kind_bits(&a.kind), kind_bits(&b.kind), "{what} {}", a.name);
            }
            // Written again, the program is the same bytes.
            let again = written(&back);
            for f in [PROGRAM_FILE, DRIVE_FILE, SEQUENCE_FILE] {
                let a = std::fs::read(dir.path().join(f)).unwrap();
                let b = std::fs::read(again.path().join(f)).unwrap();
                assert!(a == b, "{what}: {f} differs when rewritten");
            }
        }
    }

    #[test]
    fn every_sh_drive_level_undoes_to_the_basis_function_at_its_led() {
        for (stage_name, set_name) in [("ls253", "9+11"), ("ls253", "sh4"), ("ls156", "sh2")] {
            let dir = written(&program(stage_name, set_name, 1000.0, None));
            let p = StageProgram::load(dir.path()).unwrap();
            let set = p.condition_set();
            let mut checked = 0;
            for (i, c) in p.json.conditions.iter().enumerate() {
                let ProgramCondition::Sh {
                    order,
                    index,
                    l,
                    m,
                    scale,
                    offset,
                    ..
                } = *c
                else {
                    continue;
                };
                assert_eq!(index as i64, (l * (l + 1)) as i64 + m, "{}", c.name());
                let sp = set.conditions[i].stage_pattern().unwrap();
                let e = ShEval::new(order);
                let mut y = vec![0.0; e.len()];
                for (j, row) in p.leds.iter().enumerate() {
                    e.eval(DVec3::from_array(row.dir), &mut y);
                    let back = offset + scale * row.drive[i];
                    assert_eq!(back.to_bits(), sp.unscale(row.drive[i]).to_bits());
                    // (Y − offset) / scale, then back: a few roundings of the larger magnitude.
                    let tol = 4.0 * f64::EPSILON * (offset.abs() + scale.abs());
                    assert!(
                        (back - y[index]).abs() <= tol,
                        "{stage_name} {set_name} {} LED {j}: Y = {}, offset + scale·p = {back}",
                        c.name(),
                        y[index]
                    );
                }
                checked += 1;
            }
            assert_eq!(checked, set.sh_order.map_or(0, crate::sh::num_coeffs));
        }
    }

    #[test]
    fn every_drive_level_is_in_zero_one_and_tracking_is_all_on() {
        for (stage_name, set_name, fps, tp) in CASES {
            let p = program(stage_name, set_name, fps, tp);
            for (j, row) in p.leds.iter().enumerate() {
                for (c, v) in row.drive.iter().enumerate() {
                    assert!(
                        (0.0..=1.0).contains(v),
                        "{set_name} LED {j} {}: {v}",
                        p.json.conditions[c].name()
                    );
                }
            }
            for line in p.drive_csv().lines().skip(1) {
                assert!(line.ends_with(",1"), "{line}");
            }
        }
    }

    /// `f` of a written 9+11 program with tracking, edited by `edit`, then loaded: the error.
    fn load_edited(f: &str, edit: impl FnOnce(String) -> String) -> ProgramError {
        let dir = written(&program("ls253", "9+11", 1000.0, Some(21)));
        let path = dir.path().join(f);
        let text = std::fs::read_to_string(&path).unwrap();
        let edited = edit(text.clone());
        assert_ne!(edited, text, "the edit of {f} changed nothing");
        std::fs::write(&path, edited).unwrap();
        StageProgram::load(dir.path()).unwrap_err()
    }

    fn assert_names(e: &ProgramError, parts: &[&str]) {
        let m = e.to_string();
        for p in parts {
            assert!(m.contains(p), "`{p}` not in: {m}");
        }
    }

    /// `drive.csv` with row `r`'s cell in column `col` replaced by `v`.
    fn set_cell(text: String, r: usize, col: &str, v: &str) -> String {
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let c = lines[0].split(',').position(|h| h == col).unwrap();
        let mut cells: Vec<&str> = lines[r + 1].split(',').collect();
        cells[c] = v;
        lines[r + 1] = cells.join(",");
        lines.join("\n") + "\n"
    }

    #[test]
    fn load_refuses_unknown_keys_naming_the_file_and_the_key() {
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"version\"", "\"exposure_us\": 500,\n  \"version\"", 1)
        });
        assert!(matches!(e, ProgramError::UnknownKey { ref key, .. } if key == "exposure_us"));
        assert_names(&e, &["program.json:", "`exposure_us`"]);
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"y_min\"", "\"leds_per_row\": 11,\n    \"y_min\"", 1)
        });
        assert_names(&e, &["program.json:", "unknown key `leds_per_row`"]);
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"scale\"", "\"gamma\": 2.2,\n      \"scale\"", 1)
        });
        assert_names(&e, &["program.json:", "gamma"]);
    }

    #[test]
    fn load_refuses_another_version_or_format() {
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"version\": 1", "\"version\": 2", 1)
        });
        assert!(
            matches!(e, ProgramError::Unsupported { ref key, ref value, .. }
            if key == "version" && value == "2")
        );
        assert_names(&e, &["program.json", "`version` is 2", "version 1"]);
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen(FORMAT_NAME, "relume-recording", 1)
        });
        assert_names(&e, &["program.json", "`format`", "relume-recording"]);
    }

    #[test]
    fn load_refuses_a_drive_level_out_of_range_naming_row_column_and_value() {
        for (v, shown) in [
            ("1.5", "1.5"),
            ("-0.25", "-0.25"),
            ("NaN", "NaN"),
            ("inf", "inf"),
        ] {
            let e = load_edited(DRIVE_FILE, |t| set_cell(t, 17, "sh_03", v));
            assert!(matches!(e, ProgramError::Invalid { .. }), "{e}");
            assert_names(&e, &["drive.csv", "`row 17 column sh_03`", shown, "[0, 1]"]);
        }
        let e = load_edited(DRIVE_FILE, |t| set_cell(t, 4, "local_02", "bright"));
        assert_names(
            &e,
            &[
                "drive.csv",
                "row 4 column local_02",
                "\"bright\"",
                "a number",
            ],
        );
        let e = load_edited(DRIVE_FILE, |t| set_cell(t, 9, TRACKING, "0.5"));
        assert_names(&e, &["drive.csv", "row 9 column tracking", "0.5"]);
    }

    #[test]
    fn load_refuses_a_drive_level_in_range_that_is_not_its_conditions_pattern() {
        let dir = written(&program("ls253", "9+11", 1000.0, Some(21)));
        let p = StageProgram::load(dir.path()).unwrap();
        for col in ["sh_04", "local_07", "sh_00"] {
            let i = p
                .json
                .conditions
                .iter()
                .position(|c| c.name() == col)
                .unwrap();
            let v = p.leds[30].drive[i];
            let moved = if v > 0.5 { v - 1e-6 } else { v + 1e-6 };
            let e = load_edited(DRIVE_FILE, |t| set_cell(t, 30, col, &moved.to_string()));
            assert_names(
                &e,
                &[
                    "drive.csv",
                    &format!("`row 30 column {col}` is {moved}"),
                    &format!("{v}, the drive level conditions[{i}]"),
                ],
            );
        }
        // Nine decimals are close enough.
        let i = 4;
        let v = p.leds[30].drive[i];
        let dir2 = written(&p);
        let path = dir2.path().join(DRIVE_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, set_cell(text, 30, "sh_04", &format!("{v:.9}"))).unwrap();
        StageProgram::load(dir2.path()).unwrap();
    }

    #[test]
    fn load_refuses_sh_parameters_that_do_not_name_a_basis_function() {
        let e = load_edited(PROGRAM_FILE, |t| t.replacen("\"m\": -1", "\"m\": 1", 1));
        assert_names(
            &e,
            &["program.json", "`conditions[1].index` is 1 (l 1, m 1)"],
        );
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"order\": 2", "\"order\": 3", 1)
        });
        assert_names(
            &e,
            &["program.json", "`conditions[0].order` is 3", "Some(2)"],
        );
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"scale\": 0.28209479177387814", "\"scale\": 0", 1)
        });
        assert_names(
            &e,
            &["program.json", "`conditions[0].scale` is 0", "scale > 0"],
        );
    }

    #[test]
    fn load_refuses_an_led_count_that_disagrees_between_the_files() {
        // A row missing from drive.csv.
        let e = load_edited(DRIVE_FILE, |t| {
            let mut lines: Vec<&str> = t.lines().collect();
            lines.pop();
            lines.join("\n") + "\n"
        });
        assert_names(&e, &["drive.csv", "`rows` is 252", "253, one per LED"]);
        // program.json claiming another stage size.
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"leds\": 253", "\"leds\": 156", 1)
        });
        assert_names(&e, &["drive.csv", "`rows` is 253", "156, one per LED"]);
        // A column missing from the header.
        let e = load_edited(DRIVE_FILE, |t| t.replacen("sh_08,", "", 1));
        assert_names(
            &e,
            &["drive.csv", "`header`", "the conditions of program.json"],
        );
    }

    #[test]
    fn load_refuses_a_sequence_that_disagrees() {
        let e = load_edited(SEQUENCE_FILE, |t| t.replacen("1,sh_00,", "1,sh_01,", 1));
        assert_names(&e, &["sequence.csv", "`line 3`", "1,sh_01,1000"]);
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"condition\": \"sh_00\"", "\"condition\": \"sh_99\"", 1)
        });
        assert_names(
            &e,
            &["program.json", "`sequence[1].condition`", "\"sh_99\""],
        );
        let e = load_edited(PROGRAM_FILE, |t| {
            t.replacen("\"tracking_period\": 21", "\"tracking_period\": 22", 1)
        });
        assert_names(&e, &["program.json", "`tracking_period` is 22"]);
    }

    #[test]
    fn new_refuses_a_sequence_naming_a_condition_the_set_lacks() {
        let stage = load_stage("ls253").unwrap();
        let set = SetSpec::load("9+11").unwrap().build(&stage);
        let e = StageProgram::new(&stage, &set, 1000.0, None, &[Some(20); 20]).unwrap_err();
        assert_names(&e, &["program.json", "sequence[0]", "below 20"]);
    }
}
