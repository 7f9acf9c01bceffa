//! Where to stand to verify a candidate and stop (paper §II-C3 "the stored node position
//! is used directly as the destination", made concrete as GOAT-Bench defines success):
//! a reachable cell within about a metre of the object's footprint from which the object
//! is in view. GOAT's viewpoints are exactly such cells (navigable, within 1 m of the
//! footprint, seeing the object), so a stop chosen this way lands on one; a fixed standoff
//! from the centre does not (low objects are below the camera's field of view from close
//! by, and the far side of a counter is not reachable from the near side).
//!
//! In view means: enough of the node's box sample points (centre and shrunk corners, as
//! the benchmark samples them) lie inside the camera's vertical field of view from that
//! cell, and the 2-D ray toward each is not blocked. An obstacle cell on the ray blocks
//! unless it belongs to a known object lower than the ray there (a table under a mug does
//! not hide the mug from a camera at 1.3 m; a wall or an unmapped obstacle does).

use cgfm_core::geodesic::DistanceField;
use cgfm_core::graph::{SceneGraph, SceneNode};
use cgfm_core::grid::{CellIndex, CellState, OccupancyGrid};

/// How stop cells are chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct StopCellConfig {
    /// Candidate cells lie within this distance of the node's footprint (GOAT: 1 m; less
    /// so that stopping a step short of the cell still counts).
    pub max_gap_m: f64,
    /// Past this gap a cell costs extra per metre (prefer the middle of the ring).
    pub preferred_gap_m: f64,
    pub gap_penalty_per_m: f64,
    /// Height of the camera's optical centre above the floor.
    pub camera_height_m: f64,
    /// Half the camera's vertical field of view.
    pub half_vfov_rad: f64,
    /// A sample point counts as in view this far inside the field of view's edge.
    pub vfov_margin_rad: f64,
    /// Sample points (of nine) that must be in view.
    pub min_visible_samples: usize,
    /// The node's box half-sides are capped at this (merged views can inflate extents).
    pub max_half_extent_m: f64,
    /// Obstacle cells this close to the node's footprint are the object itself.
    pub own_margin_m: f64,
    /// The robot stops up to a step from its cell: prefer cells from which the object is
    /// also in view at this distance around (the benchmark counts a stop within 0.25 m
    /// of a viewpoint, so a cell at the edge of the viewing region is a near miss).
    pub margin_m: f64,
    /// Of the eight points at `margin_m` around a cell, this many must also see the
    /// object (reachable, within the ring) for the cell to count as interior; 0: off.
    pub min_visible_around: usize,
}

impl Default for StopCellConfig {
    fn default() -> Self {
        Self {
            max_gap_m: 0.9,
            preferred_gap_m: 0.6,
            gap_penalty_per_m: 2.0,
            camera_height_m: 1.31,
            // 79° horizontal at 4:3.
            half_vfov_rad: (39.5f64.to_radians().tan() * 0.75).atan(),
            vfov_margin_rad: 1f64.to_radians(),
            min_visible_samples: 2,
            max_half_extent_m: 0.6,
            own_margin_m: 0.1,
            margin_m: 0.25,
            // Tried at 6 (docs/agent.md): it moved the stops, not the near misses.
            min_visible_around: 0,
        }
    }
}

/// How a stop cell was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopKind {
    /// The object is in view from the cell and from most points a step around it.
    Interior,
    /// The object is in view from the cell (at the edge of the viewing region).
    Visible,
    /// No reachable cell sees it: the nearest reachable cell in the ring.
    Nearest,
}

/// The node's box as the stop rule sees it.
struct Footprint {
    cx: f64,
    cy: f64,
    half_x: f64,
    half_y: f64,
    samples: Vec<[f64; 3]>,
}

impl Footprint {
    fn of(node: &SceneNode, config: &StopCellConfig) -> Self {
        let cap = config.max_half_extent_m;
        let half_x = (node.extent_m.x.max(0.0) / 2.0).min(cap);
        let half_y = (node.extent_m.y.max(0.0) / 2.0).min(cap);
        let half_z = (node.extent_m.z.max(0.0) / 2.0).min(cap);
        let (cx, cy, cz) = (node.position_m.x, node.position_m.y, node.position_m.z);
        let mut samples = vec![[cx, cy, cz]];
        for sx in [-0.8, 0.8] {
            for sy in [-0.8, 0.8] {
                for sz in [-0.8, 0.8] {
                    samples.push([cx + sx * half_x, cy + sy * half_y, cz + sz * half_z]);
                }
            }
        }
        Self {
            cx,
            cy,
            half_x,
            half_y,
            samples,
        }
    }

