//! The light-stage simulator (issue 3): stage layouts, lighting-condition sets, scenes, and a renderer
//! that photographs a synthetic subject on a simulated light stage.
//!
//! Units and conventions:
//! - LEDs are distant lights (see [`stage`]). A condition is a *pattern*: LED `j` shows radiance
//!   `p_j` (in `[0, 1]`) over its cell, so it delivers power `p_j * Ω_j` (Ω_j = the cell's solid angle).
//! - The **OLAT stack** holds, per LED, the image under LED `j` delivering unit power (unit
//!   radiance × solid angle, i.e. a directional light of unit irradiance at normal incidence). Then by
//!   linearity of light transport the photograph under a pattern is `Σ_j p_j Ω_j OLAT_j`, and the ground
//!   truth under an EM is `Σ_j E_j OLAT_j` with `E_j = ∫_cell L dω` ([`stage::Stage::integrate_env`]).
//! - A white Lambertian surface under uniform radiance `L` has radiance `L` (tested).
//! - Only the effects a scene lists are simulated ([`scene::Effects`]); a static scene is rendered once
//!   (the OLAT field) and every photograph is formed from it.

pub mod analytic;
pub mod capture;
pub mod cli;
pub mod conditions;
pub mod eval;
pub mod geometry;
pub mod image;
pub mod obj;
pub mod render;
pub mod rng;
pub mod scene;
pub mod stage;

use std::path::{Path, PathBuf};

/// Errors of the simulator. Every message names the file (and line or key) it is about.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A TOML file did not match its schema (the message carries line, column and key).
    #[error("{path}: {message}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// The TOML error, with its location.
        message: String,
    },
    /// A line of a text file (directions, OBJ) is malformed.
    #[error("{file}:{line}: {message}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// 1-based line (0 = the file as a whole).
        line: usize,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("{path}: `{key}` {message}")]
    Invalid {
        /// The file (or `<built-in>` name).
        path: PathBuf,
        /// The key path, e.g. `objects[2].material`.
        key: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// Writing an image failed.
    #[error("{path}: cannot write image: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
    /// Something outside a file is inconsistent (e.g. a condition set that does not fit the stage).
    #[error("{0}")]
    Other(String),
}

impl SimError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// A TOML error; `text` is the document, used to name the table the error sits in.
    pub(crate) fn toml(path: &Path, text: &str, e: toml::de::Error) -> Self {
        let mut message = e.to_string().trim_end().to_string();
        if let Some(table) = e.span().and_then(|s| table_at(text, s.start)) {
            message.push_str(&format!(" (in table {table})"));
        }
        Self::Toml {
            path: path.to_path_buf(),
            message,
        }
    }
    pub(crate) fn invalid(path: &Path, key: &str, message: &str) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            key: key.to_string(),
            message: message.to_string(),
        }
    }
}

/// The header (`[camera]`, `[[objects]]` #n) of the TOML table holding byte `offset` of `text`.
fn table_at(text: &str, offset: usize) -> Option<String> {
    let mut header: Option<String> = None;
    let mut counts: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    let mut pos = 0;
    for line in text.split_inclusive('\n') {
        if pos > offset {
            break;
        }
        let t = line.trim();
        if let Some(name) = t.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            let c = counts.entry(name.trim().to_string()).or_insert(0);
            header = Some(format!("[[{}]] #{}", name.trim(), *c));
            *c += 1;
        } else if let Some(name) = t.strip_prefix('[').and_then(|r| r.split(']').next()) {
            header = Some(format!("[{}]", name.trim()));
        }
        pos += line.len();
    }
    header
}
