//! Basis photographs on disk and `relume relight`: a directory written by `relume simulate` (or by a
//! real stage's export in the same layout — `index.json` naming each photograph's condition and the
//! stage's LED directions and solid angles, one EXR per photograph) relit against an EM, with edits.

use crate::edits::{EditSet, WidthOptions};
use crate::envmap::EnvMap;
use crate::factor::{Basis, BasisConfig, Space};
use crate::fit::{fit, NmSettings, Solver};
use crate::image::Image;
use crate::lights::LocalLight;
use crate::relight::{relight, BasisPhotos, Condition, PhotoData, RelightPlan};
use crate::sh::StagePattern;
use glam::DVec3;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Errors reading a photograph directory.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PhotosError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: photograph {name} is {got_w}x{got_h}, the first one {want_w}x{want_h}; every basis photograph must have one size")]
    SizeMismatch {
        path: PathBuf,
        name: String,
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
}

#[derive(Deserialize)]
struct Index {
    stage: IndexStage,
    photos: Vec<IndexPhoto>,
}

#[derive(Deserialize)]
struct IndexStage {
    directions: Vec<[f64; 3]>,
    solid_angles: Vec<f64>,
}

#[derive(Deserialize)]
struct IndexPhoto {
    file: PathBuf,
    name: String,
    kind: String,
    #[serde(default)]
    order: Option<usize>,
    #[serde(default)]
    index: Option<usize>,
    #[serde(default)]
    scale: Option<f64>,
    #[serde(default)]
    offset: Option<f64>,
    #[serde(default)]
    dir: Option<[f64; 3]>,
    #[serde(default)]
    width_deg: Option<f64>,
}

/// A loaded basis: photographs, the plan that relights them, the lights and the SH order.
pub struct PhotoBasis {
    pub photos: BasisPhotos,
    pub plan: RelightPlan,
    pub lights: Vec<LocalLight>,
    pub sh_order: Option<usize>,
}

