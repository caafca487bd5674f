//! Scenes (`configs/scenes/*.toml`): camera, materials, objects (sphere, plane, box, OBJ mesh) with
//! transforms and keyframed motion, and the explicit list of simulated **effects**.
//!
//! Schema (every table rejects unknown keys; errors name the file, line and key):
//! ```toml
//! name = "head"
//! effects = ["shadows", "specular", "subsurface"]   # also "interreflection", "motion", "noise", "exposure", "antialias"
//! [camera]                  # pinhole, look-at
//! eye = [0, 0, 4]
//! target = [0, 0, 0]
//! up = [0, 1, 0]            # optional, default +Y
//! fov_deg = 30              # vertical field of view
//! width = 256
//! height = 256
//! [noise]                   # used only if "noise" is listed
//! seed = 1
//! gain = 4000.0             # electrons per unit radiance (shot noise ~ sqrt(signal))
//! read_sigma = 3.0          # read noise, electrons
//! [exposure]                # used only if "exposure" is listed
//! ev = 0.0                  # image = 2^ev * radiance
//! saturation = 1.0          # optional clip level (after scaling)
//! [interreflection]         # used only if "interreflection" is listed
//! samples = 16              # cosine-weighted bounce rays per pixel (fixed, seeded pattern)
//! [antialias]               # used only if "antialias" is listed
//! samples = 4               # primary rays per pixel, a square (stratified, jittered; box filter)
//! [materials.skin]          # type = lambert | glossy | mirror | skin
//! type = "skin"
//! albedo = [0.8, 0.55, 0.45]
//! wrap = 0.35               # wrap-lighting width (subsurface); 0 = Lambert
//! specular = 0.028          # F0 of the GGX layer
//! roughness = 0.45
//! texture = { type = "checker", color = [0.2, 0.2, 0.2], scale = 4.0 }   # optional, any type
//! [[objects]]
//! name = "head"
//! shape = { type = "sphere", radius = 1.0 }   # | plane {half=[hx,hz]} | box {half=[x,y,z]} | mesh {path="x.obj"}
//! material = "skin"
//! translate = [0, 0, 0]
//! rotate_deg = [0, 0, 0]    # about world X, then Y, then Z
//! scale = [0.8, 1.0, 0.9]
//! motion = [{ t = 0.0, rotate_deg = [0, 0, 0] }, { t = 1.0, rotate_deg = [0, 20, 0] }]
//! [[motion]]                # optional keyframes moving the whole scene (applied after each object's)
//! t = 0.0
//! translate = [0, 0, 0]
//! ```
//! Keyframes are interpolated linearly (per component) and held outside their range; each gives a
//! transform `T · Rz · Ry · Rx · S`. An object's world transform at time `t` is
//! `scene_motion(t) · object_motion(t) · base`. Motion is ignored unless `"motion"` is listed.

use crate::geometry::{Instance, Shape, World};
use crate::obj::load_obj;
use crate::SimError;
use glam::{DAffine3, DQuat, DVec3};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The built-in scenes, embedded in the binary: `(name, TOML)`. The first is the default.
pub const BUILTIN_SCENES: [(&str, &str); 4] = [
    ("head", include_str!("../../configs/scenes/head.toml")),
    ("helmet", include_str!("../../configs/scenes/helmet.toml")),
    ("plant", include_str!("../../configs/scenes/plant.toml")),
    ("sphere", include_str!("../../configs/scenes/sphere.toml")),
];

/// Names of the effects a scene may list.
pub const EFFECT_NAMES: [&str; 8] = [
    "shadows",
    "specular",
    "interreflection",
    "subsurface",
    "motion",
    "noise",
    "exposure",
    "antialias",
];

