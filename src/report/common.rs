//! What the report's sections share: [`RelitBasis`] (a basis photographed on the simulated stage,
//! fitted and relit), the EMs at the working resolution, mean errors over the EMs of a fitter or of
//! `relume eval`, plot builders, and the synthetic photographs of the kernel timings.
//! See the module docs of [`crate::report`] for the conventions (medians, knees, error spaces).

use super::svg::{Plot, Series};
use super::{mean, time_ms, Ctx};
use crate::envmap::EnvMap;
use crate::factor::{Basis, BasisConfig, Factorization, Space};
use crate::fit::{fit, NmSettings, Solver};
use crate::lights::LocalLight;
use crate::method::{Fitter, DEFAULT_W_MAX};
use crate::process::CaptureBasis;
use crate::relight::{relight, BasisPhotos, PhotoData, RelightPlan};
use crate::sim::conditions::SetSpec;
use crate::sim::eval::{evaluate, EvalSettings};
use crate::sim::image::{relative_rmse, Image};
use crate::sim::render::photographs;

/// One plot series' points.
pub(crate) type Points = Vec<(f64, f64)>;

/// Working width of the fits (height is half), the method's default.
pub(crate) const WORK: usize = crate::method::DEFAULT_WORK_WIDTH;

/// A basis shown on the simulated stage: its photographs of the report's scene, the relighting
/// plan, and the fitting basis at the working resolution. Built from the same pieces as
/// `relume eval` and `relume process` ([`SetSpec`], [`CaptureBasis`], [`photographs`]), for light
/// layouts `relume eval` does not take (shifted lights) and for re-using photographs across fits.
pub struct RelitBasis {
    pub sh_order: Option<usize>,
    pub plan: RelightPlan,
    pub photos: BasisPhotos,
    pub basis: Basis,
}

impl RelitBasis {
    /// Photographs the scene under the basis `(sh_order, lights)`.
    ///
    /// # Errors
    /// A basis the relighting plan cannot express.
    pub fn new(
        ctx: &Ctx,
        sh_order: Option<usize>,
        lights: Vec<LocalLight>,
        work: usize,
    ) -> anyhow::Result<Self> {
        let set = SetSpec {
            name: "report".into(),
            sh_order,
            lights: lights.clone(),
            uniform: false,
            olat: false,
        }
        .build(&ctx.stage);
        let cb = CaptureBasis::new(&ctx.stage, set)?;
        let imgs = photographs(&ctx.scene, &ctx.stage, &cb.set, &ctx.olat);
        let photos = BasisPhotos {
            width: ctx.olat.width,
            height: ctx.olat.height,
            photos: imgs
                .iter()
                .map(|i| PhotoData::F32(i.data.iter().flatten().copied().collect()))
                .collect(),
        };
        let basis = Basis::new(BasisConfig { sh_order, lights }, work, (work / 2).max(1));
        Ok(Self {
            sh_order,
            plan: cb.plan,
            photos,
            basis,
        })
    }

    /// Exact fit of `em` in `space` with this basis (or `basis`, another resolution of it).
    #[must_use]
    pub fn fit_with(basis: &Basis, em: &EnvMap, space: Space) -> (Factorization, Vec<f64>) {
        let f = basis.factorize(em);
        let x = fit(
            &basis.problem(&f, space),
            Solver::Exact,
            DEFAULT_W_MAX,
            NmSettings::default(),
        )
        .x;
        (f, x)
    }

    /// Per-photograph coefficients of a fit.
    #[must_use]
    pub fn coefs(&self, f: &Factorization, x: &[f64]) -> Vec<[f32; 3]> {
        self.plan
            .coefficients(&f.sh, &f.energies, x, self.sh_order.is_some())
    }

    /// The relit image for coefficients `c`, with photographs `photos` (default: this basis's f32).
    ///
    /// # Errors
    /// Kernel size mismatches.
    pub fn image_with(&self, photos: &BasisPhotos, c: &[[f32; 3]]) -> anyhow::Result<Image> {
        let mut out = vec![0.0f32; photos.width * photos.height * 3];
        relight(photos, c, &mut out)?;
        Ok(to_image(photos.width, photos.height, &out))
    }

