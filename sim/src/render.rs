//! The renderer: per pixel one primary ray (or, with the `antialias` effect, `samples` stratified
//! rays over the pixel's area, averaged), then per LED the BRDF × cosine × visibility, giving the
//! pixel's **light-transport vector** (its value in every OLAT image). The OLAT stack stores these
//! vectors; a photograph under a pattern is their pattern-weighted sum; rendering with a pattern
//! directly skips LEDs whose weight is zero.
//!
//! Shading model (each term only when its effect is listed):
//! - diffuse: `albedo/π · max(n·l, 0)`; with `subsurface` and a material `wrap = w > 0`,
//!   `albedo/π · max(n·l + w, 0)/(1 + w)²` (energy-conserving wrap lighting: light reaches past the
//!   terminator as in skin, and the total reflected power under uniform light is unchanged);
//! - `specular`: GGX microfacet (Smith G, Schlick F, `alpha = roughness²`). Each LED is an area
//!   light filling its cell (a diffused LED), not a point: LED `j`'s specular term is the BRDF ×
//!   cosine **averaged over its Voronoi cell**, `(1/Ω_j) ∫_cell f cos dω`. Per pixel the lobe is
//!   sampled ([`LOBE_SIDE`]² stratified half vectors from GGX's distribution of visible normals,
//!   Heitz 2018, rotated per pixel by a
//!   seeded hash, so the result is deterministic) and each sample's light direction is credited to
//!   the cell it falls in. A near mirror therefore reflects the stage as a mosaic of its cells, and
//!   the cells partition the sphere, so a uniform white EM gives the exact directional albedo
//!   (`tests/sim/white_furnace.rs`; the earlier widening `α² + Ω_j/π` in both D and G lost
//!   2–6% and more at grazing angles). Visibility is still tested toward the LED's centre; the
//!   diffuse term is evaluated at the LED's centre (within 0.25% of the albedo on ls253, tested
//!   there too);
//! - `shadows`: a shadow ray toward every LED with a non-zero contribution. A convex shape never
//!   shadows itself, so it is skipped in its own shadow tests, and a scene of one convex shape casts
//!   no shadow rays at all;
//! - `interreflection`: one diffuse bounce, `samples` cosine-weighted rays per pixel on a fixed
//!   stratified pattern (rotated per pixel by a seeded hash, so the result is deterministic); the
//!   bounced surface is lit diffusely by the LEDs (with shadows if listed).
//!
//! Pixels that see no object are black (the stage's dark background).

use crate::geometry::{Hit, Ray, World};
use crate::image::Image;
use crate::rng::{hash, Rng};
use crate::scene::Scene;
use crate::stage::Stage;
use glam::DVec3;
use rayon::prelude::*;
use relume_core::envmap::luminance;
use std::f64::consts::PI;
use std::sync::atomic::{AtomicU64, Ordering};

/// Offset of secondary-ray origins along the normal (scene units; the built-in scenes are ~1 unit).
pub const RAY_OFFSET: f64 = 1e-5;

/// Which shading terms run, derived from the scene's effects and shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(clippy::struct_excessive_bools)]
pub struct RenderFlags {
    /// Cast shadow rays.
    pub shadow_rays: bool,
    /// Evaluate specular layers.
    pub specular: bool,
    /// One diffuse bounce.
    pub interreflection: bool,
    /// Wrap lighting.
    pub subsurface: bool,
    /// Primary rays per pixel (1 without the `antialias` effect).
    pub pixel_samples: usize,
}

impl RenderFlags {
    /// The flags for a scene: listed effects, minus those that cannot change its image.
    #[must_use]
    pub fn for_scene(scene: &Scene) -> Self {
        let e = scene.effects;
        let single = scene.is_single_convex();
        Self {
            shadow_rays: e.shadows && !single,
            specular: e.specular
                && scene
                    .materials
                    .iter()
                    .any(super::scene::Material::has_specular),
            interreflection: e.interreflection && !single && scene.interreflection.samples > 0,
            subsurface: e.subsurface && scene.materials.iter().any(|m| m.wrap > 0.0),
            pixel_samples: if e.antialias {
                scene.antialias.samples.max(1)
            } else {
                1
            },
        }
    }
}