/// Which effects are simulated. Anything not listed costs nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[allow(clippy::struct_excessive_bools)]
pub struct Effects {
    /// Shadow rays toward each LED.
    pub shadows: bool,
    /// The GGX specular layers of the materials.
    pub specular: bool,
    /// One diffuse bounce.
    pub interreflection: bool,
    /// Wrap lighting on materials that have `wrap > 0`.
    pub subsurface: bool,
    /// Keyframed transforms.
    pub motion: bool,
    /// Seeded shot + read noise on photographs.
    pub noise: bool,
    /// Exposure scale and saturation on photographs.
    pub exposure: bool,
    /// Each pixel integrates its area (several primary rays, box filter), as a sensor's pixel
    /// does; without it a pixel is one ray through its centre, so an outline is a hard staircase
    /// that flips whole pixels under sub-pixel motion.
    pub antialias: bool,
}

impl Effects {
    /// Parses the `effects` list.
    ///
    /// # Errors
    /// An unknown name is reported with its index and the valid names.
    pub fn parse(list: &[String], path: &Path) -> Result<Self, SimError> {
        let mut e = Effects::default();
        for (i, name) in list.iter().enumerate() {
            let slot = match name.as_str() {
                "shadows" => &mut e.shadows,
                "specular" => &mut e.specular,
                "interreflection" => &mut e.interreflection,
                "subsurface" => &mut e.subsurface,
                "motion" => &mut e.motion,
                "noise" => &mut e.noise,
                "exposure" => &mut e.exposure,
                "antialias" => &mut e.antialias,
                other => {
                    return Err(SimError::invalid(
                        path,
                        &format!("effects[{i}]"),
                        &format!(
                            "unknown effect `{other}`; valid: {}",
                            EFFECT_NAMES.join(", ")
                        ),
                    ))
                }
            };
            *slot = true;
        }
        Ok(e)
    }

    /// The listed effects' names.
    #[must_use]
    pub fn names(&self) -> Vec<&'static str> {
        let f = [
            self.shadows,
            self.specular,
            self.interreflection,
            self.subsurface,
            self.motion,
            self.noise,
            self.exposure,
            self.antialias,
        ];
        EFFECT_NAMES
            .iter()
            .zip(f)
            .filter(|(_, on)| *on)
            .map(|(n, _)| *n)
            .collect()
    }
}

/// Pinhole look-at camera.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Eye position.
    pub eye: [f64; 3],
    /// Point looked at.
    pub target: [f64; 3],
    /// Up hint.
    #[serde(default = "default_up")]
    pub up: [f64; 3],
    /// Vertical field of view, degrees.
    pub fov_deg: f64,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
}

fn default_up() -> [f64; 3] {
    [0.0, 1.0, 0.0]
}

/// Shot and read noise (effect `noise`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseParams {
    /// Seed of the noise streams.
    #[serde(default)]
    pub seed: u64,
    /// Electrons per unit radiance.
    #[serde(default = "default_gain")]
    pub gain: f64,
    /// Read-noise standard deviation in electrons.
    #[serde(default = "default_read")]
    pub read_sigma: f64,
}

fn default_gain() -> f64 {
    4000.0
}
fn default_read() -> f64 {
    3.0
}

impl Default for NoiseParams {
    fn default() -> Self {
        Self {
            seed: 0,
            gain: default_gain(),
            read_sigma: default_read(),
        }
    }
}

/// Exposure (effect `exposure`).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExposureParams {
    /// Exposure value: images are scaled by `2^ev`.
    #[serde(default)]
    pub ev: f64,
    /// Saturation level after scaling (none = unclipped).
    #[serde(default)]
    pub saturation: Option<f64>,
}

/// One diffuse bounce (effect `interreflection`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterreflectionParams {
    /// Bounce rays per pixel.
    #[serde(default = "default_samples")]
    pub samples: usize,
}

fn default_samples() -> usize {
    16
}

/// Pixel-area integration (effect `antialias`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AntialiasParams {
    /// Primary rays per pixel, a square number: a stratified jittered grid of `sqrt(samples)`
    /// strata a side (fixed seed, the same pattern in every pixel and frame), averaged with equal
    /// weights.
    #[serde(default = "default_pixel_samples")]
    pub samples: usize,
}

