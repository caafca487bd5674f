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
use crate::sh::{num_coeffs, StagePattern};
use glam::DVec3;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The largest SH order a photograph directory may declare: the orders `relume fit --sh-order` takes.
pub const MAX_SH_ORDER: usize = 8;

/// Errors reading a photograph directory or validating `relume relight`'s settings.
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
    /// An SH photograph's `order` or `index` outside what a basis can hold.
    #[error("{path}: photo {name}: SH {field} {value} is out of range; allowed: {allowed}")]
    ShOutOfRange {
        path: PathBuf,
        name: String,
        /// `order` or `index`.
        field: &'static str,
        value: usize,
        /// The allowed range, e.g. `0..=8`.
        allowed: String,
    },
    /// Photographs that are all `uniform`: nothing to fit the EM with.
    #[error("{path}: the photographs are all uniform; a basis needs SH photographs (kind `sh`) or at least one local-light photograph (kind `local`)")]
    NoShOrLights { path: PathBuf },
    /// `relume relight --work-width` outside what `relume fit` accepts.
    #[error(
        "--work-width {work_width}: allowed: even numbers in 2..={}",
        crate::method::MAX_WORK_WIDTH
    )]
    WorkWidth { work_width: usize },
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

/// Reads and parses `index.json`.
fn read_index(ipath: &Path) -> Result<Index, PhotosError> {
    let text = std::fs::read(ipath).map_err(|source| PhotosError::Io {
        path: ipath.to_path_buf(),
        source,
    })?;
    serde_json::from_slice(&text).map_err(|e| PhotosError::Invalid {
        path: ipath.to_path_buf(),
        message: e.to_string(),
    })
}

fn invalid(ipath: &Path, message: String) -> PhotosError {
    PhotosError::Invalid {
        path: ipath.to_path_buf(),
        message,
    }
}

/// The stage's LED directions, after checking they pair up with the solid angles.
fn stage_directions(stage: &IndexStage, ipath: &Path) -> Result<Vec<DVec3>, PhotosError> {
    if stage.directions.len() != stage.solid_angles.len() || stage.directions.is_empty() {
        return Err(invalid(
            ipath,
            "stage.directions and stage.solid_angles must be non-empty and of one length".into(),
        ));
    }
    Ok(stage
        .directions
        .iter()
        .map(|d| DVec3::from_array(*d))
        .collect())
}

/// The relighting plan and lights of an index, built one photograph entry at a time.
#[derive(Default)]
struct PlanBuilder {
    conditions: Vec<Condition>,
    lights: Vec<LocalLight>,
    light_power: Vec<f64>,
    sh_order: Option<usize>,
    sh_patterns: Vec<StagePattern>,
}

impl PlanBuilder {
    /// Adds the condition of photograph entry `p` (its kind and parameters).
    fn add(
        &mut self,
        p: &IndexPhoto,
        stage: &IndexStage,
        dirs: &[DVec3],
        ipath: &Path,
    ) -> Result<(), PhotosError> {
        match p.kind.as_str() {
            "sh" => self.add_sh(p, ipath),
            "local" => self.add_local(p, stage, dirs, ipath),
            "uniform" => {
                self.conditions.push(Condition::Uniform);
                Ok(())
            }
            other => Err(invalid(
                ipath,
                format!(
                    "photo {}: kind `{other}` is not part of a relighting basis (sh, local, uniform)",
                    p.name
                ),
            )),
        }
    }

    /// An SH photograph: its order and index bounded, its pattern recorded.
    fn add_sh(&mut self, p: &IndexPhoto, ipath: &Path) -> Result<(), PhotosError> {
        let (Some(order), Some(k), Some(scale), Some(offset)) =
            (p.order, p.index, p.scale, p.offset)
        else {
            return Err(invalid(
                ipath,
                format!(
                    "photo {}: an SH photograph needs order, index, scale and offset",
                    p.name
                ),
            ));
        };
        check_sh_order_and_index(p, order, k, ipath)?;
        self.sh_order = Some(order);
        if self.sh_patterns.len() <= k {
            self.sh_patterns.resize(
                k + 1,
                StagePattern {
                    scale: 0.0,
                    offset: 0.0,
                },
            );
        }
        self.sh_patterns[k] = StagePattern { scale, offset };
        self.conditions.push(Condition::Sh(k));
        Ok(())
    }

