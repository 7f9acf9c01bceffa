//! Occupancy mapping from one RGB-D depth frame (paper §II-B2's navigation grid).
//!
//! Each valid depth pixel is back-projected with the intrinsics and `T_world_camera`.
//! Points whose height above the floor lies in the obstacle band mark their cell as an
//! obstacle; every point is free-space evidence along its horizontal ray from the camera,
//! up to the first obstacle in that direction or the free range. Rays are grouped by
//! horizontal bearing into bins narrower than half a cell at the free range, and one ray
//! is traced per bin: the cost is one pass over the pixels plus a few hundred short rays
//! instead of one ray per pixel.
//!
//! Obstacles are sticky: free-space rays never clear an obstacle cell (a static world;
//! a moving obstacle would leave a trace, which is the safe failure for a planner).
//! Invalid depth (NaN, ±inf, zero or negative, outside `[min_depth_m, max_depth_m]`) is
//! skipped, counted in the report and never written.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::PinholeIntrinsics;
use crate::error::GridError;
use crate::grid::{CellIndex, CellRect, CellState, GridGrowth, OccupancyGrid};

/// Depth integration parameters (defaults in docs/design.md, `mapping`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthMapConfig {
    /// Depth readings below this are invalid (sensor minimum).
    pub min_depth_m: f64,
    /// Depth readings above this are invalid (sensor maximum).
    pub max_depth_m: f64,
    /// Free space is cleared along rays up to this horizontal range.
    pub free_range_m: f64,
    /// Points at least this high above the floor are obstacles…
    pub obstacle_min_height_m: f64,
    /// …up to this height (higher points are overhangs the robot passes under).
    pub obstacle_max_height_m: f64,
    /// Obstacles farther than this (horizontally) are not trusted.
    pub obstacle_range_m: f64,
    /// The grid grows when an observed point (clipped to the free range) comes within
    /// this margin of an edge.
    pub grow_margin_m: f64,
    /// Minimum growth per side.
    pub grow_chunk_m: f64,
    /// Use every n-th pixel in each direction (1 = all).
    pub pixel_stride: u32,
}

impl Default for DepthMapConfig {
    fn default() -> Self {
        Self {
            min_depth_m: 0.05,
            max_depth_m: 10.0,
            free_range_m: 5.0,
            obstacle_min_height_m: 0.1,
            obstacle_max_height_m: 1.5,
            obstacle_range_m: 5.0,
            grow_margin_m: 0.5,
            grow_chunk_m: 5.0,
            pixel_stride: 1,
        }
    }
}

/// One depth image with its camera: depth along the optical axis in metres, row-major,
/// `intrinsics.width × intrinsics.height` values.
#[derive(Clone, Copy, Debug)]
pub struct DepthFrame<'a> {
    pub intrinsics: &'a PinholeIntrinsics,
    pub t_world_camera: &'a Isometry3<f64>,
    pub depth_m: &'a [f32],
}

/// What one frame did to the grid.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MapUpdateReport {
    pub valid_pixels: u64,
    pub skipped_nan: u64,
    pub skipped_infinite: u64,
    /// Zero or negative depth.
    pub skipped_zero: u64,
    /// Finite positive depth outside `[min_depth_m, max_depth_m]`.
    pub skipped_out_of_range: u64,
    /// Valid points in the obstacle band within obstacle range.
    pub obstacle_points: u64,
    /// Cells whose state or explored flag changed (whole grid after growth).
    pub changed: CellRect,
    pub growth: GridGrowth,
}

impl MapUpdateReport {
    /// All skipped pixels.
    pub fn skipped(&self) -> u64 {
        self.skipped_nan + self.skipped_infinite + self.skipped_zero + self.skipped_out_of_range
    }
}

