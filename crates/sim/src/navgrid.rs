//! Ground truth for the metrics (never given to the agent): the navigable floor on
//! `cgfm-core`'s 5 cm `OccupancyGrid` and geodesic distances with core's geodesics.
//!
//! Rasterisation: a cell is an obstacle if it lies outside every room or its centre is
//! within the robot radius of a blocking footprint (the exact inflation the body's
//! collision uses), so `traversable(0)` of that grid is the set of cells the body's
//! centre may occupy. Mesh objects and mesh structure count by their triangles sliced to
//! the body's height band (`MeshGeometry::footprints`, the body's own obstacles).

use cgfm_core::{
    CellIndex, CellState, DistanceField, OccupancyGrid, TraversableMask, UnknownCells,
    geodesic_from_sources,
};

use crate::body::BodyConfig;
use crate::error::SceneError;
use crate::mesh::MeshGeometry;
use crate::scene::Scene;

/// Cell size of the ground-truth grid.
pub const NAV_RESOLUTION_M: f64 = 0.05;

/// The navigable floor of one scene.
#[derive(Clone, Debug)]
pub struct NavGrid {
    grid: OccupancyGrid,
    mask: TraversableMask,
}

/// Geodesic distances to a set of targets (e.g. one goal's viewpoints).
#[derive(Clone, Debug)]
pub struct GoalDistance {
    field: DistanceField,
    targets_m: Vec<[f64; 2]>,
}

impl NavGrid {
    pub fn build(scene: &Scene, body: &BodyConfig) -> Result<Self, SceneError> {
        Self::build_with_meshes(scene, &MeshGeometry::new(scene), body)
    }

    /// `build` with the scene's meshes already prepared.
    pub fn build_with_meshes(
        scene: &Scene,
        meshes: &MeshGeometry,
        body: &BodyConfig,
    ) -> Result<Self, SceneError> {
        let (lo, hi) = scene.bounds_m();
        let res = NAV_RESOLUTION_M;
        let origin = [lo[0] - 2.0 * res, lo[1] - 2.0 * res];
        let width = ((hi[0] - origin[0]) / res).ceil() as u32 + 2;
        let height = ((hi[1] - origin[1]) / res).ceil() as u32 + 2;
        let centre = |col: u32, row: u32| {
            [
                origin[0] + (f64::from(col) + 0.5) * res,
                origin[1] + (f64::from(row) + 0.5) * res,
            ]
        };
        let mut cells = vec![CellState::Obstacle; width as usize * height as usize];
        for row in 0..height {
            for col in 0..width {
                if scene.room_at(centre(col, row)).is_some() {
                    cells[row as usize * width as usize + col as usize] = CellState::Free;
                }
            }
        }
        let r = body.radius_m;
        let solids = scene.walls.iter().map(|w| &w.shape).chain(
            scene
                .objects
                .iter()
                .filter(|o| o.mesh.is_none())
                .map(|o| &o.shape),
        );
        // Every cell within the body's radius of a blocking footprint (bounds `a`–`b`,
        // distance `dist`) is an obstacle.
        let mut block = |a: [f64; 2], b: [f64; 2], dist: &dyn Fn([f64; 2]) -> f64| {
            let c0 = (((a[0] - r - origin[0]) / res).floor().max(0.0) as u32).min(width - 1);
            let c1 = (((b[0] + r - origin[0]) / res).ceil().max(0.0) as u32).min(width - 1);
            let r0 = (((a[1] - r - origin[1]) / res).floor().max(0.0) as u32).min(height - 1);
            let r1 = (((b[1] + r - origin[1]) / res).ceil().max(0.0) as u32).min(height - 1);
            for row in r0..=r1 {
                for col in c0..=c1 {
                    if dist(centre(col, row)) < r {
                        cells[row as usize * width as usize + col as usize] = CellState::Obstacle;
                    }
                }
            }
        };
        for shape in solids.filter(|s| body.blocks(s)) {
            let (a, b) = shape.footprint_aabb();
            block(a, b, &|p| shape.footprint_distance_m(p));
        }
        for footprint in meshes.footprints(body) {
            block(footprint.min, footprint.max, &|p| footprint.distance_m(p));
        }
        let grid = OccupancyGrid::from_cells(origin[0], origin[1], res, width, height, cells)
            .map_err(|e| {
                SceneError::Invalid(format!("scene too large for the navigable grid: {e}"))
            })?;
        let mask = grid.traversable(0.0, UnknownCells::Blocked);
        Ok(Self { grid, mask })
    }

    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    pub fn mask(&self) -> &TraversableMask {
        &self.mask
    }

    pub fn cell_of(&self, p: [f64; 2]) -> Option<CellIndex> {
        self.grid.world_to_cell(p[0], p[1])
    }

    pub fn cell_centre(&self, cell: CellIndex) -> [f64; 2] {
        let (x, y) = self.grid.cell_center_m(cell);
        [x, y]
    }

