//! The shared real EMs the report measures on (`tests/data/envmaps/valid/*.exr`, about 8.4 MB),
//! embedded in the binary so that `relume report` runs from an installed binary in any directory.
//! They are decoded from memory ([`load`]); where a run file needs a path (the pipeline and motion
//! measurements) the bytes are written into the measurement's own temporary directory ([`write`]).

use crate::envmap::io::{load_exr_bytes, LoadOptions};
use crate::envmap::EnvMap;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Every shared EM: name and file contents, in name order.
const EMS: [(&str, &[u8]); 5] = [
    (
        "city",
        include_bytes!("../../tests/data/envmaps/valid/city.exr"),
    ),
    (
        "forest",
        include_bytes!("../../tests/data/envmaps/valid/forest.exr"),
    ),
    (
        "interior",
        include_bytes!("../../tests/data/envmaps/valid/interior.exr"),
    ),
    (
        "studio",
        include_bytes!("../../tests/data/envmaps/valid/studio.exr"),
    ),
    (
        "sunrise",
        include_bytes!("../../tests/data/envmaps/valid/sunrise.exr"),
    ),
];

/// The names of the shared EMs, in name order.
#[must_use]
pub fn names() -> Vec<&'static str> {
    EMS.iter().map(|(n, _)| *n).collect()
}

/// The EXR file of the shared EM `name`, as embedded.
///
/// # Errors
/// An unknown name.
pub fn bytes(name: &str) -> Result<&'static [u8]> {
    EMS.iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .with_context(|| format!("no shared EM `{name}` (there are: {})", names().join(", ")))
}

/// Decodes the shared EM `name` from memory (what `envmap::io::load` does with its file).
///
/// # Errors
/// An unknown name or a decoding error.
pub fn load(name: &str) -> Result<EnvMap> {
    let label = PathBuf::from(format!("{name}.exr (embedded shared EM)"));
    let (m, _) = load_exr_bytes(bytes(name)?, &label, &LoadOptions::default())
        .with_context(|| format!("decoding the shared EM {}", label.display()))?;
    Ok(m)
}

/// Writes the shared EM `name` as `dir/NAME.exr` (creating `dir`) and returns that path.
///
/// # Errors
/// An unknown name or I/O.
pub fn write(name: &str, dir: &Path) -> Result<PathBuf> {
    let b = bytes(name)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let p = dir.join(format!("{name}.exr"));
    std::fs::write(&p, b).with_context(|| format!("writing {}", p.display()))?;
    Ok(p)
}

/// The shared EM `name` as a file for callers without a directory of their own (tests, tools):
/// `TMP/relume-shared-ems-VERSION/NAME.exr`, written when missing or different from the embedded
/// bytes (through a temporary file and a rename, so concurrent callers never read a partial file).
///
/// # Errors
/// An unknown name or I/O.
pub fn shared_file(name: &str) -> Result<PathBuf> {
    let b = bytes(name)?;
    let dir = std::env::temp_dir().join(format!("relume-shared-ems-{}", env!("CARGO_PKG_VERSION")));
    let p = dir.join(format!("{name}.exr"));
    if std::fs::read(&p).is_ok_and(|have| have == b) {
        return Ok(p);
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let tmp = dir.join(format!("{name}.exr.{}.tmp", std::process::id()));
    std::fs::write(&tmp, b).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &p)
        .with_context(|| format!("renaming {} to {}", tmp.display(), p.display()))?;
    Ok(p)
}
