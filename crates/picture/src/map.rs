//! Per-subtask pictures: occupancy, the field heatmap, graph nodes by state, the
//! trajectory with its start and end, and (evaluation only) the goal's true instances
//! and viewpoints, on one RGB [`Canvas`], north (+y) up, with a
//! legend strip below the map so that a picture explains itself. Pixels only; the caller
//! encodes and writes the PNG.

use cgfm_core::field::{GoalQuery, SemanticField, relevance};
use cgfm_core::graph::{SceneGraph, VerificationOutcome};
use cgfm_core::grid::{CellIndex, CellState, OccupancyGrid};

use crate::canvas::{Canvas, GLYPH_HEIGHT_PX, text_width_px};

/// A node as drawn: position, relevance to the goal, and its verification state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeMark {
    pub x_m: f64,
    pub y_m: f64,
    pub relevance: f32,
    /// Finally rejected (No-Confirmed) for this goal.
    pub rejected: bool,
    /// Verified as this goal (Yes).
    pub verified: bool,
}

/// What one picture shows.
#[derive(Clone, Copy, Debug)]
pub struct SubtaskScene<'a> {
    pub grid: &'a OccupancyGrid,
    /// S(x|q) per grid cell (same layout as the grid), if available.
    pub field: Option<&'a [f32]>,
    pub nodes: &'a [NodeMark],
    /// Robot positions (x, y) in metres, in order.
    pub trajectory: &'a [[f64; 2]],
    /// Where the goal could be reached from (evaluation only, never given to the agent).
    pub goal_points: &'a [[f64; 2]],
    /// Footprint corners of the goal's true instances (evaluation only).
    pub goal_boxes: &'a [[[f64; 2]; 4]],
}

/// The colours of everything drawn (the legend shows the same ones).
pub mod colours {
    pub const UNKNOWN: [u8; 3] = [150, 150, 150];
    pub const FREE: [u8; 3] = [245, 245, 240];
    pub const OBSTACLE: [u8; 3] = [40, 40, 40];
    pub const FIELD: [u8; 3] = [230, 80, 0];
    pub const TRAJECTORY: [u8; 3] = [20, 90, 230];
    pub const START: [u8; 3] = [0, 210, 230];
    pub const END: [u8; 3] = [220, 0, 0];
    pub const NODE_RELEVANT: [u8; 3] = [0, 170, 60];
    pub const NODE_REJECTED: [u8; 3] = [0, 0, 0];
    pub const NODE_VERIFIED: [u8; 3] = [255, 190, 0];
    pub const NODE_OTHER: [u8; 3] = [120, 120, 200];
    pub const GOAL_VIEWPOINT: [u8; 3] = [200, 0, 200];
    pub const GOAL_OBJECT: [u8; 3] = [120, 0, 150];
    /// Ring around node and start/end dots, so that black dots show on obstacles.
    pub const RING: [u8; 3] = [255, 255, 255];
    pub const LEGEND_BACKGROUND: [u8; 3] = [255, 255, 255];
    pub const LEGEND_TEXT: [u8; 3] = [0, 0, 0];
}

/// Legend text scale (3 × 5 font pixels → 6 × 10 px glyphs).
const LEGEND_SCALE: u32 = 2;
const LEGEND_ROW_PX: u32 = 16;
const LEGEND_MARGIN_PX: u32 = 6;
const SWATCH_PX: u32 = 10;
/// The canvas is at least this wide, so that a small early map still gets a readable
/// legend of a few rows.
pub const MIN_WIDTH_PX: u32 = 360;

fn blend(base: [u8; 3], over: [u8; 3], alpha: f32) -> [u8; 3] {
    let a = alpha.clamp(0.0, 1.0);
    let mix = |x: u8, y: u8| (f32::from(x) * (1.0 - a) + f32::from(y) * a).round() as u8;
    [
        mix(base[0], over[0]),
        mix(base[1], over[1]),
        mix(base[2], over[2]),
    ]
}

/// How a legend entry's swatch is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Swatch {
    Fill([u8; 3]),
    Dot([u8; 3]),
    Line([u8; 3]),
    Outline([u8; 3]),
}

