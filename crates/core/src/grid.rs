//! The 2-D occupancy grid (paper §II-B2's "2D navigation grid") and the robot's traversable
//! space derived from it by inflating obstacles.
//!
//! Frames: the grid lies on the world floor (z = 0). Cell (col, row) covers
//! `[origin_x_m + col·res, origin_x_m + (col+1)·res) × [origin_y_m + row·res, …)`: row 0 is
//! the lowest y (ROS `map_server` images store the highest y first; `map_server` flips).

use serde::{Deserialize, Serialize};

use crate::error::GridError;

/// The largest grid we allocate (cells). 100 M cells = a 500 m square at 5 cm.
pub const MAX_GRID_CELLS: usize = 100_000_000;

/// What is known about one cell.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
#[repr(u8)]
pub enum CellState {
    /// Never observed.
    #[default]
    Unknown = 0,
    /// Observed and empty at the robot's body height.
    Free = 1,
    /// Observed to hold an obstacle in the height band.
    Obstacle = 2,
}

impl CellState {
    /// The byte code used in zero-copy payloads: 0 unknown, 1 free, 2 obstacle.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// Inverse of [`CellState::code`]; `None` for any other byte.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Unknown),
            1 => Some(Self::Free),
            2 => Some(Self::Obstacle),
            _ => None,
        }
    }
}

/// Index of one cell: column (along +x) and row (along +y).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CellIndex {
    pub col: u32,
    pub row: u32,
}

impl CellIndex {
    pub fn new(col: u32, row: u32) -> Self {
        Self { col, row }
    }
}

/// A half-open rectangle of cells `[col0, col1) × [row0, row1)`, e.g. the region a depth
/// frame changed. Empty when `col0 >= col1` or `row0 >= row1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CellRect {
    pub col0: u32,
    pub row0: u32,
    pub col1: u32,
    pub row1: u32,
}

impl CellRect {
    /// The empty rectangle (identity of [`CellRect::union`]).
    pub const EMPTY: Self = Self {
        col0: u32::MAX,
        row0: u32::MAX,
        col1: 0,
        row1: 0,
    };

    pub fn is_empty(&self) -> bool {
        self.col0 >= self.col1 || self.row0 >= self.row1
    }

    /// Smallest rectangle holding both.
    pub fn union(self, other: Self) -> Self {
        if self.is_empty() {
            return other;
        }
        if other.is_empty() {
            return self;
        }
        Self {
            col0: self.col0.min(other.col0),
            row0: self.row0.min(other.row0),
            col1: self.col1.max(other.col1),
            row1: self.row1.max(other.row1),
        }
    }

    /// Grow by `cells` on every side, clipped to a `width × height` grid.
    pub fn expanded(self, cells: u32, width: u32, height: u32) -> Self {
        if self.is_empty() {
            return self;
        }
        Self {
            col0: self.col0.saturating_sub(cells),
            row0: self.row0.saturating_sub(cells),
            col1: self.col1.saturating_add(cells).min(width),
            row1: self.row1.saturating_add(cells).min(height),
        }
    }

    /// Whether the two rectangles share a cell.
    pub fn intersects(&self, other: &Self) -> bool {
        !self.is_empty()
            && !other.is_empty()
            && self.col0 < other.col1
            && other.col0 < self.col1
            && self.row0 < other.row1
            && other.row0 < self.row1
    }

    /// Include one cell.
    pub fn including(self, cell: CellIndex) -> Self {
        self.union(Self {
            col0: cell.col,
            row0: cell.row,
            col1: cell.col + 1,
            row1: cell.row + 1,
        })
    }

    /// Number of cells.
    pub fn area_cells(&self) -> u64 {
        if self.is_empty() {
            0
        } else {
            u64::from(self.col1 - self.col0) * u64::from(self.row1 - self.row0)
        }
    }
}

impl Default for CellRect {
    fn default() -> Self {
        Self::EMPTY
    }
}

/// How many cells were added on the low sides when a grid grew: old cell (c, r) is new
/// cell (c + cols_added_low, r + rows_added_low).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GridGrowth {
    pub cols_added_low: u32,
    pub rows_added_low: u32,
    pub grew: bool,
}