fn default_pixel_samples() -> usize {
    4
}

impl Default for AntialiasParams {
    fn default() -> Self {
        Self {
            samples: default_pixel_samples(),
        }
    }
}

impl Default for InterreflectionParams {
    fn default() -> Self {
        Self {
            samples: default_samples(),
        }
    }
}

/// A procedural texture on object-space position, modulating the diffuse albedo.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Texture {
    /// 3-D checkerboard of cells `1/scale` wide alternating `albedo` and `color`.
    Checker {
        /// The second colour.
        color: [f64; 3],
        /// Cells per unit length.
        scale: f64,
    },
    /// Horizontal bands (along object-space Y) alternating `albedo` and `color`.
    Stripes {
        /// The second colour.
        color: [f64; 3],
        /// Bands per unit length.
        scale: f64,
    },
}

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum MaterialSpec {
    Lambert {
        albedo: [f64; 3],
        #[serde(default)]
        texture: Option<Texture>,
    },
    Glossy {
        albedo: [f64; 3],
        specular: [f64; 3],
        roughness: f64,
        #[serde(default)]
        texture: Option<Texture>,
    },
    Mirror {
        color: [f64; 3],
        #[serde(default = "mirror_roughness")]
        roughness: f64,
        #[serde(default)]
        albedo: [f64; 3],
    },
    Skin {
        albedo: [f64; 3],
        #[serde(default = "skin_wrap")]
        wrap: f64,
        #[serde(default = "skin_f0")]
        specular: f64,
        #[serde(default = "skin_roughness")]
        roughness: f64,
        #[serde(default)]
        texture: Option<Texture>,
    },
}

fn mirror_roughness() -> f64 {
    0.05
}
fn skin_wrap() -> f64 {
    0.35
}
fn skin_f0() -> f64 {
    0.028
}
fn skin_roughness() -> f64 {
    0.45
}

/// A material in the renderer's one form: diffuse (optionally wrapped) + GGX specular.
#[derive(Clone, Debug)]
pub struct Material {
    /// Diffuse albedo.
    pub albedo: [f64; 3],
    /// Optional texture on the albedo.
    pub texture: Option<Texture>,
    /// Wrap width for the subsurface-like diffuse (0 = Lambert).
    pub wrap: f64,
    /// Specular reflectance at normal incidence (Schlick F0); zero = no specular layer.
    pub f0: [f64; 3],
    /// GGX `alpha = roughness²`.
    pub alpha: f64,
}

impl Material {
    /// True if the material has a specular layer.
    #[must_use]
    pub fn has_specular(&self) -> bool {
        self.f0.iter().any(|&v| v > 0.0)
    }

    /// Diffuse albedo at object-space point `p`.
    #[must_use]
    pub fn albedo_at(&self, p: DVec3) -> [f64; 3] {
        match &self.texture {
            None => self.albedo,
            Some(Texture::Checker { color, scale }) => {
                let q = (p * *scale).floor();
                if (q.x as i64 + q.y as i64 + q.z as i64).rem_euclid(2) == 0 {
                    self.albedo
                } else {
                    *color
                }
            }
            Some(Texture::Stripes { color, scale }) => {
                if ((p.y * scale).floor() as i64).rem_euclid(2) == 0 {
                    self.albedo
                } else {
                    *color
                }
            }
        }
    }
}

/// A keyframe: time and transform components.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keyframe {
    /// Time in seconds.
    pub t: f64,
    /// Translation.
    #[serde(default)]
    pub translate: [f64; 3],
    /// Rotation about X, then Y, then Z, degrees.
    #[serde(default)]
    pub rotate_deg: [f64; 3],
    /// Scale.
    #[serde(default = "ones")]
    pub scale: [f64; 3],
}

fn ones() -> [f64; 3] {
    [1.0; 3]
}

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ShapeSpec {
    Sphere {
        #[serde(default = "one")]
        radius: f64,
    },
    Plane {
        #[serde(default)]
        half: Option<[f64; 2]>,
    },
    Box {
        half: [f64; 3],
    },
    Mesh {
        path: PathBuf,
    },
}

