//! [`ReasoningStage`]: decisions and verification (docs/design.md, `reasoning`, paper
//! §II-C).
//!
//! In: `graph/delta`, `map/occupancy`, `field/frontiers`, `task/goal`, `sensor/odometry`,
//! `nav/status`. Out: `nav/destination`, `reason/verdict`, `task/goal_query` (the field's
//! query for each goal that arrives, so the field stage needs no text model). Per frame
//! it runs the
//! [`Navigator`] on its graph replica, the frame's grid and the field stage's field, and
//! orders the planner: an action, or the next step on a route. When the planner answers
//! that the route ended, the navigator continues within the same frame (`attempt` + 1).
//! When the frame is done it sends the frame's verdicts (possibly none) to mapping.

use std::path::PathBuf;
use std::time::Duration;

use cgfm_agent::AgentConfig;
use cgfm_agent::mapping::traversable;
use cgfm_agent::nav::{AgentAction, RouteEnd};
use cgfm_agent::navigator::{FieldAccess, Navigator, StepOutcome, WorldView};
use cgfm_core::detection::Detection;
use cgfm_core::field::SemanticField;
use cgfm_core::graph::{GoalId, NodeId};
use cgfm_core::grid::{OccupancyGrid, TraversableMask};
use cgfm_core::scoring::ScoredFrontiers;
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::field::{FIELD, FieldFrame};
use cgfm_wire::graph::{DELTA, GraphDeltaBatch, SNAPSHOT_SERVICE};
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::nav::{DESTINATION, NavDestination, NavOrder, NavProgress, NavStatus, STATUS};
use cgfm_wire::reason::{VERDICT, Verdict};
use cgfm_wire::sensor::{ODOMETRY, Odometry};
use cgfm_wire::task::{GOAL, GOAL_QUERY, Goal, GoalQueryMessage};

use crate::StagesError;
use crate::frames::{
    FrameQueue, agent_action, agent_goal, decode_grid, decode_input, pose_of, wire_action,
};
use crate::latency::LatencyWindow;
use crate::replica::{GraphReplica, Received};

/// An order is sent again if the planner has not answered it this long.
const ORDER_RESEND_AFTER: Duration = Duration::from_millis(1000);

/// How the reasoning stage runs.
#[derive(Clone, Debug, Default)]
pub struct ReasoningStageConfig {
    /// Lock-step: every frame is decided, each with the field of exactly that frame.
    pub lockstep: bool,
    /// Write `subtask_<k>.png` (map, field, graph, trajectory) here when a subtask ends.
    pub pictures_dir: Option<PathBuf>,
    /// Continuous motion (free-running, a controller on `nav/path`): decide a new frame
    /// only once the robot has moved about one discrete action since the last one.
    pub motion_gate: Option<MotionGate>,
}

/// The navigator counts its decisions as GOAT's discrete actions (a 12-turn look-around,
/// turns without a destination, actions per approach). Under continuous motion frames come
/// at the camera rate whatever the robot does, so a frame is decided only once the pose
/// has changed by about one action — `min_translation_m` or `min_rotation_rad` — or
/// `max_wait` has passed (a blocked robot still gets decisions, the navigator's stall and
/// blocked rules see it stand still, and the route the controller follows is renewed
/// before it goes stale). docs/robot.md, robot-like simulator mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionGate {
    pub min_translation_m: f64,
    pub min_rotation_rad: f64,
    pub max_wait: Duration,
}

impl Default for MotionGate {
    /// Most of a 0.25 m step or a 30° turn (the controller ends a turn within 0.05 rad);
    /// a decision at least every 450 ms, within the controller's 500 ms route age.
    fn default() -> Self {
        Self {
            min_translation_m: 0.2,
            min_rotation_rad: 25f64.to_radians(),
            max_wait: Duration::from_millis(450),
        }
    }
}

