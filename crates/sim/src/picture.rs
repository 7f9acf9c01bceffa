//! Pictures for people (not for the agent): a rendered RGB / depth / instance triple side
//! by side, and a top-down plan of a scene with markers. Pixels only; the binary writes
//! the PNG.

use crate::colour::colour_rgb;
use crate::render::{LABEL_NONE, LABEL_STRUCTURE, LabelImage, RgbdImage};
use crate::scene::Scene;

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

/// A distinct, stable colour for an instance label.
pub fn label_colour(label: u32) -> [u8; 3] {
    match label {
        LABEL_NONE => [0, 0, 0],
        LABEL_STRUCTURE => [90, 90, 90],
        l => {
            let h = l.wrapping_mul(2_654_435_761);
            [
                (h >> 24) as u8 | 0x40,
                (h >> 16) as u8 | 0x40,
                (h >> 8) as u8 | 0x40,
            ]
        }
    }
}

/// Depth to a grey ramp (near = bright), no-return black.
fn depth_colour(depth_m: f32, max_m: f32) -> [u8; 3] {
    if depth_m <= 0.0 {
        return [0, 0, 0];
    }
    let v = (255.0 * (1.0 - (depth_m / max_m).clamp(0.0, 1.0))) as u8;
    [v, v, v]
}

/// RGB, depth (0–`depth_max_m` as a grey ramp) and instance labels side by side.
pub fn frame_triple(image: &RgbdImage, labels: &LabelImage, depth_max_m: f32) -> Canvas {
    let (w, h) = (image.width, image.height);
    let gap = 4;
    let mut canvas = Canvas::new(3 * w + 2 * gap, h, [255, 255, 255]);
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            let rgb = [image.rgb[3 * i], image.rgb[3 * i + 1], image.rgb[3 * i + 2]];
            canvas.put(i64::from(u), i64::from(v), rgb);
            canvas.put(
                i64::from(u + w + gap),
                i64::from(v),
                depth_colour(image.depth_m[i], depth_max_m),
            );
            canvas.put(
                i64::from(u + 2 * (w + gap)),
                i64::from(v),
                label_colour(labels.labels[i]),
            );
        }
    }
    canvas
}

/// A dot on the plan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Marker {
    pub position_m: [f64; 2],
    pub colour: [u8; 3],
    pub radius_px: f64,
    /// Draw a heading tick of this yaw.
    pub yaw_rad: Option<f64>,
}

/// Maps world metres to plan pixels (y up in the world is up in the picture).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanView {
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
    pub px_per_m: f64,
}

impl PlanView {
    pub fn of(scene: &Scene, px_per_m: f64) -> Self {
        let (lo, hi) = scene.bounds_m();
        Self {
            min_m: [lo[0] - 0.5, lo[1] - 0.5],
            max_m: [hi[0] + 0.5, hi[1] + 0.5],
            px_per_m,
        }
    }

    pub fn size_px(&self) -> (u32, u32) {
        (
            ((self.max_m[0] - self.min_m[0]) * self.px_per_m).ceil() as u32,
            ((self.max_m[1] - self.min_m[1]) * self.px_per_m).ceil() as u32,
        )
    }

    pub fn to_px(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] - self.min_m[0]) * self.px_per_m,
            (self.max_m[1] - p[1]) * self.px_per_m,
        ]
    }

    pub fn to_world(&self, px: f64, py: f64) -> [f64; 2] {
        [
            self.min_m[0] + px / self.px_per_m,
            self.max_m[1] - py / self.px_per_m,
        ]
    }
}

/// Top-down plan: room floors, walls, object footprints (taller objects drawn last),
/// optional shading of cells `blocked(p)` says are not navigable, then the markers.
pub fn topdown(
    scene: &Scene,
    view: &PlanView,
    blocked: Option<&dyn Fn([f64; 2]) -> bool>,
    markers: &[Marker],
) -> Canvas {
    let (w, h) = view.size_px();
    let mut canvas = Canvas::new(w, h, [255, 255, 255]);
    let shade = |c: [u8; 3], k: f64| c.map(|v| (f64::from(v) * k) as u8);
    for py in 0..h {
        for px in 0..w {
            let p = view.to_world(f64::from(px) + 0.5, f64::from(py) + 0.5);
            let Some(room) = scene.room_at(p) else {
                continue;
            };
            let mut c = colour_rgb(&room.floor_colour).unwrap_or([200, 200, 200]);
            c = c.map(|v| ((u16::from(v) + 255) / 2) as u8);
            if blocked.is_some_and(|b| b(p)) {
                c = shade(c, 0.75);
            }
            canvas.put(i64::from(px), i64::from(py), c);
        }
    }
    let mut solids: Vec<(f64, [[f64; 2]; 4], [u8; 3])> = scene
        .objects
        .iter()
        .map(|o| {
            (
                o.shape.z_max_m(),
                o.shape.footprint_corners(),
                colour_rgb(&o.attributes.colour).unwrap_or([128; 3]),
            )
        })
        .collect();
    solids.extend(scene.walls.iter().map(|wl| {
        // Lintels over doors are drawn light so that doorways show.
        let c = if wl.shape.z_min_m() > 0.5 {
            [200, 200, 200]
        } else {
            [40, 40, 40]
        };
        (
            if wl.shape.z_min_m() > 0.5 { 9.0 } else { 10.0 },
            wl.shape.footprint_corners(),
            c,
        )
    }));
    solids.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, corners, c) in &solids {
        fill_polygon(&mut canvas, view, corners, *c);
        for k in 0..4 {
            canvas.line(
                view.to_px(corners[k]),
                view.to_px(corners[(k + 1) % 4]),
                shade(*c, 0.5),
            );
        }
    }
    for m in markers {
        let p = view.to_px(m.position_m);
        canvas.disc(p[0], p[1], m.radius_px + 1.0, [0, 0, 0]);
        canvas.disc(p[0], p[1], m.radius_px, m.colour);
        if let Some(yaw) = m.yaw_rad {
            let tip = view.to_px([
                m.position_m[0] + 0.5 * yaw.cos(),
                m.position_m[1] + 0.5 * yaw.sin(),
            ]);
            canvas.line(p, tip, [0, 0, 0]);
        }
    }
    canvas
}

fn fill_polygon(canvas: &mut Canvas, view: &PlanView, corners: &[[f64; 2]; 4], c: [u8; 3]) {
    let px: Vec<[f64; 2]> = corners.iter().map(|p| view.to_px(*p)).collect();
    let (x0, x1) = px
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[0]), b.max(p[0]))
        });
    let (y0, y1) = px
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[1]), b.max(p[1]))
        });
    for y in y0.floor() as i64..=y1.ceil() as i64 {
        for x in x0.floor() as i64..=x1.ceil() as i64 {
            let q = [x as f64 + 0.5, y as f64 + 0.5];
            // Convex polygon: inside if on the same side of every edge.
            let mut sign = 0.0;
            let mut inside = true;
            for k in 0..4 {
                let (a, b) = (px[k], px[(k + 1) % 4]);
                let cross = (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]);
                if cross.abs() < 1e-12 {
                    continue;
                }
                if sign == 0.0 {
                    sign = cross.signum();
                } else if cross.signum() != sign {
                    inside = false;
                    break;
                }
            }
            if inside {
                canvas.put(x, y, c);
            }
        }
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
