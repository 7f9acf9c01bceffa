//! Low-level planner (paper §II-A: "a low-level planner executes primitive actions"):
//! A* on the inflated grid, a line-of-sight path simplifier, and a follower that turns a
//! path into the primitive actions shared with the simulator (forward 0.25 m, turn 30°,
//! stop) and replans when the map changes under it.
//!
//! A* uses the geodesic module's step rules (8-connected, √2 diagonals, no corner
//! cutting) with the octile heuristic, which is consistent for them, so its paths are
//! as short as Dijkstra's.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geodesic::{DistanceField, NEIGHBOURS};
use crate::grid::{CellIndex, OccupancyGrid, TraversableMask};

/// Distance of one `MoveForward`.
pub const FORWARD_STEP_M: f64 = 0.25;
/// Angle of one `TurnLeft` / `TurnRight`.
pub const TURN_STEP_RAD: f64 = std::f64::consts::PI / 6.0;

/// The primitive actions of the robot base (GOAT-Bench / Habitat vocabulary).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Action {
    /// Move `FORWARD_STEP_M` along the heading.
    MoveForward,
    /// Rotate `TURN_STEP_RAD` counter-clockwise.
    TurnLeft,
    /// Rotate `TURN_STEP_RAD` clockwise.
    TurnRight,
    /// Declare arrival.
    Stop,
}

/// Why no path was found.
#[derive(Debug, Error, PartialEq)]
pub enum PlanError {
    #[error("start ({0:.2}, {1:.2}) m is outside the map")]
    StartOutside(f64, f64),
    #[error("goal ({0:.2}, {1:.2}) m is outside the map")]
    GoalOutside(f64, f64),
    #[error("goal cell ({}, {}) is not traversable (obstacle, inflated margin or unknown)", .0.col, .0.row)]
    GoalBlocked(CellIndex),
    #[error("no traversable path from the start to the goal")]
    NoPath,
    #[error(
        "traversable mask is {mask_width} x {mask_height}, grid is {grid_width} x {grid_height}"
    )]
    MaskMismatch {
        mask_width: u32,
        mask_height: u32,
        grid_width: u32,
        grid_height: u32,
    },
}

/// A path of cells from start to goal.
#[derive(Clone, Debug, PartialEq)]
pub struct GridPath {
    pub cells: Vec<CellIndex>,
    /// Length along the cell centres.
    pub length_m: f64,
}

/// A* from `start` to `goal`. The start may lie in an inflated margin (the robot can
/// leave it); the goal must be traversable.
pub fn astar(
    mask: &TraversableMask,
    start: CellIndex,
    goal: CellIndex,
) -> Result<GridPath, PlanError> {
    let (w, h) = (mask.width() as i32, mask.height() as i32);
    let res = mask.resolution_m();
    if start.col >= mask.width() || start.row >= mask.height() {
        return Err(PlanError::StartOutside(
            f64::from(start.col) * res,
            f64::from(start.row) * res,
        ));
    }
    if goal.col >= mask.width() || goal.row >= mask.height() {
        return Err(PlanError::GoalOutside(
            f64::from(goal.col) * res,
            f64::from(goal.row) * res,
        ));
    }
    if !mask.is_passable(goal) {
        return Err(PlanError::GoalBlocked(goal));
    }
    let p = mask.passable();
    let idx = |c: CellIndex| c.row as usize * w as usize + c.col as usize;
    let (s, t) = (idx(start), idx(goal));
    let heuristic = |c: i32, r: i32| {
        let dx = (c - goal.col as i32).unsigned_abs() as f32;
        let dy = (r - goal.row as i32).unsigned_abs() as f32;
        let (lo, hi) = if dx < dy { (dx, dy) } else { (dy, dx) };
        (hi - lo) + lo * std::f32::consts::SQRT_2
    };
    let n = p.len();
    let mut g = vec![f32::INFINITY; n];
    let mut parent = vec![u32::MAX; n];
    let mut closed = vec![false; n];
    let mut heap = BinaryHeap::new();
    g[s] = 0.0;
    // Non-negative f32 order like their bit patterns; ties prefer larger g (deeper).
    heap.push(Reverse((
        heuristic(start.col as i32, start.row as i32).to_bits(),
        Reverse(0u32),
        s as u32,
    )));
    while let Some(Reverse((_, _, iu))) = heap.pop() {
        let i = iu as usize;
        if closed[i] {
            continue;
        }
        closed[i] = true;
        if i == t {
            break;
        }
        let (c, r) = ((i % w as usize) as i32, (i / w as usize) as i32);
        for &(dc, dr, step) in &NEIGHBOURS {
            let (nc, nr) = (c + dc, r + dr);
            if nc < 0 || nr < 0 || nc >= w || nr >= h {
                continue;
            }
            let j = (nr * w + nc) as usize;
            if closed[j] || !p[j] {
                continue;
            }
            if dc != 0 && dr != 0 && (!p[(r * w + nc) as usize] || !p[(nr * w + c) as usize]) {
                continue;
            }
            let ng = g[i] + step;
            if ng < g[j] {
                g[j] = ng;
                parent[j] = iu;
                heap.push(Reverse((
                    (ng + heuristic(nc, nr)).to_bits(),
                    Reverse(ng.to_bits()),
                    j as u32,
                )));
            }
        }
    }
    if !g[t].is_finite() {
        return Err(PlanError::NoPath);
    }
    let mut cells = vec![goal];
    let mut cur = t;
    while cur != s {
        cur = parent[cur] as usize;
        cells.push(CellIndex::new(
            (cur % w as usize) as u32,
            (cur / w as usize) as u32,
        ));
    }
    cells.reverse();
    Ok(GridPath {
        cells,
        length_m: f64::from(g[t]) * res,
    })
}

