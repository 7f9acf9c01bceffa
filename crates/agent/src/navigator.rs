//! [`Navigator`]: the reasoning stage's logic (DESIGN §2 `reasoning`, paper §II-C),
//! transport-free.
//!
//! It holds the subtask, the decision memory and the reasoner, and turns each frame's
//! world (graph, grid, this frame's detections, the field) into a command: an action to
//! take (turn, stop) or a route to follow. A route is followed by the planner, which
//! answers with an action (the frame is done) or why the route ended; the navigator then
//! [`Navigator::resume`]s and may choose again within the same frame. Verdicts go to
//! mapping at the end of the frame; until mapping has recorded them, the navigator itself
//! counts a node it just rejected as rejected.

use std::sync::Arc;

use cgfm_core::detection::Detection;
use cgfm_core::field::{FieldConfig, GoalQuery, SemanticField, relevance};
use cgfm_core::frontier::extract_frontiers;
use cgfm_core::geodesic::{DistanceField, geodesic_from};
use cgfm_core::graph::{
    GoalId, NodeId, SceneGraph, SceneNode, SpatialRelation, VerificationOutcome, ViewFeedback,
};
use cgfm_core::grid::{CellIndex, OccupancyGrid, TraversableMask};
use cgfm_core::planner::wrap_angle;
use cgfm_core::scoring::ExploreTarget;
use cgfm_embed::{EmbedError, TextEmbedder, cosine_similarity};

use crate::agent::{AgentError, SubtaskLog};
use crate::config::AgentConfig;
use crate::goal::{
    GoalFeature, GoalSpec, Modality, centre_context_feature, detection_text, goal_feature,
};
use crate::mapping::VerdictRecord;
use crate::memory::{DecisionMemory, DecisionRecord, DestinationKind, VisitOutcome};
use crate::nav::{AgentAction, RouteEnd, steer};
use crate::planner::{Pose2, RouteRequest};
use crate::policy::Policy;
use crate::reasoner::{
    Candidate, Decision, DecisionContext, Reasoner, VerificationEvidence, ViewEvidence,
};

/// Mode changes allowed in one frame (e.g. arrive → verify → decide → explore).
const MODE_CHANGES_PER_FRAME: u32 = 4;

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
    fn field(&mut self) -> &SemanticField;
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

/// Where the navigator is headed and what it does there.
#[derive(Clone, Debug)]
enum Mode {
    /// Turn in place to look around (episode start).
    Spin {
        turns_left: u32,
    },
    Decide,
    Explore {
        route: RouteRequest,
        kind: DestinationKind,
        actions: u32,
        /// Look toward this point on arrival (the frontier's centroid).
        look_at_m: Option<(f64, f64)>,
    },
    /// Turn toward a point, then decide.
    LookAt {
        target_m: (f64, f64),
        turns_left: u32,
    },
    Approach {
        node: NodeId,
        route: RouteRequest,
        viewpoint: u32,
        actions: u32,
    },
    Verify {
        node: NodeId,
        viewpoint: u32,
        turns: u32,
    },
    /// Stop was returned (verified, or nothing left).
    Finished,
}

/// The current subtask.
struct Subtask {
    goal_id: GoalId,
    goal: GoalSpec,
    feature: Option<GoalFeature>,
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
}

/// The reasoning side of the CGFM-Nav loop.
pub struct Navigator {
    config: AgentConfig,
    policy: Policy,
    embedder: Arc<TextEmbedder>,
    reasoner: Box<dyn Reasoner + Send>,
    memory: DecisionMemory,
    subtask: Option<Subtask>,
    cycle: u32,
    log: SubtaskLog,
    last_pose: Option<Pose2>,
    last_action: Option<AgentAction>,
    blocked_forward: u32,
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
        embedder: Arc<TextEmbedder>,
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

    /// The current goal as the field sees it.
    pub fn goal_query(&self) -> Option<GoalQuery> {
        let s = self.subtask.as_ref()?;
        let f = s.feature.as_ref()?;
        Some(GoalQuery {
            goal: s.goal_id,
            feature: f.feature.clone(),
            baseline: f.baseline,
        })
    }

