//! Task channels.
//!
//! - `task/goal` — the current subtask of a lifelong episode, published by the simulator
//!   (or an operator) when a subtask starts; read by field and reasoning. Lossless: a goal
//!   must never be skipped.
//! - `task/result` — the simulator's score of a subtask, published once when it ends;
//!   read by recorders and viewers (a replay reports the recorded scores). Lossless.

use cgfm_core::detection::{Detection, ImageCrop};
use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const GOAL: Channel = Channel {
    name: "task/goal",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

pub const RESULT: Channel = Channel {
    name: "task/result",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

/// How a goal is specified (GOAT-Bench's three modalities).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum GoalSpec {
    /// An object category, e.g. "bed".
    Category(String),
    /// A natural-language description, e.g. "the blue mug next to the sink".
    Language(String),
    /// A reference picture of the object.
    Image(ImageCrop),
    /// A reference picture as a detector saw it (the simulator's lock-step graph sends
    /// this instead of the pixels: category, attributes, score and box of each detection,
    /// with the 3-D lift erased so the picture's viewpoint is not revealed).
    ImageDetections {
        detections: Vec<Detection>,
        width_px: u32,
        height_px: u32,
    },
}

/// One subtask of an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    pub episode_id: String,
    /// 0-based index of the subtask within its episode.
    pub subtask_index: u32,
    pub spec: GoalSpec,
}

impl Message for Goal {
    const CHANNEL: Channel = GOAL;
    const SCHEMA_ID: u16 = 2;
    const VERSION: u16 = 1;
}

/// How one subtask ended, as the simulator scored it (GOAT-Bench's success and SPL).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubtaskResult {
    pub episode_id: String,
    pub subtask_index: u32,
    /// `category`, `language` or `image` (GOAT-Bench's modalities).
    pub modality: String,
    /// The goal as the agent was given it, in words.
    pub goal: String,
    pub success: bool,
    /// S · l / max(l, p), in [0, 1].
    pub spl: f64,
    pub actions: u32,
    pub path_m: f64,
    pub shortest_m: f64,
    /// Why it ended: "stopped", "step budget exhausted", ...
    pub end_reason: String,
}

impl Message for SubtaskResult {
    const CHANNEL: Channel = RESULT;
    const SCHEMA_ID: u16 = 15;
    const VERSION: u16 = 1;
}
