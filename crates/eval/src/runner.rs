//! Runs the agent on the embedded simulator, one lifelong episode at a time: the
//! evaluation harness behind `cgfm eval`. It is the only place that sees both sides; it
//! hands the agent only what a robot would have (frames, pose, detections, the goal) and
//! takes ground truth from the simulator solely for scoring and pictures.

use std::sync::Arc;

use cgfm_core::camera::t_world_camera;
use cgfm_core::detection::Detection;
use cgfm_core::graph::{GoalId, SceneGraph};
use cgfm_embed::TextEmbedder;
use cgfm_sim::body::Action as SimAction;
use cgfm_sim::episode::{Episode, Modality as SimModality, RenderedImageGoal};
use cgfm_sim::metrics::{SubtaskRecord, score_subtask};
use cgfm_sim::perception::{DetectorInput, SimulatedDetector};
use cgfm_sim::scene::{OrientedBox, Scene};
use cgfm_sim::{SimConfig, SimError, Simulator, StepEvent};
use nalgebra::{Isometry3, Point3, Vector3};

use cgfm_agent::memory::{DecisionRecord, DestinationKind, VisitOutcome};
use cgfm_agent::{
    Agent, AgentAction, AgentConfig, AgentError, AgentObservation, GoalSpec, Modality, Policy,
    Reasoner, RuleConfig, RuleReasoner,
};
use cgfm_picture::Canvas;
use cgfm_picture::map::{NodeMark, draw_marks, node_marks};

use crate::report::{EpisodeQuality, StopMiss, SubtaskKind, SubtaskOutcome};

/// What an evaluation run needs besides the episodes. The agent and rule settings are
/// those crates' defaults: the process graph's stages start from the same defaults, which
/// keeps a lock-step graph equal to the in-process run.
#[derive(Clone, Debug)]
pub struct RunConfig {
    pub sim: SimConfig,
    pub agent: AgentConfig,
    pub rule: RuleConfig,
}

impl Default for RunConfig {
    /// The simulator's camera at 160 × 120 (same 79° HFOV and 1.31 m height) with the
    /// detector's minimum mask scaled by the same factor (40 → 10 px, i.e. the same
    /// angular size): rendering dominates an evaluation and a quarter of the rays keeps
    /// 36 episodes × 3 policies within minutes on two cores.
    fn default() -> Self {
        let mut sim = SimConfig::default();
        sim.camera.width = 160;
        sim.camera.height = 120;
        sim.detector.min_mask_px = 10;
        Self {
            sim,
            agent: AgentConfig::default(),
            rule: RuleConfig::default(),
        }
    }
}