/// The OLAT stack: for every pixel, its value under each LED delivering unit power. Stored
/// pixel-major (`data[pixel * leds + j]`) so pattern-weighted sums read contiguous memory.
#[derive(Clone, Debug, PartialEq)]
pub struct OlatStack {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Number of LEDs.
    pub leds: usize,
    /// Pixel-major transport vectors.
    pub data: Vec<[f32; 3]>,
}

impl OlatStack {
    /// The OLAT image of LED `j`.
    #[must_use]
    pub fn image(&self, j: usize) -> Image {
        let data = self.data.chunks(self.leds).map(|px| px[j]).collect();
        Image {
            width: self.width,
            height: self.height,
            data,
        }
    }

    /// `Σ_j w_j · OLAT_j` (per channel): the photograph under LED powers `w` (linearity of light
    /// transport).
    ///
    /// # Panics
    /// If `w.len()` differs from the number of LEDs.
    #[must_use]
    pub fn weighted(&self, w: &[[f32; 3]]) -> Image {
        assert_eq!(w.len(), self.leds, "one weight per LED");
        let data = self
            .data
            .par_chunks(self.leds)
            .map(|px| weighted_sum(px, w))
            .collect();
        Image {
            width: self.width,
            height: self.height,
            data,
        }
    }
}

#[inline]
fn weighted_sum(px: &[[f32; 3]], w: &[[f32; 3]]) -> [f32; 3] {
    let mut acc = [0.0f32; 3];
    for (v, wj) in px.iter().zip(w) {
        for k in 0..3 {
            acc[k] += wj[k] * v[k];
        }
    }
    acc
}

/// Rays cast by a renderer (cumulative): the work an effect costs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RayCounts {
    /// Camera rays.
    pub primary: u64,
    /// Shadow rays toward LEDs (from primary and bounce hits).
    pub shadow: u64,
    /// Bounce rays (interreflection).
    pub bounce: u64,
}

#[derive(Default)]
struct AtomicCounts {
    primary: AtomicU64,
    shadow: AtomicU64,
    bounce: AtomicU64,
}

impl AtomicCounts {
    fn add(&self, c: &RayCounts) {
        self.primary.fetch_add(c.primary, Ordering::Relaxed);
        self.shadow.fetch_add(c.shadow, Ordering::Relaxed);
        self.bounce.fetch_add(c.bounce, Ordering::Relaxed);
    }
}

/// A renderer for one scene on one stage at one time.
pub struct Renderer<'a> {
    counts: AtomicCounts,
    scene: &'a Scene,
    stage: &'a Stage,
    world: World,
    flags: RenderFlags,
    eye: DVec3,
    fwd: DVec3,
    right: DVec3,
    up: DVec3,
    tan_half: f64,
    aspect: f64,
    cells: Option<std::sync::Arc<CellLookup>>,
    bounce: Vec<(f64, f64)>,
    /// Primary-ray positions inside a pixel (effect `antialias`; one centred ray without it).
    subpixels: Vec<(f64, f64)>,
}

/// Stratified samples (per side) of each pixel's specular lobe: `LOBE_SIDE²` directions.
pub const LOBE_SIDE: usize = 8;
/// Width of the lat-long grid on which a lobe sample finds its LED's cell.
const CELL_LOOKUP_W: usize = 512;

/// The stage's Voronoi cells on a lat-long grid: which LED's cell each direction falls in (none
/// below the stage's lowest LED row), found in one look-up.
#[derive(Clone, Debug)]
pub struct CellLookup {
    width: usize,
    height: usize,
    /// Per grid pixel: the LED index, or `u32::MAX` outside the stage.
    led: Vec<u32>,
    /// Per LED: `1 / Ω_j`.
    inv_omega: Vec<f64>,
}

