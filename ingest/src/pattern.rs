//! Numbered frame files: a sequence pattern (`cam.%06d.exr`, `cam.####.exr` or a glob such as
//! `cam.*.exr`) resolved against the directory into the frame numbers that exist, from `start` in
//! steps of `step`.
//!
//! A number on the grid with no file is a missing frame: the sequence source skips it, so the
//! demuxer sees an index gap and counts a drop, as it does for a camera that lost a frame.

use crate::IngestError;
use std::path::{Path, PathBuf};

/// One frame file of a sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameFile {
    /// The frame number in the file name.
    pub number: u64,
    /// The file.
    pub path: PathBuf,
}

/// A resolved sequence: the files on the grid `start, start + step, …` up to the last file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameFiles {
    /// The pattern as given.
    pub pattern: String,
    /// The first frame number.
    pub start: u64,
    /// The frame-number step.
    pub step: u64,
    /// The existing files, by frame number.
    pub files: Vec<FrameFile>,
}

impl FrameFiles {
    /// Grid positions from the first to the last file (existing or missing).
    #[must_use]
    pub fn span(&self) -> u64 {
        self.files
            .last()
            .map_or(0, |f| (f.number - self.start) / self.step + 1)
    }
    /// Frame numbers on the grid with no file.
    #[must_use]
    pub fn missing(&self) -> Vec<u64> {
        let mut out = Vec::new();
        let mut want = self.start;
        for f in &self.files {
            while want < f.number {
                out.push(want);
                want += self.step;
            }
            want = f.number + self.step;
        }
        out
    }
    /// The grid position (the frame's capture index) of frame `number`.
    #[must_use]
    pub fn position(&self, number: u64) -> u64 {
        (number - self.start) / self.step
    }
}

/// How the frame number is written in a file name.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Shape {
    /// `prefix` + the number (at least `width` digits, zero-padded) + `suffix`.
    Number {
        prefix: String,
        width: usize,
        suffix: String,
    },
    /// A glob; the number is the last run of digits in the file name.
    Glob,
}

/// Parses the file-name part of a pattern.
fn shape(name: &str) -> Result<Shape, String> {
    if let Some(at) = name.find('%') {
        let rest = &name[at + 1..];
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        let after = &rest[digits.len()..];
        let Some(suffix) = after.strip_prefix('d') else {
            return Err("a printf pattern needs `%d` or `%0Nd` (e.g. cam.%06d.exr)".into());
        };
        let width = if digits.is_empty() {
            1
        } else {
            digits
                .parse()
                .map_err(|_| format!("bad width `{digits}`"))?
        };
        if suffix.contains('%') || name[..at].contains('%') {
            return Err("one `%d` per pattern".into());
        }
        return Ok(Shape::Number {
            prefix: name[..at].into(),
            width,
            suffix: suffix.into(),
        });
    }
    if let Some(at) = name.find('#') {
        let count = name[at..].chars().take_while(|&c| c == '#').count();
        let suffix = &name[at + count..];
        if suffix.contains('#') {
            return Err("one run of `#` per pattern".into());
        }
        return Ok(Shape::Number {
            prefix: name[..at].into(),
            width: count,
            suffix: suffix.into(),
        });
    }
    if name.contains(['*', '?', '[']) {
        return Ok(Shape::Glob);
    }
    Err("no frame number in the pattern: use `%06d`, `####` or a glob such as `*`".into())
}

/// The number in `file` (a file name) if it fits the shape.
fn number_in(shape: &Shape, file: &str) -> Option<u64> {
    match shape {
        Shape::Number {
            prefix,
            width,
            suffix,
        } => {
            let digits = file
                .strip_prefix(prefix.as_str())?
                .strip_suffix(suffix.as_str())?;
            let ok = !digits.is_empty()
                && digits.bytes().all(|b| b.is_ascii_digit())
                && (digits.len() == *width || (digits.len() > *width && !digits.starts_with('0')));
            ok.then(|| digits.parse().ok()).flatten()
        }
        Shape::Glob => {
            let end = file.rfind(|c: char| c.is_ascii_digit())? + 1;
            let begin = file[..end]
                .rfind(|c: char| !c.is_ascii_digit())
                .map_or(0, |i| i + 1);
            file[begin..end].parse().ok()
        }
    }
}

