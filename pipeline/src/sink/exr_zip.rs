//! The EXR sink's half-float ZIP writer: the pixel blocks of one frame (16 scan lines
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

/// Scan lines per ZIP block.
pub(super) const LINES: usize = 16;

/// zlib level used for the blocks.
const LEVEL: u32 = 1;

/// The half-float samples of block `index` of `img` into `out`: lines in order, in each line the
/// B, G and R rows (row conversions through F16C where the CPU has it).
fn block_halves(img: &Image<f32>, index: usize, out: &mut Vec<f16>, row: &mut Vec<f32>) {
    use half::slice::HalfFloatSliceExt;
    let (w, h) = (img.width(), img.height());
    let y0 = index * LINES;
    let y1 = (y0 + LINES).min(h);
    out.resize((y1 - y0) * 3 * w, f16::ZERO);
    let d = img.data();
    for (y, dst) in (y0..y1).zip(out.chunks_exact_mut(3 * w)) {
        for (ch, dst) in [2usize, 1, 0].into_iter().zip(dst.chunks_exact_mut(w)) {
            match img.layout() {
                Layout::Planar => {
                    dst.convert_from_f32_slice(&d[ch * w * h + y * w..ch * w * h + (y + 1) * w]);
                }
                Layout::Interleaved => {
                    row.clear();
                    row.extend(d[3 * w * y..3 * w * (y + 1)].iter().skip(ch).step_by(3));
                    dst.convert_from_f32_slice(row);
                }
            }
        }
    }
}

/// Per-thread buffers of one block: its halves, an f32 row, the byte-split, the predicted bytes.
#[derive(Default)]
struct BlockScratch {
    halves: Vec<f16>,
    row: Vec<f32>,
    split: Vec<u8>,
    pred: Vec<u8>,
}

/// Block `index` of `img`, ZIP-compressed: the byte split (the little-endian halves' even bytes,
/// i.e. their low bytes, then the odd ones) and the predictor, then deflate; the raw bytes when
/// that is not smaller.
fn compress_block(img: &Image<f32>, index: usize, s: &mut BlockScratch) -> Vec<u8> {
    block_halves(img, index, &mut s.halves, &mut s.row);
    let n = s.halves.len();
    s.split.resize(2 * n, 0);
    let (lo, hi) = s.split.split_at_mut(n);
    for ((l, h), v) in lo.iter_mut().zip(hi.iter_mut()).zip(&s.halves) {
        let b = v.to_bits();
        *l = b as u8;
        *h = (b >> 8) as u8;
    }
    // d[i] = b[i] − b[i−1] + 128, out of place so it vectorises.
    s.pred.resize(2 * n, 0);
    if let (Some(p0), Some(&b0)) = (s.pred.first_mut(), s.split.first()) {
        *p0 = b0;
    }
    for (p, w) in s.pred[1..].iter_mut().zip(s.split.windows(2)) {
        *p = w[1].wrapping_sub(w[0]).wrapping_add(128);
    }
    let packed = deflate(&s.pred);
    if packed.len() < 2 * n {
        packed
    } else {
        s.halves.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}

/// zlib deflate of `data` at [`LEVEL`].
fn deflate(data: &[u8]) -> Vec<u8> {
    // One deflate state per thread, reset per block: zlib-rs allocates ~380 KB of state per
    // encoder, which per block was the sink's only image-sized allocation in steady state
    // (tests/allocations/steady_streaming.rs).
    thread_local! {
        static DEFLATE: std::cell::RefCell<flate2::Compress> =
            std::cell::RefCell::new(flate2::Compress::new(flate2::Compression::new(LEVEL), true));
    }
    DEFLATE.with(|d| {
        let d = &mut *d.borrow_mut();
        d.reset();
        // zlib's deflateBound for the input, so one call normally finishes; more room otherwise.
        let mut packed = Vec::with_capacity(data.len() + data.len() / 1000 + 64);
        loop {
            let done = d.total_in() as usize;
            let status = d
                .compress_vec(&data[done..], &mut packed, flate2::FlushCompress::Finish)
                .expect("deflate of a whole buffer cannot fail");
            if status == flate2::Status::StreamEnd {
                break packed;
            }
            packed.reserve(packed.capacity().max(64));
        }
    })
}

/// Writes `img` as a half RGB ZIP EXR with `header` (which must say ZIP16 scan lines, increasing
/// line order, channels B, G, R as f16) to `out`.
pub(super) fn write(
    out: impl std::io::Write + std::io::Seek,
    header: Header,
    img: &Image<f32>,
) -> exr::error::UnitResult {
    let blocks = img.height().div_ceil(LINES);
    let chunks: Vec<Vec<u8>> = (0..blocks)
        .into_par_iter()
        .map(|b| {
            thread_local! {
                static SCRATCH: std::cell::RefCell<BlockScratch> =
                    std::cell::RefCell::new(BlockScratch::default());
            }
            SCRATCH.with(|s| compress_block(img, b, &mut s.borrow_mut()))
        })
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
