//! Pictures for people (not for the agent): a rendered RGB / depth / instance triple side
//! by side, and a top-down plan of a scene with markers. Pixels only; the binary writes
//! the PNG (`cgfm_picture::write_png`).

use crate::colour::colour_rgb;
use crate::render::{LABEL_NONE, LABEL_STRUCTURE, LabelImage, RgbdImage};
use crate::scene::Scene;

// The canvas lives in cgfm-picture (the robot stages draw maps without the simulator);
// re-exported so that the simulator's pictures keep one import path.
pub use cgfm_picture::{Canvas, GLYPH_ADVANCE_PX, GLYPH_HEIGHT_PX, text_width_px};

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