/// Why an episode could not be run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("scene: {0}")]
    Scene(#[from] cgfm_sim::SceneError),
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    #[error("agent: {0}")]
    Agent(#[from] AgentError),
    #[error("episode {episode}: subtask {subtask} has no goal the agent can be given")]
    NoGoal { episode: String, subtask: usize },
}

/// A finished subtask with, when requested, its picture and a short textual summary.
#[derive(Clone, Debug)]
pub struct SubtaskResult {
    pub outcome: SubtaskOutcome,
    pub picture: Option<Canvas>,
    /// Decision memory and verification notes, for the Markdown report.
    pub notes: Vec<String>,
}

pub fn modality_of(m: SimModality) -> Modality {
    match m {
        SimModality::Object => Modality::Category,
        SimModality::Description => Modality::Language,
        SimModality::Image => Modality::Image,
    }
}

pub fn sim_action(a: AgentAction) -> SimAction {
    match a {
        AgentAction::MoveForward => SimAction::MoveForward,
        AgentAction::TurnLeft => SimAction::TurnLeft,
        AgentAction::TurnRight => SimAction::TurnRight,
        AgentAction::Stop => SimAction::Stop,
    }
}

/// The image goal as the agent may know it: the goal picture is rendered from the
/// episode's goal camera and run through the same simulated detector as the agent's
/// frames. Only what a detector reports about the picture is kept (category, attributes,
/// score, box); the 3-D lift, which would reveal where the picture was taken, is erased.
pub fn image_goal_detections(
    scene: &Scene,
    episode: &Episode,
    subtask: usize,
    config: &SimConfig,
) -> Option<(Vec<Detection>, u32, u32)> {
    let task = episode.tasks.get(subtask)?;
    let goal = episode.goals.get(subtask)?.first()?;
    let view = goal.image_goals.get(task.image_index().unwrap_or(0))?;
    let RenderedImageGoal {
        camera,
        yaw_rad: yaw,
        image,
        labels,
    } = view.render(scene, config.camera.max_depth_m);
    let t = t_world_camera(
        view.position[0],
        view.position[1],
        yaw,
        view.camera_height_m,
    );
    let intrinsics = camera.intrinsics();
    let mut detector_config = config.detector.clone();
    // Its own stream, so goal pictures never shift the agent's detector noise.
    detector_config.seed = detector_config.seed ^ 0x1_6A7E_600A ^ subtask as u64;
    let mut detector = SimulatedDetector::new(scene, detector_config);
    let input = DetectorInput {
        frame_seq: 0,
        t_world_camera: &t,
        intrinsics: &intrinsics,
        image: &image,
        labels: &labels,
    };
    let detections = detector
        .detect(&input)
        .into_iter()
        .map(|mut d| {
            d.centroid_world = Point3::origin();
            d.extent_world_m = Vector3::zeros();
            d.view.t_world_camera = Isometry3::identity();
            d.view.crop = None;
            d
        })
        .collect();
    Some((detections, camera.width, camera.height))
}

/// The agent's form of the simulator's goal for `subtask` (image goals through the detector).
pub fn goal_for(
    scene: &Scene,
    episode: &Episode,
    subtask: usize,
    config: &SimConfig,
    goal: &cgfm_sim::GoalSpec,
) -> Option<GoalSpec> {
    Some(match goal {
        cgfm_sim::GoalSpec::Category(c) => GoalSpec::Category {
            category: c.clone(),
        },
        cgfm_sim::GoalSpec::Description(d) => GoalSpec::Language {
            description: d.clone(),
        },
        cgfm_sim::GoalSpec::Image(_) => {
            let (detections, width_px, height_px) =
                image_goal_detections(scene, episode, subtask, config)?;
            GoalSpec::Image {
                detections,
                width_px,
                height_px,
            }
        }
    })
}

/// A whole episode's results: each subtask's, and how well the final scene graph matches
/// the scene.
#[derive(Clone, Debug)]
pub struct EpisodeRun {
    pub subtasks: Vec<SubtaskResult>,
    pub quality: EpisodeQuality,
}

/// How far a node's centroid may lie from an object's box, on the floor and in height,
/// and still be taken as lying on that object. Nodes are fused from noisy depth: their
/// centroid is rarely inside a small object's box, but rarely 0.3 m off either.
pub const ON_OBJECT_TOLERANCE_M: f64 = 0.3;

/// Whether the point `p` (world frame) lies on the box: within the tolerance of its
/// footprint on the floor and of its z range in height.
pub fn lies_on(p: [f64; 3], shape: &OrientedBox) -> bool {
    shape.footprint_distance_m([p[0], p[1]]) <= ON_OBJECT_TOLERANCE_M
        && p[2] >= shape.z_min_m() - ON_OBJECT_TOLERANCE_M
        && p[2] <= shape.z_max_m() + ON_OBJECT_TOLERANCE_M
}

/// The index of the scene object the point lies on, if any. Of several, the nearest
/// footprint; ties (a mug and the counter under it both hold the point's floor position)
/// go to the smaller height gap to the box, then to the nearer box centre.
pub fn object_under(p: [f64; 3], scene: &Scene) -> Option<usize> {
    let rank = |shape: &OrientedBox| {
        let floor = shape.footprint_distance_m([p[0], p[1]]);
        let height = (shape.z_min_m() - p[2])
            .max(p[2] - shape.z_max_m())
            .max(0.0);
        let c = shape.centre_m;
        let centre = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
        (floor, height, centre)
    };
    scene
        .objects
        .iter()
        .enumerate()
        .filter(|(_, o)| lies_on(p, &o.shape))
        .map(|(i, o)| (i, rank(&o.shape)))
        .min_by(|(_, a), (_, b)| {
            a.0.total_cmp(&b.0)
                .then(a.1.total_cmp(&b.1))
                .then(a.2.total_cmp(&b.2))
        })
        .map(|(i, _)| i)
}

/// Retrieve if any of the node positions lies on one of the goal's instances, else
/// explore.
pub fn subtask_kind(
    nodes: impl IntoIterator<Item = [f64; 3]>,
    goal_instances: &[&OrientedBox],
) -> SubtaskKind {
    let mut nodes = nodes.into_iter();
    if nodes.any(|p| goal_instances.iter().any(|shape| lies_on(p, shape))) {
        SubtaskKind::Retrieve
    } else {
        SubtaskKind::Explore
    }
}

/// Compares nodes (centroid and category) with the scene: each node goes to the object
/// it lies on ([`object_under`]); see [`EpisodeQuality`].
pub fn episode_quality<'a>(
    nodes: impl IntoIterator<Item = ([f64; 3], &'a str)>,
    scene: &Scene,
) -> EpisodeQuality {
    let mut quality = EpisodeQuality::default();
    let mut seen = vec![false; scene.objects.len()];
    // Per object: nodes with its label.
    let mut labelled = vec![0usize; scene.objects.len()];
    for (p, category) in nodes {
        quality.nodes += 1;
        let Some(i) = object_under(p, scene) else {
            continue;
        };
        quality.assigned += 1;
        let matches = scene.objects[i].category == category;
        quality.label_matches += usize::from(matches);
        labelled[i] += usize::from(matches);
        seen[i] = true;
    }
    quality.objects_seen = seen.iter().filter(|s| **s).count();
    quality.same_label_extras = labelled.iter().map(|n| n.saturating_sub(1)).sum();
    quality
}

/// Whether a node lying on one of the goal's instances is rejected for `goal`.
pub fn goal_rejected(graph: &SceneGraph, goal: GoalId, goal_instances: &[&OrientedBox]) -> bool {
    graph.nodes().any(|n| {
        n.is_rejected_for(goal)
            && goal_instances
                .iter()
                .any(|shape| lies_on([n.position_m.x, n.position_m.y, n.position_m.z], shape))
    })
}

fn node_points(graph: &SceneGraph) -> impl Iterator<Item = [f64; 3]> + '_ {
    graph
        .nodes()
        .map(|n| [n.position_m.x, n.position_m.y, n.position_m.z])
}

