//! Frontier candidates C_t = {f_1, …, f_M} (paper §II-B2): cells of explored free space
//! next to unknown space, clustered into 8-connected components; components smaller
//! than `min_cluster_size_m` are dropped, and each survivor is reduced to one waypoint
//! the robot can reach (the reachable traversable cell nearest the cluster centroid).
//!
//! Ordering is deterministic: clusters come in row-major order of their first cell.
//! Unlike ApexNav we do not split long frontiers (PCA); a long frontier is one candidate
//! whose waypoint is its centroid's nearest reachable cell.

use serde::{Deserialize, Serialize};

use crate::geodesic::DistanceField;
use crate::grid::{CellIndex, CellState, OccupancyGrid, TraversableMask, flood_fill_8};

/// Frontier extraction parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontierConfig {
    /// Clusters with fewer cells than this length (metres / resolution) are dropped.
    pub min_cluster_size_m: f64,
    /// When no cluster cell is reachable, look this far from the centroid for a waypoint.
    pub waypoint_search_radius_m: f64,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        Self {
            min_cluster_size_m: 0.5,
            waypoint_search_radius_m: 1.0,
        }
    }
}

/// One frontier cluster reduced to a waypoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frontier {
    /// The cluster's cells, row-major order.
    pub cells: Vec<CellIndex>,
    /// Cluster length estimate: cell count × resolution.
    pub size_m: f64,
    /// Mean position of the cluster's cells.
    pub centroid_m: (f64, f64),
    /// Where the robot should go to look past the frontier.
    pub waypoint: CellIndex,
    pub waypoint_m: (f64, f64),
    /// Geodesic travel distance from the robot to the waypoint.
    pub travel_distance_m: f64,
}

/// Whether a cell is a frontier cell: explored, free, with an unknown 4-neighbour.
pub fn is_frontier_cell(grid: &OccupancyGrid, cell: CellIndex) -> bool {
    if !grid.contains(cell) {
        return false;
    }
    let i = grid.index(cell);
    if grid.state_at_index(i) != CellState::Free || !grid.explored_mask()[i] {
        return false;
    }
    let (w, h) = (grid.width(), grid.height());
    let unknown = |c: u32, r: u32| {
        grid.state_at_index(r as usize * w as usize + c as usize) == CellState::Unknown
    };
    (cell.col > 0 && unknown(cell.col - 1, cell.row))
        || (cell.col + 1 < w && unknown(cell.col + 1, cell.row))
        || (cell.row > 0 && unknown(cell.col, cell.row - 1))
        || (cell.row + 1 < h && unknown(cell.col, cell.row + 1))
}

/// Frontier clusters with reachable waypoints. `robot_distance` is the geodesic from
/// the robot over `traversable` (e.g. [`crate::geodesic::geodesic_from`]); clusters
/// without a reachable waypoint are left out.
pub fn extract_frontiers(
    grid: &OccupancyGrid,
    traversable: &TraversableMask,
    robot_distance: &DistanceField,
    config: &FrontierConfig,
) -> Vec<Frontier> {
    let (w, h) = (grid.width() as usize, grid.height() as usize);
    if traversable.width() != grid.width() || robot_distance.width() != grid.width() {
        return Vec::new();
    }
    let res = grid.resolution_m();
    let min_cells = (config.min_cluster_size_m / res).ceil().max(1.0) as usize;
    let mut is_frontier = vec![false; w * h];
    for row in 0..grid.height() {
        for col in 0..grid.width() {
            let c = CellIndex::new(col, row);
            if is_frontier_cell(grid, c) {
                is_frontier[grid.index(c)] = true;
            }
        }
    }
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    for start in 0..w * h {
        if !is_frontier[start] || seen[start] {
            continue;
        }
        let mut cluster = Vec::new();
        flood_fill_8(
            w,
            h,
            start,
            &mut seen,
            |j| is_frontier[j],
            |i| cluster.push(i),
        );
        if cluster.len() < min_cells {
            continue;
        }
        cluster.sort_unstable();
        let cells: Vec<CellIndex> = cluster.iter().map(|&i| grid.cell_at(i)).collect();
        let (sx, sy) = cells.iter().fold((0.0, 0.0), |(sx, sy), &c| {
            let (x, y) = grid.cell_center_m(c);
            (sx + x, sy + y)
        });
        let centroid_m = (sx / cells.len() as f64, sy / cells.len() as f64);
        let waypoint = nearest_reachable(grid, robot_distance, centroid_m, cells.iter().copied())
            .or_else(|| {
                let r = (config.waypoint_search_radius_m / res).ceil() as i64;
                let centre = grid.world_to_cell(centroid_m.0, centroid_m.1)?;
                let window = (-r..=r)
                    .flat_map(move |dr| (-r..=r).map(move |dc| (dc, dr)))
                    .filter_map(|(dc, dr)| {
                        let (c, rr) = (i64::from(centre.col) + dc, i64::from(centre.row) + dr);
                        (c >= 0
                            && rr >= 0
                            && c < w as i64
                            && rr < h as i64
                            && dc * dc + dr * dr <= r * r)
                            .then(|| CellIndex::new(c as u32, rr as u32))
                    });
                nearest_reachable(grid, robot_distance, centroid_m, window)
            });
        let Some(waypoint) = waypoint else {
            continue;
        };
        let travel_distance_m = robot_distance.distance_m(waypoint).unwrap_or(f64::INFINITY);
        out.push(Frontier {
            size_m: cells.len() as f64 * res,
            cells,
            centroid_m,
            waypoint,
            waypoint_m: grid.cell_center_m(waypoint),
            travel_distance_m,
        });
    }
    out
}

