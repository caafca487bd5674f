//! GenICam pixel formats (the PFNC names and codes that GigE Vision and USB3 Vision cameras
//! send): Mono and Bayer mosaics at 8, 10, 12 and 16 bits, each unpacked (one byte, or a 16-bit
//! little-endian word with the value in its low bits), GigE Vision packed (`Mono12Packed`: two
//! pixels in three bytes, most significant bits first) or PFNC packed (`Mono12p`: a
//! least-significant-bit-first stream). [`PixelFormat::unpack`] turns a buffer into code values
//! for the camera model; [`PixelFormat::pack`] is its inverse (the fake camera sends with it).

use crate::GenicamError;
use relume_color::demosaic::CfaPattern;
use relume_ingest::RawFrame;

/// How samples are laid out in a buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Packing {
    /// One byte per sample (8-bit formats).
    Byte,
    /// A 16-bit little-endian word per sample, the value in its low bits.
    Le16,
    /// GigE Vision `…Packed` (10 or 12 bits): two samples in three bytes; bytes 0 and 2 hold the
    /// high bits of the first and second sample, byte 1 their low bits (bits 0.. and 4..).
    GvPacked,
    /// PFNC `…p`: samples back to back in a bit stream, least significant bit first.
    Lsb,
}

/// A pixel format: its GenICam name, PFNC code, bits per sample, packing and, for a Bayer
/// mosaic, its colour filter pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PixelFormat {
    /// The GenICam name (`PixelFormat` feature value), e.g. `Mono12Packed`.
    pub name: &'static str,
    /// The PFNC code.
    pub code: u32,
    /// Significant bits per sample.
    pub bits: u32,
    /// How samples are laid out.
    pub packing: Packing,
    /// The mosaic's pattern; `None` for mono.
    pub cfa: Option<CfaPattern>,
}

impl std::fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

const fn fmt(
    name: &'static str,
    code: u32,
    bits: u32,
    packing: Packing,
    cfa: Option<CfaPattern>,
) -> PixelFormat {
    PixelFormat {
        name,
        code,
        bits,
        packing,
        cfa,
    }
}

use CfaPattern::{Bggr, Gbrg, Grbg, Rggb};
use Packing::{Byte, GvPacked, Le16, Lsb};