/// Occupancy grid with an explored mask.
///
/// `explored` marks cells a sensor has observed (free or obstacle); a grid built from a
/// known map (`from_cells`) marks every known cell explored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid {
    origin_x_m: f64,
    origin_y_m: f64,
    resolution_m: f64,
    width: u32,
    height: u32,
    cells: Vec<CellState>,
    explored: Vec<bool>,
}

fn check_geometry(resolution_m: f64, width: u32, height: u32) -> Result<usize, GridError> {
    if !(resolution_m.is_finite() && resolution_m > 0.0) {
        return Err(GridError::BadResolution(resolution_m));
    }
    let n = (width as usize)
        .checked_mul(height as usize)
        .filter(|&n| n <= MAX_GRID_CELLS)
        .ok_or(GridError::TooLarge { width, height })?;
    Ok(n)
}

impl OccupancyGrid {
    /// An all-unknown grid whose cell (0, 0) has its lower-left corner at the origin.
    pub fn new(
        origin_x_m: f64,
        origin_y_m: f64,
        resolution_m: f64,
        width: u32,
        height: u32,
    ) -> Result<Self, GridError> {
        let n = check_geometry(resolution_m, width, height)?;
        if !(origin_x_m.is_finite() && origin_y_m.is_finite()) {
            return Err(GridError::BadOrigin);
        }
        Ok(Self {
            origin_x_m,
            origin_y_m,
            resolution_m,
            width,
            height,
            cells: vec![CellState::Unknown; n],
            explored: vec![false; n],
        })
    }

    /// A grid from known cells (row-major, row 0 = lowest y), e.g. a simulator's ground
    /// truth or a loaded map. Every non-unknown cell is marked explored.
    pub fn from_cells(
        origin_x_m: f64,
        origin_y_m: f64,
        resolution_m: f64,
        width: u32,
        height: u32,
        cells: Vec<CellState>,
    ) -> Result<Self, GridError> {
        let mut grid = Self::new(origin_x_m, origin_y_m, resolution_m, width, height)?;
        if cells.len() != grid.cells.len() {
            return Err(GridError::CellCount {
                expected: grid.cells.len(),
                got: cells.len(),
            });
        }
        grid.explored = cells.iter().map(|&c| c != CellState::Unknown).collect();
        grid.cells = cells;
        Ok(grid)
    }

    /// A grid from zero-copy byte codes ([`CellState::code`]) and an explored mask
    /// (0 = no, anything else = yes).
    pub fn from_codes(
        origin_x_m: f64,
        origin_y_m: f64,
        resolution_m: f64,
        width: u32,
        height: u32,
        codes: &[u8],
        explored: &[u8],
    ) -> Result<Self, GridError> {
        let mut grid = Self::new(origin_x_m, origin_y_m, resolution_m, width, height)?;
        let n = grid.cells.len();
        if codes.len() != n || explored.len() != n {
            return Err(GridError::CellCount {
                expected: n,
                got: codes.len().min(explored.len()),
            });
        }
        for (i, &code) in codes.iter().enumerate() {
            grid.cells[i] = CellState::from_code(code).ok_or(GridError::BadCellCode(code))?;
            grid.explored[i] = explored[i] != 0;
        }
        Ok(grid)
    }

    pub fn origin_x_m(&self) -> f64 {
        self.origin_x_m
    }
    pub fn origin_y_m(&self) -> f64 {
        self.origin_y_m
    }
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Number of cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
    /// The whole grid as a rectangle.
    pub fn bounds(&self) -> CellRect {
        CellRect {
            col0: 0,
            row0: 0,
            col1: self.width,
            row1: self.height,
        }
    }

    /// Cell states, row-major, row 0 = lowest y.
    pub fn cells(&self) -> &[CellState] {
        &self.cells
    }
    /// Explored mask, same layout as [`OccupancyGrid::cells`].
    pub fn explored_mask(&self) -> &[bool] {
        &self.explored
    }