/// How the agent's end reason starts when it stopped because it verified a node.
pub const VERIFIED_PREFIX: &str = "verified node";

/// A failed stop within this distance of a goal instance's footprint was at the right
/// object (GOAT's viewpoints lie within 1 m of it; the rest allows for a box the agent
/// saw only in part).
pub const BESIDE_GOAL_M: f64 = 1.5;

/// Where a failed stop was, judged against the goal instances (ground truth); `None`
/// for a success, a subtask that ran out of steps, or a stop that did not claim the goal
/// (`claimed`: false when the agent stopped because nothing was left to explore).
pub fn stop_miss(
    goal_instances: &[&OrientedBox],
    record: &SubtaskRecord,
    success: bool,
    claimed: bool,
    stop: [f64; 2],
) -> Option<StopMiss> {
    if success || !record.called_stop || !claimed {
        return None;
    }
    let viewpoint_m = record.final_distance_m.unwrap_or(f64::INFINITY);
    let beside = goal_instances
        .iter()
        .any(|shape| shape.footprint_distance_m(stop) <= BESIDE_GOAL_M);
    Some(if beside {
        StopMiss::BesideGoal { viewpoint_m }
    } else {
        StopMiss::WrongObject { viewpoint_m }
    })
}

/// The boxes of subtask `subtask`'s goal instances (ground truth).
pub fn goal_shapes<'a>(
    scene: &'a Scene,
    episode: &Episode,
    subtask: usize,
) -> Vec<&'a OrientedBox> {
    episode
        .goals
        .get(subtask)
        .map(|goals| {
            goals
                .iter()
                .filter_map(|g| scene.object(&g.object_id))
                .map(|o| &o.shape)
                .collect()
        })
        .unwrap_or_default()
}

/// Runs one episode with one policy; `pictures` draws each subtask's map at the end.
pub fn run_episode(
    scene: &Scene,
    episode: &Episode,
    policy: Policy,
    embedder: &Arc<TextEmbedder>,
    config: &RunConfig,
    pictures: bool,
) -> Result<Vec<SubtaskResult>, RunError> {
    let reasoner = Box::new(RuleReasoner::new(config.rule));
    run_episode_with(scene, episode, policy, embedder, config, pictures, reasoner)
}