/// Every format relume reads (PFNC codes as Aravis's `arvtypes.h` and the GenICam PFNC define
/// them).
pub const FORMATS: &[PixelFormat] = &[
    fmt("Mono8", 0x0108_0001, 8, Byte, None),
    fmt("Mono10", 0x0110_0003, 10, Le16, None),
    fmt("Mono10Packed", 0x010C_0004, 10, GvPacked, None),
    fmt("Mono10p", 0x010A_0046, 10, Lsb, None),
    fmt("Mono12", 0x0110_0005, 12, Le16, None),
    fmt("Mono12Packed", 0x010C_0006, 12, GvPacked, None),
    fmt("Mono12p", 0x010C_0047, 12, Lsb, None),
    fmt("Mono16", 0x0110_0007, 16, Le16, None),
    fmt("BayerGR8", 0x0108_0008, 8, Byte, Some(Grbg)),
    fmt("BayerRG8", 0x0108_0009, 8, Byte, Some(Rggb)),
    fmt("BayerGB8", 0x0108_000A, 8, Byte, Some(Gbrg)),
    fmt("BayerBG8", 0x0108_000B, 8, Byte, Some(Bggr)),
    fmt("BayerGR10", 0x0110_000C, 10, Le16, Some(Grbg)),
    fmt("BayerRG10", 0x0110_000D, 10, Le16, Some(Rggb)),
    fmt("BayerGB10", 0x0110_000E, 10, Le16, Some(Gbrg)),
    fmt("BayerBG10", 0x0110_000F, 10, Le16, Some(Bggr)),
    fmt("BayerGR10Packed", 0x010C_0026, 10, GvPacked, Some(Grbg)),
    fmt("BayerRG10Packed", 0x010C_0027, 10, GvPacked, Some(Rggb)),
    fmt("BayerGB10Packed", 0x010C_0028, 10, GvPacked, Some(Gbrg)),
    fmt("BayerBG10Packed", 0x010C_0029, 10, GvPacked, Some(Bggr)),
    fmt("BayerBG10p", 0x010A_0052, 10, Lsb, Some(Bggr)),
    fmt("BayerGB10p", 0x010A_0054, 10, Lsb, Some(Gbrg)),
    fmt("BayerGR10p", 0x010A_0056, 10, Lsb, Some(Grbg)),
    fmt("BayerRG10p", 0x010A_0058, 10, Lsb, Some(Rggb)),
    fmt("BayerGR12", 0x0110_0010, 12, Le16, Some(Grbg)),
    fmt("BayerRG12", 0x0110_0011, 12, Le16, Some(Rggb)),
    fmt("BayerGB12", 0x0110_0012, 12, Le16, Some(Gbrg)),
    fmt("BayerBG12", 0x0110_0013, 12, Le16, Some(Bggr)),
    fmt("BayerGR12Packed", 0x010C_002A, 12, GvPacked, Some(Grbg)),
    fmt("BayerRG12Packed", 0x010C_002B, 12, GvPacked, Some(Rggb)),
    fmt("BayerGB12Packed", 0x010C_002C, 12, GvPacked, Some(Gbrg)),
    fmt("BayerBG12Packed", 0x010C_002D, 12, GvPacked, Some(Bggr)),
    fmt("BayerBG12p", 0x010C_0053, 12, Lsb, Some(Bggr)),
    fmt("BayerGB12p", 0x010C_0055, 12, Lsb, Some(Gbrg)),
    fmt("BayerGR12p", 0x010C_0057, 12, Lsb, Some(Grbg)),
    fmt("BayerRG12p", 0x010C_0059, 12, Lsb, Some(Rggb)),
    fmt("BayerGR16", 0x0110_002E, 16, Le16, Some(Grbg)),
    fmt("BayerRG16", 0x0110_002F, 16, Le16, Some(Rggb)),
    fmt("BayerGB16", 0x0110_0030, 16, Le16, Some(Gbrg)),
    fmt("BayerBG16", 0x0110_0031, 16, Le16, Some(Bggr)),
];