    /// Whether the cell containing `p` is navigable.
    pub fn is_navigable(&self, p: [f64; 2]) -> bool {
        self.cell_of(p).is_some_and(|c| self.mask.is_passable(c))
    }

    /// Every navigable cell.
    pub fn navigable_cells(&self) -> impl Iterator<Item = CellIndex> + '_ {
        let w = self.mask.width();
        self.mask
            .passable()
            .iter()
            .enumerate()
            .filter(|(_, p)| **p)
            .map(move |(i, _)| CellIndex::new(i as u32 % w, i as u32 / w))
    }

    /// Whether the straight segment a→b stays on navigable cells (sampled at ¼ cell).
    pub fn segment_navigable(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let length = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = ((length / (NAV_RESOLUTION_M / 4.0)).ceil() as usize).max(1);
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            self.is_navigable([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
        })
    }

    /// Geodesic distances to the nearest of `targets_m` (navigable points; others are
    /// ignored).
    pub fn distance_to(&self, targets_m: &[[f64; 2]]) -> GoalDistance {
        let sources: Vec<CellIndex> = targets_m.iter().filter_map(|p| self.cell_of(*p)).collect();
        let field = geodesic_from_sources(&self.mask, &sources, f64::INFINITY);
        GoalDistance {
            field,
            targets_m: targets_m.to_vec(),
        }
    }

    /// Geodesic distance from a continuous point to the nearest target: straight-line if
    /// a target is in navigable line of sight within 1 m, otherwise through the
    /// neighbouring cells' geodesic distances. `None` if unreachable.
    pub fn geodesic_m(&self, goal: &GoalDistance, p: [f64; 2]) -> Option<f64> {
        let mut best = f64::INFINITY;
        for t in &goal.targets_m {
            let d = (t[0] - p[0]).hypot(t[1] - p[1]);
            if d < best && d <= 1.0 && self.segment_navigable(p, *t) {
                best = d;
            }
        }
        let (col, row) = self.grid.world_to_cell_signed(p[0], p[1]);
        for radius in [1i64, 2, 4] {
            for dr in -radius..=radius {
                for dc in -radius..=radius {
                    let (c, r) = (col + dc, row + dr);
                    if c < 0
                        || r < 0
                        || c >= i64::from(self.mask.width())
                        || r >= i64::from(self.mask.height())
                    {
                        continue;
                    }
                    let cell = CellIndex::new(c as u32, r as u32);
                    let Some(d_cell) = goal.field.distance_m(cell) else {
                        continue;
                    };
                    let q = self.cell_centre(cell);
                    let d = d_cell + (q[0] - p[0]).hypot(q[1] - p[1]);
                    if d < best {
                        best = d;
                    }
                }
            }
            if best.is_finite() {
                break;
            }
        }
        best.is_finite().then_some(best)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{OrientedBox, Room, SCENE_FORMAT_VERSION, Wall};

    /// An 8 m × 4 m room split by a wall at x = 4 with a 1 m gap at y ∈ [3, 4].
    fn two_rooms() -> Scene {
        let wall = |x: f64, y: f64, sx: f64, sy: f64| Wall {
            shape: OrientedBox::resting(x, y, 0.0, [sx, sy, 2.5], 0.0),
            colour: "white".into(),
        };
        let room = |name: &str, x0: f64, x1: f64| Room {
            name: name.into(),
            kind: "office".into(),
            min_m: [x0, 0.0],
            max_m: [x1, 4.0],
            floor_colour: "grey".into(),
        };
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "two".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![room("west", 0.0, 4.0), room("east", 4.0, 8.0)],
            walls: vec![wall(4.0, 1.5, 0.1, 3.0)],
            doors: vec![],
            objects: vec![],
            structure_meshes: vec![],
        }
    }

    #[test]
    fn geodesic_goes_around_the_wall() {
        let scene = two_rooms();
        let nav = NavGrid::build(&scene, &BodyConfig::default()).expect("grid");
        assert!(!nav.is_navigable([4.0, 1.0]), "wall");
        assert!(!nav.is_navigable([3.9, 1.0]), "inflated wall");
        assert!(nav.is_navigable([3.5, 1.0]));
        let target = nav.cell_centre(nav.cell_of([5.0, 1.0]).expect("cell"));
        let goal = nav.distance_to(&[target]);
        let d = nav.geodesic_m(&goal, [3.0, 1.0]).expect("reachable");
        // Around the inflated wall end (3.95..4.05, 3.17): 2·√(0.95² + 2.17²) ≈ 4.74 in
        // the plane; core's 8-connected metric (octile) gives up to ≈ 8 % more.
        assert!(d > 4.7 && d < 5.5, "{d}");
        // Next to the target, straight-line distance is exact.
        let near = nav
            .geodesic_m(&goal, [target[0] + 0.24, target[1]])
            .expect("reachable");
        assert!((near - 0.24).abs() < 1e-9, "{near}");
    }
}