/// [`run_episode`] with a given reasoner (e.g. cgfm-reason's VLM reasoner).
pub fn run_episode_with(
    scene: &Scene,
    episode: &Episode,
    policy: Policy,
    embedder: &Arc<TextEmbedder>,
    config: &RunConfig,
    pictures: bool,
    reasoner: Box<dyn Reasoner + Send>,
) -> Result<Vec<SubtaskResult>, RunError> {
    run_episode_full(scene, episode, policy, embedder, config, pictures, reasoner)
        .map(|run| run.subtasks)
}

/// [`run_episode_with`] that also returns the final scene graph's quality (what
/// `cgfm eval` reports).
pub fn run_episode_full(
    scene: &Scene,
    episode: &Episode,
    policy: Policy,
    embedder: &Arc<TextEmbedder>,
    config: &RunConfig,
    pictures: bool,
    reasoner: Box<dyn Reasoner + Send>,
) -> Result<EpisodeRun, RunError> {
    let mut sim = Simulator::new(scene.clone(), config.sim.clone())?;
    sim.start_episode(episode.clone())?;
    let mut agent = Agent::new(config.agent.clone(), policy, embedder.clone(), reasoner);
    let mut results = Vec::new();
    let mut subtask = 0usize;
    let first_goal = sim.goal().ok_or_else(|| RunError::NoGoal {
        episode: episode.episode_id.clone(),
        subtask,
    })?;
    let mut goal =
        goal_for(scene, episode, subtask, &config.sim, &first_goal).ok_or_else(|| {
            RunError::NoGoal {
                episode: episode.episode_id.clone(),
                subtask,
            }
        })?;
    let mut goal_summary = goal.summary();
    agent.begin_subtask(GoalId(subtask as u64), goal)?;
    // Ground truth, for the report only: was the goal already in the agent's graph?
    let mut kind = subtask_kind(
        node_points(agent.graph()),
        &goal_shapes(scene, episode, subtask),
    );
    let mut trajectory: Vec<[f64; 2]> = vec![[sim.pose().x_m, sim.pose().y_m]];
    loop {
        let obs = sim.observe();
        let action = agent.handle(&AgentObservation {
            frame_seq: obs.frame_seq,
            x_m: obs.pose.x_m,
            y_m: obs.pose.y_m,
            yaw_rad: obs.pose.yaw_rad,
            t_world_camera: &obs.t_world_camera,
            intrinsics: &obs.intrinsics,
            depth_m: &obs.image.depth_m,
            detections: &obs.detections,
        })?;
        // Ground truth, for the report only: was the stop cell the agent meant to stand
        // on a viewpoint (measured before the stop ends the subtask and its goal)?
        let stop_cell_viewpoint_m = if action == AgentAction::Stop {
            agent
                .log()
                .stop_cell_m
                .and_then(|c| sim.ground_truth_distance_m([c.0, c.1]))
        } else {
            None
        };
        let event = sim.act(sim_action(action))?;
        let pose = sim.pose();
        trajectory.push([pose.x_m, pose.y_m]);
        let StepEvent::SubtaskEnded { record, next_goal } = event else {
            continue;
        };
        let score = score_subtask(&record);
        let end_reason = if record.called_stop {
            agent
                .log()
                .end_reason
                .clone()
                .unwrap_or_else(|| "stopped".to_owned())
        } else {
            "step budget exhausted".to_owned()
        };
        let outcome = SubtaskOutcome {
            episode_id: episode.episode_id.clone(),
            subtask_index: record.subtask_index,
            modality: modality_of(record.modality),
            goal: goal_summary.clone(),
            success: score.success,
            spl: score.spl,
            actions: record.steps,
            path_m: record.path_length_m,
            shortest_m: record.shortest_path_m,
            end_reason: end_reason.clone(),
            kind: Some(kind),
            goal_rejected: Some(goal_rejected(
                agent.graph(),
                GoalId(subtask as u64),
                &goal_shapes(scene, episode, subtask),
            )),
            stop_miss: stop_miss(
                &goal_shapes(scene, episode, subtask),
                &record,
                score.success,
                end_reason.starts_with(VERIFIED_PREFIX),
                [pose.x_m, pose.y_m],
            ),
            // The subtask ended on this action: a stop's measurement, else none.
            stop_cell_viewpoint_m: stop_cell_viewpoint_m.filter(|_| !score.success),
        };
        let picture = pictures.then(|| {
            let boxes: Vec<[[f64; 2]; 4]> = goal_shapes(scene, episode, subtask)
                .iter()
                .map(|shape| shape.footprint_corners())
                .collect();
            draw(&agent, &trajectory, &episode.viewpoints_m(subtask), &boxes)
        });
        let mut notes = agent.memory().compressed();
        let explored = exploration_counts(agent.memory().records());
        if explored.iter().any(|&n| n > 0) {
            notes.push(format!(
                "exploration targets: {} by field score, {} nearest (weak field), {} semantic peak",
                explored[0], explored[1], explored[2]
            ));
        }
        notes.push(format!(
            "decisions {}, verifications {}, rejections {}",
            agent.log().decisions,
            agent.log().verifications,
            agent.log().rejections
        ));
        let actions: Vec<String> = agent
            .log()
            .actions
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect();
        notes.push(format!("actions: {}", actions.join(", ")));
        results.push(SubtaskResult {
            outcome,
            picture,
            notes,
        });
        let Some(next) = next_goal else {
            break;
        };
        subtask += 1;
        goal = goal_for(scene, episode, subtask, &config.sim, &next).ok_or_else(|| {
            RunError::NoGoal {
                episode: episode.episode_id.clone(),
                subtask,
            }
        })?;
        goal_summary = goal.summary();
        agent.begin_subtask(GoalId(subtask as u64), goal)?;
        kind = subtask_kind(
            node_points(agent.graph()),
            &goal_shapes(scene, episode, subtask),
        );
        trajectory = vec![[pose.x_m, pose.y_m]];
    }
    let quality = episode_quality(
        agent.graph().nodes().map(|n| {
            (
                [n.position_m.x, n.position_m.y, n.position_m.z],
                n.category.as_str(),
            )
        }),
        scene,
    );
    Ok(EpisodeRun {
        subtasks: results,
        quality,
    })
}

