//! `field/frontiers` — the semantic-frontier field F_t = (S_t, C_t, U_t) of the current
//! goal: S(x | q) on the frame's grid, its peak, and the frame's frontiers with their
//! scores U(f | q) from the frame's pose. Published by the field stage once per graph delta
//! it processed (in lock-step: once per frame); read by reasoning (the exploration
//! destination, the semantic peak) and by viewers. Latest-only:
//! only the newest field matters, and in lock-step reasoning consumes each one before
//! the next can exist.

use cgfm_core::scoring::ScoredFrontiers;
use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const FIELD: Channel = Channel {
    name: "field/frontiers",
    delivery: Delivery::LatestOnly,
};

/// The field on the grid of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldFrame {
    /// The frame whose graph and grid the field is up to date with.
    pub frame_seq: u64,
    /// The frame's stamp (CLOCK_MONOTONIC ns), for end-to-end latency.
    pub stamp_ns: u64,
    pub subtask_index: u32,
    /// The graph delta batch it includes.
    pub delta_seq: u64,
    /// False when the goal has no feature (nothing recognised in an image goal): the
    /// values are all zero.
    pub has_goal: bool,
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    pub resolution_m: f64,
    pub width: u32,
    pub height: u32,
    /// S per cell, row-major like the grid.
    pub values: Vec<f32>,
    /// The highest value and its cell (column, row), if any is positive.
    pub peak: Option<(u32, u32, f32)>,
    /// C_t and U_t: the frontiers of the frame's grid reachable from the frame's pose
    /// (travel distances from there), scored under S. `None` when the frame's odometry
    /// did not come or the pose is off the traversable map.
    pub frontiers: Option<ScoredFrontiers>,
}

impl Message for FieldFrame {
    const CHANNEL: Channel = FIELD;
    const SCHEMA_ID: u16 = 14;
    const VERSION: u16 = 2;
}