    /// A local-light photograph: its Gaussian light and the light's power on the stage.
    fn add_local(
        &mut self,
        p: &IndexPhoto,
        stage: &IndexStage,
        dirs: &[DVec3],
        ipath: &Path,
    ) -> Result<(), PhotosError> {
        let (Some(d), Some(w)) = (p.dir, p.width_deg) else {
            return Err(invalid(
                ipath,
                format!(
                    "photo {}: a local-light photograph needs dir and width_deg",
                    p.name
                ),
            ));
        };
        let mut l = LocalLight::gaussian(DVec3::from_array(d), w);
        l.name = Some(format!("L{}", self.lights.len()));
        self.light_power.push(
            dirs.iter()
                .zip(&stage.solid_angles)
                .map(|(dj, o)| l.eval(*dj) * o)
                .sum(),
        );
        self.conditions.push(Condition::Local(self.lights.len()));
        self.lights.push(l);
        Ok(())
    }
}

/// SH order at most [`MAX_SH_ORDER`], index below the order's `(order+1)²` functions.
fn check_sh_order_and_index(
    p: &IndexPhoto,
    order: usize,
    k: usize,
    ipath: &Path,
) -> Result<(), PhotosError> {
    let out_of_range = |field, value, allowed| PhotosError::ShOutOfRange {
        path: ipath.to_path_buf(),
        name: p.name.clone(),
        field,
        value,
        allowed,
    };
    if order > MAX_SH_ORDER {
        return Err(out_of_range(
            "order",
            order,
            format!("0..={MAX_SH_ORDER} (the orders `relume fit --sh-order` takes)"),
        ));
    }
    let n = num_coeffs(order);
    if k >= n {
        return Err(out_of_range(
            "index",
            k,
            format!(
                "0..={} (order {order} has (order+1)² = {n} SH functions)",
                n - 1
            ),
        ));
    }
    Ok(())
}

/// Reads photograph entry `p`'s EXR, checking it has the size of the first one (`size`, set by it
/// when it is the first).
fn read_photo(
    dir: &Path,
    p: &IndexPhoto,
    size: &mut Option<(usize, usize)>,
) -> Result<PhotoData, PhotosError> {
    let path = dir.join(&p.file);
    let img = Image::read_exr(&path).map_err(|e| PhotosError::Invalid {
        path: path.clone(),
        message: e.to_string(),
    })?;
    match *size {
        None => *size = Some((img.width, img.height)),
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
    Ok(PhotoData::F32(img.data.iter().flatten().copied().collect()))
}

/// Reads a photograph directory (`index.json` + EXRs).
///
/// # Errors
/// Missing or malformed index, unknown condition kinds, SH orders or indices out of range, a basis
/// of uniform photographs only, unreadable or mismatched photographs.
pub fn load_dir(dir: &Path) -> Result<PhotoBasis, PhotosError> {
    let ipath = dir.join("index.json");
    let idx = read_index(&ipath)?;
    let dirs = stage_directions(&idx.stage, &ipath)?;
    let mut plan = PlanBuilder::default();
    let mut photos = Vec::new();
    let mut size: Option<(usize, usize)> = None;
    for p in &idx.photos {
        plan.add(p, &idx.stage, &dirs, &ipath)?;
        photos.push(read_photo(dir, p, &mut size)?);
    }
    let (width, height) = size.ok_or_else(|| invalid(&ipath, "no photographs".into()))?;
    if plan.sh_order.is_some() && !plan.conditions.contains(&Condition::Sh(0)) {
        return Err(invalid(
            &ipath,
            "SH photographs without sh_00 (the uniform light, needed to undo the offsets)".into(),
        ));
    }
    if plan.sh_order.is_none() && plan.lights.is_empty() {
        return Err(PhotosError::NoShOrLights { path: ipath });
    }
    Ok(PhotoBasis {
        photos: BasisPhotos {
            width,
            height,
            photos,
        },
        plan: RelightPlan {
            conditions: plan.conditions,
            sh_patterns: plan.sh_patterns,
            light_power: plan.light_power,
        },
        lights: plan.lights,
        sh_order: plan.sh_order,
    })
}

/// Checks `relume relight --work-width` as `relume fit` does: an even number in
/// `2..=`[`MAX_WORK_WIDTH`](crate::method::MAX_WORK_WIDTH).
///
/// # Errors
/// [`PhotosError::WorkWidth`] otherwise.
pub fn check_work_width(work_width: usize) -> Result<(), PhotosError> {
    if !(2..=crate::method::MAX_WORK_WIDTH).contains(&work_width) || !work_width.is_multiple_of(2) {
        return Err(PhotosError::WorkWidth { work_width });
    }
    Ok(())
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
/// A working width `relume fit` would refuse ([`check_work_width`]), reading the photographs, bad
/// edits, kernel size mismatches.
pub fn relight_dir(a: &RelightArgs) -> anyhow::Result<(Image, Vec<f64>)> {
    check_work_width(a.work_width)?;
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