/// Dijkstra reuse: the shortest path from the source of `distance` (e.g. the robot's
/// geodesic, already computed for frontier scoring) to `goal`, by walking down the
/// distance field. O(path length); the path is as short as A*'s.
pub fn path_from_distance(
    mask: &TraversableMask,
    distance: &DistanceField,
    goal: CellIndex,
) -> Result<GridPath, PlanError> {
    let (w, h) = (mask.width() as i32, mask.height() as i32);
    if distance.width() != mask.width() || distance.height() != mask.height() {
        return Err(PlanError::MaskMismatch {
            mask_width: mask.width(),
            mask_height: mask.height(),
            grid_width: distance.width(),
            grid_height: distance.height(),
        });
    }
    let res = mask.resolution_m();
    if goal.col >= mask.width() || goal.row >= mask.height() {
        return Err(PlanError::GoalOutside(
            f64::from(goal.col) * res,
            f64::from(goal.row) * res,
        ));
    }
    if !mask.is_passable(goal) {
        return Err(PlanError::GoalBlocked(goal));
    }
    let d = distance.distances_cells();
    let p = mask.passable();
    let total = d[goal.row as usize * w as usize + goal.col as usize];
    if !total.is_finite() {
        return Err(PlanError::NoPath);
    }
    let mut cells = vec![goal];
    let (mut c, mut r) = (goal.col as i32, goal.row as i32);
    loop {
        let here = d[(r * w + c) as usize];
        if here == 0.0 {
            break;
        }
        let mut best: Option<(f32, i32, i32)> = None;
        for &(dc, dr, step) in &NEIGHBOURS {
            let (nc, nr) = (c + dc, r + dr);
            if nc < 0 || nr < 0 || nc >= w || nr >= h {
                continue;
            }
            let j = (nr * w + nc) as usize;
            // The Dijkstra entered `here` from a neighbour whose own diagonal sides were
            // passable; the same rule applies walking back.
            if dc != 0 && dr != 0 && (!p[(r * w + nc) as usize] || !p[(nr * w + c) as usize]) {
                continue;
            }
            let via = d[j] + step;
            if d[j] < here && best.is_none_or(|(b, _, _)| via < b) {
                best = Some((via, nc, nr));
            }
        }
        let Some((_, nc, nr)) = best else {
            return Err(PlanError::NoPath);
        };
        (c, r) = (nc, nr);
        cells.push(CellIndex::new(c as u32, r as u32));
    }
    cells.reverse();
    Ok(GridPath {
        cells,
        length_m: f64::from(total) * res,
    })
}

