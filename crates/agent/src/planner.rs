//! [`RoutePlanner`]: the planner stage's logic (docs/design.md, `planner`), transport-free.
//!
//! Reasoning names a destination (a world point with a route id); the planner keeps one
//! path follower for it — A* on the traversable mask, line-of-sight shortcuts, replanning
//! when the map changes — and answers each `follow` with the next primitive action or why
//! there is none. A new route id starts a fresh follower; the same id continues the
//! current one, so a restarted planner picks the route up again from the next command.

use cgfm_core::grid::{OccupancyGrid, TraversableMask};
use cgfm_core::planner::FollowerConfig;
use serde::{Deserialize, Serialize};

use crate::nav::{AgentAction, Route, RouteEnd};

/// A destination as reasoning hands it to the planner.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RouteRequest {
    /// Increases by one for each destination reasoning chooses.
    pub route_id: u64,
    pub destination_m: (f64, f64),
}

/// The robot's planar pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// One route at a time.
pub struct RoutePlanner {
    config: FollowerConfig,
    route: Option<(u64, Route)>,
}

impl RoutePlanner {
    pub fn new(config: FollowerConfig) -> Self {
        Self {
            config,
            route: None,
        }
    }

    /// The route being followed.
    pub fn route_id(&self) -> Option<u64> {
        self.route.as_ref().map(|(id, _)| *id)
    }

    /// The path of the route being followed (world metres); empty without a route.
    pub fn path_m(&self) -> &[(f64, f64)] {
        self.route.as_ref().map_or(&[], |(_, route)| route.path_m())
    }

    /// The grid grew and its cells shifted: plan the same destination afresh.
    pub fn replan(&mut self) {
        if let Some((_, route)) = self.route.as_mut() {
            *route = route.replanned();
        }
    }

    /// Drop the route (a new subtask or episode).
    pub fn clear(&mut self) {
        self.route = None;
    }

    /// The next action towards `request`'s destination from `pose`.
    pub fn follow(
        &mut self,
        request: RouteRequest,
        grid: &OccupancyGrid,
        mask: &TraversableMask,
        pose: Pose2,
    ) -> Result<AgentAction, RouteEnd> {
        let current = self
            .route
            .as_ref()
            .map(|(id, route)| (*id, route.destination_m));
        if current != Some((request.route_id, request.destination_m)) {
            let route = Route::to_point(request.destination_m, &self.config);
            self.route = Some((request.route_id, route));
        }
        let Some((_, route)) = self.route.as_mut() else {
            return Err(RouteEnd::Unreachable("no route".to_owned()));
        };
        route.next_action(grid, mask, pose.x_m, pose.y_m, pose.yaw_rad)
    }
}
