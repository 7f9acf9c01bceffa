//! GOAT-Bench's metrics, exactly: a subtask succeeds iff the agent called `subtask_stop`
//! and its geodesic distance to the nearest viewpoint of the goal is < 0.25 m;
//! SPL = S · l / max(l, p) with l the shortest geodesic distance from the subtask's start
//! to the nearest viewpoint and p the path actually walked. Running out of the step
//! budget is a failure. Reported overall and per modality.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::episode::Modality;

/// GOAT-Bench's success radius.
pub const SUCCESS_DISTANCE_M: f64 = 0.25;

/// How one subtask ended, as the simulator recorded it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubtaskRecord {
    pub episode_id: String,
    pub subtask_index: usize,
    pub modality: Modality,
    /// Whether the agent ended the subtask with `subtask_stop` (false: budget exhausted).
    pub called_stop: bool,
    pub steps: u32,
    /// p: length of the path the body actually travelled.
    pub path_length_m: f64,
    /// l: shortest geodesic distance from the subtask's start to the nearest viewpoint.
    pub shortest_path_m: f64,
    /// Geodesic distance from where the agent ended to the nearest viewpoint (`None`:
    /// unreachable).
    pub final_distance_m: Option<f64>,
}

/// Success and SPL of one subtask.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubtaskScore {
    pub success: bool,
    pub spl: f64,
}

/// Scores one subtask.
pub fn score_subtask(record: &SubtaskRecord) -> SubtaskScore {
    let success = record.called_stop
        && record
            .final_distance_m
            .is_some_and(|d| d < SUCCESS_DISTANCE_M);
    let s = if success { 1.0 } else { 0.0 };
    let l = record.shortest_path_m.max(0.0);
    let p = record.path_length_m.max(0.0);
    let denominator = l.max(p);
    // Starting on a viewpoint and stopping without moving is a perfect subtask.
    let spl = if denominator > 0.0 {
        s * l / denominator
    } else {
        s
    };
    SubtaskScore { success, spl }
}

/// Success rate and SPL over a set of subtasks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rates {
    pub subtasks: usize,
    pub success_rate: f64,
    pub spl: f64,
}

/// Overall and per-modality rates.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsSummary {
    pub overall: Rates,
    /// Keyed by GOAT's modality names: "object", "description", "image".
    pub per_modality: BTreeMap<String, Rates>,
}

fn rates<'a>(records: impl Iterator<Item = &'a SubtaskRecord>) -> Rates {
    let (mut n, mut successes, mut spl) = (0usize, 0usize, 0.0);
    for r in records {
        let score = score_subtask(r);
        n += 1;
        successes += usize::from(score.success);
        spl += score.spl;
    }
    if n == 0 {
        return Rates::default();
    }
    Rates {
        subtasks: n,
        success_rate: successes as f64 / n as f64,
        spl: spl / n as f64,
    }
}

