//! `cgfm replay FILE --picture OUT.png`: a top view of what a viewer shows at the end of
//! a recording, drawn from the recording's own viewer channels (cgfm_record::glance):
//! the map, the semantic field over it, the scene-graph nodes with their labels and
//! edges, the route's destination and the robot's path.

use std::path::Path;

use anyhow::Context;
use cgfm_picture::{Canvas, GLYPH_HEIGHT_PX, write_png};
use cgfm_record::{Glance, GlanceGrid, GlanceShape};

const PX_PER_CELL: u32 = 4;
const UNKNOWN: [u8; 3] = [200, 200, 200];
const FREE: [u8; 3] = [250, 250, 250];
const OBSTACLE: [u8; 3] = [60, 60, 60];
const NODE: [u8; 3] = [30, 150, 70];
const REJECTED: [u8; 3] = [120, 120, 120];
const EDGE: [u8; 3] = [236, 214, 140];
const PATH: [u8; 3] = [40, 90, 220];
const DESTINATION: [u8; 3] = [220, 40, 200];

/// World metres → picture pixels over the map's extent (y up in the world, down in the
/// picture).
struct Frame {
    origin_m: [f64; 2],
    cell_m: f64,
    rows: u32,
}

impl Frame {
    fn px(&self, [x, y]: [f64; 2]) -> [f64; 2] {
        let scale = f64::from(PX_PER_CELL) / self.cell_m;
        [
            (x - self.origin_m[0]) * scale,
            f64::from(self.rows * PX_PER_CELL) - (y - self.origin_m[1]) * scale,
        ]
    }
}

fn cells(canvas: &mut Canvas, grid: &GlanceGrid, colour: impl Fn(usize, f32) -> Option<[u8; 3]>) {
    for row in 0..grid.rows {
        for column in 0..grid.columns {
            let index = (row * grid.columns + column) as usize;
            if let Some(c) = colour(index, grid.values[index]) {
                let y = (grid.rows - 1 - row) * PX_PER_CELL;
                canvas.fill_rect(
                    i64::from(column * PX_PER_CELL),
                    i64::from(y),
                    PX_PER_CELL,
                    PX_PER_CELL,
                    c,
                );
            }
        }
    }
}

/// Cells kept around the known part of the map.
const MARGIN_CELLS: u32 = 10;

/// The columns and rows `[c0, c1) × [r0, r1)` of `grid`, as a grid of its own.
fn crop(grid: &GlanceGrid, [c0, r0, c1, r1]: [u32; 4]) -> GlanceGrid {
    let mut values = Vec::with_capacity(((c1 - c0) * (r1 - r0)) as usize);
    for row in r0..r1 {
        let start = (row * grid.columns) as usize;
        values.extend_from_slice(&grid.values[start + c0 as usize..start + c1 as usize]);
    }
    GlanceGrid {
        origin_m: [
            grid.origin_m[0] + f64::from(c0) * grid.cell_m,
            grid.origin_m[1] + f64::from(r0) * grid.cell_m,
        ],
        cell_m: grid.cell_m,
        columns: c1 - c0,
        rows: r1 - r0,
        values,
    }
}

/// The known cells' bounding box with a margin, `[c0, r0, c1, r1)`; the whole grid
/// when nothing is known.
fn known_box(map: &GlanceGrid) -> [u32; 4] {
    let mut bounds: Option<[u32; 4]> = None;
    for row in 0..map.rows {
        for column in 0..map.columns {
            if map.values[(row * map.columns + column) as usize] as u8 != 0 {
                let b = bounds.get_or_insert([column, row, column + 1, row + 1]);
                *b = [
                    b[0].min(column),
                    b[1].min(row),
                    b[2].max(column + 1),
                    b[3].max(row + 1),
                ];
            }
        }
    }
    bounds.map_or([0, 0, map.columns, map.rows], |[c0, r0, c1, r1]| {
        [
            c0.saturating_sub(MARGIN_CELLS),
            r0.saturating_sub(MARGIN_CELLS),
            (c1 + MARGIN_CELLS).min(map.columns),
            (r1 + MARGIN_CELLS).min(map.rows),
        ]
    })
}

