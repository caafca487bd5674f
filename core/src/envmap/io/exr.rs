//! OpenEXR: reading an EM (any codec the `exr` crate decodes, half or float, any channel order,
//! RGB / RGBA / Y, the first part with usable channels) and writing one (RGB, ZIP, atomically).

use super::{
    check_not_empty, check_pixel_budget, finish, guarded, hex_prefix, invalid, unsupported,
    write_atomic, EnvError, LoadOptions, LoadReport, EXR_MAGIC,
};
use crate::envmap::EnvMap;
use exr::meta::header::Header;
use exr::meta::MetaData;
use exr::prelude::{
    AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, ReadChannels,
    ReadLayers, WritableImage,
};
use std::io::Cursor;
use std::path::Path;

const REENCODE_HINT: &str = "re-encode it as an RGB EXR with a codec relume reads (ZIP, PIZ, RLE, DWAA/DWAB, ...), \
     e.g. `oiiotool in.exr --compression zip -o out.exr` (OpenImageIO), or re-save it from Blender or Nuke \
     with ZIP compression";

/// Channels of one pixel source: indices into the part's channel list for R, G, B (grey: all equal).
struct ChannelPick {
    rgb: [usize; 3],
    labels: [&'static str; 3],
}

fn last_component(name: &str) -> &str {
    name.rsplit('.').next().unwrap_or(name)
}

fn prefix_of(name: &str) -> &str {
    match name.rfind('.') {
        Some(i) => &name[..i],
        None => "",
    }
}

/// Choose R, G, B (or Y, or the only channel) among `names`: unprefixed channels first, then the
/// first layer prefix (`diffuse.R`, ...) that has them.
fn pick_channels(names: &[String]) -> Option<ChannelPick> {
    let mut prefixes: Vec<&str> = Vec::new();
    if names.iter().any(|n| prefix_of(n).is_empty()) {
        prefixes.push("");
    }
    for n in names {
        let p = prefix_of(n);
        if !prefixes.contains(&p) {
            prefixes.push(p);
        }
    }
    for p in &prefixes {
        let find = |wanted: &[&str]| {
            names.iter().position(|n| {
                prefix_of(n) == *p
                    && wanted
                        .iter()
                        .any(|w| last_component(n).eq_ignore_ascii_case(w))
            })
        };
        if let (Some(r), Some(g), Some(b)) = (
            find(&["r", "red"]),
            find(&["g", "green"]),
            find(&["b", "blue"]),
        ) {
            return Some(ChannelPick {
                rgb: [r, g, b],
                labels: ["R", "G", "B"],
            });
        }
        if let Some(y) = find(&["y", "l", "luminance"]) {
            return Some(ChannelPick {
                rgb: [y; 3],
                labels: ["Y"; 3],
            });
        }
    }
    if names.len() == 1 {
        return Some(ChannelPick {
            rgb: [0; 3],
            labels: ["grey"; 3],
        });
    }
    None
}

/// Load an OpenEXR EM from memory; `name` is used in messages only.
///
/// # Errors
/// As [`super::load`].
pub fn load_exr_bytes(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    guarded(name, || load_exr_inner(bytes, name, opts))
}

fn map_exr_error(name: &Path, err: exr::error::Error, compression: Option<&str>) -> EnvError {
    use exr::error::Error as E;
    match err {
        E::NotSupported(msg) => {
            let what = match compression {
                Some(c) => format!("{msg} (the file uses {c} compression)"),
                None => msg.into_owned(),
            };
            unsupported(name, what, REENCODE_HINT)
        }
        E::Invalid(msg) => invalid(
            name,
            format!("{msg}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
        E::Io(e) => invalid(
            name,
            format!("{e}: the file is truncated or corrupt; re-export or re-copy it"),
        ),
        E::Aborted => invalid(name, "decoding was aborted; try again"),
    }
}

fn compression_name(c: exr::compression::Compression) -> String {
    use exr::compression::Compression as C;
    // OpenEXR's own names (as `exrheader` and `oiiotool --compression` spell them).
    match c {
        C::Uncompressed => "none",
        C::RLE => "rle",
        C::ZIP1 => "zips",
        C::ZIP16 => "zip",
        C::PIZ => "piz",
        C::PXR24 => "pxr24",
        C::B44 => "b44",
        C::B44A => "b44a",
        C::DWAA(_) => "dwaa",
        C::DWAB(_) => "dwab",
        C::HTJ2K32 => "htj2k32",
        C::HTJ2K256 => "htj2k256",
    }
    .to_string()
}

/// Header checks, part choice, decoding, then the shared finish (clamping, non-finite policy).
fn load_exr_inner(
    bytes: &[u8],
    name: &Path,
    opts: &LoadOptions,
) -> Result<(EnvMap, LoadReport), EnvError> {
    check_not_empty(bytes, name)?;
    if !bytes.starts_with(&EXR_MAGIC) {
        return Err(invalid(
            name,
            format!(
                "not an OpenEXR file (magic bytes {} instead of 76 2f 31 01); convert the map to EXR",
                hex_prefix(bytes)
            ),
        ));
    }
    let meta = MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| map_exr_error(name, e, None))?;
    let (part, pick, names) = choose_part(&meta, name)?;
    let header = &meta.headers[part];
    let comp = compression_name(header.compression);
    check_decodable(header, &pick, &comp, name)?;
    let (w, h) = check_size(&meta, header, bytes.len(), opts, name)?;
    // Tiled files (also mip-mapped ones) are fine: the largest level is read.
    let data = decode_part(bytes, part, &pick, (w, h), &comp, name)?;
    let report = LoadReport {
        format: "exr".into(),
        compression: Some(comp),
        source_width: w,
        source_height: h,
        channels: names,
        ..LoadReport::default()
    };
    finish(name, w, h, data, pick.labels, report, opts)
}

/// The first part (EXR "layer") with usable channels: its index, the channels picked and all its
/// channel names in file order.
fn choose_part(
    meta: &MetaData,
    name: &Path,
) -> Result<(usize, ChannelPick, Vec<String>), EnvError> {
    let mut seen = Vec::new();
    for (i, h) in meta.headers.iter().enumerate() {
        let names: Vec<String> = h.channels.list.iter().map(|c| c.name.to_string()).collect();
        if let Some(pick) = pick_channels(&names) {
            return Ok((i, pick, names));
        }
        seen.extend(names);
    }
    Err(unsupported(
        name,
        format!(
            "no R, G, B or Y channel (channels found: {})",
            if seen.is_empty() {
                "none".to_string()
            } else {
                seen.join(", ")
            }
        ),
        "write the radiance into channels named R, G, B (or a single Y), e.g. \
         `oiiotool in.exr --ch R=X,G=Y,B=Z -o out.exr`",
    ))
}

/// Rejects what relume cannot decode in the chosen part: deep data, cube maps, integer or
/// subsampled channels, HTJ2K compression (`comp` is the codec's name).
fn check_decodable(
    header: &Header,
    pick: &ChannelPick,
    comp: &str,
    name: &Path,
) -> Result<(), EnvError> {
    use exr::meta::attribute::{EnvironmentMap, SampleType};
    if header.deep {
        return Err(unsupported(
            name,
            "deep (multi-sample per pixel) data",
            "flatten it first, e.g. `oiiotool in.exr --flatten -o out.exr`",
        ));
    }
    if header.own_attributes.environment_map == Some(EnvironmentMap::Cube) {
        return Err(unsupported(
            name,
            "a cube-face environment map",
            "convert it to a lat-long map, e.g. `exrenvmap -l -w 1024 in.exr out.exr` (OpenEXR tools; \
             check the orientation afterwards, OpenEXR's lat-long azimuth may differ from relume's)",
        ));
    }
    for &i in &pick.rgb {
        let c = &header.channels.list[i];
        if c.sample_type == SampleType::U32 {
            return Err(unsupported(
                name,
                format!("channel `{}` holds unsigned integers, not radiance", c.name),
                "store radiance as half or float channels",
            ));
        }
        if c.sampling.x() != 1 || c.sampling.y() != 1 {
            return Err(unsupported(
                name,
                format!("channel `{}` is subsampled", c.name),
                REENCODE_HINT,
            ));
        }
    }
    if matches!(
        header.compression,
        exr::compression::Compression::HTJ2K32 | exr::compression::Compression::HTJ2K256
    ) {
        return Err(unsupported(
            name,
            format!(
                "{comp} compression (High-Throughput JPEG 2000) is not decoded by the `exr` crate"
            ),
            REENCODE_HINT,
        ));
    }
    Ok(())
}

/// The chosen part's size, checked: non-empty, within the pixel budget of a file of `file_bytes`
/// (also all parts together, since every part is decoded), and 2:1 unless allowed.
fn check_size(
    meta: &MetaData,
    header: &Header,
    file_bytes: usize,
    opts: &LoadOptions,
    name: &Path,
) -> Result<(usize, usize), EnvError> {
    let (w, h) = (header.layer_size.x(), header.layer_size.y());
    if w == 0 || h == 0 {
        return Err(invalid(
            name,
            format!("the image is {w}x{h} pixels; re-export it"),
        ));
    }
    check_pixel_budget(name, w, h, file_bytes)?;
    // Every part is decoded, so every part must fit the budget.
    let all_pixels = meta
        .headers
        .iter()
        .fold(0usize, |acc, hd| acc.saturating_add(hd.layer_size.area()));
    check_pixel_budget(name, all_pixels, 1, file_bytes)?;
    if !opts.any_aspect && w != 2 * h {
        return Err(EnvError::AspectRatio {
            path: name.to_path_buf(),
            width: w,
            height: h,
        });
    }
    Ok((w, h))
}

/// Decodes the file (single-threaded, largest resolution level) and returns the picked channels
/// of part `part` as RGB pixels.
fn decode_part(
    bytes: &[u8],
    part: usize,
    pick: &ChannelPick,
    (w, h): (usize, usize),
    comp: &str,
    name: &Path,
) -> Result<Vec<[f32; 3]>, EnvError> {
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| map_exr_error(name, e, Some(comp)))?;
    let layer = image
        .layer_data
        .get(part)
        .ok_or_else(|| invalid(name, "the selected part is missing from the decoded image"))?;
    let (lw, lh) = (layer.size.x(), layer.size.y());
    if (lw, lh) != (w, h) {
        return Err(invalid(
            name,
            format!("decoded size {lw}x{lh} differs from the header's {w}x{h}"),
        ));
    }
    let list = &layer.channel_data.list;
    let n = w * h;
    let mut planes: Vec<Vec<f32>> = Vec::with_capacity(3);
    for &i in &pick.rgb {
        let ch = list.get(i).ok_or_else(|| {
            invalid(
                name,
                "a channel of the header is missing from the decoded image",
            )
        })?;
        planes.push(channel_plane(ch, n, name)?);
    }
    Ok((0..n)
        .map(|k| [planes[0][k], planes[1][k], planes[2][k]])
        .collect())
}

/// One decoded channel as `n` f32 samples (half widened, integers rejected).
fn channel_plane(
    ch: &AnyChannel<FlatSamples>,
    n: usize,
    name: &Path,
) -> Result<Vec<f32>, EnvError> {
    let v: Vec<f32> = match &ch.sample_data {
        FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::U32(_) => {
            return Err(unsupported(
                name,
                format!(
                    "channel `{}` holds unsigned integers, not radiance",
                    ch.name
                ),
                "store radiance as half or float channels",
            ))
        }
    };
    if v.len() != n {
        return Err(invalid(
            name,
            format!(
                "channel `{}` has {} samples, expected {n}",
                ch.name,
                v.len()
            ),
        ));
    }
    Ok(v)
}

/// Write `map` as an RGB OpenEXR file with ZIP compression, half (`half = true`) or float samples,
/// marked as a lat-long environment map. The file appears atomically: the data goes to a temporary
/// file in the same directory, which is then renamed over `path`.
///
/// Half floats saturate at 65504: larger values are written as 65504 rather than as infinity.
///
/// # Errors
/// [`EnvError::Io`] if the temporary file cannot be written or renamed; [`EnvError::Invalid`] if the
/// encoder rejects the image.
pub fn write_exr(path: &Path, map: &EnvMap, half: bool) -> Result<(), EnvError> {
    use exr::meta::attribute::EnvironmentMap;
    let (w, h) = (map.width(), map.height());
    let px = map.pixels();
    let plane = |k: usize| -> FlatSamples {
        if half {
            FlatSamples::F16(
                px.iter()
                    .map(|p| {
                        let v = p[k];
                        let v = if v.is_nan() {
                            v
                        } else {
                            v.clamp(-65504.0, 65504.0)
                        };
                        half::f16::from_f32(v)
                    })
                    .collect(),
            )
        } else {
            FlatSamples::F32(px.iter().map(|p| p[k]).collect())
        }
    };
    let channels = AnyChannels::sort(smallvec_of([
        AnyChannel::new("R", plane(0)),
        AnyChannel::new("G", plane(1)),
        AnyChannel::new("B", plane(2)),
    ]));
    let attrs = LayerAttributes {
        environment_map: Some(EnvironmentMap::LatitudeLongitude),
        ..LayerAttributes::default()
    };
    let encoding = Encoding {
        compression: exr::compression::Compression::ZIP16,
        ..Encoding::default()
    };
    let layer = Layer::new((w, h), attrs, encoding, channels);
    let image = Image::from_layer(layer);
    let mut buf = Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut buf)
        .map_err(|e| invalid(path, format!("the EXR encoder failed: {e}")))?;
    write_atomic(path, buf.get_ref())
}

