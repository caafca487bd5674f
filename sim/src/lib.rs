//! The light-stage simulator: stage layouts, lighting-condition sets, scenes, and a renderer
//! that photographs a synthetic subject on a simulated light stage.
//!
//! Units and conventions:
//! - LEDs are distant lights (see [`stage`]). A condition is a *pattern*: LED `j` shows radiance
//!   `p_j` (in `[0, 1]`) over its cell, so it delivers power `p_j * Ω_j` (Ω_j = the cell's solid angle).
//! - The **OLAT stack** holds, per LED, the image under LED `j` delivering unit power (unit
//!   radiance × solid angle, i.e. a directional light of unit irradiance at normal incidence). Then by
//!   linearity of light transport the photograph under a pattern is `Σ_j p_j Ω_j OLAT_j`, and the ground
//!   truth under an EM is `Σ_j E_j OLAT_j` with `E_j = ∫_cell L dω` ([`stage::Stage::integrate_env`]).
//! - A white Lambertian surface under uniform radiance `L` has radiance `L` (tested).
//! - Only the effects a scene lists are simulated ([`scene::Effects`]); a static scene is rendered once
//!   (the OLAT field) and every photograph is formed from it.

pub mod analytic;
pub mod capture;
pub mod eval;
pub mod geometry;
pub mod label;
pub mod obj;
pub mod progress;
pub mod render;
pub mod rng;
pub mod scene;

// The capture description (stage layouts, condition sets) and the RGB image type are the core's
// (`relume_core::stage`, `relume_core::image`): they describe real hardware and files, not a simulation. The
// simulator keeps its old paths for them.
pub use relume_core::image;
pub use relume_core::stage::conditions;
pub use relume_core::stage::layout as stage;
pub use relume_core::stage::ConfigError as SimError;