fn one() -> f64 {
    1.0
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectSpec {
    #[serde(default)]
    name: Option<String>,
    shape: ShapeSpec,
    material: String,
    #[serde(default)]
    translate: Option<[f64; 3]>,
    #[serde(default)]
    rotate_deg: Option<[f64; 3]>,
    #[serde(default)]
    scale: Option<[f64; 3]>,
    #[serde(default)]
    motion: Vec<Keyframe>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    name: String,
    #[serde(default)]
    description: Option<String>,
    #[serde(default)]
    effects: Vec<String>,
    camera: Camera,
    #[serde(default)]
    noise: Option<NoiseParams>,
    #[serde(default)]
    exposure: Option<ExposureParams>,
    #[serde(default)]
    interreflection: Option<InterreflectionParams>,
    #[serde(default)]
    antialias: Option<AntialiasParams>,
    materials: BTreeMap<String, MaterialSpec>,
    objects: Vec<ObjectSpec>,
    #[serde(default)]
    motion: Vec<Keyframe>,
}

/// An object of a scene.
#[derive(Clone, Debug)]
pub struct Object {
    /// Name (or `objects[i]`).
    pub name: String,
    /// Shape in object space.
    pub shape: Shape,
    /// Material index.
    pub material: usize,
    /// Static object → world transform.
    pub base: DAffine3,
    /// Keyframes (applied only with the `motion` effect).
    pub motion: Vec<Keyframe>,
}

/// A loaded scene.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// Listed effects.
    pub effects: Effects,
    /// Camera.
    pub camera: Camera,
    /// Materials.
    pub materials: Vec<Material>,
    /// Material names (same order).
    pub material_names: Vec<String>,
    /// Objects.
    pub objects: Vec<Object>,
    /// Whole-scene keyframes.
    pub motion: Vec<Keyframe>,
    /// Noise parameters.
    pub noise: NoiseParams,
    /// Exposure parameters.
    pub exposure: ExposureParams,
    /// Bounce parameters.
    pub interreflection: InterreflectionParams,
    /// Pixel-area parameters.
    pub antialias: AntialiasParams,
    /// Where it came from (a path, or `<built-in NAME>`).
    pub source: PathBuf,
}

fn keyframe_affine(k: &Keyframe) -> DAffine3 {
    trs(k.translate, k.rotate_deg, k.scale)
}

fn trs(t: [f64; 3], r: [f64; 3], s: [f64; 3]) -> DAffine3 {
    let q = DQuat::from_rotation_z(r[2].to_radians())
        * DQuat::from_rotation_y(r[1].to_radians())
        * DQuat::from_rotation_x(r[0].to_radians());
    DAffine3::from_scale_rotation_translation(DVec3::from_array(s), q, DVec3::from_array(t))
}

/// The transform of a keyframe track at time `t` (identity for an empty track).
#[must_use]
pub fn track_at(keys: &[Keyframe], t: f64) -> DAffine3 {
    match keys {
        [] => DAffine3::IDENTITY,
        [k] => keyframe_affine(k),
        _ => {
            if t <= keys[0].t {
                return keyframe_affine(&keys[0]);
            }
            for w in keys.windows(2) {
                let (a, b) = (&w[0], &w[1]);
                if t <= b.t {
                    let f = if b.t > a.t {
                        (t - a.t) / (b.t - a.t)
                    } else {
                        1.0
                    };
                    let lerp = |x: [f64; 3], y: [f64; 3]| {
                        [
                            x[0] + (y[0] - x[0]) * f,
                            x[1] + (y[1] - x[1]) * f,
                            x[2] + (y[2] - x[2]) * f,
                        ]
                    };
                    return trs(
                        lerp(a.translate, b.translate),
                        lerp(a.rotate_deg, b.rotate_deg),
                        lerp(a.scale, b.scale),
                    );
                }
            }
            keyframe_affine(keys.last().expect("non-empty"))
        }
    }
}

