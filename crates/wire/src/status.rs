//! `status/heartbeat` — every stage's liveness, counters, rates and gauges, published by
//! the stage runtime every heartbeat interval (100 ms by default) independent of the
//! stage's rate; read by the launcher (health timeout, `ctl status`, `ctl topics`).
//! Latest-only per stage: the launcher only needs the newest heartbeat of each process.

use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const HEARTBEAT: Channel = Channel {
    name: "status/heartbeat",
    delivery: Delivery::LatestOnly,
};

/// Which way messages flow on a channel, seen from the reporting stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// The stage reads the channel.
    In,
    /// The stage writes the channel.
    Out,
}

/// One channel of one stage: what passed through it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelActivity {
    /// Channel name, e.g. `sensor/rgbd`.
    pub channel: String,
    pub direction: Direction,
    /// The channel's delivery is lossless (else latest-only).
    pub lossless: bool,
    /// Messages handed to the stage (in) or published by it (out) so far.
    pub messages: u64,
    /// Messages per second over the last rate window (≈ 2 s).
    pub rate_hz: f64,
}

/// What a stage process has counted since it started: the totals its heartbeats carry,
/// its runtime keeps and `ctl status` shows (one set of counters for all three).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageCounters {
    /// Ticks run so far.
    pub ticks: u64,
    /// Messages handed to the stage so far.
    pub messages_in: u64,
    /// Messages published by the stage so far.
    pub messages_out: u64,
    /// Lossless sends that gave up on a stalled or dead reader.
    pub undelivered: u64,
    /// Inputs and requests the stage refused as bad input (it kept running).
    pub rejected_inputs: u64,
    /// Requests answered on the stage's request-response services.
    pub requests_served: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Stage name from the graph file.
    pub stage: String,
    pub pid: u32,
    /// Increases by one per heartbeat of this process.
    pub seq: u64,
    /// Time since the process started, milliseconds.
    pub uptime_ms: u64,
    /// The totals so far. A nested struct encodes exactly as its fields in line, so the
    /// bytes are those of the flat layout of version 2 (the golden test checks it).
    pub counters: StageCounters,
    /// Inputs handled per second over the last rate window (≈ 2 s).
    pub rate_hz: f64,
    /// How long the stage's last `handle` took, milliseconds; `None` before the first.
    pub last_latency_ms: Option<f64>,
    /// Age of the last frame when it was handed to the stage (now − its CLOCK_MONOTONIC
    /// stamp), milliseconds; `None` when no frame carried a monotonic stamp of the last
    /// minute (e.g. lock-step simulators stamp sequence numbers).
    pub last_frame_age_ms: Option<f64>,
    /// Every input and output channel of the stage.
    pub channels: Vec<ChannelActivity>,
    /// Stage-specific values, e.g. `("graph_nodes", 42.0)`.
    pub gauges: Vec<(String, f64)>,
}

impl Heartbeat {
    /// The value of gauge `name`, if the stage reports it.
    pub fn gauge(&self, name: &str) -> Option<f64> {
        self.gauges
            .iter()
            .find(|(gauge, _)| gauge == name)
            .map(|(_, value)| *value)
    }
}

impl Message for Heartbeat {
    const CHANNEL: Channel = HEARTBEAT;
    const SCHEMA_ID: u16 = 8;
    /// 2: rates, latencies, rejected inputs, requests served, channels, gauges.
    const VERSION: u16 = 2;
}