impl MotionGate {
    fn moved_enough(&self, from: &Odometry, to: &Odometry) -> bool {
        let moved = (to.x_m - from.x_m).hypot(to.y_m - from.y_m);
        let turned = cgfm_core::planner::wrap_angle(to.yaw_rad - from.yaw_rad).abs();
        moved >= self.min_translation_m || turned >= self.min_rotation_rad
    }
}

/// What the subtask picture is drawn from.
#[derive(Default)]
struct PictureState {
    subtask_index: Option<u32>,
    trajectory: Vec<[f64; 2]>,
    grid: Option<OccupancyGrid>,
    field: Option<SemanticField>,
    pending: bool,
}

/// The semantic-frontier field of a frame as the field stage sent it: S, and C_t / U_t
/// when they were computed for exactly this frame.
struct ReceivedField {
    values: SemanticField,
    frontiers: Option<ScoredFrontiers>,
}

impl FieldAccess for ReceivedField {
    fn field(&mut self) -> &SemanticField {
        &self.values
    }

    fn frontiers(&mut self) -> Option<&ScoredFrontiers> {
        self.frontiers.as_ref()
    }
}

/// The frame being decided: everything the navigator saw when it started it.
struct Deciding {
    frame_seq: u64,
    stamp_ns: u64,
    subtask_index: u32,
    attempt: u32,
    grid: OccupancyGrid,
    mask: TraversableMask,
    field: ReceivedField,
    assignments: Vec<(NodeId, Detection)>,
    image_size_px: (u32, u32),
    /// The follow order waiting for the planner's answer.
    waiting: Option<(NavDestination, Duration)>,
}

struct FrameAssignments {
    stamp_ns: u64,
    subtask_index: u32,
    assignments: Vec<(NodeId, Detection)>,
    image_size_px: (u32, u32),
}

/// The reasoning stage.
pub struct ReasoningStage {
    navigator: Navigator,
    agent_config: AgentConfig,
    config: ReasoningStageConfig,
    replica: GraphReplica,
    goal: Option<Goal>,
    /// The episode and subtask the navigator works on (`None` before its first subtask
    /// in this process): a navigator holds one episode's memory and must not see the next.
    active: Option<(String, u32)>,
    /// Mapping started a new graph since the navigator's subtask began (a new episode,
    /// or the same one started over, e.g. after the simulator restarted).
    graph_reset: bool,
    /// Per frame: subtask, detections with their nodes, camera image size.
    assignments: FrameQueue<FrameAssignments>,
    grids: FrameQueue<OccupancyGrid>,
    fields: FrameQueue<FieldFrame>,
    odometry: FrameQueue<Odometry>,
    deciding: Option<Deciding>,
    /// The last frame decided and its last order and verdicts (sent again on restarts).
    done: Option<(u64, NavDestination, Verdict)>,
    now: Duration,
    /// When the last frame was done (verdicts are sent again while no new one comes).
    done_at: Duration,
    picture: PictureState,
    /// Frame → first order of the frame.
    latency: LatencyWindow,
    /// Frames superseded before they were decided (free-running).
    skipped_frames: u64,
    /// Frames decided with the field stage's frontiers for exactly that frame, and frames
    /// whose frontiers the navigator had to score itself (free-running lag, a policy
    /// without the field, a field stage not there).
    frontiers_received: u64,
    frontiers_local: u64,
    /// Received frontier lists whose scores did not match (counted in `frontiers_local`
    /// too).
    frontiers_refused: u64,
    /// The field's query of the current subtask, as last published.
    goal_query: Option<GoalQueryMessage>,
    /// Builds a fresh navigator for a new episode.
    make_navigator: Box<dyn FnMut() -> Result<Navigator, StagesError>>,
    /// With a motion gate: the pose, subtask and time of the last frame decided.
    last_decided: Option<(Odometry, u32, Duration)>,
}

