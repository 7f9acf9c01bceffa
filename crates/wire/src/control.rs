//! Base control channels.
//!
//! - `control/cmd_vel` — the controller's velocity command for the base, at control rate
//!   (20 Hz by default); read by the base driver (or the robot-like simulator). Latest-only:
//!   a base applies the newest command, never a backlog.
//! - `control/estop` — emergency stop, from an operator button, a bumper or a watchdog;
//!   read by the controller, which commands zero velocity while any source holds it.
//!   Lossless: an engage must never be dropped.

use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const CMD_VEL: Channel = Channel {
    name: "control/cmd_vel",
    delivery: Delivery::LatestOnly,
};

pub const ESTOP: Channel = Channel {
    name: "control/estop",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 50,
    },
};

/// Why the controller commands what it commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlMode {
    /// Following the route (regulated pure pursuit).
    Tracking,
    /// Turning in place toward the path heading or for a turn order.
    Rotating,
    /// Nothing to do: no route, or its end is reached.
    Idle,
    /// Zero velocity: the e-stop is engaged.
    EStop,
    /// Zero velocity: odometry is older than the allowed age.
    StaleOdometry,
    /// Zero velocity: the route is older than the allowed age.
    StaleRoute,
    /// Zero velocity: the newest depth shows an obstacle inside the stopping distance.
    Obstacle,
}

/// One velocity command in the base frame (x forward, z up).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VelocityCommand {
    /// Increases by one per command of one controller.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when it was computed.
    pub stamp_ns: u64,
    pub linear_m_s: f64,
    /// Counter-clockwise positive.
    pub angular_rad_s: f64,
    pub mode: ControlMode,
}

impl Message for VelocityCommand {
    const CHANNEL: Channel = CMD_VEL;
    const SCHEMA_ID: u16 = 19;
    const VERSION: u16 = 1;
}

/// One e-stop source's state. The stop holds while any source that last said `engaged`
/// has not released it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EStop {
    /// Who sends it (e.g. `operator`, `bumper`); releases match engages by source.
    pub source: String,
    pub engaged: bool,
}

impl Message for EStop {
    const CHANNEL: Channel = ESTOP;
    const SCHEMA_ID: u16 = 20;
    const VERSION: u16 = 1;
}
