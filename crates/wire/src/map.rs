//! `map/occupancy` — the mapping stage's 2-D occupancy grid, published once per processed
//! frame; read by the field and planner stages. Latest-only: only the newest grid matters.
//!
//! Fixed-size `#[repr(C)]` block (1 MiB of cells plus a header) for grids up to
//! [`MAX_CELLS_X`] × [`MAX_CELLS_Y`] cells (51.2 m × 51.2 m at 5 cm); only the first
//! `width × height` cells, row-major from the origin cell, are meaningful.

use crate::{Channel, Delivery, FixedPayload};

pub const MAX_CELLS_X: u32 = 1024;
pub const MAX_CELLS_Y: u32 = 1024;
pub const MAX_CELLS: usize = (MAX_CELLS_X * MAX_CELLS_Y) as usize;

pub const OCCUPANCY: Channel = Channel {
    name: "map/occupancy",
    delivery: Delivery::LatestOnly,
};

/// Occupancy of one cell (the low two bits of its byte).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellState {
    Unknown,
    Free,
    Obstacle,
}

const STATE_MASK: u8 = 0b0000_0011;
const EXPLORED_BIT: u8 = 0b1000_0000;

/// A cell byte whose bits do not form a valid cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("invalid occupancy cell byte {0:#04x}")]
pub struct InvalidCell(pub u8);

/// One cell as stored on the wire: state in bits 0–1 (0 unknown, 1 free, 2 obstacle),
/// bit 7 = explored (observed free space, docs/core.md); other bits must be zero.
pub fn encode_cell(state: CellState, explored: bool) -> u8 {
    let state_bits = match state {
        CellState::Unknown => 0,
        CellState::Free => 1,
        CellState::Obstacle => 2,
    };
    state_bits | if explored { EXPLORED_BIT } else { 0 }
}

/// Inverse of [`encode_cell`]; total.
pub fn decode_cell(byte: u8) -> Result<(CellState, bool), InvalidCell> {
    if byte & !(STATE_MASK | EXPLORED_BIT) != 0 {
        return Err(InvalidCell(byte));
    }
    let state = match byte & STATE_MASK {
        0 => CellState::Unknown,
        1 => CellState::Free,
        2 => CellState::Obstacle,
        _ => return Err(InvalidCell(byte)),
    };
    Ok((state, byte & EXPLORED_BIT != 0))
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OccupancyHeader {
    pub seq: u64,
    /// Monotonic time of the newest frame folded into the grid, nanoseconds.
    pub stamp_ns: u64,
    /// World position of the corner of cell (0, 0), metres.
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    /// Cell edge length, metres.
    pub resolution_m: f64,
    /// Cells along world x and y.
    pub width: u32,
    pub height: u32,
}

/// Why a grid's header cannot be trusted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error("grid size {width}x{height} outside 1..={MAX_CELLS_X} x 1..={MAX_CELLS_Y}")]
    BadSize { width: u32, height: u32 },
    #[error("resolution {0} m is not positive and finite")]
    BadResolution(f64),
}

/// The occupancy grid, zero-copy.
#[repr(C)]
pub struct OccupancyGrid {
    pub header: OccupancyHeader,
    /// One byte per cell (see [`encode_cell`]), row-major, row = y index.
    pub cells: [u8; MAX_CELLS],
}

impl FixedPayload for OccupancyGrid {
    const CHANNEL: Channel = OCCUPANCY;
    const TYPE_NAME: &'static str = "cgfm.map.OccupancyGrid.v1";
}