impl ReasoningStage {
    pub fn new(
        agent_config: AgentConfig,
        config: ReasoningStageConfig,
        mut make_navigator: Box<dyn FnMut() -> Result<Navigator, StagesError>>,
    ) -> Result<Self, StagesError> {
        Ok(Self {
            navigator: make_navigator()?,
            agent_config,
            config,
            replica: GraphReplica::new(),
            goal: None,
            active: None,
            graph_reset: false,
            assignments: FrameQueue::new(64),
            grids: FrameQueue::new(4),
            fields: FrameQueue::new(4),
            odometry: FrameQueue::new(64),
            deciding: None,
            done: None,
            now: Duration::ZERO,
            done_at: Duration::ZERO,
            picture: PictureState::default(),
            latency: LatencyWindow::default(),
            skipped_frames: 0,
            frontiers_received: 0,
            frontiers_local: 0,
            frontiers_refused: 0,
            goal_query: None,
            make_navigator,
            last_decided: None,
        })
    }

    pub fn navigator(&self) -> &Navigator {
        &self.navigator
    }

    /// Starts the oldest frame that is ready (lock-step) or the newest one (free-running).
    fn try_start(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.deciding.is_some() {
            return Ok(());
        }
        let Some(seq) = self.grids.newest_seq() else {
            return Ok(());
        };
        if self.done.as_ref().is_some_and(|(d, _, _)| seq <= *d) {
            if let Some((d, order, verdict)) = &self.done
                && *d == seq
            {
                // The frame came again: our order or verdicts went missing.
                out.message(order)?;
                out.message(verdict)?;
            }
            self.grids.take(seq);
            return Ok(());
        }
        let (Some(frame), Some(odometry)) = (self.assignments.get(seq), self.odometry.get(seq))
        else {
            return Ok(());
        };
        let subtask_index = frame.subtask_index;
        let odometry = *odometry;
        let Some(goal) = self.goal.clone() else {
            return Ok(());
        };
        if goal.subtask_index != subtask_index {
            return Ok(());
        }
        if let Some(gate) = &self.config.motion_gate
            && let Some((from, subtask, at)) = &self.last_decided
            && *subtask == subtask_index
            && !gate.moved_enough(from, &odometry)
            && self.now.saturating_sub(*at) < gate.max_wait
        {
            // The last decision is still being carried out; a newer frame will come.
            return Ok(());
        }
        let uses_field = self.navigator.policy().uses_field();
        let field_frame = self.fields.get(seq);
        if uses_field && self.config.lockstep && field_frame.is_none() {
            return Ok(());
        }
        let mut field_frame = field_frame.cloned().or_else(|| {
            // Free-running: the newest field there is.
            self.fields
                .newest_seq()
                .and_then(|s| self.fields.get(s).cloned())
        });
        let (Some(grid), Some(frame)) = (self.grids.take(seq), self.assignments.take(seq)) else {
            return Ok(());
        };
        let FrameAssignments {
            assignments,
            image_size_px,
            stamp_ns,
            ..
        } = frame;
        if let Some((last, _, _)) = &self.done {
            self.skipped_frames += seq.saturating_sub(last + 1);
        }
        self.grids.drop_through(seq);
        self.odometry.drop_through(seq);
        self.fields.drop_through(seq);
        self.assignments.drop_through(seq);

        let key = (goal.episode_id.clone(), goal.subtask_index);
        if self.active.as_ref() != Some(&key) || self.graph_reset {
            self.write_picture()?;
            self.picture = PictureState {
                subtask_index: Some(goal.subtask_index),
                pending: self.config.pictures_dir.is_some(),
                ..PictureState::default()
            };
            match &self.active {
                Some((episode, _)) if *episode != goal.episode_id || self.graph_reset => {
                    // A new episode (or the same one started over): a fresh navigator,
                    // as the in-process runner makes one per episode. The last one's
                    // memory names nodes of a graph that no longer exists.
                    self.navigator = (self.make_navigator)().map_err(StageError::from)?;
                }
                Some(_) => {}
                None if self.replica.resyncs > 0 => {
                    // Joining an episode under way (a restart: the replica came from a
                    // snapshot): no initial look-around.
                    self.navigator.mark_episode_started();
                }
                None => {}
            }
            self.graph_reset = false;
            self.navigator
                .begin_subtask(
                    GoalId(u64::from(goal.subtask_index)),
                    agent_goal(&goal.spec),
                )
                .map_err(|e| StageError::from(StagesError::Agent(e)))?;
            self.active = Some(key);
        }
        // The field stage's frontiers hold for this frame's grid and pose only (in
        // free-running the newest field may be older: then the navigator scores its own).
        let frontiers = field_frame
            .as_mut()
            .filter(|f| f.frame_seq == seq)
            .and_then(|f| f.frontiers.take())
            .filter(|scored| {
                // One score per frontier, each its own: anything else is not the field
                // stage's list (the navigator would explore on the wrong frontiers).
                let consistent = scored.is_consistent();
                if !consistent {
                    self.frontiers_refused += 1;
                    tracing::warn!(
                        frame = seq,
                        frontiers = scored.frontiers.len(),
                        scores = scored.scores.len(),
                        "field/frontiers: scores do not match the frontiers; scoring them here"
                    );
                }
                consistent
            });
        let values = field_frame
            .filter(|f| f.has_goal)
            .and_then(|f| {
                SemanticField::from_values(self.agent_config.field.clone(), &grid, f.values)
            })
            .unwrap_or_else(|| SemanticField::new(self.agent_config.field.clone()));
        if frontiers.is_some() {
            self.frontiers_received += 1;
        } else {
            self.frontiers_local += 1;
        }
        let field = ReceivedField { values, frontiers };
        let mask = traversable(&self.agent_config, &grid);
        if self.config.motion_gate.is_some() {
            self.last_decided = Some((odometry, subtask_index, self.now));
        }
        self.picture.trajectory.push([odometry.x_m, odometry.y_m]);
        self.navigator
            .begin_frame(pose_of(&odometry))
            .map_err(|e| StageError::from(StagesError::Agent(e)))?;
        self.deciding = Some(Deciding {
            frame_seq: seq,
            stamp_ns,
            subtask_index,
            attempt: 0,
            grid,
            mask,
            field,
            assignments,
            image_size_px,
            waiting: None,
        });
        self.advance(None, out)
    }