    /// Row-major index of a cell (no bounds check beyond debug assertions).
    #[inline]
    pub fn index(&self, cell: CellIndex) -> usize {
        debug_assert!(cell.col < self.width && cell.row < self.height);
        cell.row as usize * self.width as usize + cell.col as usize
    }

    /// Inverse of [`OccupancyGrid::index`].
    #[inline]
    pub fn cell_at(&self, index: usize) -> CellIndex {
        let w = self.width as usize;
        CellIndex::new((index % w) as u32, (index / w) as u32)
    }

    /// Whether a cell index lies inside the grid.
    pub fn contains(&self, cell: CellIndex) -> bool {
        cell.col < self.width && cell.row < self.height
    }

    /// State of a cell; `None` outside the grid.
    pub fn get(&self, cell: CellIndex) -> Option<CellState> {
        self.contains(cell).then(|| self.cells[self.index(cell)])
    }

    /// Whether a cell has been observed; `false` outside the grid.
    pub fn is_explored(&self, cell: CellIndex) -> bool {
        self.contains(cell) && self.explored[self.index(cell)]
    }

    /// Set a cell's state (a rasteriser's primitive). Known states also mark the cell
    /// explored; `Unknown` clears it.
    pub fn set(&mut self, cell: CellIndex, state: CellState) -> Result<(), GridError> {
        if !self.contains(cell) {
            return Err(GridError::OutOfBounds(cell));
        }
        let i = self.index(cell);
        self.cells[i] = state;
        self.explored[i] = state != CellState::Unknown;
        Ok(())
    }

    /// Set the state of every cell in a rectangle (clipped to the grid).
    pub fn fill_rect(&mut self, rect: CellRect, state: CellState) {
        let rect = rect.expanded(0, self.width, self.height);
        if rect.is_empty() {
            return;
        }
        for row in rect.row0..rect.row1 {
            let start = self.index(CellIndex::new(rect.col0, row));
            let end = start + (rect.col1 - rect.col0) as usize;
            self.cells[start..end].fill(state);
            self.explored[start..end].fill(state != CellState::Unknown);
        }
    }

    /// Set the state of every cell whose centre lies in the world rectangle
    /// `[x0, x1] × [y0, y1]` (metres), e.g. a wall or a piece of furniture.
    pub fn fill_world_rect(
        &mut self,
        x0_m: f64,
        y0_m: f64,
        x1_m: f64,
        y1_m: f64,
        state: CellState,
    ) {
        let rect = self.world_rect_to_cells(x0_m, y0_m, x1_m, y1_m);
        self.fill_rect(rect, state);
    }

