//! Task channels.
//!
//! - `task/goal` — the current subtask of a lifelong episode, published by the simulator
//!   or, on a robot, by the goal stage when an operator goal becomes active; read by
//!   mapping, field and reasoning. Lossless: a goal must never be skipped.
//! - `task/command` — request-response service of the goal stage: operators submit and
//!   cancel goals ([`GoalCommand`] → [`GoalReply`]).
//! - `task/status` — the lifecycle of operator goals ([`GoalStatus`]).
//! - `task/result` — the simulator's score of a subtask, published once when it ends;
//!   read by recorders and viewers (a replay reports the recorded scores). Lossless.
//! - `task/goal_query` — the goal as the field needs it: its embedding q, the baseline
//!   b(q) and the room words' embeddings ([`GoalQueryMessage`]). Reasoning computes it
//!   from each `task/goal` it receives and publishes it every time (the field stage,
//!   which reads it, then holds no text model of its own). Lossless.

use cgfm_core::detection::{Detection, ImageCrop};
use cgfm_core::field::GoalQuery;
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

pub const GOAL_QUERY: Channel = Channel {
    name: "task/goal_query",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

/// The field's query for one subtask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalQueryMessage {
    pub episode_id: String,
    pub subtask_index: u32,
    /// `None` when the goal has no feature (nothing recognised in an image goal): the
    /// field is all zero for this subtask.
    pub query: Option<GoalQuery>,
}

impl Message for GoalQueryMessage {
    const CHANNEL: Channel = GOAL_QUERY;
    const SCHEMA_ID: u16 = 23;
    const VERSION: u16 = 1;
}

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

/// The request-response service through which operators send [`GoalCommand`]s to the
/// goal stage (`cgfm goal`); the answer is a [`GoalReply`].
pub const COMMAND_SERVICE: &str = "task/command";

/// `task/status` — the lifecycle of operator goals, published by the goal stage on every
/// transition (accepted → active → succeeded / failed / cancelled); read by `cgfm goal
/// --wait` and any operator UI. Lossless: a waiting operator must see the end.
pub const STATUS: Channel = Channel {
    name: "task/status",
    delivery: Delivery::Lossless {
        queue_len: 64,
        max_block_ms: 50,
    },
};

/// Largest reference picture of an image goal, pixels per side.
pub const MAX_GOAL_IMAGE_SIDE_PX: u32 = 2048;
/// Longest text of a category or language goal, bytes.
pub const MAX_GOAL_TEXT_BYTES: usize = 1024;

/// Why a goal cannot be pursued.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GoalError {
    #[error("the goal text is empty")]
    EmptyText,
    #[error("the goal text has {len} bytes, more than the {MAX_GOAL_TEXT_BYTES} allowed")]
    TextTooLong { len: usize },
    #[error(
        "the goal image is {width}x{height} px; each side must be 1..={MAX_GOAL_IMAGE_SIDE_PX}"
    )]
    ImageSize { width: u32, height: u32 },
    #[error("the goal image declares {width}x{height} px but carries {len} RGB bytes")]
    ImageBytes { width: u32, height: u32, len: usize },
}

impl GoalSpec {
    /// Checks what every receiver relies on: non-empty, bounded text; an image of sane
    /// size whose bytes match its size.
    pub fn validate(&self) -> Result<(), GoalError> {
        let text = |t: &str| {
            if t.trim().is_empty() {
                Err(GoalError::EmptyText)
            } else if t.len() > MAX_GOAL_TEXT_BYTES {
                Err(GoalError::TextTooLong { len: t.len() })
            } else {
                Ok(())
            }
        };
        let size = |width: u32, height: u32| {
            let side = 1..=MAX_GOAL_IMAGE_SIDE_PX;
            if side.contains(&width) && side.contains(&height) {
                Ok(())
            } else {
                Err(GoalError::ImageSize { width, height })
            }
        };
        match self {
            GoalSpec::Category(t) | GoalSpec::Language(t) => text(t),
            GoalSpec::Image(crop) => {
                size(crop.width, crop.height)?;
                let expected = 3 * crop.width as usize * crop.height as usize;
                if crop.rgb.len() == expected {
                    Ok(())
                } else {
                    Err(GoalError::ImageBytes {
                        width: crop.width,
                        height: crop.height,
                        len: crop.rgb.len(),
                    })
                }
            }
            GoalSpec::ImageDetections {
                width_px,
                height_px,
                ..
            } => size(*width_px, *height_px),
        }
    }
}

