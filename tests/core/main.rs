//! relume-core's numerics and EM files, through the root crate's re-exports (`relume::sh`,
//! `relume::fit`, `relume::envmap`, ...): what each module proves is in its name and its first
//! lines. `tests/HARD_CASES.md` maps the hard cases to their tests.

/// Rotating EMs, slerp, accumulated rotations, and the temporally regularised fits.
mod ems_over_time;
/// EM files: every probe in `tests/data/envmaps/` loads, codecs agree, bad files fail by kind.
mod envmap_files;
/// Local-light energies, the exact and Nelder–Mead fits, and the relight kernel.
mod fit_and_relight;
/// The fallible exact solver, the joint fit's algebra, sensor statistics, labelled panels.
mod joint_fit;
/// Lighting edits: identities, linearity, width edits against ground truth, specs and files.
mod lighting_edits;
/// Degenerate EMs, extreme rotations, precision and properties: finite, bounded, documented.
mod numerical_hard_cases;
/// The paper's central claim measured on the real maps in three error spaces.
mod paper_claim_on_real_maps;
/// Spherical harmonics: orthonormality, projection, closed forms and exact rotation.
mod spherical_harmonics;