impl CellLookup {
    /// The cells of `stage` on a `CELL_LOOKUP_W × CELL_LOOKUP_W/2` grid.
    #[must_use]
    pub fn new(stage: &Stage) -> Self {
        let (w, h) = (CELL_LOOKUP_W, CELL_LOOKUP_W / 2);
        let led = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let d = relume_core::envmap::pixel_dir(w, h, i / w, i % w);
                if d.y < stage.y_min {
                    u32::MAX
                } else {
                    relume_core::stage::layout::nearest(&stage.dirs, d) as u32
                }
            })
            .collect();
        Self {
            width: w,
            height: h,
            led,
            inv_omega: stage
                .solid_angles
                .iter()
                .map(|o| if *o > 0.0 { 1.0 / o } else { 0.0 })
                .collect(),
        }
    }

    /// The cells of `stage`, built once per process and shared: a capture makes one renderer per
    /// frame, and building the grid (131 072 nearest-LED searches) cost more than rendering a
    /// 32×32 frame. Keyed by the stage's exact LED directions, solid angles and lowest row
    /// (compared in full, so two stages never share cells).
    #[must_use]
    pub fn shared(stage: &Stage) -> std::sync::Arc<Self> {
        type Key = (Vec<DVec3>, Vec<f64>, f64);
        type Cache = std::sync::Mutex<Vec<(Key, std::sync::Arc<CellLookup>)>>;
        static CACHE: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
        let cache = CACHE.get_or_init(Default::default);
        let mut c = cache.lock().unwrap_or_else(|e| e.into_inner());
        let hit = |k: &Key| {
            k.0 == stage.dirs && k.1 == stage.solid_angles && k.2.to_bits() == stage.y_min.to_bits()
        };
        if let Some((_, l)) = c.iter().find(|(k, _)| hit(k)) {
            return l.clone();
        }
        let l = std::sync::Arc::new(Self::new(stage));
        // A handful of stages per process at most; keep the newest few.
        if c.len() >= 8 {
            c.remove(0);
        }
        c.push((
            (stage.dirs.clone(), stage.solid_angles.clone(), stage.y_min),
            l.clone(),
        ));
        l
    }

    /// The LED whose cell holds direction `d`, if the stage covers it.
    #[inline]
    #[must_use]
    pub fn cell(&self, d: DVec3) -> Option<usize> {
        let (theta, phi) = relume_core::envmap::dir_to_angles(d);
        let r = ((theta / PI * self.height as f64) as usize).min(self.height - 1);
        let c = ((phi / (2.0 * PI) * self.width as f64) as usize).min(self.width - 1);
        let j = self.led[r * self.width + c];
        (j != u32::MAX).then_some(j as usize)
    }

    /// The specular term of every LED at a surface point, as `(LED, value)` pairs sorted by LED:
    /// the GGX BRDF × cosine averaged over each LED's cell (`(1/Ω_j) ∫_cell f cos dω`), by
    /// `LOBE_SIDE²` stratified samples of the lobe (half vectors drawn from the distribution of
    /// visible normals, so each sample weighs `G1(l) F`; each light direction is credited to the
    /// cell it falls in), rotated by `(du, dv)`.
    fn specular(
        &self,
        (n, v, ndv): (DVec3, DVec3, f64),
        a2: f64,
        f0: [f64; 3],
        (du, dv): (f64, f64),
        out: &mut Vec<(usize, [f64; 3])>,
    ) {
        out.clear();
        let (t, b) = basis(n);
        let alpha = a2.sqrt();
        let g1 = |x: f64| 2.0 * x / (x + (a2 + (1.0 - a2) * x * x).sqrt());
        // Heitz 2018, sampling the visible normals: in the local frame (z = n), the view stretched
        // by α, an orthonormal frame about it, a disc sample warped toward the visible half.
        let ve = DVec3::new(v.dot(t), v.dot(b), ndv);
        let vh = DVec3::new(alpha * ve.x, alpha * ve.y, ve.z).normalize();
        let lensq = vh.x * vh.x + vh.y * vh.y;
        let t1 = if lensq > 0.0 {
            DVec3::new(-vh.y, vh.x, 0.0) / lensq.sqrt()
        } else {
            DVec3::X
        };
        let t2 = vh.cross(t1);
        let inv_m = 1.0 / (LOBE_SIDE * LOBE_SIDE) as f64;
        for i in 0..LOBE_SIDE * LOBE_SIDE {
            let u1 = (((i % LOBE_SIDE) as f64 + 0.5) / LOBE_SIDE as f64 + du).fract();
            let u2 = (((i / LOBE_SIDE) as f64 + 0.5) / LOBE_SIDE as f64 + dv).fract();
            let r = u1.sqrt();
            let phi = 2.0 * PI * u2;
            let p1 = r * phi.cos();
            let sw = 0.5 * (1.0 + vh.z);
            let p2 = (1.0 - sw) * (1.0 - p1 * p1).max(0.0).sqrt() + sw * r * phi.sin();
            let nh = t1 * p1 + t2 * p2 + vh * (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
            let ne = DVec3::new(alpha * nh.x, alpha * nh.y, nh.z.max(0.0)).normalize_or_zero();
            let h = t * ne.x + b * ne.y + n * ne.z;
            let vdh = v.dot(h);
            if vdh <= 0.0 {
                continue;
            }
            let l = h * (2.0 * vdh) - v;
            let ndl = n.dot(l);
            if ndl <= 0.0 {
                continue;
            }
            let Some(j) = self.cell(l) else { continue };
            // f cos / pdf(l) = G F / G1(v) = G1(l) F (separable Smith).
            let k = g1(ndl) * inv_m * self.inv_omega[j];
            let fw = (1.0 - vdh.min(1.0)).powi(5);
            let c = [
                k * (f0[0] + (1.0 - f0[0]) * fw),
                k * (f0[1] + (1.0 - f0[1]) * fw),
                k * (f0[2] + (1.0 - f0[2]) * fw),
            ];
            out.push((j, c));
        }
        out.sort_unstable_by_key(|p| p.0);
    }
}

