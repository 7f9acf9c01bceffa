//! The three policies of the evaluation (docs/agent.md, Policies). All share perception, the
//! scene graph, object retrieval by relevance and verification; they differ in how they
//! explore when the reasoner says Explore.

use cgfm_core::field::SemanticField;
use cgfm_core::frontier::Frontier;
use cgfm_core::geodesic::DistanceField;
use cgfm_core::grid::OccupancyGrid;
use cgfm_core::scoring::{
    ExploreTarget, FrontierChoice, ScoredFrontiers, ScoringConfig, choose_scored_target,
};
use serde::{Deserialize, Serialize};

/// How the agent explores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Policy {
    /// CGFM-Nav: the frontier with the best U(f|q) (field mean, discounted by travel),
    /// nearest frontier when all are weak, the semantic peak when none is left.
    Cgfm,
    /// The same loop, but exploration ignores the field: always the nearest frontier.
    NearestFrontier,
    /// Graph retrieval only: frontiers ranked by size over travel distance, no field.
    GraphOnly,
}

/// Distance scale of the graph-only utility size / (1 + d / D).
pub const GRAPH_ONLY_DISTANCE_SCALE_M: f64 = 5.0;

impl Policy {
    pub const ALL: [Policy; 3] = [Policy::Cgfm, Policy::NearestFrontier, Policy::GraphOnly];

    pub fn name(self) -> &'static str {
        match self {
            Policy::Cgfm => "cgfm",
            Policy::NearestFrontier => "nearest-frontier",
            Policy::GraphOnly => "graph-only",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Whether the policy builds and uses the semantic-frontier field.
    pub fn uses_field(self) -> bool {
        matches!(self, Policy::Cgfm)
    }

    /// The exploration destination under this policy, among the frame's frontiers (their
    /// scores under the field count for CGFM-Nav only).
    pub fn explore_target(
        self,
        grid: &OccupancyGrid,
        field: &SemanticField,
        robot_distance: &DistanceField,
        scored: &ScoredFrontiers,
        scoring: &ScoringConfig,
    ) -> ExploreTarget {
        let frontiers = &scored.frontiers;
        let pick = |index: usize, choice: FrontierChoice| {
            let f = &frontiers[index];
            ExploreTarget::Frontier {
                index,
                waypoint: f.waypoint,
                waypoint_m: f.waypoint_m,
                score: 0.0,
                choice,
            }
        };
        let reachable = |f: &&Frontier| f.travel_distance_m.is_finite();
        match self {
            Policy::Cgfm => choose_scored_target(
                grid,
                field,
                robot_distance,
                frontiers,
                &scored.scores,
                scoring,
            ),
            Policy::NearestFrontier => frontiers
                .iter()
                .enumerate()
                .filter(|(_, f)| reachable(f))
                .min_by(|a, b| {
                    a.1.travel_distance_m
                        .total_cmp(&b.1.travel_distance_m)
                        .then(a.0.cmp(&b.0))
                })
                .map_or(ExploreTarget::NothingLeft, |(i, _)| {
                    pick(i, FrontierChoice::NearestFallback)
                }),
            Policy::GraphOnly => frontiers
                .iter()
                .enumerate()
                .filter(|(_, f)| reachable(f))
                .max_by(|a, b| {
                    let u = |f: &Frontier| {
                        f.size_m / (1.0 + f.travel_distance_m / GRAPH_ONLY_DISTANCE_SCALE_M)
                    };
                    u(a.1).total_cmp(&u(b.1)).then(b.0.cmp(&a.0))
                })
                .map_or(ExploreTarget::NothingLeft, |(i, _)| {
                    pick(i, FrontierChoice::BestScore)
                }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for p in Policy::ALL {
            assert_eq!(Policy::from_name(p.name()), Some(p));
        }
        assert_eq!(Policy::from_name("random"), None);
    }
}
