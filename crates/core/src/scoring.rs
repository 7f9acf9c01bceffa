//! Frontier scoring U_t(f | q) and the exploration destination (paper §II-B2, §II-C3).
//!
//! U(f | q) = S̄(f) · exp(−d_geo(robot, f) / D): the mean field over the traversable
//! cells within `neighbourhood_radius_m` of the frontier's waypoint, discounted by the
//! geodesic travel distance. Destination choice, in order: the best frontier if its score
//! reaches `confidence_threshold`; else the nearest frontier (by travel distance); with no
//! frontier left, the centroid of the highest-response region of S (cells connected to
//! the peak with S ≥ `peak_region_fraction` · peak), snapped to a reachable cell; else
//! nothing is left and the subtask fails.

use serde::{Deserialize, Serialize};

use crate::field::SemanticField;
use crate::frontier::Frontier;
use crate::geodesic::DistanceField;
use crate::grid::{CellIndex, OccupancyGrid, TraversableMask, flood_fill_8};

/// Scoring parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoringConfig {
    /// Radius of the neighbourhood averaged around a frontier waypoint.
    pub neighbourhood_radius_m: f64,
    /// D: travel distance at which the score falls to 1/e.
    pub distance_scale_m: f64,
    /// Below this best score, go to the nearest frontier instead.
    pub confidence_threshold: f32,
    /// The highest-response region holds cells with S ≥ this fraction of the peak.
    pub peak_region_fraction: f32,
    /// How far from the region centroid to look for a reachable cell.
    pub peak_snap_radius_m: f64,
    /// The field steers exploration only while it tells frontiers apart (ApexNav's
    /// hybrid switch): the frontiers' S̄ must spread by at least this standard deviation…
    pub gate_min_sd: f32,
    /// …and the best S̄ must exceed the mean S̄ by this factor. Otherwise every frontier
    /// looks alike to the field and the weak-field choice applies. 0 and 1 turn the gate
    /// off (only `confidence_threshold` decides, as in the paper).
    pub gate_min_ratio: f32,
    /// With the gate open, frontiers whose S̄ reaches this fraction of the best S̄ compete
    /// on U(f | q); the rest are out.
    pub keep_fraction: f32,
    /// What to do when the field is weak.
    pub weak_field: WeakFieldChoice,
    /// Distance scale of the information-gain fallback size / (1 + d / scale).
    pub gain_distance_scale_m: f64,
    /// κ > 0: every frontier competes on information gain scaled by its field value,
    /// G(f) · (1 + κ · S̄(f) / max S̄), instead of U(f | q) with a fallback. Where the
    /// field is flat this is the information-gain ranking; where it peaks, the frontiers
    /// near the peak win unless much smaller or farther. 0: off.
    pub gain_bonus: f32,
    /// Above 0, the bonus is κ · min(1, S̄(f) / this) instead of κ · S̄(f) / max S̄, so a
    /// weak field (every S̄ small) leaves the information-gain ranking nearly as it is
    /// instead of tripling its best frontier. 0: relative to the best frontier.
    #[serde(default)]
    pub gain_reference: f32,
}

/// The exploration choice when the field does not tell frontiers apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WeakFieldChoice {
    /// The nearest frontier (the paper's fallback).
    Nearest,
    /// The frontier with the most unknown border per distance, size / (1 + d / scale):
    /// large openings near the robot reveal the most.
    InformationGain,
}

impl Default for ScoringConfig {
    fn default() -> Self {
        Self {
            neighbourhood_radius_m: 0.5,
            distance_scale_m: 10.0,
            confidence_threshold: 0.02,
            peak_region_fraction: 0.5,
            peak_snap_radius_m: 1.5,
            gate_min_sd: 0.0,
            gate_min_ratio: 1.0,
            keep_fraction: 0.0,
            weak_field: WeakFieldChoice::Nearest,
            gain_distance_scale_m: 5.0,
            gain_bonus: 0.0,
            gain_reference: 0.0,
        }
    }
}

/// A frontier's score terms.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierScore {
    /// Index into the frontier list that was scored.
    pub index: usize,
    /// S̄: mean field around the waypoint.
    pub semantic_mean: f32,
    pub travel_distance_m: f64,
    /// U(f | q).
    pub score: f32,
}

/// Why a frontier was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FrontierChoice {
    /// Highest U above the confidence threshold.
    BestScore,
    /// All scores weak: the nearest frontier.
    NearestFallback,
    /// All scores weak: the largest frontier per distance.
    GainFallback,
}