fn smallvec_of(
    c: [AnyChannel<FlatSamples>; 3],
) -> exr::prelude::SmallVec<[AnyChannel<FlatSamples>; 4]> {
    c.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn picks_rgb_in_any_order_and_case() {
        let p = pick_channels(&names(&["A", "b", "G", "R"])).unwrap();
        assert_eq!(p.rgb, [3, 2, 1]);
    }

    #[test]
    fn picks_layer_prefixed_and_grey() {
        let p = pick_channels(&names(&["rgba.B", "rgba.G", "rgba.R"])).unwrap();
        assert_eq!(p.rgb, [2, 1, 0]);
        let p = pick_channels(&names(&["A", "Y"])).unwrap();
        assert_eq!(p.rgb, [1, 1, 1]);
        let p = pick_channels(&names(&["Z"])).unwrap();
        assert_eq!(p.rgb, [0, 0, 0]);
        assert!(pick_channels(&names(&["X", "Z"])).is_none());
    }

    #[test]
    fn unprefixed_channels_win_over_layers() {
        let p = pick_channels(&names(&[
            "B",
            "G",
            "R",
            "diffuse.B",
            "diffuse.G",
            "diffuse.R",
        ]))
        .unwrap();
        assert_eq!(p.rgb, [2, 1, 0]);
    }
}