    /// Distance from a floor point to the footprint rectangle.
    fn gap_m(&self, x: f64, y: f64) -> f64 {
        let gx = ((x - self.cx).abs() - self.half_x).max(0.0);
        let gy = ((y - self.cy).abs() - self.half_y).max(0.0);
        gx.hypot(gy)
    }
}

/// Known objects near the candidate, as obstacles of a known height.
struct Occluders {
    /// (centre x, centre y, half x, half y, top z) of each nearby node's box.
    boxes: Vec<[f64; 5]>,
}

impl Occluders {
    fn near(graph: &SceneGraph, target: &SceneNode, radius_m: f64) -> Self {
        let boxes = graph
            .nodes()
            .filter(|n| {
                n.id != target.id
                    && (n.position_m.x - target.position_m.x)
                        .hypot(n.position_m.y - target.position_m.y)
                        < radius_m
            })
            .map(|n| {
                [
                    n.position_m.x,
                    n.position_m.y,
                    n.extent_m.x.max(0.0) / 2.0 + 0.1,
                    n.extent_m.y.max(0.0) / 2.0 + 0.1,
                    n.position_m.z + n.extent_m.z.max(0.0) / 2.0,
                ]
            })
            .collect();
        Self { boxes }
    }

    /// The height of a known object covering the floor point, if any (the tallest).
    fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        self.boxes
            .iter()
            .filter(|b| (x - b[0]).abs() <= b[2] && (y - b[1]).abs() <= b[3])
            .map(|b| b[4])
            .reduce(f64::max)
    }
}

/// Whether the sample point `p` is in view of a camera standing at floor point `eye`.
fn sees(
    grid: &OccupancyGrid,
    footprint: &Footprint,
    occluders: &Occluders,
    config: &StopCellConfig,
    eye: (f64, f64),
    p: [f64; 3],
) -> bool {
    let horizontal = (p[0] - eye.0).hypot(p[1] - eye.1);
    let dz = p[2] - config.camera_height_m;
    if dz.atan2(horizontal).abs() > config.half_vfov_rad - config.vfov_margin_rad {
        return false;
    }
    let step = grid.resolution_m() * 0.5;
    let n = (horizontal / step).ceil() as usize;
    for k in 1..n {
        let t = k as f64 / n as f64;
        let (x, y) = (eye.0 + (p[0] - eye.0) * t, eye.1 + (p[1] - eye.1) * t);
        if footprint.gap_m(x, y) <= config.own_margin_m {
            // Reached the object itself.
            return true;
        }
        let Some(cell) = grid.world_to_cell(x, y) else {
            return false;
        };
        if grid.get(cell) != Some(CellState::Obstacle) {
            continue;
        }
        let ray_z = config.camera_height_m + t * dz;
        match occluders.height_at(x, y) {
            Some(top) if top < ray_z => {}
            _ => return false,
        }
    }
    true
}

/// How many of the node's sample points a camera at `eye` sees.
fn visible_samples(
    grid: &OccupancyGrid,
    footprint: &Footprint,
    occluders: &Occluders,
    config: &StopCellConfig,
    eye: (f64, f64),
) -> usize {
    footprint
        .samples
        .iter()
        .filter(|&&p| sees(grid, footprint, occluders, config, eye, p))
        .count()
}