/// An orthonormal basis around `n`.
#[inline]
/// Stratified jittered positions in the unit square for `n` rays per pixel (a square, as the
/// scene loader checks): `sqrt(n)` strata a side, each ray jittered inside its stratum (fixed
/// seed), so every stratum has the same area and weight. One ray sits at the centre.
fn subpixel_pattern(n: usize) -> Vec<(f64, f64)> {
    if n <= 1 {
        return vec![(0.5, 0.5)];
    }
    let side = (n as f64).sqrt().round() as usize;
    debug_assert_eq!(side * side, n, "pixel samples must be a square");
    let mut rng = Rng::new(0xA11A_5ED0);
    (0..n)
        .map(|i| {
            let (a, b) = (i % side, i / side);
            (
                (a as f64 + rng.uniform()) / side as f64,
                (b as f64 + rng.uniform()) / side as f64,
            )
        })
        .collect()
}

fn basis(n: DVec3) -> (DVec3, DVec3) {
    let a = if n.x.abs() > 0.9 { DVec3::Y } else { DVec3::X };
    let t = n.cross(a).normalize();
    (t, n.cross(t))
}

impl<'a> Renderer<'a> {
    /// A renderer for `scene` at time `t` (motion applies only with the `motion` effect).
    #[must_use]
    pub fn new(scene: &'a Scene, stage: &'a Stage, t: f64) -> Self {
        Self::with_flags(scene, stage, t, RenderFlags::for_scene(scene))
    }

    /// A renderer with explicit flags (for tests and benchmarks).
    #[must_use]
    pub fn with_flags(scene: &'a Scene, stage: &'a Stage, t: f64, flags: RenderFlags) -> Self {
        let c = &scene.camera;
        let eye = DVec3::from_array(c.eye);
        let fwd = (DVec3::from_array(c.target) - eye).normalize();
        let right = fwd.cross(DVec3::from_array(c.up)).normalize();
        let up = right.cross(fwd);
        let s = scene.interreflection.samples.max(1);
        // Stratified (jittered-grid) samples of the unit square, fixed seed.
        let side = (s as f64).sqrt().ceil() as usize;
        let mut rng = Rng::new(0x5EED_B0B0);
        let bounce = (0..s)
            .map(|i| {
                let (a, b) = (i % side, (i / side) % side);
                (
                    (a as f64 + rng.uniform()) / side as f64,
                    (b as f64 + rng.uniform()) / side as f64,
                )
            })
            .collect();
        Self {
            counts: AtomicCounts::default(),
            scene,
            stage,
            world: scene.world_at(t),
            flags,
            eye,
            fwd,
            right,
            up,
            tan_half: (c.fov_deg.to_radians() * 0.5).tan(),
            aspect: c.width as f64 / c.height as f64,
            cells: flags.specular.then(|| CellLookup::shared(stage)),
            bounce,
            subpixels: subpixel_pattern(flags.pixel_samples),
        }
    }

