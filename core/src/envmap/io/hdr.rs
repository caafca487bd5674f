//! Radiance RGBE `.hdr`: header parsing and checks (signature, pixel format, orientation, size),
//! decoding by the `image` crate, and the corrections that make the result the original radiance
//! (RGBE bin centres, `EXPOSURE` and `COLORCORR` divided out).

use super::{
    check_not_empty, check_pixel_budget, finish, guarded, hex_prefix, invalid, unsupported,
    EnvError, LoadOptions, LoadReport, HDR_MAGIC,
};
use crate::envmap::EnvMap;
use image::codecs::hdr::{HdrDecoder, HdrMetadata};
use std::io::Cursor;
use std::path::Path;

/// Load a Radiance RGBE `.hdr` EM from memory; `name` is used in messages only.
///
/// Accepts `#?RADIANCE` and `#?RGBE` signatures, `FORMAT=32-bit_rle_rgbe`, the standard `-Y H +X W`
/// orientation, flat and run-length-encoded scanlines. Samples are decoded to the centre of their
/// RGBE quantisation bin, as Radiance does (`(c + 0.5) * 2^(e-136)`), and `EXPOSURE` and `COLORCORR`
/// header values are divided out, as the format specifies, so the result is the original radiance.
///
/// # Errors
/// As [`super::load`].
pub fn load_hdr_bytes(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    guarded(name, || load_hdr_inner(bytes, name, opts))
}

/// The parts of a Radiance header that we check before decoding.
struct HdrHeader {
    width: usize,
    height: usize,
    /// Offset of the first scanline byte.
    data_start: usize,
}

fn parse_hdr_header(bytes: &[u8], name: &Path) -> Result<HdrHeader, EnvError> {
    let (lines, pos) = header_lines(bytes, name)?;
    check_signature_and_format(&lines, name)?;
    parse_resolution(bytes, pos, name)
}

/// The header lines up to and including the blank line that ends them, and the offset just after.
fn header_lines<'a>(bytes: &'a [u8], name: &Path) -> Result<(Vec<&'a [u8]>, usize), EnvError> {
    let mut lines = Vec::new();
    let mut pos = 0usize;
    loop {
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(invalid(
                name,
                "the Radiance header ends before the resolution line: the file is truncated; re-export it",
            ));
        };
        let line = &bytes[pos..pos + nl];
        pos += nl + 1;
        let blank = line.iter().all(|b| b.is_ascii_whitespace());
        lines.push(line);
        if blank && lines.len() > 1 {
            return Ok((lines, pos));
        }
        if lines.len() > 10_000 {
            return Err(invalid(
                name,
                "the Radiance header never ends; the file is corrupt",
            ));
        }
    }
}

/// The first line must be a known signature; a `FORMAT=` line must name RGBE.
fn check_signature_and_format(lines: &[&[u8]], name: &Path) -> Result<(), EnvError> {
    let sig = String::from_utf8_lossy(lines[0]);
    let sig = sig.trim_end();
    if sig != "#?RADIANCE" && sig != "#?RGBE" {
        return Err(invalid(
            name,
            format!("unknown Radiance signature `{sig}` (expected `#?RADIANCE` or `#?RGBE`); re-export it"),
        ));
    }
    for l in &lines[1..] {
        let l = String::from_utf8_lossy(l);
        if let Some(v) = l.trim().strip_prefix("FORMAT=") {
            if v.trim() != "32-bit_rle_rgbe" {
                return Err(unsupported(
                    name,
                    format!("Radiance pixel format `{}`", v.trim()),
                    "convert it to RGBE (`32-bit_rle_rgbe`) or to EXR, e.g. `oiiotool in.hdr -o out.exr`",
                ));
            }
        }
    }
    Ok(())
}