/// The legend's entries for this scene: always the map and marker colours, the field and
/// the goal's ground truth only when drawn.
fn legend_entries(scene: &SubtaskScene<'_>) -> Vec<(Swatch, &'static str)> {
    use colours::*;
    let mut entries = vec![
        (Swatch::Fill(UNKNOWN), "unknown"),
        (Swatch::Fill(FREE), "free"),
        (Swatch::Fill(OBSTACLE), "obstacle"),
    ];
    if scene.field.is_some() {
        entries.push((Swatch::Fill(blend(FREE, FIELD, 0.7)), "field S(x|q)"));
    }
    entries.extend([
        (Swatch::Line(TRAJECTORY), "trajectory"),
        (Swatch::Dot(START), "start"),
        (Swatch::Dot(END), "end"),
        (Swatch::Dot(NODE_RELEVANT), "node relevant"),
        (Swatch::Dot(NODE_VERIFIED), "node verified"),
        (Swatch::Dot(NODE_REJECTED), "node rejected"),
        (Swatch::Dot(NODE_OTHER), "node other"),
    ]);
    if !scene.goal_boxes.is_empty() {
        entries.push((Swatch::Outline(GOAL_OBJECT), "goal object"));
    }
    if !scene.goal_points.is_empty() {
        entries.push((Swatch::Dot(GOAL_VIEWPOINT), "goal viewpoints"));
    }
    entries
}

fn entry_width_px(label: &str) -> u32 {
    SWATCH_PX + 4 + text_width_px(label, LEGEND_SCALE) + 10
}

/// Top-left corners of the entries laid out in rows of `width` pixels, and the strip's
/// height.
fn legend_layout(entries: &[(Swatch, &str)], width: u32) -> (Vec<(u32, u32)>, u32) {
    let mut positions = Vec::with_capacity(entries.len());
    let (mut x, mut y) = (LEGEND_MARGIN_PX, LEGEND_MARGIN_PX);
    for (_, label) in entries {
        let w = entry_width_px(label);
        if x > LEGEND_MARGIN_PX && x + w > width.saturating_sub(LEGEND_MARGIN_PX) {
            x = LEGEND_MARGIN_PX;
            y += LEGEND_ROW_PX;
        }
        positions.push((x, y));
        x += w;
    }
    (positions, y + LEGEND_ROW_PX + LEGEND_MARGIN_PX)
}

fn draw_legend(image: &mut Canvas, top: u32, entries: &[(Swatch, &str)]) {
    let (positions, height) = legend_layout(entries, image.width);
    image.fill_rect(
        0,
        i64::from(top),
        image.width,
        height,
        colours::LEGEND_BACKGROUND,
    );
    for ((swatch, label), (x, y)) in entries.iter().zip(positions) {
        let (x, y) = (i64::from(x), i64::from(top + y));
        let s = i64::from(SWATCH_PX);
        match *swatch {
            Swatch::Fill(c) => {
                image.fill_rect(x, y, SWATCH_PX, SWATCH_PX, [0, 0, 0]);
                image.fill_rect(x + 1, y + 1, SWATCH_PX - 2, SWATCH_PX - 2, c);
            }
            Swatch::Dot(c) => {
                let centre = (x as f64 + s as f64 / 2.0, y as f64 + s as f64 / 2.0);
                image.disc(centre.0, centre.1, s as f64 / 2.0, [60, 60, 60]);
                image.disc(centre.0, centre.1, s as f64 / 2.0 - 1.5, c);
            }
            Swatch::Line(c) => {
                for dy in 0..2 {
                    image.line(
                        [x as f64, (y + s / 2 - 1 + dy) as f64],
                        [(x + s - 1) as f64, (y + s / 2 - 1 + dy) as f64],
                        c,
                    );
                }
            }
            Swatch::Outline(c) => outline(
                image,
                &[
                    [x as f64, y as f64],
                    [(x + s - 1) as f64, y as f64],
                    [(x + s - 1) as f64, (y + s - 1) as f64],
                    [x as f64, (y + s - 1) as f64],
                ],
                c,
            ),
        }
        let text_y = y + (s - i64::from(GLYPH_HEIGHT_PX * LEGEND_SCALE)) / 2;
        image.text(x + s + 4, text_y, label, colours::LEGEND_TEXT, LEGEND_SCALE);
    }
}

