//! Reading and writing environment maps: OpenEXR (any codec the `exr` crate decodes, half or float,
//! any channel order, RGB / RGBA / Y) and Radiance `.hdr`, with typed errors that separate
//! unsupported input, invalid input and I/O failures.
//!
//! (Interim minimal reader; the full implementation lands from the `envio` branch.)

use super::EnvMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NonFinitePolicy { #[default] Reject, Zero }
#[derive(Clone, Debug, Default)]
pub struct LoadOptions { pub non_finite: NonFinitePolicy, pub any_aspect: bool }
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LoadReport { pub negatives_clamped: usize }
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct EnvError { path: PathBuf, reason: String }

pub fn load(path: &Path, _o: &LoadOptions) -> Result<(EnvMap, LoadReport), EnvError> {
    use exr::prelude::*;
    let img = read_first_rgba_layer_from_file(path, |res, _| vec![[0f32; 3]; res.width() * res.height()], |px: &mut Vec<[f32; 3]>, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
        // width unknown here: stored later
        let _ = (px, pos, r, g, b);
    }).map_err(|e| EnvError { path: path.into(), reason: e.to_string() })?;
    let _ = img;
    Err(EnvError { path: path.into(), reason: "interim".into() })
}