    /// Runs the navigator on the frame being decided (with the planner's answer, if any).
    fn advance(
        &mut self,
        followed: Option<Result<AgentAction, RouteEnd>>,
        out: &mut dyn Outbox,
    ) -> Result<(), StageError> {
        let Some(d) = self.deciding.as_mut() else {
            return Ok(());
        };
        let world = WorldView {
            graph: self.replica.graph(),
            grid: Some(&d.grid),
            mask: Some(&d.mask),
            assignments: &d.assignments,
            image_size_px: d.image_size_px,
        };
        // After a Moved answer the planner already took the frame's action; after a route
        // ended, the next order is a further attempt on the same frame.
        let moved = matches!(followed, Some(Ok(_)));
        if matches!(followed, Some(Err(_))) {
            d.attempt += 1;
        }
        d.waiting = None;
        let first_order = followed.is_none();
        let outcome = match followed {
            None => self.navigator.step(&world, &mut d.field),
            Some(followed) => self.navigator.resume(&world, &mut d.field, followed),
        }
        .map_err(|e| StageError::from(StagesError::Agent(e)))?;
        if first_order {
            self.latency.record(d.stamp_ns);
        }
        match outcome {
            StepOutcome::Act(action) => {
                let order = NavDestination {
                    frame_seq: d.frame_seq,
                    stamp_ns: d.stamp_ns,
                    attempt: d.attempt,
                    subtask_index: d.subtask_index,
                    order: NavOrder::Act(wire_action(action)),
                };
                if !moved {
                    out.message(&order)?;
                }
                let verdict = Verdict {
                    frame_seq: d.frame_seq,
                    subtask_index: d.subtask_index,
                    records: self.navigator.end_frame(action),
                };
                out.message(&verdict)?;
                self.done = Some((d.frame_seq, order, verdict));
                self.done_at = self.now;
                if let Some(d) = self.deciding.take() {
                    self.picture.grid = Some(d.grid);
                    self.picture.field = Some(d.field.values);
                }
                if action == AgentAction::Stop {
                    self.write_picture()?;
                }
            }
            StepOutcome::Follow(route) => {
                let order = NavDestination {
                    frame_seq: d.frame_seq,
                    stamp_ns: d.stamp_ns,
                    attempt: d.attempt,
                    subtask_index: d.subtask_index,
                    order: NavOrder::Follow {
                        route_id: route.route_id,
                        x_m: route.destination_m.0,
                        y_m: route.destination_m.1,
                    },
                };
                out.message(&order)?;
                d.waiting = Some((order, self.now));
            }
        }
        Ok(())
    }

