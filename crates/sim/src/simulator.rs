//! The simulator as the agent meets it: start an episode, read the current goal, observe
//! (RGB-D, pose, detections), act. Behind that API it keeps the ground truth — instance
//! labels, the navigable grid, geodesic distances — and records every subtask for the
//! metrics. Lock-step: a frame is rendered only when `observe` is called.

use cgfm_core::camera::{PinholeIntrinsics, t_world_camera};
use cgfm_core::detection::{Detection, ImageCrop};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::body::{
    Action, AgentBody, AgentPose, BodyConfig, BodyVelocity, DriveOutcome, wrap_angle,
};
use crate::episode::{Episode, Modality};
use crate::error::{SceneError, SimError};
use crate::metrics::{MetricsSummary, SubtaskRecord, summarise};
use crate::navgrid::{GoalDistance, NavGrid};
use crate::noise::DepthNoise;
use crate::perception::{DetectorConfig, DetectorInput, SimulatedDetector};
use crate::render::{CameraConfig, LabelImage, Renderer, RgbdImage};
use crate::scene::Scene;

/// Camera, body and detector settings.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(default)]
    pub body: BodyConfig,
    #[serde(default)]
    pub detector: DetectorConfig,
}

/// The goal as the agent may know it: a category word, a description, or a picture —
/// never the instance or its position.
#[derive(Clone, Debug, PartialEq)]
pub enum GoalSpec {
    Category(String),
    Description(String),
    Image(ImageCrop),
}

impl GoalSpec {
    pub fn modality(&self) -> Modality {
        match self {
            GoalSpec::Category(_) => Modality::Object,
            GoalSpec::Description(_) => Modality::Description,
            GoalSpec::Image(_) => Modality::Image,
        }
    }
}

/// One frame for the agent.
#[derive(Clone, Debug)]
pub struct Observation {
    pub frame_seq: u64,
    pub pose: AgentPose,
    pub t_world_camera: Isometry3<f64>,
    pub intrinsics: PinholeIntrinsics,
    pub image: RgbdImage,
    pub detections: Vec<Detection>,
}

/// What an action led to.
#[derive(Clone, Debug, PartialEq)]
pub enum StepEvent {
    /// The subtask goes on.
    Continue { collided: bool },
    /// The subtask ended (stop or budget); the next one, if any, starts here.
    SubtaskEnded {
        record: SubtaskRecord,
        next_goal: Option<GoalSpec>,
    },
}

struct Running {
    episode: Episode,
    subtask: usize,
    steps: u32,
    path_m: f64,
    shortest_m: f64,
    goal: GoalDistance,
    /// The agent-visible goal of the current subtask (image goals rendered once).
    goal_spec: Option<GoalSpec>,
    records: Vec<SubtaskRecord>,
}

/// One scene, one agent.
pub struct Simulator {
    scene: Scene,
    config: SimConfig,
    renderer: Renderer,
    body: AgentBody,
    nav: NavGrid,
    detector: SimulatedDetector,
    /// Whether [`Simulator::observe`] runs the detector (off when a perception process
    /// runs it on the published labels instead).
    detecting: bool,
    pose: AgentPose,
    frame_seq: u64,
    labels: LabelImage,
    running: Option<Running>,
    finished: Vec<SubtaskRecord>,
}