/// The resolution line at `pos`: only the standard `-Y H +X W` orientation is decoded.
fn parse_resolution(bytes: &[u8], mut pos: usize, name: &Path) -> Result<HdrHeader, EnvError> {
    let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
        return Err(invalid(
            name,
            "the Radiance resolution line is missing: the file is truncated; re-export it",
        ));
    };
    let res = String::from_utf8_lossy(&bytes[pos..pos + nl]).into_owned();
    pos += nl + 1;
    let bad_line = || {
        invalid(
            name,
            format!(
                "bad Radiance resolution line `{}`; re-export the file",
                res.trim()
            ),
        )
    };
    let parts: Vec<&str> = res.split_whitespace().collect();
    if parts.len() != 4 {
        return Err(bad_line());
    }
    if (parts[0], parts[2]) != ("-Y", "+X") {
        let known = ["-Y", "+Y", "-X", "+X"];
        if known.contains(&parts[0]) && known.contains(&parts[2]) {
            return Err(unsupported(
                name,
                format!("Radiance orientation `{} {}`", parts[0], parts[2]),
                "re-save it in the standard `-Y H +X W` orientation, e.g. `oiiotool in.hdr -o out.hdr`",
            ));
        }
        return Err(bad_line());
    }
    let (Ok(height), Ok(width)) = (parts[1].parse::<u32>(), parts[3].parse::<u32>()) else {
        return Err(bad_line());
    };
    Ok(HdrHeader {
        width: width as usize,
        height: height as usize,
        data_start: pos,
    })
}

/// Header checks, decoding, radiance corrections, then the shared finish.
fn load_hdr_inner(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    check_not_empty(bytes, name)?;
    if !bytes.starts_with(HDR_MAGIC) {
        return Err(invalid(
            name,
            format!(
                "not a Radiance .hdr file (it starts with bytes {} instead of `#?RADIANCE`); convert the map",
                hex_prefix(bytes)
            ),
        ));
    }
    let hh = parse_hdr_header(bytes, name)?;
    let (w, h) = (hh.width, hh.height);
    check_size(&hh, bytes.len() - hh.data_start, opts, name)?;
    let scan = &bytes[hh.data_start..];
    let rle = (8..0x8000).contains(&w) && scan[0] == 2 && scan[1] == 2 && scan[2] < 128;
    let (mut raw, meta) = decode_rgbe(bytes, (w, h), name)?;
    rgbe_bin_centres(&mut raw);
    let scale = header_scale(&meta);
    let data: Vec<[f32; 3]> = raw
        .chunks_exact(3)
        .map(|p| [p[0] * scale[0], p[1] * scale[1], p[2] * scale[2]])
        .collect();
    let report = LoadReport {
        format: "hdr".into(),
        compression: Some(if rle { "rle" } else { "uncompressed" }.into()),
        source_width: w,
        source_height: h,
        channels: vec!["R".into(), "G".into(), "B".into()],
        ..LoadReport::default()
    };
    finish(name, w, h, data, ["R", "G", "B"], report, opts)
}

/// The header's size, checked: non-empty, enough scanline bytes (`data_bytes` follow the header),
/// within the pixel budget, and 2:1 unless allowed.
fn check_size(
    hh: &HdrHeader,
    data_bytes: usize,
    opts: &LoadOptions,
    name: &Path,
) -> Result<(), EnvError> {
    let (w, h) = (hh.width, hh.height);
    if w == 0 || h == 0 {
        return Err(invalid(
            name,
            format!("the image is {w}x{h} pixels; re-export it"),
        ));
    }
    // Every scanline takes at least 4 bytes, whatever its encoding.
    if data_bytes < 4 * h {
        return Err(invalid(
            name,
            format!(
                "the header claims {w}x{h} pixels but only {data_bytes} bytes of pixel data follow: the file is \
                 truncated; re-export or re-copy it"
            ),
        ));
    }
    check_pixel_budget(name, w, h, data_bytes)?;
    if !opts.any_aspect && w != 2 * h {
        return Err(EnvError::AspectRatio {
            path: name.to_path_buf(),
            width: w,
            height: h,
        });
    }
    Ok(())
}

