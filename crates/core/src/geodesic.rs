//! Geodesic distance over the robot's traversable space (paper §II-B2: d_geo).
//!
//! 8-connected Dijkstra with unit steps and √2 diagonals; a diagonal step is allowed only
//! when both cells it cuts past are passable, so paths never squeeze between two obstacle
//! corners. Octile distances are never shorter than the straight line, so
//! d_geo ≥ Euclidean holds by construction.
//!
//! The queue is a ring of four buckets of width one cell (a step of at most √2 lands at
//! most two buckets ahead). Because every edge weighs at least one cell, no cell in the
//! lowest non-empty bucket can improve another cell of the same bucket, so the whole
//! bucket is final when reached: the distances are Dijkstra's (property-tested against
//! the binary-heap version) at O(1) per queue operation. Distances are in cells (`f32`) inside
//! and metres at the API.

use crate::grid::{CellIndex, OccupancyGrid, TraversableMask};

/// √2 as used for diagonal steps everywhere (geodesics, field, A*).
pub const DIAGONAL_STEP_CELLS: f32 = std::f32::consts::SQRT_2;

/// The 8 neighbours as (dcol, drow, step length in cells); orthogonal first.
pub(crate) const NEIGHBOURS: [(i32, i32, f32); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, DIAGONAL_STEP_CELLS),
    (-1, 1, DIAGONAL_STEP_CELLS),
    (1, -1, DIAGONAL_STEP_CELLS),
    (-1, -1, DIAGONAL_STEP_CELLS),
];

/// Geodesic distances from a set of sources to every cell of a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct DistanceField {
    width: u32,
    height: u32,
    resolution_m: f64,
    /// Distance in cells; `f32::INFINITY` where unreachable.
    dist_cells: Vec<f32>,
}

impl DistanceField {
    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }

    /// Geodesic distance in metres, `None` if unreachable or outside the grid.
    pub fn distance_m(&self, cell: CellIndex) -> Option<f64> {
        if cell.col >= self.width || cell.row >= self.height {
            return None;
        }
        let d = self.dist_cells[cell.row as usize * self.width as usize + cell.col as usize];
        d.is_finite().then(|| f64::from(d) * self.resolution_m)
    }

    /// Whether the cell was reached.
    pub fn is_reachable(&self, cell: CellIndex) -> bool {
        self.distance_m(cell).is_some()
    }

    /// Row-major distances in cells (`INFINITY` = unreachable).
    pub fn distances_cells(&self) -> &[f32] {
        &self.dist_cells
    }

    /// Number of reached cells.
    pub fn reachable_count(&self) -> usize {
        self.dist_cells.iter().filter(|d| d.is_finite()).count()
    }
}

/// Marks a blocked cell in [`GeodesicScratch::dist`]: any negative value.
pub(crate) const BLOCKED: f32 = -1.0;

/// Reusable buffers for repeated Dijkstra runs on a padded grid: one distance array in
/// which blocked cells hold [`BLOCKED`] (so a relaxation needs a single load and
/// compare) and the bucket ring.
#[derive(Clone, Debug, Default)]
pub struct GeodesicScratch {
    pub(crate) dist: Vec<f32>,
    pub(crate) buckets: [Vec<u32>; 4],
}

impl GeodesicScratch {
    /// Size the buffers for a padded area of `len` cells, all blocked;
    /// the caller opens passable cells with `dist[i] = f32::INFINITY`.
    pub(crate) fn reset(&mut self, len: usize) {
        self.dist.clear();
        self.dist.resize(len, BLOCKED);
        for b in &mut self.buckets {
            b.clear();
        }
    }
}

