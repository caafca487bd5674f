//! Text labels on comparison panels: a 5×7 bitmap font (capitals, digits, a few signs) drawn in
//! white on a dark strip at the top of an image, scaled for the PNG's exposure.

use crate::image::Image;

/// Rows of a glyph, 5 bits each (bit 4 = leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c {
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [30, 17, 17, 17, 17, 17, 30],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        _ => [0; 7],
    }
}

/// A copy of `img` with `text` (upper-cased) in the top-left corner, white at the PNG exposure
/// `exposure` (the factor the PNG writer multiplies by), on a dark strip. Glyphs scale with the
/// image width (1 pixel per font pixel below 200 pixels wide, 2 above); text past the right edge
/// is cut.
#[must_use]
pub fn labelled(img: &Image, text: &str, exposure: f32) -> Image {
    let mut out = img.clone();
    let s = if img.width >= 200 { 2 } else { 1 };
    let white = 1.0 / exposure.max(1e-30);
    let strip = (9 * s).min(img.height);
    for y in 0..strip {
        for x in 0..img.width {
            let p = &mut out.data[y * img.width + x];
            for v in p.iter_mut() {
                *v *= 0.2;
            }
        }
    }
    for (i, ch) in text.to_uppercase().chars().enumerate() {
        let g = glyph(ch);
        let x0 = s + i * 6 * s;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (1 << (4 - col)) == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        let (x, y) = (x0 + col * s + dx, s + row * s + dy);
                        if x < img.width && y < img.height {
                            out.data[y * img.width + x] = [white; 3];
                        }
                    }
                }
            }
        }
    }
    out
}