    /// Rays cast so far by this renderer.
    #[must_use]
    pub fn ray_counts(&self) -> RayCounts {
        RayCounts {
            primary: self.counts.primary.load(Ordering::Relaxed),
            shadow: self.counts.shadow.load(Ordering::Relaxed),
            bounce: self.counts.bounce.load(Ordering::Relaxed),
        }
    }

    /// The flags in use.
    #[must_use]
    pub fn flags(&self) -> RenderFlags {
        self.flags
    }

    /// The primary ray through the centre of pixel (`x`, `y`).
    #[must_use]
    pub fn primary_ray(&self, x: usize, y: usize) -> Ray {
        self.primary_ray_at(x, y, (0.5, 0.5))
    }

    /// The primary ray through point `(u, v)` of pixel (`x`, `y`), both in `[0, 1)` from its
    /// top-left corner.
    #[must_use]
    pub fn primary_ray_at(&self, x: usize, y: usize, (u, v): (f64, f64)) -> Ray {
        let c = &self.scene.camera;
        let sx = ((x as f64 + u) / c.width as f64 * 2.0 - 1.0) * self.tan_half * self.aspect;
        let sy = (1.0 - (y as f64 + v) / c.height as f64 * 2.0) * self.tan_half;
        Ray {
            o: self.eye,
            d: (self.fwd + self.right * sx + self.up * sy).normalize(),
        }
    }

    /// Writes pixel (`x`, `y`)'s transport vector into `out` (one entry per LED; LEDs with
    /// `mask[j] == false` are left at zero). Returns false if the pixel sees no object.
    pub fn pixel_transport(
        &self,
        x: usize,
        y: usize,
        mask: Option<&[bool]>,
        out: &mut [[f32; 3]],
    ) -> bool {
        let mut c = RayCounts::default();
        let r = self.transport_counted(x, y, mask, out, &mut c);
        self.counts.add(&c);
        r
    }

    fn transport_counted(
        &self,
        x: usize,
        y: usize,
        mask: Option<&[bool]>,
        out: &mut [[f32; 3]],
        counts: &mut RayCounts,
    ) -> bool {
        out.fill([0.0; 3]);
        let pixel = (y * self.scene.camera.width + x) as u64;
        if self.subpixels.len() <= 1 {
            counts.primary += 1;
            let ray = self.primary_ray(x, y);
            let Some(hit) = self.world.intersect(&ray, f64::INFINITY) else {
                return false;
            };
            self.shade(&hit, -ray.d, mask, out, pixel, counts);
            return true;
        }
        // Effect `antialias`: the pixel's value is the mean over its area (box filter) of the
        // stratified rays'; a ray that sees nothing adds the black background. Each ray has its
        // own stream for the lobe and bounce patterns (the pixel's key, then the ray's).
        let inv = 1.0 / self.subpixels.len() as f32;
        let mut one = vec![[0.0f32; 3]; out.len()];
        let mut any = false;
        for (k, &uv) in self.subpixels.iter().enumerate() {
            counts.primary += 1;
            let ray = self.primary_ray_at(x, y, uv);
            let Some(hit) = self.world.intersect(&ray, f64::INFINITY) else {
                continue;
            };
            one.fill([0.0; 3]);
            self.shade(
                &hit,
                -ray.d,
                mask,
                &mut one,
                hash(&[pixel, k as u64]),
                counts,
            );
            for (o, v) in out.iter_mut().zip(&one) {
                for c in 0..3 {
                    o[c] += v[c] * inv;
                }
            }
            any = true;
        }
        any
    }