/// A closed polygon two pixels thick.
fn outline(image: &mut Canvas, corners: &[[f64; 2]], c: [u8; 3]) {
    for k in 0..corners.len() {
        let (a, b) = (corners[k], corners[(k + 1) % corners.len()]);
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)] {
            image.line([a[0] + dx, a[1] + dy], [b[0] + dx, b[1] + dy], c);
        }
    }
}

/// Draws the scene at `px_per_cell` pixels per grid cell, the legend below it.
pub fn draw_subtask(scene: &SubtaskScene<'_>, px_per_cell: u32) -> Canvas {
    use colours::*;
    let grid = scene.grid;
    let scale = px_per_cell.max(1);
    let (map_w, map_h) = (grid.width() * scale, grid.height() * scale);
    let width = map_w.max(MIN_WIDTH_PX);
    let entries = legend_entries(scene);
    let (_, legend_h) = legend_layout(&entries, width);
    let mut image = Canvas::new(width, map_h + legend_h, LEGEND_BACKGROUND);
    let field_max = scene
        .field
        .filter(|f| f.len() == grid.len())
        .map(|f| {
            f.iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0f32, f32::max)
        })
        .unwrap_or(0.0);
    for row in 0..grid.height() {
        for col in 0..grid.width() {
            let cell = CellIndex::new(col, row);
            let index = grid.index(cell);
            let mut colour = match grid.state_at_index(index) {
                CellState::Unknown => UNKNOWN,
                CellState::Free => FREE,
                CellState::Obstacle => OBSTACLE,
            };
            if let Some(field) = scene.field.filter(|f| f.len() == grid.len())
                && field_max > 0.0
                && field[index] > 0.0
            {
                colour = blend(colour, FIELD, 0.15 + 0.75 * field[index] / field_max);
            }
            let y0 = (grid.height() - 1 - row) * scale;
            for dy in 0..scale {
                for dx in 0..scale {
                    image.put(i64::from(col * scale + dx), i64::from(y0 + dy), colour);
                }
            }
        }
    }
    let to_px = |p: [f64; 2]| -> [f64; 2] {
        let res = grid.resolution_m();
        let fx = (p[0] - grid.origin_x_m()) / res;
        let fy = (p[1] - grid.origin_y_m()) / res;
        [
            fx * f64::from(scale),
            (f64::from(grid.height()) - fy) * f64::from(scale),
        ]
    };
    let r = f64::from(scale) * 2.5;
    for goal in scene.goal_points {
        let p = to_px(*goal);
        image.disc(p[0], p[1], r * 0.6, GOAL_VIEWPOINT);
    }
    for pair in scene.trajectory.windows(2) {
        image.line(to_px(pair[0]), to_px(pair[1]), TRAJECTORY);
    }
    for node in scene.nodes {
        let p = to_px([node.x_m, node.y_m]);
        let colour = if node.verified {
            NODE_VERIFIED
        } else if node.rejected {
            NODE_REJECTED
        } else if node.relevance > 0.0 {
            NODE_RELEVANT
        } else {
            NODE_OTHER
        };
        image.disc(p[0], p[1], r + 1.0, RING);
        image.disc(p[0], p[1], r, colour);
    }
    // Verified nodes again, larger and on top: the one node that ended the subtask.
    for node in scene.nodes.iter().filter(|n| n.verified) {
        let p = to_px([node.x_m, node.y_m]);
        image.disc(p[0], p[1], r * 1.5 + 1.0, [0, 0, 0]);
        image.disc(p[0], p[1], r * 1.5, NODE_VERIFIED);
    }
    // Over the nodes: the nodes fused onto a goal object would otherwise hide it.
    for corners in scene.goal_boxes {
        let px: Vec<[f64; 2]> = corners.iter().map(|p| to_px(*p)).collect();
        outline(&mut image, &px, GOAL_OBJECT);
    }
    if let (Some(first), Some(last)) = (scene.trajectory.first(), scene.trajectory.last()) {
        for (point, colour) in [(first, START), (last, END)] {
            let p = to_px(*point);
            image.disc(p[0], p[1], r * 1.2 + 1.5, [0, 0, 0]);
            image.disc(p[0], p[1], r * 1.2, colour);
        }
    }
    // The legend last: nothing drawn near the map's lower edge may spill into it.
    draw_legend(&mut image, map_h, &entries);
    image
}

