//! relume-core: the numerics of image-based relighting with low-order spherical harmonics plus a
//! few Gaussian local lights (Tunwattanapong, Ghosh, Debevec), carried to time-multiplexed
//! performances.
//!
//! - [`envmap`]: the lat-long environment map, its direction convention and I/O (EXR, HDR).
//! - [`sh`]: real spherical harmonics (evaluation, projection, rotation, stage patterns).
//! - [`lights`]: Gaussian and point local lights and their layouts.
//! - [`stage`]: the capture as the hardware defines it: LED layouts and condition sets.
//! - [`factor`], [`fit`], [`fit_joint`]: an EM split into SH + local lights, and the weights that
//!   combine the basis photographs.
//! - [`relight`]: the weighted-sum kernels (f32, f16, u16, the 4:2:0 detail form).
//! - [`flow`]: optical flow and the motion-compensated relight.
//! - [`rotation`]: the EM's orientation over time (keys, slerp, spin) and EM sequences.
//! - [`temporal`]: weight fits regularised in time.
//! - [`edits`]: lighting edits after the fact.
//! - [`method`]: the method end to end, with its baselines.
//! - [`image`]: linear RGB images with EXR / PNG writers and error metrics.
//!
//! The crate knows nothing of the simulator, the streaming runtime's sinks, the run file or the
//! command line (Cargo's crate graph enforces it; `tests/cli/crate_layering.rs` checks the graph).
//!
//! # Example
//!
//! Project an EM onto order-2 SH and read back the uniform term:
//!
//! ```
//! use relume_core::envmap::EnvMap;
//! use relume_core::sh;
//!
//! // A uniform white sky: radiance 1 in every direction.
//! let em = EnvMap::from_fn(64, 32, |_dir| [1.0, 1.0, 1.0]);
//! let coeffs = sh::project(&em, 2);
//! // Y_00 = 1 / (2 sqrt(pi)), so the uniform map's first coefficient is 2 sqrt(pi).
//! // The midpoint rule over 32 rows is within (pi/32)^2 / 24 = 4e-4 of the integral.
//! let want = 2.0 * std::f64::consts::PI.sqrt();
//! assert!((coeffs[0][0] - want).abs() < 1e-3 * want);
//! ```

// Every unsafe operation inside an `unsafe fn` (the SIMD backends of `relight` and `flow`)
// stands in its own `unsafe` block, with a `// SAFETY:` comment saying why it is sound.
#![deny(unsafe_op_in_unsafe_fn)]

pub mod edits;
pub mod envmap;
pub mod factor;
pub mod fit;
pub mod fit_joint;
pub mod flow;
pub mod image;
pub mod lights;
pub mod method;
pub mod relight;
pub mod rotation;
pub mod sh;
pub mod stage;
pub mod temporal;