    fn skip_of(&self, hit: &Hit) -> Option<usize> {
        self.world.instances[hit.instance]
            .shape
            .is_convex()
            .then_some(hit.instance)
    }

    fn shade(
        &self,
        hit: &Hit,
        v: DVec3,
        mask: Option<&[bool]>,
        out: &mut [[f32; 3]],
        pixel: u64,
        counts: &mut RayCounts,
    ) {
        let inst = &self.world.instances[hit.instance];
        let mat = &self.scene.materials[inst.material];
        let alb = mat.albedo_at(hit.p_obj);
        let n = hit.n;
        let ndv = n.dot(v).max(1e-6);
        let wrap = if self.flags.subsurface { mat.wrap } else { 0.0 };
        let spec = self.flags.specular && mat.has_specular();
        let skip = self.skip_of(hit);
        let origin = hit.p + n * RAY_OFFSET;
        let a2 = mat.alpha * mat.alpha;
        let on = |j: usize| mask.is_none_or(|m| m[j]);
        let mut lobe = Vec::new();
        if let (true, Some(cells)) = (spec, &self.cells) {
            let mut rng = Rng::new(hash(&[0x51DE_C0DE, pixel]));
            let rot = (rng.uniform(), rng.uniform());
            cells.specular((n, v, ndv), a2, mat.f0, rot, &mut lobe);
        }
        let mut next = lobe.iter().peekable();
        for (j, l) in self.stage.dirs.iter().enumerate() {
            let mut s = [0.0f64; 3];
            while let Some((_, c)) = next.next_if(|p| p.0 == j) {
                for i in 0..3 {
                    s[i] += c[i];
                }
            }
            if !on(j) {
                continue;
            }
            let ndl = n.dot(*l);
            let dw = if wrap > 0.0 {
                ((ndl + wrap) / ((1.0 + wrap) * (1.0 + wrap))).max(0.0)
            } else {
                ndl.max(0.0)
            };
            let k = dw / PI;
            let c = [alb[0] * k + s[0], alb[1] * k + s[1], alb[2] * k + s[2]];
            if c == [0.0; 3] {
                continue;
            }
            if self.flags.shadow_rays && {
                counts.shadow += 1;
                self.world
                    .occluded(&Ray { o: origin, d: *l }, f64::INFINITY, skip)
            } {
                continue;
            }
            out[j] = [c[0] as f32, c[1] as f32, c[2] as f32];
        }
        if self.flags.interreflection && alb != [0.0; 3] {
            self.bounce(hit, alb, mask, out, pixel, counts);
        }
    }

    fn bounce(
        &self,
        hit: &Hit,
        alb: [f64; 3],
        mask: Option<&[bool]>,
        out: &mut [[f32; 3]],
        pixel: u64,
        counts: &mut RayCounts,
    ) {
        let n = hit.n;
        let (t, b) = basis(n);
        let origin = hit.p + n * RAY_OFFSET;
        let skip = self.skip_of(hit);
        let mut rng = Rng::new(hash(&[0xB0_0CE, pixel]));
        let (du, dv) = (rng.uniform(), rng.uniform());
        let inv_s = 1.0 / self.bounce.len() as f64;
        for &(u0, v0) in &self.bounce {
            let u = (u0 + du).fract();
            let vv = (v0 + dv).fract();
            let r = u.sqrt();
            let phi = 2.0 * PI * vv;
            let d = (t * (r * phi.cos()) + b * (r * phi.sin()) + n * (1.0 - u).max(0.0).sqrt())
                .normalize();
            let ray = Ray { o: origin, d };
            counts.bounce += 1;
            let Some(h2) = self.world.intersect(&ray, f64::INFINITY) else {
                continue;
            };
            if Some(h2.instance) == skip {
                continue;
            }
            let inst2 = &self.world.instances[h2.instance];
            let alb2 = self.scene.materials[inst2.material].albedo_at(h2.p_obj);
            if alb2 == [0.0; 3] {
                continue;
            }
            let n2 = h2.n;
            let o2 = h2.p + n2 * RAY_OFFSET;
            let skip2 = self.skip_of(&h2);
            for (j, l) in self.stage.dirs.iter().enumerate() {
                if mask.is_some_and(|m| !m[j]) {
                    continue;
                }
                let ndl = n2.dot(*l);
                if ndl <= 0.0 {
                    continue;
                }
                if self.flags.shadow_rays && {
                    counts.shadow += 1;
                    self.world
                        .occluded(&Ray { o: o2, d: *l }, f64::INFINITY, skip2)
                } {
                    continue;
                }
                let k = ndl / PI * inv_s;
                for i in 0..3 {
                    out[j][i] += (alb[i] * alb2[i] * k) as f32;
                }
            }
        }
    }

