//! relume-color: the pixel encoding that relume's numerics and its streaming runtime share, free
//! of both (no images, frames or sinks here: slices of samples in, slices of codes out).
//!
//! - [`display`]: linear → 8-bit display, exposure, a named [`ToneMap`], sRGB ([`Encode8`]).
//! - [`ycbcr`]: full-range BT.709 Y'CbCr of 8-bit sRGB, the 4:2:0 matrix of a row pair, and the
//!   4:2:0 encode of one band from the luma-detail form ([`encode_420_band`]).
//! - [`detail`]: the 4:2:0 detail form of a planar f16 frame (luma plus 2×2 block means,
//!   [`detail_form_into`]).
//!
//! The sRGB code table behind [`Encode8`] is the private `srgb8` module. The AVX2 (and F16C)
//! paths are chosen at run time and give the portable paths' bytes; the tests check that.

pub mod camera;
pub mod demosaic;
pub mod detail;
pub mod display;
mod srgb8;
pub mod ycbcr;

pub use detail::{convert_detail_form, detail_form_into, LUMA};
pub use display::{srgb_encode, Display8, Encode8, ToneMap, UnknownToneMap};
pub use ycbcr::encode_420_band;