/// Draws `glance` and writes it to `out`; what it drew, for the terminal.
pub fn draw(glance: &Glance, out: &Path) -> anyhow::Result<String> {
    let full = glance
        .map
        .as_ref()
        .context("the recording has no viewer/map message (was map/occupancy recorded?)")?;
    let window = known_box(full);
    let map = &crop(full, window);
    let frame = Frame {
        origin_m: map.origin_m,
        cell_m: map.cell_m,
        rows: map.rows,
    };
    let mut canvas = Canvas::new(
        map.columns * PX_PER_CELL,
        map.rows * PX_PER_CELL + 2 * GLYPH_HEIGHT_PX + 8,
        [255, 255, 255],
    );
    cells(&mut canvas, map, |_, state| {
        Some(match state as u8 {
            1 => FREE,
            2 => OBSTACLE,
            _ => UNKNOWN,
        })
    });
    // The field over the free cells, red by S / max S, where the field's grid matches
    // the map's (the field follows the map's grid; an older one is left out).
    if let Some(field) = &glance.field
        && field.columns == full.columns
        && field.rows == full.rows
    {
        let field = &crop(field, window);
        let peak = field.values.iter().copied().fold(0.0_f32, f32::max);
        if peak > 0.0 {
            cells(&mut canvas, field, |index, s| {
                let free = map.values.get(index).is_some_and(|v| *v as u8 == 1);
                let t = (s / peak).clamp(0.0, 1.0);
                (free && t > 0.05).then(|| {
                    let fade = |white: f32, red: f32| (white + (red - white) * t).round() as u8;
                    [fade(250.0, 230.0), fade(250.0, 60.0), fade(250.0, 40.0)]
                })
            });
        }
    }
    let (mut nodes, mut edges) = (0, 0);
    for shape in glance.scene.values() {
        if let GlanceShape::Edge { a_m, b_m } = shape {
            canvas.line(frame.px(*a_m), frame.px(*b_m), EDGE);
            edges += 1;
        }
    }
    for pair in glance.path_m.windows(2) {
        canvas.line(frame.px(pair[0]), frame.px(pair[1]), PATH);
    }
    for shape in glance.scene.values() {
        match shape {
            GlanceShape::Node {
                centre_m,
                size_m,
                label,
                rejected,
            } => {
                let [x0, y0] =
                    frame.px([centre_m[0] - size_m[0] / 2.0, centre_m[1] + size_m[1] / 2.0]);
                let [x1, y1] =
                    frame.px([centre_m[0] + size_m[0] / 2.0, centre_m[1] - size_m[1] / 2.0]);
                let colour = if *rejected { REJECTED } else { NODE };
                for (a, b) in [
                    ([x0, y0], [x1, y0]),
                    ([x1, y0], [x1, y1]),
                    ([x1, y1], [x0, y1]),
                    ([x0, y1], [x0, y0]),
                ] {
                    canvas.line(a, b, colour);
                }
                let category = label.split(" #").next().unwrap_or(label);
                canvas.text(x0 as i64, y0 as i64 - 7, category, colour, 1);
                nodes += 1;
            }
            GlanceShape::Destination { centre_m } => {
                let [x, y] = frame.px(*centre_m);
                canvas.disc(x, y, 5.0, DESTINATION);
            }
            GlanceShape::Edge { .. } => {}
        }
    }
    if let (Some(first), Some(last)) = (glance.path_m.first(), glance.path_m.last()) {
        let [x, y] = frame.px(*first);
        canvas.disc(x, y, 4.0, [0, 0, 0]);
        let [x, y] = frame.px(*last);
        canvas.disc(x, y, 4.0, PATH);
    }
    let legend_y = i64::from(map.rows * PX_PER_CELL) + 4;
    let mut x = 4;
    for (text, colour) in [
        ("node", NODE),
        ("rejected", REJECTED),
        ("edge", EDGE),
        ("path (black: start)", PATH),
        ("destination", DESTINATION),
        ("field: red", [230, 60, 40]),
    ] {
        canvas.fill_rect(x, legend_y, 8, 8, colour);
        canvas.text(x + 11, legend_y + 1, text, [0, 0, 0], 1);
        x += 11 + cgfm_picture::text_width_px(text, 1) as i64 + 12;
    }
    write_png(out, &canvas).with_context(|| format!("writing {}", out.display()))?;
    Ok(format!(
        "{}: map {}×{} cells at {} m (drawn: the known {}×{}), field {}, {nodes} nodes, {edges} edges, path of {} poses, {} log lines",
        out.display(),
        full.columns,
        full.rows,
        map.cell_m,
        map.columns,
        map.rows,
        if glance.field.is_some() {
            "drawn"
        } else {
            "none"
        },
        glance.path_m.len(),
        glance.log.len()
    ))
}