    fn on_status(&mut self, status: NavStatus, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Some(d) = self.deciding.as_ref() else {
            return Ok(());
        };
        let Some((order, _)) = &d.waiting else {
            return Ok(());
        };
        if status.frame_seq != order.frame_seq || status.attempt != order.attempt {
            return Ok(()); // an answer to an earlier order
        }
        let followed = match status.progress {
            NavProgress::Moved(action) => Ok(agent_action(action)),
            NavProgress::Arrived => Err(RouteEnd::Arrived),
            NavProgress::Unreachable(reason) => Err(RouteEnd::Unreachable(reason)),
        };
        self.advance(Some(followed), out)
    }
}

impl ReasoningStage {
    /// The field's query for `goal` (computed once per subtask, sent with every goal that
    /// arrives: a restarted field stage gets it with the next frame's goal).
    fn publish_goal_query(&mut self, goal: &Goal, out: &mut dyn Outbox) -> Result<(), StageError> {
        let known = self.goal_query.as_ref().is_some_and(|q| {
            q.episode_id == goal.episode_id && q.subtask_index == goal.subtask_index
        });
        if !known {
            let query = self
                .navigator
                .query_for(
                    GoalId(u64::from(goal.subtask_index)),
                    &agent_goal(&goal.spec),
                )
                .map_err(|e| StageError::from(StagesError::Agent(e)))?;
            self.goal_query = Some(GoalQueryMessage {
                episode_id: goal.episode_id.clone(),
                subtask_index: goal.subtask_index,
                query,
            });
        }
        match &self.goal_query {
            Some(message) => out.message(message),
            None => Ok(()),
        }
    }

    fn write_picture(&mut self) -> Result<(), StagesError> {
        let (Some(dir), Some(k)) = (&self.config.pictures_dir, self.picture.subtask_index) else {
            return Ok(());
        };
        if !self.picture.pending {
            return Ok(());
        }
        self.picture.pending = false;
        let query = self.navigator.goal_query();
        let field = self
            .navigator
            .policy()
            .uses_field()
            .then_some(self.picture.field.as_ref())
            .flatten();
        let canvas = cgfm_picture::draw_world(
            self.replica.graph(),
            self.picture.grid.as_ref(),
            field,
            query.as_ref(),
            &self.picture.trajectory,
            &[],
        );
        cgfm_picture::write_png(&dir.join(format!("subtask_{k:02}.png")), &canvas)?;
        Ok(())
    }
}

impl Drop for ReasoningStage {
    /// The last subtask may end on the step budget, with no later goal to trigger its
    /// picture: write it when the stage stops.
    fn drop(&mut self) {
        if let Err(error) = self.write_picture() {
            tracing::warn!("subtask picture: {error}");
        }
    }
}

