//! [`Navigator`]: the reasoning stage's logic (docs/design.md, `reasoning`; paper
//! §II-C), transport-free.
//!
//! It holds the subtask, the decision memory and the reasoner, and turns each frame's
//! world (graph, grid, this frame's detections, the field) into a command: an action to
//! take (turn, stop) or a route to follow. A route is followed by the planner, which
//! answers with an action (the frame is done) or why the route ended; the navigator then
//! [`Navigator::resume`]s and may choose again within the same frame. Verdicts go to
//! mapping at the end of the frame; until mapping has recorded them, the navigator itself
//! counts a node it just rejected as rejected.
//!
//! Each [`Mode`] has one handler (`on_spin`, `on_decide`, `on_look_at`, `on_explore`,
//! `on_approach`, `on_verify`) that returns a [`Transition`]: a command for this frame
//! and the mode to continue in, or another mode to run within the same frame.

use std::sync::Arc;

use cgfm_core::detection::Detection;
use cgfm_core::field::{FieldConfig, GoalQuery, SemanticField, relevance};
use cgfm_core::frontier::extract_frontiers;
use cgfm_core::geodesic::{DistanceField, geodesic_from_point};
use cgfm_core::graph::{
    GoalId, NodeId, SceneGraph, SceneNode, SpatialRelation, VerificationOutcome, ViewFeedback,
};
use cgfm_core::grid::{CellIndex, OccupancyGrid, TraversableMask};
use cgfm_core::planner::wrap_angle;
use cgfm_core::scoring::{ExploreTarget, ScoredFrontiers};
use cgfm_embed::{Embed, EmbedError, cosine_similarity};

use crate::agent::{AgentError, SubtaskLog};
use crate::approach::{image_view_cell, relative_box, stop_cell};
use crate::config::AgentConfig;
use crate::facts::{GoalFacts, NodeFacts, fact_match, goal_facts};
use crate::goal::{
    GoalFeature, GoalSpec, Modality, centre_context_feature, detection_text, goal_feature,
    image_goal_centre,
};
use crate::mapping::VerdictRecord;
use crate::memory::{DecisionMemory, DecisionRecord, DestinationKind, VisitOutcome};
use crate::nav::{AgentAction, RouteEnd, steer};
use crate::planner::{Pose2, RouteRequest};
use crate::policy::Policy;
use crate::reasoner::{
    Candidate, Decision, DecisionContext, Reasoner, Verdict, VerificationEvidence, ViewEvidence,
};

/// What the navigator sees of the world in one frame.
#[derive(Clone, Copy)]
pub struct WorldView<'a> {
    /// The graph as mapping left it after this frame.
    pub graph: &'a SceneGraph,
    pub grid: Option<&'a OccupancyGrid>,
    pub mask: Option<&'a TraversableMask>,
    /// This frame's detections and the node each went to.
    pub assignments: &'a [(NodeId, Detection)],
    /// The frame's camera size (for the evidence a VLM sees).
    pub image_size_px: (u32, u32),
}

/// The semantic-frontier field for this frame, computed on demand (in process) or as
/// received from the field stage.
pub trait FieldAccess {
    /// S: the field's values.
    fn field(&mut self) -> &SemanticField;

    /// C_t and U_t as the field stage computed them for this frame's grid and pose, if
    /// it did; otherwise the navigator computes them ([`scored_frontiers`]), the same
    /// function on the same inputs.
    fn frontiers(&mut self) -> Option<&ScoredFrontiers> {
        None
    }
}

impl FieldAccess for SemanticField {
    fn field(&mut self) -> &SemanticField {
        self
    }
}

/// What the navigator wants done next.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepOutcome {
    /// This is the frame's action.
    Act(AgentAction),
    /// Ask the planner for the next action on this route, then [`Navigator::resume`].
    Follow(RouteRequest),
}

/// Travelling to an exploration target (a frontier or a semantic peak).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExploreLeg {
    pub route: RouteRequest,
    pub kind: DestinationKind,
    /// Actions taken on this leg since the last periodic re-decision.
    pub actions: u32,
    /// Look toward this point on arrival (the frontier's centroid).
    pub look_at_m: Option<(f64, f64)>,
    pub progress: Progress,
}

/// How close a leg has come to its destination, and for how many actions it has neither
/// come closer nor gone anywhere: a route that flips between two plans (a cell the map
/// marks free from one side and blocked from the other) moves the robot back and forth
/// on the spot for ever, while a detour around a wall walks away from the destination
/// and is progress all the same.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    pub closest_m: f64,
    /// Where the robot stood when it last made progress.
    pub anchor_m: (f64, f64),
    pub stalled_frames: u32,
}

impl Progress {
    pub const START: Progress = Progress {
        closest_m: f64::INFINITY,
        anchor_m: (f64::NAN, f64::NAN),
        stalled_frames: 0,
    };

    /// After an action at `position_m`, `distance_m` (straight line) from the destination:
    /// progress is coming `min_gain_m` closer than ever on the leg, or standing `roam_m`
    /// from where the last progress was made.
    fn update(self, position_m: (f64, f64), distance_m: f64, min_gain_m: f64, roam_m: f64) -> Self {
        let roamed = (position_m.0 - self.anchor_m.0).hypot(position_m.1 - self.anchor_m.1);
        let closer = distance_m < self.closest_m - min_gain_m;
        // NaN anchor (the first action): `roamed >= roam_m` is false, `closer` true.
        if closer || roamed >= roam_m {
            Progress {
                closest_m: self.closest_m.min(distance_m),
                anchor_m: position_m,
                stalled_frames: 0,
            }
        } else {
            Progress {
                stalled_frames: self.stalled_frames + 1,
                ..self
            }
        }
    }
}

/// Travelling to a viewpoint of a candidate node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ApproachLeg {
    pub node: NodeId,
    pub route: RouteRequest,
    /// Viewpoints used for this candidate before this one.
    pub viewpoint: u32,
    pub actions: u32,
    pub progress: Progress,
}

/// Facing a candidate from a viewpoint, then asking the reasoner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerifyStep {
    pub node: NodeId,
    pub viewpoint: u32,
    /// Facing turns taken so far.
    pub turns: u32,
}

/// Moving onto the stop cell after a yes, before the stop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettleStep {
    pub cell_m: (f64, f64),
    /// Actions taken so far.
    pub actions: u32,
}

/// Where the navigator is headed and what it does there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mode {
    /// Turn in place to look around (episode start).
    Spin {
        turns_left: u32,
    },
    /// Ask the reasoner for a destination.
    Decide,
    Explore(ExploreLeg),
    /// Turn toward a point, then decide.
    LookAt {
        target_m: (f64, f64),
        turns_left: u32,
    },
    Approach(ApproachLeg),
    Verify(VerifyStep),
    /// Verified: step onto the stop cell the approach ended near, then stop.
    Settle(SettleStep),
    /// Stop was returned (verified, or nothing left).
    Finished,
}

impl Mode {
    /// The mode's name in reports.
    fn name(&self) -> &'static str {
        match self {
            Mode::Spin { .. } => "spin",
            Mode::Decide => "decide",
            Mode::Explore(_) => "explore",
            Mode::LookAt { .. } => "look-at",
            Mode::Approach(_) => "approach",
            Mode::Verify(_) => "verify",
            Mode::Settle(_) => "settle",
            Mode::Finished => "finished",
        }
    }

    /// Modes that follow a route and so may receive the planner's answer.
    fn follows_route(&self) -> bool {
        matches!(self, Mode::Explore(_) | Mode::Approach(_))
    }
}

/// What a mode's handler decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Transition {
    /// This frame's command; continue in the mode next time.
    Emit(StepOutcome, Mode),
    /// Run this mode within the same frame.
    Next(Mode),
}

impl Transition {
    fn act(action: AgentAction, mode: Mode) -> Self {
        Transition::Emit(StepOutcome::Act(action), mode)
    }
}

/// The current subtask.
struct Subtask {
    goal_id: GoalId,
    goal: GoalSpec,
    feature: Option<GoalFeature>,
    facts: Option<GoalFacts>,
    mode: Mode,
    /// Viewpoints already used for verifying each node, this subtask.
    used_viewpoints: Vec<(NodeId, (f64, f64))>,
    /// Exploration targets already visited or abandoned, this subtask.
    visited_targets: Vec<(f64, f64)>,
    end_reason: Option<String>,
}

/// The frame being processed.
#[derive(Default)]
struct FrameState {
    pose: Option<Pose2>,
    mode_changes_left: u32,
    verdicts: Vec<VerdictRecord>,
    /// The mode whose handler chose this frame's command (for [`SubtaskLog::actions`]).
    handler: &'static str,
}

