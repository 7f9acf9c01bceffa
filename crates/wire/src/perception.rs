//! `perception/detections` — the objects perception found in one frame, already lifted
//! to the world frame; published once per processed frame (as fast as models allow),
//! read by mapping. Lossless: the scene graph must see every batch.

use cgfm_core::detection::Detection;
use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const DETECTIONS: Channel = Channel {
    name: "perception/detections",
    delivery: Delivery::Lossless {
        queue_len: 64,
        max_block_ms: 200,
    },
};

/// `perception/raw_detections` — the same `DetectionBatch`es one hop earlier: a
/// detector that publishes here instead of on [`DETECTIONS`] leaves room for a stage in
/// between (a filter, a relay, a Python stage: docs/python.md) that reads these and
/// publishes on [`DETECTIONS`]. Lossless, like [`DETECTIONS`]. Only the simulator's
/// `--raw-detections` writes it; no Rust stage reads it.
pub const RAW_DETECTIONS: Channel = Channel {
    name: "perception/raw_detections",
    delivery: DETECTIONS.delivery,
};

/// Every detection of one frame (possibly none: "looked, saw nothing" is information).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectionBatch {
    /// Sequence number of the `sensor/rgbd` frame the detections come from.
    pub frame_seq: u64,
    /// Capture time of that frame, monotonic nanoseconds.
    pub stamp_ns: u64,
    pub detections: Vec<Detection>,
}

impl Message for DetectionBatch {
    const CHANNEL: Channel = DETECTIONS;
    const SCHEMA_ID: u16 = 1;
    const VERSION: u16 = 1;
}