fn check_color(c: [f64; 3], path: &Path, key: &str) -> Result<(), SimError> {
    if c.iter().any(|v| !v.is_finite() || *v < 0.0) {
        return Err(SimError::invalid(
            path,
            key,
            "must be three finite values >= 0",
        ));
    }
    Ok(())
}

/// The largest camera side a scene may ask for: an 8K frame. Rendering cost and memory grow with
/// the pixel count times the LEDs, so a larger value is refused before any work starts.
pub const MAX_CAMERA_SIDE: usize = 8192;

/// The camera's size in 1..=[`MAX_CAMERA_SIDE`] per side and its field of view in (0°, 180°).
/// Most primary rays per pixel (`[antialias] samples`): 16 × 16 strata.
pub const MAX_PIXEL_SAMPLES: usize = 256;

fn check_camera(c: &Camera, path: &Path) -> Result<(), SimError> {
    for (key, v) in [("camera.width", c.width), ("camera.height", c.height)] {
        if !(1..=MAX_CAMERA_SIDE).contains(&v) {
            return Err(SimError::invalid(
                path,
                key,
                &format!("{v}: allowed range is 1..={MAX_CAMERA_SIDE} pixels"),
            ));
        }
    }
    if !(c.fov_deg > 0.0 && c.fov_deg < 180.0) {
        return Err(SimError::invalid(
            path,
            "camera.fov_deg",
            "must be in (0, 180)",
        ));
    }
    Ok(())
}

impl MaterialSpec {
    /// The material of `[materials.NAME]` (`key`), its colours, wrap and roughness checked.
    fn build(&self, path: &Path, key: &str) -> Result<Material, SimError> {
        Ok(match self.clone() {
            MaterialSpec::Lambert { albedo, texture } => {
                check_color(albedo, path, &format!("{key}.albedo"))?;
                Material {
                    albedo,
                    texture,
                    wrap: 0.0,
                    f0: [0.0; 3],
                    alpha: 1.0,
                }
            }
            MaterialSpec::Glossy {
                albedo,
                specular,
                roughness,
                texture,
            } => {
                check_color(albedo, path, &format!("{key}.albedo"))?;
                check_color(specular, path, &format!("{key}.specular"))?;
                Material {
                    albedo,
                    texture,
                    wrap: 0.0,
                    f0: specular,
                    alpha: roughness_alpha(roughness, path, key)?,
                }
            }
            MaterialSpec::Mirror {
                color,
                roughness,
                albedo,
            } => {
                check_color(color, path, &format!("{key}.color"))?;
                Material {
                    albedo,
                    texture: None,
                    wrap: 0.0,
                    f0: color,
                    alpha: roughness_alpha(roughness, path, key)?,
                }
            }
            MaterialSpec::Skin {
                albedo,
                wrap,
                specular,
                roughness,
                texture,
            } => {
                check_color(albedo, path, &format!("{key}.albedo"))?;
                if !(0.0..=1.0).contains(&wrap) {
                    return Err(SimError::invalid(
                        path,
                        &format!("{key}.wrap"),
                        "must be in [0, 1]",
                    ));
                }
                Material {
                    albedo,
                    texture,
                    wrap,
                    f0: [specular; 3],
                    alpha: roughness_alpha(roughness, path, key)?,
                }
            }
        })
    }
}

impl ShapeSpec {
    /// The shape of `objects[i]` (`key`); mesh paths are relative to `base_dir`.
    fn build(&self, key: &str, path: &Path, base_dir: Option<&Path>) -> Result<Shape, SimError> {
        Ok(match self {
            ShapeSpec::Sphere { radius } => {
                if *radius <= 0.0 {
                    return Err(SimError::invalid(
                        path,
                        &format!("{key}.shape.radius"),
                        "must be > 0",
                    ));
                }
                Shape::Sphere { radius: *radius }
            }
            ShapeSpec::Plane { half } => Shape::Plane { half: *half },
            ShapeSpec::Box { half } => Shape::Cuboid {
                half: DVec3::from_array(*half),
            },
            ShapeSpec::Mesh { path: rel } => {
                let Some(dir) = base_dir else {
                    return Err(SimError::invalid(
                        path,
                        &format!("{key}.shape.path"),
                        "meshes need a scene file on disk (built-in scenes cannot reference OBJ files)",
                    ));
                };
                Shape::Mesh(Arc::new(load_obj(&dir.join(rel))?))
            }
        })
    }
}