/// Whether the straight segment between two cell centres stays on traversable cells
/// (every cell the segment touches, sampled at quarter-cell steps, plus both ends).
pub fn line_of_sight(mask: &TraversableMask, a: CellIndex, b: CellIndex) -> bool {
    let (x0, y0) = (f64::from(a.col) + 0.5, f64::from(a.row) + 0.5);
    let (x1, y1) = (f64::from(b.col) + 0.5, f64::from(b.row) + 0.5);
    let len = (x1 - x0).hypot(y1 - y0);
    let n = (len * 4.0).ceil() as usize;
    for k in 0..=n {
        let t = if n == 0 { 0.0 } else { k as f64 / n as f64 };
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        // Check the cells around the sample point so a segment cannot slip between
        // diagonal obstacles.
        for (ox, oy) in [(-0.05, -0.05), (0.05, -0.05), (-0.05, 0.05), (0.05, 0.05)] {
            let (cx, cy) = ((x + ox).floor(), (y + oy).floor());
            if cx < 0.0 || cy < 0.0 {
                return false;
            }
            let cell = CellIndex::new(cx as u32, cy as u32);
            if cell != a && !mask.is_passable(cell) {
                return false;
            }
        }
    }
    true
}

/// Greedy line-of-sight shortcutting: from each kept cell, jump to the farthest later
/// cell visible from it. Keeps the first and last cells.
pub fn simplify_path(mask: &TraversableMask, cells: &[CellIndex]) -> Vec<CellIndex> {
    if cells.len() <= 2 {
        return cells.to_vec();
    }
    let mut out = vec![cells[0]];
    let mut i = 0;
    while i + 1 < cells.len() {
        let mut j = cells.len() - 1;
        while j > i + 1 && !line_of_sight(mask, cells[i], cells[j]) {
            j -= 1;
        }
        out.push(cells[j]);
        i = j;
    }
    out
}

/// The passable cell nearest to `cell` within `radius_cells` (Euclidean; row-major on
/// ties), e.g. to navigate to an object whose centre lies inside its footprint.
pub fn nearest_passable(
    mask: &TraversableMask,
    cell: CellIndex,
    radius_cells: u32,
) -> Option<CellIndex> {
    let r = i64::from(radius_cells);
    let mut best: Option<(i64, CellIndex)> = None;
    for dr in -r..=r {
        for dc in -r..=r {
            let d2 = dc * dc + dr * dr;
            if d2 > r * r {
                continue;
            }
            let (c, rr) = (i64::from(cell.col) + dc, i64::from(cell.row) + dr);
            if c < 0 || rr < 0 || c > i64::from(u32::MAX) || rr > i64::from(u32::MAX) {
                continue;
            }
            let cand = CellIndex::new(c as u32, rr as u32);
            if mask.is_passable(cand) && best.is_none_or(|(bd, _)| d2 < bd) {
                best = Some((d2, cand));
            }
        }
    }
    best.map(|(_, c)| c)
}

/// Path follower parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FollowerConfig {
    /// Stop when the robot is this close to the goal.
    pub goal_tolerance_m: f64,
    /// A waypoint counts as reached this close.
    pub waypoint_tolerance_m: f64,
    /// Turn when the heading error exceeds this (half a turn step by default, so a
    /// turn never overshoots into the opposite error).
    pub heading_tolerance_rad: f64,
    /// A blocked goal is moved to the nearest traversable cell within this radius.
    pub goal_snap_radius_m: f64,
    /// A robot standing in the inflated margin (noisy depth near a wall, or a start pose
    /// closer to furniture than the inflation) first drives to the nearest traversable
    /// cell within this radius; A* alone cannot leave a margin deeper than one cell.
    pub start_snap_radius_m: f64,
    /// Head for the farthest waypoint the robot can already see instead of reaching
    /// each one in turn: after a step or two off the planned line (turns are 30°
    /// apart, so a heading rarely matches a segment) the next corner is often in plain
    /// view, and steering back to the skipped waypoint costs turns and a zig-zag.
    pub skip_visible_waypoints: bool,
}

