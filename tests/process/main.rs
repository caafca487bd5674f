//! `relume process`: the run file read into typed settings, the plan built and run on recorded
//! captures, and what it writes, through the library entry point and the real binary.

/// Broken files, bad run files, vanishing and full sinks, signals: clear errors, books balance.
mod bad_input_and_faults;
/// A recording run chunk by chunk gives the frames and accounting of one run.
mod chunked_runs;
/// The Y4M 4:2:0 sink relit from the frames' detail form matches the RGB path.
mod detail_form_y4m420;
/// Captures replayed to Y4M and EXR, read back by independent decoders; edits; the binary.
mod end_to_end;
/// Stable replay of the fuzz targets (EXR, HDR, manifest, run file): never a panic.
mod fuzz_replay;
/// A GenICam camera over real GigE Vision (Aravis's fake camera) relights as the same frames
/// offline; packet loss is counted and the lock re-acquires.
#[cfg(feature = "genicam")]
mod genicam_live;
/// `[fit] method = "joint"` relights closer to the truth than the paper's fit.
mod joint_fit_runs;
/// Time spans from a manifest are data, not trusted: no unbounded keys, grids or panics.
mod manifest_spans;
/// Motion compensation halves a head turn's ghosting and leaves a static subject unchanged.
mod motion_compensation;
/// `[source] repeat` continues indices and timestamps across passes.
mod repeated_replay;
/// Every wrong choice or out-of-range value names the file, key, value and what is allowed.
mod run_file_errors;
/// Studio captures FFmpeg re-encoded (sequences, videos, raw Bayer) relight as the recording.
mod studio_captures;
