//! Runs the agent on the embedded simulator, one lifelong episode at a time: the
//! evaluation harness behind `cgfm eval`. It is the only place that sees both sides; it
//! hands the agent only what a robot would have (frames, pose, detections, the goal) and
//! takes ground truth from the simulator solely for scoring and pictures.

use std::sync::Arc;

use cgfm_core::camera::t_world_camera;
use cgfm_core::detection::Detection;
use cgfm_core::graph::GoalId;
use cgfm_embed::TextEmbedder;
use cgfm_sim::body::Action as SimAction;
use cgfm_sim::episode::{Episode, Modality as SimModality, RenderedImageGoal};
use cgfm_sim::metrics::score_subtask;
use cgfm_sim::perception::{DetectorInput, SimulatedDetector};
use cgfm_sim::scene::Scene;
use cgfm_sim::{SimConfig, SimError, Simulator, StepEvent};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::agent::{Agent, AgentConfig, AgentError, AgentObservation};
use crate::goal::{GoalSpec, Modality};
use crate::memory::{DecisionRecord, DestinationKind};
use crate::nav::AgentAction;
use cgfm_sim::picture::Canvas;

use crate::picture::{NodeMark, SubtaskScene, draw_subtask};
use crate::policy::Policy;
use crate::reasoner::{Reasoner, RuleConfig, RuleReasoner};
use crate::report::SubtaskOutcome;

/// What an evaluation run needs besides the episodes.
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
        .detect(scene, &input)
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
    let mut sim = Simulator::new(scene.clone(), config.sim.clone())?;
    sim.start_episode(episode.clone())?;
    let mut agent = Agent::new(config.agent.clone(), policy, Arc::clone(embedder), reasoner);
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
            end_reason,
        };
        let picture = pictures.then(|| draw(&agent, &trajectory, &episode.viewpoints_m(subtask)));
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
        trajectory = vec![[pose.x_m, pose.y_m]];
    }
    Ok(results)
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

/// The subtask picture of an agent: map, field, graph nodes, trajectory, goal points.
pub fn draw(agent: &Agent, trajectory: &[[f64; 2]], goal_points: &[[f64; 2]]) -> Canvas {
    let field = agent.policy().uses_field().then(|| agent.field());
    draw_world(
        agent.graph(),
        agent.grid(),
        field,
        agent.goal_query().as_ref(),
        trajectory,
        goal_points,
    )
}

/// [`draw`] from the parts (what a stage of the process graph holds).
pub fn draw_world(
    graph: &cgfm_core::graph::SceneGraph,
    grid: Option<&cgfm_core::grid::OccupancyGrid>,
    field: Option<&cgfm_core::field::SemanticField>,
    query: Option<&cgfm_core::field::GoalQuery>,
    trajectory: &[[f64; 2]],
    goal_points: &[[f64; 2]],
) -> Canvas {
    let nodes: Vec<NodeMark> = graph
        .nodes()
        .map(|n| NodeMark {
            x_m: n.position_m.x,
            y_m: n.position_m.y,
            relevance: query.map_or(0.0, |q| cgfm_core::field::relevance(n, q)),
            rejected: query.is_some_and(|q| n.is_rejected_for(q.goal)),
        })
        .collect();
    match grid {
        Some(grid) => {
            let field = field
                .filter(|f| f.dimensions() == Some((grid.width(), grid.height())))
                .map(|f| f.values());
            draw_subtask(
                &SubtaskScene {
                    grid,
                    field,
                    nodes: &nodes,
                    trajectory,
                    goal_points,
                },
                2,
            )
        }
        None => Canvas::new(1, 1, [150, 150, 150]),
    }
}
