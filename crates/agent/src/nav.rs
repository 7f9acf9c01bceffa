//! Routes to destinations through core's planner (A*, line-of-sight simplification and
//! the primitive-action follower that replans when the map changes). This module only
//! adapts it to the agent's modes: a route is created for a world target and asked for
//! one action per frame; `None` means arrived or unreachable.

use cgfm_core::grid::{CellIndex, OccupancyGrid, TraversableMask};
pub use cgfm_core::planner::Action as AgentAction;
use cgfm_core::planner::{BasePose, FollowerConfig, PathFollower, PlanError, wrap_angle};

/// A destination being driven to.
#[derive(Clone, Debug)]
pub struct Route {
    pub destination_m: (f64, f64),
    follower: PathFollower,
    config: FollowerConfig,
}

/// Why a route produced no action.
#[derive(Clone, Debug, PartialEq)]
pub enum RouteEnd {
    Arrived,
    Unreachable(String),
}

impl Route {
    /// A route to the centre of `destination`, if that cell is traversable now.
    pub fn plan(
        grid: &OccupancyGrid,
        mask: &TraversableMask,
        destination: CellIndex,
        config: &FollowerConfig,
    ) -> Option<Self> {
        if !mask.is_passable(destination) {
            return None;
        }
        Some(Self::to_point(grid.cell_center_m(destination), config))
    }

    /// A route to a world point (the centre of a cell [`Route::plan`] accepted).
    pub fn to_point(destination_m: (f64, f64), config: &FollowerConfig) -> Self {
        Self {
            destination_m,
            follower: PathFollower::new(config.clone(), destination_m.0, destination_m.1),
            config: config.clone(),
        }
    }

    /// The same destination with a fresh plan (after the grid grew and cells shifted).
    pub fn replanned(&self) -> Self {
        Self {
            destination_m: self.destination_m,
            follower: PathFollower::new(
                self.config.clone(),
                self.destination_m.0,
                self.destination_m.1,
            ),
            config: self.config.clone(),
        }
    }

    /// The current simplified path (world metres), from where it was planned.
    pub fn path_m(&self) -> &[(f64, f64)] {
        self.follower.path_m()
    }

    /// The next primitive action, or why there is none.
    pub fn next_action(
        &mut self,
        grid: &OccupancyGrid,
        mask: &TraversableMask,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
    ) -> Result<AgentAction, RouteEnd> {
        let pose = BasePose { x_m, y_m, yaw_rad };
        match self.follower.next_action(pose, grid, mask) {
            Ok(step) if step.action == AgentAction::Stop => Err(RouteEnd::Arrived),
            Ok(step) => Ok(step.action),
            Err(PlanError::NoPath) => Err(RouteEnd::Unreachable("no path".to_owned())),
            Err(e) => Err(RouteEnd::Unreachable(e.to_string())),
        }
    }
}

/// Turn toward `target_yaw_rad`, or `MoveForward` when within `tolerance_rad`.
pub fn steer(yaw_rad: f64, target_yaw_rad: f64, tolerance_rad: f64) -> AgentAction {
    let error = wrap_angle(target_yaw_rad - yaw_rad);
    if error > tolerance_rad {
        AgentAction::TurnLeft
    } else if error < -tolerance_rad {
        AgentAction::TurnRight
    } else {
        AgentAction::MoveForward
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steering_turns_toward_the_target() {
        assert_eq!(steer(0.0, 1.0, 0.3), AgentAction::TurnLeft);
        assert_eq!(steer(0.0, -1.0, 0.3), AgentAction::TurnRight);
        assert_eq!(steer(3.1, -3.1, 0.3), AgentAction::MoveForward);
    }
}