/// Why a frame could not be integrated (the grid is untouched).
#[derive(Debug, Error, PartialEq)]
pub enum MapUpdateError {
    #[error("depth image has {got} values, intrinsics say {width} x {height}")]
    DepthSize { got: usize, width: u32, height: u32 },
    #[error("camera pose is not finite")]
    BadPose,
    #[error("bad mapping parameters: {0}")]
    BadConfig(&'static str),
    #[error(transparent)]
    Grid(#[from] GridError),
}

#[derive(Clone, Copy)]
struct Bin {
    max_free_m: f64,
    min_obstacle_m: f64,
}

/// Integrate one depth frame into the grid (growing it if the camera nears an edge).
pub fn integrate_depth(
    grid: &mut OccupancyGrid,
    config: &DepthMapConfig,
    frame: DepthFrame<'_>,
) -> Result<MapUpdateReport, MapUpdateError> {
    let k = frame.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    if frame.depth_m.len() != w * h {
        return Err(MapUpdateError::DepthSize {
            got: frame.depth_m.len(),
            width: k.width,
            height: k.height,
        });
    }
    let pose = frame.t_world_camera;
    if !(pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite()))
    {
        return Err(MapUpdateError::BadPose);
    }
    if !(config.free_range_m > 0.0 && config.free_range_m.is_finite() && config.pixel_stride > 0) {
        return Err(MapUpdateError::BadConfig(
            "free_range_m must be positive and finite, pixel_stride ≥ 1",
        ));
    }
    let res = grid.resolution_m();
    let cam = pose.translation.vector;
    let bin_width_rad = (0.5 * res / config.free_range_m).min(0.05);
    let n_bins = (std::f64::consts::TAU / bin_width_rad).ceil() as usize;
    let mut bins = vec![
        Bin {
            max_free_m: -1.0,
            min_obstacle_m: f64::INFINITY,
        };
        n_bins
    ];
    let mut report = MapUpdateReport {
        changed: CellRect::EMPTY,
        ..MapUpdateReport::default()
    };
    let mut obstacles: Vec<(f64, f64)> = Vec::new();
    let (mut x_lo, mut y_lo, mut x_hi, mut y_hi) = (cam.x, cam.y, cam.x, cam.y);
    let stride = config.pixel_stride as usize;
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let d = frame.depth_m[v * w + u];
            if d.is_nan() {
                report.skipped_nan += 1;
                continue;
            }
            if d.is_infinite() {
                report.skipped_infinite += 1;
                continue;
            }
            if d <= 0.0 {
                report.skipped_zero += 1;
                continue;
            }
            let d = f64::from(d);
            if d < config.min_depth_m || d > config.max_depth_m {
                report.skipped_out_of_range += 1;
                continue;
            }
            report.valid_pixels += 1;
            let p: Point3<f64> = pose * k.back_project(u as u32, v as u32, d);
            let (dx, dy) = (p.x - cam.x, p.y - cam.y);
            let range = dx.hypot(dy);
            let bearing = dy.atan2(dx).rem_euclid(std::f64::consts::TAU);
            let bin = &mut bins[((bearing / bin_width_rad) as usize).min(n_bins - 1)];
            let free_m = range.min(config.free_range_m);
            bin.max_free_m = bin.max_free_m.max(free_m);
            if range > 0.0 {
                let (ex, ey) = (cam.x + dx * free_m / range, cam.y + dy * free_m / range);
                x_lo = x_lo.min(ex);
                x_hi = x_hi.max(ex);
                y_lo = y_lo.min(ey);
                y_hi = y_hi.max(ey);
            }
            let obstacle = p.z >= config.obstacle_min_height_m
                && p.z <= config.obstacle_max_height_m
                && range <= config.obstacle_range_m;
            if obstacle {
                report.obstacle_points += 1;
                bin.min_obstacle_m = bin.min_obstacle_m.min(range);
                obstacles.push((p.x, p.y));
                x_lo = x_lo.min(p.x);
                x_hi = x_hi.max(p.x);
                y_lo = y_lo.min(p.y);
                y_hi = y_hi.max(p.y);
            }
        }
    }
    if report.valid_pixels == 0 {
        return Ok(report);
    }
    report.growth = grid.grow_to_include(
        x_lo,
        y_lo,
        x_hi,
        y_hi,
        config.grow_margin_m,
        config.grow_chunk_m,
    )?;
    for (b, bin) in bins.iter().enumerate() {
        if bin.max_free_m < 0.0 {
            continue;
        }
        // Free up to the obstacle (exclusive of its cell) or the farthest point.
        let length = bin.max_free_m.min(bin.min_obstacle_m - 0.5 * res).max(0.0);
        let bearing = (b as f64 + 0.5) * bin_width_rad;
        trace_free(grid, cam.x, cam.y, bearing, length, &mut report.changed);
    }
    for &(x, y) in &obstacles {
        if let Some(cell) = grid.world_to_cell(x, y) {
            let i = grid.index(cell);
            if grid.observe_index(i, CellState::Obstacle) {
                report.changed = report.changed.including(cell);
            }
        }
    }
    if report.growth.grew {
        report.changed = grid.bounds();
    }
    Ok(report)
}

/// Mark cells free along a horizontal ray (half-cell steps), never over obstacles.
fn trace_free(
    grid: &mut OccupancyGrid,
    x0: f64,
    y0: f64,
    bearing: f64,
    length_m: f64,
    changed: &mut CellRect,
) {
    let step = 0.5 * grid.resolution_m();
    let (c, s) = (bearing.cos(), bearing.sin());
    let n = (length_m / step).floor() as usize;
    let mut last = usize::MAX;
    for k in 0..=n {
        let t = k as f64 * step;
        let Some(cell) = grid.world_to_cell(x0 + c * t, y0 + s * t) else {
            break;
        };
        let i = grid.index(cell);
        if i == last {
            continue;
        }
        last = i;
        if grid.state_at_index(i) == CellState::Obstacle {
            continue;
        }
        if grid.observe_index(i, CellState::Free) {
            *changed = changed.including(cell);
        }
    }
}