    /// Renders the OLAT stack (every LED at unit power), rows in parallel.
    #[must_use]
    pub fn render_olat(&self) -> OlatStack {
        self.render_olat_with(&crate::progress::Progress::hidden())
    }

    /// [`Renderer::render_olat`], advancing `progress` by one per image row.
    #[must_use]
    pub fn render_olat_with(&self, progress: &crate::progress::Progress) -> OlatStack {
        let (w, h) = (self.scene.camera.width, self.scene.camera.height);
        let n = self.stage.len();
        let mut data = vec![[0.0f32; 3]; w * h * n];
        data.par_chunks_mut(w * n).enumerate().for_each(|(y, row)| {
            let mut c = RayCounts::default();
            for x in 0..w {
                self.transport_counted(x, y, None, &mut row[x * n..(x + 1) * n], &mut c);
            }
            self.counts.add(&c);
            progress.inc(1);
        });
        OlatStack {
            width: w,
            height: h,
            leds: n,
            data,
        }
    }

    /// Renders the image under LED powers `w` directly (LEDs of zero weight are not evaluated).
    ///
    /// # Panics
    /// If `w.len()` differs from the number of LEDs.
    #[must_use]
    pub fn render_weighted(&self, w: &[[f32; 3]]) -> Image {
        let n = self.stage.len();
        assert_eq!(w.len(), n, "one weight per LED");
        let mask: Vec<bool> = w.iter().map(|x| *x != [0.0; 3]).collect();
        let (width, height) = (self.scene.camera.width, self.scene.camera.height);
        let mut data = vec![[0.0f32; 3]; width * height];
        data.par_chunks_mut(width).enumerate().for_each_init(
            || vec![[0.0f32; 3]; n],
            |buf, (y, row)| {
                let mut c = RayCounts::default();
                for (x, px) in row.iter_mut().enumerate() {
                    if self.transport_counted(x, y, Some(&mask), buf, &mut c) {
                        *px = weighted_sum(buf, w);
                    }
                }
                self.counts.add(&c);
            },
        );
        Image {
            width,
            height,
            data,
        }
    }
}

/// The camera's response on a photograph (only the listed effects): exposure scale `2^ev`, then
/// seeded shot + read noise (`frame_key` selects the noise stream), then saturation clipping.
#[must_use]
pub fn photograph(scene: &Scene, img: &Image, frame_key: u64) -> Image {
    let e = scene.effects;
    if !e.exposure && !e.noise {
        return img.clone();
    }
    let scale = if e.exposure {
        2f64.powf(scene.exposure.ev) as f32
    } else {
        1.0
    };
    let sat = if e.exposure {
        scene.exposure.saturation.map(|s| s as f32)
    } else {
        None
    };
    let np = &scene.noise;
    let width = img.width;
    let mut data = img.data.clone();
    data.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
        for (x, p) in row.iter_mut().enumerate() {
            let mut rng = e
                .noise
                .then(|| Rng::new(hash(&[np.seed, frame_key, (y * width + x) as u64])));
            for v in p.iter_mut() {
                let mut s = *v * scale;
                if let Some(r) = rng.as_mut() {
                    let el = f64::from(s) * np.gain;
                    let noisy = el + el.max(0.0).sqrt() * r.normal() + np.read_sigma * r.normal();
                    s = (noisy / np.gain) as f32;
                }
                if let Some(m) = sat {
                    s = s.min(m);
                }
                *v = s;
            }
        }
    });
    Image {
        width: img.width,
        height: img.height,
        data,
    }
}