/// Where to explore next (§II-C3's hierarchy).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ExploreTarget {
    Frontier {
        index: usize,
        waypoint: CellIndex,
        waypoint_m: (f64, f64),
        score: f32,
        choice: FrontierChoice,
    },
    /// No frontier left: go to the centroid of the highest-response region of S.
    SemanticPeak {
        cell: CellIndex,
        position_m: (f64, f64),
        peak_value: f32,
    },
    /// Nothing to explore: the subtask fails.
    NothingLeft,
}

/// U(f | q) for one frontier.
pub fn frontier_score(
    grid: &OccupancyGrid,
    field: &SemanticField,
    traversable: &TraversableMask,
    frontier: &Frontier,
    index: usize,
    config: &ScoringConfig,
) -> FrontierScore {
    let res = grid.resolution_m();
    let r = (config.neighbourhood_radius_m.max(0.0) / res).floor() as i64;
    let centre = frontier.waypoint;
    let (mut sum, mut n) = (0f64, 0u32);
    for dr in -r..=r {
        for dc in -r..=r {
            if dc * dc + dr * dr > r * r {
                continue;
            }
            let (c, rr) = (i64::from(centre.col) + dc, i64::from(centre.row) + dr);
            if c < 0 || rr < 0 {
                continue;
            }
            let cell = CellIndex::new(c as u32, rr as u32);
            if traversable.is_passable(cell) {
                sum += f64::from(field.value(cell));
                n += 1;
            }
        }
    }
    let semantic_mean = if n == 0 {
        field.value(centre)
    } else {
        (sum / f64::from(n)) as f32
    };
    let d = frontier.travel_distance_m;
    let discount = if config.distance_scale_m > 0.0 && d.is_finite() {
        (-d / config.distance_scale_m).exp()
    } else {
        0.0
    };
    FrontierScore {
        index,
        semantic_mean,
        travel_distance_m: d,
        score: (f64::from(semantic_mean) * discount) as f32,
    }
}

/// The frontiers C_t of a frame with their scores U_t(f | q) under the field: the
/// semantic-frontier field's frontier part (§II-B2), which the field stage publishes with
/// S. `scores[i]` belongs to `frontiers[i]` (`scores[i].index == i`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScoredFrontiers {
    pub frontiers: Vec<Frontier>,
    pub scores: Vec<FrontierScore>,
}

impl ScoredFrontiers {
    /// Scores `frontiers` under `field`.
    pub fn score(
        grid: &OccupancyGrid,
        field: &SemanticField,
        traversable: &TraversableMask,
        frontiers: Vec<Frontier>,
        config: &ScoringConfig,
    ) -> Self {
        let scores = frontiers
            .iter()
            .enumerate()
            .map(|(i, f)| frontier_score(grid, field, traversable, f, i, config))
            .collect();
        Self { frontiers, scores }
    }

    /// The frontiers `keep` accepts, their scores renumbered to the kept list.
    pub fn retain(self, mut keep: impl FnMut(&Frontier) -> bool) -> Self {
        let mut kept = Self::default();
        for (frontier, mut score) in self.frontiers.into_iter().zip(self.scores) {
            if keep(&frontier) {
                score.index = kept.frontiers.len();
                kept.frontiers.push(frontier);
                kept.scores.push(score);
            }
        }
        kept
    }

    /// Whether the lists are consistent: one score per frontier, each naming its own.
    pub fn is_consistent(&self) -> bool {
        self.frontiers.len() == self.scores.len()
            && self.scores.iter().enumerate().all(|(i, s)| s.index == i)
    }
}

/// Score every frontier and choose the exploration destination.
pub fn choose_explore_target(
    grid: &OccupancyGrid,
    field: &SemanticField,
    traversable: &TraversableMask,
    robot_distance: &DistanceField,
    frontiers: &[Frontier],
    config: &ScoringConfig,
) -> (Vec<FrontierScore>, ExploreTarget) {
    let scores: Vec<FrontierScore> = frontiers
        .iter()
        .enumerate()
        .map(|(i, f)| frontier_score(grid, field, traversable, f, i, config))
        .collect();
    let target = choose_scored_target(grid, field, robot_distance, frontiers, &scores, config);
    (scores, target)
}