/// A subtask picture from what a stage of the process graph holds: the graph, grid and
/// field, the query of the current goal, the trajectory and the goal's viewpoints.
pub fn draw_world(
    graph: &SceneGraph,
    grid: Option<&OccupancyGrid>,
    field: Option<&SemanticField>,
    query: Option<&GoalQuery>,
    trajectory: &[[f64; 2]],
    goal_points: &[[f64; 2]],
) -> Canvas {
    draw_world_with_goals(graph, grid, field, query, trajectory, goal_points, &[])
}

/// [`draw_world`] with the footprints of the goal's true instances outlined.
pub fn draw_world_with_goals(
    graph: &SceneGraph,
    grid: Option<&OccupancyGrid>,
    field: Option<&SemanticField>,
    query: Option<&GoalQuery>,
    trajectory: &[[f64; 2]],
    goal_points: &[[f64; 2]],
    goal_boxes: &[[[f64; 2]; 4]],
) -> Canvas {
    let nodes = node_marks(graph, query);
    draw_marks(grid, field, &nodes, trajectory, goal_points, goal_boxes)
}

/// The graph's nodes as drawn, in the graph's order, with the states its verification
/// records hold for the query's goal.
pub fn node_marks(graph: &SceneGraph, query: Option<&GoalQuery>) -> Vec<NodeMark> {
    graph
        .nodes()
        .map(|n| NodeMark {
            x_m: n.position_m.x,
            y_m: n.position_m.y,
            relevance: query.map_or(0.0, |q| relevance(n, q)),
            rejected: query.is_some_and(|q| n.is_rejected_for(q.goal)),
            verified: query.is_some_and(|q| {
                n.verification
                    .get(&q.goal)
                    .is_some_and(|v| v.outcome == VerificationOutcome::Yes)
            }),
        })
        .collect()
}