impl Simulator {
    pub fn new(scene: Scene, config: SimConfig) -> Result<Self, SceneError> {
        scene.validate()?;
        let renderer = Renderer::new(&scene, config.camera);
        let meshes = renderer.raycaster().meshes();
        let nav = NavGrid::build_with_meshes(&scene, meshes, &config.body)?;
        let body = AgentBody::with_meshes(&scene, meshes, config.body);
        let detector = SimulatedDetector::new(&scene, config.detector.clone());
        let labels = LabelImage::new(config.camera.width, config.camera.height);
        Ok(Self {
            scene,
            config,
            renderer,
            body,
            nav,
            detector,
            detecting: true,
            pose: AgentPose {
                x_m: 0.0,
                y_m: 0.0,
                yaw_rad: 0.0,
            },
            frame_seq: 0,
            labels,
            running: None,
            finished: Vec::new(),
        })
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn pose(&self) -> AgentPose {
        self.pose
    }

    /// Ground truth, for metrics and pictures only: never hand it to the agent.
    pub fn ground_truth_nav(&self) -> &NavGrid {
        &self.nav
    }

    /// Places the agent at the episode's start and begins its first subtask.
    pub fn start_episode(&mut self, episode: Episode) -> Result<(), SimError> {
        episode.validate()?;
        episode.check_scene(&self.scene)?;
        let start = episode.start_state();
        self.pose = AgentPose {
            x_m: start.position[0],
            y_m: start.position[1],
            yaw_rad: wrap_angle(start.yaw_rad()),
        };
        let (goal, shortest_m) = self.subtask_ground_truth(&episode, 0);
        let goal_spec = self.goal_spec(&episode, 0);
        self.running = Some(Running {
            episode,
            subtask: 0,
            steps: 0,
            path_m: 0.0,
            shortest_m,
            goal,
            goal_spec,
            records: Vec::new(),
        });
        Ok(())
    }

    fn subtask_ground_truth(&self, episode: &Episode, i: usize) -> (GoalDistance, f64) {
        let viewpoints = episode.viewpoints_m(i);
        let goal = self.nav.distance_to(&viewpoints);
        let p = [self.pose.x_m, self.pose.y_m];
        // Unreachable by the grid (the body stands in a sliver the 5 cm grid misses):
        // fall back to the straight-line distance so SPL stays defined.
        let shortest = self.nav.geodesic_m(&goal, p).unwrap_or_else(|| {
            viewpoints
                .iter()
                .map(|v| (v[0] - p[0]).hypot(v[1] - p[1]))
                .fold(f64::INFINITY, f64::min)
        });
        (goal, shortest)
    }

    /// Index of the current subtask, `None` when no episode runs.
    pub fn subtask_index(&self) -> Option<usize> {
        self.running.as_ref().map(|r| r.subtask)
    }

    /// The current goal as the agent may see it.
    pub fn goal(&self) -> Option<GoalSpec> {
        self.running.as_ref()?.goal_spec.clone()
    }

    fn goal_spec(&self, episode: &Episode, i: usize) -> Option<GoalSpec> {
        let task = episode.tasks.get(i)?;
        let goal = episode.goals.get(i)?.first()?;
        Some(match task.modality() {
            Modality::Object => GoalSpec::Category(task.category().to_owned()),
            Modality::Description => {
                GoalSpec::Description(goal.lang_desc.clone().unwrap_or_default())
            }
            Modality::Image => {
                let view = goal.image_goals.get(task.image_index().unwrap_or(0))?;
                let image = view
                    .render(&self.scene, self.config.camera.max_depth_m)
                    .image;
                GoalSpec::Image(ImageCrop {
                    width: image.width,
                    height: image.height,
                    rgb: image.rgb,
                })
            }
        })
    }

    /// Whether observations carry the simulated detector's output (the default). Off,
    /// they carry none and the detector's random stream does not move: a perception
    /// process runs the same detector on [`Simulator::labels`] instead.
    pub fn set_detecting(&mut self, detecting: bool) {
        self.detecting = detecting;
    }

    /// Instance labels of the last rendered frame — ground truth, for a simulated
    /// detector only (never the agent's).
    pub fn labels(&self) -> &LabelImage {
        &self.labels
    }

    /// What the detector knows of the scene, and its settings: with
    /// [`Simulator::labels`], everything a detector outside the simulator needs to give
    /// exactly this simulator's detections.
    pub fn detector(&self) -> &SimulatedDetector {
        &self.detector
    }

    /// The simulator's own number of the last rendered frame (1 for the first of a
    /// scene): the one the detector stamps on its views.
    pub fn frame_seq(&self) -> u64 {
        self.frame_seq
    }

    /// Renders the current view and runs the simulated detector on it.
    pub fn observe(&mut self) -> Observation {
        self.observe_reporting(self.pose, None)
    }

    /// [`Simulator::observe`] as a robot's sensors give it: rendered at the true pose,
    /// `depth_noise` on the depth, and the frame located at `reported` (the pose the
    /// robot believes it has: the detector lifts its boxes into the world with it, as a
    /// detector on the robot would).
    pub fn observe_as(
        &mut self,
        reported: AgentPose,
        depth_noise: Option<&mut DepthNoise>,
    ) -> Observation {
        self.observe_reporting(reported, depth_noise)
    }

    fn observe_reporting(
        &mut self,
        reported: AgentPose,
        depth_noise: Option<&mut DepthNoise>,
    ) -> Observation {
        let mut image = RgbdImage::new(self.config.camera.width, self.config.camera.height);
        self.renderer.render(
            self.pose.x_m,
            self.pose.y_m,
            self.pose.yaw_rad,
            &mut image,
            &mut self.labels,
        );
        if let Some(noise) = depth_noise {
            noise.apply(&mut image.depth_m);
        }
        self.frame_seq += 1;
        let t = t_world_camera(
            reported.x_m,
            reported.y_m,
            reported.yaw_rad,
            self.config.camera.height_m,
        );
        let intrinsics = self.config.camera.intrinsics();
        let input = DetectorInput {
            frame_seq: self.frame_seq,
            t_world_camera: &t,
            intrinsics: &intrinsics,
            image: &image,
            labels: &self.labels,
        };
        let detections = if self.detecting {
            self.detector.detect(&input)
        } else {
            Vec::new()
        };
        Observation {
            frame_seq: self.frame_seq,
            pose: reported,
            t_world_camera: t,
            intrinsics,
            image,
            detections,
        }
    }

    /// Places the body at `pose` without an episode (the robot-like mode starts where it
    /// is told); refused where the body does not fit.
    pub fn place(&mut self, pose: AgentPose) -> Result<(), SimError> {
        let finite = pose.x_m.is_finite() && pose.y_m.is_finite() && pose.yaw_rad.is_finite();
        if !(finite && self.body.fits([pose.x_m, pose.y_m])) {
            return Err(SimError::BlockedStart {
                x_m: pose.x_m,
                y_m: pose.y_m,
            });
        }
        self.pose = AgentPose {
            yaw_rad: wrap_angle(pose.yaw_rad),
            ..pose
        };
        Ok(())
    }

    /// Drives the body at `velocity` for `dt_s` (continuous motion, the robot-like mode);
    /// with an episode running, the distance counts towards the subtask's path.
    pub fn drive(&mut self, velocity: BodyVelocity, dt_s: f64) -> DriveOutcome {
        let outcome = self.body.drive(self.pose, velocity, dt_s);
        self.pose = outcome.pose;
        if let Some(running) = self.running.as_mut() {
            running.path_m += outcome.travelled_m;
        }
        outcome
    }

    /// Applies one action of the current subtask.
    pub fn act(&mut self, action: Action) -> Result<StepEvent, SimError> {
        let running = self.running.as_mut().ok_or(SimError::EpisodeFinished)?;
        let outcome = self.body.step(self.pose, action);
        self.pose = outcome.pose;
        running.steps += 1;
        running.path_m += outcome.travelled_m;
        let called_stop = action == Action::Stop;
        if !called_stop && running.steps < running.episode.max_steps_per_subtask {
            return Ok(StepEvent::Continue {
                collided: outcome.collided,
            });
        }
        self.end_subtask(called_stop)
    }

    /// Ends the current subtask where the body stands: with `subtask_stop` (`called_stop`)
    /// or because a budget ran out. The robot-like mode ends subtasks this way, its body
    /// driven by [`Simulator::drive`] and its budget a time.
    pub fn end_subtask(&mut self, called_stop: bool) -> Result<StepEvent, SimError> {
        let running = self.running.as_mut().ok_or(SimError::EpisodeFinished)?;
        let record = SubtaskRecord {
            episode_id: running.episode.episode_id.clone(),
            subtask_index: running.subtask,
            modality: running.episode.tasks[running.subtask].modality(),
            called_stop,
            steps: running.steps,
            path_length_m: running.path_m,
            shortest_path_m: running.shortest_m,
            final_distance_m: self
                .nav
                .geodesic_m(&running.goal, [self.pose.x_m, self.pose.y_m]),
        };
        running.records.push(record.clone());
        let next = running.subtask + 1;
        if next >= running.episode.tasks.len() {
            if let Some(done) = self.running.take() {
                self.finished.extend(done.records);
            }
            return Ok(StepEvent::SubtaskEnded {
                record,
                next_goal: None,
            });
        }
        // Lifelong: the next subtask starts where the agent stands.
        let episode = running.episode.clone();
        let (goal, shortest_m) = self.subtask_ground_truth(&episode, next);
        let next_goal = self.goal_spec(&episode, next);
        if let Some(running) = self.running.as_mut() {
            running.subtask = next;
            running.steps = 0;
            running.path_m = 0.0;
            running.goal = goal;
            running.goal_spec = next_goal.clone();
            running.shortest_m = shortest_m;
        }
        Ok(StepEvent::SubtaskEnded { record, next_goal })
    }

    /// Records of every subtask ended so far (finished episodes and the running one).
    pub fn records(&self) -> Vec<SubtaskRecord> {
        let mut all = self.finished.clone();
        if let Some(r) = &self.running {
            all.extend(r.records.iter().cloned());
        }
        all
    }

    pub fn summary(&self) -> MetricsSummary {
        summarise(&self.records())
    }

    /// Ground-truth geodesic distance from the agent to the current subtask's nearest
    /// viewpoint. Metrics and test oracles only.
    pub fn ground_truth_distance_m(&self, p: [f64; 2]) -> Option<f64> {
        let running = self.running.as_ref()?;
        self.nav.geodesic_m(&running.goal, p)
    }

    /// The body model (pure), for oracles that look one step ahead.
    pub fn body(&self) -> &AgentBody {
        &self.body
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::{EpisodeConfig, generate_episodes};
    use crate::generate::{GeneratorConfig, generate_house};
    use crate::oracle::oracle_action;

    #[test]
    fn an_oracle_succeeds_and_goals_leak_nothing() {
        let scene = generate_house(&GeneratorConfig {
            seed: 4,
            target_objects: Some(70),
            ..Default::default()
        });
        let episodes = generate_episodes(
            &scene,
            1,
            &EpisodeConfig {
                seed: 1,
                ..EpisodeConfig::default()
            },
        )
        .expect("episodes");
        let config = SimConfig {
            camera: CameraConfig {
                width: 64,
                height: 48,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        };
        let mut sim = Simulator::new(scene, config).expect("sim");
        let episode = episodes[0].clone();
        let n = episode.tasks.len();
        sim.start_episode(episode.clone()).expect("start");
        let obs = sim.observe();
        assert_eq!(obs.image.rgb.len(), 64 * 48 * 3);
        for (i, task) in episode.tasks.iter().enumerate() {
            let goal = sim.goal().expect("goal");
            assert_eq!(goal.modality(), task.modality());
            if let GoalSpec::Description(text) = &goal {
                assert!(
                    !text.contains(task.object_id()),
                    "description leaks the id: {text}"
                );
            }
            assert_eq!(sim.subtask_index(), Some(i));
            let mut ended = None;
            for _ in 0..episode.max_steps_per_subtask {
                if let StepEvent::SubtaskEnded { record, .. } =
                    sim.act(oracle_action(&sim)).expect("act")
                {
                    ended = Some(record);
                    break;
                }
            }
            let record = ended.expect("subtask ends within the budget");
            assert!(record.steps <= episode.max_steps_per_subtask);
        }
        assert_eq!(sim.subtask_index(), None);
        let summary = sim.summary();
        assert_eq!(summary.overall.subtasks, n);
        assert!(summary.overall.success_rate >= 0.8, "{summary:?}");
        assert!(summary.overall.spl > 0.5, "{summary:?}");
        assert!(matches!(
            sim.act(Action::MoveForward),
            Err(SimError::EpisodeFinished)
        ));
    }

    #[test]
    fn budget_exhaustion_fails_and_the_next_subtask_starts_in_place() {
        let scene = generate_house(&GeneratorConfig {
            seed: 4,
            target_objects: Some(70),
            ..Default::default()
        });
        let mut episode = generate_episodes(
            &scene,
            1,
            &EpisodeConfig {
                seed: 2,
                ..EpisodeConfig::default()
            },
        )
        .expect("episodes")
        .remove(0);
        episode.max_steps_per_subtask = 3;
        let config = SimConfig {
            camera: CameraConfig {
                width: 32,
                height: 24,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        };
        let mut sim = Simulator::new(scene, config).expect("sim");
        sim.start_episode(episode).expect("start");
        assert!(matches!(
            sim.act(Action::TurnLeft),
            Ok(StepEvent::Continue { .. })
        ));
        assert!(matches!(
            sim.act(Action::TurnLeft),
            Ok(StepEvent::Continue { .. })
        ));
        let pose = sim.pose();
        let Ok(StepEvent::SubtaskEnded { record, next_goal }) = sim.act(Action::TurnLeft) else {
            panic!("budget of 3")
        };
        assert!(!record.called_stop && record.steps == 3);
        assert!(next_goal.is_some());
        assert_eq!((sim.pose().x_m, sim.pose().y_m), (pose.x_m, pose.y_m));
        assert_eq!(sim.subtask_index(), Some(1));
    }
}
