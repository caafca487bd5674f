//! Pixel unpacking against the layouts as the GigE Vision and PFNC documents define them: worked
//! bytes for each packing, a bit-by-bit reference unpacker, and pack/unpack round trips for every
//! format at odd sizes.

use relume_genicam::pixel::{Packing, FORMATS};
use relume_genicam::PixelFormat;
use relume_ingest::RawFrame;

fn unpack(name: &str, data: &[u8], w: usize, h: usize) -> Vec<f32> {
    let mut raw = RawFrame::default();
    PixelFormat::from_name(name)
        .unwrap()
        .unpack(data, w, h, &mut raw)
        .unwrap();
    assert_eq!((raw.width, raw.height, raw.channels), (w, h, 1));
    raw.code
}

#[test]
fn worked_bytes_of_each_packing() {
    // Mono12Packed (GigE Vision): 0xABC, 0x123 → AB, (C | 3<<4), 12.
    assert_eq!(
        unpack("Mono12Packed", &[0xAB, 0x3C, 0x12], 2, 1),
        [0xABC as f32, 0x123 as f32]
    );
    // Mono12p (PFNC, LSB first): 0xABC, 0x123 → BC, (A | 3<<4), 12.
    assert_eq!(
        unpack("Mono12p", &[0xBC, 0x3A, 0x12], 2, 1),
        [0xABC as f32, 0x123 as f32]
    );
    // Mono10Packed: 0x2AB, 0x155 → (0x2AB >> 2), (3 | 1<<4), (0x155 >> 2).
    assert_eq!(
        unpack("Mono10Packed", &[0xAA, 0x13, 0x55], 2, 1),
        [0x2AB as f32, 0x155 as f32]
    );
    // Mono10p: four samples in five bytes; 0x3FF, 0, 0, 0x3FF → FF, 03, 00, C0, FF.
    assert_eq!(
        unpack("Mono10p", &[0xFF, 0x03, 0x00, 0xC0, 0xFF], 4, 1),
        [1023.0, 0.0, 0.0, 1023.0]
    );
    // Mono16 and Mono12 (unpacked): little-endian words.
    assert_eq!(unpack("Mono16", &[0x34, 0x12], 1, 1), [4660.0]);
    assert_eq!(unpack("Mono12", &[0xFF, 0x0F], 1, 1), [4095.0]);
    assert_eq!(unpack("BayerRG8", &[7, 200], 2, 1), [7.0, 200.0]);
}

/// Sample `i` read bit by bit, as the layouts are written in the standards.
fn reference(f: PixelFormat, data: &[u8], i: usize) -> u16 {
    let bit = |k: usize| (data[k / 8] >> (k % 8)) & 1;
    match f.packing {
        Packing::Byte => u16::from(data[i]),
        Packing::Le16 => u16::from_le_bytes([data[2 * i], data[2 * i + 1]]),
        Packing::Lsb => (0..f.bits as usize)
            .map(|b| u16::from(bit(i * f.bits as usize + b)) << b)
            .sum(),
        Packing::GvPacked => {
            let lo = if f.bits == 12 { 4 } else { 2 };
            let t = 3 * (i / 2);
            let (high, low_at) = if i.is_multiple_of(2) {
                (t, 0)
            } else {
                (t + 2, 4)
            };
            let low = (0..lo)
                .map(|b| u16::from(bit(8 * (t + 1) + low_at + b)) << b)
                .sum::<u16>();
            (u16::from(data[high]) << lo) | low
        }
    }
}

#[test]
fn every_format_round_trips_and_matches_the_bit_by_bit_reference() {
    // 5×3: odd, so packed streams end mid-pair and mid-byte.
    let (w, h) = (5, 3);
    for &f in FORMATS {
        let max = (1u32 << f.bits) - 1;
        let mut codes: Vec<u16> = (0..w * h)
            .map(|i| ((i as u32).wrapping_mul(2_654_435_761) % (max + 1)) as u16)
            .collect();
        codes[0] = max as u16;
        codes[1] = 0;
        let mut data = Vec::new();
        f.pack(&codes, &mut data);
        assert_eq!(data.len(), f.bytes_for(w * h), "{f}");
        let got = unpack(f.name, &data, w, h);
        let want: Vec<f32> = codes.iter().map(|&c| f32::from(c)).collect();
        assert_eq!(got, want, "{f}: round trip");
        for i in 0..w * h {
            assert_eq!(
                reference(f, &data, i),
                codes[i],
                "{f}: sample {i} by the reference"
            );
        }
        assert_eq!(PixelFormat::from_code(f.code), Some(f), "{f}: code");
        assert_eq!(f.cfa.is_some(), f.name.starts_with("Bayer"), "{f}: mosaic");
    }
}

#[test]
fn a_short_buffer_is_an_error_naming_the_sizes() {
    let mut raw = RawFrame::default();
    let f = PixelFormat::from_name("Mono12Packed").unwrap();
    let e = f.unpack(&[0; 8], 4, 2, &mut raw).unwrap_err().to_string();
    assert!(
        e.contains("8 bytes") && e.contains("4x2") && e.contains("12"),
        "{e}"
    );
    assert!(PixelFormat::from_name("YUV422_8").is_none());
}