/// Bucket-queue Dijkstra on a padded grid of row stride `pw`: the caller has reset the
/// scratch and opened the passable cells (the one-cell border stays blocked, so no
/// bounds checks are needed). `seeds` are (padded index, initial distance in cells)
/// and are accepted even if blocked (a robot standing in an inflated margin can still
/// leave it). Cells at distance ≥ `max_dist_cells` are not entered. On return
/// `scratch.dist` holds the distances (∞ unreached, negative blocked).
pub(crate) fn padded_dijkstra(
    pw: usize,
    seeds: &[(usize, f32)],
    max_dist_cells: f32,
    scratch: &mut GeodesicScratch,
) {
    let GeodesicScratch { dist, buckets } = scratch;
    let mut pending: Vec<(usize, f32)> = seeds
        .iter()
        .copied()
        .filter(|&(i, d)| i < dist.len() && d.is_finite() && d >= 0.0 && d < max_dist_cells)
        .collect();
    pending.sort_by(|a, b| b.1.total_cmp(&a.1).then(b.0.cmp(&a.0)));
    let mut bucket = 0usize;
    let mut current: Vec<u32> = Vec::new();
    loop {
        if buckets.iter().all(Vec::is_empty) {
            match pending.last() {
                None => break,
                Some(&(_, d)) => bucket = bucket.max(d as usize),
            }
        }
        // Inject the seeds whose bucket has come.
        while let Some(&(i, d)) = pending.last() {
            if d as usize > bucket {
                break;
            }
            pending.pop();
            if !(d >= dist[i] && dist[i] >= 0.0) {
                dist[i] = d;
                buckets[(d as usize) & 3].push(i as u32);
            }
        }
        std::mem::swap(&mut current, &mut buckets[bucket & 3]);
        let bucket_lo = bucket as f32;
        for &iu in &current {
            let i = iu as usize;
            let d = dist[i];
            // Entries whose cell improved into an earlier bucket are stale; a cell queued
            // twice in one bucket is expanded twice, which changes nothing the second time.
            if d < bucket_lo {
                continue;
            }
            // Steps land one or two buckets ahead (the slot is taken from the rounded
            // sum itself). A final or blocked neighbour never passes `nd < dist[j]`.
            let nd = d + 1.0;
            if nd < max_dist_cells {
                let slot = (nd as usize) & 3;
                for j in [i + 1, i - 1, i + pw, i - pw] {
                    if nd < dist[j] {
                        dist[j] = nd;
                        buckets[slot].push(j as u32);
                    }
                }
            }
            let nd = d + DIAGONAL_STEP_CELLS;
            if nd < max_dist_cells {
                let slot = (nd as usize) & 3;
                let open = |x: usize| dist[x] >= 0.0;
                let (e, w, n, s) = (open(i + 1), open(i - 1), open(i + pw), open(i - pw));
                for (j, ok) in [
                    (i + pw + 1, e && n),
                    (i + pw - 1, w && n),
                    (i - pw + 1, e && s),
                    (i - pw - 1, w && s),
                ] {
                    if ok && nd < dist[j] {
                        dist[j] = nd;
                        buckets[slot].push(j as u32);
                    }
                }
            }
        }
        current.clear();
        bucket += 1;
    }
}

/// Geodesic distance from one cell to every traversable cell.
/// Geodesic distances from a robot at (x, y): from the passable cell nearest to it within
/// `snap_radius_m`, the radius widening by that step up to `max_snap_radius_m` (inflation
/// can cover the robot's own cell; a robot wedged deeper in the margin looks farther
/// rather than nowhere). `None` when no passable cell is that close, or the step is not
/// positive and the first radius finds none.
pub fn geodesic_from_point(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    (x_m, y_m): (f64, f64),
    snap_radius_m: f64,
    max_snap_radius_m: f64,
) -> Option<DistanceField> {
    let mut radius_m = snap_radius_m;
    loop {
        if let Some(start) = nearest_passable(grid, mask, x_m, y_m, radius_m) {
            return Some(geodesic_from(mask, start));
        }
        radius_m += snap_radius_m;
        if radius_m > max_snap_radius_m + 1e-9 || snap_radius_m <= 0.0 {
            return None;
        }
    }
}

/// The passable cell nearest to (x, y) within `radius_m` (ties: the first in row-major
/// order of the offsets).
fn nearest_passable(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    x_m: f64,
    y_m: f64,
    radius_m: f64,
) -> Option<CellIndex> {
    let (col, row) = grid.world_to_cell_signed(x_m, y_m);
    let r = (radius_m / grid.resolution_m()).ceil() as i64;
    let mut best: Option<(CellIndex, i64)> = None;
    for dr in -r..=r {
        for dc in -r..=r {
            let d2 = dr * dr + dc * dc;
            let (c, rr) = (col + dc, row + dr);
            if d2 > r * r
                || c < 0
                || rr < 0
                || c >= i64::from(grid.width())
                || rr >= i64::from(grid.height())
            {
                continue;
            }
            let cell = CellIndex::new(c as u32, rr as u32);
            if mask.is_passable(cell) && best.is_none_or(|(_, bd)| d2 < bd) {
                best = Some((cell, d2));
            }
        }
    }
    best.map(|(cell, _)| cell)
}

