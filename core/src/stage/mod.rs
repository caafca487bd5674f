//! The description of a capture, as the hardware defines it: light-stage layouts (LED directions,
//! cell solid angles) and lighting-condition sets (what each photograph's LEDs show), plus the
//! built-in stages. Both the production path (`process`, `control`, `photos`) and the simulator
//! (`sim`) read captures through this module; it knows nothing of simulation. A stage program
//! ([`program`]) is the same description written for a light-stage sequencer.

pub mod conditions;
pub mod layout;
pub mod program;

pub use conditions::{Condition, ConditionKind, ConditionSet, SetSpec};
pub use layout::Stage;
pub use program::{ProgramError, StageProgram};

use std::path::{Path, PathBuf};

/// Errors reading the description of a capture (stage layouts, condition sets, scenes, images).
/// Every message names the file (and line or key) it is about.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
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

impl ConfigError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// A TOML error; `text` is the document, used to name the table the error sits in.
    pub fn toml(path: &Path, text: &str, e: toml::de::Error) -> Self {
        let mut message = e.to_string().trim_end().to_string();
        if let Some(table) = e.span().and_then(|s| table_at(text, s.start)) {
            message.push_str(&format!(" (in table {table})"));
        }
        Self::Toml {
            path: path.to_path_buf(),
            message,
        }
    }
    pub fn invalid(path: &Path, key: &str, message: &str) -> Self {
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

/// The built-in stage layouts, by name (the paper's devices).
pub const BUILTIN_STAGES: [(&str, &str); 2] = [
    ("ls156", include_str!("../../../configs/stages/ls156.toml")),
    ("ls253", include_str!("../../../configs/stages/ls253.toml")),
];

/// Loads a stage file or a built-in stage by name.
///
/// # Errors
/// See [`Stage::load`].
pub fn load_stage(name_or_path: &str) -> Result<Stage, ConfigError> {
    if let Some((n, text)) = BUILTIN_STAGES.iter().find(|(n, _)| *n == name_or_path) {
        return Stage::from_toml(text, Path::new(&format!("<built-in {n}>")));
    }
    Stage::load(Path::new(name_or_path))
}
