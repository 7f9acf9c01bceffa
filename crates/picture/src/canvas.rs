//! An RGB canvas with the few drawing primitives the pictures need (points, discs,
//! lines, rectangles) and a 3 × 5 bitmap font for legends.

/// An RGB u8 picture, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Canvas {
    pub fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        let mut rgb = Vec::with_capacity(3 * width as usize * height as usize);
        for _ in 0..width as usize * height as usize {
            rgb.extend_from_slice(&background);
        }
        Self { width, height, rgb }
    }

    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0
            && y >= 0
            && (x as u64) < u64::from(self.width)
            && (y as u64) < u64::from(self.height)
        {
            let i = 3 * (y as usize * self.width as usize + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn disc(&mut self, cx: f64, cy: f64, radius_px: f64, c: [u8; 3]) {
        let r = radius_px.ceil() as i64;
        for dy in -r..=r {
            for dx in -r..=r {
                if ((dx * dx + dy * dy) as f64) <= radius_px * radius_px {
                    self.put(cx.round() as i64 + dx, cy.round() as i64 + dy, c);
                }
            }
        }
    }

    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
        let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.put(
                (a[0] + t * (b[0] - a[0])).round() as i64,
                (a[1] + t * (b[1] - a[1])).round() as i64,
                c,
            );
        }
    }
}

/// Glyph cell of [`Canvas::text`] at scale 1: 3 × 5 pixels drawn, 4 × 6 with spacing.
pub const GLYPH_ADVANCE_PX: u32 = 4;
pub const GLYPH_HEIGHT_PX: u32 = 5;

impl Canvas {
    /// Fills the rectangle with top-left corner (x, y) and the given size.
    pub fn fill_rect(&mut self, x: i64, y: i64, width: u32, height: u32, c: [u8; 3]) {
        for dy in 0..i64::from(height) {
            for dx in 0..i64::from(width) {
                self.put(x + dx, y + dy, c);
            }
        }
    }

    /// Writes `text` with its top-left corner at (x, y) in a 3 × 5 pixel font, each font
    /// pixel `scale` × `scale` pixels. Upper case only (lower case is drawn as upper
    /// case); characters without a glyph are blank. Pictures need a legend, not
    /// typography: a few bytes of font instead of a text-rendering dependency.
    pub fn text(&mut self, x: i64, y: i64, text: &str, c: [u8; 3], scale: u32) {
        let scale = i64::from(scale.max(1));
        for (k, ch) in text.chars().enumerate() {
            let left = x + k as i64 * i64::from(GLYPH_ADVANCE_PX) * scale;
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                self.put(left + col * scale + dx, y + row as i64 * scale + dy, c);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Width in pixels [`Canvas::text`] takes for `text` at `scale` (including the spacing
/// after the last character).
pub fn text_width_px(text: &str, scale: u32) -> u32 {
    text.chars().count() as u32 * GLYPH_ADVANCE_PX * scale.max(1)
}

/// 3 × 5 glyphs, one row per entry, bit 2 the left column.
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        ',' => [0, 0, 0, 2, 4],
        ':' => [0, 2, 0, 2, 0],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        '_' => [0, 0, 0, 0, 7],
        '/' => [1, 1, 2, 4, 4],
        '|' => [2, 2, 2, 2, 2],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        '%' => [5, 1, 2, 4, 5],
        '\'' => [2, 2, 0, 0, 0],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [7, 4, 4, 4, 7],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [7, 4, 5, 5, 7],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 7],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [7, 5, 5, 5, 7],
        'P' => [7, 5, 7, 4, 4],
        'Q' => [7, 5, 5, 7, 1],
        'R' => [6, 5, 6, 5, 5],
        'S' => [7, 4, 7, 1, 7],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        _ => [0; 5],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_draws_glyphs_left_to_right_at_scale() {
        let mut canvas = Canvas::new(20, 12, [255, 255, 255]);
        canvas.text(1, 1, "l1", [0, 0, 0], 2);
        let at = |x: u32, y: u32| {
            let i = 3 * (y * canvas.width + x) as usize;
            [canvas.rgb[i], canvas.rgb[i + 1], canvas.rgb[i + 2]]
        };
        // 'L': left column set in every row, bottom row full; at scale 2 each font pixel
        // is 2 × 2.
        assert_eq!(at(1, 1), [0, 0, 0]);
        assert_eq!(at(2, 10), [0, 0, 0]);
        assert_eq!(at(6, 10), [0, 0, 0]);
        assert_eq!(at(3, 1), [255, 255, 255]);
        // '1' starts one advance (4 × 2 px) later; its top row is the middle pixel.
        assert_eq!(at(9, 1), [255, 255, 255]);
        assert_eq!(at(11, 1), [0, 0, 0]);
        assert_eq!(text_width_px("l1", 2), 16);
        // Unknown characters are blank, and drawing off the canvas is clipped.
        canvas.text(-100, -100, "~x", [0, 0, 0], 3);
    }
}