/// The stop cell for `node`: the reachable cell (by `distance`) within `max_gap_m` of its
/// footprint, at least `separation_m` from every point in `avoid` (viewpoints already
/// tried), that sees the object and is cheapest to reach; else the cheapest reachable
/// cell in the ring (`StopKind::Nearest`); `None` when the ring has no reachable cell.
pub fn stop_cell(
    grid: &OccupancyGrid,
    graph: &SceneGraph,
    distance: &DistanceField,
    node: &SceneNode,
    avoid: &[(f64, f64)],
    separation_m: f64,
    config: &StopCellConfig,
) -> Option<(CellIndex, StopKind)> {
    let footprint = Footprint::of(node, config);
    let reach = footprint.half_x.max(footprint.half_y) + config.max_gap_m;
    let occluders = Occluders::near(graph, node, reach + 2.0);
    let (col, row) = grid.world_to_cell_signed(footprint.cx, footprint.cy);
    let r = (reach / grid.resolution_m()).ceil() as i64;
    let mut candidates: Vec<(f64, CellIndex)> = Vec::new();
    for dr in -r..=r {
        for dc in -r..=r {
            let (c, rr) = (col + dc, row + dr);
            if c < 0 || rr < 0 || c >= i64::from(grid.width()) || rr >= i64::from(grid.height()) {
                continue;
            }
            let cell = CellIndex::new(c as u32, rr as u32);
            let Some(d) = distance.distance_m(cell) else {
                continue;
            };
            let (x, y) = grid.cell_center_m(cell);
            let gap = footprint.gap_m(x, y);
            if gap > config.max_gap_m
                || avoid
                    .iter()
                    .any(|p| (p.0 - x).hypot(p.1 - y) < separation_m)
            {
                continue;
            }
            let cost = d + config.gap_penalty_per_m * (gap - config.preferred_gap_m).max(0.0);
            candidates.push((cost, cell));
        }
    }
    // Cheapest first (row-major on ties, as the scan found them); the visibility test
    // is the expensive part, so it runs in that order and stops at the first success.
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    let sees_from = |x: f64, y: f64| {
        visible_samples(grid, &footprint, &occluders, config, (x, y)) >= config.min_visible_samples
    };
    let interior = |cell: CellIndex| {
        let (x, y) = grid.cell_center_m(cell);
        let around = (0..8).filter(|k| {
            let a = f64::from(*k) * std::f64::consts::FRAC_PI_4;
            let (px, py) = (x + config.margin_m * a.cos(), y + config.margin_m * a.sin());
            grid.world_to_cell(px, py)
                .is_some_and(|c| distance.distance_m(c).is_some())
                && footprint.gap_m(px, py) <= config.max_gap_m + config.margin_m
                && sees_from(px, py)
        });
        around.count() >= config.min_visible_around
    };
    let mut first_visible = None;
    for &(_, cell) in &candidates {
        let (x, y) = grid.cell_center_m(cell);
        if !sees_from(x, y) {
            continue;
        }
        if config.min_visible_around == 0 {
            return Some((cell, StopKind::Visible));
        }
        if interior(cell) {
            return Some((cell, StopKind::Interior));
        }
        first_visible.get_or_insert(cell);
    }
    match first_visible {
        Some(cell) => Some((cell, StopKind::Visible)),
        None => candidates
            .first()
            .map(|&(_, cell)| (cell, StopKind::Nearest)),
    }
}

#[cfg(test)]
mod tests {
    use cgfm_core::detection::{Detection, ObservationView};
    use cgfm_core::geodesic::geodesic_from;
    use cgfm_core::graph::GraphConfig;
    use cgfm_core::grid::UnknownCells;
    use nalgebra::{Isometry3, Point3, Vector3};

    use super::*;

    fn detection(category: &str, centre: [f64; 3], size: [f64; 3]) -> Detection {
        Detection {
            category: category.into(),
            attributes: Vec::new(),
            score: 0.9,
            centroid_world: Point3::new(centre[0], centre[1], centre[2]),
            extent_world_m: Vector3::new(size[0], size[1], size[2]),
            feature: Vec::new(),
            view: ObservationView {
                frame_seq: 1,
                t_world_camera: Isometry3::identity(),
                bbox_px: [0, 0, 10, 10],
                quality: 1.0,
                crop: None,
            },
        }
    }