impl Default for FollowerConfig {
    fn default() -> Self {
        Self {
            goal_tolerance_m: 0.25,
            waypoint_tolerance_m: 0.5 * FORWARD_STEP_M,
            heading_tolerance_rad: 0.5 * TURN_STEP_RAD + 1e-6,
            goal_snap_radius_m: 1.0,
            start_snap_radius_m: 0.0,
            skip_visible_waypoints: false,
        }
    }
}

/// Robot base pose on the floor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasePose {
    pub x_m: f64,
    pub y_m: f64,
    /// Counter-clockwise from +x.
    pub yaw_rad: f64,
}

/// One follower decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FollowerStep {
    pub action: Action,
    /// The path was (re)planned for this step.
    pub replanned: bool,
    /// Remaining path length from the robot, metres.
    pub remaining_m: f64,
}

/// Follows a path to a goal with primitive actions, replanning when the remaining path
/// is no longer traversable (the map changed) or the robot left it.
#[derive(Clone, Debug)]
pub struct PathFollower {
    config: FollowerConfig,
    goal_m: (f64, f64),
    /// Simplified path in world metres; `next` is the waypoint being approached.
    path_m: Vec<(f64, f64)>,
    path_cells: Vec<CellIndex>,
    next: usize,
    replans: u32,
}

impl PathFollower {
    pub fn new(config: FollowerConfig, goal_x_m: f64, goal_y_m: f64) -> Self {
        Self {
            config,
            goal_m: (goal_x_m, goal_y_m),
            path_m: Vec::new(),
            path_cells: Vec::new(),
            next: 0,
            replans: 0,
        }
    }

    /// How many times a path was planned.
    pub fn plans(&self) -> u32 {
        self.replans
    }

    /// The current simplified path (world metres).
    pub fn path_m(&self) -> &[(f64, f64)] {
        &self.path_m
    }

    /// The goal actually driven to (after snapping to traversable space).
    pub fn goal_m(&self) -> (f64, f64) {
        self.goal_m
    }

    /// Next primitive action from `pose` on the current map.
    pub fn next_action(
        &mut self,
        pose: BasePose,
        grid: &OccupancyGrid,
        mask: &TraversableMask,
    ) -> Result<FollowerStep, PlanError> {
        if mask.width() != grid.width() || mask.height() != grid.height() {
            return Err(PlanError::MaskMismatch {
                mask_width: mask.width(),
                mask_height: mask.height(),
                grid_width: grid.width(),
                grid_height: grid.height(),
            });
        }
        let dist = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
        let here = (pose.x_m, pose.y_m);
        if dist(here, self.goal_m) <= self.config.goal_tolerance_m {
            return Ok(FollowerStep {
                action: Action::Stop,
                replanned: false,
                remaining_m: 0.0,
            });
        }
        let robot_cell = grid
            .world_to_cell(pose.x_m, pose.y_m)
            .ok_or(PlanError::StartOutside(pose.x_m, pose.y_m))?;
        let mut replanned = false;
        if !self.path_still_valid(mask, robot_cell) {
            self.plan(grid, mask, robot_cell)?;
            replanned = true;
        }
        while self.next + 1 < self.path_m.len()
            && dist(here, self.path_m[self.next]) <= self.config.waypoint_tolerance_m
        {
            self.next += 1;
        }
        // From inside the inflated margin the way out is the waypoint to keep.
        if self.config.skip_visible_waypoints && mask.is_passable(robot_cell) {
            while self.next + 1 < self.path_cells.len()
                && line_of_sight(mask, robot_cell, self.path_cells[self.next + 1])
            {
                self.next += 1;
            }
        }
        let target = self.path_m[self.next.min(self.path_m.len() - 1)];
        let remaining_m = dist(here, target)
            + self.path_m[self.next..]
                .windows(2)
                .map(|p| dist(p[0], p[1]))
                .sum::<f64>();
        if self.next + 1 == self.path_m.len() && dist(here, target) <= self.config.goal_tolerance_m
        {
            return Ok(FollowerStep {
                action: Action::Stop,
                replanned,
                remaining_m,
            });
        }
        let bearing = (target.1 - pose.y_m).atan2(target.0 - pose.x_m);
        let error = wrap_angle(bearing - pose.yaw_rad);
        let action = if error > self.config.heading_tolerance_rad {
            Action::TurnLeft
        } else if error < -self.config.heading_tolerance_rad {
            Action::TurnRight
        } else {
            Action::MoveForward
        };
        Ok(FollowerStep {
            action,
            replanned,
            remaining_m,
        })
    }

