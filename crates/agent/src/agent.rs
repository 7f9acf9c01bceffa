//! [`Agent`]: the CGFM-Nav loop of one robot (paper §II-A, Fig. 2), transport-free.
//!
//! `begin_subtask(goal)` starts a goal: the goal feature and baseline are computed, the
//! field is rebuilt for it and the decision memory reset, while the occupancy grid and the
//! scene graph (with every node's verification history) carry over. `handle(observation)`
//! takes one RGB-D frame with its detections and returns the next primitive action:
//! map update → feature extraction → graph association → (at decision cycles) field sync,
//! frontiers, reasoner → route following → verification on arrival.

use std::sync::Arc;

use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::detection::Detection;
use cgfm_core::field::{GoalQuery, SemanticField};
use cgfm_core::graph::{GoalId, SceneGraph};
use cgfm_core::grid::OccupancyGrid;
use cgfm_core::mapping::MapUpdateError;
use cgfm_embed::{Embed, EmbedError};
use nalgebra::Isometry3;

pub use crate::config::AgentConfig;
use crate::field_tracker::FieldTracker;
use crate::goal::{GoalFeature, GoalSpec};
use crate::mapping::{MapBuilder, VerdictRecord};
use crate::memory::DecisionMemory;
use crate::nav::AgentAction;
use crate::navigator::{FieldAccess, Navigator, StepOutcome, WorldView};
use crate::planner::{Pose2, RoutePlanner};
use crate::policy::Policy;
use crate::reasoner::Reasoner;

/// One frame as the agent receives it: odometry pose, the depth image with its camera,
/// and the detector's output (features empty; the agent embeds them).
#[derive(Clone, Copy, Debug)]
pub struct AgentObservation<'a> {
    pub frame_seq: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub t_world_camera: &'a Isometry3<f64>,
    pub intrinsics: &'a PinholeIntrinsics,
    pub depth_m: &'a [f32],
    pub detections: &'a [Detection],
}