    /// Cells whose centres lie in the world rectangle, clipped to the grid.
    pub fn world_rect_to_cells(&self, x0_m: f64, y0_m: f64, x1_m: f64, y1_m: f64) -> CellRect {
        let (xa, xb) = (x0_m.min(x1_m), x0_m.max(x1_m));
        let (ya, yb) = (y0_m.min(y1_m), y0_m.max(y1_m));
        let to_range = |a: f64, b: f64, origin: f64, n: u32| -> (u32, u32) {
            // Cell k's centre is origin + (k + 0.5)·res; keep centres within [a, b].
            let lo = ((a - origin) / self.resolution_m - 0.5).ceil().max(0.0);
            let hi = ((b - origin) / self.resolution_m - 0.5).floor() + 1.0;
            let hi = hi.clamp(0.0, f64::from(n));
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                (0, 0)
            } else {
                (lo as u32, hi as u32)
            }
        };
        let (col0, col1) = to_range(xa, xb, self.origin_x_m, self.width);
        let (row0, row1) = to_range(ya, yb, self.origin_y_m, self.height);
        CellRect {
            col0,
            row0,
            col1,
            row1,
        }
    }

    /// Set a state and the explored flag by row-major index; says whether anything changed.
    pub(crate) fn observe_index(&mut self, index: usize, state: CellState) -> bool {
        let changed = self.cells[index] != state || !self.explored[index];
        self.cells[index] = state;
        self.explored[index] = true;
        changed
    }

    /// State by row-major index.
    #[inline]
    pub fn state_at_index(&self, index: usize) -> CellState {
        self.cells[index]
    }

    /// Signed cell coordinates of a world point (may lie outside the grid).
    pub fn world_to_cell_signed(&self, x_m: f64, y_m: f64) -> (i64, i64) {
        (
            ((x_m - self.origin_x_m) / self.resolution_m).floor() as i64,
            ((y_m - self.origin_y_m) / self.resolution_m).floor() as i64,
        )
    }

    /// The cell holding a world point, `None` outside the grid or for non-finite input.
    pub fn world_to_cell(&self, x_m: f64, y_m: f64) -> Option<CellIndex> {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return None;
        }
        let (c, r) = self.world_to_cell_signed(x_m, y_m);
        (c >= 0 && r >= 0 && c < i64::from(self.width) && r < i64::from(self.height))
            .then(|| CellIndex::new(c as u32, r as u32))
    }

    /// World coordinates (metres) of a cell's centre.
    pub fn cell_center_m(&self, cell: CellIndex) -> (f64, f64) {
        (
            self.origin_x_m + (f64::from(cell.col) + 0.5) * self.resolution_m,
            self.origin_y_m + (f64::from(cell.row) + 0.5) * self.resolution_m,
        )
    }

    /// Area of one cell in m².
    pub fn cell_area_m2(&self) -> f64 {
        self.resolution_m * self.resolution_m
    }

    /// Number of cells in each state: (unknown, free, obstacle).
    pub fn state_counts(&self) -> (usize, usize, usize) {
        let mut counts = [0usize; 3];
        for &c in &self.cells {
            counts[c as usize] += 1;
        }
        (counts[0], counts[1], counts[2])
    }

    /// Grow the grid (keeping every cell) so that the world rectangle
    /// `[x0, x1] × [y0, y1]` plus `margin_m` fits. Each side that must grow grows by at
    /// least `chunk_m` so that a robot walking out of the map does not reallocate every
    /// frame. The origin moves by whole cells, so every old cell keeps its world position.
    pub fn grow_to_include(
        &mut self,
        x0_m: f64,
        y0_m: f64,
        x1_m: f64,
        y1_m: f64,
        margin_m: f64,
        chunk_m: f64,
    ) -> Result<GridGrowth, GridError> {
        if ![x0_m, y0_m, x1_m, y1_m, margin_m, chunk_m]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(GridError::BadOrigin);
        }
        let res = self.resolution_m;
        let chunk = (chunk_m.max(0.0) / res).ceil() as i64;
        let (c_lo, r_lo) =
            self.world_to_cell_signed(x0_m.min(x1_m) - margin_m, y0_m.min(y1_m) - margin_m);
        let (c_hi, r_hi) =
            self.world_to_cell_signed(x0_m.max(x1_m) + margin_m, y0_m.max(y1_m) + margin_m);
        let need = |lo: i64| if lo < 0 { (-lo).max(chunk) } else { 0 };
        let need_hi = |hi: i64, n: u32| {
            let over = hi - i64::from(n) + 1;
            if over > 0 { over.max(chunk) } else { 0 }
        };
        let add_left = need(c_lo);
        let add_bottom = need(r_lo);
        let add_right = need_hi(c_hi, self.width);
        let add_top = need_hi(r_hi, self.height);
        if add_left == 0 && add_bottom == 0 && add_right == 0 && add_top == 0 {
            return Ok(GridGrowth::default());
        }
        let new_w = i64::from(self.width) + add_left + add_right;
        let new_h = i64::from(self.height) + add_bottom + add_top;
        let (new_w, new_h) = match (u32::try_from(new_w), u32::try_from(new_h)) {
            (Ok(w), Ok(h)) => (w, h),
            _ => {
                return Err(GridError::TooLarge {
                    width: u32::MAX,
                    height: u32::MAX,
                });
            }
        };
        let n = check_geometry(res, new_w, new_h)?;
        let mut cells = vec![CellState::Unknown; n];
        let mut explored = vec![false; n];
        let (dl, db) = (add_left as usize, add_bottom as usize);
        let (w, nw) = (self.width as usize, new_w as usize);
        for row in 0..self.height as usize {
            let src = row * w;
            let dst = (row + db) * nw + dl;
            cells[dst..dst + w].copy_from_slice(&self.cells[src..src + w]);
            explored[dst..dst + w].copy_from_slice(&self.explored[src..src + w]);
        }
        self.origin_x_m -= add_left as f64 * res;
        self.origin_y_m -= add_bottom as f64 * res;
        self.width = new_w;
        self.height = new_h;
        self.cells = cells;
        self.explored = explored;
        Ok(GridGrowth {
            cols_added_low: add_left as u32,
            rows_added_low: add_bottom as u32,
            grew: true,
        })
    }

    /// The robot's traversable space: free cells farther than `robot_radius_m` from every
    /// obstacle cell (centre to centre). `unknown` says whether unknown cells count as
    /// free (optimistic planning) or blocked; inflation is always around obstacles only.
    pub fn traversable(&self, robot_radius_m: f64, unknown: UnknownCells) -> TraversableMask {
        let mut mask = TraversableMask {
            width: self.width,
            height: self.height,
            robot_radius_m,
            resolution_m: self.resolution_m,
            radius_cells: inflation_radius_cells(robot_radius_m, self.resolution_m),
            unknown,
            passable: vec![false; self.cells.len()],
        };
        mask.update_region(self, self.bounds());
        mask
    }
}