/// The reasoning side of the CGFM-Nav loop.
pub struct Navigator {
    config: AgentConfig,
    policy: Policy,
    embedder: Arc<dyn Embed>,
    reasoner: Box<dyn Reasoner + Send>,
    memory: DecisionMemory,
    subtask: Option<Subtask>,
    cycle: u32,
    log: SubtaskLog,
    last_pose: Option<Pose2>,
    last_action: Option<AgentAction>,
    blocked_forward: u32,
    /// Decisions in a row this subtask that found nothing to do (each one a turn).
    idle_turns: u32,
    episode_started: bool,
    next_route_id: u64,
    frame: FrameState,
    /// Stands in for the field under policies that do not use it.
    no_field: SemanticField,
}

impl Navigator {
    pub fn new(
        config: AgentConfig,
        policy: Policy,
        embedder: Arc<dyn Embed>,
        reasoner: Box<dyn Reasoner + Send>,
    ) -> Self {
        Self {
            config,
            policy,
            embedder,
            reasoner,
            memory: DecisionMemory::new(),
            subtask: None,
            cycle: 0,
            log: SubtaskLog::default(),
            last_pose: None,
            last_action: None,
            blocked_forward: 0,
            idle_turns: 0,
            episode_started: false,
            next_route_id: 0,
            frame: FrameState::default(),
            no_field: SemanticField::new(FieldConfig::default()),
        }
    }

    pub fn policy(&self) -> Policy {
        self.policy
    }
    pub fn memory(&self) -> &DecisionMemory {
        &self.memory
    }
    pub fn log(&self) -> &SubtaskLog {
        &self.log
    }
    pub fn has_subtask(&self) -> bool {
        self.subtask.is_some()
    }
    pub fn goal_feature(&self) -> Option<&GoalFeature> {
        self.subtask.as_ref().and_then(|s| s.feature.as_ref())
    }
    /// The current goal's structured facts (language and image goals).
    fn goal_facts(&self) -> Option<GoalFacts> {
        self.subtask.as_ref().and_then(|s| s.facts.clone())
    }
    /// The current mode (for tests and introspection).
    pub fn mode(&self) -> Option<Mode> {
        self.subtask.as_ref().map(|s| s.mode)
    }

    /// The current goal as the field sees it.
    pub fn goal_query(&self) -> Option<GoalQuery> {
        let s = self.subtask.as_ref()?;
        let f = s.feature.as_ref()?;
        Some(GoalQuery {
            goal: s.goal_id,
            feature: f.feature.clone(),
            baseline: f.baseline,
            rooms: f.rooms.clone(),
        })
    }

    /// The field's query for `goal` as subtask `goal_id`: what [`Navigator::goal_query`]
    /// gives once that subtask has begun, computed without beginning it (the reasoning
    /// stage publishes it for the field stage as soon as the goal arrives).
    pub fn query_for(
        &self,
        goal_id: GoalId,
        goal: &GoalSpec,
    ) -> Result<Option<GoalQuery>, AgentError> {
        Ok(
            goal_feature(self.embedder.as_ref(), goal)?.map(|f| GoalQuery {
                goal: goal_id,
                feature: f.feature,
                baseline: f.baseline,
                rooms: f.rooms,
            }),
        )
    }

    /// The episode is already under way (a restarted stage rejoining it): no initial spin.
    pub fn mark_episode_started(&mut self) {
        self.episode_started = true;
    }

    /// Starts a new goal (§II-A): the decision memory is reset; graph and grid live in
    /// mapping and carry over.
    pub fn begin_subtask(&mut self, goal_id: GoalId, goal: GoalSpec) -> Result<(), AgentError> {
        let feature = goal_feature(self.embedder.as_ref(), &goal)?;
        self.memory.reset();
        let first = !self.episode_started;
        self.episode_started = true;
        let mode = if first && self.config.initial_spin_turns > 0 {
            Mode::Spin {
                turns_left: self.config.initial_spin_turns,
            }
        } else {
            Mode::Decide
        };
        self.log = SubtaskLog::default();
        self.idle_turns = 0;
        let facts = goal_facts(
            &goal,
            self.config.facts.as_ref().is_some_and(|w| w.image_support),
        );
        self.subtask = Some(Subtask {
            goal_id,
            goal,
            feature,
            facts,
            mode,
            used_viewpoints: Vec::new(),
            visited_targets: Vec::new(),
            end_reason: None,
        });
        Ok(())
    }

    /// Starts a frame taken at `pose`: counts forward moves that did not move the robot.
    pub fn begin_frame(&mut self, pose: Pose2) -> Result<(), AgentError> {
        if self.subtask.is_none() {
            return Err(AgentError::NoSubtask);
        }
        // Forward moves in a row that did not move the robot; any other action ends the
        // row (a turn faces elsewhere, so the next forward move is a new attempt).
        match (self.last_action, self.last_pose) {
            (Some(AgentAction::MoveForward), Some(last)) => {
                if (pose.x_m - last.x_m).hypot(pose.y_m - last.y_m) < 0.05 {
                    self.blocked_forward += 1;
                } else {
                    self.blocked_forward = 0;
                }
            }
            _ => self.blocked_forward = 0,
        }
        self.frame = FrameState {
            pose: Some(pose),
            mode_changes_left: self.config.mode_changes_per_frame,
            verdicts: Vec::new(),
            handler: "",
        };
        Ok(())
    }

    /// The first command of the frame.
    pub fn step(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
    ) -> Result<StepOutcome, AgentError> {
        self.run(world, field, None)
    }

    /// Continues the frame with the planner's answer to the last [`StepOutcome::Follow`].
    pub fn resume(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        followed: Result<AgentAction, RouteEnd>,
    ) -> Result<StepOutcome, AgentError> {
        self.run(world, field, Some(followed))
    }

    /// Ends the frame with `action`; returns the verdicts for mapping to record.
    pub fn end_frame(&mut self, action: AgentAction) -> Vec<VerdictRecord> {
        self.last_action = Some(action);
        self.last_pose = self.frame.pose;
        let kind = match action {
            AgentAction::MoveForward => "forward",
            AgentAction::TurnLeft | AgentAction::TurnRight => "turn",
            AgentAction::Stop => "stop",
        };
        *self
            .log
            .actions
            .entry(format!("{} {kind}", self.frame.handler))
            .or_default() += 1;
        if action == AgentAction::Stop {
            self.log.end_reason = self.subtask.as_ref().and_then(|s| s.end_reason.clone());
        }
        std::mem::take(&mut self.frame.verdicts)
    }

    fn pose(&self) -> Result<Pose2, AgentError> {
        self.frame.pose.ok_or(AgentError::NoFrame)
    }

    /// Runs mode handlers until one emits this frame's command.
    fn run(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        mut followed: Option<Result<AgentAction, RouteEnd>>,
    ) -> Result<StepOutcome, AgentError> {
        let pose = self.pose()?;
        loop {
            if followed.is_none() {
                if self.frame.mode_changes_left == 0 {
                    // Too many mode changes in one frame: turn to get a new view.
                    self.frame.handler = "mode-change limit";
                    return Ok(StepOutcome::Act(AgentAction::TurnLeft));
                }
                self.frame.mode_changes_left -= 1;
            }
            // The handler runs with the subtask's mode at Decide: a handler that fails
            // leaves the navigator deciding afresh next frame.
            let mode = std::mem::replace(&mut self.subtask_mut()?.mode, Mode::Decide);
            if followed.is_some() && !mode.follows_route() {
                self.subtask_mut()?.mode = mode;
                return Err(AgentError::UnexpectedRouteAnswer);
            }
            let handler = mode.name();
            let transition = match mode {
                Mode::Finished => Transition::act(AgentAction::Stop, Mode::Finished),
                Mode::Spin { turns_left } => on_spin(turns_left),
                Mode::Decide => self.on_decide(world, field)?,
                Mode::LookAt {
                    target_m,
                    turns_left,
                } => self.on_look_at(pose, target_m, turns_left),
                Mode::Explore(leg) => self.on_explore(world, field, pose, leg, followed.take())?,
                Mode::Approach(leg) => self.on_approach(world, pose, leg, followed.take())?,
                Mode::Verify(step) => self.on_verify(world, pose, step)?,
                Mode::Settle(step) => self.on_settle(pose, step),
            };
            match transition {
                Transition::Emit(outcome, mode) => {
                    self.frame.handler = handler;
                    self.subtask_mut()?.mode = mode;
                    return Ok(outcome);
                }
                Transition::Next(mode) => self.subtask_mut()?.mode = mode,
            }
        }
    }

