//! [`PlannerStage`]: routes and primitive actions (docs/design.md, `planner`).
//!
//! In: `map/occupancy`, `sensor/odometry`, `nav/destination`. Out: `nav/action`,
//! `nav/status`, and `nav/path` when it runs for a continuous controller. An `Act` order is passed on as the frame's action; a `Follow` order is
//! answered with the next action on the route (also sent as the frame's action) or with
//! why the route ended. The route is replanned when the grid grows. An order received
//! twice gets the same answer again; a restarted planner rebuilds the route from the next
//! order's destination.

use cgfm_agent::AgentConfig;
use cgfm_agent::mapping::traversable;
use cgfm_agent::nav::RouteEnd;
use cgfm_agent::planner::{RoutePlanner, RouteRequest};
use cgfm_core::grid::{OccupancyGrid, TraversableMask};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::nav::{
    ACTION, Action, DESTINATION, NavAction, NavDestination, NavOrder, NavProgress, NavStatus, PATH,
    RoutePath, STATUS,
};
use cgfm_wire::sensor::{ODOMETRY, Odometry};

use crate::frames::{FrameQueue, decode_grid, decode_input, pose_of, wire_action};
use crate::latency::LatencyWindow;

/// How the planner stage runs.
#[derive(Clone, Debug, Default)]
pub struct PlannerStageConfig {
    /// Lock-step: follow each order on exactly its frame's grid and pose (free-running:
    /// the newest).
    pub lockstep: bool,
    /// Also publish each answer's route on `nav/path` for a continuous controller (the
    /// discrete actions on `nav/action` stay as they are).
    pub publish_path: bool,
}

/// The planner stage.
pub struct PlannerStage {
    planner: RoutePlanner,
    agent_config: AgentConfig,
    config: PlannerStageConfig,
    grids: FrameQueue<(OccupancyGrid, TraversableMask)>,
    odometry: FrameQueue<Odometry>,
    /// Orders waiting for their frame's grid or pose.
    pending: Vec<NavDestination>,
    /// The last order handled and what was sent for it.
    answered: Option<(NavDestination, Option<NavStatus>, Option<NavAction>)>,
    geometry: Option<(f64, f64, u32, u32)>,
    action_seq: u64,
    /// Frame → action.
    latency: LatencyWindow,
}

impl PlannerStage {
    pub fn new(agent_config: AgentConfig, config: PlannerStageConfig) -> Self {
        Self {
            planner: RoutePlanner::new(agent_config.follower.clone()),
            agent_config,
            config,
            grids: FrameQueue::new(4),
            odometry: FrameQueue::new(64),
            pending: Vec::new(),
            answered: None,
            geometry: None,
            action_seq: 0,
            latency: LatencyWindow::default(),
        }
    }

    fn on_grid(&mut self, grid: OccupancyGrid, frame_seq: u64) {
        let geometry = (
            grid.origin_x_m(),
            grid.origin_y_m(),
            grid.width(),
            grid.height(),
        );
        if self.geometry.is_some_and(|g| g != geometry) {
            // The grid grew; cell indices shifted: plan the same destination afresh.
            self.planner.replan();
        }
        self.geometry = Some(geometry);
        let mask = traversable(&self.agent_config, &grid);
        self.grids.insert(frame_seq, (grid, mask));
    }

    fn try_answer(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        let orders = std::mem::take(&mut self.pending);
        for order in orders {
            if !self.answer(&order, out)? {
                self.pending.push(order);
            }
        }
        Ok(())
    }