    /// Fits `em` in the glossy space and relights.
    ///
    /// # Errors
    /// Kernel size mismatches.
    pub fn relit(&self, em: &EnvMap) -> anyhow::Result<Image> {
        let (f, x) = Self::fit_with(&self.basis, em, Space::Glossy);
        self.image_with(&self.photos, &self.coefs(&f, &x))
    }
}

pub(crate) fn to_image(width: usize, height: usize, v: &[f32]) -> Image {
    Image {
        width,
        height,
        data: v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
    }
}

/// The EMs at the working resolution (what a fit sees; downsampling the source map is excluded
/// from the fit times).
pub(crate) fn work_ems(ctx: &Ctx) -> Vec<EnvMap> {
    ctx.ems
        .iter()
        .map(|(_, m)| m.downsample(WORK, WORK / 2))
        .collect()
}

pub(crate) fn series(name: &str, points: Vec<(f64, f64)>) -> Series {
    Series {
        name: name.into(),
        points,
    }
}

pub(crate) fn plot(
    title: &str,
    x: &str,
    y: &str,
    log_x: bool,
    log_y: bool,
    series: Vec<Series>,
) -> Plot {
    Plot {
        title: title.into(),
        x_label: x.into(),
        y_label: y.into(),
        log_x,
        log_y,
        caption: String::new(),
        series,
    }
}

/// Relative error in the four spaces (em, diffuse, glossy, relit) against one knob, log error axis.
pub(crate) fn spaces_plot(title: &str, x: &str, pts: [Vec<(f64, f64)>; 4]) -> Plot {
    let series = ["em", "diffuse", "glossy", "relit"]
        .into_iter()
        .zip(pts)
        .map(|(n, p)| series(n, p))
        .collect();
    plot(title, x, "relative error", false, true, series)
}

/// Mean errors over the EMs of a fitter, and the median fit time (factorise + fit, working res).
pub(crate) fn fitter_stats(
    ctx: &Ctx,
    fitter: &Fitter,
    works: &[EnvMap],
) -> ([f64; 3], [f64; 3], [f64; 3], f64) {
    let reps: Vec<_> = works.iter().map(|m| fitter.report(m)).collect();
    let pick = |g: &dyn Fn(&crate::method::FitReport) -> crate::method::Errors| -> [f64; 3] {
        let e: Vec<_> = reps.iter().map(g).collect();
        [
            mean(&e.iter().map(|e| e.em).collect::<Vec<_>>()),
            mean(&e.iter().map(|e| e.diffuse).collect::<Vec<_>>()),
            mean(&e.iter().map(|e| e.glossy).collect::<Vec<_>>()),
        ]
    };
    let fitted = pick(&|r| r.rms.fitted);
    let sh = pick(&|r| r.rms.sh_only);
    let lo = pick(&|r| r.rms.local_only);
    let t = mean(
        &works
            .iter()
            .map(|m| time_ms(ctx.reps, || fitter.fit_only(m)))
            .collect::<Vec<_>>(),
    );
    (fitted, sh, lo, t)
}

/// Mean relit errors of `relume eval` over the EMs: (sh_only, local_only, fitted).
pub(crate) fn eval_stats(ctx: &Ctx, s: &EvalSettings) -> anyhow::Result<[f64; 3]> {
    let mut v = [vec![], vec![], vec![]];
    for (_, em) in &ctx.ems {
        let (r, _) = evaluate(&ctx.scene, &ctx.stage, &ctx.olat, em, s)?;
        v[0].push(r.relit.sh_only.rmse);
        v[1].push(r.relit.local_only.rmse);
        v[2].push(r.relit.fitted.rmse);
    }
    Ok([mean(&v[0]), mean(&v[1]), mean(&v[2])])
}

/// Mean relative RMSE of images `a` against `b`, pair by pair.
pub(crate) fn mean_rmse(a: &[Image], b: &[Image]) -> f64 {
    mean(
        &a.iter()
            .zip(b)
            .map(|(a, b)| relative_rmse(a, b))
            .collect::<Vec<_>>(),
    )
}

/// Synthetic basis photographs for kernel timings (the benchmarks use the same).
pub(crate) fn synthetic(w: usize, h: usize, n: usize) -> (BasisPhotos, Vec<[f32; 3]>) {
    crate::relight::synthetic_basis(w, h, n)
}

pub(crate) fn kernel_size(ctx: &Ctx) -> (usize, usize, usize) {
    if ctx.quick {
        (320, 240, 20)
    } else {
        (1920, 1080, 20)
    }
}