    /// Decide: ask the reasoner; with nothing chosen, turn for a new view.
    fn on_decide(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
    ) -> Result<Transition, AgentError> {
        Ok(match self.decide(world, field, None)? {
            Some(mode) => {
                self.idle_turns = 0;
                Transition::Next(mode)
            }
            None => {
                self.idle_turns += 1;
                match self.config.max_idle_turns {
                    Some(limit) if self.idle_turns > limit => {
                        Transition::Next(self.finish("no reachable destination")?)
                    }
                    _ => Transition::act(AgentAction::TurnLeft, Mode::Decide),
                }
            }
        })
    }

    /// LookAt: turn toward the point until it is ahead or the turns are used up.
    fn on_look_at(&self, pose: Pose2, target_m: (f64, f64), turns_left: u32) -> Transition {
        let target_yaw = (target_m.1 - pose.y_m).atan2(target_m.0 - pose.x_m);
        let action = steer(pose.yaw_rad, target_yaw, self.config.look_at_tolerance_rad);
        if turns_left == 0 || action == AgentAction::MoveForward {
            Transition::Next(Mode::Decide)
        } else {
            Transition::act(
                action,
                Mode::LookAt {
                    target_m,
                    turns_left: turns_left - 1,
                },
            )
        }
    }

    /// Explore: follow the route to the target; on arrival look toward the frontier;
    /// every `redecide_every` actions ask the reasoner whether a goal object is now known.
    fn on_explore(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        pose: Pose2,
        leg: ExploreLeg,
        followed: Option<Result<AgentAction, RouteEnd>>,
    ) -> Result<Transition, AgentError> {
        let look_at = |s: &Self| {
            leg.look_at_m.map(|target_m| Mode::LookAt {
                target_m,
                turns_left: s.config.max_face_turns,
            })
        };
        match followed {
            Some(Ok(action)) => Ok(Transition::act(
                action,
                Mode::Explore(ExploreLeg {
                    actions: leg.actions + 1,
                    progress: self.progress(leg.progress, pose, leg.route.destination_m),
                    ..leg
                }),
            )),
            Some(Err(end)) => {
                self.subtask_mut()?
                    .visited_targets
                    .push(leg.route.destination_m);
                Ok(Transition::Next(match end {
                    RouteEnd::Arrived => look_at(self).unwrap_or(Mode::Decide),
                    RouteEnd::Unreachable(_) => Mode::Decide,
                }))
            }
            None => {
                if world.grid.is_none() || world.mask.is_none() {
                    return Err(AgentError::NoMap);
                }
                let (dx, dy) = (
                    leg.route.destination_m.0 - pose.x_m,
                    leg.route.destination_m.1 - pose.y_m,
                );
                let arrived = dx.hypot(dy) <= self.config.waypoint_reached_m;
                let blocked = self.blocked_forward >= self.config.explore_blocked_moves
                    || self.stalled(leg.progress);
                if !arrived && !blocked && leg.actions >= self.config.redecide_every {
                    // Periodic re-check for a goal object only: keeping the frontier
                    // otherwise avoids flip-flopping between targets whose scores change
                    // as the map grows.
                    let keep = Mode::Explore(ExploreLeg { actions: 0, ..leg });
                    let next = self.decide(world, field, Some(keep))?;
                    return Ok(Transition::Next(next.unwrap_or(Mode::Decide)));
                }
                if arrived || blocked {
                    self.subtask_mut()?
                        .visited_targets
                        .push(leg.route.destination_m);
                    let next = if arrived { look_at(self) } else { None };
                    return Ok(Transition::Next(next.unwrap_or(Mode::Decide)));
                }
                Ok(Transition::Emit(
                    StepOutcome::Follow(leg.route),
                    Mode::Explore(leg),
                ))
            }
        }
    }

    /// Approach: follow the route to the candidate's viewpoint, then verify; an approach
    /// that is blocked, unreachable or too long rules the node out for this goal.
    fn on_approach(
        &mut self,
        world: &WorldView<'_>,
        pose: Pose2,
        leg: ApproachLeg,
        followed: Option<Result<AgentAction, RouteEnd>>,
    ) -> Result<Transition, AgentError> {
        let verify = Mode::Verify(VerifyStep {
            node: leg.node,
            viewpoint: leg.viewpoint,
            turns: 0,
        });
        match followed {
            Some(Ok(action)) => Ok(Transition::act(
                action,
                Mode::Approach(ApproachLeg {
                    actions: leg.actions + 1,
                    progress: self.progress(leg.progress, pose, leg.route.destination_m),
                    ..leg
                }),
            )),
            Some(Err(RouteEnd::Arrived)) => {
                self.log.stop_cell_m = Some(leg.route.destination_m);
                Ok(Transition::Next(verify))
            }
            Some(Err(RouteEnd::Unreachable(_))) => {
                self.memory
                    .set_outcome(leg.node.0, VisitOutcome::Unreachable);
                Ok(Transition::Next(Mode::Decide))
            }
            None => {
                if world.grid.is_none() || world.mask.is_none() {
                    return Err(AgentError::NoMap);
                }
                let (dx, dy) = (
                    leg.route.destination_m.0 - pose.x_m,
                    leg.route.destination_m.1 - pose.y_m,
                );
                if dx.hypot(dy) <= self.config.approach_reached_m {
                    self.log.stop_cell_m = Some(leg.route.destination_m);
                    Ok(Transition::Next(verify))
                } else if self.blocked_forward >= self.config.approach_blocked_moves
                    || leg.actions >= self.config.max_approach_actions
                    || self.stalled(leg.progress)
                {
                    self.memory
                        .set_outcome(leg.node.0, VisitOutcome::Unreachable);
                    Ok(Transition::Next(Mode::Decide))
                } else {
                    Ok(Transition::Emit(
                        StepOutcome::Follow(leg.route),
                        Mode::Approach(leg),
                    ))
                }
            }
        }
    }

    /// Verify: face the candidate (up to `max_face_turns`), then ask the reasoner.
    fn on_verify(
        &mut self,
        world: &WorldView<'_>,
        pose: Pose2,
        step: VerifyStep,
    ) -> Result<Transition, AgentError> {
        let Some(target) = world.graph.node(step.node) else {
            return Ok(Transition::Next(Mode::Decide));
        };
        let target_yaw = (target.position_m.y - pose.y_m).atan2(target.position_m.x - pose.x_m);
        let error = wrap_angle(target_yaw - pose.yaw_rad);
        if error.abs() > self.config.face_tolerance_rad && step.turns < self.config.max_face_turns {
            let turn = if error > 0.0 {
                AgentAction::TurnLeft
            } else {
                AgentAction::TurnRight
            };
            return Ok(Transition::act(
                turn,
                Mode::Verify(VerifyStep {
                    turns: step.turns + 1,
                    ..step
                }),
            ));
        }
        self.verify(world, step.node, step.viewpoint)
    }

    /// A leg's progress after one more action from `pose` toward `destination_m`.
    fn progress(&self, progress: Progress, pose: Pose2, destination_m: (f64, f64)) -> Progress {
        let distance = (destination_m.0 - pose.x_m).hypot(destination_m.1 - pose.y_m);
        progress.update(
            (pose.x_m, pose.y_m),
            distance,
            self.config.stall_progress_m,
            self.config.stall_roam_m,
        )
    }

    /// A leg that has not come closer for `stall_frames` frames is given up.
    fn stalled(&self, progress: Progress) -> bool {
        self.config
            .stall_frames
            .is_some_and(|limit| progress.stalled_frames >= limit)
    }

    fn subtask_mut(&mut self) -> Result<&mut Subtask, AgentError> {
        self.subtask.as_mut().ok_or(AgentError::NoSubtask)
    }

    fn new_route(&mut self, destination_m: (f64, f64)) -> RouteRequest {
        self.next_route_id += 1;
        RouteRequest {
            route_id: self.next_route_id,
            destination_m,
        }
    }

    /// Rejected for `goal`, counting this frame's verdicts that mapping has not recorded.
    fn rejected_now(&self, node: &SceneNode, goal: GoalId) -> bool {
        node.is_rejected_for(goal)
            || self.frame.verdicts.iter().any(|v| {
                v.node == node.id
                    && v.goal == goal
                    && v.feedback.outcome == VerificationOutcome::NoConfirmed
            })
    }

