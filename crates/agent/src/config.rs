//! [`AgentConfig`]: every tunable of the CGFM-Nav loop in one place; defaults follow
//! docs/design.md (algorithm defaults) and the tuning recorded in docs/agent.md.

use cgfm_core::field::FieldConfig;
use cgfm_core::frontier::FrontierConfig;
use cgfm_core::graph::{GeometricMerge, GraphConfig, PartMerge};
use cgfm_core::mapping::DepthMapConfig;
use cgfm_core::planner::FollowerConfig;
use cgfm_core::scoring::ScoringConfig;

use crate::approach::{ImageViewConfig, StopCellConfig};
use crate::facts::FactWeights;
use crate::prune::PruneConfig;

/// Everything tunable in the loop.
/// Stepping onto the stop cell after a yes ([`AgentConfig::settle`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettleConfig {
    /// Close enough to the cell: stop.
    pub within_m: f64,
    /// Turns and steps at most.
    pub max_actions: u32,
    /// The base's forward step (GOAT: 0.25 m): a step is taken only if it lands nearer.
    pub forward_step_m: f64,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self {
            within_m: 0.12,
            max_actions: 8,
            forward_step_m: 0.25,
        }
    }
}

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
    /// The robot's cell may sit in the inflated margin: snap to a passable cell this close,
    /// then in steps of the same size up to `max_snap_radius_m`.
    pub snap_radius_m: f64,
    pub max_snap_radius_m: f64,
    /// Decisions in a row that find nothing to do (each a turn in place) before the
    /// subtask ends; `None`: turn until the step budget runs out.
    pub max_idle_turns: Option<u32>,
    /// Approach cells lie within this distance of the object's footprint.
    pub object_standoff_m: f64,
    /// A further verification viewpoint is at least this far from the earlier ones.
    pub viewpoint_separation_m: f64,
    /// Viewpoints per candidate before an unconfirmed one is rejected.
    pub max_viewpoints: u32,
    /// Verification also weighs this view's detections whose centre lies within the
    /// candidate's box grown by this margin, not only those merged into the node;
    /// `None`: only the node's own.
    pub verify_margin_m: Option<f64>,
    /// A category candidate that the view from its stop cell does not show, because
    /// the whole box lies below the camera's vertical field of view from there (a mug
    /// on a nightstand 0.8 m away, seen from 1.31 m), is accepted on the graph's
    /// evidence instead of counting as not seen: the camera cannot look down, and the
    /// benchmark's viewpoints include such cells. Needs `stop` (its camera model).
    pub trust_below_view: bool,
    /// After a yes, step onto the stop cell before stopping (`None`: stop where the
    /// verification was).
    pub settle: Option<SettleConfig>,
    /// An exploration target counts as reached this close.
    pub waypoint_reached_m: f64,
    /// A candidate's stop cell counts as reached this close (the benchmark's success
    /// radius around a viewpoint is 0.25 m, so arriving 0.3 m off a good cell misses).
    pub approach_reached_m: f64,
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
    /// Heading error within which a frontier looked at on arrival counts as ahead.
    pub look_at_tolerance_rad: f64,
    /// Mode changes allowed in one frame (e.g. arrive → verify → decide → explore);
    /// past them the frame's action is a turn.
    pub mode_changes_per_frame: u32,
    /// Forward moves in a row that did not move the robot before an exploration target
    /// is given up.
    pub explore_blocked_moves: u32,
    /// The same for an approach to a candidate (the node is then unreachable).
    pub approach_blocked_moves: u32,
    /// A route (exploration or approach) that has not brought the robot
    /// `stall_progress_m` closer to its destination for this many frames is given up
    /// (`None`: never).
    pub stall_frames: Option<u32>,
    pub stall_progress_m: f64,
    /// Moving this far from where the last progress was made counts as progress too (a
    /// detour), so only back-and-forth on the spot stalls.
    pub stall_roam_m: f64,
    /// Stop cells by visibility (a reachable cell near the footprint that sees the
    /// object); `None`: the nearest cell within `object_standoff_m`.
    pub stop: Option<StopCellConfig>,
    /// Image goals stop where a stored view of the candidate looked like the picture,
    /// when one did (`None`: the stop-cell rule only).
    pub image_views: Option<ImageViewConfig>,
    /// Language and image goals match nodes by structured facts (category, attributes,
    /// support, neighbours); `None`: by the text embedding of the node in context.
    pub facts: Option<FactWeights>,
    /// Nodes in plain view and not detected count misses; enough misses remove them
    /// (false positives, starved duplicates; `crate::prune`). `None`: nodes stay.
    pub prune: Option<PruneConfig>,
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
            // Confused labels become votes, and boxes are padded in association: with
            // neither, a house's graph held about 7 nodes per object seen (tuning notes
            // in docs/agent.md). Parts of one object merge, also across a gap of up to
            // 0.15 m with no free floor in it (tenth round).
            graph: GraphConfig {
                geometric_merge: Some(GeometricMerge::default()),
                association_margin_m: 0.1,
                part_merge: Some(PartMerge::default()),
                ..GraphConfig::default()
            },
            // Nodes radiate by room context too (w_c = 1): direct MiniLM similarity
            // barely tells a goal's room apart (docs/agent.md, tuning). K_s = 1: a cell
            // holds its strongest source, not the sum of three, so a cluster of weakly
            // related objects does not light a room as much as one related object
            // (docs/agent.md, fifth round).
            field: FieldConfig {
                context_weight: 1.0,
                top_k: 1,
                ..FieldConfig::default()
            },
            frontier: FrontierConfig::default(),
            // Frontiers by information gain with the field as a bonus (κ = 2): the
            // paper's U(f|q) with a nearest-frontier fallback explored worse than the
            // field-free size/distance rule. The bonus is full at S̄ = 0.1 and scales
            // down below it, so a weak field leaves the choice to information gain
            // instead of tripling its best frontier (docs/agent.md, fifth round).
            scoring: ScoringConfig {
                gain_bonus: 2.0,
                gain_reference: 0.1,
                ..ScoringConfig::default()
            },
            // A robot wedged in the inflated margin drives out of it first.
            follower: FollowerConfig {
                start_snap_radius_m: 0.4,
                ..FollowerConfig::default()
            },
            snap_radius_m: 0.4,
            max_snap_radius_m: 1.2,
            max_idle_turns: Some(12),
            object_standoff_m: 0.7,
            viewpoint_separation_m: 0.8,
            max_viewpoints: 2,
            verify_margin_m: None,
            trust_below_view: false,
            settle: None,
            waypoint_reached_m: 0.3,
            approach_reached_m: 0.3,
            redecide_every: 10,
            max_approach_actions: 150,
            max_face_turns: 6,
            face_tolerance_rad: 16f64.to_radians(),
            initial_spin_turns: 12,
            visited_radius_m: 0.6,
            look_at_tolerance_rad: 0.3,
            mode_changes_per_frame: 4,
            explore_blocked_moves: 2,
            // Tuned on 100–199 (docs/agent.md, third round): 25 gives up too early;
            // 40 with the 1 m roam rule cuts budget failures and keeps detours.
            stall_frames: Some(40),
            stall_progress_m: 0.25,
            stall_roam_m: 1.0,
            approach_blocked_moves: 3,
            stop: Some(StopCellConfig::default()),
            image_views: None,
            facts: Some(FactWeights::default()),
            // With part merge, misses and single sightings the graph holds about one
            // node per object (docs/agent.md).
            prune: Some(PruneConfig::default()),
        }
    }
}