fn inflation_radius_cells(robot_radius_m: f64, resolution_m: f64) -> u32 {
    if robot_radius_m.is_finite() && robot_radius_m > 0.0 {
        (robot_radius_m / resolution_m).floor() as u32
    } else {
        0
    }
}

/// Whether unknown cells are traversable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum UnknownCells {
    Blocked,
    Traversable,
}

/// Cells the robot's centre may occupy: the grid's free space with obstacles inflated by
/// the robot radius.
#[derive(Clone, Debug, PartialEq)]
pub struct TraversableMask {
    width: u32,
    height: u32,
    robot_radius_m: f64,
    resolution_m: f64,
    radius_cells: u32,
    unknown: UnknownCells,
    passable: Vec<bool>,
}

impl TraversableMask {
    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Cell size of the grid the mask was built from.
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    /// Inflation radius in whole cells: cells whose centre is within this many cell
    /// lengths of an obstacle centre are blocked.
    pub fn radius_cells(&self) -> u32 {
        self.radius_cells
    }
    /// Row-major passability, row 0 = lowest y.
    pub fn passable(&self) -> &[bool] {
        &self.passable
    }
    /// Whether the robot's centre may be at this cell (`false` outside the grid).
    #[inline]
    pub fn is_passable(&self, cell: CellIndex) -> bool {
        cell.col < self.width
            && cell.row < self.height
            && self.passable[cell.row as usize * self.width as usize + cell.col as usize]
    }