/// The reachable cell among `candidates` nearest to `target_m` (first on ties).
fn nearest_reachable(
    grid: &OccupancyGrid,
    robot_distance: &DistanceField,
    target_m: (f64, f64),
    candidates: impl Iterator<Item = CellIndex>,
) -> Option<CellIndex> {
    candidates
        .filter(|&c| robot_distance.is_reachable(c))
        .map(|c| {
            let (x, y) = grid.cell_center_m(c);
            (c, (x - target_m.0).powi(2) + (y - target_m.1).powi(2))
        })
        .fold(None::<(CellIndex, f64)>, |best, (c, d)| match best {
            Some((_, bd)) if bd <= d => best,
            _ => Some((c, d)),
        })
        .map(|(c, _)| c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geodesic::geodesic_from;
    use crate::grid::{CellRect, UnknownCells};
    use proptest::prelude::*;

    #[test]
    fn corridor_opening_gives_one_frontier() {
        // 6 m × 4 m known room on the left, unknown on the right, wall with a 1 m door.
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.05, 200, 80).unwrap();
        g.fill_rect(
            CellRect {
                col0: 0,
                row0: 0,
                col1: 120,
                row1: 80,
            },
            CellState::Free,
        );
        g.fill_rect(
            CellRect {
                col0: 119,
                row0: 0,
                col1: 120,
                row1: 80,
            },
            CellState::Obstacle,
        );
        g.fill_rect(
            CellRect {
                col0: 119,
                row0: 30,
                col1: 120,
                row1: 50,
            },
            CellState::Free,
        );
        // A speck of unknown inside the room is too small to be a frontier.
        g.set(CellIndex::new(40, 40), CellState::Unknown).unwrap();
        let m = g.traversable(0.18, UnknownCells::Blocked);
        let d = geodesic_from(&m, g.world_to_cell(1.0, 2.0).unwrap());
        let f = extract_frontiers(&g, &m, &d, &FrontierConfig::default());
        assert_eq!(f.len(), 1, "{f:?}");
        assert_eq!(f[0].cells.len(), 20);
        assert!((f[0].size_m - 1.0).abs() < 1e-9);
        assert!((f[0].centroid_m.0 - 5.975).abs() < 1e-9 && (f[0].centroid_m.1 - 2.0).abs() < 1e-9);
        assert!(m.is_passable(f[0].waypoint));
        assert!(f[0].travel_distance_m > 4.5 && f[0].travel_distance_m < 5.5);
        // An unreachable room's frontier is left out.
        let d_none = geodesic_from(&m, CellIndex::new(150, 40));
        assert!(extract_frontiers(&g, &m, &d_none, &FrontierConfig::default()).is_empty());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn frontier_cells_are_explored_free_next_to_unknown(
            states in proptest::collection::vec(0u8..3, 30 * 30),
        ) {
            let cells = states.iter().map(|&s| CellState::from_code(s).unwrap()).collect();
            let g = OccupancyGrid::from_cells(0.0, 0.0, 0.1, 30, 30, cells).unwrap();
            let m = g.traversable(0.0, UnknownCells::Blocked);
            let sources: Vec<CellIndex> = (0..g.len()).map(|i| g.cell_at(i)).filter(|&c| m.is_passable(c)).collect();
            let d = crate::geodesic::geodesic_from_sources(&m, &sources, f64::INFINITY);
            let cfg = FrontierConfig { min_cluster_size_m: 0.1, waypoint_search_radius_m: 0.5 };
            let frontiers = extract_frontiers(&g, &m, &d, &cfg);
            for f in &frontiers {
                prop_assert!(d.is_reachable(f.waypoint));
                for &c in &f.cells {
                    prop_assert_eq!(g.get(c), Some(CellState::Free));
                    prop_assert!(g.is_explored(c));
                    let n = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)].iter().any(|&(dc, dr)| {
                        let (cc, rr) = (i64::from(c.col) + dc, i64::from(c.row) + dr);
                        cc >= 0 && rr >= 0 && cc < 30 && rr < 30
                            && g.get(CellIndex::new(cc as u32, rr as u32)) == Some(CellState::Unknown)
                    });
                    prop_assert!(n);
                }
            }
            // Deterministic order: by first cell.
            let firsts: Vec<usize> = frontiers.iter().map(|f| g.index(f.cells[0])).collect();
            let mut sorted = firsts.clone();
            sorted.sort_unstable();
            prop_assert_eq!(firsts, sorted);
        }
    }
}
