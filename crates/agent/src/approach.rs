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
    /// Known objects' boxes hide sample points behind them in 3-D (else only walls,
    /// unmapped obstacles and known objects taller than the ray on the floor plan).
    pub objects_occlude: bool,
    /// Above 0: a candidate cell within this distance of a camera position the node was
    /// detected from (one of its stored views) is taken before any the visibility model
    /// accepts — the object was in view from there, measured rather than modelled.
    pub seen_snap_m: f64,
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
            // Tried on (docs/agent.md, third round): it removes the near misses it
            // targets, but as many others take their place.
            objects_occlude: false,
            seen_snap_m: 0.0,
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
    /// A camera position the node was detected from (`StopCellConfig::seen_snap_m`).
    Seen,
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
    /// The same boxes in 3-D: minimum and maximum corners, for rays that pass over the
    /// floor plan (a candle on the coffee table hides the table's top corners from a
    /// camera beside it; the benchmark counts only sample points a ray reaches first).
    solids: Vec<([f64; 3], [f64; 3])>,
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
            .collect::<Vec<_>>();
        // A node of the target's own category is most likely a piece of it.
        let solids = boxes
            .iter()
            .filter(|n| n.category != target.category)
            .map(|n| {
                let c = [n.position_m.x, n.position_m.y, n.position_m.z];
                let h = [
                    n.extent_m.x.max(0.0) / 2.0,
                    n.extent_m.y.max(0.0) / 2.0,
                    n.extent_m.z.max(0.0) / 2.0,
                ];
                (
                    [c[0] - h[0], c[1] - h[1], c[2] - h[2]],
                    [c[0] + h[0], c[1] + h[1], c[2] + h[2]],
                )
            })
            .collect();
        let boxes = boxes
            .iter()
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
        Self { boxes, solids }
    }

    /// Whether a known object's box lies across the segment from `eye` to `p` (before
    /// `p`: a box that holds `p` itself does not count).
    fn blocks(&self, eye: [f64; 3], p: [f64; 3]) -> bool {
        let d = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
        self.solids.iter().any(|(lo, hi)| {
            let inside = (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]);
            !inside && segment_enters(eye, d, lo, hi)
        })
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