    /// §II-C4: verify the candidate from this viewpoint; Yes ends the subtask.
    fn verify(
        &mut self,
        world: &WorldView<'_>,
        node: NodeId,
        viewpoint: u32,
    ) -> Result<Transition, AgentError> {
        let pose = self.pose()?;
        let (goal_id, modality, query) = {
            let s = self.subtask.as_ref().ok_or(AgentError::NoSubtask)?;
            let Some(f) = s.feature.as_ref() else {
                return Ok(Transition::Next(Mode::Decide));
            };
            (s.goal_id, s.goal.modality(), f.feature.clone())
        };
        let candidate = world.graph.node(node);
        let margin = self.config.verify_margin_m;
        // A detection counts for the candidate when mapping merged it into the node, or
        // (with a margin) when it lies on the node's box: a duplicate node of the same
        // object may have taken it, and a confused label on the candidate's spot is
        // evidence against it.
        let on_candidate = |id: NodeId, d: &Detection| {
            id == node
                || margin.is_some_and(|m| {
                    candidate.is_some_and(|c| {
                        (0..3).all(|k| {
                            (d.centroid_world[k] - c.position_m[k]).abs()
                                <= c.extent_m[k].max(0.0) / 2.0 + m
                        })
                    })
                })
        };
        let mut best: Option<f32> = None;
        for (id, d) in world.assignments {
            if !on_candidate(*id, d) {
                continue;
            }
            let s = self.similarity_of(
                world.graph,
                node,
                &d.category,
                &d.attributes,
                modality,
                &query,
            )?;
            best = Some(best.map_or(s, |b: f32| b.max(s)));
        }
        let evidence = VerificationEvidence {
            node_id: node,
            modality,
            best_similarity: best,
            viewpoints_tried: viewpoint + 1,
            max_viewpoints: self.config.max_viewpoints,
            view: ViewEvidence {
                width_px: world.image_size_px.0,
                height_px: world.image_size_px.1,
                detections: world.assignments.to_vec(),
            },
        };
        let below_view = best.is_none()
            && self.config.trust_below_view
            && modality == Modality::Category
            && candidate.is_some_and(|c| self.below_view(c, pose));
        let verdict = if below_view {
            Verdict {
                outcome: VerificationOutcome::Yes,
                note: "below the camera's view from here; accepted on the graph's evidence"
                    .to_owned(),
            }
        } else {
            self.reasoner.verify(&evidence)
        };
        self.log.verifications += 1;
        self.frame.verdicts.push(VerdictRecord {
            node,
            goal: goal_id,
            feedback: ViewFeedback {
                pose_m_rad: [pose.x_m, pose.y_m, pose.yaw_rad],
                outcome: verdict.outcome,
                note: verdict.note.clone(),
            },
        });
        self.subtask_mut()?
            .used_viewpoints
            .push((node, (pose.x_m, pose.y_m)));
        match verdict.outcome {
            VerificationOutcome::Yes => {
                self.memory.set_outcome(node.0, VisitOutcome::Verified);
                self.subtask_mut()?.end_reason =
                    Some(format!("verified node {}: {}", node.0, verdict.note));
                match (self.config.settle, self.log.stop_cell_m) {
                    (Some(_), Some(cell_m)) => Ok(Transition::Next(Mode::Settle(SettleStep {
                        cell_m,
                        actions: 0,
                    }))),
                    _ => Ok(Transition::act(AgentAction::Stop, Mode::Finished)),
                }
            }
            VerificationOutcome::NoUncertain => {
                self.memory.set_outcome(node.0, VisitOutcome::Deferred);
                // Another viewpoint on the same candidate, if one is reachable.
                Ok(Transition::Next(match self.plan_approach(world, node)? {
                    Some(destination_m) => Mode::Approach(ApproachLeg {
                        node,
                        route: self.new_route(destination_m),
                        viewpoint: viewpoint + 1,
                        actions: 0,
                        progress: Progress::START,
                    }),
                    None => Mode::Decide,
                }))
            }
            VerificationOutcome::NoConfirmed => {
                self.memory.set_outcome(node.0, VisitOutcome::Rejected);
                self.log.rejections += 1;
                Ok(Transition::Next(Mode::Decide))
            }
        }
    }

    /// Settle: turn toward the stop cell and step onto it while a step brings the robot
    /// closer than `SettleConfig::within_m`, at most `max_actions`; then stop. The
    /// approach ends up to `approach_reached_m` from its cell, and a cell on a viewpoint
    /// reached 0.3 m short is a stop off it.
    fn on_settle(&self, pose: Pose2, step: SettleStep) -> Transition {
        let Some(settle) = self.config.settle else {
            return Transition::act(AgentAction::Stop, Mode::Finished);
        };
        let (dx, dy) = (step.cell_m.0 - pose.x_m, step.cell_m.1 - pose.y_m);
        let distance = dx.hypot(dy);
        let stuck = step.actions > 0 && self.blocked_forward > 0;
        if distance <= settle.within_m || step.actions >= settle.max_actions || stuck {
            return Transition::act(AgentAction::Stop, Mode::Finished);
        }
        let action = steer(
            pose.yaw_rad,
            dy.atan2(dx),
            self.config.follower.heading_tolerance_rad,
        );
        if action == AgentAction::MoveForward {
            // Only a step that lands nearer the cell than the robot is now.
            let (s, c) = pose.yaw_rad.sin_cos();
            let step_m = settle.forward_step_m;
            let after = (dx - c * step_m).hypot(dy - s * step_m);
            if after >= distance - 0.02 {
                return Transition::act(AgentAction::Stop, Mode::Finished);
            }
        }
        Transition::act(
            action,
            Mode::Settle(SettleStep {
                actions: step.actions + 1,
                ..step
            }),
        )
    }

    /// Whether the node's whole box lies below the camera's vertical field of view from
    /// `pose` (the stop cells' camera model; false without it).
    fn below_view(&self, node: &SceneNode, pose: Pose2) -> bool {
        let Some(camera) = self.config.stop.as_ref() else {
            return false;
        };
        let horizontal = (node.position_m.x - pose.x_m).hypot(node.position_m.y - pose.y_m);
        let top_m = node.position_m.z + node.extent_m.z.max(0.0) / 2.0;
        (top_m - camera.camera_height_m).atan2(horizontal) < -camera.half_vfov_rad
    }

    /// Similarity of a node to the goal as the modality needs it: category goals compare
    /// the category word; language and image goals the node in its graph context.
    fn similarity_of(
        &self,
        graph: &SceneGraph,
        node: NodeId,
        category: &str,
        attributes: &[String],
        modality: Modality,
        query: &[f32],
    ) -> Result<f32, EmbedError> {
        if let (Some(weights), Some(facts)) = (&self.config.facts, self.goal_facts())
            && (modality == Modality::Language
                || (modality == Modality::Image && weights.for_image_goals))
        {
            let node_facts =
                NodeFacts::of(graph, node, category, attributes, weights.touching_only);
            let mut failure = None;
            let mut similar = |a: &str, b: &str| {
                if a == b {
                    return 1.0;
                }
                match (self.embedder.embed(a), self.embedder.embed(b)) {
                    (Ok(x), Ok(y)) => cosine_similarity(&x, &y),
                    (Err(e), _) | (_, Err(e)) => {
                        failure = Some(e);
                        0.0
                    }
                }
            };
            let score = fact_match(&facts, &node_facts, weights, &mut similar);
            return match failure {
                Some(e) => Err(e),
                None => Ok(score),
            };
        }
        let feature = match modality {
            Modality::Category => self.embedder.embed(category)?,
            Modality::Language => self
                .embedder
                .embed(&context_description(graph, node, category, attributes))?,
            Modality::Image => {
                let centre = detection_text(category, attributes);
                let context = context_categories(graph, node, category);
                centre_context_feature(self.embedder.as_ref(), &centre, &context)?
            }
        };
        Ok(cosine_similarity(&feature, query))
    }

    fn robot_distance(&self, world: &WorldView<'_>) -> Result<Option<DistanceField>, AgentError> {
        let pose = self.pose()?;
        let (Some(grid), Some(mask)) = (world.grid, world.mask) else {
            return Ok(None);
        };
        Ok(robot_distance(grid, mask, pose, &self.config))
    }

    /// An approach point for `node`: a reachable cell within the standoff of its
    /// footprint, away from viewpoints already used for it, nearest to the robot.
    fn plan_approach(
        &self,
        world: &WorldView<'_>,
        node: NodeId,
    ) -> Result<Option<(f64, f64)>, AgentError> {
        let (Some(grid), Some(mask)) = (world.grid, world.mask) else {
            return Ok(None);
        };
        let Some(target) = world.graph.node(node) else {
            return Ok(None);
        };
        let Some(distance) = self.robot_distance(world)? else {
            return Ok(None);
        };
        let used: Vec<(f64, f64)> = self
            .subtask
            .as_ref()
            .map(|s| {
                s.used_viewpoints
                    .iter()
                    .filter(|(n, _)| *n == node)
                    .map(|(_, p)| *p)
                    .collect()
            })
            .unwrap_or_default();
        if let Some(cell) = self.image_view_cell(world, grid, &distance, target, &used) {
            return Ok(passable_point(grid, mask, cell));
        }
        let cell = match &self.config.stop {
            Some(stop) => stop_cell(
                grid,
                world.graph,
                &distance,
                target,
                &used,
                self.config.viewpoint_separation_m,
                stop,
            )
            .map(|(cell, _)| cell),
            None => approach_cell(
                grid,
                &distance,
                target,
                self.config.object_standoff_m,
                &used,
                self.config.viewpoint_separation_m,
            ),
        };
        Ok(cell.and_then(|cell| passable_point(grid, mask, cell)))
    }