/// Summarises subtask records.
pub fn summarise(records: &[SubtaskRecord]) -> MetricsSummary {
    let mut per_modality = BTreeMap::new();
    for modality in [Modality::Object, Modality::Description, Modality::Image] {
        let r = rates(records.iter().filter(|r| r.modality == modality));
        if r.subtasks > 0 {
            per_modality.insert(modality.as_str().to_owned(), r);
        }
    }
    MetricsSummary {
        overall: rates(records.iter()),
        per_modality,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::{Action, AgentBody, AgentPose, BodyConfig};
    use crate::navgrid::NavGrid;
    use crate::scene::{OrientedBox, Room, SCENE_FORMAT_VERSION, Scene, Wall};

    fn open_room() -> Scene {
        let wall = |x: f64, y: f64, sx: f64, sy: f64| Wall {
            shape: OrientedBox::resting(x, y, 0.0, [sx, sy, 2.5], 0.0),
            colour: "white".into(),
        };
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "open".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![Room {
                name: "hall".into(),
                kind: "hallway".into(),
                min_m: [0.0, 0.0],
                max_m: [10.0, 4.0],
                floor_colour: "tan".into(),
            }],
            walls: vec![
                wall(5.0, 0.0, 10.1, 0.1),
                wall(5.0, 4.0, 10.1, 0.1),
                wall(0.0, 2.0, 0.1, 4.1),
                wall(10.0, 2.0, 0.1, 4.1),
            ],
            doors: vec![],
            objects: vec![],
            structure_meshes: vec![],
        }
    }

    /// Walks a hand-made action sequence and returns the record the simulator would keep.
    fn walk(
        nav: &NavGrid,
        viewpoint: [f64; 2],
        start: AgentPose,
        actions: &[Action],
    ) -> SubtaskRecord {
        let body = AgentBody::new(&open_room(), BodyConfig::default());
        let goal = nav.distance_to(&[viewpoint]);
        let shortest = nav
            .geodesic_m(&goal, [start.x_m, start.y_m])
            .expect("reachable");
        let mut pose = start;
        let mut path = 0.0;
        let mut called_stop = false;
        for &a in actions {
            if a == Action::Stop {
                called_stop = true;
                break;
            }
            let out = body.step(pose, a);
            path += out.travelled_m;
            pose = out.pose;
        }
        SubtaskRecord {
            episode_id: "e".into(),
            subtask_index: 0,
            modality: Modality::Object,
            called_stop,
            steps: actions.len() as u32,
            path_length_m: path,
            shortest_path_m: shortest,
            final_distance_m: nav.geodesic_m(&goal, [pose.x_m, pose.y_m]),
        }
    }

    fn fixture() -> (NavGrid, [f64; 2]) {
        let nav = NavGrid::build(&open_room(), &BodyConfig::default()).expect("grid");
        let vp = nav.cell_centre(nav.cell_of([6.0, 2.0]).expect("cell"));
        (nav, vp)
    }

    #[test]
    fn success_at_0_24_and_failure_at_0_26() {
        let (nav, vp) = fixture();
        let forward = [Action::MoveForward; 8];
        // Start 2.24 m west of the viewpoint: 8 steps of 0.25 m end 0.24 m short.
        let start = AgentPose {
            x_m: vp[0] - 2.24,
            y_m: vp[1],
            yaw_rad: 0.0,
        };
        let mut actions = forward.to_vec();
        actions.push(Action::Stop);
        let r = walk(&nav, vp, start, &actions);
        assert!((r.final_distance_m.expect("reachable") - 0.24).abs() < 1e-9);
        let score = score_subtask(&r);
        assert!(score.success);
        // l = 2.24, p = 2.0: SPL = 2.24 / max(2.24, 2.0) = 1.
        assert!((score.spl - 1.0).abs() < 1e-9, "{}", score.spl);

        let start = AgentPose {
            x_m: vp[0] - 2.26,
            y_m: vp[1],
            yaw_rad: 0.0,
        };
        let r = walk(&nav, vp, start, &actions);
        assert!((r.final_distance_m.expect("reachable") - 0.26).abs() < 1e-9);
        let score = score_subtask(&r);
        assert!(!score.success);
        assert_eq!(score.spl, 0.0);
    }

    #[test]
    fn no_stop_means_failure_even_on_the_viewpoint() {
        let (nav, vp) = fixture();
        let start = AgentPose {
            x_m: vp[0] - 2.0,
            y_m: vp[1],
            yaw_rad: 0.0,
        };
        let r = walk(&nav, vp, start, &[Action::MoveForward; 8]);
        assert!(r.final_distance_m.expect("reachable") < 1e-9);
        assert!(!score_subtask(&r).success);
    }

    #[test]
    fn spl_of_a_detour() {
        let (nav, vp) = fixture();
        // 1 m east of the start at first, then back: l = 1.0, p = 1.0 + 2 · 0.5 = 2.0 → 0.5.
        let start = AgentPose {
            x_m: vp[0] - 1.0,
            y_m: vp[1],
            yaw_rad: std::f64::consts::PI,
        };
        let mut actions = vec![Action::MoveForward, Action::MoveForward];
        actions.extend([Action::TurnLeft; 6]);
        actions.extend([Action::MoveForward; 6]);
        actions.push(Action::Stop);
        let r = walk(&nav, vp, start, &actions);
        assert!((r.shortest_path_m - 1.0).abs() < 1e-9);
        assert!((r.path_length_m - 2.0).abs() < 1e-9);
        let score = score_subtask(&r);
        assert!(score.success);
        assert!((score.spl - 0.5).abs() < 1e-9, "{}", score.spl);
    }

    #[test]
    fn summary_per_modality() {
        let base = SubtaskRecord {
            episode_id: "e".into(),
            subtask_index: 0,
            modality: Modality::Object,
            called_stop: true,
            steps: 10,
            path_length_m: 4.0,
            shortest_path_m: 2.0,
            final_distance_m: Some(0.1),
        };
        let fail = SubtaskRecord {
            modality: Modality::Image,
            called_stop: false,
            ..base.clone()
        };
        let summary = summarise(&[base.clone(), fail]);
        assert_eq!(summary.overall.subtasks, 2);
        assert!((summary.overall.success_rate - 0.5).abs() < 1e-12);
        assert!((summary.overall.spl - 0.25).abs() < 1e-12);
        assert_eq!(summary.per_modality["object"].success_rate, 1.0);
        assert_eq!(summary.per_modality["image"].success_rate, 0.0);
        assert!(!summary.per_modality.contains_key("description"));
    }
}