/// The subtask picture of given node marks; a 1 × 1 grey canvas before the first grid.
pub fn draw_marks(
    grid: Option<&OccupancyGrid>,
    field: Option<&SemanticField>,
    nodes: &[NodeMark],
    trajectory: &[[f64; 2]],
    goal_points: &[[f64; 2]],
    goal_boxes: &[[[f64; 2]; 4]],
) -> Canvas {
    match grid {
        Some(grid) => {
            let field = field
                .filter(|f| f.dimensions() == Some((grid.width(), grid.height())))
                .map(|f| f.values());
            draw_subtask(
                &SubtaskScene {
                    grid,
                    field,
                    nodes,
                    trajectory,
                    goal_points,
                    goal_boxes,
                },
                2,
            )
        }
        None => Canvas::new(1, 1, colours::UNKNOWN),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(image: &Canvas, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y * image.width + x) as usize;
        [image.rgb[i], image.rgb[i + 1], image.rgb[i + 2]]
    }

    fn count(image: &Canvas, rows: std::ops::Range<u32>, colour: [u8; 3]) -> usize {
        rows.flat_map(|y| (0..image.width).map(move |x| (x, y)))
            .filter(|&(x, y)| pixel(image, x, y) == colour)
            .count()
    }

    #[test]
    fn draws_cells_north_up_with_a_legend_below() {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 0.5, 4, 2).expect("grid");
        grid.set(CellIndex::new(0, 0), CellState::Obstacle)
            .expect("set");
        let scene = SubtaskScene {
            grid: &grid,
            field: None,
            nodes: &[],
            trajectory: &[],
            goal_points: &[],
            goal_boxes: &[],
        };
        let image = draw_subtask(&scene, 1);
        assert_eq!(image.width, MIN_WIDTH_PX);
        assert!(image.height > 2 + LEGEND_ROW_PX, "{}", image.height);
        // Row 0 (lowest y) is the bottom map row.
        assert_eq!(pixel(&image, 0, 1), colours::OBSTACLE);
        assert_eq!(pixel(&image, 0, 0), colours::UNKNOWN);
        // The legend shows the node states, with text, but no field or goal entries
        // when there are none.
        let legend = 2..image.height;
        for c in [
            colours::NODE_VERIFIED,
            colours::NODE_RELEVANT,
            colours::NODE_OTHER,
            colours::START,
            colours::END,
        ] {
            assert!(count(&image, legend.clone(), c) > 0, "{c:?}");
        }
        assert!(count(&image, legend.clone(), colours::LEGEND_TEXT) > 100);
        assert_eq!(count(&image, legend.clone(), colours::GOAL_OBJECT), 0);
        assert_eq!(count(&image, legend, colours::GOAL_VIEWPOINT), 0);
    }

    #[test]
    fn nodes_by_state_markers_and_goal_boxes() {
        // 20 m × 10 m at 0.1 m, all free, 1 px per cell: world (x, y) → pixel
        // (10 x, 100 − 10 y).
        let mut grid = OccupancyGrid::new(0.0, 0.0, 0.1, 200, 100).expect("grid");
        for row in 0..100 {
            for col in 0..200 {
                grid.set(CellIndex::new(col, row), CellState::Free)
                    .expect("set");
            }
        }
        let node = |x_m: f64, relevance: f32, rejected: bool, verified: bool| NodeMark {
            x_m,
            y_m: 5.0,
            relevance,
            rejected,
            verified,
        };
        let nodes = [
            node(2.0, 0.4, false, false),
            node(4.0, 0.4, true, false),
            node(6.0, 0.4, false, true),
            node(8.0, 0.0, false, false),
        ];
        let goal_boxes = [[[14.0, 2.0], [16.0, 2.0], [16.0, 3.0], [14.0, 3.0]]];
        let scene = SubtaskScene {
            grid: &grid,
            field: None,
            nodes: &nodes,
            trajectory: &[[1.0, 1.0], [10.0, 1.0], [18.0, 8.0]],
            goal_points: &[[15.0, 4.0]],
            goal_boxes: &goal_boxes,
        };
        let image = draw_subtask(&scene, 1);
        assert_eq!(image.width, 360);
        assert_eq!(pixel(&image, 20, 50), colours::NODE_RELEVANT);
        assert_eq!(pixel(&image, 40, 50), colours::NODE_REJECTED);
        assert_eq!(pixel(&image, 60, 50), colours::NODE_VERIFIED);
        assert_eq!(pixel(&image, 80, 50), colours::NODE_OTHER);
        assert_eq!(pixel(&image, 10, 90), colours::START);
        assert_eq!(pixel(&image, 180, 20), colours::END);
        assert_eq!(pixel(&image, 50, 90), colours::TRAJECTORY);
        assert_eq!(pixel(&image, 150, 60), colours::GOAL_VIEWPOINT);
        // The box's outline, not its inside.
        assert_eq!(pixel(&image, 150, 80), colours::GOAL_OBJECT);
        assert_eq!(pixel(&image, 150, 75), colours::FREE);
        let legend = 100..image.height;
        assert!(count(&image, legend.clone(), colours::GOAL_OBJECT) > 0);
        assert!(count(&image, legend, colours::GOAL_VIEWPOINT) > 0);
    }

    #[test]
    fn the_legend_wraps_into_more_rows_on_a_narrow_canvas() {
        let entries = [(Swatch::Fill([0; 3]), "a long legend label"); 6];
        let (_, wide) = legend_layout(&entries, 2000);
        let (positions, narrow) = legend_layout(&entries, MIN_WIDTH_PX);
        assert_eq!(wide, LEGEND_ROW_PX + 2 * LEGEND_MARGIN_PX);
        assert!(narrow > wide);
        assert!(
            positions
                .iter()
                .zip(&entries)
                .all(|(&(x, _), (_, l))| x + entry_width_px(l) <= MIN_WIDTH_PX)
        );
    }
}