/// Exploration decisions of a subtask by how their target was chosen: [best U(f|q),
/// nearest frontier because every U was weak (or the policy ignores the field), semantic
/// peak], read from the decision records' excerpts.
pub fn exploration_counts(records: &[DecisionRecord]) -> [usize; 3] {
    let mut counts = [0; 3];
    for r in records {
        match r.kind {
            DestinationKind::Frontier if r.excerpt.contains("BestScore") => counts[0] += 1,
            DestinationKind::Frontier => counts[1] += 1,
            DestinationKind::SemanticPeak => counts[2] += 1,
            DestinationKind::Object | DestinationKind::Image => {}
        }
    }
    counts
}

/// The subtask picture of an agent: map, field, graph nodes, trajectory, and the goal's
/// viewpoints and instance footprints (ground truth, evaluation only).
pub fn draw(
    agent: &Agent,
    trajectory: &[[f64; 2]],
    goal_points: &[[f64; 2]],
    goal_boxes: &[[[f64; 2]; 4]],
) -> Canvas {
    let field = agent.policy().uses_field().then(|| agent.field());
    // The verdict that ends a subtask reaches the graph with the next frame, after the
    // picture is drawn; this subtask's decision memory already holds it.
    let outcome_of = |id: u64| {
        agent
            .memory()
            .records()
            .iter()
            .rev()
            .find(|r| r.node_id == Some(id))
            .map(|r| r.outcome)
    };
    let query = agent.goal_query();
    let nodes: Vec<NodeMark> = node_marks(agent.graph(), query.as_ref())
        .into_iter()
        .zip(agent.graph().nodes())
        .map(|(mut mark, n)| {
            match outcome_of(n.id.0) {
                Some(VisitOutcome::Verified) => mark.verified = true,
                Some(VisitOutcome::Rejected) => mark.rejected = true,
                _ => {}
            }
            mark
        })
        .collect();
    draw_marks(
        agent.grid(),
        field,
        &nodes,
        trajectory,
        goal_points,
        goal_boxes,
    )
}

#[cfg(test)]
mod tests {
    use cgfm_sim::scene::{Attributes, Room, SCENE_FORMAT_VERSION, SceneObject};

    use super::*;