/// Why the agent could not process a frame.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("no subtask: call begin_subtask first")]
    NoSubtask,
    #[error(transparent)]
    Embed(#[from] EmbedError),
    #[error("map update failed: {0}")]
    Map(#[from] MapUpdateError),
    #[error("grid: {0}")]
    Grid(#[from] cgfm_core::GridError),
    #[error("no frame: call begin_frame first")]
    NoFrame,
    #[error("no occupancy grid yet for a route")]
    NoMap,
    #[error("a planner answer arrived while no route was being followed")]
    UnexpectedRouteAnswer,
}

/// Counters of one subtask, for reports.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SubtaskLog {
    pub decisions: u32,
    pub verifications: u32,
    pub rejections: u32,
    pub end_reason: Option<String>,
    /// Actions by the mode that chose them and their kind, e.g. "explore turn": 40.
    pub actions: std::collections::BTreeMap<String, u32>,
    /// The stop cell of the last approach that arrived (where the robot meant to stand
    /// when it verified), world metres.
    pub stop_cell_m: Option<(f64, f64)>,
}

/// The CGFM-Nav agent in one process: the mapping, field, reasoning and planner stage
/// logic wired together over plain calls, in the order the process graph runs them in
/// lock-step — so `cgfm eval` and the launched graph give the same results.
pub struct Agent {
    config: AgentConfig,
    mapping: MapBuilder,
    field: FieldTracker,
    navigator: Navigator,
    planner: RoutePlanner,
    /// Verdicts of the last frame, recorded by mapping before the next one.
    pending_verdicts: Vec<VerdictRecord>,
}

impl Agent {
    pub fn new(
        config: AgentConfig,
        policy: Policy,
        embedder: Arc<dyn Embed>,
        reasoner: Box<dyn Reasoner + Send>,
    ) -> Self {
        Self {
            mapping: MapBuilder::new(config.clone(), embedder.clone()),
            field: FieldTracker::new(config.field.clone()),
            navigator: Navigator::new(config.clone(), policy, embedder, reasoner),
            planner: RoutePlanner::new(config.follower.clone()),
            pending_verdicts: Vec::new(),
            config,
        }
    }

    pub fn config(&self) -> &AgentConfig {
        &self.config
    }
    pub fn policy(&self) -> Policy {
        self.navigator.policy()
    }
    pub fn graph(&self) -> &SceneGraph {
        self.mapping.graph()
    }
    pub fn grid(&self) -> Option<&OccupancyGrid> {
        self.mapping.grid()
    }
    /// The field as of its last sync (the last exploration decision).
    pub fn field(&self) -> &SemanticField {
        self.field.field()
    }
    pub fn memory(&self) -> &DecisionMemory {
        self.navigator.memory()
    }
    pub fn log(&self) -> &SubtaskLog {
        self.navigator.log()
    }
    pub fn goal_feature(&self) -> Option<&GoalFeature> {
        self.navigator.goal_feature()
    }
    /// The current goal as the field sees it.
    pub fn goal_query(&self) -> Option<GoalQuery> {
        self.navigator.goal_query()
    }

    /// Restores the long-lived memory (scene graph with its verification history, and the
    /// occupancy grid) from a checkpoint after a stage restart; the subtask state starts
    /// afresh with the next `begin_subtask`.
    pub fn restore_memory(&mut self, graph: SceneGraph, grid: Option<OccupancyGrid>) {
        self.mapping.restore(graph, grid);
        self.field.set_goal(self.navigator.goal_query());
        self.planner.clear();
    }

    /// Starts a new goal (§II-A): graph and grid are kept, the decision memory is reset
    /// and the field is rebuilt for the new goal at the next decision.
    pub fn begin_subtask(&mut self, goal_id: GoalId, goal: GoalSpec) -> Result<(), AgentError> {
        self.navigator.begin_subtask(goal_id, goal)?;
        self.field.set_goal(self.navigator.goal_query());
        self.planner.clear();
        Ok(())
    }

    /// One frame in, one action out.
    pub fn handle(&mut self, obs: &AgentObservation<'_>) -> Result<AgentAction, AgentError> {
        if !self.navigator.has_subtask() {
            return Err(AgentError::NoSubtask);
        }
        let pose = Pose2 {
            x_m: obs.x_m,
            y_m: obs.y_m,
            yaw_rad: obs.yaw_rad,
        };
        self.navigator.begin_frame(pose)?;
        let verdicts = std::mem::take(&mut self.pending_verdicts);
        let update = self.mapping.observe(obs, &verdicts)?;
        if update.grew {
            self.planner.replan();
        }
        self.field
            .observe(self.mapping.graph(), update.changed, update.grew);
        let world = WorldView {
            graph: self.mapping.graph(),
            grid: self.mapping.grid(),
            mask: self.mapping.mask(),
            assignments: &update.assignments,
            image_size_px: (obs.intrinsics.width, obs.intrinsics.height),
        };
        let mut field = LazyField {
            tracker: &mut self.field,
            grid: self.mapping.grid(),
        };
        let mut outcome = self.navigator.step(&world, &mut field)?;
        let action = loop {
            match outcome {
                StepOutcome::Act(action) => break action,
                StepOutcome::Follow(route) => {
                    let (Some(grid), Some(mask)) = (world.grid, world.mask) else {
                        return Err(AgentError::NoMap);
                    };
                    let followed = self.planner.follow(route, grid, mask, pose);
                    outcome = self.navigator.resume(&world, &mut field, followed)?;
                }
            }
        };
        self.pending_verdicts = self.navigator.end_frame(action);
        Ok(action)
    }
}

/// The in-process field: synced when a decision asks for it.
struct LazyField<'a> {
    tracker: &'a mut FieldTracker,
    grid: Option<&'a OccupancyGrid>,
}

impl FieldAccess for LazyField<'_> {
    fn field(&mut self) -> &SemanticField {
        match self.grid {
            Some(grid) => self.tracker.sync(grid),
            None => self.tracker.field(),
        }
    }
}
