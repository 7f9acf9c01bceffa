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
use cgfm_core::field::{GoalQuery, SemanticField, field_sources, relevance};
use cgfm_core::frontier::extract_frontiers;
use cgfm_core::geodesic::{DistanceField, geodesic_from};
use cgfm_core::graph::{
    GoalId, NodeId, SceneGraph, SceneNode, SpatialRelation, VerificationOutcome, ViewFeedback,
};
use cgfm_core::grid::{CellIndex, CellRect, OccupancyGrid, TraversableMask, UnknownCells};
use cgfm_core::mapping::{DepthFrame, MapUpdateError, integrate_depth};
use cgfm_core::scoring::ExploreTarget;
use cgfm_embed::{EmbedError, TextEmbedder, cosine_similarity};
use nalgebra::Isometry3;

pub use crate::config::AgentConfig;
use crate::goal::{
    GoalFeature, GoalSpec, Modality, centre_context_feature, detection_text, goal_feature,
};
use crate::memory::{DecisionMemory, DecisionRecord, DestinationKind, VisitOutcome};
use cgfm_core::planner::wrap_angle;

use crate::nav::{AgentAction, Route, RouteEnd, steer};
use crate::policy::Policy;
use crate::reasoner::{
    Candidate, Decision, DecisionContext, Reasoner, VerificationEvidence, ViewEvidence,
};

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
}

/// Where the agent is headed and what it does there.
#[derive(Clone, Debug)]
enum Mode {
    /// Turn in place to look around (episode start).
    Spin {
        turns_left: u32,
    },
    Decide,
    Explore {
        route: Route,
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
        route: Route,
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
    field_stale: bool,
    decisions: u32,
    end_reason: Option<String>,
}

/// Counters of one subtask, for reports.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SubtaskLog {
    pub decisions: u32,
    pub verifications: u32,
    pub rejections: u32,
    pub end_reason: Option<String>,
}

/// The CGFM-Nav agent.
pub struct Agent {
    config: AgentConfig,
    policy: Policy,
    embedder: Arc<TextEmbedder>,
    reasoner: Box<dyn Reasoner + Send>,
    grid: Option<OccupancyGrid>,
    mask: Option<TraversableMask>,
    graph: SceneGraph,
    field: SemanticField,
    memory: DecisionMemory,
    subtask: Option<Subtask>,
    cycle: u32,
    /// Occupancy changes not yet pushed into the field.
    pending_change: CellRect,
    /// This frame's detections with the node each went to.
    frame_assignments: Vec<(NodeId, Detection)>,
    last_pose: Option<(f64, f64, f64)>,
    last_action: Option<AgentAction>,
    blocked_forward: u32,
    episode_started: bool,
    log: SubtaskLog,
}

impl Agent {
    pub fn new(
        config: AgentConfig,
        policy: Policy,
        embedder: Arc<TextEmbedder>,
        reasoner: Box<dyn Reasoner + Send>,
    ) -> Self {
        let field = SemanticField::new(config.field.clone());
        Self {
            config,
            policy,
            embedder,
            reasoner,
            grid: None,
            mask: None,
            graph: SceneGraph::new(),
            field,
            memory: DecisionMemory::new(),
            subtask: None,
            cycle: 0,
            pending_change: CellRect::EMPTY,
            frame_assignments: Vec::new(),
            last_pose: None,
            last_action: None,
            blocked_forward: 0,
            episode_started: false,
            log: SubtaskLog::default(),
        }
    }