impl ObjectSpec {
    /// The object `objects[i]` (`key`): its material looked up in `material_names`, then its
    /// shape, its transform (non-degenerate) and its keyframes checked, in that order.
    fn build(
        &self,
        key: &str,
        material_names: &[String],
        path: &Path,
        base_dir: Option<&Path>,
    ) -> Result<Object, SimError> {
        let material = material_names
            .iter()
            .position(|n| *n == self.material)
            .ok_or_else(|| {
                SimError::invalid(
                    path,
                    &format!("{key}.material"),
                    &format!(
                        "`{}` is not defined under [materials] (have: {})",
                        self.material,
                        material_names.join(", ")
                    ),
                )
            })?;
        let shape = self.shape.build(key, path, base_dir)?;
        let base = trs(
            self.translate.unwrap_or([0.0; 3]),
            self.rotate_deg.unwrap_or([0.0; 3]),
            self.scale.unwrap_or([1.0; 3]),
        );
        if base.matrix3.determinant().abs() < 1e-12 {
            return Err(SimError::invalid(
                path,
                &format!("{key}.scale"),
                "must be non-zero in every axis",
            ));
        }
        check_keys(&self.motion, path, &format!("{key}.motion"))?;
        Ok(Object {
            name: self.name.clone().unwrap_or_else(|| key.to_string()),
            shape,
            material,
            base,
            motion: self.motion.clone(),
        })
    }
}

impl Scene {
    /// Loads a scene file, or a built-in scene by name (`head`, `helmet`, `plant`, `sphere`).
    ///
    /// # Errors
    /// I/O, TOML schema (with line and key) and value errors, naming the file.
    pub fn load(path_or_name: &str) -> Result<Self, SimError> {
        if let Some((_, text)) = BUILTIN_SCENES.iter().find(|(n, _)| *n == path_or_name) {
            return Self::from_toml(text, Path::new(&format!("<built-in {path_or_name}>")), None);
        }
        let path = Path::new(path_or_name);
        let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
        Self::from_toml(&text, path, path.parent())
    }

    /// The default scene (the head).
    ///
    /// # Panics
    /// Never (the built-in scenes are tested).
    #[must_use]
    pub fn default_scene() -> Self {
        Self::load(BUILTIN_SCENES[0].0).expect("built-in scene parses")
    }

