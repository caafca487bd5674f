//! relume: the application around [`relume_core`] (the numerics), [`relume_sim`] (the simulator)
//! and [`relume_pipeline`] (the streaming runtime): the typed run file and its plan
//! ([`process`]), chunked runs, the live control server ([`control`]), the report ([`report`]),
//! basis photographs on disk ([`photos`]) and the command line ([`cli`]).
//!
//! The core's modules are re-exported under their own names (`relume::sh`, `relume::envmap`, …)
//! and the simulator as `relume::sim`, so the application and its tests have one path for each.

pub use relume_core::{
    edits, envmap, factor, fit, fit_joint, flow, image, lights, method, relight, rotation, sh,
    stage, temporal,
};
pub use relume_sim as sim;
pub use relume_sim::progress;

pub mod cli;
pub mod control;
pub mod photos;
pub mod process;
pub mod report;
