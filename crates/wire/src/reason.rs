//! Reasoning channels.
//!
//! - `reason/verdict` — the outcome of verifying a candidate node after arrival (paper
//!   §II-C2), one batch per frame; read by mapping, which stores it in the node (and so,
//!   through the next graph delta, in the field's and reasoning's replicas: No-Confirmed
//!   suppresses the node in the field). Lossless: a lost rejection would send the robot
//!   back to the same object.
//! - `reason/decision` — one entry of the decision memory per decision cycle, for viewers
//!   and logs. Lossless.

pub use cgfm_core::graph::VerdictRecord;
use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const VERDICT: Channel = Channel {
    name: "reason/verdict",
    delivery: Delivery::Lossless {
        queue_len: 64,
        max_block_ms: 200,
    },
};

pub const DECISION: Channel = Channel {
    name: "reason/decision",
    delivery: Delivery::Lossless {
        queue_len: 64,
        max_block_ms: 200,
    },
};

/// The verdicts reasoning reached on one frame (possibly none: in lock-step mapping
/// waits for this batch of frame N before it integrates frame N + 1, so that a verdict is
/// recorded at the same point in both run modes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub frame_seq: u64,
    pub subtask_index: u32,
    pub records: Vec<VerdictRecord>,
}

impl Message for Verdict {
    const CHANNEL: Channel = VERDICT;
    const SCHEMA_ID: u16 = 6;
    const VERSION: u16 = 2;
}

/// One line of the decision memory (paper §II-C2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub cycle: u64,
    pub subtask_index: u32,
    /// `object`, `image` or `explore`.
    pub destination_type: String,
    pub candidate_node_id: Option<u64>,
    pub candidate_category: Option<String>,
    /// Short excerpt of the reasoner's justification.
    pub reasoning_excerpt: String,
}

impl Message for Decision {
    const CHANNEL: Channel = DECISION;
    const SCHEMA_ID: u16 = 7;
    const VERSION: u16 = 1;
}