/// The exploration destination among frontiers already scored (`scores[i]` of
/// `frontiers[i]`, as [`ScoredFrontiers`] holds them).
pub fn choose_scored_target(
    grid: &OccupancyGrid,
    field: &SemanticField,
    robot_distance: &DistanceField,
    frontiers: &[Frontier],
    scores: &[FrontierScore],
    config: &ScoringConfig,
) -> ExploreTarget {
    if scores.is_empty() {
        return semantic_peak_target(grid, field, robot_distance, config);
    }
    let best_semantic = scores
        .iter()
        .map(|s| s.semantic_mean)
        .fold(f32::NEG_INFINITY, f32::max);
    if config.gain_bonus > 0.0 {
        return gain_bonus_target(frontiers, scores, best_semantic, config);
    }
    let keep = config.keep_fraction * best_semantic;
    let best =
        scores
            .iter()
            .filter(|s| s.semantic_mean >= keep)
            .fold(None::<&FrontierScore>, |b, s| match b {
                Some(b) if b.score >= s.score => Some(b),
                _ => Some(s),
            });
    match best {
        Some(b)
            if b.score >= config.confidence_threshold && field_discriminates(scores, config) =>
        {
            frontier_target(frontiers, b.index, b.score, FrontierChoice::BestScore)
        }
        _ => weak_field_target(frontiers, scores, config),
    }
}

