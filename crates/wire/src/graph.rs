//! `graph/delta` — changes to the scene graph, published by mapping once per processed
//! frame (possibly empty batches are not sent); read by field and reasoning, which keep a
//! replica by applying every delta in order. Lossless: a lost delta desynchronises the
//! replica. A reader that (re)starts late rebuilds from a snapshot plus the deltas after
//! its `seq` (docs/design.md, restarts and snapshots).

use cgfm_core::detection::Detection;
use cgfm_core::graph::{GraphDelta, NodeId, SceneGraph};
use cgfm_core::grid::CellRect;
use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const DELTA: Channel = Channel {
    name: "graph/delta",
    delivery: Delivery::Lossless {
        queue_len: 256,
        max_block_ms: 200,
    },
};

/// The deltas produced by one mapping step, in the order they must be applied, with the
/// frame's detections (and the node each went to) for reasoning's verification.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraphDeltaBatch {
    /// Increases by one per batch across mapping restarts (it is checkpointed); a gap
    /// means a lost batch. A batch sent again for a repeated frame keeps its `seq`.
    pub seq: u64,
    /// Sequence number of the frame whose processing produced the deltas.
    pub frame_seq: u64,
    /// The frame's stamp (CLOCK_MONOTONIC ns), for end-to-end latency.
    pub stamp_ns: u64,
    pub subtask_index: u32,
    /// Clear the replica before applying `deltas` (a new episode in a new building).
    pub reset: bool,
    pub deltas: Vec<GraphDelta>,
    pub assignments: Vec<(NodeId, Detection)>,
    /// Size of the frame's camera image (the detections' pixel frame).
    pub image_width_px: u32,
    pub image_height_px: u32,
    /// Cells of `map/occupancy` whose state changed with this frame (all after growth).
    pub changed: CellRect,
    /// The grid grew with this frame (cell indices shifted).
    pub grid_grew: bool,
    /// Nodes in mapping's graph after this batch (a replica's check).
    pub node_count: u64,
}

impl Message for GraphDeltaBatch {
    const CHANNEL: Channel = DELTA;
    const SCHEMA_ID: u16 = 10;
    const VERSION: u16 = 2;
}

/// The request-response service that serves [`GraphSnapshot`]s (docs/bus.md).
pub const SNAPSHOT_SERVICE: &str = "graph/snapshot";

/// Asks mapping for its whole graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SnapshotRequest {
    /// Who asks (for logs).
    pub requester_pid: u32,
}

impl Message for SnapshotRequest {
    const CHANNEL: Channel = Channel {
        name: SNAPSHOT_SERVICE,
        delivery: Delivery::LatestOnly,
    };
    const SCHEMA_ID: u16 = 12;
    const VERSION: u16 = 1;
}

/// Mapping's whole graph as of batch `seq`: a replica equals mapping's graph after
/// applying this and every batch with a larger `seq`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraphSnapshot {
    pub seq: u64,
    pub frame_seq: Option<u64>,
    pub episode_id: Option<String>,
    pub graph: SceneGraph,
}

impl Message for GraphSnapshot {
    const CHANNEL: Channel = Channel {
        name: SNAPSHOT_SERVICE,
        delivery: Delivery::LatestOnly,
    };
    const SCHEMA_ID: u16 = 13;
    const VERSION: u16 = 1;
}