    /// The episode is already under way (a restarted stage rejoining it): no initial spin.
    pub fn mark_episode_started(&mut self) {
        self.episode_started = true;
    }

    /// Starts a new goal (§II-A): the decision memory is reset; graph and grid live in
    /// mapping and carry over.
    pub fn begin_subtask(&mut self, goal_id: GoalId, goal: GoalSpec) -> Result<(), AgentError> {
        let feature = goal_feature(&self.embedder, &goal)?;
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
        self.subtask = Some(Subtask {
            goal_id,
            goal,
            feature,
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
        if let (Some(AgentAction::MoveForward), Some(last)) = (self.last_action, self.last_pose) {
            if (pose.x_m - last.x_m).hypot(pose.y_m - last.y_m) < 0.05 {
                self.blocked_forward += 1;
            } else {
                self.blocked_forward = 0;
            }
        }
        self.frame = FrameState {
            pose: Some(pose),
            mode_changes_left: MODE_CHANGES_PER_FRAME,
            verdicts: Vec::new(),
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
        if action == AgentAction::Stop {
            self.log.end_reason = self.subtask.as_ref().and_then(|s| s.end_reason.clone());
        }
        std::mem::take(&mut self.frame.verdicts)
    }

    fn pose(&self) -> Result<Pose2, AgentError> {
        self.frame.pose.ok_or(AgentError::NoFrame)
    }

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
                    return Ok(StepOutcome::Act(AgentAction::TurnLeft));
                }
                self.frame.mode_changes_left -= 1;
            }
            let Some(subtask) = self.subtask.as_mut() else {
                return Err(AgentError::NoSubtask);
            };
            let mode = std::mem::replace(&mut subtask.mode, Mode::Decide);
            if followed.is_some() && !matches!(mode, Mode::Explore { .. } | Mode::Approach { .. }) {
                subtask.mode = mode;
                return Err(AgentError::UnexpectedRouteAnswer);
            }
            let next = match mode {
                Mode::Finished => {
                    subtask.mode = Mode::Finished;
                    return Ok(StepOutcome::Act(AgentAction::Stop));
                }
                Mode::Spin { turns_left } => {
                    if turns_left == 0 {
                        Mode::Decide
                    } else {
                        subtask.mode = Mode::Spin {
                            turns_left: turns_left - 1,
                        };
                        return Ok(StepOutcome::Act(AgentAction::TurnLeft));
                    }
                }
                Mode::Decide => {
                    self.decide(world, field, None)?;
                    let Some(s) = self.subtask.as_ref() else {
                        return Err(AgentError::NoSubtask);
                    };
                    if matches!(s.mode, Mode::Decide) {
                        // Could not choose anything this frame: look around.
                        return Ok(StepOutcome::Act(AgentAction::TurnLeft));
                    }
                    continue;
                }
                Mode::LookAt {
                    target_m,
                    turns_left,
                } => {
                    let target_yaw = (target_m.1 - pose.y_m).atan2(target_m.0 - pose.x_m);
                    let action = steer(
                        pose.yaw_rad,
                        target_yaw,
                        self.config.face_tolerance_rad.max(0.3),
                    );
                    if turns_left == 0 || action == AgentAction::MoveForward {
                        Mode::Decide
                    } else {
                        subtask.mode = Mode::LookAt {
                            target_m,
                            turns_left: turns_left - 1,
                        };
                        return Ok(StepOutcome::Act(action));
                    }
                }
                Mode::Explore {
                    route,
                    kind,
                    actions,
                    look_at_m,
                } => match followed.take() {
                    Some(Ok(action)) => {
                        subtask.mode = Mode::Explore {
                            route,
                            kind,
                            actions: actions + 1,
                            look_at_m,
                        };
                        return Ok(StepOutcome::Act(action));
                    }
                    Some(Err(end)) => {
                        subtask.visited_targets.push(route.destination_m);
                        match (end, look_at_m) {
                            (RouteEnd::Arrived, Some(target_m)) => Mode::LookAt {
                                target_m,
                                turns_left: self.config.max_face_turns,
                            },
                            _ => Mode::Decide,
                        }
                    }
                    None => {
                        if world.grid.is_none() || world.mask.is_none() {
                            return Err(AgentError::NoMap);
                        }
                        let (dx, dy) = (
                            route.destination_m.0 - pose.x_m,
                            route.destination_m.1 - pose.y_m,
                        );
                        let arrived = dx.hypot(dy) <= self.config.waypoint_reached_m;
                        let blocked = self.blocked_forward >= 2;
                        if !arrived && !blocked && actions >= self.config.redecide_every {
                            // Periodic re-check for a goal object only: keeping the
                            // frontier otherwise avoids flip-flopping between targets
                            // whose scores change as the map grows.
                            let keep = Mode::Explore {
                                route,
                                kind,
                                actions: 0,
                                look_at_m,
                            };
                            self.decide(world, field, Some(keep))?;
                            continue;
                        }
                        if arrived || blocked {
                            subtask.visited_targets.push(route.destination_m);
                            if arrived && let Some(target_m) = look_at_m {
                                Mode::LookAt {
                                    target_m,
                                    turns_left: self.config.max_face_turns,
                                }
                            } else {
                                Mode::Decide
                            }
                        } else {
                            subtask.mode = Mode::Explore {
                                route,
                                kind,
                                actions,
                                look_at_m,
                            };
                            return Ok(StepOutcome::Follow(route));
                        }
                    }
                },
                Mode::Approach {
                    node,
                    route,
                    viewpoint,
                    actions,
                } => match followed.take() {
                    Some(Ok(action)) => {
                        subtask.mode = Mode::Approach {
                            node,
                            route,
                            viewpoint,
                            actions: actions + 1,
                        };
                        return Ok(StepOutcome::Act(action));
                    }
                    Some(Err(RouteEnd::Arrived)) => Mode::Verify {
                        node,
                        viewpoint,
                        turns: 0,
                    },
                    Some(Err(RouteEnd::Unreachable(_))) => {
                        self.memory.set_outcome(node.0, VisitOutcome::Unreachable);
                        Mode::Decide
                    }
                    None => {
                        if world.grid.is_none() || world.mask.is_none() {
                            return Err(AgentError::NoMap);
                        }
                        let (dx, dy) = (
                            route.destination_m.0 - pose.x_m,
                            route.destination_m.1 - pose.y_m,
                        );
                        if dx.hypot(dy) <= self.config.waypoint_reached_m {
                            Mode::Verify {
                                node,
                                viewpoint,
                                turns: 0,
                            }
                        } else if self.blocked_forward >= 3
                            || actions >= self.config.max_approach_actions
                        {
                            self.memory.set_outcome(node.0, VisitOutcome::Unreachable);
                            Mode::Decide
                        } else {
                            subtask.mode = Mode::Approach {
                                node,
                                route,
                                viewpoint,
                                actions,
                            };
                            return Ok(StepOutcome::Follow(route));
                        }
                    }
                },
                Mode::Verify {
                    node,
                    viewpoint,
                    turns,
                } => {
                    let Some(target) = world.graph.node(node) else {
                        self.subtask_mut()?.mode = Mode::Decide;
                        continue;
                    };
                    let target_yaw =
                        (target.position_m.y - pose.y_m).atan2(target.position_m.x - pose.x_m);
                    let error = wrap_angle(target_yaw - pose.yaw_rad);
                    if error.abs() > self.config.face_tolerance_rad
                        && turns < self.config.max_face_turns
                    {
                        self.subtask_mut()?.mode = Mode::Verify {
                            node,
                            viewpoint,
                            turns: turns + 1,
                        };
                        return Ok(StepOutcome::Act(if error > 0.0 {
                            AgentAction::TurnLeft
                        } else {
                            AgentAction::TurnRight
                        }));
                    }
                    match self.verify(world, node, viewpoint)? {
                        Some(action) => return Ok(StepOutcome::Act(action)),
                        None => continue,
                    }
                }
            };
            self.subtask_mut()?.mode = next;
        }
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
    ) -> Result<Option<AgentAction>, AgentError> {
        let pose = self.pose()?;
        let (goal_id, modality, query) = {
            let s = self.subtask.as_ref().ok_or(AgentError::NoSubtask)?;
            let Some(f) = s.feature.as_ref() else {
                self.subtask_mut()?.mode = Mode::Decide;
                return Ok(None);
            };
            (s.goal_id, s.goal.modality(), f.feature.clone())
        };
        let mut best: Option<f32> = None;
        for (id, d) in world.assignments {
            if *id != node {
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
        let verdict = self.reasoner.verify(&evidence);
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
        let s = self.subtask.as_mut().ok_or(AgentError::NoSubtask)?;
        s.used_viewpoints.push((node, (pose.x_m, pose.y_m)));
        match verdict.outcome {
            VerificationOutcome::Yes => {
                self.memory.set_outcome(node.0, VisitOutcome::Verified);
                s.mode = Mode::Finished;
                s.end_reason = Some(format!("verified node {}: {}", node.0, verdict.note));
                Ok(Some(AgentAction::Stop))
            }
            VerificationOutcome::NoUncertain => {
                self.memory.set_outcome(node.0, VisitOutcome::Deferred);
                // Another viewpoint on the same candidate, if one is reachable.
                match self.plan_approach(world, node)? {
                    Some(destination_m) => {
                        let route = self.new_route(destination_m);
                        self.subtask_mut()?.mode = Mode::Approach {
                            node,
                            route,
                            viewpoint: viewpoint + 1,
                            actions: 0,
                        };
                    }
                    None => self.subtask_mut()?.mode = Mode::Decide,
                }
                Ok(None)
            }
            VerificationOutcome::NoConfirmed => {
                self.memory.set_outcome(node.0, VisitOutcome::Rejected);
                self.log.rejections += 1;
                self.subtask_mut()?.mode = Mode::Decide;
                Ok(None)
            }
        }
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
        let feature = match modality {
            Modality::Category => self.embedder.embed(category)?,
            Modality::Language => self
                .embedder
                .embed(&context_description(graph, node, category, attributes))?,
            Modality::Image => {
                let centre = detection_text(category, attributes);
                let context = context_categories(graph, node, category);
                centre_context_feature(&self.embedder, &centre, &context)?
            }
        };
        Ok(cosine_similarity(&feature, query))
    }

    fn robot_distance(&self, world: &WorldView<'_>) -> Result<Option<DistanceField>, AgentError> {
        let pose = self.pose()?;
        let (Some(grid), Some(mask)) = (world.grid, world.mask) else {
            return Ok(None);
        };
        // Snap the robot onto the mask first (inflation can cover its own cell).
        Ok(geodesic_from_any(
            grid,
            mask,
            pose.x_m,
            pose.y_m,
            self.config.snap_radius_m,
        ))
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
        Ok(approach_cell(
            grid,
            &distance,
            target,
            self.config.object_standoff_m,
            &used,
            self.config.viewpoint_separation_m,
        )
        .and_then(|cell| passable_point(grid, mask, cell)))
    }

    /// One decision cycle (§II-C2, §II-C3). With `keep`, an Explore decision keeps that
    /// mode (the current exploration target) instead of choosing a new one.
    fn decide(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        keep: Option<Mode>,
    ) -> Result<(), AgentError> {
        self.cycle += 1;
        self.log.decisions += 1;
        let Some(query) = self.goal_query() else {
            // An image goal in which nothing was recognised: explore only.
            return match keep {
                Some(mode) => {
                    self.subtask_mut()?.mode = mode;
                    Ok(())
                }
                None => self.explore(world, field, None),
            };
        };
        let Some(grid) = world.grid else {
            return Ok(());
        };
        let Some(distance) = self.robot_distance(world)? else {
            return Ok(());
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
                match self.plan_approach(world, node_id)? {
                    Some(destination_m) => {
                        self.memory.push(DecisionRecord {
                            cycle: self.cycle,
                            kind: DestinationKind::Object,
                            node_id: Some(node_id.0),
                            category,
                            excerpt,
                            outcome: VisitOutcome::Pending,
                        });
                        let route = self.new_route(destination_m);
                        self.subtask_mut()?.mode = Mode::Approach {
                            node: node_id,
                            route,
                            viewpoint: 0,
                            actions: 0,
                        };
                        Ok(())
                    }
                    None => {
                        self.memory.push(DecisionRecord {
                            cycle: self.cycle,
                            kind: DestinationKind::Object,
                            node_id: Some(node_id.0),
                            category,
                            excerpt,
                            outcome: VisitOutcome::Unreachable,
                        });
                        self.explore(world, field, Some(distance))
                    }
                }
            }
            Decision::Explore { .. } => match keep {
                Some(mode) => {
                    self.subtask_mut()?.mode = mode;
                    Ok(())
                }
                None => self.explore(world, field, Some(distance)),
            },
        }
    }

    fn explore(
        &mut self,
        world: &WorldView<'_>,
        field: &mut dyn FieldAccess,
        distance: Option<DistanceField>,
    ) -> Result<(), AgentError> {
        let (Some(grid), Some(mask)) = (world.grid, world.mask) else {
            return Ok(());
        };
        let distance = match distance {
            Some(d) => d,
            None => match self.robot_distance(world)? {
                Some(d) => d,
                None => return Ok(()),
            },
        };
        let visited = self
            .subtask
            .as_ref()
            .map(|s| s.visited_targets.clone())
            .unwrap_or_default();
        let radius = self.config.visited_radius_m;
        let frontiers: Vec<_> = extract_frontiers(grid, mask, &distance, &self.config.frontier)
            .into_iter()
            .filter(|f| {
                f.travel_distance_m.is_finite()
                    && f.travel_distance_m > self.config.waypoint_reached_m
                    && !visited
                        .iter()
                        .any(|v| (v.0 - f.waypoint_m.0).hypot(v.1 - f.waypoint_m.1) < radius)
            })
            .collect();
        let semantic_field = if self.policy.uses_field() {
            field.field()
        } else {
            &self.no_field
        };
        let target = self.policy.explore_target(
            grid,
            semantic_field,
            mask,
            &distance,
            &frontiers,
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
                    return self.finish("nothing left to explore");
                }
                (
                    cell,
                    DestinationKind::SemanticPeak,
                    None,
                    format!("semantic peak {peak_value:.3}"),
                )
            }
            ExploreTarget::NothingLeft => return self.finish("nothing left to explore"),
        };
        let Some(destination_m) = passable_point(grid, mask, cell) else {
            if let Some(s) = self.subtask.as_mut() {
                s.visited_targets.push(grid.cell_center_m(cell));
            }
            return Ok(());
        };
        self.memory.push(DecisionRecord {
            cycle: self.cycle,
            kind,
            node_id: None,
            category: None,
            excerpt,
            outcome: VisitOutcome::Pending,
        });
        let route = self.new_route(destination_m);
        self.subtask_mut()?.mode = Mode::Explore {
            route,
            kind,
            actions: 0,
            look_at_m: look_at,
        };
        Ok(())
    }

    fn finish(&mut self, reason: &str) -> Result<(), AgentError> {
        let s = self.subtask_mut()?;
        s.mode = Mode::Finished;
        s.end_reason = Some(reason.to_owned());
        Ok(())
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
/// Geodesic distances from the robot, starting at the nearest passable cell.
fn geodesic_from_any(
    grid: &OccupancyGrid,
    mask: &TraversableMask,
    x_m: f64,
    y_m: f64,
    snap_radius_m: f64,
) -> Option<DistanceField> {
    let (col, row) = grid.world_to_cell_signed(x_m, y_m);
    let r = (snap_radius_m / grid.resolution_m()).ceil() as i64;
    let mut best: Option<(CellIndex, i64)> = None;
    for dr in -r..=r {
        for dc in -r..=r {
            let d2 = dr * dr + dc * dc;
            let (c, rr) = (col + dc, row + dr);
            if d2 > r * r
                || c < 0
                || rr < 0
                || c >= i64::from(grid.width())
                || rr >= i64::from(grid.height())
            {
                continue;
            }
            let cell = CellIndex::new(c as u32, rr as u32);
            if mask.is_passable(cell) && best.is_none_or(|(_, bd)| d2 < bd) {
                best = Some((cell, d2));
            }
        }
    }
    let (start, _) = best?;
    Some(geodesic_from(mask, start))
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