    /// For an image goal, the cell of a stored view of `target` that looked like the
    /// picture (see [`crate::approach::ImageViewConfig`]).
    fn image_view_cell(
        &self,
        world: &WorldView<'_>,
        grid: &OccupancyGrid,
        distance: &DistanceField,
        target: &SceneNode,
        used: &[(f64, f64)],
    ) -> Option<CellIndex> {
        let config = self.config.image_views.as_ref()?;
        let GoalSpec::Image {
            detections,
            width_px,
            height_px,
        } = &self.subtask.as_ref()?.goal
        else {
            return None;
        };
        let (centre, _) = image_goal_centre(detections, *width_px, *height_px)?;
        if centre.category != target.category {
            return None;
        }
        image_view_cell(
            grid,
            distance,
            target,
            relative_box(centre.view.bbox_px, (*width_px, *height_px)),
            world.image_size_px,
            used,
            self.config.viewpoint_separation_m,
            config,
        )
    }

    /// One decision cycle (§II-C2, §II-C3): the mode to continue in, or `None` when
    /// nothing could be chosen this frame. With `keep`, an Explore decision keeps that
    /// mode (the current exploration target) instead of choosing a new one.
    fn decide(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        keep: Option<Mode>,
    ) -> Result<Option<Mode>, AgentError> {
        self.cycle += 1;
        self.log.decisions += 1;
        let Some(query) = self.goal_query() else {
            // An image goal in which nothing was recognised: explore only.
            return match keep {
                Some(mode) => Ok(Some(mode)),
                None => self.explore(world, field, None),
            };
        };
        let Some(grid) = world.grid else {
            return Ok(None);
        };
        let Some(distance) = self.robot_distance(world)? else {
            return Ok(None);
        };
        let (modality, goal_text) = {
            let s = self.subtask.as_ref().ok_or(AgentError::NoSubtask)?;
            (
                s.goal.modality(),
                s.feature
                    .as_ref()
                    .map(|f| f.text.clone())
                    .unwrap_or_default(),
            )
        };
        let mut candidates = Vec::new();
        for node in world.graph.nodes() {
            let rejected = self.rejected_now(node, query.goal);
            let rel = if rejected {
                0.0
            } else {
                relevance(node, &query)
            };
            // Reasoners choose only among nodes with relevance > 0 (the rule reasoner
            // needs relevance >= min_relevance first); a language goal's context text is
            // a fresh embedding per node and cycle, the bulk of an evaluation's time.
            let similarity = if rel > 0.0 {
                self.similarity_of(
                    world.graph,
                    node.id,
                    &node.category,
                    &node.attributes,
                    modality,
                    &query.feature,
                )?
            } else {
                0.0
            };
            let approach = approach_cell(
                grid,
                &distance,
                node,
                self.config.object_standoff_m,
                &[],
                0.0,
            );
            candidates.push(Candidate {
                node_id: node.id,
                category: node.category.clone(),
                description: detection_text(&node.category, &node.attributes),
                relevance: rel,
                similarity,
                rejected,
                distance_m: approach.and_then(|c| distance.distance_m(c)),
                observations: node.observation_count,
            });
        }
        let decision = self.reasoner.decide(&DecisionContext {
            cycle: self.cycle,
            modality,
            goal_text: &goal_text,
            candidates: &candidates,
            memory: &self.memory,
            graph: Some(world.graph),
            goal: self.subtask.as_ref().map(|s| &s.goal),
        });
        match decision {
            Decision::Object { node_id, excerpt } => {
                let category = world.graph.node(node_id).map(|n| n.category.clone());
                let destination = self.plan_approach(world, node_id)?;
                self.memory.push(DecisionRecord {
                    cycle: self.cycle,
                    kind: DestinationKind::Object,
                    node_id: Some(node_id.0),
                    category,
                    excerpt,
                    outcome: if destination.is_some() {
                        VisitOutcome::Pending
                    } else {
                        VisitOutcome::Unreachable
                    },
                });
                match destination {
                    Some(destination_m) => Ok(Some(Mode::Approach(ApproachLeg {
                        node: node_id,
                        route: self.new_route(destination_m),
                        viewpoint: 0,
                        actions: 0,
                        progress: Progress::START,
                    }))),
                    None => self.explore(world, field, Some(distance)),
                }
            }
            Decision::Explore { .. } => match keep {
                Some(mode) => Ok(Some(mode)),
                None => self.explore(world, field, Some(distance)),
            },
        }
    }

    /// An exploration destination by the policy (§II-C3): the mode to continue in, or
    /// `None` when the chosen target could not be routed to this frame.
    fn explore(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        distance: Option<DistanceField>,
    ) -> Result<Option<Mode>, AgentError> {
        let (Some(grid), Some(mask)) = (world.grid, world.mask) else {
            return Ok(None);
        };
        let distance = match distance {
            Some(d) => d,
            None => match self.robot_distance(world)? {
                Some(d) => d,
                None => return Ok(None),
            },
        };
        let visited = self
            .subtask
            .as_ref()
            .map(|s| s.visited_targets.clone())
            .unwrap_or_default();
        let radius = self.config.visited_radius_m;
        let uses_field = self.policy.uses_field();
        let received = if uses_field {
            field.frontiers().cloned()
        } else {
            None
        };
        let semantic_field = if uses_field {
            field.field()
        } else {
            &self.no_field
        };
        let scored = received
            .unwrap_or_else(|| {
                scored_frontiers(grid, mask, &distance, semantic_field, &self.config)
            })
            .retain(|f| {
                f.travel_distance_m.is_finite()
                    && f.travel_distance_m > self.config.waypoint_reached_m
                    && !visited
                        .iter()
                        .any(|v| (v.0 - f.waypoint_m.0).hypot(v.1 - f.waypoint_m.1) < radius)
            });
        let frontiers = &scored.frontiers;
        let target = self.policy.explore_target(
            grid,
            semantic_field,
            &distance,
            &scored,
            &self.config.scoring,
        );
        let (cell, kind, look_at, excerpt) = match target {
            ExploreTarget::Frontier {
                index,
                waypoint,
                score,
                choice,
                ..
            } => (
                waypoint,
                DestinationKind::Frontier,
                Some(frontiers[index].centroid_m),
                format!("frontier {index} ({choice:?}, U {score:.3})"),
            ),
            ExploreTarget::SemanticPeak {
                cell, peak_value, ..
            } => {
                let centre = grid.cell_center_m(cell);
                if visited
                    .iter()
                    .any(|v| (v.0 - centre.0).hypot(v.1 - centre.1) < radius)
                {
                    return self.finish("nothing left to explore").map(Some);
                }
                (
                    cell,
                    DestinationKind::SemanticPeak,
                    None,
                    format!("semantic peak {peak_value:.3}"),
                )
            }
            ExploreTarget::NothingLeft => return self.finish("nothing left to explore").map(Some),
        };
        let Some(destination_m) = passable_point(grid, mask, cell) else {
            self.subtask_mut()?
                .visited_targets
                .push(grid.cell_center_m(cell));
            return Ok(None);
        };
        self.memory.push(DecisionRecord {
            cycle: self.cycle,
            kind,
            node_id: None,
            category: None,
            excerpt,
            outcome: VisitOutcome::Pending,
        });
        Ok(Some(Mode::Explore(ExploreLeg {
            route: self.new_route(destination_m),
            kind,
            actions: 0,
            look_at_m: look_at,
            progress: Progress::START,
        })))
    }

    /// Ends the subtask with Stop for `reason`.
    fn finish(&mut self, reason: &str) -> Result<Mode, AgentError> {
        self.subtask_mut()?.end_reason = Some(reason.to_owned());
        Ok(Mode::Finished)
    }
}

/// Spin: turn left until the turns are used up, then decide.
fn on_spin(turns_left: u32) -> Transition {
    match turns_left.checked_sub(1) {
        None => Transition::Next(Mode::Decide),
        Some(turns_left) => Transition::act(AgentAction::TurnLeft, Mode::Spin { turns_left }),
    }
}

/// The centre of `cell` if a route may end there (the cell is passable now).
fn passable_point(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    cell: CellIndex,
) -> Option<(f64, f64)> {
    mask.is_passable(cell).then(|| grid.cell_center_m(cell))
}