/// Decodes the scanlines with the `image` crate: interleaved RGB samples at the bottom of their
/// RGBE bins, and the decoder's view of the header.
fn decode_rgbe(
    bytes: &[u8],
    (w, h): (usize, usize),
    name: &Path,
) -> Result<(Vec<f32>, HdrMetadata), EnvError> {
    // The `image` decoder (strict mode) wants the `#?RADIANCE` signature; `#?RGBE` is the same format.
    let owned;
    let input: &[u8] = if bytes.starts_with(b"#?RADIANCE") {
        bytes
    } else {
        let nl = bytes.iter().position(|&b| b == b'\n').unwrap_or(0);
        let mut v = b"#?RADIANCE".to_vec();
        v.extend_from_slice(&bytes[nl..]);
        owned = v;
        &owned
    };
    let decoder = HdrDecoder::new(Cursor::new(input)).map_err(|e| map_image_error(name, e))?;
    let meta = decoder.metadata();
    if (meta.width as usize, meta.height as usize) != (w, h) {
        return Err(invalid(
            name,
            format!(
                "the Radiance header is ambiguous ({}x{} vs {w}x{h}); re-export the file",
                meta.width, meta.height
            ),
        ));
    }
    let img = image::DynamicImage::from_decoder(decoder).map_err(|e| map_image_error(name, e))?;
    let raw = img.into_rgb32f().into_raw();
    if raw.len() != 3 * w * h {
        return Err(invalid(name, "decoded pixel count differs from the header"));
    }
    Ok((raw, meta))
}

/// The per-channel factor that divides out the header's `EXPOSURE` and `COLORCORR` (ignored when
/// not finite and positive).
fn header_scale(meta: &HdrMetadata) -> [f32; 3] {
    let mut scale = [1.0f32; 3];
    if let Some(e) = meta.exposure {
        if e.is_finite() && e > 0.0 {
            scale.iter_mut().for_each(|s| *s /= e);
        }
    }
    if let Some((r, g, b)) = meta.color_correction {
        for (s, c) in scale.iter_mut().zip([r, g, b]) {
            if c.is_finite() && c > 0.0 {
                *s /= c;
            }
        }
    }
    scale
}

/// Move RGBE samples from the bottom to the centre of their quantisation bins.
///
/// RGBE encoders truncate (Radiance, Ward's `rgbe.c`, stb, the `image` crate), and the `image` decoder
/// returns `c * 2^(e-136)`, the bottom of the bin, which biases every sample low by half a step
/// (about -0.25 % relative on average). Radiance itself decodes `(c + 0.5) * 2^(e-136)`; we do the
/// same. The step `2^(e-136)` is recovered from the largest channel, whose mantissa `c` is in
/// `[128, 255]` for a normalised pixel: its f32 exponent is `e - 136 + 7`. Black pixels (`e = 0`) stay
/// black; pixels so dim that they are f32 subnormals are left as they are.
fn rgbe_bin_centres(rgb: &mut [f32]) {
    for p in rgb.chunks_exact_mut(3) {
        let m = p[0].max(p[1]).max(p[2]);
        if !(m.is_normal() && m > 0.0) {
            continue;
        }
        let exp = ((m.to_bits() >> 23) & 0xff) as i32 - 127; // floor(log2(m))
        let half_step = f32::powi(2.0, exp - 8); // 0.5 * 2^(exp - 7)
        if half_step == 0.0 || !half_step.is_finite() {
            continue;
        }
        for v in p.iter_mut() {
            *v += half_step;
        }
    }
}

fn map_image_error(name: &Path, err: image::ImageError) -> EnvError {
    use image::ImageError as E;
    match err {
        E::Unsupported(u) => unsupported(
            name,
            u.to_string(),
            "convert it to a standard RGBE .hdr or to EXR, e.g. `oiiotool in.hdr -o out.exr`",
        ),
        E::IoError(e) => invalid(
            name,
            format!("{e}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
        other => invalid(
            name,
            format!("{other}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
    }
}