/// The cell under a world point, for callers that hold a camera pose.
pub fn camera_cell(grid: &OccupancyGrid, t_world_camera: &Isometry3<f64>) -> Option<CellIndex> {
    let t = t_world_camera.translation.vector;
    grid.world_to_cell(t.x, t.y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::t_world_camera;

    /// Depth of a camera 1 m high looking along +x at a wall at x = `wall_x`; the floor
    /// is seen below the horizon.
    fn wall_frame(k: &PinholeIntrinsics, wall_x: f64, cam_height: f64) -> Vec<f32> {
        let mut depth = vec![0f32; (k.width * k.height) as usize];
        for v in 0..k.height {
            for u in 0..k.width {
                let ray = k.ray_camera(u, v);
                // Optical z is forward (+x world), optical y is down.
                let to_wall = wall_x;
                let to_floor = if ray.y > 0.0 {
                    cam_height / ray.y
                } else {
                    f64::INFINITY
                };
                depth[(v * k.width + u) as usize] = to_wall.min(to_floor) as f32;
            }
        }
        depth
    }

    #[test]
    fn wall_becomes_obstacle_and_floor_free() {
        let k = PinholeIntrinsics::from_hfov(64, 48, 80f64.to_radians());
        let pose = t_world_camera(0.0, 0.0, 0.0, 1.0);
        let depth = wall_frame(&k, 3.02, 1.0);
        let mut grid = OccupancyGrid::new(-1.0, -3.0, 0.05, 120, 120).unwrap();
        let cfg = DepthMapConfig {
            grow_margin_m: 0.0,
            free_range_m: 5.0,
            obstacle_range_m: 5.0,
            ..DepthMapConfig::default()
        };
        let report = integrate_depth(
            &mut grid,
            &cfg,
            DepthFrame {
                intrinsics: &k,
                t_world_camera: &pose,
                depth_m: &depth,
            },
        )
        .unwrap();
        assert_eq!(report.skipped(), 0);
        assert!(report.obstacle_points > 0);
        let wall = grid.world_to_cell(3.03, 0.0).unwrap();
        assert_eq!(grid.get(wall), Some(CellState::Obstacle));
        assert!(grid.is_explored(wall));
        let floor = grid.world_to_cell(1.5, 0.0).unwrap();
        assert_eq!(grid.get(floor), Some(CellState::Free));
        let behind_wall = grid.world_to_cell(3.5, 0.0).unwrap();
        assert_eq!(grid.get(behind_wall), Some(CellState::Unknown));
        let behind_robot = grid.world_to_cell(-0.5, 0.0).unwrap();
        assert_eq!(grid.get(behind_robot), Some(CellState::Unknown));
    }

    #[test]
    fn invalid_depth_is_counted_and_leaves_the_grid_unchanged() {
        let k = PinholeIntrinsics::from_hfov(8, 6, 80f64.to_radians());
        let pose = t_world_camera(0.0, 0.0, 0.0, 1.0);
        let mut depth = vec![f32::NAN; 48];
        depth[0] = f32::INFINITY;
        depth[1] = f32::NEG_INFINITY;
        depth[2] = 0.0;
        depth[3] = -1.0;
        depth[4] = 50.0;
        depth[5] = 0.01;
        let mut grid = OccupancyGrid::new(-1.0, -1.0, 0.05, 40, 40).unwrap();
        let before = grid.clone();
        let r = integrate_depth(
            &mut grid,
            &DepthMapConfig::default(),
            DepthFrame {
                intrinsics: &k,
                t_world_camera: &pose,
                depth_m: &depth,
            },
        )
        .unwrap();
        assert_eq!(grid, before);
        assert_eq!(
            (
                r.skipped_nan,
                r.skipped_infinite,
                r.skipped_zero,
                r.skipped_out_of_range,
                r.valid_pixels
            ),
            (42, 2, 2, 2, 0)
        );
        assert!(r.changed.is_empty());
        let short = vec![1.0f32; 5];
        assert!(matches!(
            integrate_depth(
                &mut grid,
                &DepthMapConfig::default(),
                DepthFrame {
                    intrinsics: &k,
                    t_world_camera: &pose,
                    depth_m: &short
                }
            ),
            Err(MapUpdateError::DepthSize { .. })
        ));
    }

    #[test]
    fn grid_grows_when_the_robot_nears_the_edge_without_losing_cells() {
        let k = PinholeIntrinsics::from_hfov(32, 24, 80f64.to_radians());
        let mut grid = OccupancyGrid::new(-1.0, -1.0, 0.05, 40, 40).unwrap();
        grid.set(CellIndex::new(5, 5), CellState::Obstacle).unwrap();
        let marked = grid.cell_center_m(CellIndex::new(5, 5));
        let pose = t_world_camera(0.5, 0.5, 1.0, 1.0);
        let depth = vec![2.0f32; 32 * 24];
        let r = integrate_depth(
            &mut grid,
            &DepthMapConfig::default(),
            DepthFrame {
                intrinsics: &k,
                t_world_camera: &pose,
                depth_m: &depth,
            },
        )
        .unwrap();
        assert!(r.growth.grew);
        let moved = grid.world_to_cell(marked.0, marked.1).unwrap();
        assert_eq!(grid.get(moved), Some(CellState::Obstacle));
        assert!(grid.world_to_cell(5.9, 5.9).is_some());
        assert!(
            grid.world_to_cell(-0.9, -0.9).is_some(),
            "no growth on the low side"
        );
        assert_eq!((r.growth.cols_added_low, r.growth.rows_added_low), (0, 0));
    }
}
