//! Allocation counts of steady streaming. This binary is alone because its counting
//! `#[global_allocator]` sees every thread of the process: a test of another module running
//! beside it would be counted as the run's allocations.

/// Steady streaming allocates no frames, and nothing per pixel per step.
mod steady_streaming;
