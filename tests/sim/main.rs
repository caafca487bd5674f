//! The light-stage simulator (`relume::sim`): its physics, effects, configuration files,
//! recorded captures, and the fits it evaluates against its ground truth.

/// The `antialias` effect: area-sampled pixels converge to the pixel integral at an outline.
mod antialias_effect;
/// Stage layouts and cells, condition budgets, scene files and the OBJ reader.
mod config_files;
/// An effect that cannot change the image is skipped bit-identically; a listed one acts.
mod effects;
/// `relume eval` and `relume simulate`: every fit against its basis's ceiling on 20 pairs.
mod eval_against_ground_truth;
/// Linearity of light transport, irradiance closed forms, SH relighting of sphere and mirror.
mod light_transport;
/// Captures recorded through the pipeline's writer replay into the same frames.
mod recorded_captures;
/// The LEDs conserve energy: a white EM gives each surface point its directional albedo.
mod white_furnace;
/// Width edits on the simulated head land closer to the photograph under the target width.
mod width_edits_on_the_head;
