//! The EXR sink's half-float ZIP writer (issue 15): the pixel blocks of one frame (16 scan lines
//! each) are packed, predicted and deflated in parallel on rayon's pool, then handed to the `exr`
//! crate's chunk writer, which writes the header, the offset table and the chunks.
//!
//! Why not the crate's own writer: it compresses blocks in parallel too, but at a fixed zlib level
//! (miniz level 4) on a thread pool it builds for every file, and it reads pixels through one
//! closure call per pixel. Here deflate runs at zlib level 1 (zlib-rs through `flate2`) — the file
//! is a standard ZIP-compressed EXR that any reader decodes, slightly larger (the ratio is printed
//! by `cargo bench --bench pipeline_e2e`) — and the blocks come straight from the planes.
//!
//! The ZIP block format (OpenEXR): per scan line, the channels in name order (`B`, `G`, `R`), each
//! `width` little-endian halves; the block's bytes are split into even and odd bytes (first half,
//! second half), then replaced by differences (`d[i] = b[i] − b[i−1] + 128`), then zlib-deflated.
//! A block whose deflated form is not smaller is stored raw (the rule readers rely on).

use crate::image::{Image, Layout};
use exr::block::chunk::{Chunk, CompressedBlock, CompressedScanLineBlock};
use exr::block::writer::ChunksWriter;
use exr::meta::header::Header;
use half::f16;
use rayon::prelude::*;
use std::io::Write;

/// Scan lines per ZIP block.
pub(super) const LINES: usize = 16;

/// zlib level used for the blocks.
const LEVEL: u32 = 1;

/// Raw (uncompressed, little-endian) bytes of block `index` of `img`: lines in order, in each
/// line the B, G and R rows as halves.
fn block_bytes(img: &Image<f32>, index: usize, out: &mut Vec<u8>) {
    let (w, h) = (img.width(), img.height());
    let y0 = index * LINES;
    let y1 = (y0 + LINES).min(h);
    out.clear();
    out.reserve((y1 - y0) * w * 6);
    let d = img.data();
    for y in y0..y1 {
        for ch in [2usize, 1, 0] {
            match img.layout() {
                Layout::Planar => {
                    let row = &d[ch * w * h + y * w..ch * w * h + (y + 1) * w];
                    out.extend(row.iter().flat_map(|&v| f16::from_f32(v).to_le_bytes()));
                }
                Layout::Interleaved => {
                    let row = &d[3 * w * y..3 * w * (y + 1)];
                    out.extend(
                        row.iter()
                            .skip(ch)
                            .step_by(3)
                            .flat_map(|&v| f16::from_f32(v).to_le_bytes()),
                    );
                }
            }
        }
    }
}

/// ZIP's predictor and byte split, then deflate; the raw bytes when that is not smaller.
fn compress(raw: &[u8], scratch: &mut Vec<u8>) -> Vec<u8> {
    let half = raw.len().div_ceil(2);
    scratch.clear();
    scratch.resize(raw.len(), 0);
    let (first, second) = scratch.split_at_mut(half);
    for (i, pair) in raw.chunks(2).enumerate() {
        first[i] = pair[0];
        if let Some(&b) = pair.get(1) {
            second[i] = b;
        }
    }
    let mut prev = scratch.first().copied().unwrap_or(0);
    for b in scratch.iter_mut().skip(1) {
        let cur = *b;
        *b = cur.wrapping_sub(prev).wrapping_add(128);
        prev = cur;
    }
    let mut enc = flate2::write::ZlibEncoder::new(
        Vec::with_capacity(raw.len() / 2),
        flate2::Compression::new(LEVEL),
    );
    let packed = enc
        .write_all(scratch)
        .and_then(|()| enc.finish())
        .expect("deflate into a Vec cannot fail");
    if packed.len() < raw.len() {
        packed
    } else {
        raw.to_vec()
    }
}

/// Writes `img` as a half RGB ZIP EXR with `header` (which must say ZIP16 scan lines, increasing
/// line order, channels B, G, R as f16) to `out`.
pub(super) fn write(
    out: impl Write + std::io::Seek,
    header: Header,
    img: &Image<f32>,
) -> exr::error::UnitResult {
    let blocks = img.height().div_ceil(LINES);
    let chunks: Vec<Vec<u8>> = (0..blocks)
        .into_par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(raw, scratch), b| {
                block_bytes(img, b, raw);
                compress(raw, scratch)
            },
        )
        .collect();
    exr::block::write(out, smallvec_of(header), true, |_meta, writer| {
        for (b, data) in chunks.into_iter().enumerate() {
            writer.write_chunk(
                b,
                Chunk {
                    layer_index: 0,
                    compressed_block: CompressedBlock::ScanLine(CompressedScanLineBlock {
                        y_coordinate: (b * LINES) as i32,
                        compressed_pixels_le: data,
                    }),
                },
            )?;
        }
        Ok(())
    })
}

fn smallvec_of(h: Header) -> exr::meta::Headers {
    let mut v = exr::meta::Headers::new();
    v.push(h);
    v
}
