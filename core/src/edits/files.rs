//! Edits in TOML: one `[[edits]]` table ([`EditToml`]), an edit with an optional keyframe time
//! ([`KeyedEdit`]), and a saved edit file of such tables ([`EditFile`]).

use super::spec::OPS;
use super::{Edit, EditError, EditSet, EditTrack, LightOp, LightSel};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One `[[edits]]` table: exactly one target (`light`, `index`, `dir` or `sh = true`) and exactly
/// one operation; `t` (seconds) makes it a keyframe.
///
/// ```toml
/// [[edits]]
/// light = "L3"
/// scale = 0.5
///
/// [[edits]]
/// dir = [0.0, 1.0, 0.0]
/// widen = 0.4
/// t = 2.0
/// ```
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EditToml {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dir: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sh: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tint: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub remove: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub add: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub widen: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exponent: Option<f64>,
}

impl EditToml {
    /// The edit this table describes.
    ///
    /// # Errors
    /// A message naming what is missing or doubled.
    pub fn to_edit(&self) -> Result<Edit, String> {
        let mut ops = Vec::new();
        if let Some(v) = self.scale {
            ops.push(LightOp::Scale(v));
        }
        if let Some(v) = self.tint {
            ops.push(LightOp::Tint(v));
        }
        if self.remove {
            ops.push(LightOp::Remove);
        }
        if let Some(v) = self.add {
            ops.push(LightOp::Add(v));
        }
        if let Some(v) = self.widen {
            ops.push(LightOp::Widen(v));
        }
        if let Some(v) = self.exponent {
            ops.push(LightOp::Exponent(v));
        }
        if ops.len() != 1 {
            return Err(format!(
                "give exactly one operation ({OPS}); found {}",
                ops.len()
            ));
        }
        let op = ops[0];
        let mut sels = Vec::new();
        if let Some(n) = &self.light {
            sels.push(LightSel::Name(n.clone()));
        }
        if let Some(i) = self.index {
            sels.push(LightSel::Index(i));
        }
        if let Some(d) = self.dir {
            sels.push(LightSel::Nearest(DVec3::from_array(d)));
        }
        let edit = match (self.sh, sels.len()) {
            (true, 0) => match op {
                LightOp::Scale(s) => Edit::ShScale(s),
                _ => return Err("`sh = true` allows only `scale`".into()),
            },
            (false, 1) => Edit::Light { light: sels.remove(0), op },
            _ => return Err("give exactly one target: `light = \"NAME\"`, `index = N`, `dir = [x, y, z]` or `sh = true`".into()),
        };
        match &edit {
            Edit::ShScale(s) => LightOp::Scale(*s).validate(),
            Edit::Light { op, .. } => op.validate(),
        }
        .map_err(|e| e.to_string())?;
        if let Some(t) = self.t {
            if !t.is_finite() {
                return Err(format!("t = {t} must be finite"));
            }
        }
        Ok(edit)
    }

    /// The table form of an edit.
    #[must_use]
    pub fn from_edit(edit: &Edit, t: Option<f64>) -> Self {
        let mut e = EditToml {
            t,
            ..Default::default()
        };
        let op = match edit {
            Edit::ShScale(s) => {
                e.sh = true;
                LightOp::Scale(*s)
            }
            Edit::Light { light, op } => {
                match light {
                    LightSel::Index(i) => e.index = Some(*i),
                    LightSel::Name(n) => e.light = Some(n.clone()),
                    LightSel::Nearest(d) => e.dir = Some(d.to_array()),
                }
                *op
            }
        };
        match op {
            LightOp::Scale(v) => e.scale = Some(v),
            LightOp::Tint(v) => e.tint = Some(v),
            LightOp::Remove => e.remove = true,
            LightOp::Add(v) => e.add = Some(v),
            LightOp::Widen(v) => e.widen = Some(v),
            LightOp::Exponent(v) => e.exponent = Some(v),
        }
        e
    }
}

/// An edit with an optional keyframe time (seconds).
#[derive(Clone, Debug, PartialEq)]
pub struct KeyedEdit {
    pub t: Option<f64>,
    pub edit: Edit,
}

/// A saved edit file: `[[edits]]` tables.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EditFile {
    pub edits: Vec<KeyedEdit>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EditFileToml {
    #[serde(default)]
    edits: Vec<EditToml>,
}

impl EditFile {
    /// Parses TOML text (`path` is for messages only).
    ///
    /// # Errors
    /// TOML syntax or unknown keys (with line and column), or an invalid table (with its index).
    pub fn parse(text: &str, path: &Path) -> Result<Self, EditError> {
        let f: EditFileToml = toml::from_str(text).map_err(|e| EditError::Toml {
            path: path.into(),
            message: e.to_string(),
        })?;
        let edits = f
            .edits
            .iter()
            .enumerate()
            .map(|(index, e)| {
                e.to_edit()
                    .map(|edit| KeyedEdit { t: e.t, edit })
                    .map_err(|message| EditError::InvalidEntry {
                        path: path.into(),
                        index,
                        message,
                    })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { edits })
    }

    /// Reads an edit file.
    ///
    /// # Errors
    /// As [`EditFile::parse`], or I/O.
    pub fn load(path: &Path) -> Result<Self, EditError> {
        let text = std::fs::read_to_string(path).map_err(|source| EditError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// The TOML text of this file.
    ///
    /// # Panics
    /// Never for edits built by this module (serialisation of plain tables cannot fail).
    #[must_use]
    pub fn to_toml(&self) -> String {
        let f = EditFileToml {
            edits: self
                .edits
                .iter()
                .map(|k| EditToml::from_edit(&k.edit, k.t))
                .collect(),
        };
        toml::to_string(&f).expect("edit tables serialise")
    }

    /// Writes the file.
    ///
    /// # Errors
    /// I/O.
    pub fn save(&self, path: &Path) -> Result<(), EditError> {
        std::fs::write(path, self.to_toml()).map_err(|source| EditError::Io {
            path: path.into(),
            source,
        })
    }

    /// The edits without times, as a set (for a still).
    #[must_use]
    pub fn edit_set(&self) -> EditSet {
        EditSet::new(self.edits.iter().map(|k| k.edit.clone()).collect())
    }

    /// The keyframe track of this file (edits without `t` are keys at `t = 0`).
    #[must_use]
    pub fn track(&self) -> EditTrack {
        EditTrack::new(
            self.edits
                .iter()
                .map(|k| (k.t.unwrap_or(0.0), k.edit.clone()))
                .collect(),
        )
    }
}