/// Whether the segment `o + t·d`, t in [0, 1], meets the box `lo`–`hi` (slab test).
fn segment_enters(o: [f64; 3], d: [f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return false;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
        if t0 > t1 {
            return false;
        }
    }
    true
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
    if config.objects_occlude && occluders.blocks([eye.0, eye.1, config.camera_height_m], p) {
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
    if config.seen_snap_m > 0.0 {
        let seen: Vec<(f64, f64)> = node
            .views
            .iter()
            .map(|v| {
                let t = v.t_world_camera.translation.vector;
                (t.x, t.y)
            })
            .collect();
        let near_seen = |cell: CellIndex| {
            let (x, y) = grid.cell_center_m(cell);
            seen.iter()
                .any(|p| (p.0 - x).hypot(p.1 - y) <= config.seen_snap_m)
        };
        if let Some(&(_, cell)) = candidates.iter().find(|(_, cell)| near_seen(*cell)) {
            return Some((cell, StopKind::Seen));
        }
    }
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

/// Image goals: stand where a stored view of the candidate looked like the goal picture
/// (the paper's image candidate, "re-detect and localise"). The picture was taken from
/// one of the goal's viewpoints; a stored view in which the object has about the same
/// box in the frame was taken from about the same distance and height, so its camera
/// position is a place the object is in view from, measured rather than modelled.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageViewConfig {
    /// Least overlap (IoU of the boxes, each relative to its image) of a stored view's
    /// box with the picture's.
    pub min_iou: f64,
    /// The view's camera must stand at most this far from the node's footprint.
    pub max_gap_m: f64,
}

impl Default for ImageViewConfig {
    fn default() -> Self {
        Self {
            min_iou: 0.3,
            max_gap_m: 0.9,
        }
    }
}

/// A box relative to its image: x0, y0, x1, y1 in [0, 1].
pub fn relative_box(bbox_px: [u32; 4], image_size_px: (u32, u32)) -> [f64; 4] {
    let (w, h) = (
        f64::from(image_size_px.0.max(1)),
        f64::from(image_size_px.1.max(1)),
    );
    [
        f64::from(bbox_px[0]) / w,
        f64::from(bbox_px[1]) / h,
        f64::from(bbox_px[2]) / w,
        f64::from(bbox_px[3]) / h,
    ]
}

fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let ix = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let iy = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = ix * iy;
    let area = |r: [f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// The cell of the stored view of `node` whose box best matches `picture_box` (relative,
/// see [`relative_box`]), if one matches well enough, stood near enough the footprint, is
/// reachable and at least `separation_m` from every point in `avoid`.
#[allow(clippy::too_many_arguments)]
pub fn image_view_cell(
    grid: &OccupancyGrid,
    distance: &DistanceField,
    node: &SceneNode,
    picture_box: [f64; 4],
    image_size_px: (u32, u32),
    avoid: &[(f64, f64)],
    separation_m: f64,
    config: &ImageViewConfig,
) -> Option<CellIndex> {
    let footprint = Footprint::of(node, &StopCellConfig::default());
    node.views
        .iter()
        .filter_map(|view| {
            let t = view.t_world_camera.translation.vector;
            let (x, y) = (t.x, t.y);
            let score = iou(relative_box(view.bbox_px, image_size_px), picture_box);
            let cell = grid.world_to_cell(x, y)?;
            (score >= config.min_iou
                && footprint.gap_m(x, y) <= config.max_gap_m
                && distance.distance_m(cell).is_some()
                && !avoid
                    .iter()
                    .any(|p| (p.0 - x).hypot(p.1 - y) < separation_m))
            .then_some((score, cell))
        })
        // Best overlap; the first (most informative) view on ties.
        .fold(None::<(f64, CellIndex)>, |best, c| match best {
            Some(b) if b.0 >= c.0 => Some(b),
            _ => Some(c),
        })
        .map(|(_, cell)| cell)
}

#[cfg(test)]
mod tests {
    use cgfm_core::geodesic::geodesic_from;
    use cgfm_core::graph::GraphConfig;
    use cgfm_core::grid::UnknownCells;
    use cgfm_core::synthetic::box_detection as detection;
    use nalgebra::Isometry3;

    use super::*;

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
    fn objects_on_top_hide_the_top_corners_of_a_low_table() {
        // A 0.45 m coffee table at (3, 3) with a stack of books covering its top: from
        // the ring the camera looks down, so its samples inside the field of view are
        // the top corners, and the books hide them. Only with objects occluding does
        // the agent see that no cell of the ring shows the table.
        let mut grid = room();
        grid.fill_world_rect(2.5, 2.7, 3.5, 3.3, CellState::Obstacle);
        let mut graph = SceneGraph::new();
        let config = GraphConfig::default();
        let table = graph.integrate(
            &config,
            1,
            &[detection(
                "coffee table",
                [3.0, 3.0, 0.225],
                [1.0, 0.6, 0.45],
            )],
        );
        graph.integrate(
            &config,
            2,
            &[detection("book", [3.0, 3.0, 0.6], [0.96, 0.56, 0.3])],
        );
        let node = graph.node(table.assigned[0]).expect("table").clone();
        let (_, kind) = choose(&grid, &graph, &node).expect("a stop cell");
        assert_eq!(kind, StopKind::Visible);
        let occluding = StopCellConfig {
            objects_occlude: true,
            ..StopCellConfig::default()
        };
        let (_, kind) = choose_with(&grid, &graph, &node, &occluding).expect("a stop cell");
        assert_eq!(kind, StopKind::Nearest);
    }

    #[test]
    fn with_seen_cells_on_the_stop_is_where_the_node_was_detected_from() {
        // The toilet of the tests above, detected once from (4.0, 3.2), 0.5 m south of
        // its footprint: with `seen_snap_m` the stop is there, not on the model's ring.
        let mut grid = room();
        grid.fill_world_rect(3.8, 3.7, 4.2, 4.3, CellState::Obstacle);
        let mut graph = SceneGraph::new();
        let mut toilet = detection("toilet", [4.0, 4.0, 0.375], [0.4, 0.6, 0.75]);
        toilet.view.t_world_camera = Isometry3::translation(4.0, 3.2, 1.31);
        let report = graph.integrate(&GraphConfig::default(), 1, &[toilet]);
        let node = graph.node(report.assigned[0]).expect("node").clone();
        let (model, kind) = choose(&grid, &graph, &node).expect("a stop cell");
        assert_eq!(kind, StopKind::Visible);
        let seen = StopCellConfig {
            seen_snap_m: 0.05,
            ..StopCellConfig::default()
        };
        let ((x, y), kind) = choose_with(&grid, &graph, &node, &seen).expect("a stop cell");
        assert_eq!(kind, StopKind::Seen);
        assert!(
            (x - 4.0).abs() <= 0.05 && (y - 3.2).abs() <= 0.05 && (x, y) != model,
            "seen stop ({x:.2}, {y:.2}), model stop {model:?}"
        );
    }

    #[test]
    fn an_image_goal_stops_where_a_stored_view_looked_like_the_picture() {
        let grid = room();
        let mut graph = SceneGraph::new();
        let config = GraphConfig::default();
        let seen_from = |x: f64, y: f64, bbox_px: [u32; 4], frame: u64| {
            let mut d = detection("armchair", [3.0, 3.0, 0.45], [0.8, 0.8, 0.9]);
            d.view.frame_seq = frame;
            d.view.t_world_camera = Isometry3::translation(x, y, 1.31);
            d.view.bbox_px = bbox_px;
            d
        };
        // Seen from 2 m (small, high in the frame) and from 0.8 m (large, low).
        let far = graph.integrate(&config, 1, &[seen_from(1.0, 3.0, [140, 100, 180, 160], 1)]);
        graph.integrate(&config, 2, &[seen_from(2.2, 2.6, [60, 120, 260, 240], 2)]);
        let node = graph.node(far.assigned[0]).expect("node").clone();
        assert_eq!(node.views.len(), 2);
        let mask = grid.traversable(0.18, UnknownCells::Blocked);
        let distance = geodesic_from(&mask, grid.world_to_cell(1.0, 1.0).expect("start"));
        let picture = relative_box([70, 110, 250, 240], (320, 240));
        let views = ImageViewConfig::default();
        let cell = image_view_cell(
            &grid,
            &distance,
            &node,
            picture,
            (320, 240),
            &[],
            0.0,
            &views,
        )
        .expect("the close view matches");
        let (x, y) = grid.cell_center_m(cell);
        assert!(
            (x - 2.2).abs() < 0.05 && (y - 2.6).abs() < 0.05,
            "({x:.2}, {y:.2})"
        );
        // That place already tried: no other view is close enough to the picture.
        assert_eq!(
            image_view_cell(
                &grid,
                &distance,
                &node,
                picture,
                (320, 240),
                &[(2.2, 2.6)],
                0.5,
                &views
            ),
            None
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