/// Resolves `pattern` (relative to the current directory unless absolute) into the existing
/// files from `start` (default: the lowest number found) every `step` frame numbers.
///
/// # Errors
/// A pattern without a frame number, a directory that cannot be read, no file matching, or
/// `step` = 0; each names the pattern.
pub fn resolve(pattern: &str, start: Option<u64>, step: u64) -> Result<FrameFiles, IngestError> {
    let err = |message: String| IngestError::Pattern {
        pattern: pattern.into(),
        message,
    };
    if step == 0 {
        return Err(err("step must be >= 1".into()));
    }
    let path = Path::new(pattern);
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| err("the pattern names no file".into()))?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let shape = shape(name).map_err(err)?;
    let mut found: Vec<FrameFile> = Vec::new();
    if shape == Shape::Glob {
        let paths = glob::glob(pattern).map_err(|e| err(format!("bad glob: {e}")))?;
        for p in paths.flatten() {
            let n = p
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|f| number_in(&shape, f));
            if let Some(number) = n {
                found.push(FrameFile { number, path: p });
            }
        }
    } else {
        let entries = std::fs::read_dir(&dir)
            .map_err(|e| err(format!("cannot read the directory {}: {e}", dir.display())))?;
        for e in entries.flatten() {
            let file = e.file_name();
            if let Some(number) = file.to_str().and_then(|f| number_in(&shape, f)) {
                found.push(FrameFile {
                    number,
                    path: dir.join(file),
                });
            }
        }
    }
    found.sort_by(|a, b| a.number.cmp(&b.number).then_with(|| a.path.cmp(&b.path)));
    if let Some(w) = found.windows(2).find(|w| w[0].number == w[1].number) {
        return Err(err(format!(
            "frame {} has two files, {} and {}; keep one",
            w[0].number,
            w[0].path.display(),
            w[1].path.display()
        )));
    }
    let Some(first) = found.first().map(|f| f.number) else {
        return Err(err("no file matches".into()));
    };
    let start = start.unwrap_or(first);
    found.retain(|f| f.number >= start && (f.number - start).is_multiple_of(step));
    if found.is_empty() {
        return Err(err(format!(
            "no file at frame {start} or after it every {step} frames (the first file is frame {first})"
        )));
    }
    Ok(FrameFiles {
        pattern: pattern.into(),
        start,
        step,
        files: found,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(dir: &Path, names: &[&str]) {
        for n in names {
            std::fs::write(dir.join(n), b"x").unwrap();
        }
    }

    #[test]
    fn printf_hashes_and_glob_find_the_same_frames() {
        let d = tempfile::tempdir().unwrap();
        touch(
            d.path(),
            &[
                "cam.1001.png",
                "cam.1002.png",
                "cam.1004.png",
                "cam.10005.png",
                "cam.001.png",
                "other.1003.png",
            ],
        );
        for p in ["cam.%04d.png", "cam.####.png", "cam.*.png"] {
            let f = resolve(d.path().join(p).to_str().unwrap(), Some(1001), 1).unwrap();
            let nums: Vec<u64> = f.files.iter().map(|f| f.number).collect();
            // `cam.001.png` has the wrong width for the numbered forms (and is below start).
            assert_eq!(nums, [1001, 1002, 1004, 10005], "{p}");
            assert_eq!(f.missing()[..2], [1003, 1005], "{p}");
            assert_eq!(f.span(), 10005 - 1001 + 1);
        }
    }

    #[test]
    fn start_and_step_select_the_grid() {
        let d = tempfile::tempdir().unwrap();
        touch(d.path(), &["f_10.exr", "f_12.exr", "f_13.exr", "f_16.exr"]);
        let f = resolve(d.path().join("f_%d.exr").to_str().unwrap(), None, 2).unwrap();
        let nums: Vec<u64> = f.files.iter().map(|f| f.number).collect();
        assert_eq!(nums, [10, 12, 16]);
        assert_eq!(f.missing(), [14]);
        assert_eq!(f.position(16), 3);
    }

    #[test]
    fn a_pattern_matching_nothing_is_an_error_naming_it() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("cam.%06d.exr");
        let e = resolve(p.to_str().unwrap(), None, 1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cam.%06d.exr") && e.contains("no file matches"),
            "{e}"
        );
        let e = resolve(d.path().join("cam.exr").to_str().unwrap(), None, 1).unwrap_err();
        assert!(e.to_string().contains("no frame number"), "{e}");
        touch(d.path(), &["cam.000005.exr"]);
        let e = resolve(p.to_str().unwrap(), Some(10), 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("first file is frame 5"), "{e}");
    }
}