pub fn geodesic_from(mask: &TraversableMask, source: CellIndex) -> DistanceField {
    geodesic_from_sources(mask, &[source], f64::INFINITY)
}

/// Geodesic distance from one cell, only up to `radius_m` (cells farther are unreachable).
pub fn geodesic_bounded(mask: &TraversableMask, source: CellIndex, radius_m: f64) -> DistanceField {
    geodesic_from_sources(mask, &[source], radius_m)
}

/// Distance to the nearest of several sources (e.g. all viewpoints of a goal), bounded
/// by `radius_m` (`f64::INFINITY` for none). Sources outside the grid are ignored.
pub fn geodesic_from_sources(
    mask: &TraversableMask,
    sources: &[CellIndex],
    radius_m: f64,
) -> DistanceField {
    let mut scratch = GeodesicScratch::default();
    geodesic_with_scratch(mask, sources, radius_m, &mut scratch)
}

/// [`geodesic_from_sources`] reusing buffers across calls.
pub fn geodesic_with_scratch(
    mask: &TraversableMask,
    sources: &[CellIndex],
    radius_m: f64,
    scratch: &mut GeodesicScratch,
) -> DistanceField {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let max_cells = if radius_m.is_nan() {
        0.0
    } else {
        (radius_m / mask.resolution_m()) as f32
    };
    let pw = w + 2;
    scratch.reset(pw * (h + 2));
    let passable = mask.passable();
    for row in 0..h {
        let dst = (row + 1) * pw + 1;
        for (d, &p) in scratch.dist[dst..dst + w]
            .iter_mut()
            .zip(&passable[row * w..row * w + w])
        {
            if p {
                *d = f32::INFINITY;
            }
        }
    }
    let seeds: Vec<(usize, f32)> = sources
        .iter()
        .filter(|c| (c.col as usize) < w && (c.row as usize) < h)
        .map(|c| ((c.row as usize + 1) * pw + c.col as usize + 1, 0.0))
        .collect();
    padded_dijkstra(pw, &seeds, max_cells, scratch);
    let mut dist_cells = vec![f32::INFINITY; w * h];
    for row in 0..h {
        let src = (row + 1) * pw + 1;
        for (out, &d) in dist_cells[row * w..row * w + w]
            .iter_mut()
            .zip(&scratch.dist[src..src + w])
        {
            if d >= 0.0 {
                *out = d;
            }
        }
    }
    DistanceField {
        width: w as u32,
        height: h as u32,
        resolution_m: mask.resolution_m(),
        dist_cells,
    }
}

