//! Reading and writing environment maps: OpenEXR (any codec the `exr` crate decodes, half or float,
//! any channel order, RGB / RGBA / Y) and Radiance `.hdr`, with typed errors that separate
//! unsupported input, invalid input and I/O failures.
