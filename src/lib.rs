//! relume: image-based relighting of light-stage captures with low-order spherical harmonics plus a few
//! Gaussian local lights (Tunwattanapong, Ghosh, Debevec), carried to time-multiplexed performances.
//!
//! The crate holds the relighting core (EMs, SH, local lights, factorisation, fitting, relighting
//! kernels), the light-stage simulator and the `relume` command-line program. The streaming runtime
//! lives in the `relume-pipeline` crate.

pub mod control;
pub mod edits;
pub mod envmap;
pub mod factor;
pub mod fit;
pub mod fit_joint;
pub mod flow;
pub mod image;
pub mod lights;
pub mod method;
pub mod motion;
pub mod photos;
pub mod process;
pub mod progress;
pub mod relight;
pub mod report;
pub mod sh;
pub mod sim;
pub mod stage;
pub mod temporal;