/// Textbook binary-heap Dijkstra with the same step rules: the reference the bucket
/// queue is tested and benchmarked against.
pub fn geodesic_binary_heap(mask: &TraversableMask, source: CellIndex) -> DistanceField {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let (w, h) = (mask.width() as i32, mask.height() as i32);
    let p = mask.passable();
    let mut dist = vec![f32::INFINITY; (w * h) as usize];
    if source.col < mask.width() && source.row < mask.height() {
        let s = (source.row as i32 * w + source.col as i32) as usize;
        dist[s] = 0.0;
        let mut heap = BinaryHeap::new();
        heap.push(Reverse((0u32, s)));
        while let Some(Reverse((bits, i))) = heap.pop() {
            let d = f32::from_bits(bits);
            if d > dist[i] {
                continue;
            }
            let (c, r) = (i as i32 % w, i as i32 / w);
            for &(dc, dr, step) in &NEIGHBOURS {
                let (nc, nr) = (c + dc, r + dr);
                if nc < 0 || nr < 0 || nc >= w || nr >= h {
                    continue;
                }
                let j = (nr * w + nc) as usize;
                if !p[j] {
                    continue;
                }
                if dc != 0 && dr != 0 && (!p[(r * w + nc) as usize] || !p[(nr * w + c) as usize]) {
                    continue;
                }
                if d + step < dist[j] {
                    dist[j] = d + step;
                    heap.push(Reverse(((d + step).to_bits(), j)));
                }
            }
        }
    }
    DistanceField {
        width: mask.width(),
        height: mask.height(),
        resolution_m: mask.resolution_m(),
        dist_cells: dist,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{CellRect, CellState, OccupancyGrid, UnknownCells};
    use proptest::prelude::*;

    fn random_grid(cells: &[bool], w: u32, h: u32) -> OccupancyGrid {
        let states = cells
            .iter()
            .map(|&o| {
                if o {
                    CellState::Obstacle
                } else {
                    CellState::Free
                }
            })
            .collect();
        OccupancyGrid::from_cells(0.0, 0.0, 0.1, w, h, states).unwrap()
    }

    #[test]
    fn open_room_distances_are_octile() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.05, 50, 40).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        let m = g.traversable(0.0, UnknownCells::Blocked);
        let d = geodesic_from(&m, CellIndex::new(10, 10));
        assert_eq!(d.distance_m(CellIndex::new(10, 10)), Some(0.0));
        let straight = d.distance_m(CellIndex::new(30, 10)).unwrap();
        assert!((straight - 1.0).abs() < 1e-5, "{straight}");
        let diag = d.distance_m(CellIndex::new(20, 20)).unwrap();
        assert!((diag - 10.0 * 2f64.sqrt() * 0.05).abs() < 1e-5, "{diag}");
        assert_eq!(d.reachable_count(), 50 * 40);
    }

    #[test]
    fn wall_forces_a_detour_and_bounded_stops_at_radius() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.1, 30, 30).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        // Wall at col 15 from row 0 to row 24: go around its top end.
        g.fill_rect(
            CellRect {
                col0: 15,
                row0: 0,
                col1: 16,
                row1: 25,
            },
            CellState::Obstacle,
        );
        let m = g.traversable(0.0, UnknownCells::Blocked);
        let src = CellIndex::new(10, 5);
        let dst = CellIndex::new(20, 5);
        let d = geodesic_from(&m, src).distance_m(dst).unwrap();
        assert!(d > 3.0, "detour expected, got {d}");
        assert!(!geodesic_from(&m, src).is_reachable(CellIndex::new(15, 3)));
        let bounded = geodesic_bounded(&m, src, 1.0);
        assert!(bounded.is_reachable(CellIndex::new(10, 14)));
        assert!(!bounded.is_reachable(CellIndex::new(10, 16)));
        assert!(!bounded.is_reachable(dst));
    }

    #[test]
    fn no_corner_cutting_between_diagonal_obstacles() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.1, 3, 3).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        g.set(CellIndex::new(1, 0), CellState::Obstacle).unwrap();
        g.set(CellIndex::new(0, 1), CellState::Obstacle).unwrap();
        let m = g.traversable(0.0, UnknownCells::Blocked);
        let d = geodesic_from(&m, CellIndex::new(0, 0));
        assert!(!d.is_reachable(CellIndex::new(1, 1)));
    }

    #[test]
    fn multi_source_takes_the_nearest() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.1, 20, 1).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        let m = g.traversable(0.0, UnknownCells::Blocked);
        let d = geodesic_from_sources(
            &m,
            &[CellIndex::new(0, 0), CellIndex::new(19, 0)],
            f64::INFINITY,
        );
        assert!((d.distance_m(CellIndex::new(15, 0)).unwrap() - 0.4).abs() < 1e-6);
        assert!((d.distance_m(CellIndex::new(3, 0)).unwrap() - 0.3).abs() < 1e-6);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn bucket_queue_equals_heap_and_is_never_shorter_than_euclidean(
            cells in proptest::collection::vec(proptest::bool::weighted(0.3), 24 * 18),
            sc in 0u32..24, sr in 0u32..18,
        ) {
            let g = random_grid(&cells, 24, 18);
            let m = g.traversable(0.0, UnknownCells::Blocked);
            let src = CellIndex::new(sc, sr);
            prop_assume!(m.is_passable(src));
            let ours = geodesic_from(&m, src);
            let reference = geodesic_binary_heap(&m, src);
            for (i, (&a, &b)) in ours.distances_cells().iter().zip(reference.distances_cells()).enumerate() {
                prop_assert!(a == b || (a - b).abs() < 1e-4, "cell {i}: {a} vs {b}");
                if a.is_finite() {
                    let c = g.cell_at(i);
                    let dx = f64::from(c.col) - f64::from(sc);
                    let dy = f64::from(c.row) - f64::from(sr);
                    prop_assert!(f64::from(a) + 1e-4 >= (dx * dx + dy * dy).sqrt());
                }
            }
        }
    }
}