    /// Recompute passability inside `rect` after the grid changed there (cells near the
    /// rectangle are recomputed too, since an obstacle inflates across its border).
    /// Returns the rectangle that was recomputed. A grid of another size is rebuilt whole.
    pub fn update_region(&mut self, grid: &OccupancyGrid, rect: CellRect) -> CellRect {
        if grid.width() != self.width || grid.height() != self.height {
            *self = grid.traversable(self.robot_radius_m, self.unknown);
            return grid.bounds();
        }
        let r = self.radius_cells;
        let out = rect.expanded(r, self.width, self.height);
        if out.is_empty() {
            return out;
        }
        let w = self.width as usize;
        let unknown_ok = self.unknown == UnknownCells::Traversable;
        for row in out.row0..out.row1 {
            for col in out.col0..out.col1 {
                let i = row as usize * w + col as usize;
                self.passable[i] = match grid.cells[i] {
                    CellState::Free => true,
                    CellState::Unknown => unknown_ok,
                    CellState::Obstacle => false,
                };
            }
        }
        if r == 0 {
            return out;
        }
        // Stamp a disc around every obstacle within r of `out`. Interior obstacle cells
        // (all four neighbours obstacles) are skipped: their disc is covered by the border.
        let src = out.expanded(r, self.width, self.height);
        let disc = disc_offsets(r);
        let (gw, gh) = (self.width as i64, self.height as i64);
        for row in src.row0..src.row1 {
            for col in src.col0..src.col1 {
                let i = row as usize * w + col as usize;
                if grid.cells[i] != CellState::Obstacle {
                    continue;
                }
                let interior = col > 0
                    && row > 0
                    && col + 1 < self.width
                    && row + 1 < self.height
                    && grid.cells[i - 1] == CellState::Obstacle
                    && grid.cells[i + 1] == CellState::Obstacle
                    && grid.cells[i - w] == CellState::Obstacle
                    && grid.cells[i + w] == CellState::Obstacle;
                if interior {
                    continue;
                }
                for &(dc, dr) in &disc {
                    let c = i64::from(col) + dc;
                    let rr = i64::from(row) + dr;
                    if c < i64::from(out.col0)
                        || rr < i64::from(out.row0)
                        || c >= i64::from(out.col1)
                        || rr >= i64::from(out.row1)
                        || c >= gw
                        || rr >= gh
                    {
                        continue;
                    }
                    self.passable[rr as usize * w + c as usize] = false;
                }
            }
        }
        out
    }
}

/// Offsets (dc, dr) of the cells whose centres lie within `r` cell lengths of the origin.
fn disc_offsets(r: u32) -> Vec<(i64, i64)> {
    let r = i64::from(r);
    let mut out = Vec::new();
    for dr in -r..=r {
        for dc in -r..=r {
            if dc * dc + dr * dr <= r * r {
                out.push((dc, dr));
            }
        }
    }
    out
}