/// What an operator asks of the goal stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum GoalCommand {
    /// Pursue this goal after those already queued.
    Submit(GoalSpec),
    /// Cancel goal `Some(id)` (active or queued), or the active goal when `None`.
    Cancel(Option<u64>),
}

impl Message for GoalCommand {
    const CHANNEL: Channel = Channel {
        name: COMMAND_SERVICE,
        delivery: Delivery::LatestOnly,
    };
    const SCHEMA_ID: u16 = 15;
    const VERSION: u16 = 1;
}

/// The goal stage's answer to one [`GoalCommand`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum GoalReply {
    /// The goal is queued as `goal_id`, behind `ahead` others (0: it is active now).
    Accepted { goal_id: u64, ahead: u32 },
    /// These goals were cancelled.
    Cancelled { goal_ids: Vec<u64> },
    /// Nothing was done, for this reason.
    Rejected { reason: String },
}

impl Message for GoalReply {
    const CHANNEL: Channel = Channel {
        name: COMMAND_SERVICE,
        delivery: Delivery::LatestOnly,
    };
    const SCHEMA_ID: u16 = 16;
    const VERSION: u16 = 1;
}

/// Where an operator goal is in its lifecycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum GoalState {
    /// Queued behind other goals.
    Accepted,
    /// Published on `task/goal`: the graph pursues it.
    Active,
    /// Reasoning stopped at a target it verified.
    Succeeded,
    /// Reasoning stopped without a verified target, or the goal's time budget ran out.
    Failed,
    /// An operator cancelled it.
    Cancelled,
}

impl GoalState {
    /// No transition follows.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            GoalState::Succeeded | GoalState::Failed | GoalState::Cancelled
        )
    }
}

/// One transition of one operator goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    pub state: GoalState,
    pub goal_id: u64,
    /// The subtask index the goal has (or will have) on `task/goal`.
    pub subtask_index: u32,
    /// Why it ended, or what it is (for logs and the operator).
    pub detail: String,
}

impl Message for GoalStatus {
    const CHANNEL: Channel = STATUS;
    const SCHEMA_ID: u16 = 17;
    const VERSION: u16 = 1;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_goals_are_refused_with_what_is_wrong() {
        assert_eq!(
            GoalSpec::Category("  ".into()).validate(),
            Err(GoalError::EmptyText)
        );
        assert!(matches!(
            GoalSpec::Language("x".repeat(MAX_GOAL_TEXT_BYTES + 1)).validate(),
            Err(GoalError::TextTooLong { .. })
        ));
        let image = |width, height, len| {
            GoalSpec::Image(ImageCrop {
                width,
                height,
                rgb: vec![0; len],
            })
        };
        assert_eq!(image(2, 2, 12).validate(), Ok(()));
        assert!(matches!(
            image(2, 2, 11).validate(),
            Err(GoalError::ImageBytes { .. })
        ));
        assert!(matches!(
            image(MAX_GOAL_IMAGE_SIDE_PX + 1, 1, 0).validate(),
            Err(GoalError::ImageSize { .. })
        ));
        assert_eq!(GoalSpec::Category("sofa".into()).validate(), Ok(()));
    }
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
    /// A failed stop, judged against the goal's instances (`None` for a success or a
    /// subtask that ran out of steps).
    pub stop_miss: Option<StopMissRecord>,
}

/// Where a failed stop was (the evaluation's `StopMiss`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopMissRecord {
    /// Within 1.5 m of a goal instance (else at another object).
    pub beside_goal: bool,
    /// Geodesic distance from the stop to the nearest viewpoint.
    pub viewpoint_m: f64,
}

impl Message for SubtaskResult {
    const CHANNEL: Channel = RESULT;
    const SCHEMA_ID: u16 = 21;
    const VERSION: u16 = 1;
}
