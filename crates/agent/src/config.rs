//! [`AgentConfig`]: every tunable of the CGFM-Nav loop in one place; defaults follow
//! DESIGN §3 and the tuning recorded in issue #5.

use cgfm_core::field::FieldConfig;
use cgfm_core::frontier::FrontierConfig;
use cgfm_core::graph::GraphConfig;
use cgfm_core::mapping::DepthMapConfig;
use cgfm_core::planner::FollowerConfig;
use cgfm_core::scoring::ScoringConfig;

/// Everything tunable in the loop; defaults follow DESIGN §3.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentConfig {
    pub resolution_m: f64,
    /// Side of the grid created around the first pose (it grows as needed).
    pub initial_grid_m: f64,
    pub robot_radius_m: f64,
    pub depth: DepthMapConfig,
    pub graph: GraphConfig,
    pub field: FieldConfig,
    pub frontier: FrontierConfig,
    pub scoring: ScoringConfig,
    pub follower: FollowerConfig,
    /// The robot's cell may sit in the inflated margin: snap to a passable cell this close.
    pub snap_radius_m: f64,
    /// Approach cells lie within this distance of the object's footprint.
    pub object_standoff_m: f64,
    /// A further verification viewpoint is at least this far from the earlier ones.
    pub viewpoint_separation_m: f64,
    /// Viewpoints per candidate before an unconfirmed one is rejected.
    pub max_viewpoints: u32,
    /// An exploration target counts as reached this close.
    pub waypoint_reached_m: f64,
    /// While exploring, decide again after this many actions (new objects may be seen).
    pub redecide_every: u32,
    /// An approach that has not arrived after this many actions is given up (the node
    /// counts as unreachable for this goal): a route can circle without ever ending.
    pub max_approach_actions: u32,
    /// Turns allowed to face a candidate or a frontier on arrival.
    pub max_face_turns: u32,
    /// Heading error within which a candidate counts as faced.
    pub face_tolerance_rad: f64,
    /// Turns in place at the start of an episode to see around.
    pub initial_spin_turns: u32,
    /// Frontiers whose waypoint is this close to an earlier exploration target are skipped.
    pub visited_radius_m: f64,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            initial_grid_m: 16.0,
            robot_radius_m: 0.18,
            // Every second pixel each way: the binned free-space rays lose nothing at
            // 5 cm cells, and mapping costs a quarter.
            depth: DepthMapConfig {
                pixel_stride: 2,
                ..DepthMapConfig::default()
            },
            graph: GraphConfig::default(),
            field: FieldConfig::default(),
            frontier: FrontierConfig::default(),
            scoring: ScoringConfig::default(),
            follower: FollowerConfig::default(),
            snap_radius_m: 0.4,
            object_standoff_m: 0.7,
            viewpoint_separation_m: 0.8,
            max_viewpoints: 2,
            waypoint_reached_m: 0.3,
            redecide_every: 10,
            max_approach_actions: 150,
            max_face_turns: 6,
            face_tolerance_rad: 16f64.to_radians(),
            initial_spin_turns: 12,
            visited_radius_m: 0.6,
        }
    }
}