/// "the red ceramic mug on the counter next to the sink", from the node's edges.
fn context_description(
    graph: &SceneGraph,
    node: NodeId,
    category: &str,
    attributes: &[String],
) -> String {
    let mut text = format!("the {}", detection_text(category, attributes));
    let mut on: Option<(f64, String)> = None;
    let mut next_to: Option<(f64, String)> = None;
    for edge in graph.edges() {
        let (other, role_source) = if edge.source == node {
            (edge.target, true)
        } else if edge.target == node {
            (edge.source, false)
        } else {
            continue;
        };
        let Some(other_node) = graph.node(other) else {
            continue;
        };
        let slot = match (edge.relation, role_source) {
            (SpatialRelation::On | SpatialRelation::In, true) => &mut on,
            (SpatialRelation::NextTo | SpatialRelation::Near, _) => &mut next_to,
            _ => continue,
        };
        if slot.as_ref().is_none_or(|(d, _)| edge.distance_m < *d) {
            *slot = Some((edge.distance_m, other_node.category.clone()));
        }
    }
    if let Some((_, parent)) = on {
        text.push_str(&format!(" on the {parent}"));
    }
    if let Some((_, near)) = next_to {
        text.push_str(&format!(" next to the {near}"));
    }
    text
}

/// Up to three categories of the node's nearest neighbours (other than its own).
fn context_categories(graph: &SceneGraph, node: NodeId, category: &str) -> Vec<String> {
    let mut near: Vec<(f64, String)> = graph
        .edges()
        .filter_map(|e| {
            let other = if e.source == node {
                e.target
            } else if e.target == node {
                e.source
            } else {
                return None;
            };
            let n = graph.node(other)?;
            (n.category != category).then(|| (e.distance_m, n.category.clone()))
        })
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut out: Vec<String> = Vec::new();
    for (_, c) in near {
        if !out.contains(&c) {
            out.push(c);
        }
        if out.len() == 3 {
            break;
        }
    }
    out
}
/// Geodesic distances from the robot at `pose`, snapped onto the mask first (inflation
/// can cover its own cell; a robot wedged deeper in the margin looks farther rather than
/// turning in place forever).
pub fn robot_distance(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    pose: Pose2,
    config: &AgentConfig,
) -> Option<DistanceField> {
    geodesic_from_point(
        grid,
        mask,
        (pose.x_m, pose.y_m),
        config.snap_radius_m,
        config.max_snap_radius_m,
    )
}

/// C_t and U_t of a frame: the frontiers of `grid` reachable from `distance` (the robot's
/// distance field), scored under `field` — what the field stage publishes and what the
/// navigator computes itself when it has no field stage's.
pub fn scored_frontiers(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    distance: &DistanceField,
    field: &SemanticField,
    config: &AgentConfig,
) -> ScoredFrontiers {
    let frontiers = extract_frontiers(grid, mask, distance, &config.frontier);
    ScoredFrontiers::score(grid, field, mask, frontiers, &config.scoring)
}

const MAX_APPROACH_HALF_EXTENT_M: f64 = 0.6;
const PREFERRED_GAP_M: f64 = 0.5;
const APPROACH_GAP_WEIGHT: f64 = 2.0;

/// A reachable cell within `standoff_m` of the node's footprint and at least
/// `separation_m` from every point in `avoid`, trading travel distance (by `distance`)
/// against standing about `PREFERRED_GAP_M` from the object.
fn approach_cell(
    grid: &OccupancyGrid,
    distance: &DistanceField,
    node: &SceneNode,
    standoff_m: f64,
    avoid: &[(f64, f64)],
    separation_m: f64,
) -> Option<CellIndex> {
    // Extents come from the points seen so far and can be inflated by merged views;
    // beyond 0.6 m they would let the approach drift far from the object.
    let half_x = (node.extent_m.x.max(0.0) / 2.0).min(MAX_APPROACH_HALF_EXTENT_M);
    let half_y = (node.extent_m.y.max(0.0) / 2.0).min(MAX_APPROACH_HALF_EXTENT_M);
    let reach = half_x.max(half_y) + standoff_m;
    let (cx, cy) = (node.position_m.x, node.position_m.y);
    let (col, row) = grid.world_to_cell_signed(cx, cy);
    let r = (reach / grid.resolution_m()).ceil() as i64;
    let mut best: Option<(CellIndex, f64)> = None;
    for dr in -r..=r {
        for dc in -r..=r {
            let (c, rr) = (col + dc, row + dr);
            if c < 0 || rr < 0 || c >= i64::from(grid.width()) || rr >= i64::from(grid.height()) {
                continue;
            }
            let cell = CellIndex::new(c as u32, rr as u32);
            let Some(d) = distance.distance_m(cell) else {
                continue;
            };
            let (x, y) = grid.cell_center_m(cell);
            // Distance from the cell to the footprint box (axis-aligned estimate).
            let gap_x = ((x - cx).abs() - half_x).max(0.0);
            let gap_y = ((y - cy).abs() - half_y).max(0.0);
            let gap = gap_x.hypot(gap_y);
            if gap > standoff_m {
                continue;
            }
            if avoid
                .iter()
                .any(|p| (p.0 - x).hypot(p.1 - y) < separation_m)
            {
                continue;
            }
            // Short travel, and a view distance where the object fills the frame but is
            // not below the camera's field of view.
            let cost = d + APPROACH_GAP_WEIGHT * (gap - PREFERRED_GAP_M).abs();
            if best.is_none_or(|(_, bc)| cost < bc) {
                best = Some((cell, cost));
            }
        }
    }
    best.map(|(c, _)| c)
}

#[cfg(test)]
mod tests {
    //! One test per mode handler, with a scripted reasoner and a hand-made world: an
    //! 8 m × 8 m room, free on the left half and unknown on the right (so there is a
    //! frontier), and one "mug" node at (2, 5).
    use std::collections::VecDeque;
    use std::sync::OnceLock;