/// Reads a photograph directory (`index.json` + EXRs).
///
/// # Errors
/// Missing or malformed index, unknown condition kinds, unreadable or mismatched photographs.
pub fn load_dir(dir: &Path) -> Result<PhotoBasis, PhotosError> {
    let ipath = dir.join("index.json");
    let text = std::fs::read(&ipath).map_err(|source| PhotosError::Io {
        path: ipath.clone(),
        source,
    })?;
    let idx: Index = serde_json::from_slice(&text).map_err(|e| PhotosError::Invalid {
        path: ipath.clone(),
        message: e.to_string(),
    })?;
    let inv = |m: String| PhotosError::Invalid {
        path: ipath.clone(),
        message: m,
    };
    if idx.stage.directions.len() != idx.stage.solid_angles.len() || idx.stage.directions.is_empty()
    {
        return Err(inv(
            "stage.directions and stage.solid_angles must be non-empty and of one length".into(),
        ));
    }
    let dirs: Vec<DVec3> = idx
        .stage
        .directions
        .iter()
        .map(|d| DVec3::from_array(*d))
        .collect();
    let mut conditions = Vec::new();
    let mut lights = Vec::new();
    let mut light_power = Vec::new();
    let mut sh_order = None;
    let mut sh_patterns: Vec<StagePattern> = Vec::new();
    let mut photos = Vec::new();
    let mut size: Option<(usize, usize)> = None;
    for p in &idx.photos {
        match p.kind.as_str() {
            "sh" => {
                let (Some(order), Some(k), Some(scale), Some(offset)) =
                    (p.order, p.index, p.scale, p.offset)
                else {
                    return Err(inv(format!(
                        "photo {}: an SH photograph needs order, index, scale and offset",
                        p.name
                    )));
                };
                sh_order = Some(order);
                if sh_patterns.len() <= k {
                    sh_patterns.resize(
                        k + 1,
                        StagePattern {
                            scale: 0.0,
                            offset: 0.0,
                        },
                    );
                }
                sh_patterns[k] = StagePattern { scale, offset };
                conditions.push(Condition::Sh(k));
            }
            "local" => {
                let (Some(d), Some(w)) = (p.dir, p.width_deg) else {
                    return Err(inv(format!(
                        "photo {}: a local-light photograph needs dir and width_deg",
                        p.name
                    )));
                };
                let mut l = LocalLight::gaussian(DVec3::from_array(d), w);
                l.name = Some(format!("L{}", lights.len()));
                light_power.push(
                    dirs.iter()
                        .zip(&idx.stage.solid_angles)
                        .map(|(dj, o)| l.eval(*dj) * o)
                        .sum(),
                );
                conditions.push(Condition::Local(lights.len()));
                lights.push(l);
            }
            "uniform" => conditions.push(Condition::Uniform),
            other => {
                return Err(inv(format!(
                "photo {}: kind `{other}` is not part of a relighting basis (sh, local, uniform)",
                p.name
            )))
            }
        }
        let path = dir.join(&p.file);
        let img = Image::read_exr(&path).map_err(|e| PhotosError::Invalid {
            path: path.clone(),
            message: e.to_string(),
        })?;
        match size {
            None => size = Some((img.width, img.height)),
            Some((w, h)) if (w, h) != (img.width, img.height) => {
                return Err(PhotosError::SizeMismatch {
                    path,
                    name: p.name.clone(),
                    got_w: img.width,
                    got_h: img.height,
                    want_w: w,
                    want_h: h,
                });
            }
            _ => {}
        }
        photos.push(PhotoData::F32(img.data.iter().flatten().copied().collect()));
    }
    let (width, height) = size.ok_or_else(|| inv("no photographs".into()))?;
    if sh_order.is_some() && !conditions.contains(&Condition::Sh(0)) {
        return Err(inv(
            "SH photographs without sh_00 (the uniform light, needed to undo the offsets)".into(),
        ));
    }
    Ok(PhotoBasis {
        photos: BasisPhotos {
            width,
            height,
            photos,
        },
        plan: RelightPlan {
            conditions,
            sh_patterns,
            light_power,
        },
        lights,
        sh_order,
    })
}

/// Settings of `relume relight`.
#[derive(Clone, Debug)]
pub struct RelightArgs {
    pub photos: PathBuf,
    pub env: EnvMap,
    pub objective: Space,
    pub w_max: f64,
    pub work_width: usize,
    pub edits: EditSet,
}

/// Fits the EM against the basis, applies the edits and relights. Returns the image and weights.
///
/// # Errors
/// Reading the photographs, bad edits, kernel size mismatches.
pub fn relight_dir(a: &RelightArgs) -> anyhow::Result<(Image, Vec<f64>)> {
    let pb = load_dir(&a.photos)?;
    let basis = Basis::new(
        BasisConfig {
            sh_order: pb.sh_order,
            lights: pb.lights.clone(),
        },
        a.work_width,
        a.work_width / 2,
    );
    let f = basis.factorize(&a.env);
    let r = fit(
        &basis.problem(&f, a.objective),
        Solver::Exact,
        a.w_max,
        NmSettings::default(),
    );
    let mut x = r.x;
    let mut energies = f.energies.clone();
    let has_sh = pb.sh_order.is_some();
    a.edits
        .apply_to_fit(&pb.lights, &mut x, &mut energies, has_sh)?;
    let repl = a
        .edits
        .apply_width(&pb.photos, &pb.plan, &pb.lights, &WidthOptions::default())?;
    let photos = if repl.is_empty() {
        pb.photos
    } else {
        repl.apply(&pb.photos)
    };
    let coefs = pb.plan.coefficients(&f.sh, &energies, &x, has_sh);
    let mut out = vec![0.0f32; photos.width * photos.height * 3];
    relight(&photos, &coefs, &mut out)?;
    let data = out.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok((
        Image {
            width: photos.width,
            height: photos.height,
            data,
        },
        x,
    ))
}