/// Visits the 8-connected component of cell `start` (row-major index into a
/// `width` × `height` grid) among the cells `inside` accepts, calling `visit` on each cell
/// once, marking it in `seen` (which may hold earlier components' marks; `start` is
/// visited even if `inside` would refuse it). Depth-first with an explicit stack, the
/// neighbours pushed row by row, lowest row and column first: the visiting order is
/// fixed, so sums accumulated in `visit` are reproducible bit for bit.
pub fn flood_fill_8(
    width: usize,
    height: usize,
    start: usize,
    seen: &mut [bool],
    mut inside: impl FnMut(usize) -> bool,
    mut visit: impl FnMut(usize),
) {
    if start >= width * height || seen.len() < width * height {
        return;
    }
    let mut stack = vec![start];
    seen[start] = true;
    while let Some(i) = stack.pop() {
        visit(i);
        let (c, r) = ((i % width) as i64, (i / width) as i64);
        for dr in -1..=1 {
            for dc in -1..=1 {
                let (nc, nr) = (c + dc, r + dr);
                if nc < 0 || nr < 0 || nc >= width as i64 || nr >= height as i64 {
                    continue;
                }
                let j = nr as usize * width + nc as usize;
                if !seen[j] && inside(j) {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn room() -> OccupancyGrid {
        let mut g = OccupancyGrid::new(-1.0, -1.0, 0.1, 40, 30).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        g
    }

    #[test]
    fn world_cell_round_trip() {
        let g = room();
        let c = g.world_to_cell(0.05, 0.05).unwrap();
        assert_eq!(c, CellIndex::new(10, 10));
        let (x, y) = g.cell_center_m(c);
        assert!((x - 0.05).abs() < 1e-12 && (y - 0.05).abs() < 1e-12);
        assert_eq!(g.world_to_cell(-1.01, 0.0), None);
        assert_eq!(g.world_to_cell(3.0, 0.0), None);
        assert_eq!(g.world_to_cell(f64::NAN, 0.0), None);
        assert_eq!(g.world_to_cell(2.99, 1.99), Some(CellIndex::new(39, 29)));
    }

    #[test]
    fn bad_geometry_is_an_error() {
        assert!(matches!(
            OccupancyGrid::new(0.0, 0.0, 0.0, 10, 10),
            Err(GridError::BadResolution(_))
        ));
        assert!(matches!(
            OccupancyGrid::new(0.0, 0.0, 0.05, u32::MAX, u32::MAX),
            Err(GridError::TooLarge { .. })
        ));
        assert!(matches!(
            OccupancyGrid::from_cells(0.0, 0.0, 0.05, 2, 2, vec![CellState::Free; 3]),
            Err(GridError::CellCount { .. })
        ));
    }

    #[test]
    fn growth_keeps_cells_in_place() {
        let mut g = room();
        g.set(CellIndex::new(3, 4), CellState::Obstacle).unwrap();
        let before = g.cell_center_m(CellIndex::new(3, 4));
        let growth = g.grow_to_include(-5.0, -2.0, 6.0, 2.0, 0.5, 1.0).unwrap();
        assert!(growth.grew);
        let moved = CellIndex::new(3 + growth.cols_added_low, 4 + growth.rows_added_low);
        assert_eq!(g.get(moved), Some(CellState::Obstacle));
        let after = g.cell_center_m(moved);
        assert!((before.0 - after.0).abs() < 1e-9 && (before.1 - after.1).abs() < 1e-9);
        assert!(g.world_to_cell(-5.4, -2.4).is_some());
        assert!(g.world_to_cell(6.4, 2.4).is_some());
        let (unknown, free, obstacle) = g.state_counts();
        assert_eq!((free, obstacle), (40 * 30 - 1, 1));
        assert_eq!(unknown, g.len() - 40 * 30);
        // Already inside: nothing changes.
        assert!(
            !g.grow_to_include(0.0, 0.0, 1.0, 1.0, 0.0, 1.0)
                .unwrap()
                .grew
        );
    }

    #[test]
    fn inflation_blocks_cells_within_radius() {
        let mut g = room();
        g.set(CellIndex::new(20, 15), CellState::Obstacle).unwrap();
        let m = g.traversable(0.2, UnknownCells::Blocked);
        assert!(!m.is_passable(CellIndex::new(20, 15)));
        assert!(!m.is_passable(CellIndex::new(22, 15)));
        assert!(!m.is_passable(CellIndex::new(21, 16)));
        assert!(m.is_passable(CellIndex::new(23, 15)));
        assert!(m.is_passable(CellIndex::new(22, 17)));
    }

    #[test]
    fn region_update_equals_full_rebuild() {
        let mut g = room();
        let mut m = g.traversable(0.25, UnknownCells::Blocked);
        g.fill_rect(
            CellRect {
                col0: 5,
                row0: 5,
                col1: 9,
                row1: 7,
            },
            CellState::Obstacle,
        );
        g.set(CellIndex::new(30, 20), CellState::Unknown).unwrap();
        let changed = CellRect {
            col0: 5,
            row0: 5,
            col1: 31,
            row1: 21,
        };
        m.update_region(&g, changed);
        assert_eq!(m, g.traversable(0.25, UnknownCells::Blocked));
    }

    #[test]
    fn flood_fill_8_follows_diagonals_in_a_fixed_order() {
        // 4 × 3, row-major; `#` cells are inside:
        //   row 2: . . # .
        //   row 1: . # . .
        //   row 0: # . . #
        let inside = [
            true, false, false, true, //
            false, true, false, false, //
            false, false, true, false,
        ];
        let mut seen = vec![false; 12];
        let mut order = Vec::new();
        flood_fill_8(4, 3, 0, &mut seen, |j| inside[j], |i| order.push(i));
        assert_eq!(
            order,
            vec![0, 5, 10],
            "diagonal neighbours join, cell 3 does not"
        );
        assert!(seen[5] && !seen[3]);
        // Marks persist: a second fill from a visited cell's neighbour skips them.
        let mut again = Vec::new();
        flood_fill_8(4, 3, 3, &mut seen, |j| inside[j], |i| again.push(i));
        assert_eq!(again, vec![3]);
        let mut short = vec![false; 2];
        flood_fill_8(4, 3, 0, &mut short, |_| true, |_| panic!("no visit"));
    }
}
