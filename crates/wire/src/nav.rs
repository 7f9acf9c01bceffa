//! Navigation channels.
//!
//! - `nav/action` — the planner's next discrete action, at control rate (or once per step
//!   in lock-step mode); read by the simulator or base driver. Lossless: in lock-step a
//!   lost action would stall the graph.
//! - `nav/destination` — reasoning's order for a frame: take this action (turn, stop), or
//!   follow the route to a destination; read by the planner. Lossless.
//! - `nav/status` — the planner's answer to a follow order: the action it took, or why
//!   the route ended (arrived, unreachable); read by reasoning, which may then order
//!   again for the same frame (`attempt` + 1). Lossless: in lock-step a lost answer would
//!   stall the graph.

use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const ACTION: Channel = Channel {
    name: "nav/action",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

pub const DESTINATION: Channel = Channel {
    name: "nav/destination",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

pub const STATUS: Channel = Channel {
    name: "nav/status",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

/// GOAT-Bench's discrete action space.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Action {
    /// 0.25 m forward.
    MoveForward,
    /// 30° counter-clockwise.
    TurnLeft,
    /// 30° clockwise.
    TurnRight,
    /// Declare the goal found here.
    Stop,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NavAction {
    /// Increases by one per action of one planner.
    pub seq: u64,
    /// Sequence number of the frame the action was planned on.
    pub frame_seq: u64,
    pub action: Action,
}

impl Message for NavAction {
    const CHANNEL: Channel = ACTION;
    const SCHEMA_ID: u16 = 3;
    const VERSION: u16 = 1;
}

/// What reasoning orders for one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum NavOrder {
    /// Take this action now (turning in place, looking at a target, stopping).
    Act(Action),
    /// Take the next action on the route to a destination. A new `route_id` starts a
    /// fresh plan; the same id continues the current one.
    Follow { route_id: u64, x_m: f64, y_m: f64 },
}

/// One order of reasoning to the planner (the reasoner's choice of paper §II-C2 turned
/// into a route or an action).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NavDestination {
    /// The frame the order is for.
    pub frame_seq: u64,
    /// The frame's stamp (CLOCK_MONOTONIC ns), for end-to-end latency.
    pub stamp_ns: u64,
    /// 0 for the frame's first order, +1 after each route that ended within the frame.
    pub attempt: u32,
    pub subtask_index: u32,
    pub order: NavOrder,
}

impl Message for NavDestination {
    const CHANNEL: Channel = DESTINATION;
    const SCHEMA_ID: u16 = 4;
    const VERSION: u16 = 2;
}

/// The planner's answer to a follow order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum NavProgress {
    /// It took this action towards the destination (also sent on `nav/action`).
    Moved(Action),
    /// The destination is reached: no action taken.
    Arrived,
    /// No path to the destination on the current map: no action taken.
    Unreachable(String),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NavStatus {
    pub frame_seq: u64,
    pub attempt: u32,
    pub route_id: u64,
    pub progress: NavProgress,
}

impl Message for NavStatus {
    const CHANNEL: Channel = STATUS;
    const SCHEMA_ID: u16 = 5;
    const VERSION: u16 = 2;
}

/// `nav/path` — the planner's current route as a polyline, published with every answer to
/// a follow order when the planner runs for a continuous controller (`--publish-path`);
/// read by the controller. Latest-only: only the newest route matters.
pub const PATH: Channel = Channel {
    name: "nav/path",
    delivery: Delivery::LatestOnly,
};

/// The route being followed, from the robot's position to the destination.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoutePath {
    /// World-frame waypoints, metres; empty = hold still (arrived, unreachable, or an
    /// in-place action order).
    pub waypoints_m: Vec<[f64; 2]>,
    pub route_id: u64,
    /// The frame the answer was planned on.
    pub frame_seq: u64,
    /// In-place turn order of reasoning to execute instead of a route (look around, face a
    /// target): +1 left, −1 right, 0 none. Each is one 30° turn.
    pub turn: i8,
}

impl Message for RoutePath {
    const CHANNEL: Channel = PATH;
    const SCHEMA_ID: u16 = 18;
    const VERSION: u16 = 1;
}