    use cgfm_core::graph::GraphConfig;
    use cgfm_core::grid::{CellState, UnknownCells};
    use cgfm_core::synthetic::box_detection;
    use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};

    use super::*;

    fn embedder() -> Arc<TextEmbedder> {
        static EMBEDDER: OnceLock<Arc<TextEmbedder>> = OnceLock::new();
        Arc::clone(EMBEDDER.get_or_init(|| {
            let paths = ModelPaths::discover().expect("navigator tests need scripts/setup.sh");
            let options = EmbedderOptions {
                max_batch: 1,
                ..EmbedderOptions::default()
            };
            Arc::new(TextEmbedder::new(&paths, options).expect("embedder"))
        }))
    }

    /// Answers decisions and verifications from queues; Explore / Yes when empty.
    #[derive(Default)]
    struct Scripted {
        decisions: VecDeque<Decision>,
        verdicts: VecDeque<VerificationOutcome>,
    }

    impl Reasoner for Scripted {
        fn name(&self) -> &str {
            "scripted"
        }
        fn decide(&mut self, _: &DecisionContext<'_>) -> Decision {
            self.decisions.pop_front().unwrap_or(Decision::Explore {
                excerpt: "script ended".into(),
            })
        }
        fn verify(&mut self, _: &VerificationEvidence) -> Verdict {
            Verdict {
                outcome: self
                    .verdicts
                    .pop_front()
                    .unwrap_or(VerificationOutcome::Yes),
                note: "scripted".into(),
            }
        }
    }

    struct World {
        graph: SceneGraph,
        grid: OccupancyGrid,
        mask: TraversableMask,
        mug: NodeId,
    }

    impl World {
        fn new() -> Self {
            let mut grid = OccupancyGrid::new(0.0, 0.0, 0.05, 160, 160).expect("grid");
            grid.fill_world_rect(0.0, 0.0, 4.0, 8.0, CellState::Free);
            // A table under the mug: the approach must stop beside it.
            grid.fill_world_rect(1.8, 4.8, 2.2, 5.2, CellState::Obstacle);
            let mask = grid.traversable(0.18, UnknownCells::Blocked);
            let mut graph = SceneGraph::new();
            let feature = embedder().embed("mug").expect("embed");
            let detection = Detection {
                attributes: vec!["red".into()],
                feature,
                ..box_detection("mug", [2.0, 5.0, 0.8], [0.3, 0.3, 0.3])
            };
            let report = graph.integrate(&GraphConfig::default(), 1, &[detection]);
            let mug = report.assigned[0];
            Self {
                graph,
                grid,
                mask,
                mug,
            }
        }

        fn view(&self) -> WorldView<'_> {
            WorldView {
                graph: &self.graph,
                grid: Some(&self.grid),
                mask: Some(&self.mask),
                assignments: &[],
                image_size_px: (160, 120),
            }
        }
    }

    fn navigator(reasoner: Scripted, spin: u32) -> Navigator {
        let config = AgentConfig {
            initial_spin_turns: spin,
            ..AgentConfig::default()
        };
        let mut nav = Navigator::new(config, Policy::Cgfm, embedder(), Box::new(reasoner));
        nav.begin_subtask(
            GoalId(0),
            GoalSpec::Category {
                category: "mug".into(),
            },
        )
        .expect("subtask");
        nav
    }

    fn frame(nav: &mut Navigator, x_m: f64, y_m: f64, yaw_rad: f64) {
        nav.begin_frame(Pose2 { x_m, y_m, yaw_rad }).expect("frame");
    }

    fn object(node: NodeId) -> Decision {
        Decision::Object {
            node_id: node,
            excerpt: "scripted".into(),
        }
    }

    #[test]
    fn a_category_candidate_below_the_view_is_accepted_only_when_trusted() {
        let world = World::new();
        let stop = Transition::act(AgentAction::Stop, Mode::Finished);
        // The mug's box tops out at 0.95 m: from 0.5 m away a level camera at 1.31 m
        // with a 32° half field of view cannot see it; from 2 m it can.
        for (trust, y_m, stops) in [(false, 4.5, false), (true, 4.5, true), (true, 3.0, false)] {
            let reasoner = Scripted {
                verdicts: VecDeque::from([VerificationOutcome::NoConfirmed]),
                ..Scripted::default()
            };
            let mut nav = navigator(reasoner, 0);
            nav.config.trust_below_view = trust;
            frame(&mut nav, 2.0, y_m, std::f64::consts::FRAC_PI_2);
            let t = nav.verify(&world.view(), world.mug, 1).expect("verify");
            assert_eq!(t == stop, stops, "trust {trust}, y {y_m}: {t:?}");
        }
    }

    #[test]
    fn settling_turns_toward_the_stop_cell_steps_onto_it_and_stops() {
        let mut nav = navigator(Scripted::default(), 0);
        nav.config.settle = Some(crate::config::SettleConfig::default());
        let step = |actions| SettleStep {
            cell_m: (2.0, 4.3),
            actions,
        };
        let at = |x_m, y_m, yaw_rad| Pose2 { x_m, y_m, yaw_rad };
        let north = std::f64::consts::FRAC_PI_2;
        // 0.28 m short, facing the cell: one step lands 0.03 m from it.
        assert_eq!(
            nav.on_settle(at(2.0, 4.02, north), step(0)),
            Transition::act(AgentAction::MoveForward, Mode::Settle(step(1)))
        );
        // Facing away (east): turn toward it first.
        assert_eq!(
            nav.on_settle(at(2.0, 4.02, 0.0), step(0)),
            Transition::act(AgentAction::TurnLeft, Mode::Settle(step(1)))
        );
        let stop = Transition::act(AgentAction::Stop, Mode::Finished);
        // On the cell, or a step would overshoot farther than it is now: stop.
        assert_eq!(nav.on_settle(at(2.0, 4.25, north), step(2)), stop);
        assert_eq!(nav.on_settle(at(2.0, 4.17, north), step(2)), stop);
        // Out of actions.
        assert_eq!(nav.on_settle(at(2.0, 3.5, north), step(8)), stop);
        // Off: a yes stops at once.
        nav.config.settle = None;
        assert_eq!(nav.on_settle(at(2.0, 4.02, north), step(0)), stop);
    }

    #[test]
    fn spin_turns_then_decides() {
        assert_eq!(on_spin(0), Transition::Next(Mode::Decide));
        assert_eq!(
            on_spin(2),
            Transition::act(AgentAction::TurnLeft, Mode::Spin { turns_left: 1 })
        );
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 2);
        let mut field = SemanticField::new(FieldConfig::default());
        for _ in 0..2 {
            frame(&mut nav, 1.0, 1.0, 0.0);
            assert_eq!(
                nav.step(&world.view(), &mut field).expect("step"),
                StepOutcome::Act(AgentAction::TurnLeft)
            );
            nav.end_frame(AgentAction::TurnLeft);
        }
        frame(&mut nav, 1.0, 1.0, 0.0);
        // Spin over: the (empty) script says Explore, so a frontier route follows.
        assert!(matches!(
            nav.step(&world.view(), &mut field).expect("step"),
            StepOutcome::Follow(_)
        ));
        assert!(matches!(nav.mode(), Some(Mode::Explore(_))));
    }

    #[test]
    fn decide_object_approaches_a_reachable_cell_beside_it() {
        let world = World::new();
        let mut script = Scripted::default();
        script.decisions.push_back(object(world.mug));
        let mut nav = navigator(script, 0);
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        let StepOutcome::Follow(route) = nav.step(&world.view(), &mut field).expect("step") else {
            panic!("expected a route");
        };
        let Some(Mode::Approach(leg)) = nav.mode() else {
            panic!("expected an approach, got {:?}", nav.mode());
        };
        assert_eq!(leg.node, world.mug);
        let (x, y) = route.destination_m;
        let cell = world.grid.world_to_cell(x, y).expect("in grid");
        assert!(world.mask.is_passable(cell));
        let gap = (x - 2.0).hypot(y - 5.0);
        assert!(
            gap < 1.2,
            "destination {x:.2},{y:.2} is {gap:.2} m from the mug"
        );
        assert_eq!(nav.memory().records()[0].outcome, VisitOutcome::Pending);
    }

    #[test]
    fn decide_with_no_map_turns_in_place() {
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 0);
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        let view = WorldView {
            grid: None,
            mask: None,
            ..world.view()
        };
        assert_eq!(
            nav.step(&view, &mut field).expect("step"),
            StepOutcome::Act(AgentAction::TurnLeft)
        );
        assert_eq!(nav.mode(), Some(Mode::Decide));
    }

    #[test]
    fn explore_follows_then_looks_at_the_frontier_on_arrival() {
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 0);
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        let StepOutcome::Follow(route) = nav.step(&world.view(), &mut field).expect("step") else {
            panic!("expected a route");
        };
        // The only frontier is the free/unknown border at x = 4.
        assert!(route.destination_m.0 > 3.0, "{route:?}");
        let out = nav
            .resume(&world.view(), &mut field, Ok(AgentAction::MoveForward))
            .expect("resume");
        assert_eq!(out, StepOutcome::Act(AgentAction::MoveForward));
        let Some(Mode::Explore(leg)) = nav.mode() else {
            panic!("still exploring");
        };
        assert_eq!(leg.actions, 1);
        nav.end_frame(AgentAction::MoveForward);
        // Arrived facing away from the frontier (yaw π): LookAt turns toward it.
        frame(&mut nav, route.destination_m.0, route.destination_m.1, PI);
        let out = nav.step(&world.view(), &mut field).expect("step");
        assert!(matches!(
            out,
            StepOutcome::Act(AgentAction::TurnLeft | AgentAction::TurnRight)
        ));
        assert!(matches!(nav.mode(), Some(Mode::LookAt { .. })));
    }

    #[test]
    fn an_exploration_that_stops_coming_closer_is_given_up() {
        // A route flipping between two plans turns the robot on the spot: after
        // `stall_frames` actions without getting 0.25 m closer the target counts as visited.
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 0);
        let limit = nav.config.stall_frames.expect("on by default");
        let mut field = SemanticField::new(FieldConfig::default());
        let mut target = None;
        // The first action sets the distance to beat; `limit` more without progress.
        for k in 0..=limit {
            frame(&mut nav, 1.0, 1.0, 0.0);
            let StepOutcome::Follow(route) = nav.step(&world.view(), &mut field).expect("step")
            else {
                panic!("frame {k}: expected the route");
            };
            let destination = *target.get_or_insert(route.destination_m);
            assert_eq!(route.destination_m, destination, "frame {k}: same target");
            nav.resume(&world.view(), &mut field, Ok(AgentAction::TurnLeft))
                .expect("resume");
            nav.end_frame(AgentAction::TurnLeft);
        }
        // Given up: the world's only frontier is visited, so nothing is left.
        frame(&mut nav, 1.0, 1.0, 0.0);
        assert_eq!(
            nav.step(&world.view(), &mut field).expect("step"),
            StepOutcome::Act(AgentAction::Stop)
        );
        let visited = &nav.subtask.as_ref().expect("subtask").visited_targets;
        assert_eq!(visited.as_slice(), [target.expect("a target")]);
    }

    #[test]
    fn a_detour_away_from_the_destination_is_progress_shuttling_is_not() {
        let step = |p: Progress, x: f64| p.update((x, 0.0), (10.0 - x).abs(), 0.25, 1.0);
        // Walking away from a destination at x = 10 (around a wall): every metre resets.
        let mut p = step(Progress::START, 5.0);
        for k in 1..=12 {
            p = step(p, 5.0 - 0.25 * f64::from(k));
        }
        assert!(p.stalled_frames < 4, "{p:?}");
        // Shuttling between two cells 0.25 m apart never does.
        let mut p = step(Progress::START, 5.0);
        for k in 1..=12 {
            p = step(p, if k % 2 == 0 { 5.0 } else { 4.75 });
        }
        assert_eq!(p.stalled_frames, 12);
    }

    #[test]
    fn approach_arrival_faces_the_candidate_then_a_yes_stops() {
        let world = World::new();
        let mut script = Scripted::default();
        script.decisions.push_back(object(world.mug));
        script.verdicts.push_back(VerificationOutcome::Yes);
        let mut nav = navigator(script, 0);
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        let StepOutcome::Follow(_) = nav.step(&world.view(), &mut field).expect("step") else {
            panic!("expected a route");
        };
        // The planner says arrived, with the robot facing away from the mug.
        let out = nav
            .resume(&world.view(), &mut field, Err(RouteEnd::Arrived))
            .expect("resume");
        assert!(matches!(
            out,
            StepOutcome::Act(AgentAction::TurnLeft | AgentAction::TurnRight)
        ));
        assert!(matches!(nav.mode(), Some(Mode::Verify(_))));
        nav.end_frame(AgentAction::TurnLeft);
        // Facing the mug: the scripted Yes ends the subtask with Stop and a verdict.
        let yaw = (5.0f64 - 4.0).atan2(2.0 - 2.0);
        frame(&mut nav, 2.0, 4.0, yaw);
        assert_eq!(
            nav.step(&world.view(), &mut field).expect("step"),
            StepOutcome::Act(AgentAction::Stop)
        );
        assert_eq!(nav.mode(), Some(Mode::Finished));
        let verdicts = nav.end_frame(AgentAction::Stop);
        assert_eq!(verdicts.len(), 1);
        assert_eq!(verdicts[0].feedback.outcome, VerificationOutcome::Yes);
        assert!(
            nav.log()
                .end_reason
                .as_deref()
                .is_some_and(|r| r.starts_with("verified node"))
        );
        // Each action is counted under the mode that chose it.
        let actions: Vec<(&str, u32)> = nav
            .log()
            .actions
            .iter()
            .map(|(k, n)| (k.as_str(), *n))
            .collect();
        assert_eq!(actions, [("verify stop", 1), ("verify turn", 1)]);
    }

    #[test]
    fn a_rejection_is_counted_and_the_node_is_not_offered_again() {
        let world = World::new();
        let mut script = Scripted::default();
        script.decisions.push_back(object(world.mug));
        script.verdicts.push_back(VerificationOutcome::NoConfirmed);
        let mut nav = navigator(script, 0);
        let mut field = SemanticField::new(FieldConfig::default());
        // Facing the mug within the tolerance (76° to it, heading 90°).
        frame(&mut nav, 1.0, 1.0, PI / 2.0);
        assert!(matches!(
            nav.step(&world.view(), &mut field).expect("step"),
            StepOutcome::Follow(_)
        ));
        // Arrived, already facing: verify says No-Confirmed and the next decision
        // explores; approach, verify, decide and explore are more mode changes than one
        // frame allows, so this frame ends with a turn and the next follows the route.
        let out = nav
            .resume(&world.view(), &mut field, Err(RouteEnd::Arrived))
            .expect("resume");
        assert_eq!(out, StepOutcome::Act(AgentAction::TurnLeft));
        assert!(matches!(nav.mode(), Some(Mode::Explore(_))));
        assert_eq!(nav.log().rejections, 1);
        assert!(nav.memory().ruled_out(world.mug.0));
        let node = world.graph.node(world.mug).expect("node");
        assert!(nav.rejected_now(node, GoalId(0)));
    }

    #[test]
    fn an_approach_that_never_arrives_rules_the_node_out() {
        let world = World::new();
        let mut script = Scripted::default();
        script.decisions.push_back(object(world.mug));
        let mut nav = navigator(script, 0);
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        let StepOutcome::Follow(route) = nav.step(&world.view(), &mut field).expect("step") else {
            panic!("expected a route");
        };
        let limit = nav.config.max_approach_actions;
        if let Some(s) = nav.subtask.as_mut() {
            s.mode = Mode::Approach(ApproachLeg {
                node: world.mug,
                route,
                viewpoint: 0,
                actions: limit,
                progress: Progress::START,
            });
        }
        nav.end_frame(AgentAction::TurnLeft);
        frame(&mut nav, 1.0, 1.0, 0.0);
        let _ = nav.step(&world.view(), &mut field).expect("step");
        assert!(nav.memory().ruled_out(world.mug.0));
        assert_eq!(nav.memory().records()[0].outcome, VisitOutcome::Unreachable);
    }

    #[test]
    fn a_blocked_row_of_forward_moves_ends_with_a_turn() {
        // Two forward moves that did not move the robot abandon the target; after a turn
        // the next target is a fresh attempt, not abandoned at once (which emptied the
        // frontier list in a few actions and ended subtasks with 0 m travelled).
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 0);
        let mut field = SemanticField::new(FieldConfig::default());
        for _ in 0..3 {
            frame(&mut nav, 1.0, 1.0, 0.0);
            let _ = nav.step(&world.view(), &mut field).expect("step");
            nav.end_frame(AgentAction::MoveForward);
        }
        assert_eq!(nav.blocked_forward, 2);
        frame(&mut nav, 1.0, 1.0, 0.0);
        nav.end_frame(AgentAction::TurnLeft);
        // The next goal: its first exploration leg must be followed, not dropped.
        nav.begin_subtask(
            GoalId(1),
            GoalSpec::Category {
                category: "sofa".into(),
            },
        )
        .expect("subtask");
        frame(&mut nav, 1.0, 1.0, 0.5);
        assert_eq!(nav.blocked_forward, 0);
        let out = nav.step(&world.view(), &mut field).expect("step");
        assert!(matches!(out, StepOutcome::Follow(_)), "{out:?}");
        assert!(matches!(nav.mode(), Some(Mode::Explore(_))));
    }

    #[test]
    fn a_robot_wedged_in_the_margin_snaps_farther_or_gives_up_instead_of_spinning() {
        // The robot at (4.6, 1): 0.6 m into unknown space, beyond the 0.4 m snap radius.
        let world = World::new();
        let mut field = SemanticField::new(FieldConfig::default());
        let mut nav = navigator(Scripted::default(), 0);
        nav.config.max_snap_radius_m = 0.8;
        frame(&mut nav, 4.6, 1.0, 0.0);
        assert!(matches!(
            nav.step(&world.view(), &mut field).expect("step"),
            StepOutcome::Follow(_)
        ));
        // Without the wider snap it can only turn; with an idle limit it stops.
        let mut nav = navigator(Scripted::default(), 0);
        nav.config.max_snap_radius_m = 0.4;
        nav.config.max_idle_turns = Some(3);
        let mut actions = Vec::new();
        for _ in 0..6 {
            frame(&mut nav, 4.6, 1.0, 0.0);
            let StepOutcome::Act(action) = nav.step(&world.view(), &mut field).expect("step")
            else {
                panic!("no route can start here");
            };
            nav.end_frame(action);
            actions.push(action);
        }
        assert_eq!(&actions[..3], &[AgentAction::TurnLeft; 3]);
        assert_eq!(actions[3], AgentAction::Stop);
        assert_eq!(
            nav.log().end_reason.as_deref(),
            Some("no reachable destination")
        );
    }

    #[test]
    fn a_route_answer_outside_a_route_is_an_error() {
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 3);
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        let err = nav
            .resume(&world.view(), &mut field, Ok(AgentAction::MoveForward))
            .expect_err("spinning follows no route");
        assert!(matches!(err, AgentError::UnexpectedRouteAnswer));
        assert_eq!(nav.mode(), Some(Mode::Spin { turns_left: 3 }));
    }

    #[test]
    fn too_many_mode_changes_in_a_frame_turn() {
        let world = World::new();
        let mut nav = navigator(Scripted::default(), 0);
        nav.config.mode_changes_per_frame = 0;
        let mut field = SemanticField::new(FieldConfig::default());
        frame(&mut nav, 1.0, 1.0, 0.0);
        assert_eq!(
            nav.step(&world.view(), &mut field).expect("step"),
            StepOutcome::Act(AgentAction::TurnLeft)
        );
        assert_eq!(nav.mode(), Some(Mode::Decide));
    }

    const PI: f64 = std::f64::consts::PI;
}