impl PixelFormat {
    /// The format of a GenICam name (exact, as cameras spell it).
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        FORMATS.iter().copied().find(|f| f.name == name)
    }

    /// The format of a PFNC code.
    #[must_use]
    pub fn from_code(code: u32) -> Option<Self> {
        FORMATS.iter().copied().find(|f| f.code == code)
    }

    /// The names of every format read, for error messages.
    #[must_use]
    pub fn names() -> String {
        FORMATS
            .iter()
            .map(|f| f.name)
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Bits a sample takes in the buffer (8, 16, or `bits` when packed).
    #[must_use]
    pub fn bits_per_pixel(&self) -> usize {
        match self.packing {
            Byte => 8,
            Le16 => 16,
            GvPacked | Lsb => self.bits as usize,
        }
    }

    /// Bytes an image of `pixels` samples takes (a packed stream's last byte may be partial).
    #[must_use]
    pub fn bytes_for(&self, pixels: usize) -> usize {
        match self.packing {
            Byte => pixels,
            Le16 => 2 * pixels,
            GvPacked => 3 * (pixels / 2) + 2 * (pixels % 2),
            Lsb => (pixels * self.bits as usize).div_ceil(8),
        }
    }

    /// Unpacks a `width × height` image from `data` into `out`: one channel of code values
    /// (`0 ..= 2^bits − 1`), top row first, rows without padding.
    ///
    /// # Errors
    /// [`GenicamError::Short`] when `data` holds fewer bytes than the image needs.
    pub fn unpack(
        &self,
        data: &[u8],
        width: usize,
        height: usize,
        out: &mut RawFrame,
    ) -> Result<(), GenicamError> {
        let n = width * height;
        let need = self.bytes_for(n);
        if data.len() < need {
            return Err(GenicamError::Short {
                format: *self,
                got: data.len(),
                need,
                width,
                height,
            });
        }
        out.width = width;
        out.height = height;
        out.channels = 1;
        out.bits = self.bits;
        out.planar = false;
        out.code.clear();
        out.code.reserve(n);
        match self.packing {
            Byte => out.code.extend(data[..n].iter().map(|&b| f32::from(b))),
            Le16 => out.code.extend(
                data[..2 * n]
                    .chunks_exact(2)
                    .map(|b| f32::from(u16::from_le_bytes([b[0], b[1]]))),
            ),
            GvPacked => {
                // 12 bits: the low nibble of each sample; 10 bits: the low two bits.
                let (lo, mask) = if self.bits == 12 { (4, 0xF) } else { (2, 0x3) };
                let hi_shift = lo;
                for t in data[..3 * (n / 2)].chunks_exact(3) {
                    let a = (u16::from(t[0]) << hi_shift) | (u16::from(t[1]) & mask);
                    let b = (u16::from(t[2]) << hi_shift) | ((u16::from(t[1]) >> 4) & mask);
                    out.code.push(f32::from(a));
                    out.code.push(f32::from(b));
                }
                if n % 2 == 1 {
                    let t = &data[3 * (n / 2)..];
                    out.code.push(f32::from(
                        (u16::from(t[0]) << hi_shift) | (u16::from(t[1]) & mask),
                    ));
                }
            }
            Lsb => {
                let bits = self.bits as usize;
                let mask = (1u32 << bits) - 1;
                for i in 0..n {
                    let bit = i * bits;
                    let byte = bit / 8;
                    // Up to 3 bytes hold a sample of ≤ 16 bits at any bit offset (17 + 7 < 32).
                    let mut word = 0u32;
                    for (k, &b) in data[byte..need.min(byte + 3)].iter().enumerate() {
                        word |= u32::from(b) << (8 * k);
                    }
                    out.code.push(((word >> (bit % 8)) & mask) as f32);
                }
            }
        }
        Ok(())
    }

    /// Packs code values (each below `2^bits`; higher bits are dropped) into this format's
    /// layout, appending to `out`.
    pub fn pack(&self, codes: &[u16], out: &mut Vec<u8>) {
        let mask = ((1u32 << self.bits) - 1) as u16;
        match self.packing {
            Byte => out.extend(codes.iter().map(|&c| (c & mask) as u8)),
            Le16 => {
                for &c in codes {
                    out.extend_from_slice(&(c & mask).to_le_bytes());
                }
            }
            GvPacked => {
                let lo = if self.bits == 12 { 4 } else { 2 };
                let low = (1u16 << lo) - 1;
                for pair in codes.chunks(2) {
                    let a = pair[0] & mask;
                    out.push((a >> lo) as u8);
                    match pair.get(1) {
                        Some(&b) => {
                            let b = b & mask;
                            out.push(((a & low) | ((b & low) << 4)) as u8);
                            out.push((b >> lo) as u8);
                        }
                        None => out.push((a & low) as u8),
                    }
                }
            }
            Lsb => {
                let start = out.len();
                out.resize(start + self.bytes_for(codes.len()), 0);
                let bits = self.bits as usize;
                for (i, &c) in codes.iter().enumerate() {
                    let bit = i * bits;
                    let word = u32::from(c & mask) << (bit % 8);
                    for k in 0..3 {
                        if let Some(b) = out.get_mut(start + bit / 8 + k) {
                            *b |= (word >> (8 * k)) as u8;
                        }
                    }
                }
            }
        }
    }
}