    pub fn policy(&self) -> Policy {
        self.policy
    }
    pub fn graph(&self) -> &SceneGraph {
        &self.graph
    }
    pub fn grid(&self) -> Option<&OccupancyGrid> {
        self.grid.as_ref()
    }
    pub fn field(&self) -> &SemanticField {
        &self.field
    }
    pub fn memory(&self) -> &DecisionMemory {
        &self.memory
    }
    pub fn log(&self) -> &SubtaskLog {
        &self.log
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

    /// Restores the long-lived memory (scene graph with its verification history, and the
    /// occupancy grid) from a checkpoint after a stage restart; the subtask state starts
    /// afresh with the next `begin_subtask`.
    pub fn restore_memory(&mut self, graph: SceneGraph, grid: Option<OccupancyGrid>) {
        self.mask = grid
            .as_ref()
            .map(|g| g.traversable(self.config.robot_radius_m, UnknownCells::Blocked));
        if let Some(g) = &grid {
            self.pending_change = g.bounds();
        }
        self.grid = grid;
        self.graph = graph;
    }

    /// Starts a new goal (§II-A): graph and grid are kept, the decision memory is reset
    /// and the field is rebuilt for the new goal at the next decision.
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
            field_stale: true,
            decisions: 0,
            end_reason: None,
        });
        Ok(())
    }

    /// One frame in, one action out.
    pub fn handle(&mut self, obs: &AgentObservation<'_>) -> Result<AgentAction, AgentError> {
        if self.subtask.is_none() {
            return Err(AgentError::NoSubtask);
        }
        self.update_blocked(obs);
        self.update_map(obs)?;
        self.update_graph(obs)?;
        let action = self.step(obs)?;
        self.last_action = Some(action);
        self.last_pose = Some((obs.x_m, obs.y_m, obs.yaw_rad));
        if action == AgentAction::Stop {
            self.log.end_reason = self.subtask.as_ref().and_then(|s| s.end_reason.clone());
        }
        Ok(action)
    }

    fn update_blocked(&mut self, obs: &AgentObservation<'_>) {
        if let (Some(AgentAction::MoveForward), Some((x, y, _))) =
            (self.last_action, self.last_pose)
        {
            if (obs.x_m - x).hypot(obs.y_m - y) < 0.05 {
                self.blocked_forward += 1;
            } else {
                self.blocked_forward = 0;
            }
        }
    }

    fn update_map(&mut self, obs: &AgentObservation<'_>) -> Result<(), AgentError> {
        let grid = match self.grid.as_mut() {
            Some(grid) => grid,
            None => {
                let side = self.config.initial_grid_m;
                let cells = (side / self.config.resolution_m).ceil() as u32;
                let grid = OccupancyGrid::new(
                    obs.x_m - side / 2.0,
                    obs.y_m - side / 2.0,
                    self.config.resolution_m,
                    cells,
                    cells,
                )?;
                self.grid.insert(grid)
            }
        };
        let report = integrate_depth(
            grid,
            &self.config.depth,
            DepthFrame {
                intrinsics: obs.intrinsics,
                t_world_camera: obs.t_world_camera,
                depth_m: obs.depth_m,
            },
        )?;
        let grew = report.growth.grew;
        match self.mask.as_mut() {
            Some(mask) if !grew => {
                mask.update_region(grid, report.changed);
            }
            _ => {
                self.mask =
                    Some(grid.traversable(self.config.robot_radius_m, UnknownCells::Blocked));
            }
        }
        if grew {
            // Cell indices shifted: routes are replanned from their world targets.
            self.pending_change = grid.bounds();
            if let Some(s) = self.subtask.as_mut() {
                s.field_stale = true;
                replan_after_growth(&mut s.mode, grid, self.mask.as_ref());
            }
        } else {
            self.pending_change = self.pending_change.union(report.changed);
        }
        Ok(())
    }

    fn update_graph(&mut self, obs: &AgentObservation<'_>) -> Result<(), AgentError> {
        let mut detections: Vec<Detection> = obs
            .detections
            .iter()
            .filter(|d| {
                d.centroid_world.coords.iter().all(|v| v.is_finite())
                    && d.extent_world_m.iter().all(|v| v.is_finite() && *v >= 0.0)
            })
            .cloned()
            .collect();
        let texts: Vec<String> = detections
            .iter()
            .map(|d| detection_text(&d.category, &d.attributes))
            .collect();
        let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let features = self.embedder.embed_batch(&refs)?;
        for (d, f) in detections.iter_mut().zip(features) {
            d.feature = f;
        }
        let report = self
            .graph
            .integrate(&self.config.graph, obs.frame_seq, &detections);
        self.frame_assignments = report.assigned.into_iter().zip(detections).collect();
        Ok(())
    }

    fn step(&mut self, obs: &AgentObservation<'_>) -> Result<AgentAction, AgentError> {
        // A few mode changes per frame at most (e.g. arrive → verify → decide).
        for _ in 0..4 {
            let Some(subtask) = self.subtask.as_mut() else {
                return Err(AgentError::NoSubtask);
            };
            let mode = std::mem::replace(&mut subtask.mode, Mode::Decide);
            let next = match mode {
                Mode::Finished => {
                    subtask.mode = Mode::Finished;
                    return Ok(AgentAction::Stop);
                }
                Mode::Spin { turns_left } => {
                    if turns_left == 0 {
                        Mode::Decide
                    } else {
                        subtask.mode = Mode::Spin {
                            turns_left: turns_left - 1,
                        };
                        return Ok(AgentAction::TurnLeft);
                    }
                }
                Mode::Decide => {
                    self.decide(obs, None)?;
                    let Some(s) = self.subtask.as_ref() else {
                        return Err(AgentError::NoSubtask);
                    };
                    if matches!(s.mode, Mode::Decide) {
                        // Could not choose anything this frame: look around.
                        return Ok(AgentAction::TurnLeft);
                    }
                    continue;
                }
                Mode::LookAt {
                    target_m,
                    turns_left,
                } => {
                    let target_yaw = (target_m.1 - obs.y_m).atan2(target_m.0 - obs.x_m);
                    let action = steer(
                        obs.yaw_rad,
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
                        return Ok(action);
                    }
                }
                Mode::Explore {
                    mut route,
                    kind,
                    actions,
                    look_at_m,
                } => {
                    let grid = self.grid.as_ref().ok_or(AgentError::NoSubtask)?;
                    let mask = self.mask.as_ref().ok_or(AgentError::NoSubtask)?;
                    let (dx, dy) = (
                        route.destination_m.0 - obs.x_m,
                        route.destination_m.1 - obs.y_m,
                    );
                    let arrived = dx.hypot(dy) <= self.config.waypoint_reached_m;
                    let blocked = self.blocked_forward >= 2;
                    if !arrived && !blocked && actions >= self.config.redecide_every {
                        // Periodic re-check for a goal object only: keeping the frontier
                        // otherwise avoids flip-flopping between targets whose scores
                        // change as the map grows.
                        let keep = Mode::Explore {
                            route,
                            kind,
                            actions: 0,
                            look_at_m,
                        };
                        self.decide(obs, Some(keep))?;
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
                        match route.next_action(grid, mask, obs.x_m, obs.y_m, obs.yaw_rad) {
                            Ok(action) => {
                                subtask.mode = Mode::Explore {
                                    route,
                                    kind,
                                    actions: actions + 1,
                                    look_at_m,
                                };
                                return Ok(action);
                            }
                            Err(end) => {
                                subtask.visited_targets.push(route.destination_m);
                                match (end, look_at_m) {
                                    (RouteEnd::Arrived, Some(target_m)) => Mode::LookAt {
                                        target_m,
                                        turns_left: self.config.max_face_turns,
                                    },
                                    _ => Mode::Decide,
                                }
                            }
                        }
                    }
                }
                Mode::Approach {
                    node,
                    mut route,
                    viewpoint,
                    actions,
                } => {
                    let grid = self.grid.as_ref().ok_or(AgentError::NoSubtask)?;
                    let mask = self.mask.as_ref().ok_or(AgentError::NoSubtask)?;
                    let (dx, dy) = (
                        route.destination_m.0 - obs.x_m,
                        route.destination_m.1 - obs.y_m,
                    );
                    if dx.hypot(dy) <= self.config.waypoint_reached_m {
                        Mode::Verify {
                            node,
                            viewpoint,
                            turns: 0,
                        }
                    } else if self.blocked_forward >= 3 {
                        self.memory.set_outcome(node.0, VisitOutcome::Unreachable);
                        Mode::Decide
                    } else {
                        match route.next_action(grid, mask, obs.x_m, obs.y_m, obs.yaw_rad) {
                            Ok(action) => {
                                subtask.mode = Mode::Approach {
                                    node,
                                    route,
                                    viewpoint,
                                    actions: actions + 1,
                                };
                                return Ok(action);
                            }
                            Err(RouteEnd::Arrived) => Mode::Verify {
                                node,
                                viewpoint,
                                turns: 0,
                            },
                            Err(RouteEnd::Unreachable(_)) => {
                                self.memory.set_outcome(node.0, VisitOutcome::Unreachable);
                                Mode::Decide
                            }
                        }
                    }
                }
                Mode::Verify {
                    node,
                    viewpoint,
                    turns,
                } => {
                    let Some(target) = self.graph.node(node) else {
                        self.subtask_mut()?.mode = Mode::Decide;
                        continue;
                    };
                    let target_yaw =
                        (target.position_m.y - obs.y_m).atan2(target.position_m.x - obs.x_m);
                    let error = wrap_angle(target_yaw - obs.yaw_rad);
                    if error.abs() > self.config.face_tolerance_rad
                        && turns < self.config.max_face_turns
                    {
                        self.subtask_mut()?.mode = Mode::Verify {
                            node,
                            viewpoint,
                            turns: turns + 1,
                        };
                        return Ok(if error > 0.0 {
                            AgentAction::TurnLeft
                        } else {
                            AgentAction::TurnRight
                        });
                    }
                    match self.verify(obs, node, viewpoint)? {
                        Some(action) => return Ok(action),
                        None => continue,
                    }
                }
            };
            self.subtask_mut()?.mode = next;
        }
        // Too many mode changes in one frame: turn to get a new view.
        Ok(AgentAction::TurnLeft)
    }

    fn subtask_mut(&mut self) -> Result<&mut Subtask, AgentError> {
        self.subtask.as_mut().ok_or(AgentError::NoSubtask)
    }

    /// §II-C4: verify the candidate from this viewpoint; Yes ends the subtask.
    fn verify(
        &mut self,
        obs: &AgentObservation<'_>,
        node: NodeId,
        viewpoint: u32,
    ) -> Result<Option<AgentAction>, AgentError> {
        let (goal_id, modality, query) = {
            let s = self.subtask.as_ref().ok_or(AgentError::NoSubtask)?;
            let Some(f) = s.feature.as_ref() else {
                self.subtask_mut()?.mode = Mode::Decide;
                return Ok(None);
            };
            (s.goal_id, s.goal.modality(), f.feature.clone())
        };
        let mut best: Option<f32> = None;
        let seen: Vec<Detection> = self
            .frame_assignments
            .iter()
            .filter(|(id, _)| *id == node)
            .map(|(_, d)| d.clone())
            .collect();
        for d in &seen {
            let s = self.detection_similarity(node, d, modality, &query)?;
            best = Some(best.map_or(s, |b: f32| b.max(s)));
        }
        let evidence = VerificationEvidence {
            node_id: node,
            modality,
            best_similarity: best,
            viewpoints_tried: viewpoint + 1,
            max_viewpoints: self.config.max_viewpoints,
            view: ViewEvidence {
                width_px: obs.intrinsics.width,
                height_px: obs.intrinsics.height,
                detections: self.frame_assignments.clone(),
            },
        };
        let verdict = self.reasoner.verify(&evidence);
        self.log.verifications += 1;
        let feedback = ViewFeedback {
            pose_m_rad: [obs.x_m, obs.y_m, obs.yaw_rad],
            outcome: verdict.outcome,
            note: verdict.note.clone(),
        };
        // The node exists (checked by the caller); a failure here would only mean it was
        // removed meanwhile, which the graph never does for verified nodes.
        let _ = self
            .graph
            .record_verification(&self.config.graph, node, goal_id, feedback);
        let s = self.subtask.as_mut().ok_or(AgentError::NoSubtask)?;
        s.used_viewpoints.push((node, (obs.x_m, obs.y_m)));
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
                match self.plan_approach(obs, node)? {
                    Some(route) => {
                        let s = self.subtask_mut()?;
                        s.mode = Mode::Approach {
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
                let s = self.subtask_mut()?;
                s.field_stale = true;
                s.mode = Mode::Decide;
                Ok(None)
            }
        }
    }

    /// Similarity of a node to the goal as the modality needs it: category goals compare
    /// the category word; language and image goals the node in its graph context.
    fn node_similarity(
        &self,
        node: &SceneNode,
        modality: Modality,
        query: &[f32],
    ) -> Result<f32, EmbedError> {
        self.similarity_of(node.id, &node.category, &node.attributes, modality, query)
    }

    fn detection_similarity(
        &self,
        node: NodeId,
        d: &Detection,
        modality: Modality,
        query: &[f32],
    ) -> Result<f32, EmbedError> {
        self.similarity_of(node, &d.category, &d.attributes, modality, query)
    }

    fn similarity_of(
        &self,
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
                .embed(&self.context_description(node, category, attributes))?,
            Modality::Image => {
                let centre = detection_text(category, attributes);
                let context = self.context_categories(node, category);
                centre_context_feature(&self.embedder, &centre, &context)?
            }
        };
        Ok(cosine_similarity(&feature, query))
    }

    /// "the red ceramic mug on the counter next to the sink", from the node's edges.
    fn context_description(&self, node: NodeId, category: &str, attributes: &[String]) -> String {
        let mut text = format!("the {}", detection_text(category, attributes));
        let mut on: Option<(f64, String)> = None;
        let mut next_to: Option<(f64, String)> = None;
        for edge in self.graph.edges() {
            let (other, role_source) = if edge.source == node {
                (edge.target, true)
            } else if edge.target == node {
                (edge.source, false)
            } else {
                continue;
            };
            let Some(other_node) = self.graph.node(other) else {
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
    fn context_categories(&self, node: NodeId, category: &str) -> Vec<String> {
        let mut near: Vec<(f64, String)> = self
            .graph
            .edges()
            .filter_map(|e| {
                let other = if e.source == node {
                    e.target
                } else if e.target == node {
                    e.source
                } else {
                    return None;
                };
                let n = self.graph.node(other)?;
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

    fn robot_distance(
        &self,
        grid: &OccupancyGrid,
        mask: &TraversableMask,
        obs: &AgentObservation<'_>,
    ) -> Option<DistanceField> {
        // Snap the robot onto the mask first (inflation can cover its own cell).
        geodesic_from_any(grid, mask, obs.x_m, obs.y_m, self.config.snap_radius_m)
    }

    /// An approach cell for `node`: reachable, within the standoff of its footprint, away
    /// from viewpoints already used for it, nearest to the robot.
    fn plan_approach(
        &self,
        obs: &AgentObservation<'_>,
        node: NodeId,
    ) -> Result<Option<Route>, AgentError> {
        let (Some(grid), Some(mask)) = (self.grid.as_ref(), self.mask.as_ref()) else {
            return Ok(None);
        };
        let Some(target) = self.graph.node(node) else {
            return Ok(None);
        };
        let Some(distance) = self.robot_distance(grid, mask, obs) else {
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
        .and_then(|cell| Route::plan(grid, mask, cell, &self.config.follower)))
    }

    fn sync_field(&mut self) {
        let (Some(grid), Some(query)) = (self.grid.as_ref(), self.goal_query()) else {
            return;
        };
        let sources = field_sources(&self.graph, &query);
        let stale = self.subtask.as_ref().is_some_and(|s| s.field_stale);
        if stale {
            self.field.rebuild(grid, &sources);
        } else {
            self.field.sync(grid, &sources);
            self.field.refresh_region(grid, self.pending_change);
        }
        self.pending_change = CellRect::EMPTY;
        if let Some(s) = self.subtask.as_mut() {
            s.field_stale = false;
        }
    }

    /// One decision cycle (§II-C2, §II-C3). With `keep`, an Explore decision keeps that
    /// mode (the current exploration target) instead of choosing a new one.
    fn decide(&mut self, obs: &AgentObservation<'_>, keep: Option<Mode>) -> Result<(), AgentError> {
        self.cycle += 1;
        self.log.decisions += 1;
        let Some(query) = self.goal_query() else {
            // An image goal in which nothing was recognised: explore only.
            return match keep {
                Some(mode) => {
                    self.subtask_mut()?.mode = mode;
                    Ok(())
                }
                None => self.explore(obs, None),
            };
        };
        let (Some(grid), Some(mask)) = (self.grid.as_ref(), self.mask.as_ref()) else {
            return Ok(());
        };
        let Some(distance) = self.robot_distance(grid, mask, obs) else {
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
        for node in self.graph.nodes() {
            let rel = relevance(node, &query);
            let similarity = self.node_similarity(node, modality, &query.feature)?;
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
                rejected: node.is_rejected_for(query.goal),
                distance_m: approach.and_then(|c| distance.distance_m(c)),
            });
        }
        let decision = self.reasoner.decide(&DecisionContext {
            cycle: self.cycle,
            modality,
            goal_text: &goal_text,
            candidates: &candidates,
            memory: &self.memory,
            graph: Some(&self.graph),
            goal: self.subtask.as_ref().map(|s| &s.goal),
        });
        if let Some(s) = self.subtask.as_mut() {
            s.decisions += 1;
        }
        match decision {
            Decision::Object { node_id, excerpt } => {
                let category = self.graph.node(node_id).map(|n| n.category.clone());
                match self.plan_approach(obs, node_id)? {
                    Some(route) => {
                        self.memory.push(DecisionRecord {
                            cycle: self.cycle,
                            kind: DestinationKind::Object,
                            node_id: Some(node_id.0),
                            category,
                            excerpt,
                            outcome: VisitOutcome::Pending,
                        });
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
                        self.explore(obs, Some(distance))
                    }
                }
            }
            Decision::Explore { .. } => match keep {
                Some(mode) => {
                    self.subtask_mut()?.mode = mode;
                    Ok(())
                }
                None => self.explore(obs, Some(distance)),
            },
        }
    }

    fn explore(
        &mut self,
        obs: &AgentObservation<'_>,
        distance: Option<DistanceField>,
    ) -> Result<(), AgentError> {
        if self.policy.uses_field() {
            self.sync_field();
        }
        let (Some(grid), Some(mask)) = (self.grid.as_ref(), self.mask.as_ref()) else {
            return Ok(());
        };
        let distance = match distance {
            Some(d) => d,
            None => match self.robot_distance(grid, mask, obs) {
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
        let target = self.policy.explore_target(
            grid,
            &self.field,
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
        let Some(route) = Route::plan(grid, mask, cell, &self.config.follower) else {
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

fn replan_after_growth(mode: &mut Mode, grid: &OccupancyGrid, mask: Option<&TraversableMask>) {
    let Some(mask) = mask else {
        *mode = Mode::Decide;
        return;
    };
    let _ = (grid, mask);
    if let Mode::Explore { route, .. } | Mode::Approach { route, .. } = mode {
        *route = route.replanned();
    }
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