    fn path_still_valid(&self, mask: &TraversableMask, robot_cell: CellIndex) -> bool {
        if self.path_cells.is_empty() {
            return false;
        }
        let next = self.next.min(self.path_cells.len() - 1);
        // The robot must see its next waypoint, and the rest must stay clear. From inside
        // the inflated margin the way out crosses margin cells: only the rest is checked.
        let escaping = self.config.start_snap_radius_m > 0.0 && !mask.is_passable(robot_cell);
        (escaping || line_of_sight(mask, robot_cell, self.path_cells[next]))
            && self.path_cells[next..]
                .windows(2)
                .all(|p| line_of_sight(mask, p[0], p[1]))
    }

    fn plan(
        &mut self,
        grid: &OccupancyGrid,
        mask: &TraversableMask,
        robot_cell: CellIndex,
    ) -> Result<(), PlanError> {
        let goal_cell = grid
            .world_to_cell(self.goal_m.0, self.goal_m.1)
            .ok_or(PlanError::GoalOutside(self.goal_m.0, self.goal_m.1))?;
        let goal_cell = if mask.is_passable(goal_cell) {
            goal_cell
        } else {
            let r = (self.config.goal_snap_radius_m / grid.resolution_m()).ceil() as u32;
            let snapped =
                nearest_passable(mask, goal_cell, r).ok_or(PlanError::GoalBlocked(goal_cell))?;
            self.goal_m = grid.cell_center_m(snapped);
            snapped
        };
        let start = if mask.is_passable(robot_cell) {
            robot_cell
        } else {
            let r = (self.config.start_snap_radius_m / grid.resolution_m()).ceil() as u32;
            nearest_passable(mask, robot_cell, r).unwrap_or(robot_cell)
        };
        let path = astar(mask, start, goal_cell)?;
        let mut simple = simplify_path(mask, &path.cells);
        if start != robot_cell {
            simple.insert(0, robot_cell);
        }
        self.path_m = simple.iter().map(|&c| grid.cell_center_m(c)).collect();
        self.path_cells = simple;
        // The first point is the robot's own cell.
        self.next = usize::from(self.path_cells.len() > 1);
        self.replans += 1;
        Ok(())
    }
}

