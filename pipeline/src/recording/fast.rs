//! The fast-replay file `frames.rlf`: its header and frame-record encoding (little-endian, fixed
//! offsets so it can be memory-mapped) and the check of an opened file against the manifest.

use super::{Manifest, RecordingError, FAST_HEADER_SIZE, FAST_MAGIC, FAST_RECORD_HEADER_SIZE};
use crate::frame::{FrameMeta, Label};
use half::f16;
use std::path::Path;

pub(super) fn fast_header(width: u32, height: u32, count: u64, fps: f64) -> [u8; FAST_HEADER_SIZE] {
    let mut h = [0u8; FAST_HEADER_SIZE];
    h[0..8].copy_from_slice(FAST_MAGIC);
    h[8..12].copy_from_slice(&1u32.to_le_bytes());
    h[12..16].copy_from_slice(&(FAST_HEADER_SIZE as u32).to_le_bytes());
    h[16..20].copy_from_slice(&width.to_le_bytes());
    h[20..24].copy_from_slice(&height.to_le_bytes());
    h[24..28].copy_from_slice(&3u32.to_le_bytes());
    h[28..32].copy_from_slice(&(FAST_RECORD_HEADER_SIZE as u32).to_le_bytes());
    h[32..40].copy_from_slice(&count.to_le_bytes());
    h[40..48].copy_from_slice(&fps.to_le_bytes());
    h
}

pub(super) fn label_code(l: Label) -> i64 {
    match l {
        Label::Condition(c) => c as i64,
        Label::Tracking => -1,
        Label::Unknown => -2,
    }
}

pub(super) fn code_label(c: i64) -> Option<Label> {
    match c {
        -1 => Some(Label::Tracking),
        -2 => Some(Label::Unknown),
        c if (0..=u32::MAX as i64).contains(&c) => Some(Label::Condition(c as u32)),
        _ => None,
    }
}

pub(super) fn record_header(m: &FrameMeta) -> [u8; FAST_RECORD_HEADER_SIZE] {
    let mut r = [0u8; FAST_RECORD_HEADER_SIZE];
    r[0..8].copy_from_slice(&m.index.to_le_bytes());
    r[8..16].copy_from_slice(&m.timestamp.to_le_bytes());
    r[16..24].copy_from_slice(&label_code(m.label).to_le_bytes());
    r
}

pub(super) fn f16_bytes(s: &[f16]) -> std::borrow::Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        std::borrow::Cow::Borrowed(bytemuck::cast_slice(s))
    } else {
        std::borrow::Cow::Owned(s.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

pub(super) fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"))
}
pub(super) fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"))
}

pub(super) fn check_fast(path: &Path, map: &[u8], m: &Manifest) -> Result<(), RecordingError> {
    let bad = |what: String| RecordingError::FastFile {
        path: path.to_path_buf(),
        what,
    };
    if map.len() < FAST_HEADER_SIZE || &map[0..8] != FAST_MAGIC {
        return Err(bad(
            "not a relume fast-replay file (magic RLMFAST1 missing)".into(),
        ));
    }
    let fields = [
        ("version", u32_at(map, 8), 1),
        ("header size", u32_at(map, 12), FAST_HEADER_SIZE as u32),
        ("width", u32_at(map, 16), m.width),
        ("height", u32_at(map, 20), m.height),
        ("channels", u32_at(map, 24), 3),
        (
            "record header size",
            u32_at(map, 28),
            FAST_RECORD_HEADER_SIZE as u32,
        ),
    ];
    for (name, found, want) in fields {
        if found != want {
            return Err(bad(format!(
                "header field `{name}` is {found}, expected {want} (manifest / format)"
            )));
        }
    }
    let count = u64_at(map, 32);
    if count != m.frames.len() as u64 {
        return Err(bad(format!(
            "header frame count is {count}, the manifest lists {} frames{}",
            m.frames.len(),
            if count == 0 {
                " (the writer was not finished?)"
            } else {
                ""
            }
        )));
    }
    let stride = FAST_RECORD_HEADER_SIZE + m.width as usize * m.height as usize * 6;
    let want_len = FAST_HEADER_SIZE + stride * m.frames.len();
    if map.len() != want_len {
        return Err(bad(format!(
            "file is {} bytes, expected {want_len} for {} frames of {}x{}",
            map.len(),
            m.frames.len(),
            m.width,
            m.height
        )));
    }
    for (k, f) in m.frames.iter().enumerate() {
        let o = FAST_HEADER_SIZE + k * stride;
        let index = u64_at(map, o);
        let ts = f64::from_le_bytes(map[o + 8..o + 16].try_into().expect("8 bytes"));
        let label = code_label(u64_at(map, o + 16) as i64);
        if index != f.index || ts != f.timestamp || label != Some(f.condition) {
            return Err(bad(format!(
                "frame record {k} says index {index}, timestamp {ts}, label {label:?}; the \
                 manifest says frame {}, {}, {}",
                f.index, f.timestamp, f.condition
            )));
        }
    }
    Ok(())
}