impl OccupancyGrid {
    /// Checks size and resolution.
    pub fn validate(&self) -> Result<(), GridError> {
        let OccupancyHeader {
            width,
            height,
            resolution_m,
            ..
        } = self.header;
        if width == 0 || height == 0 || width > MAX_CELLS_X || height > MAX_CELLS_Y {
            return Err(GridError::BadSize { width, height });
        }
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(GridError::BadResolution(resolution_m));
        }
        Ok(())
    }

    /// The meaningful cells (clamped to the buffer even if the header lies).
    pub fn cells_used(&self) -> &[u8] {
        let n = (self.header.width.min(MAX_CELLS_X) * self.header.height.min(MAX_CELLS_Y)) as usize;
        &self.cells[..n]
    }

    /// Cell at column `x`, row `y`, or `None` outside the grid.
    pub fn cell(&self, x: u32, y: u32) -> Option<Result<(CellState, bool), InvalidCell>> {
        if x >= self.header.width.min(MAX_CELLS_X) || y >= self.header.height.min(MAX_CELLS_Y) {
            return None;
        }
        let index = y as usize * self.header.width as usize + x as usize;
        self.cells.get(index).map(|byte| decode_cell(*byte))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_byte_decodes_or_errors_and_valid_ones_round_trip() {
        let mut valid = 0;
        for byte in 0..=u8::MAX {
            if let Ok((state, explored)) = decode_cell(byte) {
                assert_eq!(encode_cell(state, explored), byte);
                valid += 1;
            }
        }
        assert_eq!(valid, 6, "3 states × explored flag");
    }
}

/// Why a grid could not be converted between the wire layout and core's grid.
#[derive(Debug, thiserror::Error)]
pub enum GridConversionError {
    #[error(transparent)]
    Header(#[from] GridError),
    #[error("cell {index}: {source}")]
    Cell { index: usize, source: InvalidCell },
    #[error("core grid: {0}")]
    Core(#[from] cgfm_core::GridError),
}

impl OccupancyGrid {
    /// Writes `grid` into this payload (e.g. a loaned sample); `seq` is the frame the
    /// grid is up to date with.
    pub fn fill_from(
        &mut self,
        grid: &cgfm_core::grid::OccupancyGrid,
        seq: u64,
        stamp_ns: u64,
    ) -> Result<(), GridConversionError> {
        let (width, height) = (grid.width(), grid.height());
        if width > MAX_CELLS_X || height > MAX_CELLS_Y {
            return Err(GridError::BadSize { width, height }.into());
        }
        self.header = OccupancyHeader {
            seq,
            stamp_ns,
            origin_x_m: grid.origin_x_m(),
            origin_y_m: grid.origin_y_m(),
            resolution_m: grid.resolution_m(),
            width,
            height,
        };
        for (i, (state, explored)) in grid.cells().iter().zip(grid.explored_mask()).enumerate() {
            let state = match state {
                cgfm_core::grid::CellState::Unknown => CellState::Unknown,
                cgfm_core::grid::CellState::Free => CellState::Free,
                cgfm_core::grid::CellState::Obstacle => CellState::Obstacle,
            };
            self.cells[i] = encode_cell(state, *explored);
        }
        Ok(())
    }

    /// Core's grid from this payload; a lying header or an invalid cell byte is an error.
    pub fn to_core(&self) -> Result<cgfm_core::grid::OccupancyGrid, GridConversionError> {
        self.validate()?;
        let used = self.cells_used();
        let mut codes = Vec::with_capacity(used.len());
        let mut explored = Vec::with_capacity(used.len());
        for (index, &byte) in used.iter().enumerate() {
            let (state, seen) =
                decode_cell(byte).map_err(|source| GridConversionError::Cell { index, source })?;
            codes.push(match state {
                CellState::Unknown => cgfm_core::grid::CellState::Unknown.code(),
                CellState::Free => cgfm_core::grid::CellState::Free.code(),
                CellState::Obstacle => cgfm_core::grid::CellState::Obstacle.code(),
            });
            explored.push(u8::from(seen));
        }
        let h = &self.header;
        Ok(cgfm_core::grid::OccupancyGrid::from_codes(
            h.origin_x_m,
            h.origin_y_m,
            h.resolution_m,
            h.width,
            h.height,
            &codes,
            &explored,
        )?)
    }
}