    fn object(id: &str, category: &str, shape: OrientedBox) -> SceneObject {
        SceneObject {
            id: id.into(),
            category: category.into(),
            attributes: Attributes {
                colour: "white".into(),
                material: None,
                size: None,
            },
            room: "kitchen".into(),
            parent: None,
            shape,
            mesh: None,
        }
    }

    /// A 2.2 m counter (z 0–0.9) with a mug on it (z 0.9–1.01), and a chair (z 0–0.9)
    /// 2 m away.
    #[test]
    fn a_failed_stop_is_beside_the_goal_or_at_another_object() {
        let bed = OrientedBox::resting(2.0, 2.0, 0.0, [2.0, 1.6, 0.5], 0.0);
        let record = |called_stop: bool| SubtaskRecord {
            episode_id: "e".into(),
            subtask_index: 0,
            modality: SimModality::Image,
            called_stop,
            steps: 40,
            path_length_m: 5.0,
            shortest_path_m: 4.0,
            final_distance_m: Some(0.4),
        };
        let miss = |stop: [f64; 2]| stop_miss(&[&bed], &record(true), false, true, stop);
        // 1.2 m east of the bed's east side (x 3.0): beside it; 4 m away: elsewhere.
        assert_eq!(
            miss([4.2, 2.0]),
            Some(StopMiss::BesideGoal { viewpoint_m: 0.4 })
        );
        assert_eq!(
            miss([7.0, 2.0]),
            Some(StopMiss::WrongObject { viewpoint_m: 0.4 })
        );
        assert_eq!(
            stop_miss(&[&bed], &record(true), true, true, [4.2, 2.0]),
            None
        );
        assert_eq!(
            stop_miss(&[&bed], &record(false), false, true, [4.2, 2.0]),
            None
        );
        // Stopped with nothing left to explore: not a claim, so not a miss.
        assert_eq!(
            stop_miss(&[&bed], &record(true), false, false, [7.0, 2.0]),
            None
        );
    }