    /// A 6 m × 6 m free room with the robot at (1, 1).
    fn room() -> OccupancyGrid {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 0.05, 120, 120).expect("grid");
        grid.fill_world_rect(0.0, 0.0, 6.0, 6.0, CellState::Free);
        grid
    }

    fn choose(
        grid: &OccupancyGrid,
        graph: &SceneGraph,
        node: &SceneNode,
    ) -> Option<((f64, f64), StopKind)> {
        choose_with(grid, graph, node, &StopCellConfig::default())
    }

    fn choose_with(
        grid: &OccupancyGrid,
        graph: &SceneGraph,
        node: &SceneNode,
        config: &StopCellConfig,
    ) -> Option<((f64, f64), StopKind)> {
        let mask = grid.traversable(0.18, UnknownCells::Blocked);
        let start = grid.world_to_cell(1.0, 1.0).expect("start");
        let distance = geodesic_from(&mask, start);
        stop_cell(grid, graph, &distance, node, &[], 0.0, config)
            .map(|(c, k)| (grid.cell_center_m(c), k))
    }

    #[test]
    fn a_low_object_is_viewed_from_the_outer_ring_not_from_beside_it() {
        // A 0.75 m-high toilet at (4, 4): from closer than about 1 m its top is below
        // the camera's field of view, so the stop cell is near the ring's edge.
        let mut grid = room();
        grid.fill_world_rect(3.8, 3.7, 4.2, 4.3, CellState::Obstacle);
        let mut graph = SceneGraph::new();
        let report = graph.integrate(
            &GraphConfig::default(),
            1,
            &[detection("toilet", [4.0, 4.0, 0.375], [0.4, 0.6, 0.75])],
        );
        let node = graph.node(report.assigned[0]).expect("node").clone();
        let ((x, y), kind) = choose(&grid, &graph, &node).expect("a stop cell");
        assert_eq!(kind, StopKind::Visible);
        let footprint = Footprint::of(&node, &StopCellConfig::default());
        let gap = footprint.gap_m(x, y);
        assert!(
            (0.6..=0.9).contains(&gap),
            "stop at ({x:.2}, {y:.2}), {gap:.2} m from the footprint"
        );
    }

    #[test]
    fn an_interior_stop_lies_a_step_inside_the_viewing_region() {
        // The toilet of the test above: the cheapest cell that sees it lies on the inner
        // edge of the ring it is visible from; a step closer it is below the field of
        // view. Asking for the object in view a step around moves the stop outward.
        let mut grid = room();
        grid.fill_world_rect(3.8, 3.7, 4.2, 4.3, CellState::Obstacle);
        let mut graph = SceneGraph::new();
        let report = graph.integrate(
            &GraphConfig::default(),
            1,
            &[detection("toilet", [4.0, 4.0, 0.375], [0.4, 0.6, 0.75])],
        );
        let node = graph.node(report.assigned[0]).expect("node").clone();
        let footprint = Footprint::of(&node, &StopCellConfig::default());
        let ((x, y), kind) = choose(&grid, &graph, &node).expect("a stop cell");
        assert_eq!(kind, StopKind::Visible);
        let edge = footprint.gap_m(x, y);
        let config = StopCellConfig {
            max_gap_m: 1.2,
            min_visible_around: 8,
            ..StopCellConfig::default()
        };
        let ((x, y), kind) = choose_with(&grid, &graph, &node, &config).expect("a stop cell");
        assert_eq!(kind, StopKind::Interior);
        let inside = footprint.gap_m(x, y);
        assert!(
            inside >= edge + 0.1,
            "interior stop {inside:.2} m from the footprint, edge stop {edge:.2} m"
        );
    }

    #[test]
    fn a_wall_between_hides_the_object_and_a_table_under_it_does_not() {
        // A mug on a table at (3, 3.3); a wall from x 1.5 to 3.1 at y 2.6 hides it from the
        // cells of the ring on the robot's side, the cheapest to reach.
        let mut grid = room();
        grid.fill_world_rect(2.7, 3.1, 3.3, 3.5, CellState::Obstacle);
        grid.fill_world_rect(1.5, 2.55, 3.1, 2.65, CellState::Obstacle);
        let mut graph = SceneGraph::new();
        let config = GraphConfig::default();
        graph.integrate(
            &config,
            1,
            &[detection("table", [3.0, 3.3, 0.375], [0.6, 0.4, 0.75])],
        );
        let mug = graph.integrate(
            &config,
            2,
            &[detection("mug", [3.0, 3.3, 0.8], [0.09, 0.09, 0.11])],
        );
        let node = graph.node(mug.assigned[0]).expect("mug").clone();
        let ((x, y), kind) = choose(&grid, &graph, &node).expect("a stop cell");
        assert_eq!(kind, StopKind::Visible);
        assert!(
            !(x < 3.1 && y < 2.55),
            "the wall hides the mug from the stop ({x:.2}, {y:.2})"
        );
        // Without the wall the cheapest cell is on the robot's side, below it.
        let mut open = room();
        open.fill_world_rect(2.7, 3.1, 3.3, 3.5, CellState::Obstacle);
        let ((x, y), _) = choose(&open, &graph, &node).expect("a stop cell");
        assert!(x < 3.0 && y < 3.0, "({x:.2}, {y:.2})");
    }
}