    /// Answers `order`; false when its frame's grid or pose is not here yet.
    fn answer(&mut self, order: &NavDestination, out: &mut dyn Outbox) -> Result<bool, StageError> {
        if let Some((last, status, action)) = &self.answered
            && last == order
        {
            // Asked again (reasoning restarted or missed the answer): same answer.
            if let Some(status) = status {
                out.message(status)?;
            }
            if let Some(action) = action {
                out.message(action)?;
            }
            return Ok(true);
        }
        if self
            .answered
            .as_ref()
            .is_some_and(|(last, _, _)| last.subtask_index != order.subtask_index)
        {
            // A new subtask: its routes start afresh (as the in-process agent's do).
            self.planner.clear();
        }
        let (status, action) = match &order.order {
            NavOrder::Act(action) => (None, Some(*action)),
            NavOrder::Follow { route_id, x_m, y_m } => {
                let (grid_seq, pose_seq) = if self.config.lockstep {
                    (Some(order.frame_seq), Some(order.frame_seq))
                } else {
                    (self.grids.newest_seq(), self.odometry.newest_seq())
                };
                let (Some((grid, mask)), Some(odometry)) = (
                    grid_seq.and_then(|s| self.grids.get(s)),
                    pose_seq.and_then(|s| self.odometry.get(s)),
                ) else {
                    return Ok(false);
                };
                let request = RouteRequest {
                    route_id: *route_id,
                    destination_m: (*x_m, *y_m),
                };
                let followed = self.planner.follow(request, grid, mask, pose_of(odometry));
                let progress = match &followed {
                    Ok(action) => NavProgress::Moved(wire_action(*action)),
                    Err(RouteEnd::Arrived) => NavProgress::Arrived,
                    Err(RouteEnd::Unreachable(reason)) => NavProgress::Unreachable(reason.clone()),
                };
                let status = NavStatus {
                    frame_seq: order.frame_seq,
                    attempt: order.attempt,
                    route_id: *route_id,
                    progress,
                };
                (Some(status), followed.ok().map(wire_action))
            }
        };
        let action = action.map(|action| {
            self.action_seq += 1;
            NavAction {
                seq: self.action_seq,
                frame_seq: order.frame_seq,
                action,
            }
        });
        if self.config.publish_path {
            out.message(&self.route_path(order, status.as_ref()))?;
        }
        if let Some(status) = &status {
            out.message(status)?;
        }
        if let Some(action) = &action {
            out.message(action)?;
            self.latency.record(order.stamp_ns);
        }
        self.answered = Some((order.clone(), status, action));
        Ok(true)
    }
}

impl PlannerStage {
    /// What a continuous controller should do for `order`: follow the route while it
    /// moves on, turn for a turn order, hold still otherwise.
    fn route_path(&self, order: &NavDestination, status: Option<&NavStatus>) -> RoutePath {
        let (route_id, waypoints_m, turn) = match (&order.order, status) {
            (NavOrder::Act(Action::TurnLeft), _) => (0, Vec::new(), 1),
            (NavOrder::Act(Action::TurnRight), _) => (0, Vec::new(), -1),
            (NavOrder::Follow { route_id, .. }, Some(status))
                if matches!(status.progress, NavProgress::Moved(_)) =>
            {
                let path = self.planner.path_m().iter().map(|&(x, y)| [x, y]).collect();
                (*route_id, path, 0)
            }
            _ => (0, Vec::new(), 0),
        };
        RoutePath {
            waypoints_m,
            route_id,
            frame_seq: order.frame_seq,
            turn,
        }
    }
}

impl Stage for PlannerStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![DESTINATION, ODOMETRY, OCCUPANCY]
    }

    fn outputs(&self) -> Vec<Channel> {
        if self.config.publish_path {
            vec![ACTION, STATUS, PATH]
        } else {
            vec![ACTION, STATUS]
        }
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        self.latency.gauges()
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Grid(grid) => {
                let core = decode_grid(grid)?;
                self.on_grid(core, grid.header.seq);
            }
            Input::Frame(_) => {}
            Input::Message { channel, bytes } if channel == ODOMETRY => {
                let odometry = decode_input::<Odometry>(ODOMETRY, bytes)?;
                self.odometry.insert(odometry.frame_seq, odometry);
            }
            Input::Message { channel, bytes } if channel == DESTINATION => {
                let order = decode_input::<NavDestination>(DESTINATION, bytes)?;
                self.pending.retain(|p| p.frame_seq >= order.frame_seq);
                self.pending.push(order);
            }
            Input::Message { .. } => {}
        }
        self.try_answer(out)
    }

    fn tick(&mut self, _now: std::time::Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.try_answer(out)
    }

    fn peer_restarted(&mut self, peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        if peer == "sim" {
            self.grids.clear();
            self.odometry.clear();
            self.pending.clear();
            self.answered = None;
        }
        Ok(())
    }
}