    /// Parses a scene; `path` names it in errors, `base_dir` anchors mesh paths.
    ///
    /// # Errors
    /// See [`Scene::load`].
    pub fn from_toml(text: &str, path: &Path, base_dir: Option<&Path>) -> Result<Self, SimError> {
        let f: SceneFile = toml::from_str(text).map_err(|e| SimError::toml(path, text, e))?;
        let effects = Effects::parse(&f.effects, path)?;
        check_camera(&f.camera, path)?;
        if let Some(a) = &f.antialias {
            let side = (a.samples as f64).sqrt().round() as usize;
            if !(1..=MAX_PIXEL_SAMPLES).contains(&a.samples) || side * side != a.samples {
                return Err(SimError::invalid(
                    path,
                    "antialias.samples",
                    &format!(
                        "{}: must be a square number of rays per pixel (1, 4, 9, ... {MAX_PIXEL_SAMPLES})",
                        a.samples
                    ),
                ));
            }
        }
        let mut materials = Vec::new();
        let mut material_names = Vec::new();
        for (name, spec) in &f.materials {
            materials.push(spec.build(path, &format!("materials.{name}"))?);
            material_names.push(name.clone());
        }
        let objects = f
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| o.build(&format!("objects[{i}]"), &material_names, path, base_dir))
            .collect::<Result<Vec<_>, _>>()?;
        if objects.is_empty() {
            return Err(SimError::invalid(
                path,
                "objects",
                "a scene needs at least one object",
            ));
        }
        check_keys(&f.motion, path, "motion")?;
        Ok(Scene {
            name: f.name,
            description: f.description.unwrap_or_default(),
            effects,
            camera: f.camera,
            materials,
            material_names,
            objects,
            motion: f.motion,
            noise: f.noise.unwrap_or_default(),
            exposure: f.exposure.unwrap_or_default(),
            interreflection: f.interreflection.unwrap_or_default(),
            antialias: f.antialias.unwrap_or_default(),
            source: path.to_path_buf(),
        })
    }

    /// The scene turning about +Y at a constant `deg_per_s` from time 0 (its own keyframes
    /// replaced; the `motion` effect switched on): the head turn of the motion tests.
    /// Zero speed gives a static scene.
    #[must_use]
    pub fn with_yaw_speed(mut self, deg_per_s: f64) -> Self {
        // Keyframes far enough apart for any capture (linear interpolation of the yaw angle).
        let t_end = 1.0e4;
        self.motion = vec![
            Keyframe {
                t: 0.0,
                translate: [0.0; 3],
                rotate_deg: [0.0; 3],
                scale: [1.0; 3],
            },
            Keyframe {
                t: t_end,
                translate: [0.0; 3],
                rotate_deg: [0.0, deg_per_s * t_end, 0.0],
                scale: [1.0; 3],
            },
        ];
        for o in &mut self.objects {
            o.motion.clear();
        }
        self.effects.motion = deg_per_s != 0.0;
        self
    }

    /// True if the scene looks the same at every time (no `motion` effect, or no keyframes).
    #[must_use]
    pub fn is_static(&self) -> bool {
        !self.effects.motion
            || (self.motion.is_empty() && self.objects.iter().all(|o| o.motion.is_empty()))
    }

    /// True if the scene is one convex shape (sphere, box or plane) and nothing else: it can neither
    /// shadow nor light itself, so shadow and bounce rays are skipped.
    #[must_use]
    pub fn is_single_convex(&self) -> bool {
        self.objects.len() == 1 && self.objects[0].shape.is_convex()
    }

    /// The world at time `t` (motion applied only with the `motion` effect).
    #[must_use]
    pub fn world_at(&self, t: f64) -> World {
        let moving = self.effects.motion;
        let scene_m = if moving {
            track_at(&self.motion, t)
        } else {
            DAffine3::IDENTITY
        };
        let inst = self
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let m = if moving {
                    scene_m * track_at(&o.motion, t) * o.base
                } else {
                    o.base
                };
                Instance::new(o.shape.clone(), o.material, i, m)
            })
            .collect();
        World::new(inst)
    }

    /// Latest keyframe time of the scene (0 if none).
    #[must_use]
    pub fn duration(&self) -> f64 {
        self.motion
            .iter()
            .chain(self.objects.iter().flat_map(|o| o.motion.iter()))
            .map(|k| k.t)
            .fold(0.0, f64::max)
    }
}

fn roughness_alpha(r: f64, path: &Path, key: &str) -> Result<f64, SimError> {
    if !(r > 0.0 && r <= 1.0) {
        return Err(SimError::invalid(
            path,
            &format!("{key}.roughness"),
            "must be in (0, 1]",
        ));
    }
    Ok(r * r)
}

fn check_keys(keys: &[Keyframe], path: &Path, key: &str) -> Result<(), SimError> {
    for (i, w) in keys.windows(2).enumerate() {
        if w[1].t < w[0].t {
            return Err(SimError::invalid(
                path,
                &format!("{key}[{}].t", i + 1),
                "keyframe times must not decrease",
            ));
        }
    }
    Ok(())
}