impl Stage for ReasoningStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![GOAL, DELTA, ODOMETRY, STATUS, FIELD, OCCUPANCY]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![DESTINATION, VERDICT, GOAL_QUERY]
    }

    fn clients(&self) -> Vec<&'static str> {
        vec![SNAPSHOT_SERVICE]
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let mut gauges = self.replica.gauges();
        gauges.push(("skipped_frames", self.skipped_frames as f64));
        gauges.push(("frontiers_received", self.frontiers_received as f64));
        gauges.push(("frontiers_local", self.frontiers_local as f64));
        gauges.push(("frontiers_refused", self.frontiers_refused as f64));
        gauges.extend(self.latency.gauges());
        gauges
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Grid(grid) => {
                let core = decode_grid(grid)?;
                self.grids.insert(grid.header.seq, core);
            }
            Input::Frame(_) => {}
            Input::Message { channel, bytes } => {
                if channel == GOAL {
                    let goal = decode_input::<Goal>(GOAL, bytes)?;
                    self.publish_goal_query(&goal, out)?;
                    self.goal = Some(goal);
                } else if channel == DELTA {
                    let batch = decode_input::<GraphDeltaBatch>(DELTA, bytes)?;
                    match self.replica.receive(&batch, out, "reasoning")? {
                        Received::Applied | Received::AlreadyHad => {}
                        Received::OutOfSync => {
                            tracing::warn!(seq = batch.seq, "graph replica behind: frame kept");
                        }
                    }
                    if batch.reset {
                        self.graph_reset = true;
                    }
                    self.assignments.insert(
                        batch.frame_seq,
                        FrameAssignments {
                            stamp_ns: batch.stamp_ns,
                            subtask_index: batch.subtask_index,
                            assignments: batch.assignments,
                            image_size_px: (batch.image_width_px, batch.image_height_px),
                        },
                    );
                } else if channel == ODOMETRY {
                    let odometry = decode_input::<Odometry>(ODOMETRY, bytes)?;
                    self.odometry.insert(odometry.frame_seq, odometry);
                } else if channel == FIELD {
                    let field = decode_input::<FieldFrame>(FIELD, bytes)?;
                    self.fields.insert(field.frame_seq, field);
                } else if channel == STATUS {
                    let status = decode_input::<NavStatus>(STATUS, bytes)?;
                    self.on_status(status, out)?;
                }
            }
        }
        self.try_start(out)
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        if self.deciding.is_none()
            && let Some((_, _, verdict)) = &self.done
            && now.saturating_sub(self.done_at) >= ORDER_RESEND_AFTER
        {
            // No new frame for a while: mapping may have restarted and lost our verdicts
            // (in lock-step it waits for them). It ignores verdicts it already recorded.
            self.done_at = now;
            out.message(verdict)?;
        }
        if let Some(d) = self.deciding.as_mut()
            && let Some((order, sent)) = d.waiting.as_mut()
            && now.saturating_sub(*sent) >= ORDER_RESEND_AFTER
        {
            // The planner may have restarted and lost the order.
            *sent = now;
            out.message(&*order)?;
        }
        self.try_start(out)
    }

    fn peer_restarted(&mut self, peer: &str, out: &mut dyn Outbox) -> Result<(), StageError> {
        match peer {
            "mapping" => {
                self.replica.invalidate();
                if let Some((_, _, verdict)) = &self.done {
                    out.message(verdict)?;
                }
            }
            "planner" => {
                if let Some((order, _)) = self.deciding.as_ref().and_then(|d| d.waiting.as_ref()) {
                    out.message(order)?;
                }
            }
            "sim" => {
                self.grids.clear();
                self.odometry.clear();
                self.fields.clear();
                self.assignments.clear();
                self.deciding = None;
                self.done = None;
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x_m: f64, y_m: f64, yaw_rad: f64) -> Odometry {
        Odometry {
            frame_seq: 1,
            subtask_index: 0,
            x_m,
            y_m,
            yaw_rad,
        }
    }

    #[test]
    fn the_motion_gate_opens_after_about_one_action() {
        let gate = MotionGate::default();
        let from = at(1.0, 1.0, 3.1);
        assert!(!gate.moved_enough(&from, &at(1.1, 1.05, 3.1)));
        assert!(gate.moved_enough(&from, &at(1.2, 1.1, 3.1)), "0.22 m");
        // 26° across ±π.
        assert!(gate.moved_enough(&from, &at(1.0, 1.0, 3.1 + 26f64.to_radians())));
        assert!(!gate.moved_enough(&from, &at(1.0, 1.0, 3.1 - 20f64.to_radians())));
    }
}