impl AgentConfig {
    /// The tunables [`AgentConfig::set`] accepts, with what each takes.
    pub const TUNABLES: &'static [(&'static str, &'static str)] = &[
        ("stop", "on|off: stop cells by visibility"),
        (
            "image-views",
            "on|off: image goals stop where a stored view looked like the picture",
        ),
        (
            "image-view-iou",
            "image views: least box overlap with the picture's (IoU, relative boxes)",
        ),
        (
            "image-view-gap-m",
            "image views: the view's camera at most this far from the footprint",
        ),
        (
            "prune",
            "on|off: nodes in view and not detected are removed after enough misses",
        ),
        ("prune-min-misses", "misses before a node can go"),
        (
            "part-merge",
            "on|off: nodes of one label whose boxes overlap merge into one",
        ),
        (
            "part-gap-m",
            "part merge: same-label boxes at most this far apart with no free floor between merge (0: off)",
        ),
        (
            "part-gap-union",
            "on|off: a part merged across a gap grows the box to the union",
        ),
        (
            "part-gap-ratio",
            "part merge: …and the gap at most this share of the boxes' longest side",
        ),
        ("prune-ratio", "…and more misses than this per observation"),
        (
            "prune-min-px",
            "a node in view covers at least this many pixels",
        ),
        (
            "prune-single-frames",
            "N|off: a node detected once goes after N frames without a second detection",
        ),
        (
            "facts",
            "on|off: structured fact matching for language and image goals",
        ),
        (
            "geometric-merge",
            "on|off: confused labels on the same box become votes",
        ),
        (
            "association-margin-m",
            "metres: boxes grow by this in the association test",
        ),
        ("min-overlap", "association overlap gate"),
        (
            "gain-bonus",
            "κ: frontiers by information gain × (1 + κ S̄/max S̄); 0 off",
        ),
        (
            "gain-reference",
            "S̄ at which the gain bonus is full (κ·min(1, S̄/ref)); 0: relative to the best",
        ),
        (
            "stop-vfov-margin-deg",
            "stop cells: sample points count in view this far inside the vertical FOV",
        ),
        (
            "stop-min-samples",
            "stop cells: sample points (of nine) in view",
        ),
        (
            "stop-max-gap-m",
            "stop cells: at most this far from the footprint",
        ),
        (
            "stall-frames",
            "a route not 0.25 m closer to its destination for this many frames is given up (0: never)",
        ),
        (
            "stall-roam-m",
            "stall watchdog: moving this far from the last progress counts as progress",
        ),
        (
            "approach-reached-m",
            "an approach ends this close to the candidate's stop cell",
        ),
        (
            "goal-tolerance-m",
            "a route ends this close to its destination",
        ),
        (
            "trust-below-view",
            "a category candidate below the camera's view from its stop cell is accepted (on/off)",
        ),
        (
            "settle",
            "on|off: after a yes, step onto the stop cell before stopping",
        ),
        ("settle-within-m", "settle: close enough to the stop cell"),
        (
            "skip-visible-waypoints",
            "route following heads for the farthest waypoint in view (on/off)",
        ),
        (
            "heading-tolerance-deg",
            "route following turns only past this heading error (15: half a turn step)",
        ),
        (
            "stop-objects-occlude",
            "on|off: stop cells: known objects' boxes hide sample points behind them (3-D)",
        ),
        (
            "stop-around",
            "stop cells: of 8 points a step around, how many must see the object (0: off)",
        ),
        (
            "stop-seen-m",
            "stop cells: take first a cell this close to where the node was detected from (0: off)",
        ),
        (
            "facts-touching",
            "on|off: facts: a node's neighbours are only objects next to, on or in it",
        ),
        (
            "facts-near-missing",
            "facts: each named neighbour missing while others match scales the match by this",
        ),
        (
            "facts-image-support",
            "on|off: facts: an image goal stands on the larger object under it in the picture",
        ),
        (
            "facts-image",
            "on|off: image goals matched by facts too (with facts on)",
        ),
        (
            "verify-margin-m",
            "metres|off: detections on the candidate's box count in verification",
        ),
        (
            "union-extent",
            "on|off: a merged detection grows the node's box to cover both",
        ),
        (
            "start-snap-m",
            "metres: the planner leaves the inflated margin within this",
        ),
        (
            "max-snap-m",
            "metres: the robot snaps onto the mask within this",
        ),
        (
            "idle-turns",
            "N|off: idle decisions in a row before the subtask ends",
        ),
        (
            "redecide-every",
            "actions between re-decisions while exploring",
        ),
        (
            "max-viewpoints",
            "viewpoints tried on a candidate before it is rejected",
        ),
        (
            "gate-sd",
            "the field steers only above this sd of frontier S̄",
        ),
        ("gate-ratio", "…and above this max/mean ratio"),
        (
            "keep-fraction",
            "frontiers within this fraction of the best S̄ compete on U",
        ),
        (
            "weak-field",
            "nearest|gain: the choice when the field is weak",
        ),
        ("distance-scale-m", "D of U(f|q)"),
        (
            "gain-distance-scale-m",
            "distance scale of the information-gain fallback",
        ),
        ("confidence", "the confidence threshold on U(f|q)"),
        ("lambda-m", "the field's decay length"),
        ("cutoff-m", "the field's cutoff radius R"),
        ("top-k", "K_s"),
        (
            "max-crop-bytes",
            "bytes of image crops the graph keeps; 0 unbounded",
        ),
        (
            "context-weight",
            "w_c: the field's room-context relevance; 0 off",
        ),
        ("context-temperature", "T of the softmax over room words"),
        (
            "context-floor",
            "β: room-context similarity below this adds nothing",
        ),
    ];

    /// Sets one tunable by name (see [`AgentConfig::TUNABLES`]), e.g. for tuning runs
    /// (`cgfm eval --tune gate-sd=0.01`).
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), String> {
        let on_off = |v: &str| match v {
            "on" | "true" | "1" => Ok(true),
            "off" | "false" | "0" => Ok(false),
            _ => Err(format!("{key}: expected on or off, got '{value}'")),
        };
        let number = |v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{key}: expected a number, got '{value}'"))
        };
        let count = |v: &str| {
            v.parse::<u32>()
                .map_err(|_| format!("{key}: expected a whole number, got '{value}'"))
        };
        match key {
            "stop" => self.stop = on_off(value)?.then(StopCellConfig::default),
            "image-views" => self.image_views = on_off(value)?.then(ImageViewConfig::default),
            "image-view-iou" | "image-view-gap-m" => {
                let views = self
                    .image_views
                    .get_or_insert_with(ImageViewConfig::default);
                match key {
                    "image-view-iou" => views.min_iou = number(value)?,
                    _ => views.max_gap_m = number(value)?,
                }
            }
            "prune" => self.prune = on_off(value)?.then(PruneConfig::default),
            "part-merge" => {
                self.graph.part_merge = on_off(value)?.then(cgfm_core::graph::PartMerge::default)
            }
            "part-gap-m" | "part-gap-ratio" | "part-gap-union" => {
                let merge = self
                    .graph
                    .part_merge
                    .get_or_insert_with(cgfm_core::graph::PartMerge::default);
                match key {
                    "part-gap-m" => merge.max_gap_m = number(value)?,
                    "part-gap-union" => merge.gap_union = on_off(value)?,
                    _ => merge.gap_ratio = number(value)?,
                }
            }
            "prune-single-frames" => {
                let prune = self.prune.get_or_insert_with(PruneConfig::default);
                prune.single_sighting_frames = match value {
                    "off" => None,
                    v => Some(u64::from(count(v)?)),
                }
            }
            "prune-min-misses" | "prune-ratio" | "prune-min-px" => {
                let prune = self.prune.get_or_insert_with(PruneConfig::default);
                match key {
                    "prune-min-misses" => prune.min_misses = count(value)?,
                    "prune-ratio" => prune.misses_per_observation = number(value)?,
                    _ => prune.min_expected_px = number(value)?,
                }
            }
            "facts" => self.facts = on_off(value)?.then(FactWeights::default),
            "geometric-merge" => {
                self.graph.geometric_merge =
                    on_off(value)?.then(cgfm_core::graph::GeometricMerge::default)
            }
            "association-margin-m" => self.graph.association_margin_m = number(value)?,
            "min-overlap" => self.graph.min_overlap = number(value)?,
            "gain-bonus" => self.scoring.gain_bonus = number(value)? as f32,
            "gain-reference" => self.scoring.gain_reference = number(value)? as f32,
            "stop-vfov-margin-deg"
            | "stop-min-samples"
            | "stop-max-gap-m"
            | "stop-around"
            | "stop-seen-m"
            | "stop-objects-occlude" => {
                let stop = self.stop.get_or_insert_with(StopCellConfig::default);
                match key {
                    "stop-vfov-margin-deg" => stop.vfov_margin_rad = number(value)?.to_radians(),
                    "stop-min-samples" => stop.min_visible_samples = count(value)? as usize,
                    "stop-around" => stop.min_visible_around = count(value)? as usize,
                    "stop-objects-occlude" => stop.objects_occlude = on_off(value)?,
                    "stop-seen-m" => stop.seen_snap_m = number(value)?,
                    _ => stop.max_gap_m = number(value)?,
                }
            }
            "facts-touching" => {
                let on = on_off(value)?;
                if let Some(f) = self.facts.as_mut() {
                    f.touching_only = on;
                }
            }
            "facts-near-missing" => {
                let v = number(value)? as f32;
                if let Some(f) = self.facts.as_mut() {
                    f.near_missing = v;
                }
            }
            "facts-image" => {
                let on = on_off(value)?;
                if let Some(f) = self.facts.as_mut() {
                    f.for_image_goals = on;
                }
            }
            "facts-image-support" => {
                let on = on_off(value)?;
                if let Some(f) = self.facts.as_mut() {
                    f.image_support = on;
                }
            }
            "verify-margin-m" => {
                self.verify_margin_m = match value {
                    "off" => None,
                    v => Some(number(v)?),
                }
            }
            "union-extent" => self.graph.union_extent = on_off(value)?,
            "start-snap-m" => self.follower.start_snap_radius_m = number(value)?,
            "goal-tolerance-m" => self.follower.goal_tolerance_m = number(value)?,
            "skip-visible-waypoints" => self.follower.skip_visible_waypoints = on_off(value)?,
            "trust-below-view" => self.trust_below_view = on_off(value)?,
            "settle" => self.settle = on_off(value)?.then(SettleConfig::default),
            "settle-within-m" => {
                self.settle
                    .get_or_insert_with(SettleConfig::default)
                    .within_m = number(value)?;
            }
            "approach-reached-m" => self.approach_reached_m = number(value)?,
            "stall-roam-m" => self.stall_roam_m = number(value)?,
            "stall-frames" => {
                let n = count(value)?;
                self.stall_frames = (n > 0).then_some(n);
            }
            "heading-tolerance-deg" => {
                self.follower.heading_tolerance_rad = number(value)?.to_radians();
            }
            "max-snap-m" => self.max_snap_radius_m = number(value)?,
            "idle-turns" => {
                self.max_idle_turns = match value {
                    "off" => None,
                    v => Some(count(v)?),
                }
            }
            "redecide-every" => self.redecide_every = count(value)?,
            "max-viewpoints" => self.max_viewpoints = count(value)?,
            "gate-sd" => self.scoring.gate_min_sd = number(value)? as f32,
            "gate-ratio" => self.scoring.gate_min_ratio = number(value)? as f32,
            "keep-fraction" => self.scoring.keep_fraction = number(value)? as f32,
            "weak-field" => {
                self.scoring.weak_field = match value {
                    "nearest" => cgfm_core::scoring::WeakFieldChoice::Nearest,
                    "gain" => cgfm_core::scoring::WeakFieldChoice::InformationGain,
                    _ => return Err(format!("{key}: expected nearest or gain, got '{value}'")),
                }
            }
            "distance-scale-m" => self.scoring.distance_scale_m = number(value)?,
            "gain-distance-scale-m" => self.scoring.gain_distance_scale_m = number(value)?,
            "confidence" => self.scoring.confidence_threshold = number(value)? as f32,
            "lambda-m" => self.field.decay_length_m = number(value)?,
            "cutoff-m" => self.field.cutoff_radius_m = number(value)?,
            "top-k" => self.field.top_k = count(value)? as usize,
            "max-crop-bytes" => {
                self.graph.max_crop_bytes = value
                    .parse::<usize>()
                    .map_err(|_| format!("{key}: expected a whole number, got '{value}'"))?
            }
            "context-weight" => self.field.context_weight = number(value)? as f32,
            "context-temperature" => self.field.context_temperature = number(value)? as f32,
            "context-floor" => self.field.context_floor = number(value)? as f32,
            _ => {
                let known: Vec<&str> = Self::TUNABLES.iter().map(|(k, _)| *k).collect();
                return Err(format!(
                    "unknown tunable '{key}' (known: {})",
                    known.join(", ")
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listed_tunable_can_be_set_and_bad_values_are_named() {
        let mut config = AgentConfig::default();
        for (key, _) in AgentConfig::TUNABLES {
            let value = match *key {
                "stop"
                | "stop-objects-occlude"
                | "image-views"
                | "facts"
                | "geometric-merge"
                | "union-extent"
                | "facts-image"
                | "facts-image-support"
                | "facts-touching"
                | "trust-below-view"
                | "settle"
                | "skip-visible-waypoints"
                | "prune"
                | "part-gap-union"
                | "part-merge" => "on",
                "weak-field" => "gain",
                "idle-turns"
                | "redecide-every"
                | "max-viewpoints"
                | "top-k"
                | "max-crop-bytes"
                | "prune-min-misses"
                | "prune-single-frames"
                | "stop-min-samples"
                | "stall-frames"
                | "stop-around" => "3",
                _ => "0.5",
            };
            config.set(key, value).expect(key);
        }
        assert!(config.stop.is_some() && config.facts.is_some());
        assert_eq!(config.field.top_k, 3);
        assert_eq!(config.settle.map(|s| s.within_m), Some(0.5));
        let err = config.set("gate-sd", "lots").expect_err("not a number");
        assert!(err.contains("gate-sd") && err.contains("lots"), "{err}");
        let err = config.set("no-such-knob", "1").expect_err("unknown");
        assert!(
            err.contains("unknown tunable") && err.contains("gate-sd"),
            "{err}"
        );
    }
}