/// Angle wrapped to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI { w + t } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geodesic::geodesic_from;
    use crate::grid::{CellRect, CellState, UnknownCells};
    use proptest::prelude::*;

    fn apply(pose: BasePose, action: Action) -> BasePose {
        match action {
            Action::MoveForward => BasePose {
                x_m: pose.x_m + FORWARD_STEP_M * pose.yaw_rad.cos(),
                y_m: pose.y_m + FORWARD_STEP_M * pose.yaw_rad.sin(),
                ..pose
            },
            Action::TurnLeft => BasePose {
                yaw_rad: wrap_angle(pose.yaw_rad + TURN_STEP_RAD),
                ..pose
            },
            Action::TurnRight => BasePose {
                yaw_rad: wrap_angle(pose.yaw_rad - TURN_STEP_RAD),
                ..pose
            },
            Action::Stop => pose,
        }
    }

    fn room_with_wall() -> OccupancyGrid {
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.05, 120, 80).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        g.fill_rect(
            CellRect {
                col0: 58,
                row0: 0,
                col1: 62,
                row1: 60,
            },
            CellState::Obstacle,
        );
        g
    }

    #[test]
    fn astar_goes_around_the_wall_and_reports_bad_goals() {
        let g = room_with_wall();
        let m = g.traversable(0.18, UnknownCells::Blocked);
        let s = g.world_to_cell(1.0, 1.0).unwrap();
        let t = g.world_to_cell(5.0, 1.0).unwrap();
        let p = astar(&m, s, t).unwrap();
        assert!(p.length_m > 6.0, "{}", p.length_m);
        assert!(p.cells.iter().all(|&c| c == s || m.is_passable(c)));
        let wall = g.world_to_cell(3.0, 1.0).unwrap();
        assert_eq!(astar(&m, s, wall), Err(PlanError::GoalBlocked(wall)));
        assert!(matches!(
            astar(&m, s, CellIndex::new(500, 1)),
            Err(PlanError::GoalOutside(..))
        ));
        let simple = simplify_path(&m, &p.cells);
        assert!(simple.len() >= 3 && simple.len() < p.cells.len());
        for pair in simple.windows(2) {
            assert!(line_of_sight(&m, pair[0], pair[1]));
        }
    }

    #[test]
    fn a_robot_deep_in_the_inflated_margin_drives_out_and_on() {
        // Robot centre 0.03 m from the wall (x 2.9..3.1): A* from its own cell has no
        // passable neighbour, so the follower must leave the margin first.
        let g = room_with_wall();
        let m = g.traversable(0.18, UnknownCells::Blocked);
        let start = BasePose {
            x_m: 2.87,
            y_m: 1.0,
            yaw_rad: 0.0,
        };
        let cell = g.world_to_cell(start.x_m, start.y_m).unwrap();
        assert!(!m.is_passable(cell));
        let goal = g.world_to_cell(1.0, 3.5).unwrap();
        assert_eq!(astar(&m, cell, goal), Err(PlanError::NoPath));
        let config = FollowerConfig {
            start_snap_radius_m: 0.4,
            ..FollowerConfig::default()
        };
        let mut follower = PathFollower::new(config, 1.0, 3.5);
        let mut pose = start;
        let mut stopped = false;
        for _ in 0..200 {
            let step = follower.next_action(pose, &g, &m).expect("a way out");
            if step.action == Action::Stop {
                stopped = true;
                break;
            }
            pose = apply(pose, step.action);
        }
        assert!(stopped, "ended at {pose:?}");
        assert!((pose.x_m - 1.0).hypot(pose.y_m - 3.5) <= 0.25);
    }

    #[test]
    fn follower_heads_for_a_visible_later_waypoint_only_when_asked() {
        let g = room_with_wall();
        let m = g.traversable(0.18, UnknownCells::Blocked);
        let start = BasePose {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.0,
        };
        let follower = |skip: bool| {
            let config = FollowerConfig {
                skip_visible_waypoints: skip,
                ..FollowerConfig::default()
            };
            let mut f = PathFollower::new(config, 5.0, 1.0);
            f.next_action(start, &g, &m).unwrap();
            f
        };
        let planned = follower(false);
        assert!(planned.path_cells.len() >= 3, "{:?}", planned.path_m);
        // A step off the first corner (as 30° headings leave the robot), from where the
        // waypoint after it is already in view.
        let corner = planned.path_m[1];
        let pose = (0..8)
            .map(|k| {
                let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
                BasePose {
                    x_m: corner.0 + 0.25 * a.cos(),
                    y_m: corner.1 + 0.25 * a.sin(),
                    yaw_rad: 0.0,
                }
            })
            .find(|p| {
                let c = g.world_to_cell(p.x_m, p.y_m).unwrap();
                m.is_passable(c)
                    && line_of_sight(&m, c, planned.path_cells[1])
                    && line_of_sight(&m, c, planned.path_cells[2])
            })
            .expect("a pose beside the corner that sees past it");
        let mut plain = follower(false);
        assert!(!plain.next_action(pose, &g, &m).unwrap().replanned);
        assert_eq!(plain.next, 1, "without skipping: back to the corner");
        let mut skipping = follower(true);
        assert!(!skipping.next_action(pose, &g, &m).unwrap().replanned);
        let here = g.world_to_cell(pose.x_m, pose.y_m).unwrap();
        assert!(skipping.next >= 2, "{}", skipping.next);
        assert!(line_of_sight(&m, here, skipping.path_cells[skipping.next]));
        if let Some(&beyond) = skipping.path_cells.get(skipping.next + 1) {
            assert!(!line_of_sight(&m, here, beyond), "the farthest one in view");
        }
    }

    #[test]
    fn follower_reaches_the_goal_with_primitive_actions_and_replans() {
        let mut g = room_with_wall();
        let mut m = g.traversable(0.18, UnknownCells::Blocked);
        let mut pose = BasePose {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.0,
        };
        let mut follower = PathFollower::new(FollowerConfig::default(), 5.0, 1.0);
        let mut stopped = false;
        for step in 0..200 {
            if step == 10 {
                // A new obstacle appears on the planned route near the wall's end.
                g.fill_rect(
                    CellRect {
                        col0: 40,
                        row0: 55,
                        col1: 80,
                        row1: 80,
                    },
                    CellState::Obstacle,
                );
                g.fill_rect(
                    CellRect {
                        col0: 58,
                        row0: 0,
                        col1: 62,
                        row1: 20,
                    },
                    CellState::Free,
                );
                m = g.traversable(0.18, UnknownCells::Blocked);
            }
            let s = follower.next_action(pose, &g, &m).unwrap();
            if s.action == Action::Stop {
                stopped = true;
                break;
            }
            pose = apply(pose, s.action);
            let c = g.world_to_cell(pose.x_m, pose.y_m).unwrap();
            assert_ne!(
                g.get(c),
                Some(CellState::Obstacle),
                "collided at step {step}"
            );
        }
        assert!(stopped);
        assert!((pose.x_m - 5.0).hypot(pose.y_m - 1.0) <= 0.25);
        assert!(follower.plans() >= 2, "replanned after the map changed");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn astar_is_collision_free_and_no_longer_than_dijkstra(
            cells in proptest::collection::vec(proptest::bool::weighted(0.25), 30 * 30),
            s in (0u32..30, 0u32..30), t in (0u32..30, 0u32..30),
        ) {
            let states = cells.iter().map(|&o| if o { CellState::Obstacle } else { CellState::Free }).collect();
            let g = OccupancyGrid::from_cells(0.0, 0.0, 0.1, 30, 30, states).unwrap();
            let m = g.traversable(0.0, UnknownCells::Blocked);
            let (s, t) = (CellIndex::new(s.0, s.1), CellIndex::new(t.0, t.1));
            prop_assume!(m.is_passable(s) && m.is_passable(t));
            let dijkstra = geodesic_from(&m, s).distance_m(t);
            if let (Ok(reuse), Some(d)) = (path_from_distance(&m, &geodesic_from(&m, s), t), dijkstra) {
                prop_assert!((reuse.length_m - d).abs() < 1e-6);
                prop_assert_eq!(reuse.cells.first(), Some(&s));
                prop_assert!(reuse.cells.iter().all(|&c| m.is_passable(c)));
                let walked: f64 = reuse.cells.windows(2).map(|q| {
                    let diag = q[0].col != q[1].col && q[0].row != q[1].row;
                    if diag { std::f64::consts::SQRT_2 * 0.1 } else { 0.1 }
                }).sum();
                prop_assert!((walked - d).abs() < 1e-4, "walked {} vs {}", walked, d);
            }
            match astar(&m, s, t) {
                Ok(p) => {
                    let d = dijkstra.unwrap();
                    prop_assert!(p.length_m <= d + 1e-4, "A* {} vs Dijkstra {}", p.length_m, d);
                    prop_assert!(p.length_m + 1e-4 >= d);
                    prop_assert!(p.cells.iter().all(|&c| m.is_passable(c)));
                    for pair in p.cells.windows(2) {
                        let dc = (i64::from(pair[0].col) - i64::from(pair[1].col)).abs();
                        let dr = (i64::from(pair[0].row) - i64::from(pair[1].row)).abs();
                        prop_assert!(dc <= 1 && dr <= 1 && dc + dr > 0);
                    }
                }
                Err(e) => {
                    prop_assert_eq!(e, PlanError::NoPath);
                    prop_assert!(dijkstra.is_none());
                }
            }
        }
    }
}