/// ApexNav's test: the frontiers' mean field values spread (sd) and the best stands out
/// from the mean (ratio); otherwise the field says nothing about which one to take.
pub fn field_discriminates(scores: &[FrontierScore], config: &ScoringConfig) -> bool {
    if scores.is_empty() {
        return false;
    }
    let n = scores.len() as f64;
    let values = scores.iter().map(|s| f64::from(s.semantic_mean));
    let mean = values.clone().sum::<f64>() / n;
    let max = values.clone().fold(f64::NEG_INFINITY, f64::max);
    let sd = (values.map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    let ratio_ok = if mean > 0.0 {
        max / mean >= f64::from(config.gate_min_ratio)
    } else {
        max > 0.0 || config.gate_min_ratio <= 1.0
    };
    sd >= f64::from(config.gate_min_sd) && ratio_ok
}

/// Information gain with the field as a bonus (see [`ScoringConfig::gain_bonus`]).
fn gain_bonus_target(
    frontiers: &[Frontier],
    scores: &[FrontierScore],
    best_semantic: f32,
    config: &ScoringConfig,
) -> ExploreTarget {
    let scale = config.gain_distance_scale_m.max(1e-6);
    let utility = |s: &FrontierScore| {
        let gain = frontiers[s.index].size_m / (1.0 + s.travel_distance_m / scale);
        let bonus = if config.gain_reference > 0.0 {
            f64::from(
                config.gain_bonus * (s.semantic_mean.max(0.0) / config.gain_reference).min(1.0),
            )
        } else if best_semantic > 0.0 {
            f64::from(config.gain_bonus * s.semantic_mean.max(0.0) / best_semantic)
        } else {
            0.0
        };
        gain * (1.0 + bonus)
    };
    let best = scores.iter().fold(None::<&FrontierScore>, |b, s| match b {
        Some(b) if utility(b) >= utility(s) => Some(b),
        _ => Some(s),
    });
    match best {
        Some(b) => {
            let choice = if b.semantic_mean > 0.0
                && b.semantic_mean >= config.keep_fraction * best_semantic
            {
                FrontierChoice::BestScore
            } else {
                FrontierChoice::GainFallback
            };
            frontier_target(frontiers, b.index, utility(b) as f32, choice)
        }
        None => ExploreTarget::NothingLeft,
    }
}

/// The weak-field choice over the scored frontiers (non-empty).
fn weak_field_target(
    frontiers: &[Frontier],
    scores: &[FrontierScore],
    config: &ScoringConfig,
) -> ExploreTarget {
    let chosen = match config.weak_field {
        WeakFieldChoice::Nearest => scores
            .iter()
            .fold(None::<&FrontierScore>, |n, s| match n {
                Some(n) if n.travel_distance_m <= s.travel_distance_m => Some(n),
                _ => Some(s),
            })
            .map(|s| (s.index, s.score, FrontierChoice::NearestFallback)),
        WeakFieldChoice::InformationGain => {
            let gain = |s: &FrontierScore| {
                frontiers[s.index].size_m
                    / (1.0 + s.travel_distance_m / config.gain_distance_scale_m.max(1e-6))
            };
            scores
                .iter()
                .fold(None::<&FrontierScore>, |b, s| match b {
                    Some(b) if gain(b) >= gain(s) => Some(b),
                    _ => Some(s),
                })
                .map(|s| (s.index, s.score, FrontierChoice::GainFallback))
        }
    };
    match chosen {
        Some((i, score, choice)) => frontier_target(frontiers, i, score, choice),
        None => ExploreTarget::NothingLeft,
    }
}

fn frontier_target(
    frontiers: &[Frontier],
    index: usize,
    score: f32,
    choice: FrontierChoice,
) -> ExploreTarget {
    let f = &frontiers[index];
    ExploreTarget::Frontier {
        index,
        waypoint: f.waypoint,
        waypoint_m: f.waypoint_m,
        score,
        choice,
    }
}

/// The centroid of the highest-response region of S, snapped to a reachable cell.
pub fn semantic_peak_target(
    grid: &OccupancyGrid,
    field: &SemanticField,
    robot_distance: &DistanceField,
    config: &ScoringConfig,
) -> ExploreTarget {
    let Some((peak_cell, peak)) = field.peak() else {
        return ExploreTarget::NothingLeft;
    };
    if field.dimensions() != Some((grid.width(), grid.height())) {
        return ExploreTarget::NothingLeft;
    }
    let (w, h) = (grid.width() as usize, grid.height() as usize);
    let threshold = peak * config.peak_region_fraction.clamp(0.0, 1.0);
    let values = field.values();
    let mut seen = vec![false; w * h];
    let (mut sx, mut sy, mut sw) = (0f64, 0f64, 0f64);
    flood_fill_8(
        w,
        h,
        grid.index(peak_cell),
        &mut seen,
        |j| values[j] >= threshold && values[j] > 0.0,
        |i| {
            let v = f64::from(values[i]);
            let (x, y) = grid.cell_center_m(grid.cell_at(i));
            sx += v * x;
            sy += v * y;
            sw += v;
        },
    );
    let centroid = (sx / sw, sy / sw);
    let r = (config.peak_snap_radius_m / grid.resolution_m()).ceil() as i64;
    let Some(centre) = grid.world_to_cell(centroid.0, centroid.1) else {
        return ExploreTarget::NothingLeft;
    };
    let mut best: Option<(CellIndex, f64)> = None;
    for dr in -r..=r {
        for dc in -r..=r {
            let (c, rr) = (i64::from(centre.col) + dc, i64::from(centre.row) + dr);
            if c < 0 || rr < 0 || c >= w as i64 || rr >= h as i64 || dc * dc + dr * dr > r * r {
                continue;
            }
            let cell = CellIndex::new(c as u32, rr as u32);
            if !robot_distance.is_reachable(cell) {
                continue;
            }
            let d2 = (dc * dc + dr * dr) as f64;
            if best.is_none_or(|(_, bd)| d2 < bd) {
                best = Some((cell, d2));
            }
        }
    }
    match best {
        Some((cell, _)) => ExploreTarget::SemanticPeak {
            cell,
            position_m: grid.cell_center_m(cell),
            peak_value: peak,
        },
        None => ExploreTarget::NothingLeft,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::field::{FieldConfig, FieldSource};
    use crate::frontier::{FrontierConfig, extract_frontiers};
    use crate::geodesic::geodesic_from;
    use crate::graph::NodeId;
    use crate::grid::{CellRect, CellState, UnknownCells};

    #[test]
    fn retained_frontiers_keep_their_scores_renumbered_and_lists_that_disagree_are_inconsistent() {
        let frontier = |x: f64| Frontier {
            cells: vec![CellIndex::new(0, 0)],
            size_m: 1.0,
            centroid_m: (x, 0.0),
            waypoint: CellIndex::new(0, 0),
            waypoint_m: (x, 0.0),
            travel_distance_m: x,
        };
        let score = |index: usize, u: f32| FrontierScore {
            index,
            semantic_mean: u,
            travel_distance_m: 0.0,
            score: u,
        };
        let scored = ScoredFrontiers {
            frontiers: vec![frontier(1.0), frontier(2.0), frontier(3.0)],
            scores: vec![score(0, 0.1), score(1, 0.2), score(2, 0.3)],
        };
        assert!(scored.is_consistent());
        let kept = scored.clone().retain(|f| f.waypoint_m.0 != 2.0);
        assert!(kept.is_consistent());
        assert_eq!(kept.frontiers.len(), 2);
        assert_eq!(
            kept.scores
                .iter()
                .map(|s| (s.index, s.score))
                .collect::<Vec<_>>(),
            [(0, 0.1), (1, 0.3)]
        );
        let mut short = scored.clone();
        short.scores.pop();
        assert!(!short.is_consistent(), "a score missing");
        let mut misnamed = scored;
        misnamed.scores[1].index = 7;
        assert!(!misnamed.is_consistent(), "a score naming another frontier");
    }
    /// A 10 m × 4 m known strip with unknown on both ends; the robot in the middle.
    fn strip() -> OccupancyGrid {
        let mut g = OccupancyGrid::new(0.0, 0.0, 0.05, 240, 80).unwrap();
        g.fill_rect(
            CellRect {
                col0: 20,
                row0: 0,
                col1: 220,
                row1: 80,
            },
            CellState::Free,
        );
        g
    }

    fn setup(
        sources: &[FieldSource],
    ) -> (
        OccupancyGrid,
        TraversableMask,
        DistanceField,
        Vec<Frontier>,
        SemanticField,
    ) {
        let g = strip();
        let m = g.traversable(0.18, UnknownCells::Blocked);
        let d = geodesic_from(&m, g.world_to_cell(4.0, 2.0).unwrap());
        let f = extract_frontiers(&g, &m, &d, &FrontierConfig::default());
        let mut field = SemanticField::new(FieldConfig::default());
        field.rebuild(&g, sources);
        (g, m, d, f, field)
    }

    #[test]
    fn semantic_frontier_beats_nearer_one() {
        let relevant = FieldSource {
            id: NodeId(0),
            x_m: 10.5,
            y_m: 2.0,
            relevance: 0.4,
        };
        let (g, m, d, f, field) = setup(&[relevant]);
        assert_eq!(f.len(), 2);
        let (scores, target) =
            choose_explore_target(&g, &field, &m, &d, &f, &ScoringConfig::default());
        assert!(scores[1].score > scores[0].score);
        assert!(
            f[0].travel_distance_m < f[1].travel_distance_m,
            "left frontier is nearer"
        );
        match target {
            ExploreTarget::Frontier { index, choice, .. } => {
                assert_eq!((index, choice), (1, FrontierChoice::BestScore));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn gain_bonus_ranks_by_information_gain_until_the_field_peaks() {
        let config = ScoringConfig {
            gain_bonus: 3.0,
            ..ScoringConfig::default()
        };
        // A flat field: the nearer of two equal openings.
        let (g, m, d, f, field) = setup(&[]);
        let (_, target) = choose_explore_target(&g, &field, &m, &d, &f, &config);
        assert!(matches!(
            target,
            ExploreTarget::Frontier {
                index: 0,
                choice: FrontierChoice::GainFallback,
                ..
            }
        ));
        // A relevant object by the far opening: its bonus outweighs the distance.
        let relevant = FieldSource {
            id: NodeId(0),
            x_m: 10.5,
            y_m: 2.0,
            relevance: 0.4,
        };
        let (g, m, d, f, field) = setup(&[relevant]);
        let (_, target) = choose_explore_target(&g, &field, &m, &d, &f, &config);
        assert!(matches!(
            target,
            ExploreTarget::Frontier {
                index: 1,
                choice: FrontierChoice::BestScore,
                ..
            }
        ));
    }

    #[test]
    fn weak_field_falls_back_to_nearest_frontier() {
        let (g, m, d, f, field) = setup(&[]);
        let (_, target) = choose_explore_target(&g, &field, &m, &d, &f, &ScoringConfig::default());
        match target {
            ExploreTarget::Frontier { index, choice, .. } => {
                assert_eq!((index, choice), (0, FrontierChoice::NearestFallback));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn no_frontier_goes_to_peak_else_nothing_left() {
        let relevant = FieldSource {
            id: NodeId(0),
            x_m: 8.0,
            y_m: 2.0,
            relevance: 0.4,
        };
        let (g, m, d, _, field) = setup(&[relevant]);
        let (_, target) = choose_explore_target(&g, &field, &m, &d, &[], &ScoringConfig::default());
        match target {
            ExploreTarget::SemanticPeak { position_m, .. } => {
                assert!(
                    (position_m.0 - 8.0).abs() < 0.2 && (position_m.1 - 2.0).abs() < 0.2,
                    "{position_m:?}"
                );
            }
            other => panic!("{other:?}"),
        }
        let (g, m, d, _, field) = setup(&[]);
        let (_, target) = choose_explore_target(&g, &field, &m, &d, &[], &ScoringConfig::default());
        assert_eq!(target, ExploreTarget::NothingLeft);
    }
}