/// Mean luminance of the OLAT stack per LED (a cheap summary for the JSON index).
#[must_use]
pub fn olat_mean_luminance(stack: &OlatStack) -> Vec<f64> {
    let mut acc = vec![0.0f64; stack.leds];
    for px in stack.data.chunks(stack.leds) {
        for (a, v) in acc.iter_mut().zip(px) {
            *a += f64::from(luminance(*v));
        }
    }
    let np = (stack.width * stack.height).max(1) as f64;
    acc.iter_mut().for_each(|a| *a /= np);
    acc
}

/// Photographs of a static scene under every condition of `set`: the OLAT stack rendered once, each
/// photograph its pattern-weighted sum, then the camera response (noise stream = condition index).
#[must_use]
pub fn photographs(
    scene: &crate::scene::Scene,
    stage: &relume_core::stage::Stage,
    set: &relume_core::stage::ConditionSet,
    olat: &OlatStack,
) -> Vec<relume_core::image::Image> {
    set.conditions
        .iter()
        .enumerate()
        .map(|(i, c)| photograph(scene, &olat.weighted(&c.led_powers(stage)), i as u64))
        .collect()
}

/// The ground truth under an EM: `Σ_j E_j OLAT_j` with `E_j` the EM integrated over LED `j`'s cell.
#[must_use]
pub fn ground_truth(
    stage: &relume_core::stage::Stage,
    olat: &OlatStack,
    env: &relume_core::envmap::EnvMap,
) -> relume_core::image::Image {
    let e = stage.integrate_env(env);
    let w: Vec<[f32; 3]> = e
        .iter()
        .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
        .collect();
    olat.weighted(&w)
}

/// A camera sensor at stated figures: shot noise on the collected electrons, Gaussian
/// read noise, saturation at the full well, and an ADC of `bits` over the full well. The exposure is
/// fixed for every photograph of a capture: the all-on frame's brightest pixel reaches
/// `all_on_fill` of the full well. Deterministic (`seed`, the photograph's key, the pixel).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SensorNoise {
    /// ADC bits (12: a high-speed sensor).
    pub bits: u32,
    /// Full-well capacity, electrons.
    pub full_well: f64,
    /// Read noise, electrons (standard deviation).
    pub read_e: f64,
    /// Fraction of the full well the all-on frame's brightest pixel reaches.
    pub all_on_fill: f64,
    /// Seed of the noise streams.
    pub seed: u64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        Self {
            bits: 12,
            full_well: 10_000.0,
            read_e: 10.0,
            all_on_fill: 0.8,
            seed: 17,
        }
    }
}

impl SensorNoise {
    /// Electrons per unit of image value, so that `all_on`'s brightest channel reaches the fill.
    #[must_use]
    pub fn gain(&self, all_on: &Image) -> f64 {
        let peak = all_on.data.iter().flatten().fold(0.0f32, |a, &b| a.max(b));
        if peak > 0.0 {
            self.all_on_fill * self.full_well / f64::from(peak)
        } else {
            1.0
        }
    }

    /// The photograph as this sensor records it at `gain` electrons per unit (noise stream `key`).
    /// Values are black-level corrected (read noise can make them negative), clipped at the full
    /// well and quantised to the ADC step.
    #[must_use]
    pub fn apply(&self, img: &Image, gain: f64, key: u64) -> Image {
        let step = self.full_well / f64::from(1u32 << self.bits.min(31));
        let width = img.width.max(1);
        let mut data = img.data.clone();
        data.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
            for (x, p) in row.iter_mut().enumerate() {
                let mut rng = Rng::new(hash(&[self.seed, key, (y * width + x) as u64]));
                for v in p.iter_mut() {
                    let el = (f64::from(*v) * gain).max(0.0);
                    let noisy = el + el.sqrt() * rng.normal() + self.read_e * rng.normal();
                    let q = (noisy.min(self.full_well) / step).round() * step;
                    *v = (q / gain) as f32;
                }
            }
        });
        Image {
            width: img.width,
            height: img.height,
            data,
        }
    }
}