    fn kitchen() -> Scene {
        let counter = OrientedBox::resting(2.0, 1.0, 0.0, [2.2, 0.6, 0.9], 0.0);
        let mug = OrientedBox::resting(2.5, 1.0, 0.9, [0.1, 0.1, 0.11], 0.0);
        let chair = OrientedBox::resting(2.0, 3.0, 0.0, [0.45, 0.45, 0.9], 0.0);
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "test".into(),
            source: "test".into(),
            wall_height_m: 2.6,
            rooms: vec![Room {
                name: "kitchen".into(),
                kind: "kitchen".into(),
                min_m: [0.0, 0.0],
                max_m: [5.0, 5.0],
                floor_colour: "grey".into(),
            }],
            walls: Vec::new(),
            doors: Vec::new(),
            objects: vec![
                object("counter_1", "counter", counter),
                object("mug_1", "mug", mug),
                object("chair_1", "chair", chair),
            ],
            structure_meshes: vec![],
        }
    }

    #[test]
    fn the_agent_runs_with_the_defaults_the_graph_stages_use() {
        let run = RunConfig::default();
        assert_eq!(run.agent, AgentConfig::default());
        assert_eq!(run.rule, RuleConfig::default());
    }

    #[test]
    fn a_point_lies_on_a_box_within_the_tolerance() {
        let scene = kitchen();
        let mug = &scene.objects[1].shape;
        assert!(lies_on([2.5, 1.0, 0.95], mug));
        // 0.25 m beside the footprint, 0.25 m above the top: still on it.
        assert!(lies_on([2.5, 1.30, 1.26], mug));
        // 0.35 m beside it, or 0.35 m above it: not.
        assert!(!lies_on([2.5, 1.40, 0.95], mug));
        assert!(!lies_on([2.5, 1.0, 1.37], mug));
        // A rotated box: the footprint turns with it.
        let turned =
            OrientedBox::resting(0.0, 0.0, 0.0, [2.0, 0.2, 1.0], std::f64::consts::FRAC_PI_2);
        assert!(lies_on([0.0, 0.9, 0.5], &turned));
        assert!(!lies_on([0.9, 0.0, 0.5], &turned));
    }

    #[test]
    fn nodes_go_to_the_object_they_lie_on_nearest_first() {
        let scene = kitchen();
        // On the mug's footprint, at its height: the mug, not the counter under it.
        assert_eq!(object_under([2.5, 1.0, 0.96], &scene), Some(1));
        // The counter's middle, at half its height: too low for the mug.
        assert_eq!(object_under([2.0, 1.0, 0.45], &scene), Some(0));
        // Just in front of the counter, clear of the mug's footprint by more than the
        // counter's: the counter.
        assert_eq!(object_under([1.5, 1.4, 0.9], &scene), Some(0));
        assert_eq!(object_under([4.5, 4.5, 0.5], &scene), None);
    }

    #[test]
    fn a_goal_is_rejected_only_by_a_rejected_node_on_its_instance() {
        use cgfm_core::graph::{SceneNode, VerificationOutcome, VerificationRecord};
        let scene = kitchen();
        let mug = [&scene.objects[1].shape];
        let node = |id: u64, p: [f64; 3], rejected_for: Option<u64>| {
            let mut node = SceneNode {
                id: cgfm_core::graph::NodeId(id),
                category: "mug".into(),
                category_votes: Default::default(),
                attributes: Vec::new(),
                position_m: nalgebra::Point3::new(p[0], p[1], p[2]),
                extent_m: nalgebra::Vector3::new(0.1, 0.1, 0.1),
                feature: Vec::new(),
                views: Vec::new(),
                observation_count: 2,
                first_seen_seq: 1,
                last_seen_seq: 1,
                verification: Default::default(),
            };
            if let Some(goal) = rejected_for {
                node.verification.insert(
                    GoalId(goal),
                    VerificationRecord {
                        goal: GoalId(goal),
                        count: 1,
                        outcome: VerificationOutcome::NoConfirmed,
                        feedback: Vec::new(),
                    },
                );
            }
            cgfm_core::graph::GraphDelta::UpsertNode(node)
        };
        let graph_of = |nodes: Vec<cgfm_core::graph::GraphDelta>| {
            let mut graph = SceneGraph::new();
            for n in &nodes {
                graph.apply(n).expect("apply");
            }
            graph
        };
        let on_mug = [2.52, 1.05, 1.0];
        // Rejected on the mug for this goal: yes; for another goal, or off the mug: no.
        assert!(goal_rejected(
            &graph_of(vec![node(1, on_mug, Some(3))]),
            GoalId(3),
            &mug
        ));
        assert!(!goal_rejected(
            &graph_of(vec![node(1, on_mug, Some(2))]),
            GoalId(3),
            &mug
        ));
        assert!(!goal_rejected(
            &graph_of(vec![node(1, on_mug, None)]),
            GoalId(3),
            &mug
        ));
        assert!(!goal_rejected(
            &graph_of(vec![node(1, [2.0, 3.0, 0.5], Some(3))]),
            GoalId(3),
            &mug
        ));
    }

    #[test]
    fn kind_is_retrieve_only_with_a_node_on_a_goal_instance() {
        let scene = kitchen();
        let mug = [&scene.objects[1].shape];
        assert_eq!(subtask_kind([], &mug), SubtaskKind::Explore);
        assert_eq!(
            subtask_kind([[2.0, 3.0, 0.5], [2.0, 1.0, 0.45]], &mug),
            SubtaskKind::Explore
        );
        assert_eq!(
            subtask_kind([[2.0, 3.0, 0.5], [2.52, 1.05, 1.0]], &mug),
            SubtaskKind::Retrieve
        );
        assert_eq!(subtask_kind([[2.5, 1.0, 1.0]], &[]), SubtaskKind::Explore);
    }

    #[test]
    fn graph_quality_counts_duplicates_strays_and_labels() {
        let scene = kitchen();
        let nodes = [
            ([2.5, 1.0, 0.96], "mug"),
            ([2.52, 1.02, 0.97], "cup"),
            ([2.48, 0.99, 0.95], "mug"),
            ([2.0, 1.0, 0.45], "counter"),
            ([4.5, 4.5, 0.5], "sofa"),
        ];
        let q = episode_quality(nodes, &scene);
        assert_eq!(
            q,
            EpisodeQuality {
                nodes: 5,
                assigned: 4,
                objects_seen: 2,
                label_matches: 3,
                same_label_extras: 1,
            }
        );
        assert_eq!(q.nodes_per_object(), Some(2.0));
        assert_eq!(q.unassigned_share(), Some(0.2));
        // Two extra nodes on the mug: one labelled "mug" (a part), one "cup".
        assert_eq!(q.extras_same_label(), Some(0.5));
    }
}
